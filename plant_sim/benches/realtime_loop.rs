//! The realtime loop of `plant_sim run` at 1 kHz against an in-process fake controller (its own
//! thread and iceoryx2 node, answering u = 7 − 20·x0 on each state's wake-up), printing the
//! tick wake-up lateness, the plant's overhead per tick, the drift of the last tick, misses, and
//! the allocations the plant thread made per tick.
//!
//! # What "the plant's overhead per tick" is
//! Everything the plant thread does in a tick of a real run, from the moment `clock_nanosleep`
//! returns at the tick's deadline to the end of the tick's bookkeeping: drain the action and
//! expert subscribers, choose the input, step the plant (RK4), take the next sample, send state
//! k, **wake the listening controller** (the notify: one Unix-datagram send to its sleeping
//! Waiter, one `FUTEX_WAKE` with the `futex-event` feature) and append the log row (the run writes a CSV log, as `mimic run` does). That is the
//! report's `tick_ns`; `work_ns` is the same without the log row (the critical path to the
//! controller), `notify_ns` the wake-up alone. By default the fake controller is event-driven
//! (it sleeps in a [`Waiter`], as `controller run` does without `--spin`), so every tick pays
//! one wake-up; `--spin` makes it busy-poll instead (no listener: the notify has nobody to wake);
//! `--time-triggered` makes it sleep until the deadline the last state announced
//! (`StateMsg::deadline_ns`, [`Waiter::sleep_until`]) and poll from there, keeping its listener
//! as the fallback, so it is awake when the state comes and the notify finds nobody asleep.
//!
//! It also prints the fake controller's state → action latency (state k's publish stamp to
//! action k sent), which holds the event's wake-up; compare the event triggers with
//! `--features futex-event`.
//!
//! `--wake-cost` measures instead what one wake-up of a sleeping thread costs the waker on this
//! machine, by mechanism (a futex, as the `futex-event` feature's trigger; a Unix-datagram send, as iceoryx2's own; the same send
//! to a reader that is not asleep, an empty system call), 3 000 of each at 1 kHz: the floor
//! under `notify_ns` whatever the event mechanism.
//!
//! A program that prints figures, not a test:
//! `cargo bench -p plant_sim --bench realtime_loop [--features futex-event] -- [TICKS] [--spin | --time-triggered |
//! --wake-cost]` (default 10 000 ticks = 10 s).

use ipc::{create_node, Namespace, Publisher, Subscriber, Topic, Waiter};
use ipc::{messages::ActionMsg, messages::SequenceTracker, messages::StateDims, messages::StateMsg};
use model::config::RunMode;
use plant_sim::run::{run, RunOptions, RunReport};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[global_allocator]
static GLOBAL: testkit::CountingAllocator = testkit::CountingAllocator;

fn allocs() -> u64 {
    testkit::thread_allocations()
}

/// How the fake controller waits for states.
#[derive(Clone, Copy, PartialEq)]
enum Wait {
    /// Asleep in its Waiter until the plant's notify wakes it (`controller run`).
    Event,
    /// Busy-polls, no listener (`controller run --spin`).
    Spin,
    /// Sleeps until [`WAKE_LEAD_NS`] before the deadline the last state announced, then polls
    /// until [`POLL_BUDGET_NS`] after it; its Waiter stays attached as the fallback for a late
    /// state.
    TimeTriggered,
}

/// How long a time-triggered controller polls after the announced deadline before it falls
/// back to sleeping on the event.
const POLL_BUDGET_NS: u64 = 200_000;

/// How early a time-triggered controller wakes before the announced deadline: its own wake-up
/// is late too (about the plant's lateness), and it must be awake before the plant publishes.
const WAKE_LEAD_NS: u64 = 50_000;

/// The fake controller's loop; returns its state → action latencies (ns), one per action sent.
fn fake_controller(ns: Namespace, mode: Wait, stop: Arc<AtomicBool>, ready: std::sync::mpsc::Sender<()>) -> Vec<u64> {
    let (node, _) = create_node(&ns, "controller").expect("controller node");
    let dims = StateDims { n: 2, ny: 1 };
    let mut states = Subscriber::<StateMsg>::create(&node, &ns, 4, dims, SequenceTracker::allowing_restarts("state"))
        .expect("state subscriber");
    let mut waiter = if mode == Wait::Spin {
        Waiter::spin()
    } else {
        Waiter::create(&node, &ns, Topic::State).expect("state waiter")
    };
    let actions = Publisher::<ActionMsg>::create(&node, &ns).expect("action publisher");
    // Room for a long run, so recording never reallocates inside the loop.
    let mut reactions = Vec::with_capacity(1 << 21);
    let _ = ready.send(());
    let mut due: Option<u64> = None;
    while !stop.load(Ordering::Relaxed) {
        let polled = match due.take() {
            Some(deadline) if mode == Wait::TimeTriggered => {
                if waiter.drain().is_none() || waiter.sleep_until(deadline.saturating_sub(WAKE_LEAD_NS)).is_none() {
                    break;
                }
                let give_up = deadline + POLL_BUDGET_NS;
                while !states.has_samples().unwrap_or(true) && ipc::messages::monotonic_ns() < give_up {
                    std::hint::spin_loop();
                }
                states.has_samples().unwrap_or(true)
            }
            _ => false,
        };
        if !polled && waiter.wait(Duration::from_millis(20)).is_none() {
            break;
        }
        while let Ok(Some(state)) = states.latest() {
            let u = 7.0 - 20.0 * state.x()[0];
            let (k, publish_ns) = (state.header.sequence, state.header.publish_ns);
            let sent = actions.publish(k, |a| {
                a.state_publish_ns = publish_ns;
                a.set_u(&[u])
            });
            if sent.is_ok() && reactions.len() < reactions.capacity() {
                reactions.push(ipc::messages::monotonic_ns().saturating_sub(publish_ns));
            }
            due = (state.deadline_ns != 0).then_some(state.deadline_ns);
        }
    }
    reactions
}

/// One run: the plant's report, the plant thread's allocations, the fake controller's state →
/// action latencies.
fn run_once(ticks: u64, mode: Wait) -> (RunReport, u64, Vec<u64>) {
    let ns = Namespace::unique("bench-rt").expect("namespace");
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel();
    let controller = {
        let (ns, stop) = (ns.clone(), stop.clone());
        std::thread::spawn(move || fake_controller(ns, mode, stop, tx))
    };
    if rx.recv_timeout(Duration::from_secs(30)).is_err() {
        eprintln!("realtime_loop: the fake controller did not start");
        std::process::exit(1);
    }
    // Default plant (Ts = 0.02 s) paced at 1 kHz: `ticks` samples are ticks·Ts simulated seconds.
    // With a CSV log, as a real run has (its rows are appended in the tick, written at the end).
    let dir = tempfile::tempdir().expect("temporary directory");
    let opts = RunOptions {
        log: Some(dir.path().join("plant.csv")),
        namespace: ns.clone(),
        mode: Some(RunMode::Realtime),
        rate_hz: Some(1000.0),
        duration: Some(ticks as f64 * 0.02),
        ..RunOptions::default()
    };
    let before = allocs();
    let report = match run(&opts) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("realtime_loop: {e}");
            std::process::exit(1);
        }
    };
    let plant_allocs = allocs() - before;
    stop.store(true, Ordering::Relaxed);
    let reactions = controller.join().unwrap_or_default();
    (report, plant_allocs, reactions)
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

mod wake_cost {
    //! What waking a thread costs the waker, by mechanism (see the module docs of the bench).
    use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
    use std::sync::Arc;

    const N: usize = 3000;

    fn now() -> u64 {
        ipc::messages::monotonic_ns()
    }

    /// Waits for the next 1 ms mark, so each wake-up finds the other thread asleep (or polling).
    fn pace(t: &mut u64) {
        *t += 1_000_000;
        let ts = libc::timespec { tv_sec: (*t / 1_000_000_000) as i64, tv_nsec: (*t % 1_000_000_000) as i64 };
        // SAFETY: an absolute CLOCK_MONOTONIC sleep with a valid timespec.
        unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
    }

    fn print(what: &str, mut v: Vec<u64>) {
        v.sort_unstable();
        let q = |f: f64| v[((v.len() as f64 * f) as usize).min(v.len() - 1)] as f64 / 1e3;
        println!("{what:<58} p50 {:>6.2} us  p90 {:>6.2} us  p99 {:>6.2} us", q(0.5), q(0.9), q(0.99));
    }

    fn futex(word: &AtomicU32, op: libc::c_int, val: u32, timeout: *const libc::timespec) {
        // SAFETY: FUTEX_WAIT/FUTEX_WAKE on a live, aligned u32 that both threads share.
        unsafe { libc::syscall(libc::SYS_futex, word.as_ptr(), op, val, timeout, 0usize, 0u32) };
    }

    fn futex_wake_of_a_sleeper() {
        let word = Arc::new(AtomicU32::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (w, s) = (word.clone(), stop.clone());
        let sleeper = std::thread::spawn(move || {
            let timeout = libc::timespec { tv_sec: 0, tv_nsec: 50_000_000 };
            while !s.load(Ordering::Relaxed) {
                futex(&w, libc::FUTEX_WAIT, w.load(Ordering::Acquire), &timeout);
            }
        });
        std::thread::sleep(std::time::Duration::from_millis(50));
        let (mut v, mut t) = (Vec::with_capacity(N), now());
        for _ in 0..N {
            pace(&mut t);
            let a = now();
            word.fetch_add(1, Ordering::Release);
            futex(&word, libc::FUTEX_WAKE, 1, std::ptr::null());
            v.push(now() - a);
        }
        stop.store(true, Ordering::Relaxed);
        word.fetch_add(1, Ordering::Release);
        futex(&word, libc::FUTEX_WAKE, 1, std::ptr::null());
        sleeper.join().unwrap();
        print("futex wake of a thread asleep in FUTEX_WAIT", v);
    }

    fn datagram_send(reader_sleeps: bool) {
        let mut fds = [0i32; 2];
        // SAFETY: socketpair fills two descriptors, closed below.
        assert_eq!(unsafe { libc::socketpair(libc::AF_UNIX, libc::SOCK_DGRAM, 0, fds.as_mut_ptr()) }, 0);
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let rfd = fds[1];
        let reader = std::thread::spawn(move || {
            let tv = libc::timeval { tv_sec: 0, tv_usec: 50_000 };
            // SAFETY: a receive timeout on our own socket; recv into a local buffer.
            unsafe {
                libc::setsockopt(
                    rfd,
                    libc::SOL_SOCKET,
                    libc::SO_RCVTIMEO,
                    (&tv as *const libc::timeval).cast(),
                    std::mem::size_of::<libc::timeval>() as libc::socklen_t,
                );
                let mut b = [0u8; 8];
                let flags = if reader_sleeps { 0 } else { libc::MSG_DONTWAIT };
                while !s.load(Ordering::Relaxed) {
                    libc::recv(rfd, b.as_mut_ptr().cast(), b.len(), flags);
                }
            }
        });
        std::thread::sleep(std::time::Duration::from_millis(50));
        let (mut v, mut t) = (Vec::with_capacity(N), now());
        for _ in 0..N {
            pace(&mut t);
            let a = now();
            // SAFETY: a one-byte send on our own socket.
            unsafe { libc::send(fds[0], [0u8].as_ptr().cast(), 1, libc::MSG_DONTWAIT) };
            v.push(now() - a);
        }
        stop.store(true, Ordering::Relaxed);
        reader.join().unwrap();
        // SAFETY: closing the descriptors socketpair gave us.
        unsafe {
            libc::close(fds[0]);
            libc::close(fds[1]);
        }
        if reader_sleeps {
            print("Unix-datagram send to a thread asleep in recv (iceoryx2)", v);
        } else {
            print("Unix-datagram send to a thread polling (nobody to wake)", v);
        }
    }

    fn empty_syscall() {
        let (mut v, mut t) = (Vec::with_capacity(N), now());
        for _ in 0..N {
            pace(&mut t);
            let a = now();
            // SAFETY: getppid has no preconditions.
            unsafe { libc::getppid() };
            v.push(now() - a);
        }
        print("an empty system call (getppid)", v);
    }

    pub fn run() {
        // SAFETY: prctl(PR_SET_TIMERSLACK, 1) on this thread, as the plant does.
        unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
        println!("cost to the waker of one wake-up, {N} of each at 1 kHz:");
        empty_syscall();
        futex_wake_of_a_sleeper();
        datagram_send(true);
        datagram_send(false);
    }
}

fn main() {
    if std::env::args().any(|a| a == "--wake-cost") {
        wake_cost::run();
        return;
    }
    let ticks: u64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(10_000).max(1);
    let mode = if std::env::args().any(|a| a == "--spin") {
        Wait::Spin
    } else if std::env::args().any(|a| a == "--time-triggered") {
        Wait::TimeTriggered
    } else {
        Wait::Event
    };
    let short = 1_000.min(ticks);
    let (_, allocs_short, _) = run_once(short, mode);
    let (r, allocs_long, mut reactions) = run_once(ticks, mode);
    let l = r.lateness_ns.expect("realtime reports lateness");
    let w = r.work_ns;
    println!(
        "realtime loop: {} ticks at 1 kHz (Ts = 0.02 s simulated), fake controller in-process, {}",
        r.ticks,
        match mode {
            Wait::Event => "event-driven (sleeps in a Waiter)",
            Wait::Spin => "spinning (no listener)",
            Wait::TimeTriggered => "time-triggered (sleeps to the announced deadline, polls, Waiter as fallback)",
        }
    );
    println!(
        "tick wake-up lateness: p50 {:.2} us, p99 {:.2} us, p99.9 {:.2} us, max {:.2} us",
        us(l.p50),
        us(l.p99),
        us(l.p999),
        us(l.max)
    );
    let t = r.tick_ns.expect("realtime reports the whole tick");
    println!(
        "plant overhead per tick (whole tick: receive + step + send + notify + log row): p50 {:.2} us, p99 {:.2} us, \
         p99.9 {:.2} us, max {:.2} us, mean {:.2} us",
        us(t.p50),
        us(t.p99),
        us(t.p999),
        us(t.max),
        t.mean / 1e3
    );
    println!(
        "  wake-up to state sent and listeners woken (critical path): p50 {:.2} us, p99 {:.2} us",
        us(w.p50),
        us(w.p99)
    );
    if let Some(rs) = r.receive_step_ns {
        println!("  receive + step (before the send): p50 {:.2} us, p99 {:.2} us", us(rs.p50), us(rs.p99));
    }
    let n = r.notify_ns;
    println!(
        "  notify (wake the listeners; {:.2} listeners per state): p50 {:.2} us, p99 {:.2} us",
        r.listeners_notified as f64 / r.states_published.max(1) as f64,
        us(n.p50),
        us(n.p99)
    );
    println!(
        "drift of the last tick (wake-up − ideal epoch + N·period): {} ns; wall {:.3} s",
        r.drift_ns.unwrap_or(0),
        r.wall_s
    );
    println!(
        "misses {} of {} ({} late actions, {} outage episodes, {} safe-action ticks), invalid messages {}",
        r.misses,
        r.ticks,
        r.late_actions,
        r.outage_episodes,
        r.safe_action_ticks,
        r.invalid_messages.total()
    );
    reactions.sort_unstable();
    if !reactions.is_empty() {
        let q = |f: f64| us(reactions[((reactions.len() as f64 * f) as usize).min(reactions.len() - 1)]);
        println!(
            "state → action (fake controller, state publish → action sent; {} event trigger): p50 {:.2} us, \
             p99 {:.2} us, p99.9 {:.2} us, max {:.2} us ({} actions)",
            if cfg!(feature = "futex-event") { "futex" } else { "iceoryx2's datagram" },
            q(0.5),
            q(0.99),
            q(0.999),
            us(*reactions.last().unwrap_or(&0)),
            reactions.len()
        );
    }
    if ticks > short {
        let per_tick = (allocs_long as f64 - allocs_short as f64) / (ticks - short) as f64;
        println!(
            "plant-thread allocations: {allocs_short} for a {short}-tick run, {allocs_long} for {ticks} ticks \
             → {per_tick:.4} per tick"
        );
    }
}
