//! LMI (17) fit time against T for m = 1 (the exact QP with θ_uu = 1) and m = 3 (PSD blocks), n_s = 6,
//! input box, data from an in-class expert on random features.
//! Run: `cargo bench -p trainer --bench lmi_fit` (add `-- quick` to skip T = 20000 for m = 3).

use learner::{Policy, SolverSettings, Theta};
use model::ConstraintSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use trainer::lmi::{fit_inverse, LmiSettings};
use trainer::Dataset;

fn main() {
    let quick = std::env::args().any(|a| a == "quick");
    let n_s = 6;
    for m in [1usize, 3] {
        let mut rng = ChaCha8Rng::seed_from_u64(m as u64);
        let su: Vec<Vec<f64>> = (0..n_s).map(|_| (0..m).map(|_| rng.gen_range(-2.0..2.0)).collect()).collect();
        let uu: Vec<Vec<f64>> = (0..m).map(|i| (0..m).map(|j| if i == j { 1.5 } else { 0.2 }).collect()).collect();
        let theta = Theta::new(&su, &uu).unwrap();
        let constraints = ConstraintSpec::input_box(&vec![-1.0; m], &vec![1.0; m]).compile(Some(m), n_s).unwrap();
        let mut expert = Policy::new(constraints.clone(), SolverSettings::default());
        expert.set_theta(&theta).unwrap();
        for t_count in [1000usize, 5000, 20000] {
            if quick && m == 3 && t_count == 20000 {
                continue;
            }
            let mut data = Dataset::with_capacity(n_s, m, t_count);
            let mut u = vec![0.0; m];
            for _ in 0..t_count {
                let s: Vec<f64> = (0..n_s).map(|_| rng.gen_range(-1.0..1.0)).collect();
                expert.evaluate(&s, &mut u);
                data.push(&s, &u, f64::NAN).unwrap();
            }
            let fit = fit_inverse(&data, &constraints, &LmiSettings::default()).unwrap();
            println!(
                "m = {m}  T = {t_count:>5}  fit {:.3} s  ({} iterations, status {}, objective {:.2e})  {:.1} µs/sample",
                fit.report.solve_time,
                fit.report.iterations,
                fit.report.status,
                fit.report.objective,
                fit.report.solve_time / t_count as f64 * 1e6
            );
        }
    }
}
