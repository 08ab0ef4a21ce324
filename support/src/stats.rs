//! A preallocated latency recorder: a log-linear histogram of nanoseconds with exact count,
//! minimum, maximum and mean.
//!
//! Built once (the only allocation, [`LatencyRecorder::BUCKETS`] counters), then
//! [`record`](LatencyRecorder::record) is O(1) and allocation-free, so the hard loop can record
//! every tick and report periodically. Percentiles are quantized to the histogram's buckets:
//! values below 2^[`PRECISION_BITS`] ns (256 ns) are exact, larger values are reported as the
//! upper end of their bucket, at most a factor 1 + 2^−([`PRECISION_BITS`] − 1) (0.8 %) above
//! the true sample and never above the exact maximum. That is the HdrHistogram trade: bounded
//! relative error, bounded memory, unbounded number of samples.
//!
//! Where the samples are kept anyway (benches, the analysis of a finished run), [`percentile`]
//! gives the exact figure of a sorted sample by the same nearest-rank rule, so a percentile
//! means the same wherever mimic prints one.

use serde::{Deserialize, Serialize};
use std::time::Duration;

/// log₂ of the number of exact (unit-width) buckets; above them every power of two is split into
/// 2^(PRECISION_BITS − 1) equal buckets.
pub const PRECISION_BITS: u32 = 8;
const EXACT: u64 = 1 << PRECISION_BITS;
const HALF: u64 = EXACT >> 1;

/// The bucket of `v`: unit-width below [`EXACT`], then log-linear.
#[inline]
fn bucket_of(v: u64) -> usize {
    if v < EXACT {
        return v as usize;
    }
    let msb = 63 - v.leading_zeros();
    // shift ≥ 1; mantissa = v >> shift lies in [HALF, EXACT).
    let shift = msb + 1 - PRECISION_BITS;
    let mantissa = v >> shift;
    (EXACT + u64::from(shift - 1) * HALF + (mantissa - HALF)) as usize
}

/// The largest value that falls in bucket `b`.
fn bucket_upper(b: usize) -> u64 {
    let b = b as u64;
    if b < EXACT {
        return b;
    }
    let shift = (b - EXACT) / HALF + 1;
    let mantissa = (b - EXACT) % HALF + HALF;
    // (mantissa + 1) << shift can reach 2^64 for the top bucket: saturate.
    ((mantissa + 1) << shift).wrapping_sub(1).max(mantissa << shift)
}

/// The 1-based nearest rank of the q-quantile among `n` samples: ⌈q·n⌉, at least 1. `q` is
/// clamped to [0, 1] and NaN is read as the median, so a bad `q` still names a sample.
#[inline]
fn nearest_rank(q: f64, n: u64) -> u64 {
    let q = if q.is_nan() { 0.5 } else { q.clamp(0.0, 1.0) };
    // ⌈q·N⌉ in f64 is exact enough: N < 2^53 in any realistic run.
    ((q * n as f64).ceil() as u64).clamp(1, n.max(1))
}

/// The q-quantile of an ascending `sorted` sample by nearest rank: the smallest value with at
/// least ⌈q·N⌉ samples at or below it (q = 0 gives the minimum, q = 1 the maximum; `q` is
/// clamped, NaN reads as 0.5). `None` when the sample is empty. The histogram's
/// [`LatencyRecorder::quantile`] follows the same rule on its buckets.
pub fn percentile<T: Copy>(sorted: &[T], q: f64) -> Option<T> {
    if sorted.is_empty() {
        return None;
    }
    let rank = nearest_rank(q, sorted.len() as u64);
    Some(sorted[(rank - 1) as usize])
}

/// Percentiles and moments of the recorded samples, in nanoseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample (exact).
    pub min_ns: u64,
    /// Median (nearest rank, bucket-quantized).
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Largest sample (exact).
    pub max_ns: u64,
    /// Arithmetic mean (exact up to f64 rounding).
    pub mean_ns: f64,
}

/// A fixed-size log-linear histogram of latencies in nanoseconds. See the module documentation.
///
/// # Memory allocation
/// [`LatencyRecorder::new`] allocates [`LatencyRecorder::BUCKETS`] `u64` counters (≈ 58 KiB);
/// nothing else allocates.
#[derive(Clone)]
pub struct LatencyRecorder {
    counts: Box<[u64]>,
    count: u64,
    /// Sum of samples; u128 so that even 2^64 samples of 2^64 ns cannot overflow.
    sum: u128,
    min: u64,
    max: u64,
}

impl std::fmt::Debug for LatencyRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LatencyRecorder").field("summary", &self.summary()).finish()
    }
}

impl Default for LatencyRecorder {
    fn default() -> Self {
        LatencyRecorder::new()
    }
}

impl LatencyRecorder {
    /// Number of buckets: 2^P unit buckets plus 2^(P−1) per remaining power of two up to 2^64.
    pub const BUCKETS: usize = (EXACT + (64 - PRECISION_BITS as u64) * HALF) as usize;

    /// An empty recorder. The only allocation.
    pub fn new() -> LatencyRecorder {
        LatencyRecorder { counts: vec![0; Self::BUCKETS].into_boxed_slice(), count: 0, sum: 0, min: u64::MAX, max: 0 }
    }

    /// The buckets that can be non-zero: those from the minimum's to the maximum's. Empty when
    /// nothing is recorded. Lets [`reset`](Self::reset) and [`merge`](Self::merge) touch a few
    /// KiB instead of the whole 58 KiB, which would evict the hard loop's working set.
    fn occupied(&self) -> std::ops::Range<usize> {
        if self.count == 0 {
            0..0
        } else {
            bucket_of(self.min)..bucket_of(self.max) + 1
        }
    }

    /// Forgets every sample (no allocation), e.g. at the start of a telemetry period. Touches
    /// only the occupied buckets.
    pub fn reset(&mut self) {
        let occupied = self.occupied();
        self.counts[occupied].fill(0);
        self.count = 0;
        self.sum = 0;
        self.min = u64::MAX;
        self.max = 0;
    }

    /// Records one sample of `ns` nanoseconds. O(1), allocation-free.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.counts[bucket_of(ns)] += 1;
        self.count += 1;
        self.sum += u128::from(ns);
        self.min = self.min.min(ns);
        self.max = self.max.max(ns);
    }

    /// Adds every sample of `other` to this recorder, as if each had been recorded here: a
    /// process records a telemetry window into a small recorder and merges it into the run's
    /// total at the window's end. Allocation-free; touches only `other`'s occupied buckets.
    pub fn merge(&mut self, other: &LatencyRecorder) {
        let occupied = other.occupied();
        for (mine, theirs) in self.counts[occupied.clone()].iter_mut().zip(&other.counts[occupied]) {
            *mine += *theirs;
        }
        self.count += other.count;
        self.sum += other.sum;
        self.min = self.min.min(other.min);
        self.max = self.max.max(other.max);
    }

    /// Records a duration (saturating at u64::MAX ns, ≈ 584 years).
    #[inline]
    pub fn record_duration(&mut self, d: Duration) {
        self.record(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
    }

    /// Number of samples recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Smallest sample, if any.
    pub fn min(&self) -> Option<u64> {
        (self.count > 0).then_some(self.min)
    }

    /// Largest sample, if any (exact, not quantized).
    pub fn max(&self) -> Option<u64> {
        (self.count > 0).then_some(self.max)
    }

    /// Mean of the samples, if any.
    pub fn mean(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum as f64 / self.count as f64)
    }

    /// The q-quantile by nearest rank: the smallest recorded value v with at least ⌈q·N⌉ samples
    /// ≤ v (rank at least 1), reported as the upper end of v's bucket but within [min, max].
    /// `q` is clamped to [0, 1]; q = 0 gives the minimum and q = 1 the maximum. `None` when empty.
    pub fn quantile(&self, q: f64) -> Option<u64> {
        if self.count == 0 {
            return None;
        }
        let rank = nearest_rank(q, self.count);
        let mut seen = 0;
        let occupied = self.occupied();
        for (b, &c) in self.counts[occupied.clone()].iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Some(bucket_upper(occupied.start + b).clamp(self.min, self.max));
            }
        }
        Some(self.max)
    }

    /// `n=… p50=…us p99=…us p99.9=…us max=…us mean=…us`, for logs and bench output (formats, so
    /// never call it in a hard loop).
    pub fn summary_us(&self) -> String {
        let s = self.summary();
        let us = |v: u64| v as f64 / 1e3;
        format!(
            "n={} p50={:.2}us p99={:.2}us p99.9={:.2}us max={:.2}us mean={:.2}us",
            s.count,
            us(s.p50_ns),
            us(s.p99_ns),
            us(s.p999_ns),
            us(s.max_ns),
            s.mean_ns / 1e3
        )
    }

    /// Count, min, p50, p99, p99.9, max and mean; zeros when empty.
    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            count: self.count,
            min_ns: self.min().unwrap_or(0),
            p50_ns: self.quantile(0.5).unwrap_or(0),
            p99_ns: self.quantile(0.99).unwrap_or(0),
            p999_ns: self.quantile(0.999).unwrap_or(0),
            max_ns: self.max().unwrap_or(0),
            mean_ns: self.mean().unwrap_or(0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_percentile_of_a_sorted_sample_is_the_nearest_rank() {
        let v: Vec<u64> = (1..=100).collect();
        assert_eq!(percentile(&v, 0.5), Some(50));
        assert_eq!(percentile(&v, 0.99), Some(99));
        assert_eq!(percentile(&v, 0.995), Some(100));
        assert_eq!(percentile(&v, 0.0), Some(1));
        assert_eq!(percentile(&v, 1.0), Some(100));
        // Out of range and NaN still name a sample, as the histogram does.
        assert_eq!(percentile(&v, -1.0), Some(1));
        assert_eq!(percentile(&v, 7.0), Some(100));
        assert_eq!(percentile(&v, f64::NAN), Some(50));
        assert_eq!(percentile(&[2.5f64], 0.999), Some(2.5));
        assert_eq!(percentile::<f64>(&[], 0.5), None);
    }

    /// A deterministic spread over many magnitudes (xorshift, no rand dependency).
    fn samples(n: usize, seed: u64) -> Vec<u64> {
        let mut x = seed;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                // Log-uniform-ish: up to ~2^30 ns with many small values, like latencies with a tail.
                let bits = x % 31;
                (x >> 33) & ((1u64 << bits) - 1)
            })
            .collect()
    }

    #[test]
    fn buckets_are_contiguous_and_cover_every_u64() {
        assert_eq!(bucket_of(0), 0);
        assert_eq!(bucket_of(EXACT - 1), (EXACT - 1) as usize);
        assert_eq!(bucket_of(EXACT), EXACT as usize);
        assert_eq!(bucket_of(u64::MAX), LatencyRecorder::BUCKETS - 1);
        assert_eq!(bucket_upper(LatencyRecorder::BUCKETS - 1), u64::MAX);
        for b in 0..LatencyRecorder::BUCKETS - 1 {
            let hi = bucket_upper(b);
            assert_eq!(bucket_of(hi), b, "upper end of bucket {b}");
            assert_eq!(bucket_of(hi + 1), b + 1, "next value after bucket {b}");
        }
    }

    #[test]
    fn percentiles_match_a_sorted_array_within_the_bucket_precision() {
        for (n, seed) in [(1, 1), (7, 2), (1000, 3), (100_000, 4)] {
            let data = samples(n, seed);
            let mut rec = LatencyRecorder::new();
            for &v in &data {
                rec.record(v);
            }
            let mut sorted = data.clone();
            sorted.sort_unstable();
            for q in [0.0, 0.001, 0.1, 0.5, 0.9, 0.99, 0.999, 1.0] {
                let exact = percentile(&sorted, q).unwrap();
                let got = rec.quantile(q).unwrap();
                assert!(got >= exact, "n={n} q={q}: {got} < {exact}");
                let bound = exact + exact / HALF;
                assert!(got <= bound, "n={n} q={q}: {got} > {bound} (exact {exact})");
                if exact < EXACT {
                    assert_eq!(got, exact, "n={n} q={q}: small values are exact");
                }
            }
            assert_eq!(rec.max(), sorted.last().copied());
            assert_eq!(rec.min(), sorted.first().copied());
            assert_eq!(rec.quantile(1.0), sorted.last().copied());
            let mean = data.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
            assert!((rec.mean().unwrap() - mean).abs() <= 1e-9 * mean.max(1.0));
            assert_eq!(rec.count(), n as u64);
        }
    }

    #[test]
    fn summary_reports_exact_max_and_the_named_percentiles() {
        let mut rec = LatencyRecorder::new();
        for v in 1..=1000u64 {
            rec.record(v);
        }
        let s = rec.summary();
        assert_eq!((s.count, s.min_ns, s.max_ns), (1000, 1, 1000));
        // 500 lies in a bucket of width 2 (256..512 split in 128), 990 and 999 in buckets of
        // width 4 (512..1024): the upper ends are reported.
        assert_eq!(s.p50_ns, 501);
        assert_eq!(s.p99_ns, 991);
        assert_eq!(s.p999_ns, 999);
        assert!((s.mean_ns - 500.5).abs() < 1e-12);
    }

    #[test]
    fn an_empty_recorder_reports_nothing_and_reset_empties() {
        let mut rec = LatencyRecorder::new();
        assert_eq!(rec.quantile(0.5), None);
        assert_eq!(rec.summary().count, 0);
        rec.record(123_456);
        rec.record_duration(Duration::from_micros(2));
        assert_eq!(rec.count(), 2);
        assert_eq!(rec.max(), Some(123_456));
        assert_eq!(rec.min(), Some(2000));
        rec.reset();
        assert_eq!(rec.count(), 0);
        assert_eq!(rec.max(), None);
    }

    #[test]
    fn merging_windows_equals_recording_everything_in_one() {
        let all = samples(20_000, 7);
        let mut total = LatencyRecorder::new();
        let mut reference = LatencyRecorder::new();
        let mut window = LatencyRecorder::new();
        for chunk in all.chunks(1_500) {
            for &v in chunk {
                window.record(v);
                reference.record(v);
            }
            total.merge(&window);
            window.reset();
            assert_eq!(window.count(), 0);
            assert!(window.counts.iter().all(|&c| c == 0), "reset clears every bucket it used");
        }
        assert_eq!(total.counts, reference.counts);
        assert_eq!(total.summary(), reference.summary());
        // Merging an empty recorder changes nothing.
        total.merge(&LatencyRecorder::new());
        assert_eq!(total.summary(), reference.summary());
    }

    #[test]
    fn extreme_values_do_not_overflow() {
        let mut rec = LatencyRecorder::new();
        rec.record(u64::MAX);
        rec.record(u64::MAX);
        rec.record(0);
        assert_eq!(rec.quantile(1.0), Some(u64::MAX));
        assert_eq!(rec.quantile(0.0), Some(0));
        assert!(rec.mean().unwrap() > 1e19);
    }
}
