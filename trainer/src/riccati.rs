//! The discrete algebraic Riccati equation (DARE) that gives the expert's terminal cost
//! V_f(x) = xᵀP x of (19), and the LQR gain it implies.
//!
//! P = Q + AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA, solved by the structure-preserving doubling algorithm
//! (quadratic convergence), and checked by its residual.

use nalgebra::DMatrix;

/// Why the DARE could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RiccatiError {
    /// The matrices have inconsistent dimensions.
    #[error("Riccati: {0}")]
    Dimension(String),
    /// A matrix that must be invertible is not (R singular, or (A, B) not stabilizable).
    #[error("Riccati: a matrix is singular ({0}); check that R > 0 and (A, B) is stabilizable")]
    Singular(&'static str),
    /// The iteration did not converge to a solution with a small residual.
    #[error("Riccati: no stabilizing solution found (relative residual {residual:e}); check that (A, B) is stabilizable and (A, Q) detectable")]
    NoConvergence {
        /// ‖DARE residual‖ / ‖P‖ at the end.
        residual: f64,
    },
}

/// Solves the DARE for P (symmetric, positive semidefinite).
///
/// # Errors
/// [`RiccatiError`] when dimensions disagree, R is singular, or (A, B) is not stabilizable.
pub fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, RiccatiError> {
    let n = a.nrows();
    let m = b.ncols();
    if a.ncols() != n || b.nrows() != n || q.shape() != (n, n) || r.shape() != (m, m) {
        return Err(RiccatiError::Dimension(format!(
            "A {:?}, B {:?}, Q {:?}, R {:?} are inconsistent",
            a.shape(),
            b.shape(),
            q.shape(),
            r.shape()
        )));
    }
    let r_inv = r.clone().try_inverse().ok_or(RiccatiError::Singular("R"))?;
    // Doubling: A₀ = A, G₀ = B R⁻¹ Bᵀ, H₀ = Q; H_k → P.
    let mut ak = a.clone();
    let mut gk = b * &r_inv * b.transpose();
    let mut hk = q.clone();
    let eye = DMatrix::<f64>::identity(n, n);
    for _ in 0..200 {
        let w = (&eye + &gk * &hk).try_inverse().ok_or(RiccatiError::Singular("I + G H"))?;
        let a_next = &ak * &w * &ak;
        let g_next = &gk + &ak * &w * &gk * ak.transpose();
        let h_next = &hk + ak.transpose() * &hk * &w * &ak;
        let change = (&h_next - &hk).norm() / (1.0 + h_next.norm());
        ak = a_next;
        gk = g_next;
        hk = h_next;
        if change < 1e-15 {
            break;
        }
    }
    let p = 0.5 * (&hk + hk.transpose());
    let residual = dare_residual(a, b, q, r, &p)? / (1.0 + p.norm());
    if !(residual < 1e-9) {
        return Err(RiccatiError::NoConvergence { residual });
    }
    Ok(p)
}

/// ‖Q + AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA − P‖_F.
fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<f64, RiccatiError> {
    let k = lqr_gain(a, b, r, p)?;
    let res = q + a.transpose() * p * a - a.transpose() * p * b * k - p;
    Ok(res.norm())
}

/// The LQR gain K = (R + BᵀPB)⁻¹ BᵀPA, so that the infinite-horizon law is u = −K x.
///
/// # Errors
/// [`RiccatiError::Singular`] when R + BᵀPB is singular.
pub fn lqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<DMatrix<f64>, RiccatiError> {
    let s = r + b.transpose() * p * b;
    let s_inv = s.try_inverse().ok_or(RiccatiError::Singular("R + B'PB"))?;
    Ok(s_inv * b.transpose() * p * a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_dare_matches_its_closed_form() {
        // x⁺ = a x + b u: P solves b²P² + (r(1 − a²) − q b²)P − q r = 0.
        let (a, b, q, r) = (1.2, 0.5, 2.0, 0.3);
        let p = solve_dare(
            &DMatrix::from_element(1, 1, a),
            &DMatrix::from_element(1, 1, b),
            &DMatrix::from_element(1, 1, q),
            &DMatrix::from_element(1, 1, r),
        )
        .unwrap()[(0, 0)];
        let (aa, bb, cc) = (b * b, r * (1.0 - a * a) - q * b * b, -q * r);
        let exact = (-bb + (bb * bb - 4.0 * aa * cc).sqrt()) / (2.0 * aa);
        assert!((p - exact).abs() < 1e-12 * exact, "{p} vs {exact}");
    }

    #[test]
    fn an_unstabilizable_pair_is_reported() {
        let a = DMatrix::from_row_slice(2, 2, &[1.5, 0.0, 0.0, 0.5]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let e = solve_dare(&a, &b, &DMatrix::identity(2, 2), &DMatrix::identity(1, 1));
        assert!(e.is_err(), "{e:?}");
    }
}
