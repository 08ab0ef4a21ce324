//! The MPC (20) for clarabel, sparse: the reference formulation, behind
//! `expert.solver = "clarabel"`.
//!
//! Variables z = [u₀, x₁, u₁, x₂, …, u_{H−1}, x_H]: equality rows for the dynamics (x₀ enters
//! only the right-hand side of the first n rows), one inequality row per finite bound. The
//! problem is built once; a solve only overwrites q (when the target (x_r, u_r) changes) and the
//! first n entries of b (x₀) through clarabel's `update_q`/`update_b`, so presolve is off (it
//! would forbid updates). An interior-point method: exact to its tolerances (1e-8 by default),
//! not to rounding, and without a warm start.

use super::{quad, ExpertError, ExpertProblem, ExpertReport, ExpertSettings};
use crate::clarabel_util::{ColumnBuilder, SolveOutcome};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSolver, IPSolver, SupportedConeT};
use nalgebra::DMatrix;

/// One clarabel problem of horizon H ≥ 1 in the sparse formulation of the module docs.
pub(super) struct HorizonQp {
    horizon: usize,
    solver: DefaultSolver<f64>,
    q_vec: Vec<f64>,
    b_vec: Vec<f64>,
    /// The target of the current q.
    target: Vec<f64>,
}

impl HorizonQp {
    /// Variable offsets: block k (k < H) holds u_k at k(m+n) and x_{k+1} at k(m+n)+m.
    pub(super) fn build(
        problem: &ExpertProblem,
        p_terminal: &DMatrix<f64>,
        horizon: usize,
        settings: ExpertSettings,
    ) -> Result<HorizonQp, ExpertError> {
        let (n, m) = (problem.n(), problem.m());
        let blk = n + m;
        let nz = horizon * blk;
        let u_at = |k: usize| k * blk;
        let x_at = |k: usize| (k - 1) * blk + m; // x_k for k ≥ 1
                                                 // P (upper triangle): ½zᵀPz with P = 2 blockdiag(R, Q, R, Q, …, R, P_f).
        let mut p = ColumnBuilder::new(nz, nz);
        for k in 0..horizon {
            for i in 0..m {
                for j in i..m {
                    if problem.r[(i, j)] != 0.0 || i == j {
                        p.add(u_at(k) + i, u_at(k) + j, 2.0 * problem.r[(i, j)]);
                    }
                }
            }
            let w = if k + 1 == horizon { p_terminal } else { &problem.q };
            for i in 0..n {
                for j in i..n {
                    if w[(i, j)] != 0.0 || i == j {
                        p.add(x_at(k + 1) + i, x_at(k + 1) + j, 2.0 * w[(i, j)]);
                    }
                }
            }
        }
        // Rows: n·H dynamics equalities, then one row per finite bound.
        let mut rows_b: Vec<f64> = vec![0.0; n * horizon];
        let mut entries: Vec<(usize, usize, f64)> = Vec::new();
        for k in 0..horizon {
            for i in 0..n {
                let row = k * n + i;
                entries.push((row, x_at(k + 1) + i, 1.0));
                for j in 0..m {
                    if problem.b[(i, j)] != 0.0 {
                        entries.push((row, u_at(k) + j, -problem.b[(i, j)]));
                    }
                }
                if k >= 1 {
                    for j in 0..n {
                        if problem.a[(i, j)] != 0.0 {
                            entries.push((row, x_at(k) + j, -problem.a[(i, j)]));
                        }
                    }
                }
            }
        }
        let n_eq = rows_b.len();
        let state_rows = problem.state_constraint_rows();
        for k in 0..horizon {
            for i in 0..m {
                if problem.u_max[i].is_finite() {
                    entries.push((rows_b.len(), u_at(k) + i, 1.0));
                    rows_b.push(problem.u_max[i]);
                }
                if problem.u_min[i].is_finite() {
                    entries.push((rows_b.len(), u_at(k) + i, -1.0));
                    rows_b.push(-problem.u_min[i]);
                }
            }
            for (e, bound) in &state_rows {
                for (i, &v) in e.iter().enumerate().filter(|(_, v)| **v != 0.0) {
                    entries.push((rows_b.len(), x_at(k + 1) + i, v));
                }
                rows_b.push(*bound);
            }
        }
        let n_rows = rows_b.len();
        let mut a = ColumnBuilder::new(n_rows, nz);
        for (r, c, v) in entries {
            a.add(r, c, v);
        }
        let mut cones = vec![SupportedConeT::ZeroConeT(n_eq)];
        if n_rows > n_eq {
            cones.push(SupportedConeT::NonnegativeConeT(n_rows - n_eq));
        }
        let p_mat: CscMatrix<f64> = p.build();
        let a_mat: CscMatrix<f64> = a.build();
        let q_vec = vec![0.0; nz];
        let solver = DefaultSolver::new(&p_mat, &q_vec, &a_mat, &rows_b, &cones, settings.to_clarabel())
            .map_err(|e| ExpertError::Clarabel(e.to_string()))?;
        Ok(HorizonQp { horizon, solver, q_vec, b_vec: rows_b, target: vec![0.0; n + m] })
    }

    /// Updates q (when the target changed) and b (x₀), solves, and reports the optimal cost
    /// computed from the trajectory (not from clarabel's objective, which omits constants).
    pub(super) fn solve(
        &mut self,
        problem: &ExpertProblem,
        p_terminal: &DMatrix<f64>,
        x0: &[f64],
        x_r: &[f64],
        u_r: &[f64],
    ) -> ExpertReport {
        let (n, m) = (problem.n(), problem.m());
        let blk = n + m;
        let h = self.horizon;
        let target_changed = self.target[..n] != *x_r || self.target[n..] != *u_r;
        if target_changed {
            self.target[..n].copy_from_slice(x_r);
            self.target[n..].copy_from_slice(u_r);
            // q: −2R u_r on u_k, −2Q x_r on x_k, −2P x_r on x_N.
            for k in 0..h {
                for i in 0..m {
                    self.q_vec[k * blk + i] = -2.0 * (0..m).map(|j| problem.r[(i, j)] * u_r[j]).sum::<f64>();
                }
                let w = if k + 1 == h { p_terminal } else { &problem.q };
                for i in 0..n {
                    self.q_vec[k * blk + m + i] = -2.0 * (0..n).map(|j| w[(i, j)] * x_r[j]).sum::<f64>();
                }
            }
            if self.solver.update_q(&self.q_vec).is_err() {
                return ExpertReport::failed(SolveOutcome::NumericalError);
            }
        }
        for i in 0..n {
            self.b_vec[i] = (0..n).map(|j| problem.a[(i, j)] * x0[j]).sum();
        }
        if self.solver.update_b(&self.b_vec).is_err() {
            return ExpertReport::failed(SolveOutcome::NumericalError);
        }
        self.solver.solve();
        let sol = &self.solver.solution;
        let outcome = SolveOutcome::from_clarabel(sol.status);
        let (iterations, solve_time) = (sol.iterations, sol.solve_time);
        if !outcome.is_solved() {
            return ExpertReport { outcome, value: f64::NAN, tail: f64::NAN, iterations, solve_time };
        }
        let z = &sol.x;
        let mut value = 0.0;
        for k in 0..h {
            let xk: &[f64] = if k == 0 { x0 } else { &z[(k - 1) * blk + m..k * blk] };
            value += quad(&problem.q, xk, x_r) + quad(&problem.r, &z[k * blk..k * blk + m], u_r);
        }
        value += quad(p_terminal, &z[(h - 1) * blk + m..h * blk], x_r);
        ExpertReport { outcome, value, tail: f64::NAN, iterations, solve_time }
    }

    /// The variables z of the last solve.
    pub(super) fn variables(&self) -> &[f64] {
        &self.solver.solution.x
    }

    /// The first input u₀ of the last solve (m entries).
    pub(super) fn first_input(&self, m: usize) -> &[f64] {
        &self.solver.solution.x[..m]
    }
}
