//! The policy allocates nothing after set-up: ≥ 10⁴ evaluations with a changing state and two θ
//! changes in between, counted by the test kit's per-thread allocator. Its own binary (harness =
//! false), so that the policy runs on the main thread, alone.

use learner::{LearnerConstraints, Policy, SolverSettings, Theta};

#[global_allocator]
static GLOBAL: testkit::CountingAllocator = testkit::CountingAllocator;

fn main() {
    // Two inputs, six features, an input box and state constraints through a nominal model.
    let mut constraints = LearnerConstraints::new(2, 6).expect("dimensions within capacity");
    constraints.add_input_box(Some(&[-1.0, -2.0]), Some(&[1.0, 2.0])).expect("valid box");
    let (a, b): (&[&[f64]], &[&[f64]]) = (&[&[1.0, 0.02], &[-0.03, 0.99]], &[&[0.01, 0.0], &[0.5, 0.2]]);
    constraints.add_state_rows(a, b, Some(&[-0.3, -1.0]), Some(&[0.3, 1.0]), &[], &[]).expect("valid state rows");
    let su = |k: f64| -> Vec<Vec<f64>> { (0..6).map(|i| vec![k * (i as f64 + 1.0), -k * 0.5 * i as f64]).collect() };
    let theta_a = Theta::new(&su(1.0), &[vec![2.0, 0.3], vec![0.3, 1.5]]).unwrap();
    let theta_b = Theta::new(&su(3.0), &[vec![1.2, 0.0], vec![0.0, 4.0]]).unwrap();
    let mut policy = Policy::new(constraints, SolverSettings::default());
    policy.set_theta(&theta_a).unwrap();

    let mut u = [0.0; 2];
    let mut s = [0.0; 6];
    let mut non_optimal = 0usize;
    let mut iterations = 0u64;
    let before = testkit::thread_allocations();
    for t in 0..30_000usize {
        if t == 10_000 {
            policy.set_theta(&theta_b).unwrap();
        }
        if t == 20_000 {
            policy.set_theta(&theta_a).unwrap();
        }
        let phase = t as f64 * 1e-2;
        for (i, si) in s.iter_mut().enumerate() {
            // States inside the state box; the other features drive the inputs into their box.
            let amplitude = if i < 2 { 0.25 } else { 2.0 };
            *si = amplitude * (phase * (1.0 + i as f64)).sin();
        }
        let report = policy.evaluate(&s, &mut u);
        non_optimal += usize::from(!report.status.is_optimal());
        iterations += u64::from(report.iterations);
        assert!(u.iter().all(|x| x.is_finite()));
    }
    let count = testkit::thread_allocations() - before;
    println!("no_allocation: 30000 evaluations, 2 theta changes, {iterations} iterations, {non_optimal} non-optimal, {count} allocations");
    if count != 0 {
        eprintln!("FAILED: the policy allocated {count} times after set-up");
        std::process::exit(1);
    }
    assert_eq!(non_optimal, 0, "every state on the trajectory has a feasible input");
    assert!(iterations >= 1000, "the active set changed often along the trajectory ({iterations} iterations)");
    println!("1 passed, 0 failed");
}
