//! The MPC (20) condensed into its inputs, on the learner's dual active-set solver: the
//! default expert.
//!
//! With U = (u₀, …, u_{H−1}) and X = (x₁, …, x_H) = Φ x + Γ U, where Φ stacks A^{i+1} and Γ has
//! the blocks A^{i−j} B (j ≤ i), the cost of (20) is, up to terms without U,
//!
//! ```text
//!     ½ Uᵀ 𝐇 U + fᵀ U,   𝐇 = 2 (Γᵀ Q̄ Γ + R̄),   f = 2 Γᵀ Q̄ (Φ x − X_r) − 2 R̄ U_r,
//! ```
//!
//! with Q̄ = blkdiag(Q, …, Q, P), R̄ = blkdiag(R, …, R), and X_r, U_r the target repeated. The
//! input box is one row per finite bound and step (one nonzero: its slack costs one flop); a
//! state row e x_{i+1} ≤ b (a bound on a component, e = ±e_c, or a row of G) is the row e Γ_i
//! with right-hand side b − e Φ_i x, Γ_i and Φ_i the block rows of x_{i+1}.
//! 𝐇 and the rows are fixed, so the solver factorizes them once. Per sample only u₀ = −𝐇⁻¹f
//! and W change, both affine in (x, x_r, u_r) with gains computed here once: a sample costs
//! O(N·m·n) before the solve, and the solve starts from the previous sample's active set, which
//! along a closed loop rarely changes.
//!
//! The value V_N*(x) is summed along the trajectory the plan gives (not from the QP's objective,
//! whose constant terms are dropped), as the clarabel formulation does.
//!
//! Memory: the solver keeps the Gram matrix of the d rows (d² numbers), so the condensed form is
//! refused beyond [`MAX_SOLVER_BYTES`]; `expert.solver = "clarabel"` solves such horizons.

use super::{ExpertError, ExpertProblem, ExpertReport};
use crate::clarabel_util::SolveOutcome;
use learner::qp::{floats_len, ActiveSetSolver, HeapStorage, SolveStatus, SolverSettings};
use nalgebra::DMatrix;
use std::time::Instant;

/// Largest workspace the condensed expert's solver may hold.
pub const MAX_SOLVER_BYTES: usize = 256 << 20;

/// The iteration bound of a condensed problem with `inputs` variables and `rows` rows: a cold
/// solve adds each active row once and drops few, so a bound of several times the sizes is
/// only reached by a solver that cycles.
pub fn max_iterations(inputs: usize, rows: usize) -> u32 {
    u32::try_from(4 * (inputs + rows)).unwrap_or(u32::MAX).max(500)
}

/// The condensed QP of the last solve (see [`CondensedQp::data`]).
#[derive(Debug, Clone, Copy)]
pub struct CondensedData<'a> {
    /// Variables H·m.
    pub inputs: usize,
    /// 𝐇, row-major.
    pub hessian: &'a [f64],
    /// M, row-major (d × H·m): the input box's rows first, then the state bounds'.
    pub rows: &'a [f64],
    /// The first state bound's row.
    pub first_state_row: usize,
    /// The unconstrained minimizer u₀ = −𝐇⁻¹f.
    pub u0: &'a [f64],
    /// W.
    pub w: &'a [f64],
}

/// One horizon H of the MPC, condensed, with its solver.
pub struct CondensedQp {
    horizon: usize,
    n: usize,
    m: usize,
    solver: ActiveSetSolver<HeapStorage>,
    /// 𝐇 (H·m × H·m) and the rows M (d × H·m), row-major, as given to the solver: for
    /// [`CondensedQp::data`].
    hessian: Vec<f64>,
    rows: Vec<f64>,
    /// u₀ = K_x x + K_t [x_r; u_r]: K_x (H·m × n) and K_t (H·m × (n + m)), row-major.
    k_x: Vec<f64>,
    k_target: Vec<f64>,
    /// W = W₀ + W_x x, where W_x is zero on the input rows (the first `first_state_row`) and
    /// held, row-major, for the state rows after them.
    w0: Vec<f64>,
    w_x: Vec<f64>,
    first_state_row: usize,
    /// What each input row bounds: (step i, input c, +1 for an upper bound, −1 for a lower
    /// one); then, for each state row, (step i, which of `state_rows`).
    row_bounds: Vec<(usize, usize, f64)>,
    state_row_of: Vec<(usize, usize)>,
    /// The state rows e (n each) of [`ExpertProblem::state_constraint_rows`].
    state_rows: Vec<Vec<f64>>,
    /// Scratch for the multipliers (d).
    mu: Vec<f64>,
    /// The target of `u0_target` (NaN before the first solve, so it is computed then).
    target: Vec<f64>,
    u0_target: Vec<f64>,
    u0: Vec<f64>,
    w: Vec<f64>,
    /// The last solve's inputs u₀ … u_{H−1} (the safe fallback on a failed solve).
    plan: Vec<f64>,
    /// A, B, Q, R and P row-major, for the value along the plan.
    model: [Vec<f64>; 5],
    /// Scratch for the value's trajectory: x, x⁺, x − x_r (n each) and u − u_r (m).
    x_scratch: Vec<f64>,
}

impl CondensedQp {
    /// Condenses the problem for horizon H and sets up the solver. O(H³m³ + d²·H·m).
    ///
    /// # Errors
    /// [`ExpertError::Invalid`] when the condensed problem would exceed [`MAX_SOLVER_BYTES`] or
    /// its Hessian is not numerically positive definite.
    pub fn build(
        problem: &ExpertProblem,
        p_terminal: &DMatrix<f64>,
        horizon: usize,
    ) -> Result<CondensedQp, ExpertError> {
        let (n, m) = (problem.n(), problem.m());
        let nu = horizon * m;
        let input_rows = problem.u_max.iter().chain(&problem.u_min).filter(|b| b.is_finite()).count();
        let state_constraints = problem.state_constraint_rows();
        let d = horizon * (input_rows + state_constraints.len());
        let bytes = floats_len(nu, d).saturating_mul(8);
        if bytes > MAX_SOLVER_BYTES {
            return Err(ExpertError::Invalid(format!(
                "condensed, N = {horizon} gives {nu} inputs and {d} constraint rows, whose active-set solver would \
                 hold {} MiB (at most {} MiB): use expert.solver = \"clarabel\" for this horizon",
                bytes >> 20,
                MAX_SOLVER_BYTES >> 20
            )));
        }
        // x_{i+1} = A^{i+1} x + Σ_{j≤i} A^{i−j} B u_j.
        let mut powers = vec![DMatrix::<f64>::identity(n, n)];
        for i in 0..horizon {
            powers.push(&problem.a * &powers[i]);
        }
        let mut phi = DMatrix::<f64>::zeros(n * horizon, n);
        let mut gamma = DMatrix::<f64>::zeros(n * horizon, nu);
        for i in 0..horizon {
            phi.view_mut((i * n, 0), (n, n)).copy_from(&powers[i + 1]);
            for j in 0..=i {
                gamma.view_mut((i * n, j * m), (n, m)).copy_from(&(&powers[i - j] * &problem.b));
            }
        }
        // Q̄Γ, block row by block row (Q̄ is block diagonal).
        let mut qg = DMatrix::<f64>::zeros(n * horizon, nu);
        for i in 0..horizon {
            let weight = if i + 1 == horizon { p_terminal } else { &problem.q };
            qg.view_mut((i * n, 0), (n, nu)).copy_from(&(weight * gamma.view((i * n, 0), (n, nu))));
        }
        let mut hessian = gamma.transpose() * &qg;
        for i in 0..horizon {
            let mut block = hessian.view_mut((i * m, i * m), (m, m));
            block += &problem.r;
        }
        hessian *= 2.0;
        let hessian = 0.5 * (&hessian + hessian.transpose());
        // f = F_x x + F_r x_r + F_u u_r, and u₀ = −𝐇⁻¹ f.
        let f_x = 2.0 * qg.transpose() * &phi;
        let mut f_t = DMatrix::<f64>::zeros(nu, n + m);
        for i in 0..horizon {
            let mut xr_part = f_t.view_mut((0, 0), (nu, n));
            xr_part -= 2.0 * qg.view((i * n, 0), (n, nu)).transpose();
            let mut ur_part = f_t.view_mut((i * m, n), (m, m));
            ur_part -= 2.0 * &problem.r;
        }
        let chol = hessian
            .clone()
            .cholesky()
            .ok_or_else(|| ExpertError::Invalid("the condensed MPC's Hessian is not positive definite".into()))?;
        let k_x = -chol.solve(&f_x);
        let k_t = -chol.solve(&f_t);

        // Rows, row-major: the input box step by step, then the state bounds.
        let mut rows = vec![0.0; d * nu];
        let mut w0 = vec![0.0; d];
        let mut row_bounds = Vec::with_capacity(d);
        let mut row = 0;
        for i in 0..horizon {
            for c in 0..m {
                for (bound, sign) in [(problem.u_max[c], 1.0), (problem.u_min[c], -1.0)] {
                    if bound.is_finite() {
                        rows[row * nu + i * m + c] = sign;
                        w0[row] = sign * bound;
                        row_bounds.push((i, c, sign));
                        row += 1;
                    }
                }
            }
        }
        let first_state_row = row;
        let mut w_x = vec![0.0; (d - first_state_row) * n];
        let mut state_row_of = Vec::with_capacity(d - first_state_row);
        for i in 0..horizon {
            let (gamma_i, phi_i) = (gamma.view((i * n, 0), (n, nu)), phi.view((i * n, 0), (n, n)));
            for (r, (e, bound)) in state_constraints.iter().enumerate() {
                let e = nalgebra::RowDVector::from_row_slice(e);
                let (on_inputs, on_state) = (&e * gamma_i, &e * phi_i);
                rows[row * nu..(row + 1) * nu].copy_from_slice(on_inputs.as_slice());
                w0[row] = *bound;
                for k in 0..n {
                    w_x[(row - first_state_row) * n + k] = -on_state[k];
                }
                state_row_of.push((i, r));
                row += 1;
            }
        }
        debug_assert_eq!(row, d);

        let settings = SolverSettings { max_iterations: max_iterations(nu, d), ..SolverSettings::default() };
        let setup = |e: learner::qp::SetupError| ExpertError::Invalid(format!("condensed MPC: {e}"));
        let mut solver = ActiveSetSolver::<HeapStorage>::with_capacity(nu, d, settings).map_err(setup)?;
        solver.set_problem(hessian.as_slice(), nu, &rows).map_err(setup)?;
        let hessian = hessian.as_slice().to_vec();
        let repeat = |v: &[f64]| -> Vec<f64> { (0..horizon).flat_map(|_| v.iter().copied()).collect() };
        solver.set_fallback_box(&repeat(&problem.u_min), &repeat(&problem.u_max));
        Ok(CondensedQp {
            horizon,
            n,
            m,
            solver,
            hessian,
            rows,
            k_x: row_major(&k_x),
            k_target: row_major(&k_t),
            w0,
            w_x,
            first_state_row,
            row_bounds,
            state_row_of,
            state_rows: state_constraints.into_iter().map(|(e, _)| e).collect(),
            mu: vec![0.0; d],
            target: vec![f64::NAN; n + m],
            u0_target: vec![0.0; nu],
            u0: vec![0.0; nu],
            w: vec![0.0; d],
            plan: vec![0.0; nu],
            model: [&problem.a, &problem.b, &problem.q, &problem.r, p_terminal].map(row_major),
            x_scratch: vec![0.0; 3 * n + m],
        })
    }

    /// The inputs u₀ … u_{H−1} of the last solve (H·m entries).
    pub fn plan(&self) -> &[f64] {
        &self.plan
    }

    /// The QP of the last solve, ½ Uᵀ𝐇U + fᵀU subject to M U ≤ W with f = −𝐇u₀: for an
    /// independent solver to solve the same problem (`scripts/expert_compare.py`).
    pub fn data(&self) -> CondensedData<'_> {
        CondensedData {
            inputs: self.horizon * self.m,
            hessian: &self.hessian,
            rows: &self.rows,
            first_state_row: self.first_state_row,
            u0: &self.u0,
            w: &self.w,
        }
    }

    /// The solver (its active set after a solve).
    pub fn solver(&self) -> &ActiveSetSolver<HeapStorage> {
        &self.solver
    }

    /// The multipliers of the last solve, net per bounded quantity: `inputs[i·m + c]` for u_i's
    /// component c (upper minus lower bound's), `states[i·n .. (i+1)·n]` the rows' pull on
    /// x_{i+1}, Σ_r μ_r e_r over its state rows (for a bound on component c: ±μ at c). With them
    /// the Lagrangian of (20) is stationary at the plan: 2R(u_i − u_r) + Bᵀλ_{i+1} + inputs_i = 0
    /// with the adjoint λ_i = 2Q(x_i − x_r) + states_{i−1} + Aᵀλ_{i+1}.
    pub fn bound_multipliers(&mut self, inputs: &mut [f64], states: &mut [f64]) {
        let (n, m, fs) = (self.n, self.m, self.first_state_row);
        inputs[..self.horizon * m].fill(0.0);
        states[..self.horizon * n].fill(0.0);
        self.solver.multipliers(&mut self.mu);
        for (row, &(i, c, sign)) in self.row_bounds.iter().enumerate() {
            inputs[i * m + c] += sign * self.mu[row];
        }
        for (r, &(i, which)) in self.state_row_of.iter().enumerate() {
            let mu = self.mu[fs + r];
            if mu != 0.0 {
                for (out, e) in states[i * n..(i + 1) * n].iter_mut().zip(&self.state_rows[which]) {
                    *out += mu * e;
                }
            }
        }
    }

    /// Forms u₀ and W for (x₀, x_r, u_r), solves from the previous active set, and reports
    /// V_H*(x₀) summed along the plan's trajectory. Allocation-free.
    pub fn solve(&mut self, x0: &[f64], x_r: &[f64], u_r: &[f64]) -> ExpertReport {
        let (n, m) = (self.n, self.m);
        let nt = n + m;
        if self.target[..n] != *x_r || self.target[n..] != *u_r {
            self.target[..n].copy_from_slice(x_r);
            self.target[n..].copy_from_slice(u_r);
            for (i, out) in self.u0_target.iter_mut().enumerate() {
                *out = self.k_target[i * nt..(i + 1) * nt].iter().zip(&self.target).map(|(k, t)| k * t).sum();
            }
        }
        for (i, out) in self.u0.iter_mut().enumerate() {
            *out = self.u0_target[i] + self.k_x[i * n..(i + 1) * n].iter().zip(x0).map(|(k, x)| k * x).sum::<f64>();
        }
        let fs = self.first_state_row;
        self.w[..fs].copy_from_slice(&self.w0[..fs]);
        for (r, out) in self.w[fs..].iter_mut().enumerate() {
            *out = self.w0[fs + r] + self.w_x[r * n..(r + 1) * n].iter().zip(x0).map(|(k, x)| k * x).sum::<f64>();
        }
        let start = Instant::now();
        let report = self.solver.solve(&self.u0, &self.w, &mut self.plan);
        let solve_time = start.elapsed().as_secs_f64();
        let outcome = match report.status {
            SolveStatus::Optimal => SolveOutcome::Optimal,
            SolveStatus::IterationLimit => SolveOutcome::IterationLimit,
            SolveStatus::Infeasible => SolveOutcome::Infeasible,
            SolveStatus::InvalidInput => SolveOutcome::InvalidInput,
            SolveStatus::NotReady | SolveStatus::Inaccurate => SolveOutcome::NumericalError,
        };
        let iterations = report.iterations;
        if !outcome.is_solved() {
            return ExpertReport { outcome, value: f64::NAN, tail: f64::NAN, iterations, solve_time };
        }
        let value = self.trajectory_cost(x0, x_r, u_r);
        ExpertReport { outcome, value, tail: f64::NAN, iterations, solve_time }
    }

    /// Σ_{i<H} ‖x_i − x_r‖²_Q + ‖u_i − u_r‖²_R + ‖x_H − x_r‖²_P along the plan from x₀.
    fn trajectory_cost(&mut self, x0: &[f64], x_r: &[f64], u_r: &[f64]) -> f64 {
        let (n, m) = (self.n, self.m);
        let [a, b, q, r, p] = &self.model;
        let (x, rest) = self.x_scratch.split_at_mut(n);
        let (next, rest) = rest.split_at_mut(n);
        let (dx, du) = rest.split_at_mut(n);
        let (mut x, mut next) = (x, next);
        x.copy_from_slice(&x0[..n]);
        let mut value = 0.0;
        for u in self.plan.chunks_exact(m) {
            for c in 0..n {
                dx[c] = x[c] - x_r[c];
            }
            value += weighted(q, dx);
            for c in 0..m {
                du[c] = u[c] - u_r[c];
            }
            value += weighted(r, du);
            for row in 0..n {
                let mut v = 0.0;
                for c in 0..n {
                    v += a[row * n + c] * x[c];
                }
                for c in 0..m {
                    v += b[row * m + c] * u[c];
                }
                next[row] = v;
            }
            core::mem::swap(&mut x, &mut next);
        }
        for c in 0..n {
            dx[c] = x[c] - x_r[c];
        }
        value + weighted(p, dx)
    }
}

/// A matrix's entries row by row.
fn row_major(a: &DMatrix<f64>) -> Vec<f64> {
    a.transpose().as_slice().to_vec()
}

/// vᵀ W v for W row-major (len(v)²).
fn weighted(w: &[f64], v: &[f64]) -> f64 {
    let k = v.len();
    let mut total = 0.0;
    for i in 0..k {
        let mut wv = 0.0;
        for j in 0..k {
            wv += w[i * k + j] * v[j];
        }
        total += wv * v[i];
    }
    total
}
