//! The learner's policy h_θ(s) = argmin_{M u ≤ W(s)} uᵀθ_uu u + 2 sᵀθ_su u, eqs. (5) and (22).
//!
//! With a learner horizon H the decision is the plan U = (u₀, …, u_{H−1}) of q = m·H entries
//! ([`crate::constraints`]) and the policy applies its first input; H = 1 is the paper's.
//!
//! Per θ ([`Policy::set_theta`]): validate θ, factorize H = 2θ_uu and the rows of M, and form the
//! unconstrained gain K = −θ_uu⁻¹ θ_suᵀ (q×n_s). Per evaluation ([`Policy::evaluate`]): U₀ = K s,
//! W(s), one active-set solve. Nothing allocates: the policy holds its arrays by value (a std
//! caller that keeps it on the heap boxes it once), and its solver's workspace in a [`Storage`]:
//! [`FixedStorage`] by value for the largest problem the capacities allow (no allocator), or
//! one sized for this policy's problem when it is built ([`Policy::with_storage`]; with `alloc`,
//! `HeapStorage`, which keeps a large plant's policy off the stack and a small one compact).

use crate::constraints::LearnerConstraints;
use crate::limits::{MAX_DECISION, MAX_FEATURES, MAX_ROWS};
use crate::linalg::{cholesky, lower_triangular_inverse, zero_mat, SmallMat};
use crate::math::dot;
use crate::qp::{ActiveSetSolver, FixedStorage, SetupError, SolveReport, SolveStatus, SolverSettings, Storage};
use crate::theta::{Theta, ThetaError};

/// Why a θ could not be installed in a policy.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PolicyError {
    /// θ is not in Θ.
    #[error(transparent)]
    Theta(#[from] ThetaError),
    /// θ's dimensions differ from the constraints'.
    #[error("theta has {what} = {theta} but the constraints were built for {constraints}")]
    Mismatch {
        /// The decision dimension or `n_s`.
        what: &'static str,
        /// θ's value.
        theta: usize,
        /// The constraints' value.
        constraints: usize,
    },
    /// The factorization failed (cannot happen for a validated θ; reported, not panicked).
    #[error("theta_uu could not be factorized")]
    Factorization,
    /// The solver's storage cannot hold the constraints' problem.
    #[error("the learner's solver: {0}")]
    Storage(#[from] SetupError),
}

/// The learner policy with its solver and every per-θ quantity.
pub struct Policy<S: Storage = FixedStorage> {
    constraints: LearnerConstraints,
    solver: ActiveSetSolver<S>,
    /// K = −θ_uu⁻¹θ_suᵀ, q×n_s: the unconstrained minimizer is U₀ = K s.
    gain: [[f64; MAX_FEATURES]; MAX_DECISION],
    theta: Option<Theta>,
    u0: [f64; MAX_DECISION],
    /// The plan of the last evaluation (q entries); its first m entries are the input applied.
    plan: [f64; MAX_DECISION],
    w: [f64; MAX_ROWS],
    /// The first row of M that is not zero: the one [`rehearse`](Self::rehearse) pushes u₀
    /// through. Fixed with the constraints, so found once, in [`new`](Self::new).
    rehearsal_row: Option<usize>,
}

impl<S: Storage> core::fmt::Debug for Policy<S> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Policy")
            .field("constraints", &self.constraints)
            .field("has_theta", &self.theta.is_some())
            .finish()
    }
}

impl Policy<FixedStorage> {
    /// A policy over the given constraints, with no θ yet (evaluations report
    /// [`SolveStatus::NotReady`] until [`set_theta`](Self::set_theta)), its solver on
    /// [`FixedStorage`].
    pub fn new(constraints: LearnerConstraints, settings: SolverSettings) -> Policy {
        Policy::around(constraints, ActiveSetSolver::new(settings))
    }
}

impl<S: Storage> Policy<S> {
    /// [`Policy::new`] with the solver's workspace from storage `S`, sized for these
    /// constraints' decision dimension and rows (allocated now, for a heap storage, and never
    /// again).
    ///
    /// # Errors
    /// [`PolicyError::Storage`] when `S` cannot hold the problem.
    pub fn with_storage(constraints: LearnerConstraints, settings: SolverSettings) -> Result<Self, PolicyError> {
        // At least one variable and one row: a solver of zero capacity has no layout.
        let (q, d) = (constraints.decision_dim().max(1), constraints.d().max(1));
        Ok(Policy::around(constraints, ActiveSetSolver::<S>::with_capacity(q, d, settings)?))
    }

    fn around(constraints: LearnerConstraints, mut solver: ActiveSetSolver<S>) -> Policy<S> {
        let (lo, hi) = constraints.decision_box();
        solver.set_fallback_box(lo, hi);
        let q = constraints.decision_dim().min(MAX_DECISION);
        let rehearsal_row =
            (0..constraints.d().min(MAX_ROWS)).find(|&j| constraints.row(j)[..q].iter().any(|&x| x != 0.0));
        Policy {
            constraints,
            solver,
            gain: [[0.0; MAX_FEATURES]; MAX_DECISION],
            theta: None,
            u0: [0.0; MAX_DECISION],
            plan: [0.0; MAX_DECISION],
            w: [0.0; MAX_ROWS],
            rehearsal_row,
        }
    }

    /// Installs θ: validates it, checks its dimensions against the constraints, and does all
    /// per-θ work. Allocation-free. On error the previous θ stays.
    ///
    /// # Errors
    /// [`PolicyError`] naming what is wrong.
    pub fn set_theta(&mut self, theta: &Theta) -> Result<(), PolicyError> {
        theta.validate()?;
        let (q, n_s) = (theta.decision_dim(), theta.n_s());
        if q != self.constraints.decision_dim() {
            return Err(PolicyError::Mismatch {
                what: "decision dimension m·H",
                theta: q,
                constraints: self.constraints.decision_dim(),
            });
        }
        if n_s != self.constraints.n_s() {
            return Err(PolicyError::Mismatch { what: "n_s", theta: n_s, constraints: self.constraints.n_s() });
        }
        // θ_uu⁻¹ = L⁻ᵀL⁻¹ from θ_uu = LLᵀ.
        let l = cholesky(theta.theta_uu_array(), q).ok_or(PolicyError::Factorization)?;
        let l_inv = lower_triangular_inverse(&l, q);
        let mut uu_inv: SmallMat = zero_mat();
        for i in 0..q {
            for j in 0..q {
                uu_inv[i][j] = (i.max(j)..q).map(|k| l_inv[k][i] * l_inv[k][j]).sum();
            }
        }
        // H = 2θ_uu and M's rows read where they are: no copy of either at the capacities.
        let (d, constraints) = (self.constraints.d(), &self.constraints);
        // A storage too small for the problem is the one mistake left (θ and M are validated).
        self.solver.set_problem_by(q, d, |i, j| 2.0 * theta.theta_uu(i, j), |j| &constraints.row(j)[..q])?;
        for i in 0..q {
            for k in 0..n_s {
                self.gain[i][k] = -(0..q).map(|j| uu_inv[i][j] * theta.theta_su(k, j)).sum::<f64>();
            }
        }
        match &mut self.theta {
            Some(installed) => installed.assign(theta),
            None => self.theta = Some(*theta),
        }
        Ok(())
    }

    /// u = h_θ(s): the first input of the plan (m entries of `u`; the whole plan is then
    /// [`plan`](Self::plan)). `s` needs n_s entries. A non-finite s reports
    /// [`SolveStatus::InvalidInput`] with the solver's safe fallback; never panics, never NaN.
    #[inline]
    pub fn evaluate(&mut self, s: &[f64], u: &mut [f64]) -> SolveReport {
        let (m, q, n_s) = (self.constraints.m(), self.constraints.decision_dim(), self.constraints.n_s());
        if s.len() < n_s || u.len() < m || self.theta.is_none() {
            let status = if self.theta.is_none() { SolveStatus::NotReady } else { SolveStatus::InvalidInput };
            return self.fallback(u, status);
        }
        let s = &s[..n_s];
        for i in 0..q {
            self.u0[i] = dot(&self.gain[i][..n_s], s);
        }
        self.constraints.write_rhs(s, &mut self.w);
        let d = self.constraints.d();
        // A NaN in s reaches U₀ or W and the solver reports it.
        if s.iter().any(|x| !x.is_finite()) {
            return self.fallback(u, SolveStatus::InvalidInput);
        }
        let report = self.solver.solve(&self.u0[..q], &self.w[..d], &mut self.plan[..q]);
        // Entry by entry: m is an input or two, fewer than a call to memcpy pays for.
        for (x, &y) in u[..m].iter_mut().zip(&self.plan[..m]) {
            *x = y;
        }
        report
    }

    /// The plan U = (u₀, …, u_{H−1}) of the last [`evaluate`](Self::evaluate) (q = m·H
    /// entries; the fallback's on a failed one).
    pub fn plan(&self) -> &[f64] {
        &self.plan[..self.constraints.decision_dim().min(MAX_DECISION)]
    }

    /// Evaluates h_θ(s) and throws the result away, leaving the warm start as it was: the next
    /// [`evaluate`](Self::evaluate) returns bit for bit what it would have without this call,
    /// but finds its code, data, TLB entries and branch history warm. A time-triggered tick
    /// calls it just before its state is due, on the last state it saw.
    ///
    /// On the last state the warm start is usually right already and the solve makes no
    /// iteration, so a tick whose active set changes (a reference step, an input that
    /// saturates or leaves saturation) would run the solver's add and drop code cold. The
    /// rehearsal therefore also solves once from u₀ pushed out through the first constraint
    /// row, which adds that row (`rehearse_active_set_change`). It costs two solves.
    /// Allocation-free; never panics.
    pub fn rehearse(&mut self, s: &[f64]) {
        self.solver.save_warm_start();
        let mut u = [0.0; MAX_DECISION];
        let m = self.constraints.m().min(MAX_DECISION);
        if self.evaluate(s, &mut u[..m]).status.is_optimal() {
            self.rehearse_active_set_change(&mut u);
        }
        self.solver.restore_warm_start();
    }

    /// Solves once more with u₀ (of the last [`evaluate`](Self::evaluate)) moved along the first
    /// constraint row's normal Mⱼ to one unit of |Mⱼ|² past its bound: row j is then violated,
    /// and the solver adds it (after dropping what the warm start held, if that no longer
    /// fits). Changes the warm start; [`rehearse`](Self::rehearse) restores it. Returns the
    /// iterations made (0 without constraints). `u` is scratch for the plan.
    fn rehearse_active_set_change(&mut self, u: &mut [f64; MAX_DECISION]) -> u32 {
        let (q, d) = (self.constraints.decision_dim().min(MAX_DECISION), self.constraints.d().min(MAX_ROWS));
        let Some(j) = self.rehearsal_row else {
            return 0;
        };
        let row = self.constraints.row(j);
        let norm2: f64 = row[..q].iter().map(|x| x * x).sum();
        let slack = self.w[j] - (0..q).map(|i| row[i] * self.u0[i]).sum::<f64>();
        let t = slack.max(0.0) / norm2 + 1.0;
        let mut pushed = [0.0; MAX_DECISION];
        for i in 0..q {
            pushed[i] = self.u0[i] + t * row[i];
        }
        self.solver.solve(&pushed[..q], &self.w[..d], &mut u[..q]).iterations
    }

    /// Prefetches what the next [`evaluate`](Self::evaluate) reads: the gain K, the
    /// constraints and the solver's current problem (see [`crate::prefetch`]). An event-driven
    /// tick calls it at wake-up, before its receive.
    pub fn prefetch(&self) {
        use crate::prefetch::{prefetch, prefetch_first_line};
        // The arrays are held by value: only their leading blocks, which a solve reads, and the
        // line with θ's presence flag.
        prefetch_first_line(&self.theta);
        let (q, n_s) = (self.constraints.decision_dim().min(MAX_DECISION), self.constraints.n_s().min(MAX_FEATURES));
        for row in self.gain.iter().take(q) {
            prefetch(&row[..n_s]);
        }
        prefetch(&self.u0[..q]);
        prefetch(&self.plan[..q]);
        prefetch(&self.w[..self.constraints.d().min(MAX_ROWS)]);
        self.constraints.prefetch();
        self.solver.prefetch();
    }

    fn fallback(&mut self, u: &mut [f64], status: SolveStatus) -> SolveReport {
        let q = self.constraints.decision_dim().min(MAX_DECISION);
        self.plan[..q].fill(0.0);
        self.constraints.clamp_to_box(&mut self.plan[..q]);
        let m = self.constraints.m().min(u.len());
        u[..m].copy_from_slice(&self.plan[..m]);
        self.solver.reset_warm_start();
        SolveReport { status, iterations: 0, active_rows: 0 }
    }

    /// The θ in use, if any.
    pub fn theta(&self) -> Option<&Theta> {
        self.theta.as_ref()
    }

    /// The constraints.
    pub fn constraints(&self) -> &LearnerConstraints {
        &self.constraints
    }

    /// The solver (for its multipliers and active set after an evaluation).
    pub fn solver(&self) -> &ActiveSetSolver<S> {
        &self.solver
    }

    /// The solver, mutably (to change settings or reset the warm start).
    pub fn solver_mut(&mut self) -> &mut ActiveSetSolver<S> {
        &mut self.solver
    }

    /// The suboptimality loss (12) of a pair (s, Û): ℓ_sub = F_θ(s, Û) − min_{U ∈ U(s)} F_θ(s, U),
    /// computed with this policy's QP, for a decision Û of q = m·H entries. Returns `None` when
    /// the QP is not solved to optimality.
    pub fn suboptimality_loss(&mut self, s: &[f64], u_hat: &[f64]) -> Option<f64> {
        let mut u = [0.0; MAX_DECISION];
        let m = self.constraints.m().min(MAX_DECISION);
        let rep = self.evaluate(s, &mut u[..m]);
        if !rep.status.is_optimal() {
            return None;
        }
        let theta = self.theta.as_ref()?;
        Some(theta.cost(s, u_hat) - theta.cost(s, self.plan()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec;
    use std::vec::Vec;

    /// θ_uu = 2, θ_su = [1; 0.5] (one input, two features) ⇒ u₀ = −(s₀ + 0.5 s₁)/2, under `constraints`.
    fn boxed(lo: &[f64], hi: &[f64], n_s: usize) -> LearnerConstraints {
        let mut c = LearnerConstraints::new(lo.len(), n_s).unwrap();
        c.add_input_box(Some(lo), Some(hi)).unwrap();
        c
    }

    fn scalar_policy(constraints: LearnerConstraints) -> Policy {
        let theta = Theta::new(&[vec![1.0], vec![0.5]], &[vec![2.0]]).unwrap();
        let mut p = Policy::new(constraints, SolverSettings::default());
        p.set_theta(&theta).unwrap();
        p
    }

    #[test]
    fn the_policy_of_a_scalar_lqr_like_cost_is_a_saturated_linear_law() {
        // u₀ = −(s₀ + 0.5 s₁)/2, saturated at ±1.
        let mut p = scalar_policy(boxed(&[-1.0], &[1.0], 2));
        let mut u = [0.0];
        assert!(p.evaluate(&[1.0, 0.0], &mut u).status.is_optimal());
        assert!((u[0] + 0.5).abs() < 1e-15);
        p.evaluate(&[10.0, 0.0], &mut u);
        assert_eq!(u[0], -1.0);
        p.evaluate(&[-10.0, -4.0], &mut u);
        assert_eq!(u[0], 1.0);
    }

    #[test]
    fn a_rehearsal_changes_no_later_result_bit_for_bit() {
        // Two inputs and a box: warm starts carry one or two active rows from state to state.
        let theta =
            Theta::new(&[vec![1.0, 0.3], vec![0.5, -0.8], vec![-0.2, 1.1]], &[vec![2.0, 0.4], vec![0.4, 1.5]]).unwrap();
        let c = boxed(&[-0.5, -0.4], &[0.6, 0.5], 3);
        let (mut plain, mut rehearsed) =
            (Policy::new(c.clone(), SolverSettings::default()), Policy::new(c, SolverSettings::default()));
        plain.set_theta(&theta).unwrap();
        rehearsed.set_theta(&theta).unwrap();
        let state = |k: usize| -> [f64; 3] { core::array::from_fn(|i| 1.5 * ((k * (i + 2)) as f64 * 0.31).sin()) };
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        let mut saturated = 0;
        for k in 0..500usize {
            // Rehearse on the last state (as the controller does), on another one, and on junk.
            rehearsed.rehearse(&state(k.saturating_sub(1)));
            rehearsed.rehearse(&state(k + 7));
            rehearsed.rehearse(&[f64::NAN, 0.0, 0.0]);
            let (ra, rb) = (plain.evaluate(&state(k), &mut a), rehearsed.evaluate(&state(k), &mut b));
            assert_eq!((ra.status, ra.iterations), (rb.status, rb.iterations), "k = {k}");
            assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "k = {k}");
            saturated += usize::from(ra.active_rows > 0);
        }
        assert!(saturated > 100, "the states exercise the warm start: {saturated} of 500 with active rows");
    }

    #[test]
    fn a_rehearsal_runs_the_solvers_active_set_change_too() {
        // u₀ = −(s₀ + 0.5 s₁)/2 inside the box [−1, 1]: the tick's solve makes no iteration.
        let mut p = scalar_policy(boxed(&[-1.0], &[1.0], 2));
        let mut u = [0.0];
        assert_eq!(p.evaluate(&[1.0, 0.0], &mut u).iterations, 0);
        // The extra solve adds the first row (u ≤ 1 or −u ≤ 1, whichever comes first) and
        // lands on that bound.
        let mut plan = [0.0; MAX_DECISION];
        assert!(p.rehearse_active_set_change(&mut plan) >= 1);
        assert_eq!(plan[0].abs(), 1.0);
        // Without constraints there is nothing to rehearse.
        let mut q = scalar_policy(LearnerConstraints::new(1, 2).unwrap());
        q.evaluate(&[1.0, 0.0], &mut u);
        assert_eq!(q.rehearse_active_set_change(&mut plan), 0);
    }

    #[test]
    fn nan_state_gives_the_fallback_not_nan() {
        let theta = Theta::new(&[vec![1.0]], &[vec![1.0]]).unwrap();
        let c = boxed(&[0.5], &[1.0], 1);
        let mut p = Policy::new(c, SolverSettings::default());
        p.set_theta(&theta).unwrap();
        let mut u = [0.0];
        assert_eq!(p.evaluate(&[f64::NAN], &mut u).status, SolveStatus::InvalidInput);
        assert_eq!(u[0], 0.5);
    }

    #[test]
    fn without_theta_the_policy_is_not_ready() {
        let c = boxed(&[-1.0], &[1.0], 1);
        let mut p = Policy::new(c, SolverSettings::default());
        let mut u = [3.0];
        assert_eq!(p.evaluate(&[1.0], &mut u).status, SolveStatus::NotReady);
        assert_eq!(u[0], 0.0);
    }

    #[test]
    fn mismatched_theta_is_refused_and_the_old_one_stays() {
        let c = boxed(&[-1.0], &[1.0], 2);
        let mut p = Policy::new(c, SolverSettings::default());
        let good = Theta::new(&[vec![1.0], vec![0.0]], &[vec![1.0]]).unwrap();
        p.set_theta(&good).unwrap();
        let bad = Theta::new(&[vec![1.0]], &[vec![1.0]]).unwrap();
        assert_eq!(p.set_theta(&bad), Err(PolicyError::Mismatch { what: "n_s", theta: 1, constraints: 2 }));
        assert_eq!(p.theta(), Some(&good));
    }

    /// The H-step cost of x⁺ = a x + b u with stage cost x² + r u² and terminal weight p, in the
    /// class: F(s, U) = Uᵀθ_UU U + 2 s θ_sU U + const for the single feature s = x.
    fn scalar_lq_theta(a: f64, b: f64, r: f64, p: f64, h: usize) -> Theta {
        // x_k = a^k x + Σ_{j<k} a^{k−1−j} b u_j for k = 1..h; weight 1 on x_1..x_{h−1}, p on x_h.
        let gamma = |k: usize, j: usize| if j < k { a.powi((k - 1 - j) as i32) * b } else { 0.0 };
        let weight = |k: usize| if k == h { p } else { 1.0 };
        let uu: Vec<Vec<f64>> = (0..h)
            .map(|i| {
                (0..h)
                    .map(|j| {
                        let stage: f64 = (1..=h).map(|k| weight(k) * gamma(k, i) * gamma(k, j)).sum();
                        stage + if i == j { r } else { 0.0 }
                    })
                    .collect()
            })
            .collect();
        let su = vec![(0..h).map(|j| (1..=h).map(|k| weight(k) * a.powi(k as i32) * gamma(k, j)).sum()).collect()];
        // Scaled into Θ: the policy does not change.
        let scale = 1.0 / r;
        let scaled = |m: Vec<Vec<f64>>| -> Vec<Vec<f64>> {
            m.into_iter().map(|row| row.into_iter().map(|v| v * scale).collect()).collect()
        };
        Theta::new(&scaled(su), &scaled(uu)).unwrap()
    }

    #[test]
    fn an_h_step_policy_applies_the_first_input_of_the_plan_it_solves_for() {
        let h = 3;
        let theta = scalar_lq_theta(1.1, 0.5, 0.1, 5.0, h);
        let mut c = LearnerConstraints::with_horizon(1, 1, h).unwrap();
        c.add_input_box(Some(&[-1.0]), Some(&[1.0])).unwrap();
        let mut p = Policy::new(c, SolverSettings::default());
        p.set_theta(&theta).unwrap();
        for x in [0.05, 0.4, -1.5, 3.0] {
            let mut u = [f64::NAN];
            assert!(p.evaluate(&[x], &mut u).status.is_optimal());
            let plan = p.plan().to_vec();
            assert_eq!((plan.len(), u[0]), (h, plan[0]));
            // KKT of the H-step QP: the gradient 2θ_UU U + 2θ_sUᵀ s vanishes on free entries
            // and points out of the box on saturated ones.
            for i in 0..h {
                let g: f64 =
                    2.0 * (0..h).map(|j| theta.theta_uu(i, j) * plan[j]).sum::<f64>() + 2.0 * theta.theta_su(0, i) * x;
                let scale = 1.0 + g.abs();
                match plan[i] {
                    v if v >= 1.0 - 1e-12 => {
                        assert!(g <= 1e-12 * scale, "x = {x}, entry {i} at the upper bound, gradient {g}")
                    }
                    v if v <= -1.0 + 1e-12 => {
                        assert!(g >= -1e-12 * scale, "x = {x}, entry {i} at the lower bound, gradient {g}")
                    }
                    _ => assert!(g.abs() <= 1e-12 * scale, "x = {x}, entry {i} free, gradient {g}"),
                }
            }
        }
        // A small state leaves the box inactive: the plan is the unconstrained K s.
        let mut u = [0.0];
        p.evaluate(&[0.05], &mut u);
        assert_eq!(p.solver().active_set().len(), 0);
        // θ of the one-step class does not fit an H-step policy: the dimension is named.
        let one_step = Theta::new(&[vec![1.0]], &[vec![1.0]]).unwrap();
        assert_eq!(
            p.set_theta(&one_step),
            Err(PolicyError::Mismatch { what: "decision dimension m·H", theta: 1, constraints: h })
        );
    }

    #[test]
    fn suboptimality_loss_is_zero_at_the_policy_and_positive_elsewhere() {
        let theta = Theta::new(&[vec![1.0]], &[vec![1.0]]).unwrap();
        let c = boxed(&[-1.0], &[1.0], 1);
        let mut p = Policy::new(c, SolverSettings::default());
        p.set_theta(&theta).unwrap();
        // u* = −s clipped: s = 0.5 → −0.5; F(0.5, u) = u² + u; at −0.5: −0.25; at 0: 0.
        assert!(p.suboptimality_loss(&[0.5], &[-0.5]).unwrap().abs() < 1e-15);
        assert!((p.suboptimality_loss(&[0.5], &[0.0]).unwrap() - 0.25).abs() < 1e-15);
    }
}
