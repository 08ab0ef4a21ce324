//! The matrix exponential, nalgebra's, behind the checks a model built from a configuration
//! needs, and the exact zero-order-hold discretization built on it.

use nalgebra::DMatrix;

/// Why a matrix exponential could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExpmError {
    /// The matrix is not square.
    #[error("the matrix is {rows}×{cols}, not square")]
    NotSquare {
        /// Rows.
        rows: usize,
        /// Columns.
        cols: usize,
    },
    /// An entry is NaN or infinite.
    #[error("entry ({row}, {col}) is {value}, not finite")]
    NotFinite {
        /// Row of the entry.
        row: usize,
        /// Column of the entry.
        col: usize,
        /// The value.
        value: f64,
    },
    /// The result overflowed (‖A‖ far too large for e^A to be representable).
    #[error("e^A overflows: the 1-norm of A is {norm}")]
    Overflow {
        /// ‖A‖₁.
        norm: f64,
    },
}

/// The largest ‖A‖₁ handed to nalgebra as it is: its choice of scaling bounds a high power of
/// |A|, which overflows f64 for huge norms and then asks for more squarings than a u64 counts.
/// Larger matrices are scaled down by a power of two first (exactly) and squared back, as
/// scaling and squaring does anyway.
const MAX_NORM_AS_GIVEN: f64 = 1048576.0;

/// The 1-norm (largest absolute column sum).
pub fn norm1(a: &DMatrix<f64>) -> f64 {
    a.column_iter().map(|c| c.iter().map(|v| v.abs()).sum::<f64>()).fold(0.0, f64::max)
}

/// e^A by nalgebra's scaling and squaring with Padé approximants, which panics on what this
/// refuses.
///
/// # Errors
/// [`ExpmError`] when A is not square, has a non-finite entry, or e^A overflows.
pub fn expm(a: &DMatrix<f64>) -> Result<DMatrix<f64>, ExpmError> {
    let (n, cols) = a.shape();
    if n != cols {
        return Err(ExpmError::NotSquare { rows: n, cols });
    }
    for (j, col) in a.column_iter().enumerate() {
        for (i, &v) in col.iter().enumerate() {
            if !v.is_finite() {
                return Err(ExpmError::NotFinite { row: i, col: j, value: v });
            }
        }
    }
    if n == 0 {
        return Ok(DMatrix::zeros(0, 0));
    }
    let norm = norm1(a);
    let s = if norm > MAX_NORM_AS_GIVEN { (norm / MAX_NORM_AS_GIVEN).log2().ceil() as i32 } else { 0 };
    if s > 1000 {
        return Err(ExpmError::Overflow { norm });
    }
    let mut r = if s == 0 { a.exp() } else { (a * 2f64.powi(-s)).exp() };
    for _ in 0..s {
        r = &r * &r;
    }
    if r.iter().any(|v| !v.is_finite()) {
        return Err(ExpmError::Overflow { norm });
    }
    Ok(r)
}

/// Exact zero-order-hold discretization of ẋ = A x + B u at period `ts`:
/// A_d = e^{A ts}, B_d = ∫₀^{ts} e^{Aτ} dτ B, both read from one exponential of the augmented
/// matrix [[A, B], [0, 0]]·ts (Van Loan 1978). Exact also for singular A (integrators).
///
/// # Errors
/// [`ExpmError`] when A is not square, B has the wrong number of rows, an entry is not
/// finite, or the exponential overflows.
pub fn zoh(a: &DMatrix<f64>, b: &DMatrix<f64>, ts: f64) -> Result<(DMatrix<f64>, DMatrix<f64>), ExpmError> {
    let (n, cols) = a.shape();
    if n != cols {
        return Err(ExpmError::NotSquare { rows: n, cols });
    }
    if b.nrows() != n {
        return Err(ExpmError::NotSquare { rows: n + b.nrows(), cols: n + b.ncols() });
    }
    let m = b.ncols();
    let mut big = DMatrix::<f64>::zeros(n + m, n + m);
    big.view_mut((0, 0), (n, n)).copy_from(&(a * ts));
    big.view_mut((0, n), (n, m)).copy_from(&(b * ts));
    let e = expm(&big)?;
    Ok((e.view((0, 0), (n, n)).into_owned(), e.view((0, n), (n, m)).into_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// e^A by a Taylor series of A/2ˢ with 40 terms and s squarings: an independent method.
    fn expm_taylor(a: &DMatrix<f64>) -> DMatrix<f64> {
        let n = a.nrows();
        let s = (norm1(a).max(1.0).log2().ceil() as i32 + 4).max(0);
        let a = a * 2f64.powi(-s);
        let mut term = DMatrix::<f64>::identity(n, n);
        let mut sum = term.clone();
        for k in 1..40 {
            term = &term * &a / k as f64;
            sum += &term;
        }
        for _ in 0..s {
            sum = &sum * &sum;
        }
        sum
    }

    fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
        (a - b).norm() / b.norm().max(1e-300)
    }

    #[test]
    fn expm_of_a_rotation_generator_is_the_rotation() {
        for &(w, t) in &[(1.0, 0.3), (1.31, 20.0), (50.0, 3.0)] {
            let a = DMatrix::from_row_slice(2, 2, &[0.0, w * t, -w * t, 0.0]);
            let e = expm(&a).unwrap();
            let (c, s) = ((w * t).cos(), (w * t).sin());
            let exact = DMatrix::from_row_slice(2, 2, &[c, s, -s, c]);
            // the rotation angle w·t is computed with relative error ~1e-16·|w t|.
            assert!((&e - &exact).amax() <= 1e-14 * (1.0 + w * t), "w={w} t={t}: {}", (&e - &exact).amax());
        }
    }

    #[test]
    fn expm_agrees_with_taylor_series() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for trial in 0..200 {
            let n = 1 + trial % 6;
            let scale = [0.01, 0.5, 3.0, 10.0][trial % 4];
            let a = DMatrix::from_fn(n, n, |_, _| rng.gen_range(-1.0..1.0) * scale);
            let e = expm(&a).unwrap();
            let t = expm_taylor(&a);
            assert!(rel(&e, &t) < 1e-12, "trial {trial}: expm vs Taylor {}", rel(&e, &t));
        }
    }

    #[test]
    fn expm_of_a_nilpotent_matrix_is_a_finite_sum() {
        let a = DMatrix::from_row_slice(3, 3, &[0.0, 2.0, 3.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0]);
        let exact = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 3.0 + 5.0, 0.0, 1.0, 5.0, 0.0, 0.0, 1.0]);
        assert!((expm(&a).unwrap() - exact).amax() < 1e-14);
    }

    /// e^{A t} of a 2×2 matrix in closed form: e^{μt} [cos νt I + sin νt / ν (A − μI)] with
    /// μ = tr A / 2 and ν² = det A − μ² > 0 (complex eigenvalues μ ± iν).
    fn expm_2x2_oscillatory(a: &DMatrix<f64>, t: f64) -> DMatrix<f64> {
        let mu = (a[(0, 0)] + a[(1, 1)]) / 2.0;
        let det = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)];
        let nu = (det - mu * mu).sqrt();
        let shifted = a - DMatrix::<f64>::identity(2, 2) * mu;
        (DMatrix::<f64>::identity(2, 2) * (nu * t).cos() + shifted * ((nu * t).sin() / nu)) * (mu * t).exp()
    }

    /// e^{T t} of an upper triangular T with distinct diagonal by Parlett's recurrence.
    fn expm_triangular(a: &DMatrix<f64>, t: f64) -> DMatrix<f64> {
        let n = a.nrows();
        let at = a * t;
        let mut f = DMatrix::<f64>::zeros(n, n);
        for i in 0..n {
            f[(i, i)] = at[(i, i)].exp();
        }
        for d in 1..n {
            for i in 0..n - d {
                let j = i + d;
                let mut num = at[(i, j)] * (f[(j, j)] - f[(i, i)]);
                for k in i + 1..j {
                    num += at[(i, k)] * f[(k, j)] - f[(i, k)] * at[(k, j)];
                }
                f[(i, j)] = num / (at[(j, j)] - at[(i, i)]);
            }
        }
        f
    }

    #[test]
    fn zoh_of_the_helicopter_and_stiff_plants_is_the_closed_form() {
        let config = crate::config::Config::default_config();
        let (ha, hb, _) = crate::plant::Helicopter::from_config(&config.plant.helicopter).linearization();
        // Fast poles put ‖A Ts‖ far above 1: an exponential that scales too much loses digits here.
        let stiff = DMatrix::from_row_slice(3, 3, &[-1.0, 0.5, 0.0, 0.0, -1e3, 20.0, 0.0, 0.0, -1e4]);
        let fast_oscillator = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -4e6, -40.0]);
        let cases = [
            ("helicopter", expm_2x2_oscillatory(&ha, config.plant.sample_period), ha, hb, config.plant.sample_period),
            (
                "stiff three-pole",
                expm_triangular(&stiff, 0.02),
                stiff,
                DMatrix::from_row_slice(3, 1, &[0.0, 1.0, 1e4]),
                0.02,
            ),
            (
                "fast oscillator",
                expm_2x2_oscillatory(&fast_oscillator, 0.01),
                fast_oscillator,
                DMatrix::from_row_slice(2, 1, &[0.0, 4e6]),
                0.01,
            ),
        ];
        for (name, exact_ad, a, b, ts) in cases {
            let (ad, bd) = zoh(&a, &b, ts).unwrap();
            // A is invertible in every case, so B_d = A⁻¹ (A_d − I) B.
            let n = a.nrows();
            let exact_bd = a.clone().try_inverse().unwrap() * (&exact_ad - DMatrix::<f64>::identity(n, n)) * &b;
            assert!(rel(&ad, &exact_ad) <= 1e-12, "{name}: A_d relative error {:e}", rel(&ad, &exact_ad));
            assert!(rel(&bd, &exact_bd) <= 1e-12, "{name}: B_d relative error {:e}", rel(&bd, &exact_bd));
        }
    }

    #[test]
    fn expm_of_a_huge_stable_matrix_decays_to_zero_instead_of_overflowing() {
        for scale in [1e7, 1e12, 1e300] {
            let a = DMatrix::from_row_slice(2, 2, &[-scale, 0.0, 1.0, -scale]);
            let e = expm(&a).unwrap();
            assert!(e.iter().all(|v| *v == 0.0), "scale {scale}: {e}");
        }
    }

    #[test]
    fn expm_refuses_bad_matrices() {
        assert!(matches!(expm(&DMatrix::zeros(2, 3)), Err(ExpmError::NotSquare { rows: 2, cols: 3 })));
        let mut a = DMatrix::zeros(2, 2);
        a[(1, 0)] = f64::NAN;
        assert!(matches!(expm(&a), Err(ExpmError::NotFinite { row: 1, col: 0, .. })));
        assert!(matches!(expm(&DMatrix::from_element(1, 1, 1e6)), Err(ExpmError::Overflow { .. })));
        let growing = DMatrix::from_row_slice(2, 2, &[1e3, 1.0, 0.0, 1e3]);
        assert!(matches!(expm(&growing), Err(ExpmError::Overflow { .. })));
        let huge = DMatrix::from_row_slice(2, 2, &[1e12, 1.0, 0.0, 1e12]);
        assert!(matches!(expm(&huge), Err(ExpmError::Overflow { .. })));
    }

    /// Fine-step RK4 of ẋ = A x + B u from x = e_i (u = 0) and from x = 0 (u = e_j): an
    /// independent computation of (A_d, B_d).
    fn zoh_by_integration(a: &DMatrix<f64>, b: &DMatrix<f64>, ts: f64, steps: usize) -> (DMatrix<f64>, DMatrix<f64>) {
        let (n, m) = (a.nrows(), b.ncols());
        let h = ts / steps as f64;
        let run = |x0: nalgebra::DVector<f64>, u: nalgebra::DVector<f64>| {
            let f = |x: &nalgebra::DVector<f64>| a * x + b * &u;
            let mut x = x0;
            for _ in 0..steps {
                let k1 = f(&x);
                let k2 = f(&(&x + &k1 * (h / 2.0)));
                let k3 = f(&(&x + &k2 * (h / 2.0)));
                let k4 = f(&(&x + &k3 * h));
                x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            }
            x
        };
        let mut ad = DMatrix::zeros(n, n);
        for i in 0..n {
            let mut e = nalgebra::DVector::zeros(n);
            e[i] = 1.0;
            ad.set_column(i, &run(e, nalgebra::DVector::zeros(m)));
        }
        let mut bd = DMatrix::zeros(n, m);
        for j in 0..m {
            let mut e = nalgebra::DVector::zeros(m);
            e[j] = 1.0;
            bd.set_column(j, &run(nalgebra::DVector::zeros(n), e));
        }
        (ad, bd)
    }

    #[test]
    fn zoh_agrees_with_fine_step_integration() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for trial in 0..20 {
            let (n, m) = (1 + trial % 4, 1 + trial % 3);
            let a = DMatrix::from_fn(n, n, |_, _| rng.gen_range(-2.0..2.0));
            let b = DMatrix::from_fn(n, m, |_, _| rng.gen_range(-2.0..2.0));
            let ts = 0.1;
            let (ad, bd) = zoh(&a, &b, ts).unwrap();
            let (ai, bi) = zoh_by_integration(&a, &b, ts, 2000);
            assert!((&ad - &ai).amax() < 1e-13 * (1.0 + ai.amax()), "trial {trial}: A_d {}", (&ad - &ai).amax());
            assert!((&bd - &bi).amax() < 1e-13 * (1.0 + bi.amax()), "trial {trial}: B_d {}", (&bd - &bi).amax());
        }
    }

    #[test]
    fn zoh_of_scalar_and_double_integrator_systems_is_the_closed_form() {
        let (a, b, ts) = (-0.7, 2.0, 0.3);
        let (ad, bd) = zoh(&DMatrix::from_element(1, 1, a), &DMatrix::from_element(1, 1, b), ts).unwrap();
        assert!((ad[(0, 0)] - (a * ts).exp()).abs() < 1e-15);
        assert!((bd[(0, 0)] - ((a * ts).exp() - 1.0) / a * b).abs() < 1e-15);
        // Double integrator: A is singular, so the formula A⁻¹(A_d − I)B cannot be used; ZOH still is exact.
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let (ad, bd) = zoh(&a, &b, ts).unwrap();
        assert!((ad - DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0])).amax() < 1e-15);
        assert!((bd - DMatrix::from_row_slice(2, 1, &[ts * ts / 2.0, ts])).amax() < 1e-15);
    }
}
