//! The expert: the tracking MPC (20) with horizon N, on the learner's active-set solver or on
//! clarabel.
//!
//! ```text
//!   V_N*(x) = min  Σ_{i<N} ‖x_i − x_r‖²_Q + ‖u_i − u_r‖²_R + ‖x_N − x_r‖²_P          (19), (20)
//!             s.t. x₀ = x,  x_{i+1} = A x_i + B u_i,  u_min ≤ u_i ≤ u_max,  x_min ≤ x_{i+1} ≤ x_max,
//!                  G x_{i+1} ≤ g
//! ```
//!
//! The general rows G x ≤ g are what a process plant's constraints become on its state: an
//! output bound (a row of C), or a rate bound |u_k − u_{k−1}| ≤ δ, which is a row on x_{k+1}
//! when the state carries the inputs' last two values (`model::plant::process`).
//!
//! P solves the discrete Riccati equation, so without active constraints the MPC is the LQR law
//! u = u_r − K(x − x_r). The dynamic-programming split (21) gives the tail cost
//! F*(x, u) = V_{N−1}*(A x + B u) (optimal cost after the first input u), and the MPC's cost with
//! the first input fixed, J(x, u) = c(x, u) + F*(x, u), whose minimum over u is V_N*(x).
//!
//! # Two solvers of the same problem
//! [`ExpertSolver::ActiveSet`] (the default, [`condensed`]): the states eliminated, the N·m
//! inputs the only variables, solved by the learner's own dual active-set method warm-started
//! from the previous sample's active set — exact to rounding, and microseconds per sample.
//! [`ExpertSolver::Clarabel`] ([`clarabel`]): the sparse formulation for clarabel's interior
//! point method, exact to its tolerances; kept as the reference and for horizons too long to
//! condense. Both give V_N*(x), the tail F*(x, u₀*) and J(x, u); J(x, u) uses a second problem
//! of horizon N − 1 started at x₁ = A x + B u, built on first use.
//!
//! # What can go wrong
//! Set-up mistakes (dimensions, non-finite weights, R not positive definite, no Riccati solution,
//! a condensed problem too large to hold) are [`ExpertError`]s. Per solve, an infeasible state
//! (only possible with state bounds), an iteration limit or a numerical failure are
//! [`SolveOutcome`] values in the [`ExpertReport`]; a non-finite x or target gives
//! [`SolveOutcome::InvalidInput`] without calling a solver.

pub mod clarabel;
pub mod condensed;

use crate::clarabel_util::SolveOutcome;
use crate::riccati::{solve_dare, RiccatiError};
use ::clarabel::solver::{DefaultSettings, DefaultSettingsBuilder};
use nalgebra::{DMatrix, DVector};

pub use model::config::ExpertSolver;

/// The MPC problem data (20). Bounds use ±∞ for "open".
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertProblem {
    /// A, n×n (discrete time).
    pub a: DMatrix<f64>,
    /// B, n×m.
    pub b: DMatrix<f64>,
    /// Stage weight Q ⪰ 0, n×n.
    pub q: DMatrix<f64>,
    /// Stage weight R ≻ 0, m×m.
    pub r: DMatrix<f64>,
    /// Terminal weight; `None` computes it from the discrete Riccati equation.
    pub p: Option<DMatrix<f64>>,
    /// Horizon N ≥ 1.
    pub horizon: usize,
    /// Lower input bounds (m numbers, −∞ for open).
    pub u_min: Vec<f64>,
    /// Upper input bounds (m numbers, +∞ for open).
    pub u_max: Vec<f64>,
    /// Optional lower state bounds on x₁ … x_N (n numbers).
    pub x_min: Option<Vec<f64>>,
    /// Optional upper state bounds on x₁ … x_N (n numbers).
    pub x_max: Option<Vec<f64>>,
    /// General rows G x ≤ g on x₁ … x_N: G's rows (n numbers each).
    pub state_rows: Vec<Vec<f64>>,
    /// g (one number per row of G).
    pub state_rhs: Vec<f64>,
}

impl ExpertProblem {
    /// A problem with diagonal weights, an input box, no state bounds and the Riccati terminal
    /// cost.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        q_diag: &[f64],
        r_diag: &[f64],
        horizon: usize,
        u_min: &[f64],
        u_max: &[f64],
    ) -> ExpertProblem {
        ExpertProblem {
            a,
            b,
            q: DMatrix::from_diagonal(&DVector::from_column_slice(q_diag)),
            r: DMatrix::from_diagonal(&DVector::from_column_slice(r_diag)),
            p: None,
            horizon,
            u_min: u_min.to_vec(),
            u_max: u_max.to_vec(),
            x_min: None,
            x_max: None,
            state_rows: Vec::new(),
            state_rhs: Vec::new(),
        }
    }

    /// From a validated configuration on its controller's model (`Scenario::model`): the
    /// `[expert]` weights and bounds, the plant's input box, and the general state rows of
    /// output and rate bounds ([`model::problem`]).
    ///
    /// # Errors
    /// As [`model::problem::state_problem`] (never for a configuration `Config::validate`
    /// accepted).
    pub fn from_config(
        model: &model::plant::DiscreteModel,
        config: &model::config::Config,
    ) -> Result<ExpertProblem, model::config::ConfigError> {
        let general = model::problem::state_problem(config, model, "<configuration>")?;
        let (expert, plant) = (&config.expert, &config.plant);
        let mut p = ExpertProblem::new(
            model.a.clone(),
            model.b.clone(),
            &vec![0.0; model.n()],
            &expert.r,
            expert.horizon,
            &plant.u_min,
            &plant.u_max,
        );
        p.q = general.q;
        p.x_min = expert.x_min.clone();
        p.x_max = expert.x_max.clone();
        p.state_rows = general.rows;
        p.state_rhs = general.rhs;
        Ok(p)
    }

    /// States n.
    pub fn n(&self) -> usize {
        self.a.nrows()
    }

    /// Inputs m.
    pub fn m(&self) -> usize {
        self.b.ncols()
    }

    /// Every constraint on a predicted state as a row e x ≤ b: the finite upper bounds
    /// (e = e_c), the finite lower bounds (e = −e_c), component by component, then G x ≤ g.
    /// The order the solvers' rows and multipliers follow.
    pub fn state_constraint_rows(&self) -> Vec<(Vec<f64>, f64)> {
        let n = self.n();
        let unit = |c: usize, sign: f64| -> Vec<f64> { (0..n).map(|k| if k == c { sign } else { 0.0 }).collect() };
        let mut rows = Vec::new();
        for c in 0..n {
            for (bounds, sign) in [(&self.x_max, 1.0), (&self.x_min, -1.0)] {
                if let Some(b) = bounds.as_ref().map(|v| v[c]).filter(|b| b.is_finite()) {
                    rows.push((unit(c, sign), sign * b));
                }
            }
        }
        rows.extend(self.state_rows.iter().cloned().zip(self.state_rhs.iter().copied()));
        rows
    }
}

/// Why an expert could not be built. These are set-up mistakes, not outcomes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExpertError {
    /// A dimension is inconsistent.
    #[error("expert MPC: {0}")]
    Dimension(String),
    /// A weight or bound is NaN, a bound interval is empty, or a weight is not (semi)definite.
    #[error("expert MPC: {0}")]
    Invalid(String),
    /// The terminal cost could not be computed.
    #[error("expert MPC terminal cost: {0}")]
    Riccati(#[from] RiccatiError),
    /// clarabel refused the problem data or settings.
    #[error("expert MPC: clarabel refused the problem: {0}")]
    Clarabel(String),
}

/// Which solver, and the tuning of clarabel's interior-point solves (clarabel's defaults, with
/// presolve off — data updates need it off — and quiet output).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertSettings {
    /// Which solver solves the MPC.
    pub solver: ExpertSolver,
    /// Iteration bound per solve (clarabel's; the active-set solver's is
    /// [`condensed::max_iterations`] of the problem's size).
    pub max_iter: u32,
    /// Absolute duality-gap tolerance.
    pub tol_gap_abs: f64,
    /// Relative duality-gap tolerance.
    pub tol_gap_rel: f64,
    /// Feasibility tolerance.
    pub tol_feas: f64,
    /// Ruiz equilibration of the data (done once at set-up).
    pub equilibrate: bool,
    /// Time budget per clarabel solve, seconds (`None`: none). A solve over it ends with
    /// [`SolveOutcome::IterationLimit`] and no advice. The active-set solver has no clock (it
    /// is the learner's, no_std): its iteration bound is its budget.
    pub time_limit_s: Option<f64>,
}

impl Default for ExpertSettings {
    fn default() -> Self {
        ExpertSettings {
            solver: ExpertSolver::ActiveSet,
            max_iter: 100,
            tol_gap_abs: 1e-8,
            tol_gap_rel: 1e-8,
            tol_feas: 1e-8,
            equilibrate: true,
            time_limit_s: None,
        }
    }
}

impl ExpertSettings {
    /// clarabel with its default tolerances (1e-8).
    pub fn clarabel() -> ExpertSettings {
        ExpertSettings { solver: ExpertSolver::Clarabel, ..ExpertSettings::default() }
    }

    /// clarabel with tight tolerances (1e-11), for reference solutions in tests.
    pub fn tight() -> ExpertSettings {
        ExpertSettings {
            solver: ExpertSolver::Clarabel,
            tol_gap_abs: 1e-11,
            tol_gap_rel: 1e-11,
            tol_feas: 1e-11,
            ..ExpertSettings::default()
        }
    }

    pub(crate) fn to_clarabel(self) -> DefaultSettings<f64> {
        DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .max_iter(self.max_iter)
            .tol_gap_abs(self.tol_gap_abs)
            .tol_gap_rel(self.tol_gap_rel)
            .tol_feas(self.tol_feas)
            .equilibrate_enable(self.equilibrate)
            .time_limit(self.time_limit_s.unwrap_or(f64::INFINITY))
            .build()
            .expect("every field set is valid")
    }
}

/// What a solve reports. Values are meaningful only when `outcome.is_solved()`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertReport {
    /// The outcome of the solve.
    pub outcome: SolveOutcome,
    /// V_N*(x) (for [`ExpertMpc::solve`]) or J(x, u) (for [`ExpertMpc::cost_with_first_input`]).
    pub value: f64,
    /// The tail cost F*(x, u₀) of (21): the optimal cost after the first input.
    pub tail: f64,
    /// Iterations: rows added and dropped (active set), or interior-point iterations.
    pub iterations: u32,
    /// The solver's time for this solve, seconds: clarabel's own timer, or the active-set
    /// solve timed around the call (the u₀, W and value computations excluded).
    pub solve_time: f64,
}

impl ExpertReport {
    pub(crate) fn failed(outcome: SolveOutcome) -> ExpertReport {
        ExpertReport { outcome, value: f64::NAN, tail: f64::NAN, iterations: 0, solve_time: 0.0 }
    }
}

/// One horizon's problem, in the form of the chosen solver.
enum Horizon {
    Condensed(Box<condensed::CondensedQp>),
    Clarabel(Box<clarabel::HorizonQp>),
}

impl Horizon {
    fn build(
        problem: &ExpertProblem,
        p_terminal: &DMatrix<f64>,
        horizon: usize,
        settings: ExpertSettings,
    ) -> Result<Horizon, ExpertError> {
        Ok(match settings.solver {
            ExpertSolver::ActiveSet => {
                Horizon::Condensed(Box::new(condensed::CondensedQp::build(problem, p_terminal, horizon)?))
            }
            ExpertSolver::Clarabel => {
                Horizon::Clarabel(Box::new(clarabel::HorizonQp::build(problem, p_terminal, horizon, settings)?))
            }
        })
    }

    fn solve(
        &mut self,
        problem: &ExpertProblem,
        p_terminal: &DMatrix<f64>,
        x0: &[f64],
        x_r: &[f64],
        u_r: &[f64],
    ) -> ExpertReport {
        match self {
            Horizon::Condensed(qp) => qp.solve(x0, x_r, u_r),
            Horizon::Clarabel(qp) => qp.solve(problem, p_terminal, x0, x_r, u_r),
        }
    }

    fn first_input(&self, m: usize) -> &[f64] {
        match self {
            Horizon::Condensed(qp) => &qp.plan()[..m],
            Horizon::Clarabel(qp) => qp.first_input(m),
        }
    }
}

/// The expert MPC (20) for one LTI model, built once, solved per sample.
pub struct ExpertMpc {
    problem: ExpertProblem,
    p_terminal: DMatrix<f64>,
    settings: ExpertSettings,
    main: Horizon,
    /// Horizon N − 1 problem for J(x, u); `None` until first needed (and always for N = 1).
    tail: Option<Horizon>,
    /// Scratch x₁ = A x + B u (n).
    x1: Vec<f64>,
    /// The state of the last [`solve`](ExpertMpc::solve) (n).
    last_x: Vec<f64>,
    /// Scratch of [`active_beyond`](ExpertMpc::active_beyond): the bounds' multipliers of the
    /// inputs (N·m) and of the states (N·n), so the live trainer asks it without allocating.
    beyond_inputs: Vec<f64>,
    beyond_states: Vec<f64>,
}

impl std::fmt::Debug for ExpertMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ExpertMpc")
            .field("n", &self.problem.n())
            .field("m", &self.problem.m())
            .field("horizon", &self.problem.horizon)
            .finish()
    }
}

fn check_finite(what: &str, v: &[f64]) -> Result<(), ExpertError> {
    match v.iter().position(|x| x.is_nan()) {
        Some(i) => Err(ExpertError::Invalid(format!("{what}[{i}] is NaN"))),
        None => Ok(()),
    }
}

impl ExpertMpc {
    /// Validates the problem, solves the Riccati equation when no terminal weight is given, and
    /// builds the problem for the chosen solver. The only place that allocates, besides
    /// clarabel's own solves.
    ///
    /// # Errors
    /// [`ExpertError`] naming the field that is wrong.
    pub fn new(problem: ExpertProblem, settings: ExpertSettings) -> Result<ExpertMpc, ExpertError> {
        let (n, m) = (problem.n(), problem.m());
        if n == 0 || m == 0 || problem.a.ncols() != n || problem.b.nrows() != n {
            return Err(ExpertError::Dimension(format!(
                "A is {:?} and B {:?}: need A n×n and B n×m with n, m ≥ 1",
                problem.a.shape(),
                problem.b.shape()
            )));
        }
        if problem.q.shape() != (n, n) || problem.r.shape() != (m, m) {
            return Err(ExpertError::Dimension(format!(
                "Q is {:?} and R {:?} but n = {n}, m = {m}",
                problem.q.shape(),
                problem.r.shape()
            )));
        }
        if problem.horizon == 0 {
            return Err(ExpertError::Invalid("the horizon N must be at least 1".into()));
        }
        for (what, v) in [("u_min", &problem.u_min), ("u_max", &problem.u_max)] {
            if v.len() != m {
                return Err(ExpertError::Dimension(format!("{what} has {} numbers but m = {m}", v.len())));
            }
            check_finite(what, v)?;
        }
        for i in 0..m {
            if problem.u_min[i] > problem.u_max[i] {
                return Err(ExpertError::Invalid(format!(
                    "u_min[{i}] = {} is above u_max[{i}] = {}",
                    problem.u_min[i], problem.u_max[i]
                )));
            }
        }
        for (what, v) in [("x_min", &problem.x_min), ("x_max", &problem.x_max)] {
            if let Some(v) = v {
                if v.len() != n {
                    return Err(ExpertError::Dimension(format!("{what} has {} numbers but n = {n}", v.len())));
                }
                check_finite(what, v)?;
            }
        }
        if let (Some(lo), Some(hi)) = (&problem.x_min, &problem.x_max) {
            if let Some(i) = (0..n).find(|&i| lo[i] > hi[i]) {
                return Err(ExpertError::Invalid(format!("x_min[{i}] = {} is above x_max[{i}] = {}", lo[i], hi[i])));
            }
        }
        if problem.state_rows.len() != problem.state_rhs.len() {
            return Err(ExpertError::Dimension(format!(
                "G has {} rows but g has {} numbers",
                problem.state_rows.len(),
                problem.state_rhs.len()
            )));
        }
        for (j, (row, rhs)) in problem.state_rows.iter().zip(&problem.state_rhs).enumerate() {
            if row.len() != n {
                return Err(ExpertError::Dimension(format!("G row {j} has {} numbers but n = {n}", row.len())));
            }
            if row.iter().any(|v| !v.is_finite()) || rhs.is_nan() {
                return Err(ExpertError::Invalid(format!("G row {j} or g[{j}] is not finite")));
            }
        }
        for (what, mat) in [("A", &problem.a), ("B", &problem.b), ("Q", &problem.q), ("R", &problem.r)] {
            if mat.iter().any(|x| !x.is_finite()) {
                return Err(ExpertError::Invalid(format!("{what} has a non-finite entry")));
            }
        }
        let r_sym = 0.5 * (&problem.r + problem.r.transpose());
        if r_sym.clone().cholesky().is_none() {
            return Err(ExpertError::Invalid("R must be positive definite".into()));
        }
        let q_sym = 0.5 * (&problem.q + problem.q.transpose());
        if q_sym.symmetric_eigenvalues().min() < -1e-12 * (1.0 + q_sym.norm()) {
            return Err(ExpertError::Invalid("Q must be positive semidefinite".into()));
        }
        let p_terminal = match &problem.p {
            Some(p) if p.shape() == (n, n) => 0.5 * (p + p.transpose()),
            Some(p) => return Err(ExpertError::Dimension(format!("P is {:?} but n = {n}", p.shape()))),
            None => solve_dare(&problem.a, &problem.b, &q_sym, &r_sym)?,
        };
        let mut problem = problem;
        problem.q = q_sym;
        problem.r = r_sym;
        let main = Horizon::build(&problem, &p_terminal, problem.horizon, settings)?;
        let horizon = problem.horizon;
        Ok(ExpertMpc {
            problem,
            p_terminal,
            settings,
            main,
            tail: None,
            x1: vec![0.0; n],
            last_x: vec![0.0; n],
            beyond_inputs: vec![0.0; horizon * m],
            beyond_states: vec![0.0; horizon * n],
        })
    }

    /// The problem.
    pub fn problem(&self) -> &ExpertProblem {
        &self.problem
    }

    /// The terminal weight P in use.
    pub fn terminal_weight(&self) -> &DMatrix<f64> {
        &self.p_terminal
    }

    /// The stage cost c(x, u) = ‖x − x_r‖²_Q + ‖u − u_r‖²_R of (19).
    pub fn stage_cost(&self, x: &[f64], u: &[f64], x_r: &[f64], u_r: &[f64]) -> f64 {
        quad(&self.problem.q, x, x_r) + quad(&self.problem.r, u, u_r)
    }

    /// Solves the MPC (20) from x for the target (x_r, u_r); writes u₀* into `u0` (m entries) and
    /// reports V_N*(x) and the tail F*(x, u₀*) = V_N*(x) − c(x, u₀*).
    ///
    /// On an outcome other than solved, `u0` is left as the solver's last iterate clamped into
    /// the input box (or untouched for [`SolveOutcome::InvalidInput`]) and the values are NaN.
    ///
    /// # Panics
    /// When a slice is shorter than n (x, x_r) or m (u_r, u0): a programming error.
    pub fn solve(&mut self, x: &[f64], x_r: &[f64], u_r: &[f64], u0: &mut [f64]) -> ExpertReport {
        let (n, m) = (self.problem.n(), self.problem.m());
        let (x, x_r, u_r) = (&x[..n], &x_r[..n], &u_r[..m]);
        if x.iter().chain(x_r).chain(u_r).any(|v| !v.is_finite()) {
            return ExpertReport::failed(SolveOutcome::InvalidInput);
        }
        self.last_x.copy_from_slice(x);
        let report = self.main.solve(&self.problem, &self.p_terminal, x, x_r, u_r);
        u0[..m].copy_from_slice(self.main.first_input(m));
        if !report.outcome.is_solved() {
            for i in 0..m {
                u0[i] = u0[i].max(self.problem.u_min[i]).min(self.problem.u_max[i]);
            }
            return report;
        }
        let c0 = self.stage_cost(x, &u0[..m], x_r, u_r);
        ExpertReport { tail: report.value - c0, ..report }
    }

    /// The plan u₀* … u_{N−1}* of the last [`solve`](Self::solve) (N·m entries of `plan`).
    ///
    /// # Panics
    /// When `plan` is shorter than N·m: a programming error.
    pub fn plan_into(&self, plan: &mut [f64]) {
        let (n, m, horizon) = (self.problem.n(), self.problem.m(), self.problem.horizon);
        match &self.main {
            Horizon::Condensed(qp) => plan[..horizon * m].copy_from_slice(qp.plan()),
            Horizon::Clarabel(qp) => {
                for i in 0..horizon {
                    plan[i * m..(i + 1) * m].copy_from_slice(&qp.variables()[i * (n + m)..i * (n + m) + m]);
                }
            }
        }
    }

    /// Whether the plan of the last [`solve`](Self::solve) has a constraint active after its
    /// first `steps` inputs: an input bound on u_k, k ≥ `steps`, or a state bound on x_k,
    /// k > `steps`. Then no `steps`-step quadratic cost reproduces the plan's first inputs
    /// (`crate::kkt`). The active-set solver says it by a nonzero multiplier; for clarabel, whose
    /// duals are not exact, a bound within 1e-7 (relative) of the plan or its predicted states
    /// counts. Allocation-free for the active-set solver.
    pub fn active_beyond(&mut self, steps: usize) -> bool {
        let (n, m, horizon) = (self.problem.n(), self.problem.m(), self.problem.horizon);
        if steps >= horizon {
            return false;
        }
        if let Horizon::Condensed(qp) = &mut self.main {
            qp.bound_multipliers(&mut self.beyond_inputs, &mut self.beyond_states);
            // beyond_states[i·n + c] is x_{i+1}'s: x_k with k > steps is i ≥ steps.
            return self.beyond_inputs[steps * m..].iter().chain(&self.beyond_states[steps * n..]).any(|&v| v != 0.0);
        }
        let mut plan = vec![0.0; horizon * m];
        self.plan_into(&mut plan);
        let near = |v: f64, bound: f64| bound.is_finite() && (v - bound).abs() <= 1e-7 * (1.0 + bound.abs());
        let p = &self.problem;
        let state_rows = p.state_constraint_rows();
        let mut x = DVector::from_column_slice(&self.last_x);
        for k in 0..horizon {
            let u = DVector::from_column_slice(&plan[k * m..(k + 1) * m]);
            if k >= steps && (0..m).any(|c| near(u[c], p.u_min[c]) || near(u[c], p.u_max[c])) {
                return true;
            }
            x = &p.a * x + &p.b * u;
            let at_bound = |(e, b): &(Vec<f64>, f64)| near(e.iter().zip(x.iter()).map(|(e, x)| e * x).sum(), *b);
            if k >= steps && state_rows.iter().any(at_bound) {
                return true;
            }
        }
        false
    }

    /// The condensed problem of the active-set solver (`None` for clarabel).
    pub fn condensed(&self) -> Option<&condensed::CondensedQp> {
        match &self.main {
            Horizon::Condensed(qp) => Some(qp),
            Horizon::Clarabel(_) => None,
        }
    }

    /// The net multipliers of the last [`solve`](Self::solve)'s bounds (see
    /// [`condensed::CondensedQp::bound_multipliers`]), for the active-set solver; `false` (and
    /// nothing written) for clarabel, whose duals are not exact.
    ///
    /// # Panics
    /// When `inputs` is shorter than N·m or `states` than N·n.
    pub fn bound_multipliers(&mut self, inputs: &mut [f64], states: &mut [f64]) -> bool {
        match &mut self.main {
            Horizon::Condensed(qp) => {
                qp.bound_multipliers(inputs, states);
                true
            }
            Horizon::Clarabel(_) => false,
        }
    }

    /// The MPC's cost with the first input fixed at `u`: J(x, u) = c(x, u) + F*(x, u), where
    /// F*(x, u) = V_{N−1}*(A x + B u) is the optimal tail (21). `value` is J, `tail` is F*.
    ///
    /// `u` outside the input box, or an x₁ = A x + B u outside the state box, gives
    /// [`SolveOutcome::Infeasible`] (J = +∞ there). The first call builds the horizon N − 1
    /// problem.
    ///
    /// # Panics
    /// When a slice is shorter than n or m.
    pub fn cost_with_first_input(&mut self, x: &[f64], u: &[f64], x_r: &[f64], u_r: &[f64]) -> ExpertReport {
        let (n, m) = (self.problem.n(), self.problem.m());
        let (x, u, x_r, u_r) = (&x[..n], &u[..m], &x_r[..n], &u_r[..m]);
        if x.iter().chain(u).chain(x_r).chain(u_r).any(|v| !v.is_finite()) {
            return ExpertReport::failed(SolveOutcome::InvalidInput);
        }
        let tol = 1e-12;
        if (0..m).any(|i| {
            u[i] > self.problem.u_max[i] + tol * (1.0 + u[i].abs())
                || u[i] < self.problem.u_min[i] - tol * (1.0 + u[i].abs())
        }) {
            return ExpertReport::failed(SolveOutcome::Infeasible);
        }
        for i in 0..n {
            self.x1[i] = (0..n).map(|k| self.problem.a[(i, k)] * x[k]).sum::<f64>()
                + (0..m).map(|k| self.problem.b[(i, k)] * u[k]).sum::<f64>();
        }
        let x1_out =
            (0..n).any(|i| {
                self.problem.x_max.as_ref().is_some_and(|hi| self.x1[i] > hi[i] + 1e-9 * (1.0 + hi[i].abs()))
                    || self.problem.x_min.as_ref().is_some_and(|lo| self.x1[i] < lo[i] - 1e-9 * (1.0 + lo[i].abs()))
            }) || self.problem.state_rows.iter().zip(&self.problem.state_rhs).any(|(row, &g)| {
                row.iter().zip(&self.x1).map(|(e, x)| e * x).sum::<f64>() > g + 1e-9 * (1.0 + g.abs())
            });
        if x1_out {
            return ExpertReport::failed(SolveOutcome::Infeasible);
        }
        let c0 = self.stage_cost(x, u, x_r, u_r);
        if self.problem.horizon == 1 {
            let tail = quad(&self.p_terminal, &self.x1, x_r);
            return ExpertReport {
                outcome: SolveOutcome::Optimal,
                value: c0 + tail,
                tail,
                iterations: 0,
                solve_time: 0.0,
            };
        }
        if self.tail.is_none() {
            match Horizon::build(&self.problem, &self.p_terminal, self.problem.horizon - 1, self.settings) {
                Ok(t) => self.tail = Some(t),
                // The main problem of the same structure was accepted, so this does not happen;
                // it is reported, not panicked.
                Err(_) => return ExpertReport::failed(SolveOutcome::NumericalError),
            }
        }
        let tail_qp = self.tail.as_mut().expect("built above");
        let report = tail_qp.solve(&self.problem, &self.p_terminal, &self.x1, x_r, u_r);
        if !report.outcome.is_solved() {
            return report;
        }
        ExpertReport { value: c0 + report.value, tail: report.value, ..report }
    }
}

/// (v − c)ᵀ W (v − c).
pub(crate) fn quad(w: &DMatrix<f64>, v: &[f64], c: &[f64]) -> f64 {
    let k = w.nrows();
    let mut total = 0.0;
    for i in 0..k {
        let di = v[i] - c[i];
        if di == 0.0 {
            continue;
        }
        for j in 0..k {
            total += di * w[(i, j)] * (v[j] - c[j]);
        }
    }
    total
}
