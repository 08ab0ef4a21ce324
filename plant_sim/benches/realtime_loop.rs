//! The realtime loop of `plant_sim run` at 1 kHz against an in-process fake controller (its own
//! thread and iceoryx2 node, answering u = 7 − 20·x0 on each state's wake-up), printing the
//! tick wake-up lateness, the plant's work per tick (receive + step + publish), the drift of the
//! last tick, misses, and the allocations the plant thread made per tick.
//!
//! A program that prints figures, not a test:
//! `cargo bench -p plant_sim --bench realtime_loop -- [TICKS]` (default 10 000 = 10 s).

use plant_sim::run::{run, RunOptions, RunReport};
use shared::config::RunMode;
use shared::ipc::{create_node, Namespace, Publisher, Subscriber, Topic, Waiter};
use shared::messages::{ActionMsg, SequenceTracker, StateDims, StateMsg};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Counts allocations per thread.
struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the counter is a thread-local Cell with const init
// (no allocation, no lazy initialization on access).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(Cell::get)
}

fn fake_controller(ns: Namespace, stop: Arc<AtomicBool>, ready: std::sync::mpsc::Sender<()>) {
    let (node, _) = create_node(&ns, "controller").expect("controller node");
    let dims = StateDims { n: 2, ny: 1 };
    let mut states = Subscriber::<StateMsg>::create(&node, &ns, 4, dims, SequenceTracker::allowing_restarts("state"))
        .expect("state subscriber");
    let mut waiter = Waiter::create(&node, &ns, Topic::State).expect("state waiter");
    let actions = Publisher::<ActionMsg>::create(&node, &ns).expect("action publisher");
    let _ = ready.send(());
    while !stop.load(Ordering::Relaxed) {
        if waiter.wait(Duration::from_millis(20)).is_none() {
            break;
        }
        while let Ok(Some(state)) = states.latest() {
            let u = 7.0 - 20.0 * state.x()[0];
            let (k, publish_ns) = (state.header.sequence, state.header.publish_ns);
            let _ = actions.publish(k, |a| {
                a.state_publish_ns = publish_ns;
                a.set_u(&[u])
            });
        }
    }
}

fn run_once(ticks: u64) -> (RunReport, u64) {
    let ns = Namespace::unique("bench-rt").expect("namespace");
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel();
    let controller = {
        let (ns, stop) = (ns.clone(), stop.clone());
        std::thread::spawn(move || fake_controller(ns, stop, tx))
    };
    if rx.recv_timeout(Duration::from_secs(30)).is_err() {
        eprintln!("realtime_loop: the fake controller did not start");
        std::process::exit(1);
    }
    // Default plant (Ts = 0.02 s) paced at 1 kHz: `ticks` samples are ticks·Ts simulated seconds.
    let opts = RunOptions {
        namespace: Some(ns.to_string()),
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
    let _ = controller.join();
    (report, plant_allocs)
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

fn main() {
    let ticks: u64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(10_000).max(1);
    let short = 1_000.min(ticks);
    let (_, allocs_short) = run_once(short);
    let (r, allocs_long) = run_once(ticks);
    let l = r.lateness_ns.expect("realtime reports lateness");
    let w = r.work_ns;
    println!("realtime loop: {} ticks at 1 kHz (Ts = 0.02 s simulated), fake controller in-process", r.ticks);
    println!(
        "tick wake-up lateness: p50 {:.2} us, p99 {:.2} us, p99.9 {:.2} us, max {:.2} us",
        us(l.p50),
        us(l.p99),
        us(l.p999),
        us(l.max)
    );
    println!(
        "plant work per tick (receive + step + publish): p50 {:.2} us, p99 {:.2} us, p99.9 {:.2} us, max {:.2} us, mean {:.2} us",
        us(w.p50),
        us(w.p99),
        us(w.p999),
        us(w.max),
        w.mean / 1e3
    );
    if let Some(rs) = r.receive_step_ns {
        println!(
            "  of which receive + step (before the publish): p50 {:.2} us, p99 {:.2} us; the publish (loan, send, \
             event notify syscall) is the rest",
            us(rs.p50),
            us(rs.p99)
        );
    }
    println!(
        "drift of the last tick (wake-up − ideal epoch + N·period): {} ns; wall {:.3} s",
        r.drift_ns.unwrap_or(0),
        r.wall_s
    );
    println!(
        "misses {} of {} ({} late actions, {} outage episodes, {} safe-action ticks), invalid messages {}",
        r.misses, r.ticks, r.late_actions, r.outage_episodes, r.safe_action_ticks, r.invalid_messages["total"]
    );
    if ticks > short {
        let per_tick = (allocs_long as f64 - allocs_short as f64) / (ticks - short) as f64;
        println!(
            "plant-thread allocations: {allocs_short} for a {short}-tick run, {allocs_long} for {ticks} ticks \
             → {per_tick:.4} per tick"
        );
    }
}
