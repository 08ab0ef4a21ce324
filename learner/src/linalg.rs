//! Small dense linear algebra on fixed-capacity arrays, allocation-free.
//!
//! The hard loop uses runtime dimensions (m·H ≤ [`MAX_DECISION`]) inside compile-time capacities,
//! which nalgebra's fixed-size types cannot express without one monomorphization per m. These
//! routines are the few that the solver and θ validation need.

use crate::limits::MAX_DECISION;

/// A square matrix of capacity [`MAX_DECISION`], row-major; only the leading m×m block is used.
pub type SmallMat = [[f64; MAX_DECISION]; MAX_DECISION];

/// The zero matrix.
pub const fn zero_mat() -> SmallMat {
    [[0.0; MAX_DECISION]; MAX_DECISION]
}

/// Cholesky factorization A = L Lᵀ of the leading m×m block of a symmetric matrix.
///
/// Returns the lower-triangular L (upper part zero), or `None` when A is not numerically
/// positive definite (a pivot ≤ 0 or not finite).
pub fn cholesky(a: &SmallMat, m: usize) -> Option<SmallMat> {
    let mut l = zero_mat();
    for j in 0..m {
        let mut diag = a[j][j];
        for k in 0..j {
            diag -= l[j][k] * l[j][k];
        }
        if !(diag > 0.0) || !diag.is_finite() {
            return None;
        }
        let ljj = crate::math::sqrt(diag);
        l[j][j] = ljj;
        for i in (j + 1)..m {
            let mut v = a[i][j];
            for k in 0..j {
                v -= l[i][k] * l[j][k];
            }
            l[i][j] = v / ljj;
        }
    }
    Some(l)
}

/// Inverse of a lower-triangular matrix (leading m×m block), itself lower triangular.
/// The caller guarantees a non-zero diagonal (a Cholesky factor).
pub fn lower_triangular_inverse(l: &SmallMat, m: usize) -> SmallMat {
    let mut inv = zero_mat();
    for j in 0..m {
        inv[j][j] = 1.0 / l[j][j];
        for i in (j + 1)..m {
            let mut v = 0.0;
            for k in j..i {
                v -= l[i][k] * inv[k][j];
            }
            inv[i][j] = v / l[i][i];
        }
    }
    inv
}

/// Eigenvalues of the leading m×m block of a symmetric matrix, ascending, by cyclic Jacobi
/// rotations (exact to rounding for the small m here). Also returns the eigenvectors as the
/// columns of the second matrix.
pub fn symmetric_eigen(a: &SmallMat, m: usize) -> ([f64; MAX_DECISION], SmallMat) {
    let mut a = *a;
    let mut v = zero_mat();
    for (i, row) in v.iter_mut().enumerate().take(m) {
        row[i] = 1.0;
    }
    for _sweep in 0..64 {
        let mut off = 0.0;
        let mut total = 0.0;
        for i in 0..m {
            for j in 0..m {
                let x = a[i][j] * a[i][j];
                total += x;
                if i != j {
                    off += x;
                }
            }
        }
        if off <= 1e-30 * total || off == 0.0 {
            break;
        }
        for p in 0..m {
            for q in (p + 1)..m {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + crate::math::sqrt(theta * theta + 1.0));
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / crate::math::sqrt(t * t + 1.0);
                let s = t * c;
                for k in 0..m {
                    let akp = a[k][p];
                    let akq = a[k][q];
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..m {
                    let apk = a[p][k];
                    let aqk = a[q][k];
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut().take(m) {
                    let vkp = row[p];
                    let vkq = row[q];
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut eig = [0.0; MAX_DECISION];
    for i in 0..m {
        eig[i] = a[i][i];
    }
    // Insertion sort, carrying eigenvector columns along.
    for i in 1..m {
        let mut j = i;
        while j > 0 && eig[j - 1] > eig[j] {
            eig.swap(j - 1, j);
            for row in v.iter_mut().take(m) {
                row.swap(j - 1, j);
            }
            j -= 1;
        }
    }
    (eig, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mat(rows: &[&[f64]]) -> SmallMat {
        let mut a = zero_mat();
        for (i, r) in rows.iter().enumerate() {
            a[i][..r.len()].copy_from_slice(r);
        }
        a
    }

    #[test]
    fn cholesky_reproduces_the_matrix() {
        let a = mat(&[&[4.0, 2.0, 0.4], &[2.0, 3.0, 0.5], &[0.4, 0.5, 2.0]]);
        let l = cholesky(&a, 3).expect("positive definite");
        for i in 0..3 {
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| l[i][k] * l[j][k]).sum();
                assert!((v - a[i][j]).abs() < 1e-14, "({i},{j})");
            }
        }
    }

    #[test]
    fn cholesky_rejects_indefinite_and_nan() {
        assert!(cholesky(&mat(&[&[1.0, 2.0], &[2.0, 1.0]]), 2).is_none());
        assert!(cholesky(&mat(&[&[f64::NAN]]), 1).is_none());
    }

    #[test]
    fn triangular_inverse_is_an_inverse() {
        let l = cholesky(&mat(&[&[4.0, 2.0], &[2.0, 3.0]]), 2).unwrap();
        let inv = lower_triangular_inverse(&l, 2);
        for i in 0..2 {
            for j in 0..2 {
                let v: f64 = (0..2).map(|k| l[i][k] * inv[k][j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn jacobi_eigenvalues_of_a_known_matrix() {
        // [[2,1],[1,2]] has eigenvalues 1 and 3.
        let (e, v) = symmetric_eigen(&mat(&[&[2.0, 1.0], &[1.0, 2.0]]), 2);
        assert!((e[0] - 1.0).abs() < 1e-14 && (e[1] - 3.0).abs() < 1e-14);
        // A v = λ v for the first column.
        let (x, y) = (v[0][0], v[1][0]);
        assert!((2.0 * x + y - x).abs() < 1e-14 && (x + 2.0 * y - y).abs() < 1e-14);
    }
}
