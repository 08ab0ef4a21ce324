//! One-way IPC latency, publish → receive, over real iceoryx2 shared memory, for the two ways the
//! controller can wait: busy-poll (`--spin`) and event wake-up (Listener). Prints p50/p99/p99.9/max
//! and the heap allocations per publish and per wait+receive. Receive and wait allocate nothing;
//! iceoryx2 0.10's `Publisher::loan_uninit` allocates one 48-byte `Rc` per loan
//! (`ChunkMutSharedState::new`), freed at send, which no public API avoids.
//!
//! Two threads in one process, each with its own node (ports are not `Send`); the stamps are
//! CLOCK_MONOTONIC, so the same figures hold across processes. The publisher sends a state every
//! `PERIOD` so the reader is idle (spinning or asleep) when it arrives.
//!
//! `cargo bench -p ipc --bench ipc_latency [--features futex-event]`
//! (optional argument: number of samples per mode, default 20000). The event's trigger is
//! iceoryx2's Unix-datagram socket, or a futex with the `futex-event` feature.

use ipc::{create_node, Namespace, Publisher, Subscriber, Topic, Waiter, Wake};
use ipc::{messages::SequenceTracker, messages::StateDims, messages::StateMsg};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

#[global_allocator]
static GLOBAL: testkit::CountingAllocator = testkit::CountingAllocator;

fn allocations() -> u64 {
    testkit::thread_allocations()
}

const PERIOD: Duration = Duration::from_micros(200);
const WARMUP: u64 = 200;
const DIMS: StateDims = StateDims { n: 2, ny: 1 };

#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Spin,
    Event,
}

struct Figures {
    latencies: Vec<u64>,
    /// Samples not measured: drained unread by `latest()` after a publisher burst (sleep overshoot).
    skipped: u64,
    wait_allocs: u64,
    publish_allocs: u64,
}

fn run(mode: Mode, samples: u64) -> Figures {
    let ns = Namespace::unique("bench").expect("namespace");
    let barrier = Arc::new(Barrier::new(2));
    let total = samples + WARMUP;

    let publisher_ns = ns.clone();
    let publisher_barrier = barrier.clone();
    let publisher = std::thread::spawn(move || {
        let (node, _) = create_node(&publisher_ns, "plant").expect("node");
        let publisher = Publisher::<StateMsg>::create(&node, &publisher_ns).expect("publisher");
        publisher_barrier.wait();
        // Connect to the subscriber before measuring.
        publisher.update_connections().expect("connections");
        std::thread::sleep(Duration::from_millis(20));
        let mut allocs = 0;
        let mut next = Instant::now();
        for k in 0..total {
            next = (next + PERIOD).max(Instant::now());
            while Instant::now() < next {
                std::thread::sleep(Duration::from_micros(20));
            }
            let before = allocations();
            let x = [k as f64 * 1e-3, 0.0];
            publisher.publish(k, |m| m.fill(k as f64, &x, &[0.0, 0.0], &[0.0], &x[..1])).expect("publish");
            if k >= WARMUP {
                allocs += allocations() - before;
            }
        }
        // Leave the last samples time to be read before the publisher goes away.
        std::thread::sleep(Duration::from_millis(100));
        allocs
    });

    let (node, _) = create_node(&ns, "controller").expect("node");
    let mut states =
        Subscriber::<StateMsg>::create(&node, &ns, 4, DIMS, SequenceTracker::allowing_restarts("state")).expect("sub");
    let mut waiter = match mode {
        Mode::Spin => Waiter::spin(),
        Mode::Event => Waiter::create(&node, &ns, Topic::State).expect("waiter"),
    };
    let mut latencies = Vec::with_capacity(samples as usize);
    barrier.wait();
    let mut wait_allocs = 0;
    let mut last = None;
    let deadline = Instant::now() + PERIOD * (total as u32) + Duration::from_secs(5);
    let mut measured = 0u64;
    loop {
        let before = allocations();
        let Some(_wake) = waiter.wait(Duration::from_millis(100)) else { break };
        let got = states.latest();
        let after = allocations();
        match got {
            Ok(Some(state)) => {
                let k = state.k();
                if k >= WARMUP {
                    latencies.push(state.latency_ns());
                    measured += 1;
                    wait_allocs += after - before;
                }
                last = Some(k);
                if k + 1 == total {
                    break;
                }
            }
            Ok(None) => {
                if matches!(_wake, Wake::Timeout) && Instant::now() > deadline {
                    break;
                }
            }
            Err(e) => panic!("receive: {e}"),
        }
    }
    let publish_allocs = publisher.join().expect("publisher thread");
    let _ = last;
    Figures { skipped: samples - measured, latencies, wait_allocs, publish_allocs }
}

/// In microseconds; NaN when nothing was measured.
fn percentile(sorted: &[u64], p: f64) -> f64 {
    support::stats::percentile(sorted, p).map_or(f64::NAN, |ns| ns as f64 / 1000.0)
}

fn main() {
    let samples: u64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(20_000);
    println!(
        "one-way latency publish -> receive, StateMsg ({} bytes), {samples} samples per mode, period {PERIOD:?}, \
         event trigger: {}",
        std::mem::size_of::<StateMsg>(),
        if cfg!(feature = "futex-event") { "futex" } else { "iceoryx2's Unix datagram" }
    );
    println!(
        "{:<14} {:>9} {:>9} {:>9} {:>9} {:>6} {:>14} {:>14}",
        "mode", "p50 us", "p99 us", "p99.9 us", "max us", "skipped", "allocs/publish", "allocs/receive"
    );
    for (name, mode) in [("busy-poll", Mode::Spin), ("event wake-up", Mode::Event)] {
        let mut f = run(mode, samples);
        f.latencies.sort_unstable();
        let n = f.latencies.len().max(1) as f64;
        println!(
            "{:<14} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>6} {:>14.3} {:>14.3}",
            name,
            percentile(&f.latencies, 0.5),
            percentile(&f.latencies, 0.99),
            percentile(&f.latencies, 0.999),
            percentile(&f.latencies, 1.0),
            f.skipped,
            f.publish_allocs as f64 / n,
            f.wait_allocs as f64 / n,
        );
    }
}
