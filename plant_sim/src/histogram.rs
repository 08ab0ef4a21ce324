//! A preallocated latency histogram: log-linear buckets (64 per power of two, ≤ 1.6 % relative
//! bucket width, exact below 64 ns) over the whole u64 range of nanoseconds. Recording is O(1)
//! and never allocates; the one allocation is in [`LatencyHistogram::new`] (3776 counters).

/// Sub-buckets per power of two, as a bit count.
const SUB_BITS: u32 = 6;
const SUB: u64 = 1 << SUB_BITS;
/// Buckets: 64 exact ones below 64, then 64 per binary exponent 6..=63.
const BUCKETS: usize = (SUB + (64 - SUB_BITS as u64) * SUB) as usize;

/// Counts of nanosecond values with min, max and mean.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    counts: Vec<u64>,
    count: u64,
    sum: u128,
    min: u64,
    max: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

fn bucket_of(v: u64) -> usize {
    if v < SUB {
        return v as usize;
    }
    let e = 63 - v.leading_zeros(); // ≥ SUB_BITS
    let sub = (v >> (e - SUB_BITS)) - SUB;
    (SUB + u64::from(e - SUB_BITS) * SUB + sub) as usize
}

/// The smallest value of bucket `i`.
fn bucket_low(i: usize) -> u64 {
    let i = i as u64;
    if i < SUB {
        return i;
    }
    let e = (i - SUB) / SUB + u64::from(SUB_BITS);
    let sub = (i - SUB) % SUB;
    (SUB + sub) << (e - u64::from(SUB_BITS))
}

impl LatencyHistogram {
    /// An empty histogram (allocates its counters once).
    pub fn new() -> LatencyHistogram {
        LatencyHistogram { counts: vec![0; BUCKETS], count: 0, sum: 0, min: u64::MAX, max: 0 }
    }

    /// Records one value in nanoseconds. No allocation.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.counts[bucket_of(ns)] += 1;
        self.count += 1;
        self.sum += u128::from(ns);
        self.min = self.min.min(ns);
        self.max = self.max.max(ns);
    }

    /// Forgets every value.
    pub fn clear(&mut self) {
        self.counts.fill(0);
        self.count = 0;
        self.sum = 0;
        self.min = u64::MAX;
        self.max = 0;
    }

    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Smallest value (0 when empty).
    pub fn min(&self) -> u64 {
        if self.count == 0 {
            0
        } else {
            self.min
        }
    }

    /// Largest value, exact (0 when empty).
    pub fn max(&self) -> u64 {
        self.max
    }

    /// Mean, exact (0 when empty).
    pub fn mean(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum as f64 / self.count as f64
        }
    }

    /// The q-quantile (0 ≤ q ≤ 1): the upper edge of the bucket holding the ⌈q·count⌉-th
    /// smallest value, capped at the exact maximum, so it is never below the true quantile and
    /// at most 1.6 % above it. 0 when empty; q outside [0, 1] is clamped.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let q = if q.is_nan() { 1.0 } else { q.clamp(0.0, 1.0) };
        let rank = ((q * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let upper = if i + 1 < BUCKETS { bucket_low(i + 1) - 1 } else { u64::MAX };
                return upper.min(self.max).max(self.min);
            }
        }
        self.max
    }

    /// `p50 … p99 … p99.9 … max` in microseconds, for reports.
    pub fn summary_us(&self) -> String {
        let us = |v: u64| v as f64 / 1e3;
        format!(
            "n={} p50={:.2}us p99={:.2}us p99.9={:.2}us max={:.2}us mean={:.2}us",
            self.count,
            us(self.quantile(0.5)),
            us(self.quantile(0.99)),
            us(self.quantile(0.999)),
            us(self.max),
            self.mean() / 1e3
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_tile_the_range_without_gaps() {
        for i in 0..BUCKETS - 1 {
            assert_eq!(bucket_of(bucket_low(i)), i);
            assert_eq!(bucket_of(bucket_low(i + 1) - 1), i, "bucket {i}");
            assert!(bucket_low(i + 1) > bucket_low(i));
        }
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
    }

    #[test]
    fn quantiles_are_within_a_bucket_of_the_truth() {
        let mut h = LatencyHistogram::new();
        for v in 1..=100_000u64 {
            h.record(v * 10);
        }
        for (q, exact) in [(0.5, 500_000u64), (0.99, 990_000), (0.999, 999_000)] {
            let got = h.quantile(q);
            assert!(got >= exact && (got - exact) as f64 <= 0.016 * exact as f64, "q={q}: {got} vs {exact}");
        }
        assert_eq!(h.quantile(1.0), 1_000_000);
        assert_eq!(h.max(), 1_000_000);
        assert_eq!(h.min(), 10);
        assert!((h.mean() - 500_005.0).abs() < 1e-6);
        h.clear();
        assert_eq!((h.count(), h.quantile(0.5), h.max()), (0, 0, 0));
    }
}
