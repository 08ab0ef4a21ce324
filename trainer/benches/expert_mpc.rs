//! Expert MPC (20) per-sample time on the helicopter, N = 75, over a closed loop with the
//! default square-wave reference. Prints percentiles of the wall-clock time of `solve`.
//! Run: `cargo bench -p trainer --bench expert_mpc`.

use model::config::Config;
use std::time::Instant;
use trainer::{ExpertMpc, ExpertProblem, ExpertSettings};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    support::stats::percentile(sorted, p).expect("the bench has samples")
}

fn run(label: &str, settings: ExpertSettings, samples: usize) {
    let config = Config::default_config();
    let model = model::plant::nominal_model(&config.plant).unwrap();
    let problem = ExpertProblem::from_config(&model.a, &model.b, &config.expert, &config.plant);
    let mut mpc = ExpertMpc::new(problem, settings).unwrap();
    let mut x = nalgebra::DVector::from_column_slice(&config.plant.x0);
    let mut times = Vec::with_capacity(samples);
    let mut iters = Vec::with_capacity(samples);
    let mut saturated = 0;
    let mut u = [0.0];
    for k in 0..samples {
        let t = k as f64 * config.plant.sample_period;
        // Square wave of amplitude 0.2 rad and period 4 s (steps every 100 samples).
        let r = if (t / 2.0).floor() as i64 % 2 == 0 { 0.2 } else { -0.2 };
        let (x_r, u_r) = model.steady_state(r).unwrap();
        let start = Instant::now();
        let rep = mpc.solve(x.as_slice(), x_r.as_slice(), u_r.as_slice(), &mut u);
        times.push(start.elapsed().as_secs_f64() * 1e3);
        iters.push(rep.iterations as f64);
        assert!(rep.outcome.is_solved(), "sample {k}: {}", rep.outcome);
        if u[0].abs() > 23.999 {
            saturated += 1;
        }
        x = model.step(&x, &nalgebra::DVector::from_column_slice(&u));
    }
    times.sort_by(f64::total_cmp);
    iters.sort_by(f64::total_cmp);
    println!(
        "{label:<38} samples {samples}  p50 {:.3} ms  p90 {:.3} ms  p99 {:.3} ms  max {:.3} ms  iterations p50 {}  saturated {saturated}",
        percentile(&times, 0.5),
        percentile(&times, 0.9),
        percentile(&times, 0.99),
        times[times.len() - 1],
        percentile(&iters, 0.5),
    );
}

fn main() {
    let samples = 2000;
    run("default (tol 1e-8, equilibrate on)", ExpertSettings::default(), samples);
    run(
        "tol 1e-6",
        ExpertSettings { tol_gap_abs: 1e-6, tol_gap_rel: 1e-6, tol_feas: 1e-6, ..ExpertSettings::default() },
        samples,
    );
    run(
        "tol 1e-6, equilibrate off",
        ExpertSettings {
            tol_gap_abs: 1e-6,
            tol_gap_rel: 1e-6,
            tol_feas: 1e-6,
            equilibrate: false,
            ..ExpertSettings::default()
        },
        samples,
    );
}
