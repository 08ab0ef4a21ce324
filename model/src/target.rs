//! The state and input reference (x_r, u_r) of a sample: the steady state the MPC (20) steers
//! to, and the x_r of the learner's features s = [x; x − x_r; x_r].
//!
//! - [`Target::Scaled`] (the helicopter, `[plant.lti]`): the steady state whose first output is
//!   r, (x_r, u_r) = r·(x̄, ū) ([`crate::plant::SteadyStateGain`]).
//! - [`Target::Process`] (`[plant.fopdt]`): the target calculation of an industrial MPC. With
//!   G = C (I − A)⁻¹ B the steady gains of the manipulated inputs and d̂ the disturbance
//!   estimate of the controller's state ([`crate::plant::process`]), the steady input is
//!
//!   ```text
//!     u_s = argmin ‖u − u_target‖²  s.t.  G_t u = r − d̂_t,  u_min ≤ u ≤ u_max,  y_min ≤ G u + d̂ ≤ y_max
//!   ```
//!
//!   (t: the tracked outputs): the setpoints met exactly, the freedom left by having more
//!   inputs than setpoints spent on the preferred input and on the output bounds. The equality
//!   is eliminated once (u = P e + N t, P = G_t⁺, N an orthonormal basis of G_t's null space),
//!   so a sample solves a QP in t on the learner's active-set solver. When no steady input meets
//!   the setpoints within the bounds the target is relaxed: the least-squares setpoint error
//!   within the bounds (plus 10⁻⁴ of the preference, for a unique and well-conditioned answer),
//!   [`TargetStatus::Relaxed`]. Then x_r = [(I − A)⁻¹ B u_s; d̂] and u_r = u_s.
//!
//! Both plant_sim (which publishes x_r) and the trainer (whose MPC needs u_r) compute it from the
//! same state and setpoints with this code, so they agree to the bit. Allocation-free per sample.

use crate::config::{Config, ConfigError};
use crate::plant::process::ProcessModel;
use crate::plant::{DiscreteModel, SteadyStateGain};
use learner::qp::{ActiveSetSolver, HeapStorage, SolveStatus, SolverSettings};
use nalgebra::{DMatrix, DVector};

/// How a target was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetStatus {
    /// The setpoints are met at steady state within every bound.
    Exact,
    /// No steady input meets them within the bounds: the nearest in least squares.
    Relaxed,
}

/// The reference of each sample. See the module docs.
pub enum Target {
    /// (x_r, u_r) = r₀·(x̄, ū), zero when the model has no steady state (then r is always 0,
    /// which plant_sim checks).
    Scaled {
        /// x̄ (n).
        x_bar: Vec<f64>,
        /// ū (m).
        u_bar: Vec<f64>,
    },
    /// A process plant's target calculation.
    Process(Box<ProcessTarget>),
}

impl std::fmt::Debug for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Target::Scaled { .. } => f.write_str("Target::Scaled"),
            Target::Process(p) => write!(f, "Target::Process(tracked {:?})", p.tracked),
        }
    }
}

impl Target {
    /// The target of a configured system on its controller's model.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming `reference.outputs` when a tracked output is not one of
    /// the model's.
    pub fn new(config: &Config, model: &DiscreteModel, origin: &str) -> Result<Target, ConfigError> {
        let process = crate::plant::process_model(&config.plant, origin)?;
        match process {
            None => {
                let (x_bar, u_bar) = match SteadyStateGain::of(model).at(1.0) {
                    Ok((x, u)) => (x.as_slice().to_vec(), u.as_slice().to_vec()),
                    Err(_) => (vec![0.0; model.n()], vec![0.0; model.m()]),
                };
                Ok(Target::Scaled { x_bar, u_bar })
            }
            Some(process) => Ok(Target::Process(Box::new(ProcessTarget::new(config, &process, origin)?))),
        }
    }

    /// The tracked outputs' indices into y.
    pub fn tracked(&self) -> &[usize] {
        match self {
            Target::Scaled { .. } => &[0],
            Target::Process(p) => &p.tracked,
        }
    }

    /// (x_r, u_r) for the state `x` (measured) and the tracked outputs' setpoints `r`, into the
    /// first n and m entries of `x_r` and `u_r`. Allocation-free.
    pub fn compute(&mut self, x: &[f64], r: &[f64], x_r: &mut [f64], u_r: &mut [f64]) -> TargetStatus {
        match self {
            Target::Scaled { x_bar, u_bar } => {
                let r0 = r[0];
                x_r.iter_mut().zip(x_bar.iter()).for_each(|(out, g)| *out = r0 * g);
                u_r.iter_mut().zip(u_bar.iter()).for_each(|(out, g)| *out = r0 * g);
                TargetStatus::Exact
            }
            Target::Process(p) => p.compute(x, r, x_r, u_r),
        }
    }
}

/// A row a·u ≤ b₀ + coef·d̂_index of the steady input's constraints.
#[derive(Debug, Clone)]
struct SteadyRow {
    a: Vec<f64>,
    b0: f64,
    /// The disturbance estimate the bound moves with (output bounds), and how.
    estimate: Option<(usize, f64)>,
}

/// [`Target::Process`]: the data of the target calculation, factorized once.
pub struct ProcessTarget {
    tracked: Vec<usize>,
    /// States of the model state x (z's first), outputs p, inputs m.
    nx: usize,
    p: usize,
    m: usize,
    estimates: bool,
    /// (I − A)⁻¹ B, row-major nx × m.
    steady_state: Vec<f64>,
    /// G_t, row-major p_t × m: a target that misses the setpoints (more of them than the
    /// inputs can set) is relaxed, not exact.
    tracked_gain: Vec<f64>,
    /// P = G_t⁺, row-major m × p_t; N, row-major m × k.
    pinv: Vec<f64>,
    null: Vec<f64>,
    k: usize,
    u_target: Vec<f64>,
    /// The input box, which the target is clamped into against the solves' rounding.
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    rows: Vec<SteadyRow>,
    /// The QP in t (k ≥ 1) over the rows a·N t ≤ b − a·u_p.
    exact: Option<ActiveSetSolver<HeapStorage>>,
    /// The relaxed QP in u: min ‖G_t u − e‖² + ρ‖u − u_target‖² over the rows; its minimizer
    /// without rows is S e + s₀ (S row-major m × p_t).
    relaxed: ActiveSetSolver<HeapStorage>,
    relaxed_gain: Vec<f64>,
    relaxed_offset: Vec<f64>,
    // Scratch.
    e: Vec<f64>,
    d_hat: Vec<f64>,
    u_p: Vec<f64>,
    t0: Vec<f64>,
    t: Vec<f64>,
    w: Vec<f64>,
    u: Vec<f64>,
}

/// The weight of the preference in the relaxed target, relative to the setpoint error's.
const RELAXED_PREFERENCE: f64 = 1e-4;

impl ProcessTarget {
    fn new(config: &Config, process: &ProcessModel, origin: &str) -> Result<ProcessTarget, ConfigError> {
        let bad = |field: &str, message: String| ConfigError::Invalid {
            path: origin.to_string(),
            field: field.to_string(),
            message,
        };
        let model = &process.inputs;
        let (nx, m, p) = (model.n(), model.m(), model.p());
        let tracked = config.reference.outputs.clone();
        if let Some((i, &o)) = tracked.iter().enumerate().find(|(_, &o)| o >= p) {
            return Err(bad(&format!("reference.outputs[{i}]"), format!("{o} is not an output (the plant has {p})")));
        }
        // Every channel is first order with a positive time constant, so I − A is invertible.
        let steady = (DMatrix::<f64>::identity(nx, nx) - &model.a)
            .lu()
            .solve(&model.b)
            .ok_or_else(|| bad("plant.fopdt", "the model has no steady state".to_string()))?;
        let g = &model.c * &steady;
        let g_t = DMatrix::from_fn(tracked.len(), m, |i, j| g[(tracked[i], j)]);
        let svd = g_t.clone().svd(true, true);
        let tol = svd.singular_values.max() * 1e-10 * m.max(tracked.len()) as f64;
        let rank = svd.singular_values.iter().filter(|&&s| s > tol).count();
        let pinv = g_t.clone().pseudo_inverse(tol).map_err(|e| bad("plant.fopdt", e.to_string()))?;
        // N: the right singular vectors beyond the rank (a full V from the SVD of G_tᵀG_t).
        let v = (g_t.transpose() * &g_t).symmetric_eigen();
        let mut order: Vec<usize> = (0..m).collect();
        order.sort_by(|&a, &b| v.eigenvalues[a].total_cmp(&v.eigenvalues[b]));
        let k = m - rank;
        let null = DMatrix::from_fn(m, k, |i, j| v.eigenvectors[(i, order[j])]);
        let u_target = config.expert.u_target.clone().unwrap_or_else(|| vec![0.0; m]);

        let mut rows = Vec::new();
        let unit = |j: usize, sign: f64| (0..m).map(|c| if c == j { sign } else { 0.0 }).collect::<Vec<_>>();
        for j in 0..m {
            let (lo, hi) = (config.plant.u_min[j], config.plant.u_max[j]);
            if hi.is_finite() {
                rows.push(SteadyRow { a: unit(j, 1.0), b0: hi, estimate: None });
            }
            if lo.is_finite() {
                rows.push(SteadyRow { a: unit(j, -1.0), b0: -lo, estimate: None });
            }
        }
        let estimate = |i: usize, coef: f64| process.estimates_disturbance().then_some((i, coef));
        for i in 0..p {
            let g_row: Vec<f64> = g.row(i).iter().copied().collect();
            if let Some(hi) = config.expert.y_max.as_ref().map(|v| v[i]).filter(|v| v.is_finite()) {
                rows.push(SteadyRow { a: g_row.clone(), b0: hi, estimate: estimate(i, -1.0) });
            }
            if let Some(lo) = config.expert.y_min.as_ref().map(|v| v[i]).filter(|v| v.is_finite()) {
                rows.push(SteadyRow { a: g_row.iter().map(|x| -x).collect(), b0: -lo, estimate: estimate(i, 1.0) });
            }
        }
        let d = rows.len().max(1);
        let settings = SolverSettings::default();
        let setup = |e: learner::qp::SetupError| bad("plant.fopdt", format!("the target calculation: {e}"));
        let exact = if k > 0 {
            let mut solver = ActiveSetSolver::<HeapStorage>::with_capacity(k, d, settings).map_err(setup)?;
            let hessian: Vec<f64> = (0..k * k).map(|i| if i % (k + 1) == 0 { 2.0 } else { 0.0 }).collect();
            let null = &null;
            let t_rows: Vec<f64> = rows
                .iter()
                .flat_map(|row| (0..k).map(move |c| (0..m).map(|i| row.a[i] * null[(i, c)]).sum::<f64>()))
                .collect();
            solver.set_problem(&hessian, k, &t_rows).map_err(setup)?;
            Some(solver)
        } else {
            None
        };
        let gram = g_t.transpose() * &g_t + DMatrix::<f64>::identity(m, m) * RELAXED_PREFERENCE;
        let gram_inv = gram.clone().try_inverse().ok_or_else(|| bad("plant.fopdt", "singular target".to_string()))?;
        let relaxed_gain = &gram_inv * g_t.transpose();
        let relaxed_offset = &gram_inv * DVector::from_column_slice(&u_target) * RELAXED_PREFERENCE;
        let mut relaxed = ActiveSetSolver::<HeapStorage>::with_capacity(m, d, settings).map_err(setup)?;
        let u_rows: Vec<f64> = rows.iter().flat_map(|row| row.a.iter().copied()).collect();
        relaxed.set_problem((2.0 * &gram).transpose().as_slice(), m, &u_rows).map_err(setup)?;
        let row_major = |a: &DMatrix<f64>| a.transpose().as_slice().to_vec();
        let p_t = tracked.len();
        Ok(ProcessTarget {
            tracked,
            nx,
            p,
            m,
            estimates: process.estimates_disturbance(),
            steady_state: row_major(&steady),
            tracked_gain: row_major(&g_t),
            pinv: row_major(&pinv),
            null: row_major(&null),
            k,
            u_target,
            u_min: config.plant.u_min.clone(),
            u_max: config.plant.u_max.clone(),
            rows,
            exact,
            relaxed,
            relaxed_gain: row_major(&relaxed_gain),
            relaxed_offset: relaxed_offset.as_slice().to_vec(),
            e: vec![0.0; p_t],
            d_hat: vec![0.0; p],
            u_p: vec![0.0; m],
            t0: vec![0.0; k.max(1)],
            t: vec![0.0; k.max(1)],
            w: vec![0.0; d],
            u: vec![0.0; m],
        })
    }

    fn compute(&mut self, z: &[f64], r: &[f64], x_r: &mut [f64], u_r: &mut [f64]) -> TargetStatus {
        let (nx, m, p, k) = (self.nx, self.m, self.p, self.k);
        for i in 0..p {
            self.d_hat[i] = if self.estimates { z[nx + i] } else { 0.0 };
        }
        for (i, &o) in self.tracked.iter().enumerate() {
            self.e[i] = r[i] - self.d_hat[o];
        }
        let p_t = self.tracked.len();
        for i in 0..m {
            self.u_p[i] = (0..p_t).map(|j| self.pinv[i * p_t + j] * self.e[j]).sum();
        }
        // The rows' right-hand sides at this d̂, in u: b = b₀ + coef·d̂.
        let rhs = |row: &SteadyRow, d_hat: &[f64]| row.b0 + row.estimate.map_or(0.0, |(i, coef)| coef * d_hat[i]);
        let mut status = TargetStatus::Exact;
        let mut solved = false;
        if let Some(solver) = self.exact.as_mut() {
            for c in 0..k {
                self.t0[c] = (0..m).map(|i| self.null[i * k + c] * (self.u_target[i] - self.u_p[i])).sum();
            }
            for (w, row) in self.w.iter_mut().zip(&self.rows) {
                *w = rhs(row, &self.d_hat) - row.a.iter().zip(&self.u_p).map(|(a, u)| a * u).sum::<f64>();
            }
            let report = solver.solve(&self.t0[..k], &self.w[..self.rows.len()], &mut self.t[..k]);
            if report.status == SolveStatus::Optimal {
                for i in 0..m {
                    self.u[i] = self.u_p[i] + (0..k).map(|c| self.null[i * k + c] * self.t[c]).sum::<f64>();
                }
                solved = true;
            }
        } else {
            // The setpoints fix u: it is the target if it keeps the bounds.
            let fits = self.rows.iter().all(|row| {
                let lhs: f64 = row.a.iter().zip(&self.u_p).map(|(a, u)| a * u).sum();
                let b = rhs(row, &self.d_hat);
                lhs <= b + 1e-9 * (1.0 + b.abs())
            });
            if fits {
                self.u.copy_from_slice(&self.u_p);
                solved = true;
            }
        }
        if solved {
            let scale = 1.0 + self.e.iter().fold(0.0f64, |a, e| a.max(e.abs()));
            let missed = (0..p_t).any(|i| {
                let y: f64 = (0..m).map(|j| self.tracked_gain[i * m + j] * self.u[j]).sum();
                (y - self.e[i]).abs() > 1e-9 * scale
            });
            if missed {
                status = TargetStatus::Relaxed;
            }
        } else {
            status = TargetStatus::Relaxed;
            for i in 0..m {
                self.u_p[i] =
                    self.relaxed_offset[i] + (0..p_t).map(|j| self.relaxed_gain[i * p_t + j] * self.e[j]).sum::<f64>();
            }
            for (w, row) in self.w.iter_mut().zip(&self.rows) {
                *w = rhs(row, &self.d_hat);
            }
            let report = self.relaxed.solve(&self.u_p, &self.w[..self.rows.len()], &mut self.u);
            if report.status != SolveStatus::Optimal {
                // Bounds that contradict each other (an output bound out of the box's reach under
                // this disturbance): the unconstrained steady input, which the MPC then bounds.
                self.u.copy_from_slice(&self.u_p);
            }
        }
        // The relaxed problem's Hessian is ill-conditioned by the preference's small weight: its
        // optimum sits on a bound to rounding only.
        for (u, (lo, hi)) in self.u.iter_mut().zip(self.u_min.iter().zip(&self.u_max)) {
            *u = u.clamp(*lo, *hi);
        }
        for i in 0..nx {
            x_r[i] = (0..m).map(|j| self.steady_state[i * m + j] * self.u[j]).sum();
        }
        if self.estimates {
            x_r[nx..nx + p].copy_from_slice(&self.d_hat);
        }
        u_r[..m].copy_from_slice(&self.u);
        status
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::plant::nominal_model;

    fn fractionator() -> (Config, DiscreteModel) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/fractionator.toml");
        let c = Config::from_toml_str(&std::fs::read_to_string(path).unwrap(), path).unwrap();
        let model = nominal_model(&c.plant).unwrap();
        (c, model)
    }

    /// (I − A) x_r = B u_r on the model state, d̂ carried, and the outputs at steady state.
    fn steady_outputs(model: &DiscreteModel, x_r: &[f64], u_r: &[f64]) -> DVector<f64> {
        let (x, u) = (DVector::from_column_slice(x_r), DVector::from_column_slice(u_r));
        let next = &model.a * &x + &model.b * &u;
        assert!((next - &x).amax() < 1e-12, "x_r is a steady state of u_r");
        &model.c * x
    }

    #[test]
    fn a_process_target_meets_the_setpoints_under_the_disturbance_estimate_within_the_bounds() {
        let (c, model) = fractionator();
        let mut target = Target::new(&c, &model, "t").unwrap();
        assert_eq!(target.tracked(), &[0, 1]);
        let (mut x_r, mut u_r) = (vec![0.0; 33], vec![0.0; 3]);
        let mut z = vec![0.0; 33];
        let mut on_the_bound = 0;
        for (i, (r1, r2)) in [(0.0, 0.0), (0.3, -0.2), (-0.4, 0.4), (0.2, 0.3), (-0.3, -0.3)].into_iter().enumerate() {
            for (j, d_hat) in [[0.0, 0.0, 0.0], [0.3, -0.2, 0.6], [-0.4, 0.1, -0.6]].into_iter().enumerate() {
                z[30..].copy_from_slice(&d_hat);
                // Some model state, which the target must not depend on beyond d̂.
                z[..30].iter_mut().enumerate().for_each(|(k, v)| *v = 0.01 * (k + i + j) as f64);
                let status = target.compute(&z, &[r1, r2], &mut x_r, &mut u_r);
                assert_eq!(status, TargetStatus::Exact, "r = ({r1}, {r2}), d̂ = {d_hat:?}");
                let y = steady_outputs(&model, &x_r, &u_r);
                assert!((y[0] - r1).abs() < 1e-12 && (y[1] - r2).abs() < 1e-12, "y = {y}");
                assert_eq!(&x_r[30..], &d_hat, "the estimate carried");
                assert!(u_r.iter().all(|u| u.abs() <= 0.5 + 1e-12), "u_r = {u_r:?}");
                assert!(y[2] >= -0.5 - 1e-12, "y7 = {}", y[2]);
                on_the_bound += usize::from((y[2] + 0.5).abs() < 1e-9);
            }
        }
        // u3's preference for −0.5 pulls y7 down to its bound on some of these.
        assert!(on_the_bound >= 3, "{on_the_bound} targets on the y7 bound");
    }

    #[test]
    fn setpoints_out_of_reach_give_the_nearest_steady_state_within_the_bounds() {
        let (c, model) = fractionator();
        let mut target = Target::new(&c, &model, "t").unwrap();
        let (mut x_r, mut u_r) = (vec![0.0; 33], vec![0.0; 3]);
        let status = target.compute(&[0.0; 33], &[10.0, -10.0], &mut x_r, &mut u_r);
        assert_eq!(status, TargetStatus::Relaxed);
        assert!(u_r.iter().all(|u| u.abs() <= 0.5 + 1e-12), "u_r = {u_r:?}");
        let y = steady_outputs(&model, &x_r, &u_r);
        assert!(y[2] >= -0.5 - 1e-9, "y7 = {}", y[2]);
        assert!(y[0] > 0.0 && y[1] < 0.0, "towards the setpoints: y = {y}");
    }

    #[test]
    fn more_setpoints_than_inputs_are_met_only_when_consistent() {
        // One input, two outputs with gains 2 and 1: only r = (2c, c) is a steady state.
        let text = "[plant]\nkind = \"fopdt\"\nsample_period = 1.0\nu_min = [-10.0]\nu_max = [10.0]\n\
                    x0 = [0.0, 0.0, 0.0, 0.0]\n[plant.fopdt]\ngains = [[2.0], [1.0]]\n\
                    time_constants = [[5.0], [3.0]]\ndelays = [[0.0], [0.0]]\n[expert]\nq = []\nq_y = [1.0, 1.0]\n\
                    r = [1.0]\n[reference]\nkind = \"steps\"\noutputs = [0, 1]\nsteps = [[0.0, 2.0, 1.0]]\n";
        let c = Config::from_toml_str(text, "two.toml").unwrap();
        let model = nominal_model(&c.plant).unwrap();
        let mut target = Target::new(&c, &model, "two.toml").unwrap();
        let (mut x_r, mut u_r) = (vec![0.0; model.n()], vec![0.0; 1]);
        assert_eq!(target.compute(&x_r.clone(), &[2.0, 1.0], &mut x_r, &mut u_r), TargetStatus::Exact);
        assert!((u_r[0] - 1.0).abs() < 1e-12);
        let z = vec![0.0; model.n()];
        assert_eq!(target.compute(&z, &[1.0, 1.0], &mut x_r, &mut u_r), TargetStatus::Relaxed);
        // The least-squares steady input of the two setpoints: (2·1 + 1·1) / (2² + 1²).
        assert!((u_r[0] - 0.6).abs() < 1e-3, "u_r = {}", u_r[0]);
    }

    #[test]
    fn the_helicopters_target_is_the_first_outputs_steady_state_scaled() {
        let c = Config::default_config();
        let model = nominal_model(&c.plant).unwrap();
        let mut target = Target::new(&c, &model, "t").unwrap();
        let (mut x_r, mut u_r) = ([0.0; 2], [0.0; 1]);
        assert_eq!(target.compute(&[0.3, 1.0], &[0.2], &mut x_r, &mut u_r), TargetStatus::Exact);
        let (x, u) = model.steady_state(0.2).unwrap();
        assert_eq!((x_r.as_slice(), u_r.as_slice()), (x.as_slice(), u.as_slice()));
    }
}
