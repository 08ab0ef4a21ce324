//! The numbers of `mimic reproduce` from the runs' logs: the input error at given times, the
//! first time it stays below a threshold, RMS tracking error over a window, percentiles.
//!
//! Every function takes a time axis and values of the same length. Missing values (NaN, as the
//! logs write an empty cell when an action or the expert's solve is missing) are skipped, never
//! treated as zero: a curve with a gap is not "below" anything during the gap, it is unknown.

/// The value at the finite sample nearest to `at`, if one lies within `tolerance` seconds.
pub fn value_at(t: &[f64], v: &[f64], at: f64, tolerance: f64) -> Option<f64> {
    t.iter()
        .zip(v)
        .filter(|(ti, vi)| ti.is_finite() && vi.is_finite())
        .map(|(ti, vi)| ((ti - at).abs(), *vi))
        .filter(|(d, _)| *d <= tolerance)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, vi)| vi)
}

/// The first time from which every finite value is below `threshold` to the end of the run:
/// the sample after the last one at or above it (the first sample when none is). `None` when the
/// last finite value is not below, or there are no finite values.
pub fn first_time_staying_below(t: &[f64], v: &[f64], threshold: f64) -> Option<f64> {
    let finite: Vec<(f64, f64)> = t.iter().zip(v).filter(|(_, vi)| vi.is_finite()).map(|(a, b)| (*a, *b)).collect();
    match finite.iter().rposition(|(_, vi)| *vi >= threshold) {
        None => finite.first().map(|(ti, _)| *ti),
        Some(i) => finite.get(i + 1).map(|(ti, _)| *ti),
    }
}

/// The largest finite value at times ≥ `from`.
pub fn max_from(t: &[f64], v: &[f64], from: f64) -> Option<f64> {
    t.iter().zip(v).filter(|(ti, vi)| **ti >= from && vi.is_finite()).map(|(_, vi)| *vi).reduce(f64::max)
}

/// Root mean square of the finite values at times in `[from, to]`.
pub fn rms_between(t: &[f64], v: &[f64], from: f64, to: f64) -> Option<f64> {
    let inside: Vec<f64> =
        t.iter().zip(v).filter(|(ti, vi)| (from..=to).contains(*ti) && vi.is_finite()).map(|(_, vi)| *vi).collect();
    (!inside.is_empty()).then(|| (inside.iter().map(|x| x * x).sum::<f64>() / inside.len() as f64).sqrt())
}

/// The q-quantile (0 ≤ q ≤ 1, nearest rank) of the finite values.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    let mut sorted: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    support::stats::percentile(&sorted, q)
}

/// Share of the finite inputs within `tolerance` of a bound of the box `[lo, hi]`.
pub fn saturated_share(u: &[f64], lo: f64, hi: f64, tolerance: f64) -> f64 {
    let finite: Vec<f64> = u.iter().copied().filter(|x| x.is_finite()).collect();
    if finite.is_empty() {
        return 0.0;
    }
    finite.iter().filter(|&&x| x <= lo + tolerance || x >= hi - tolerance).count() as f64 / finite.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    const NAN: f64 = f64::NAN;

    #[test]
    fn value_at_takes_the_nearest_finite_sample_within_the_tolerance() {
        let t = [0.0, 0.02, 0.04, 0.06];
        let v = [1.0, NAN, 3.0, 4.0];
        assert_eq!(value_at(&t, &v, 0.041, 0.03), Some(3.0));
        // The nearest sample is missing: the next nearest finite one within the tolerance.
        assert_eq!(value_at(&t, &v, 0.02, 0.03), Some(1.0));
        assert_eq!(value_at(&t, &v, 0.02, 0.01), None);
        // The end of a run: 200 s is one sample period after the last sample.
        assert_eq!(value_at(&t, &v, 0.08, 0.03), Some(4.0));
        assert_eq!(value_at(&t, &v, 10.0, 0.03), None);
    }

    #[test]
    fn staying_below_starts_after_the_last_excursion() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0];
        assert_eq!(first_time_staying_below(&t, &[5.0, 0.1, 2.0, 0.1, 0.1], 1.0), Some(3.0));
        assert_eq!(first_time_staying_below(&t, &[0.5, 0.1, 0.2, 0.1, 0.1], 1.0), Some(0.0));
        assert_eq!(first_time_staying_below(&t, &[0.5, 0.1, 0.2, 0.1, 3.0], 1.0), None, "ends above");
        // Equal to the threshold is not below.
        assert_eq!(first_time_staying_below(&t, &[5.0, 0.1, 0.1, 1.0, 0.1], 1.0), Some(4.0));
        // A missing value does not count as below or above: the time is that of the next finite one.
        assert_eq!(first_time_staying_below(&t, &[5.0, 5.0, NAN, 0.1, 0.1], 1.0), Some(3.0));
        assert_eq!(first_time_staying_below(&t, &[NAN; 5], 1.0), None);
    }

    #[test]
    fn max_and_rms_over_windows_skip_missing_values() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let v = [10.0, 3.0, NAN, -4.0];
        assert_eq!(max_from(&t, &v, 1.0), Some(3.0));
        assert_eq!(max_from(&t, &v, 5.0), None);
        let rms = rms_between(&t, &v, 1.0, 3.0).unwrap();
        assert!((rms - (12.5f64).sqrt()).abs() < 1e-12);
        assert_eq!(rms_between(&t, &v, 4.0, 5.0), None);
    }

    #[test]
    fn quantiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), Some(50.0));
        assert_eq!(quantile(&v, 0.99), Some(99.0));
        assert_eq!(quantile(&v, 1.0), Some(100.0));
        assert_eq!(quantile(&v, 0.0), Some(1.0));
        assert_eq!(quantile(&[NAN], 0.5), None);
    }

    #[test]
    fn saturation_counts_inputs_at_either_bound() {
        let u = [24.0, -23.99999, 0.0, 5.0, NAN];
        assert_eq!(saturated_share(&u, -24.0, 24.0, 1e-4), 0.5);
        assert_eq!(saturated_share(&[], -24.0, 24.0, 1e-4), 0.0);
    }
}
