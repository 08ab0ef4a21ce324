//! The float functions core lacks, so that the crate needs no std.
//!
//! `sqrt` is libm's, which is correctly rounded like the hardware instruction std uses (a test
//! compares them bit for bit). `hypot` is the platform's with the `std` feature, as std builds
//! always had it, and libm's without: the two differ in the last bit now and then, and the
//! solver's Givens rotations would carry that into its outputs.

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
