//! `controller eval`: the learned policy h_θ (eq. (5)) evaluated offline on a file of states.
//!
//! θ (JSON) and the constraints (TOML) are read and validated exactly as the hard loop would,
//! then each state of the state file is solved in file order by one [`Policy`], warm-started
//! from the previous state as in the loop, and the inputs are written with their statuses. A
//! non-optimal solve is an outcome, not an error: its row holds the solver's documented safe
//! fallback and its status word, and [`EvalSummary`] counts it. Only bad inputs fail the run.
//!
//! With `bench = Some(R)`, the whole sequence is solved R more times and each
//! [`Policy::evaluate`] call is timed on its own (u₀ = K s, W(s) and the active-set solve:
//! everything the loop does per tick). Nothing is subtracted; the cost of the clock itself is
//! reported separately as `timer_overhead_ns`.
//!
//! With `dump_qps = Some(FILE)`, the QPs of the sequence are written as JSON in the form another
//! QP solver takes (½ UᵀP U + fᵀU, simple bounds on U, general rows A U ≤ b), with the plan we
//! found for each: `scripts/horizon_daqp.py` times DAQP on exactly these problems.

use crate::csv_io::{self, InputFileError, StateFileError};
use learner::limits::MAX_INPUTS;
use learner::policy::PolicyError;
use learner::qp::HeapStorage;
use learner::{LearnerConstraints, Policy, SolveStatus, SolverSettings, Theta};
use model::constraints::ConstraintSpec;
use model::ConstraintSpecError;
use serde::Serialize;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Instant;
use support::stats::LatencyRecorder;
use support::theta_file::ThetaFileError;
use support::ThetaJson;

/// Number of back-to-back clock reads whose median is `timer_overhead_ns`.
const TIMER_OVERHEAD_PAIRS: usize = 100_000;
/// How many non-optimal rows [`EvalSummary::first_non_optimal`] lists.
const LISTED_NON_OPTIMAL: usize = 5;

/// What `controller eval` is asked to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EvalArgs {
    /// θ in JSON (`theta_su`, `theta_uu`; other keys ignored).
    pub theta: PathBuf,
    /// The learner's constraints in TOML ([`ConstraintSpec`]).
    pub constraints: PathBuf,
    /// The states: header `s0,…,s{n_s−1}`, one state per row.
    pub states: PathBuf,
    /// Where the inputs go: `u0,…,u{m−1},status`, one row per state.
    pub out: PathBuf,
    /// Solve the whole sequence this many more times and time each solve.
    pub bench: Option<u32>,
    /// Write the sequence's QPs, and our plans, as JSON here ([`QpDump`]).
    pub dump_qps: Option<PathBuf>,
}

/// The QPs of a state sequence in a general QP solver's form: minimize ½ UᵀP U + f_kᵀU subject
/// to lo ≤ U ≤ hi and A U ≤ b_k, for state k; P = 2θ_UU, f_k = 2θ_sUᵀ s_k. The box rows of the
/// learner's constraints are the simple bounds; A holds the other rows.
#[derive(Debug, Clone, Serialize)]
pub struct QpDump {
    /// Decision dimension q = m·H.
    pub q: usize,
    /// P (q × q).
    pub p: Vec<Vec<f64>>,
    /// The general rows A (their number × q).
    pub a: Vec<Vec<f64>>,
    /// The decision box.
    pub lo: Vec<f64>,
    /// The decision box.
    pub hi: Vec<f64>,
    /// f_k per state.
    pub f: Vec<Vec<f64>>,
    /// b_k per state.
    pub b: Vec<Vec<f64>>,
    /// Our plan U_k per state (q entries).
    pub u: Vec<Vec<f64>>,
}

/// Rows per solve status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct StatusCounts {
    /// [`SolveStatus::Optimal`].
    pub optimal: usize,
    /// [`SolveStatus::IterationLimit`].
    pub iteration_limit: usize,
    /// [`SolveStatus::Infeasible`].
    pub infeasible: usize,
    /// [`SolveStatus::InvalidInput`].
    pub invalid_input: usize,
    /// [`SolveStatus::NotReady`].
    pub not_ready: usize,
    /// [`SolveStatus::Inaccurate`].
    pub inaccurate: usize,
}

impl StatusCounts {
    /// Counts one row.
    pub fn add(&mut self, status: SolveStatus) {
        match status {
            SolveStatus::Optimal => self.optimal += 1,
            SolveStatus::IterationLimit => self.iteration_limit += 1,
            SolveStatus::Infeasible => self.infeasible += 1,
            SolveStatus::InvalidInput => self.invalid_input += 1,
            SolveStatus::NotReady => self.not_ready += 1,
            SolveStatus::Inaccurate => self.inaccurate += 1,
        }
    }

    /// Rows whose status is not optimal.
    pub fn non_optimal(&self) -> usize {
        self.iteration_limit + self.infeasible + self.invalid_input + self.not_ready + self.inaccurate
    }
}

/// The timing of `--bench`: per-solve latencies over all passes. This is the JSON line printed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BenchReport {
    /// Passes over the whole sequence (R).
    pub passes: u32,
    /// States per pass.
    pub states: usize,
    /// Solves timed (passes × states).
    pub solves: u64,
    /// Median per-solve time.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Longest solve (exact).
    pub max_ns: u64,
    /// Shortest solve (exact).
    pub min_ns: u64,
    /// Mean per-solve time.
    pub mean_ns: f64,
    /// Median of back-to-back `Instant::now()` pairs: the floor included in every figure above.
    pub timer_overhead_ns: u64,
}

/// What a successful run did.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalSummary {
    /// Number of states (rows written).
    pub states: usize,
    /// Feature dimension n_s.
    pub n_s: usize,
    /// Number of inputs m.
    pub m: usize,
    /// Number of constraint rows d (input box rows included).
    pub constraint_rows: usize,
    /// Rows per status, from the pass that was written.
    pub status_counts: StatusCounts,
    /// The first few non-optimal rows: (line in the state file, status).
    pub first_non_optimal: Vec<(u64, SolveStatus)>,
    /// The timing, with `bench`.
    pub bench: Option<BenchReport>,
}

impl EvalSummary {
    /// Rows whose status is not optimal.
    pub fn non_optimal(&self) -> usize {
        self.status_counts.non_optimal()
    }
}

/// Why `controller eval` could not run. Every message names the file and what is wrong in it.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The θ file is missing, malformed, or θ ∉ Θ.
    #[error(transparent)]
    Theta(#[from] ThetaFileError),
    /// The constraint file is missing, malformed, or inconsistent with θ.
    #[error("{}", constraint_message(path, source))]
    Constraints {
        /// The constraint file.
        path: String,
        /// What is wrong.
        source: ConstraintSpecError,
    },
    /// The constraint file's horizon does not divide θ's decision dimension m·H.
    #[error(
        "{path}: horizon = {horizon}, but theta {theta} has {q} decisions, not m·{horizon} for any number of inputs m"
    )]
    Horizon {
        /// The constraint file.
        path: String,
        /// Its horizon H.
        horizon: usize,
        /// The θ file.
        theta: String,
        /// θ's decision dimension.
        q: usize,
    },
    /// A field of the constraint file has a number of inputs other than θ's m.
    #[error("{path}: {field}: {found} numbers where {m} were expected (theta {theta} has m = {m} inputs per step)")]
    InputDimension {
        /// The constraint file.
        path: String,
        /// The field (`u_min`, `M row 1`, `state.B row 0`).
        field: String,
        /// Numbers found.
        found: usize,
        /// The θ file.
        theta: String,
        /// θ's number of inputs.
        m: usize,
    },
    /// θ and the constraints could not be combined into a policy.
    #[error("{theta} with {constraints}: {source}")]
    Policy {
        /// The θ file.
        theta: String,
        /// The constraint file.
        constraints: String,
        /// What is wrong.
        source: PolicyError,
    },
    /// The state file is missing or malformed.
    #[error(transparent)]
    States(#[from] StateFileError),
    /// The output file could not be written (the previous one, if any, is untouched).
    #[error(transparent)]
    Output(#[from] InputFileError),
    /// The QP dump could not be written.
    #[error("{path}: {message}")]
    Dump {
        /// The dump file.
        path: String,
        /// What failed.
        message: String,
    },
}

/// The file errors of `support` (the θ file) and `model` already start with the file name; the others get it here.
fn constraint_message(path: &str, source: &ConstraintSpecError) -> String {
    match source {
        ConstraintSpecError::File { .. } => source.to_string(),
        _ => format!("{path}: {source}"),
    }
}

/// Runs `controller eval`: see the module documentation.
///
/// # Errors
/// An [`EvalError`] for every bad input, before anything is written; the output file is then
/// unchanged.
pub fn run_eval(args: &EvalArgs) -> Result<EvalSummary, EvalError> {
    let theta = Theta::read_json_file(&args.theta)?;
    let constraints = read_constraints(&args.constraints, &args.theta, &theta)?;
    let (m, n_s) = (constraints.m(), theta.n_s());
    let constraint_rows = constraints.d();
    // On the heap and with its solver sized for the problem, as the hard loop holds it: a policy
    // is hundreds of kB, and where on the stack it lands (ASLR) changes how its arrays share
    // cache sets, and with it the solve time.
    let refused = |source| EvalError::Policy {
        theta: args.theta.display().to_string(),
        constraints: args.constraints.display().to_string(),
        source,
    };
    let mut policy =
        Box::new(Policy::<HeapStorage>::with_storage(constraints, SolverSettings::default()).map_err(refused)?);
    policy.set_theta(&theta).map_err(refused)?;
    let states = csv_io::read_states(&args.states, n_s)?;
    log::info!(
        "{}: {} states, n_s = {n_s}, m = {m}, {constraint_rows} constraint rows",
        args.states.display(),
        states.len()
    );

    let mut inputs = vec![0.0; states.len() * m];
    let mut statuses = Vec::with_capacity(states.len());
    let mut status_counts = StatusCounts::default();
    let mut first_non_optimal = Vec::new();
    for (i, (s, u)) in states.iter().zip(inputs.chunks_exact_mut(m)).enumerate() {
        let report = policy.evaluate(s, u);
        status_counts.add(report.status);
        if !report.status.is_optimal() && first_non_optimal.len() < LISTED_NON_OPTIMAL {
            first_non_optimal.push((states.line(i), report.status));
        }
        statuses.push(report.status);
    }
    // Written before the benchmark: the file is the first pass, and a long benchmark that is
    // interrupted still leaves it.
    csv_io::write_inputs(&args.out, m, &inputs, &statuses)?;
    if let Some(path) = &args.dump_qps {
        let dump = qp_dump(&mut policy, &theta, &states);
        let text = serde_json::to_string(&dump)
            .map_err(|e| EvalError::Dump { path: path.display().to_string(), message: e.to_string() })?;
        support::fsutil::write_output(path, |w| w.write_all(text.as_bytes()))
            .map_err(|e| EvalError::Dump { path: path.display().to_string(), message: e.to_string() })?;
    }

    let bench = args.bench.map(|passes| bench(&mut policy, &states, m, passes));
    Ok(EvalSummary { states: states.len(), n_s, m, constraint_rows, status_counts, first_non_optimal, bench })
}

/// Reads and compiles the constraints against θ's dimensions (m = θ's m·H over the file's
/// horizon H), naming the field whose number of inputs differs from that m (the learner's `Mismatch` names the dimension, not the field).
fn read_constraints(path: &Path, theta_path: &Path, theta: &Theta) -> Result<LearnerConstraints, EvalError> {
    let name = path.display().to_string();
    let spec =
        ConstraintSpec::read_toml_file(path).map_err(|source| EvalError::Constraints { path: name.clone(), source })?;
    let (q, horizon) = (theta.decision_dim(), spec.horizon);
    if horizon == 0 || q % horizon != 0 {
        return Err(EvalError::Horizon { path: name, horizon, theta: theta_path.display().to_string(), q });
    }
    let m = q / horizon;
    let mut fields: Vec<(String, usize)> = Vec::new();
    if let Some(v) = &spec.u_min {
        fields.push(("u_min".into(), v.len()));
    }
    if let Some(v) = &spec.u_max {
        fields.push(("u_max".into(), v.len()));
    }
    fields.extend(spec.m_rows.iter().enumerate().map(|(i, row)| (format!("M row {i}"), row.len())));
    if let Some(state) = &spec.state {
        fields.extend(state.b.iter().enumerate().map(|(i, row)| (format!("state.B row {i}"), row.len())));
    }
    if let Some((field, found)) = fields.into_iter().find(|(_, len)| *len != m) {
        return Err(EvalError::InputDimension { path: name, field, found, theta: theta_path.display().to_string(), m });
    }
    spec.compile(Some(m), theta.n_s()).map_err(|source| EvalError::Constraints { path: name, source: source.into() })
}

/// The sequence's QPs in a general solver's form, and our plans (one more warm pass).
fn qp_dump(policy: &mut Policy<HeapStorage>, theta: &Theta, states: &csv_io::StateTable) -> QpDump {
    let c = policy.constraints().clone();
    let (q, n_s) = (c.decision_dim(), theta.n_s());
    let general: Vec<usize> = (0..c.d()).filter(|&j| !c.is_box_row(j)).collect();
    let (lo, hi) = c.decision_box();
    let mut dump = QpDump {
        q,
        p: (0..q).map(|i| (0..q).map(|j| 2.0 * theta.theta_uu(i, j)).collect()).collect(),
        a: general.iter().map(|&j| c.row(j)[..q].to_vec()).collect(),
        lo: lo.to_vec(),
        hi: hi.to_vec(),
        f: Vec::with_capacity(states.len()),
        b: Vec::with_capacity(states.len()),
        u: Vec::with_capacity(states.len()),
    };
    let (mut w, mut u) = (vec![0.0; c.d()], vec![0.0; c.m()]);
    for s in states.iter() {
        dump.f.push((0..q).map(|j| 2.0 * (0..n_s).map(|i| theta.theta_su(i, j) * s[i]).sum::<f64>()).collect());
        c.write_rhs(s, &mut w);
        dump.b.push(general.iter().map(|&j| w[j]).collect());
        policy.evaluate(s, &mut u);
        dump.u.push(policy.plan().to_vec());
    }
    dump
}

/// `passes` more warm passes over the states, each solve timed on its own.
fn bench(policy: &mut Policy<HeapStorage>, states: &csv_io::StateTable, m: usize, passes: u32) -> BenchReport {
    let timer_overhead_ns = timer_overhead_ns();
    let mut recorder = LatencyRecorder::new();
    let mut u = [0.0; MAX_INPUTS];
    for _ in 0..passes {
        for s in states.iter() {
            let start = Instant::now();
            // black_box: the solve must not be hoisted or merged across iterations.
            let report = policy.evaluate(black_box(s), &mut u[..m]);
            let elapsed = start.elapsed();
            black_box((&u, report));
            recorder.record_duration(elapsed);
        }
    }
    let summary = recorder.summary();
    BenchReport {
        passes,
        states: states.len(),
        solves: summary.count,
        p50_ns: summary.p50_ns,
        p99_ns: summary.p99_ns,
        p999_ns: summary.p999_ns,
        max_ns: summary.max_ns,
        min_ns: summary.min_ns,
        mean_ns: summary.mean_ns,
        timer_overhead_ns,
    }
}

/// Median of back-to-back `Instant::now()` pairs, in ns: what timing an empty body reports.
pub fn timer_overhead_ns() -> u64 {
    let mut recorder = LatencyRecorder::new();
    for _ in 0..TIMER_OVERHEAD_PAIRS {
        let start = Instant::now();
        let end = Instant::now();
        recorder.record_duration(end.duration_since(start));
    }
    recorder.quantile(0.5).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_counts_add_up() {
        let mut c = StatusCounts::default();
        for s in [SolveStatus::Optimal, SolveStatus::Infeasible, SolveStatus::Optimal, SolveStatus::IterationLimit] {
            c.add(s);
        }
        assert_eq!((c.optimal, c.non_optimal()), (2, 2));
    }

    #[test]
    fn the_timer_overhead_is_small_and_finite() {
        // Not a timing assertion: only that the measurement ran and is below a second.
        assert!(timer_overhead_ns() < 1_000_000_000);
    }
}
