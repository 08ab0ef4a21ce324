//! What the controller's pool allocator costs against the system allocator (glibc malloc), per
//! allocation-and-free of the block iceoryx2 makes per published action (48 bytes) and of a
//! port connection's 512-byte and 4 KiB blocks: the same `Box` made and dropped in a loop on one
//! thread, inside a tick (pool) and outside (system), with percentiles over batches of 1 000.
//!
//! A program that prints figures, not a test: `cargo bench -p controller --bench pool_alloc`.

use controller::alloc::{self, TickAllocator, TickGuard};
use std::hint::black_box;
use std::time::Instant;
use support::stats::percentile;

#[global_allocator]
static ALLOCATOR: TickAllocator = TickAllocator;

const BATCH: usize = 1_000;
const BATCHES: usize = 2_000;

/// Nanoseconds per allocation-and-free of `bytes`, one figure per batch.
fn per_op_ns(bytes: usize, in_tick: bool) -> Vec<f64> {
    let mut out = Vec::with_capacity(BATCHES);
    for _ in 0..BATCHES {
        let guard = in_tick.then(TickGuard::enter);
        let start = Instant::now();
        for _ in 0..BATCH {
            let block: Box<[u8]> = black_box(vec![0u8; bytes].into_boxed_slice());
            drop(black_box(block));
        }
        let ns = start.elapsed().as_nanos() as f64 / BATCH as f64;
        drop(guard);
        out.push(ns);
    }
    out
}

fn main() {
    alloc::init_pool();
    println!("pool_alloc: ns per allocation and free, over {BATCHES} batches of {BATCH}");
    println!("{:>8} {:>8} {:>8} {:>8} {:>8}", "bytes", "from", "p50", "p99", "max");
    for bytes in [48usize, 512, 4096] {
        for (from, in_tick) in [("system", false), ("pool", true)] {
            let mut ns = per_op_ns(bytes, in_tick);
            ns.sort_by(f64::total_cmp);
            let q = |q| percentile(&ns, q).expect("batches were timed");
            println!("{bytes:>8} {from:>8} {:>8.1} {:>8.1} {:>8.1}", q(0.5), q(0.99), q(1.0));
        }
    }
    let system_in_ticks = alloc::tick_system_allocations();
    println!("allocations in ticks that reached the system allocator: {system_in_ticks}");
    if system_in_ticks != 0 {
        eprintln!("pool_alloc: the pool did not serve every allocation inside a tick");
        std::process::exit(1);
    }
}
