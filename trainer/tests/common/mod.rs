//! Fixtures shared by the integration tests: the helicopter's discrete model (testkit's),
//! its steady state, and an independent (condensed, dense) formulation of the MPC (20).
#![allow(dead_code, non_snake_case)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, DVector};

pub use testkit::fixtures::helicopter;

/// (x_r, u_r) with x_r = A x_r + B u_r and x_r[0] = r (output = first state).
pub fn steady_state(a: &DMatrix<f64>, b: &DMatrix<f64>, r: f64) -> (Vec<f64>, Vec<f64>) {
    let (n, m) = (a.nrows(), b.ncols());
    let mut k = DMatrix::<f64>::zeros(n + 1, n + m);
    let mut rhs = DVector::<f64>::zeros(n + 1);
    for i in 0..n {
        for j in 0..n {
            k[(i, j)] = if i == j { 1.0 } else { 0.0 } - a[(i, j)];
        }
        for j in 0..m {
            k[(i, n + j)] = -b[(i, j)];
        }
    }
    k[(n, 0)] = 1.0;
    rhs[n] = r;
    let sol = k.svd(true, true).solve(&rhs, 1e-14).unwrap();
    (sol.as_slice()[..n].to_vec(), sol.as_slice()[n..].to_vec())
}

/// The MPC (20) in condensed form: X = Φ x₀ + Γ U, one dense QP in U alone, solved by clarabel
/// with tight tolerances. Returns (u₀*, V_N*(x₀)), or `None` when not solved.
#[allow(clippy::too_many_arguments)]
pub fn condensed_mpc(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
    horizon: usize,
    u_min: &[f64],
    u_max: &[f64],
    x_bounds: Option<(&[f64], &[f64])>,
    x0: &[f64],
    x_r: &[f64],
    u_r: &[f64],
) -> Option<(Vec<f64>, f64)> {
    let (n, m) = (a.nrows(), b.ncols());
    let nu = horizon * m;
    // Φ (nN×n) and Γ (nN×mN): x_{k+1} = A^{k+1} x₀ + Σ_{j≤k} A^{k−j} B u_j.
    let mut phi = DMatrix::<f64>::zeros(n * horizon, n);
    let mut gamma = DMatrix::<f64>::zeros(n * horizon, nu);
    let mut powers = vec![DMatrix::<f64>::identity(n, n)];
    for k in 0..horizon {
        let next = a * &powers[k];
        powers.push(next);
    }
    for k in 0..horizon {
        phi.view_mut((k * n, 0), (n, n)).copy_from(&powers[k + 1]);
        for j in 0..=k {
            gamma.view_mut((k * n, j * m), (n, m)).copy_from(&(&powers[k - j] * b));
        }
    }
    let mut qbar = DMatrix::<f64>::zeros(n * horizon, n * horizon);
    for k in 0..horizon {
        let w = if k + 1 == horizon { p } else { q };
        qbar.view_mut((k * n, k * n), (n, n)).copy_from(w);
    }
    let mut rbar = DMatrix::<f64>::zeros(nu, nu);
    for k in 0..horizon {
        rbar.view_mut((k * m, k * m), (m, m)).copy_from(r);
    }
    let x0v = DVector::from_column_slice(x0);
    let xr_stack = DVector::from_iterator(n * horizon, (0..n * horizon).map(|i| x_r[i % n]));
    let ur_stack = DVector::from_iterator(nu, (0..nu).map(|i| u_r[i % m]));
    let hess = 2.0 * (gamma.transpose() * &qbar * &gamma + &rbar);
    let lin = 2.0 * gamma.transpose() * &qbar * (&phi * &x0v - &xr_stack) - 2.0 * &rbar * &ur_stack;
    let mut p_upper = hess.clone();
    for i in 0..nu {
        for j in 0..i {
            p_upper[(i, j)] = 0.0;
        }
    }
    let p_rows: Vec<Vec<f64>> = p_upper.row_iter().map(|r| r.iter().copied().collect()).collect();
    let p_csc = CscMatrix::from(&p_rows);
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut rhs: Vec<f64> = Vec::new();
    for i in 0..nu {
        let mut e = vec![0.0; nu];
        e[i] = 1.0;
        if u_max[i % m].is_finite() {
            rows.push(e.clone());
            rhs.push(u_max[i % m]);
        }
        if u_min[i % m].is_finite() {
            rows.push(e.iter().map(|v| -v).collect());
            rhs.push(-u_min[i % m]);
        }
    }
    if let Some((lo, hi)) = x_bounds {
        let free = &phi * &x0v;
        for k in 0..n * horizon {
            let g: Vec<f64> = gamma.row(k).iter().copied().collect();
            if hi[k % n].is_finite() {
                rows.push(g.clone());
                rhs.push(hi[k % n] - free[k]);
            }
            if lo[k % n].is_finite() {
                rows.push(g.iter().map(|v| -v).collect());
                rhs.push(free[k] - lo[k % n]);
            }
        }
    }
    let a_csc = CscMatrix::from(&rows);
    let cones = [SupportedConeT::NonnegativeConeT(rows.len())];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .max_iter(200)
        .build()
        .unwrap();
    let mut solver = DefaultSolver::new(&p_csc, lin.as_slice(), &a_csc, &rhs, &cones, settings).ok()?;
    solver.solve();
    if !matches!(solver.solution.status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
        return None;
    }
    let u = DVector::from_column_slice(&solver.solution.x);
    // Value from the trajectory.
    let xs = &phi * &x0v + &gamma * &u;
    let mut v = 0.0;
    let dx0 = &x0v - DVector::from_column_slice(x_r);
    v += (dx0.transpose() * q * &dx0)[(0, 0)];
    let e = xs - &xr_stack;
    v += (e.transpose() * &qbar * &e)[(0, 0)];
    let du = &u - &ur_stack;
    v += (du.transpose() * &rbar * &du)[(0, 0)];
    Some((u.as_slice()[..m].to_vec(), v))
}

/// x⁺ = A x + B u.
pub fn step(a: &DMatrix<f64>, b: &DMatrix<f64>, x: &[f64], u: &[f64]) -> Vec<f64> {
    (a * DVector::from_column_slice(x) + b * DVector::from_column_slice(u)).as_slice().to_vec()
}
