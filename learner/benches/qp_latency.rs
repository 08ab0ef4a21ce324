//! Per-evaluation latency of the learner policy h_θ(s) (u₀ = K s, W(s), one active-set solve),
//! warm and cold, on slowly moving state trajectories like the controller's.
//!
//! `cargo bench -p learner --bench qp_latency` prints one line per (m, d) with p50/p99/p99.9/max
//! of individually timed evaluations, the timer's own overhead (median of back-to-back
//! `Instant::now()` pairs, *included* in every per-call figure), and the untimed batch mean.
//! Each case runs with the solver's workspace held by value (`fixed`, the no-allocator storage)
//! and sized for the case on the heap (`heap`, the controller's). Each is measured in 5 rounds of 20 000 evaluations; the reported figures are of the
//! round with the lowest p50, so that a scheduler hiccup in one round does not hide what the
//! code costs (the max is over all rounds, so it does show them).
//!
//! With `MIMIC_QP_DUMP=DIR` it also writes each case's QP sequence (H, f(s), the box, the general
//! rows and W(s), and our solution) to `DIR/qp_m{m}_d{d}.json`, for `scripts/daqp_compare.py`,
//! which times DAQP on exactly these QPs with DAQP's own C timer.
//!
//! With `MIMIC_QP_COUNT=m,d,N` it only makes N warm evaluations of case (m, d) (fixed storage),
//! untimed, for an instruction count that this VM's speed phases cannot move: under
//! `valgrind --tool=callgrind`, (Ir at N = 20000 − Ir at N = 0) / 20000 is one evaluation's.

use learner::qp::{FixedStorage, HeapStorage, Storage};
use learner::{LearnerConstraints, Policy, SolverSettings, Theta};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Instant;

const ROUNDS: usize = 5;
const SOLVES: usize = 20_000;

struct Case {
    m: usize,
    d: usize,
    n_s: usize,
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let (a, b): (f64, f64) = (rng.gen_range(1e-12..1.0), rng.gen());
    (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
}

/// A θ in Θ and constraints: the input box (2m rows) plus d − 2m general rows around the origin.
fn make_policy<S: Storage>(case: &Case, warm: bool, rng: &mut ChaCha8Rng) -> Box<Policy<S>> {
    let (m, d, n_s) = (case.m, case.d, case.n_s);
    let theta_su: Vec<Vec<f64>> = (0..n_s).map(|_| (0..m).map(|_| normal(rng)).collect()).collect();
    let a: Vec<Vec<f64>> = (0..m).map(|_| (0..m).map(|_| normal(rng)).collect()).collect();
    let theta_uu: Vec<Vec<f64>> = (0..m)
        .map(|i| {
            (0..m)
                .map(|j| f64::from(u8::from(i == j)) + (0..m).map(|k| a[k][i] * a[k][j]).sum::<f64>() / m as f64)
                .collect()
        })
        .collect();
    let theta = Theta::new(&theta_su, &theta_uu).expect("θ in Θ");
    let mut constraints = LearnerConstraints::new(m, n_s).expect("dimensions within capacity");
    constraints.add_input_box(Some(&vec![-1.0; m]), Some(&vec![1.0; m])).expect("valid box");
    for _ in 0..d.saturating_sub(2 * m) {
        let row: Vec<f64> = (0..m).map(|_| normal(rng)).collect();
        let norm = row.iter().map(|x| x * x).sum::<f64>().sqrt();
        constraints.add_row(&row, norm * rng.gen_range(0.6..1.2)).expect("valid row");
    }
    let settings = SolverSettings { warm_start: warm, ..SolverSettings::default() };
    let mut policy = Box::new(Policy::<S>::with_storage(constraints, settings).expect("the storage holds the case"));
    policy.set_theta(&theta).expect("θ fits");
    policy
}

/// States along slow sinusoids, one sample apart per tick, scaled so that the constraints are
/// active on a good part of the trajectory.
fn trajectory(n_s: usize, len: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
    let freq: Vec<f64> = (0..n_s).map(|_| rng.gen_range(0.2..1.0)).collect();
    let phase: Vec<f64> = (0..n_s).map(|_| rng.gen_range(0.0..6.3)).collect();
    (0..len).map(|t| (0..n_s).map(|i| 0.8 * (freq[i] * t as f64 * 2e-3 + phase[i]).sin()).collect()).collect()
}

fn percentile(sorted: &[u64], q: f64) -> u64 {
    support::stats::percentile(sorted, q).expect("a bench round has samples")
}

fn timer_overhead_ns() -> u64 {
    let mut v: Vec<u64> = (0..10_000)
        .map(|_| {
            let a = Instant::now();
            let b = Instant::now();
            (b - a).as_nanos() as u64
        })
        .collect();
    v.sort_unstable();
    v[v.len() / 2]
}

/// Writes the first `count` QPs of the trajectory in DAQP's form (½uᵀHu + fᵀu, box as simple
/// bounds, general rows A u ≤ b) with our minimizers, as JSON.
fn dump_case<S: Storage>(dir: &str, case: &Case, policy: &mut Policy<S>, states: &[Vec<f64>], count: usize) {
    let theta = *policy.theta().expect("θ set");
    let (m, n_s) = (case.m, case.n_s);
    let c = policy.constraints().clone();
    let (lo, hi) = c.input_box();
    let (lo, hi) = (lo.to_vec(), hi.to_vec());
    // make_policy builds the box first: rows 0..2m are the box, the rest are general rows.
    let general: Vec<usize> = (2 * m..c.d()).collect();
    let h: Vec<Vec<f64>> = (0..m).map(|i| (0..m).map(|j| 2.0 * theta.theta_uu(i, j)).collect()).collect();
    let rows: Vec<Vec<f64>> = general.iter().map(|&j| c.row(j)[..m].to_vec()).collect();
    let mut f = Vec::new();
    let mut b = Vec::new();
    let mut u_ours = Vec::new();
    let mut w = vec![0.0; c.d()];
    let mut u = vec![0.0; m];
    for s in states.iter().take(count) {
        f.push((0..m).map(|j| 2.0 * (0..n_s).map(|i| theta.theta_su(i, j) * s[i]).sum::<f64>()).collect::<Vec<f64>>());
        c.write_rhs(s, &mut w);
        b.push(general.iter().map(|&j| w[j]).collect::<Vec<f64>>());
        policy.evaluate(s, &mut u);
        u_ours.push(u.clone());
    }
    let json = format!(
        "{{\"m\":{m},\"d\":{},\"H\":{:?},\"A\":{:?},\"u_lo\":{:?},\"u_hi\":{:?},\"f\":{:?},\"b\":{:?},\"u\":{:?}}}",
        c.d(),
        h,
        rows,
        lo,
        hi,
        f,
        b,
        u_ours
    );
    let path = format!("{dir}/qp_m{}_d{}.json", case.m, case.d);
    std::fs::write(&path, json).expect("write the QP dump");
    println!("wrote {path}");
}

fn main() {
    let cases = [
        Case { m: 1, d: 2, n_s: 6 },
        Case { m: 2, d: 4, n_s: 6 },
        Case { m: 3, d: 12, n_s: 6 },
        Case { m: 8, d: 16, n_s: 24 },
        Case { m: 8, d: 64, n_s: 24 },
    ];
    if let Ok(spec) = std::env::var("MIMIC_QP_COUNT") {
        if let Err(e) = count_only(&cases, &spec) {
            eprintln!("MIMIC_QP_COUNT={spec}: {e}");
            std::process::exit(2);
        }
        return;
    }
    let overhead = timer_overhead_ns();
    println!("timer overhead (median of back-to-back Instant::now pairs): {overhead} ns, included in p50..max");
    println!(
        "{:>2} {:>3} {:>3} {:>5} {:>5} | {:>6} {:>6} {:>7} {:>7} | {:>9} | {:>6} {:>6}",
        "m", "d", "n_s", "start", "store", "p50", "p99", "p99.9", "max", "batch_mean", "active", "iters"
    );
    for case in &cases {
        for warm in [true, false] {
            measure::<FixedStorage>(case, warm, "fixed");
            measure::<HeapStorage>(case, warm, "heap");
        }
    }
    println!(
        "(ns per policy evaluation; active = share of solves with at least one active row; iters = mean iterations)"
    );
}

/// `MIMIC_QP_COUNT=m,d,N`: N warm evaluations of case (m, d) on the trajectory `measure` uses.
fn count_only(cases: &[Case], spec: &str) -> Result<(), String> {
    let numbers =
        spec.split(',').map(|x| x.trim().parse::<usize>().map_err(|_| format!("{x:?} is not a whole number")));
    let numbers = numbers.collect::<Result<Vec<usize>, String>>()?;
    let &[m, d, count] = numbers.as_slice() else {
        return Err(format!("expected three whole numbers m,d,N, found {}", numbers.len()));
    };
    let case = cases.iter().find(|c| c.m == m && c.d == d).ok_or_else(|| {
        let known: Vec<String> = cases.iter().map(|c| format!("{},{}", c.m, c.d)).collect();
        format!("no case (m, d) = ({m}, {d}); the cases are {}", known.join(" "))
    })?;
    let mut rng = ChaCha8Rng::seed_from_u64(42 + case.m as u64 * 100 + case.d as u64);
    let mut policy = make_policy::<FixedStorage>(case, true, &mut rng);
    let states = trajectory(case.n_s, SOLVES, &mut rng);
    let mut u = vec![0.0; case.m];
    for s in states.iter().cycle().take(count) {
        black_box(policy.evaluate(black_box(s), &mut u));
    }
    Ok(())
}

/// One case, one start, one storage: the same θ, constraints and states for every storage.
fn measure<S: Storage>(case: &Case, warm: bool, storage: &str) {
    {
        {
            let mut rng = ChaCha8Rng::seed_from_u64(42 + case.m as u64 * 100 + case.d as u64);
            let mut policy = make_policy::<S>(case, warm, &mut rng);
            let states = trajectory(case.n_s, SOLVES, &mut rng);
            let mut u = vec![0.0; case.m];
            let mut best: Option<Vec<u64>> = None;
            let mut max_all = 0;
            let (mut active, mut iterations) = (0usize, 0u64);
            let mut batch_best = f64::INFINITY;
            for round in 0..ROUNDS {
                let mut times = Vec::with_capacity(SOLVES);
                for s in &states {
                    let t0 = Instant::now();
                    let rep = policy.evaluate(black_box(s), &mut u);
                    let t1 = Instant::now();
                    black_box(&u);
                    times.push((t1 - t0).as_nanos() as u64);
                    if round == 0 {
                        active += usize::from(rep.active_rows > 0);
                        iterations += u64::from(rep.iterations);
                        assert!(rep.status.is_optimal(), "bench QPs are feasible");
                    }
                }
                times.sort_unstable();
                max_all = max_all.max(*times.last().unwrap());
                if best.as_ref().is_none_or(|b| percentile(&times, 0.5) < percentile(b, 0.5)) {
                    best = Some(times);
                }
                let t0 = Instant::now();
                for s in &states {
                    black_box(policy.evaluate(black_box(s), &mut u));
                }
                batch_best = batch_best.min((t0.elapsed().as_nanos() as f64) / SOLVES as f64);
            }
            let t = best.unwrap();
            if let (true, "heap", Ok(dir)) = (warm, storage, std::env::var("MIMIC_QP_DUMP")) {
                dump_case(&dir, case, &mut policy, &states, 5000);
            }
            println!(
                "{:>2} {:>3} {:>3} {:>5} {:>5} | {:>6} {:>6} {:>7} {:>7} | {:>9.1} | {:>5.1}% {:>6.2}",
                case.m,
                case.d,
                case.n_s,
                if warm { "warm" } else { "cold" },
                storage,
                percentile(&t, 0.5),
                percentile(&t, 0.99),
                percentile(&t, 0.999),
                max_all,
                batch_best,
                100.0 * active as f64 / SOLVES as f64,
                iterations as f64 / SOLVES as f64,
            );
        }
    }
}
