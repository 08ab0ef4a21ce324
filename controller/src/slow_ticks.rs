//! The log of slow ticks: every tick whose compute time exceeded the target, with its
//! CLOCK_MONOTONIC stamps, so that each can be matched against a kernel trace of the same run
//! (`ftrace` with `trace_clock` = `mono` uses the same clock) and told apart: an interrupt or
//! a preemption inside the compute window is the host's; a solve that took more iterations is
//! ours.
//!
//! The log is preallocated at start ([`SlowTicks::new`]); recording in the tick is a compare
//! and, for a slow tick, a few stores. Once it is full, later slow ticks are only counted.

use serde::{Deserialize, Serialize};

/// A tick whose compute time exceeded the threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SlowTick {
    /// The state's step number.
    pub k: u64,
    /// CLOCK_MONOTONIC ns at the start of the compute window (features formed, QP solved).
    pub start_ns: u64,
    /// The compute window's length.
    pub compute_ns: u64,
    /// The solver's iterations in this tick (rows added plus dropped): a slow tick with the
    /// usual number of iterations lost its time elsewhere.
    pub iterations: u32,
    /// Whether the solve was rehearsed just before the state came (its caches warm).
    pub rehearsed: bool,
}

/// The slow ticks of a run (see the module documentation).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SlowTicks {
    /// A tick is slow when its compute time is above this.
    pub threshold_ns: u64,
    /// Slow ticks seen, also those no longer kept.
    pub count: u64,
    /// The first ones, in tick order (at most the capacity given at start).
    pub kept: Vec<SlowTick>,
}

impl SlowTicks {
    /// An empty log that keeps up to `capacity` slow ticks; allocates them now.
    pub fn new(threshold_ns: u64, capacity: usize) -> Self {
        Self { threshold_ns, count: 0, kept: Vec::with_capacity(capacity) }
    }

    /// Notes the tick if it was slow. Never allocates: a full log only counts.
    pub fn record(&mut self, tick: SlowTick) {
        if tick.compute_ns <= self.threshold_ns {
            return;
        }
        self.count += 1;
        if self.kept.len() < self.kept.capacity() {
            self.kept.push(tick);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(k: u64, compute_ns: u64) -> SlowTick {
        SlowTick { k, start_ns: 1_000 * k, compute_ns, iterations: 2, rehearsed: true }
    }

    #[test]
    fn only_ticks_above_the_threshold_are_logged() {
        let mut log = SlowTicks::new(2_000, 8);
        for (k, ns) in [(1, 1_200), (2, 2_000), (3, 2_001), (4, 24_000)] {
            log.record(tick(k, ns));
        }
        assert_eq!(log.count, 2);
        assert_eq!(log.kept, vec![tick(3, 2_001), tick(4, 24_000)]);
    }

    #[test]
    fn a_full_log_keeps_the_first_ones_counts_the_rest_and_does_not_grow() {
        let mut log = SlowTicks::new(2_000, 3);
        let capacity = log.kept.capacity();
        for k in 0..10 {
            log.record(tick(k, 5_000));
        }
        assert_eq!(log.count, 10);
        assert_eq!(log.kept.iter().map(|t| t.k).collect::<Vec<_>>(), vec![0, 1, 2]);
        assert_eq!(log.kept.capacity(), capacity, "the tick must never reallocate it");
    }
}
