//! Expert MPC (20) per-sample time on the helicopter, N = 75, along the paper's closed loop:
//! the default configuration (square reference of ±0.2 rad, period 20 s, 200 s = 10 000
//! samples), the expert driving the nominal model. Two problems: the paper's MPC (R = 0.005,
//! input box) and one with a pitch-rate bound |θ̇| ≤ 0.5 rad/s that the steps make active
//! (R = 1e-3). Each with the active-set expert (the default) and clarabel, on the same states.
//!
//! Per solve it prints p50/p99/max of the whole `ExpertMpc::solve` call (forming u₀ and W, the
//! solve, the value along the plan) and of the solver alone (`solve_time`), the share of samples
//! with an active row, and how far clarabel's first input is from the active-set expert's.
//!
//! `cargo bench -p trainer --bench expert_mpc`. With `MIMIC_MPC_DUMP=DIR` it also writes each
//! problem's condensed QP sequence (𝐇, the state rows, f and W per sample, the active-set plan
//! and its times) to `DIR/mpc_{name}.json`, and 2 000 random states of each problem to
//! `DIR/mpc_{name}_random.json`, which `scripts/expert_compare.py` solves with DAQP
//! warm-started, timed by DAQP's own C timer, side by side.

use model::config::Config;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;
use trainer::{ExpertMpc, ExpertProblem, ExpertSettings};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    support::stats::percentile(sorted, p).expect("the bench has samples")
}

/// One problem's condensed QP sequence, for DAQP.
#[derive(Serialize)]
struct Dump {
    name: String,
    inputs: usize,
    hessian: Vec<f64>,
    /// Simple bounds on every input.
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// The state rows (row-major) and, per sample, their right-hand sides.
    rows: Vec<f64>,
    f: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
    plan: Vec<Vec<f64>>,
    /// The active-set solve alone, ns.
    solve_ns: Vec<f64>,
}

struct Case {
    name: &'static str,
    r: f64,
    rate_bound: Option<f64>,
}

/// The condensed QP of the last solve into the dump (f = −𝐇u₀, the state rows' W, the plan).
fn record_qp(record: &mut Dump, mpc: &ExpertMpc, solve_time: f64) {
    let qp = mpc.condensed().expect("the default expert is condensed");
    let (data, inputs) = (qp.data(), record.inputs);
    if record.hessian.is_empty() {
        record.hessian = data.hessian.to_vec();
        record.rows = data.rows[data.first_state_row * inputs..].to_vec();
    }
    let f = (0..inputs).map(|i| -(0..inputs).map(|j| data.hessian[i * inputs + j] * data.u0[j]).sum::<f64>()).collect();
    record.f.push(f);
    record.b.push(data.w[data.first_state_row..].to_vec());
    record.plan.push(qp.plan().to_vec());
    record.solve_ns.push(solve_time * 1e9);
}

fn empty_dump(name: String, problem: &ExpertProblem) -> Dump {
    let (inputs, m) = (problem.horizon * problem.m(), problem.m());
    Dump {
        name,
        inputs,
        hessian: vec![],
        lo: (0..inputs).map(|i| problem.u_min[i % m]).collect(),
        hi: (0..inputs).map(|i| problem.u_max[i % m]).collect(),
        rows: vec![],
        f: vec![],
        b: vec![],
        plan: vec![],
        solve_ns: vec![],
    }
}

fn write_dump(dir: &std::path::Path, record: &Dump) {
    let path = dir.join(format!("mpc_{}.json", record.name));
    std::fs::write(&path, serde_json::to_string(record).unwrap()).unwrap();
    eprintln!("wrote {}", path.display());
}

/// Random states (pitch ±0.4 rad, rate ±0.6 rad/s, reference ±0.2 rad or 0), one after the
/// other: the warm start helps little. Only with a dump: for DAQP to check the answers away from
/// a trajectory.
fn random_states(case: &Case, samples: usize, dir: &std::path::Path) {
    let config = Config::default_config();
    let model = model::plant::nominal_model(&config.plant).unwrap();
    let problem = problem_of(case);
    let mut mpc = ExpertMpc::new(problem.clone(), ExpertSettings::default()).unwrap();
    let mut record = empty_dump(format!("{}_random", case.name), &problem);
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    let mut u = [0.0];
    while record.f.len() < samples {
        let x = [rng.gen_range(-0.4..0.4), rng.gen_range(-0.6..0.6)];
        let r = [-0.2, 0.0, 0.2][rng.gen_range(0..3)];
        let (x_r, u_r) = model.steady_state(r).unwrap();
        let rep = mpc.solve(&x, x_r.as_slice(), u_r.as_slice(), &mut u);
        // A rate that one step cannot bring inside a rate bound has no feasible plan.
        if rep.outcome.is_solved() {
            record_qp(&mut record, &mpc, rep.solve_time);
        }
    }
    write_dump(dir, &record);
}

/// The closed loop under the active-set expert; returns its states and targets.
fn closed_loop(case: &Case, samples: usize, dump: Option<&std::path::Path>) -> Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> {
    let config = Config::default_config();
    let model = model::plant::nominal_model(&config.plant).unwrap();
    let reference = model::reference::Reference::from_config(&config.reference).unwrap();
    let problem = problem_of(case);
    let mut mpc = ExpertMpc::new(problem.clone(), ExpertSettings::default()).unwrap();
    let mut x = nalgebra::DVector::from_column_slice(&config.plant.x0);
    let (mut whole, mut alone, mut states) = (vec![], vec![], vec![]);
    let (mut active, mut u) = (0usize, [0.0]);
    let mut record = empty_dump(case.name.into(), &problem);
    for k in 0..samples {
        let r = reference.value(k as f64 * config.plant.sample_period);
        let (x_r, u_r) = model.steady_state(r).unwrap();
        let start = Instant::now();
        let rep = mpc.solve(x.as_slice(), x_r.as_slice(), u_r.as_slice(), &mut u);
        whole.push(start.elapsed().as_secs_f64() * 1e6);
        alone.push(rep.solve_time * 1e6);
        assert!(rep.outcome.is_solved(), "{} sample {k}: {}", case.name, rep.outcome);
        let qp = mpc.condensed().expect("the default expert is condensed");
        active += usize::from(!qp.solver().active_set().is_empty());
        if dump.is_some() {
            record_qp(&mut record, &mpc, rep.solve_time);
        }
        states.push((x.as_slice().to_vec(), x_r.as_slice().to_vec(), u_r.as_slice().to_vec()));
        x = model.step(&x, &nalgebra::DVector::from_column_slice(&u));
    }
    if let Some(dir) = dump {
        write_dump(dir, &record);
    }
    print_row(case.name, "active set", &mut whole, &mut alone, active as f64 / samples as f64, None);
    states
}

fn problem_of(case: &Case) -> ExpertProblem {
    let config = Config::default_config();
    let model = model::plant::nominal_model(&config.plant).unwrap();
    let mut problem = ExpertProblem::from_config(&model, &config).expect("a validated configuration");
    problem.r = nalgebra::DMatrix::from_element(1, 1, case.r);
    if let Some(bound) = case.rate_bound {
        problem.x_min = Some(vec![f64::NEG_INFINITY, -bound]);
        problem.x_max = Some(vec![f64::INFINITY, bound]);
    }
    problem
}

/// clarabel on the same states; prints its call's times and its distance from the active-set
/// inputs.
fn clarabel_on(case: &Case, states: &[(Vec<f64>, Vec<f64>, Vec<f64>)]) {
    let mut exact = ExpertMpc::new(problem_of(case), ExpertSettings::default()).unwrap();
    let mut mpc = ExpertMpc::new(problem_of(case), ExpertSettings::clarabel()).unwrap();
    let (mut whole, mut diff) = (vec![], vec![]);
    let (mut u, mut u_exact) = ([0.0], [0.0]);
    for (x, x_r, u_r) in states {
        let start = Instant::now();
        let rep = mpc.solve(x, x_r, u_r, &mut u);
        whole.push(start.elapsed().as_secs_f64() * 1e6);
        assert!(rep.outcome.is_solved());
        exact.solve(x, x_r, u_r, &mut u_exact);
        diff.push((u[0] - u_exact[0]).abs());
    }
    diff.sort_by(f64::total_cmp);
    // clarabel's own solve_time reads several times the wall clock of the whole call here, so
    // only the call is shown.
    print_row(case.name, "clarabel", &mut whole, &mut [], f64::NAN, Some(&diff));
}

/// One row of the table; `alone` empty prints no solver-alone figures.
fn print_row(name: &str, solver: &str, whole: &mut [f64], alone: &mut [f64], active: f64, diff: Option<&[f64]>) {
    whole.sort_by(f64::total_cmp);
    alone.sort_by(f64::total_cmp);
    let alone = if alone.is_empty() {
        format!("{:>8} {:>8} {:>9}", "—", "—", "—")
    } else {
        format!("{:8.2} {:8.2} {:9.2}", percentile(alone, 0.5), percentile(alone, 0.99), alone[alone.len() - 1])
    };
    let active = if active.is_nan() { "      ".to_string() } else { format!("{:5.1}%", 100.0 * active) };
    let diff = diff.map_or(String::new(), |d| {
        format!("{:.1e} {:.1e} {:.1e}", percentile(d, 0.5), percentile(d, 0.99), d[d.len() - 1])
    });
    println!(
        "{name:<10} {solver:<10} | {:8.2} {:8.2} {:9.2} | {alone} | {active} | {diff}",
        percentile(whole, 0.5),
        percentile(whole, 0.99),
        whole[whole.len() - 1],
    );
}

fn main() {
    let samples = 10_000;
    let dump = std::env::var_os("MIMIC_MPC_DUMP").map(std::path::PathBuf::from);
    if let Some(dir) = &dump {
        std::fs::create_dir_all(dir).unwrap();
    }
    println!("N = 75, {samples} samples of the paper's closed loop; times in µs per sample");
    println!(
        "{:<10} {:<10} | {:>8} {:>8} {:>9} | {:>8} {:>8} {:>9} | active | |u − u_active_set| p50 p99 max (V)",
        "problem", "solver", "call p50", "p99", "max", "solve p50", "p99", "max"
    );
    let cases = [
        Case { name: "paper", r: 0.005, rate_bound: None },
        Case { name: "rate_bound", r: 1e-3, rate_bound: Some(0.5) },
    ];
    for case in &cases {
        let states = closed_loop(case, samples, dump.as_deref());
        clarabel_on(case, &states);
        if let Some(dir) = &dump {
            random_states(case, 2_000, dir);
        }
    }
    println!("(call: the whole ExpertMpc::solve, u₀ and W and the value included; solve: the solver alone)");
}
