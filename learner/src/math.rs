//! The float functions core lacks, so that the crate needs no std.
//!
//! `sqrt` is libm's, which is correctly rounded like the hardware instruction std uses (a test
//! compares them bit for bit). `hypot` is the platform's with the `std` feature, as std builds
//! always had it, and libm's without: the two differ in the last bit now and then, and the
//! solver's Givens rotations would carry that into its outputs.
//!
//! `dot` is the inner product of the hard loop's long rows (gains, state rows), summed so that
//! its additions overlap.

/// √x, correctly rounded.
#[inline(always)]
pub(crate) fn sqrt(x: f64) -> f64 {
    libm::sqrt(x)
}

/// √(x² + y²) without undue overflow or underflow.
#[inline(always)]
pub(crate) fn hypot(x: f64, y: f64) -> f64 {
    #[cfg(feature = "std")]
    {
        x.hypot(y)
    }
    #[cfg(not(feature = "std"))]
    {
        libm::hypot(x, y)
    }
}

/// a·b of two slices of equal length, with four independent partial sums, so that the additions
/// overlap instead of each waiting on the one before (a gain row of a process plant's policy
/// has a hundred entries).
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    if a.len() < 4 {
        // No chunk of four: the partial sums would only add their zeros to the chain.
        return a.iter().zip(b).fold(0.0, |acc, (x, y)| acc + x * y);
    }
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ar, br) = (a4.remainder(), b4.remainder());
    // Two pairs of lanes, each pair one vector register: written out so that the compiler
    // keeps each lane's sum in place rather than vectorizing across chunks and shuffling.
    let (mut lo, mut hi) = ([0.0f64; 2], [0.0f64; 2]);
    for (x, y) in a4.zip(b4) {
        lo = [lo[0] + x[0] * y[0], lo[1] + x[1] * y[1]];
        hi = [hi[0] + x[2] * y[2], hi[1] + x[3] * y[3]];
    }
    // Back into four lanes before the pairs are added: summing lo and hi directly let the
    // compiler return to the shuffling form (callgrind: a sixth more instructions in a gain row).
    let acc = [lo[0], lo[1], hi[0], hi[1]];
    let tail: f64 = ar.iter().zip(br).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift64: reproducible bit patterns over the whole f64 range.
    fn patterns(n: usize) -> impl Iterator<Item = f64> {
        let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
        (0..n).map(move |_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            f64::from_bits(s)
        })
    }

    #[test]
    fn dot_is_the_inner_product_at_every_length() {
        // Small integers: every partial sum is exact, so any order gives the same bits.
        for len in 0..=13 {
            let a: std::vec::Vec<f64> = (0..len).map(|i| (i as f64) - 3.0).collect();
            let b: std::vec::Vec<f64> = (0..len).map(|i| 2.0 * (i as f64) + 1.0).collect();
            let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert_eq!(dot(&a, &b), naive, "length {len}");
        }
    }

    #[test]
    fn dot_sums_four_lanes_in_order_then_pairs_then_the_tail() {
        // The order is part of the contract: the policy's outputs are the same bits in every
        // build only if every build adds in this order.
        let values: std::vec::Vec<f64> =
            patterns(4_000).map(|x| (x.to_bits() % 2_000_001) as f64 / 1e3 - 1e3).collect();
        for len in 4..=23 {
            for chunk in values.chunks_exact(2 * len).take(40) {
                let (a, b) = chunk.split_at(len);
                let mut lanes = [0.0f64; 4];
                let whole = len / 4 * 4;
                for i in 0..whole {
                    lanes[i % 4] += a[i] * b[i];
                }
                let tail: f64 = (whole..len).map(|i| a[i] * b[i]).sum();
                let expected = (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) + tail;
                assert_eq!(dot(a, b).to_bits(), expected.to_bits(), "length {len}");
            }
        }
    }

    #[test]
    fn sqrt_is_bit_identical_to_std() {
        for x in patterns(1_000_000).map(f64::abs).chain([0.0, -0.0, 1.0, 2.0, f64::MIN_POSITIVE, f64::MAX]) {
            assert_eq!(sqrt(x).to_bits(), x.sqrt().to_bits(), "sqrt({x:e})");
        }
        assert!(sqrt(-1.0).is_nan() && sqrt(f64::NAN).is_nan());
    }

    #[test]
    fn hypot_is_within_one_ulp_of_std() {
        let mut values = patterns(200_000).filter(|x| x.is_finite());
        while let (Some(x), Some(y)) = (values.next(), values.next()) {
            let (ours, theirs) = (hypot(x, y), x.hypot(y));
            let ulps = ours.to_bits().abs_diff(theirs.to_bits());
            assert!(ulps <= 1, "hypot({x:e}, {y:e}) = {ours:e}, std: {theirs:e}");
            assert!(libm::hypot(x, y).to_bits().abs_diff(theirs.to_bits()) <= 1);
        }
    }
}
