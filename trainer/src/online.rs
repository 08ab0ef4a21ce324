//! Online learning: one projected subgradient step on the suboptimality loss (12) per sample
//! (the paper's extended version).
//!
//! ℓ(θ) = F_θ(ŝ, û) − min_{u ∈ U(ŝ)} F_θ(ŝ, u) is a maximum of functions linear in θ, so with
//! h = h_θ(ŝ) a subgradient is g = φ(ŝ, û) − φ(ŝ, h), φ(s, u) = (2 s uᵀ, u uᵀ) for (θ_su, θ_uu)
//! (Danskin). The step is θ ← Π_Θ(θ − η_t g), η_t = η₀/√t, where Π_Θ is the Frobenius projection
//! onto Θ: θ_uu's eigenvalues are clipped at 1 (θ_su is unconstrained).
//!
//! # Cost
//! Per sample: one learner QP (the policy's active-set solver), O(n_s·m) for the θ_su step,
//! O(m³) for the eigen-decomposition and the rebuild of θ_uu, and the policy's per-θ set-up
//! (O(m³ + d·m²)). Nothing after [`OnlineLearner::new`] allocates.

use learner::policy::PolicyError;
use learner::qp::SolveStatus;
use learner::{limits::MAX_DECISION, limits::MAX_FEATURES};
use learner::{linalg::symmetric_eigen, linalg::zero_mat};
use learner::{LearnerConstraints, Policy, SolverSettings, Theta};

/// What a step reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OnlineStep {
    /// The learner QP's status at the θ before the step; no step is taken unless optimal.
    pub status: SolveStatus,
    /// ℓ_sub(ŝ, û) at the θ before the step (NaN when the QP was not optimal).
    pub loss: f64,
    /// The step size used (0 when no step was taken).
    pub eta: f64,
}

/// The online learner: θ, the policy it implies, and the step counter.
pub struct OnlineLearner {
    /// On the heap: a policy holds its solver's fixed workspace by value (hundreds of kB).
    policy: Box<Policy>,
    theta: Theta,
    eta0: f64,
    t: u64,
    /// The decision dimension q = m·H.
    q: usize,
    n_s: usize,
    h: [f64; MAX_DECISION],
    su: Box<[[f64; MAX_DECISION]; MAX_FEATURES]>,
}

impl std::fmt::Debug for OnlineLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnlineLearner")
            .field("theta", &self.theta)
            .field("eta0", &self.eta0)
            .field("t", &self.t)
            .finish()
    }
}

impl OnlineLearner {
    /// A learner starting at θ₀ with step sizes η_t = η₀/√t.
    ///
    /// # Errors
    /// [`PolicyError`] when θ₀ does not fit the constraints' dimensions.
    pub fn new(constraints: LearnerConstraints, theta0: Theta, eta0: f64) -> Result<OnlineLearner, PolicyError> {
        let (q, n_s) = (constraints.decision_dim(), constraints.n_s());
        let mut policy = Box::new(Policy::new(constraints, SolverSettings::default()));
        policy.set_theta(&theta0)?;
        Ok(OnlineLearner {
            policy,
            theta: theta0,
            eta0,
            t: 0,
            q,
            n_s,
            h: [0.0; MAX_DECISION],
            su: Box::new([[0.0; MAX_DECISION]; MAX_FEATURES]),
        })
    }

    /// The neutral start θ_su = 0, θ_uu = I for a decision of q = m·H entries (its policy is the
    /// plan closest to 0 in U(s)).
    ///
    /// # Errors
    /// [`learner::ThetaError`] for dimensions outside the capacities.
    pub fn neutral_theta(n_s: usize, q: usize) -> Result<Theta, learner::ThetaError> {
        let su = vec![vec![0.0; q]; n_s];
        let uu: Vec<Vec<f64>> = (0..q).map(|i| (0..q).map(|j| if i == j { 1.0 } else { 0.0 }).collect()).collect();
        Theta::new(&su, &uu)
    }

    /// The current θ.
    pub fn theta(&self) -> &Theta {
        &self.theta
    }

    /// The current policy h_θ (for evaluating it between steps).
    pub fn policy_mut(&mut self) -> &mut Policy {
        &mut self.policy
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One projected subgradient step on ℓ_sub(ŝ, Û). `s` needs n_s entries, `u_hat` the
    /// expert's decision (q = m·H entries: its plan's first H inputs).
    /// A sample whose QP is not optimal (non-finite s, infeasible U(s)) leaves θ unchanged.
    pub fn step(&mut self, s: &[f64], u_hat: &[f64]) -> OnlineStep {
        let (q, n_s) = (self.q, self.n_s);
        if s.len() < n_s || u_hat.len() < q || u_hat[..q].iter().any(|v| !v.is_finite()) {
            return OnlineStep { status: SolveStatus::InvalidInput, loss: f64::NAN, eta: 0.0 };
        }
        let m = self.policy.constraints().m();
        let rep = self.policy.evaluate(&s[..n_s], &mut self.h[..m]);
        if !rep.status.is_optimal() {
            return OnlineStep { status: rep.status, loss: f64::NAN, eta: 0.0 };
        }
        self.h[..q].copy_from_slice(self.policy.plan());
        let h = &self.h[..q];
        let loss = self.theta.cost(s, u_hat) - self.theta.cost(s, h);
        self.t += 1;
        let eta = self.eta0 / (self.t as f64).sqrt();
        // θ_su ← θ_su − η·2 s (û − h)ᵀ.
        for i in 0..n_s {
            for j in 0..q {
                self.su[i][j] = self.theta.theta_su(i, j) - eta * 2.0 * s[i] * (u_hat[j] - h[j]);
            }
        }
        // θ_uu ← Π(θ_uu − η(ûûᵀ − hhᵀ)), eigenvalues clipped at 1.
        let mut uu = zero_mat();
        for i in 0..q {
            for j in 0..q {
                uu[i][j] = self.theta.theta_uu(i, j) - eta * (u_hat[i] * u_hat[j] - h[i] * h[j]);
            }
        }
        let (eig, vecs) = symmetric_eigen(&uu, q);
        let mut projected = zero_mat();
        for i in 0..q {
            for j in 0..q {
                projected[i][j] = (0..q).map(|k| vecs[i][k] * eig[k].max(1.0) * vecs[j][k]).sum();
            }
        }
        for i in 0..q {
            for j in 0..i {
                let avg = 0.5 * (projected[i][j] + projected[j][i]);
                projected[i][j] = avg;
                projected[j][i] = avg;
            }
        }
        if let Ok(next) = Theta::from_arrays(n_s, q, &self.su, &projected) {
            if self.policy.set_theta(&next).is_ok() {
                self.theta = next;
            }
        }
        OnlineStep { status: rep.status, loss, eta }
    }
}

/// Settings of an offline online-learning fit ([`fit_online`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OnlineSettings {
    /// η₀ of η_t = η₀/√t.
    pub eta0: f64,
    /// Passes over the data.
    pub passes: u32,
}

impl Default for OnlineSettings {
    fn default() -> Self {
        OnlineSettings { eta0: 0.5, passes: 20 }
    }
}

/// Runs `passes` passes of [`OnlineLearner::step`] over the expert samples, from the neutral θ.
/// The objective reported is the mean ℓ_sub of the last pass (at the θ before each step).
///
/// # Errors
/// [`crate::FitError`] for no expert samples or dimensions that disagree.
pub fn fit_online(
    data: &crate::Dataset,
    constraints: LearnerConstraints,
    settings: &OnlineSettings,
) -> Result<crate::FitResult, crate::FitError> {
    use crate::fit::{FitError, FitReport, FitResult};
    let start = std::time::Instant::now();
    if data.m() != constraints.decision_dim() {
        return Err(FitError::Mismatch {
            what: "decision dimension m·H",
            data: data.m(),
            constraints: constraints.decision_dim(),
        });
    }
    if data.n_s() != constraints.n_s() {
        return Err(FitError::Mismatch { what: "n_s", data: data.n_s(), constraints: constraints.n_s() });
    }
    let samples: Vec<usize> = (0..data.len()).filter(|&t| data.is_expert(t)).collect();
    if samples.is_empty() {
        return Err(FitError::NoData("the dataset has no expert samples".into()));
    }
    let theta0 = OnlineLearner::neutral_theta(data.n_s(), data.m())?;
    let mut learner = OnlineLearner::new(constraints, theta0, settings.eta0)
        .map_err(|e| FitError::NoData(format!("cannot start the online learner: {e}")))?;
    let mut last_pass = 0.0;
    for _ in 0..settings.passes.max(1) {
        let mut total = 0.0;
        let mut counted = 0usize;
        for &t in &samples {
            let step = learner.step(data.s(t), data.u(t));
            if step.status.is_optimal() {
                total += step.loss;
                counted += 1;
            }
        }
        last_pass = total / counted.max(1) as f64;
    }
    let report = FitReport {
        method: "online",
        status: crate::SolveOutcome::Optimal,
        objective: last_pass,
        solve_time: start.elapsed().as_secs_f64(),
        iterations: learner.steps().min(u32::MAX as u64) as u32,
        samples: samples.len(),
        scale: 1.0,
    };
    Ok(FitResult { report, theta: Some(*learner.theta()) })
}
