//! One LMI (17) fit with clarabel's log, for profiling: `cargo run --release -p trainer --example
//! lmi_profile -- M T` (in-class expert on random features, n_s = 6, input box, as the bench).

use learner::{Policy, SolverSettings, Theta};
use model::ConstraintSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use trainer::lmi::{fit_inverse, LmiSettings};
use trainer::Dataset;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let m: usize = args.get(1).map_or(1, |a| a.parse().unwrap());
    let t_count: usize = args.get(2).map_or(5000, |a| a.parse().unwrap());
    let n_s = 6;
    let mut rng = ChaCha8Rng::seed_from_u64(m as u64);
    let su: Vec<Vec<f64>> = (0..n_s).map(|_| (0..m).map(|_| rng.gen_range(-2.0..2.0)).collect()).collect();
    let uu: Vec<Vec<f64>> = (0..m).map(|i| (0..m).map(|j| if i == j { 1.5 } else { 0.2 }).collect()).collect();
    let theta = Theta::new(&su, &uu).unwrap();
    let constraints = ConstraintSpec::input_box(&vec![-1.0; m], &vec![1.0; m]).compile(Some(m), n_s).unwrap();
    let mut expert = Policy::new(constraints.clone(), SolverSettings::default());
    expert.set_theta(&theta).unwrap();
    let mut data = Dataset::with_capacity(n_s, m, t_count);
    let mut u = vec![0.0; m];
    for _ in 0..t_count {
        let s: Vec<f64> = (0..n_s).map(|_| rng.gen_range(-1.0..1.0)).collect();
        expert.evaluate(&s, &mut u);
        data.push(&s, &u, f64::NAN).unwrap();
    }
    let fit = fit_inverse(&data, &constraints, &LmiSettings { verbose: true, ..LmiSettings::default() }).unwrap();
    println!("{}", serde_json::to_string(&fit.report).unwrap());
}
