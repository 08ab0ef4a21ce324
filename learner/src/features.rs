//! The feature map of Section IV: s = [x; x − x_r; x_r].
//!
//! With n states, n_s = 3n. The first n features are the state itself, which is what the
//! state-constraint rows of [`crate::constraints`] read.

/// Feature dimension for n states.
pub const fn feature_dim(n: usize) -> usize {
    3 * n
}

/// Writes s = [x; x − x_r; x_r] into `s` (length ≥ 3n). Allocation-free.
///
/// # Panics
/// When `x_r` is shorter than `x` or `s` shorter than 3·len(x): a set-up mistake, never a
/// run-time input (dimensions are validated before the loop starts).
#[inline]
pub fn write_features(x: &[f64], x_r: &[f64], s: &mut [f64]) {
    let n = x.len();
    let (head, rest) = s.split_at_mut(n);
    let (err, tail) = rest.split_at_mut(n);
    for i in 0..n {
        head[i] = x[i];
        err[i] = x[i] - x_r[i];
        tail[i] = x_r[i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_stack_state_error_and_reference() {
        let mut s = [0.0; 6];
        write_features(&[0.1, -0.2], &[0.2, 0.0], &mut s);
        assert_eq!(s, [0.1, -0.2, 0.1 - 0.2, -0.2, 0.2, 0.0]);
        assert_eq!(feature_dim(2), 6);
    }
}
