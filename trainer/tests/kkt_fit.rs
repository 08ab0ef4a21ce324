//! The learner horizon's fit (`trainer::kkt`): from the exact expert's plans along a strongly
//! saturated closed loop, the H-step policy it learns gives the expert's own first input on
//! held-out states, where the one-step learner cannot.

mod common;

use common::{helicopter, steady_state, step};
use learner::{LearnerConstraints, Policy, SolverSettings};
use trainer::kkt::{fit_kkt, KktSettings};
use trainer::{Dataset, ExpertMpc, ExpertProblem, ExpertSettings};

const TS: f64 = 0.02;

/// One labelled state: the features, the plan's first H inputs, whether the plan is active
/// beyond them.
type Labelled = (Vec<f64>, Vec<f64>, bool);

/// The helicopter's MPC, N = 75, input weight `r`, with the pitch rate bounded by ±`rate` when
/// given, driving itself through reference steps of ±0.2 rad every 4 s: per state the features,
/// the plan's first `h` inputs and whether it is active beyond them.
fn closed_loop(r: f64, rate: Option<f64>, h: usize, samples: usize) -> Vec<Labelled> {
    let (a, b) = helicopter(TS);
    let mut problem = ExpertProblem::new(a.clone(), b.clone(), &[100.0, 1.0], &[r], 75, &[-24.0], &[24.0]);
    if let Some(rate) = rate {
        problem.x_min = Some(vec![f64::NEG_INFINITY, -rate]);
        problem.x_max = Some(vec![f64::INFINITY, rate]);
    }
    let mut mpc = ExpertMpc::new(problem, ExpertSettings::default()).unwrap();
    let (mut x, mut u, mut plan) = (vec![0.0, 0.0], vec![0.0], vec![0.0; 75]);
    let mut out = Vec::with_capacity(samples);
    for k in 0..samples {
        let r = if (k / 200) % 2 == 0 { 0.2 } else { -0.2 };
        let (x_r, u_r) = steady_state(&a, &b, r);
        assert!(mpc.solve(&x, &x_r, &u_r, &mut u).outcome.is_solved());
        mpc.plan_into(&mut plan);
        let mut s = vec![0.0; 6];
        learner::features::write_features(&x, &x_r, &mut s);
        out.push((s, plan[..h].to_vec(), mpc.active_beyond(h)));
        x = step(&a, &b, &x, &u);
    }
    out
}

/// Fits on the first `train` samples and returns the largest held-out |u − u_expert| over the
/// states whose plan is inside the horizon, how many of those the expert saturated, and at how
/// many the learner's QP had a row beyond the input box's (a state row) active.
fn held_out_error(samples: &[Labelled], train: usize, constraints: LearnerConstraints) -> (f64, usize, usize) {
    let h = constraints.decision_dim();
    let (train, test) = samples.split_at(train);
    let mut data = Dataset::with_capacity(6, h, train.len());
    for (s, plan, beyond) in train {
        data.push_plan(s, plan, f64::NAN, *beyond).unwrap();
    }
    let beyond = train.iter().filter(|(_, _, b)| *b).count();
    assert!(beyond < train.len() / 5, "most plans are inside H = {h}: {beyond} are not");
    let fit = fit_kkt(&data, &constraints, &KktSettings::default()).unwrap();
    assert!(fit.report.status.is_solved(), "{:?}", fit.report);
    assert_eq!(fit.report.samples, train.len() - beyond, "the plans active beyond H are left out");
    let theta = fit.theta.unwrap();
    assert_eq!(theta.decision_dim(), h);
    let mut policy = Policy::new(constraints, SolverSettings::default());
    policy.set_theta(&theta).unwrap();
    let (mut worst, mut saturated, mut state_rows, mut u) = (0.0f64, 0, 0, [0.0]);
    for (s, plan, beyond) in test {
        assert!(policy.evaluate(s, &mut u).status.is_optimal());
        if !beyond {
            worst = worst.max((u[0] - plan[0]).abs());
            saturated += usize::from(plan[0].abs() >= 24.0 - 1e-9);
            state_rows += usize::from(policy.solver().active_set().iter().any(|&row| row >= 2 * h));
        }
    }
    (worst, saturated, state_rows)
}

#[test]
fn the_horizon_fit_learns_the_saturated_mpcs_first_input_on_held_out_states() {
    let h = 10;
    let samples = closed_loop(1e-4, None, h, 1600);
    assert!(samples[..1200].iter().any(|(_, _, beyond)| *beyond), "some plans saturate beyond H = {h}");
    let mut constraints = LearnerConstraints::with_horizon(1, 6, h).unwrap();
    constraints.add_input_box(Some(&[-24.0]), Some(&[24.0])).unwrap();
    let (worst, saturated, _) = held_out_error(&samples, 1200, constraints);
    assert!(saturated > 10, "the held-out states saturate the input: {saturated}");
    assert!(worst <= 1e-8, "held-out states inside the horizon: |u − u_expert| up to {worst:e} V");
}

#[test]
fn the_horizon_fit_learns_an_mpc_whose_state_bound_binds_on_the_predicted_states() {
    // |θ̇| ≤ 0.5 rad/s binds along every step response: the active rows of the learner's QP
    // are state rows on x₁ … x_H, not coordinates, so the fit's general path is the one used.
    let h = 10;
    let samples = closed_loop(1e-3, Some(0.5), h, 1600);
    let (a, b) = helicopter(TS);
    let rows = |m: &nalgebra::DMatrix<f64>| -> Vec<Vec<f64>> {
        (0..m.nrows()).map(|i| m.row(i).iter().copied().collect()).collect()
    };
    let mut constraints = LearnerConstraints::with_horizon(1, 6, h).unwrap();
    constraints.add_input_box(Some(&[-24.0]), Some(&[24.0])).unwrap();
    let (lo, hi) = ([f64::NEG_INFINITY, -0.5], [f64::INFINITY, 0.5]);
    constraints.add_state_rows(&rows(&a), &rows(&b), Some(&lo), Some(&hi), &[], &[]).unwrap();
    let (worst, _, state_rows) = held_out_error(&samples, 1200, constraints);
    assert!(state_rows > 10, "the rate bound binds in the learner's QP on held-out states: {state_rows}");
    assert!(worst <= 1e-8, "held-out states inside the horizon: |u − u_expert| up to {worst:e} V");
}

#[test]
fn plans_all_beyond_the_horizon_are_fitted_rather_than_none_and_no_expert_sample_is_refused() {
    // A learner at rest far from its reference: every plan saturates beyond H = 2.
    let mut data = Dataset::with_capacity(6, 2, 3);
    for s0 in [0.0, 0.01, 0.02] {
        data.push_plan(&[s0, 0.0, s0 - 0.2, 0.0, 0.2, 0.0], &[24.0, 24.0], f64::NAN, true).unwrap();
    }
    let mut constraints = LearnerConstraints::with_horizon(1, 6, 2).unwrap();
    constraints.add_input_box(Some(&[-24.0]), Some(&[24.0])).unwrap();
    let fit = fit_kkt(&data, &constraints, &KktSettings::default()).unwrap();
    assert_eq!(fit.report.samples, 3);
    let theta = fit.theta.expect("a θ to start driving with");
    let mut policy = Box::new(Policy::new(constraints.clone(), SolverSettings::default()));
    policy.set_theta(&theta).unwrap();
    let mut u = [0.0];
    policy.evaluate(data.s(0), &mut u);
    assert!(u[0] > 23.0, "the fitted θ pushes towards the reference as the plans do: {}", u[0]);

    let mut applied = Dataset::with_capacity(6, 2, 1);
    applied.push_sample(&[0.0; 6], &[1.0, 1.0], 3.0, false).unwrap();
    let e = fit_kkt(&applied, &constraints, &KktSettings::default()).unwrap_err();
    assert!(e.to_string().contains("no expert sample"), "{e}");
    let one_step = LearnerConstraints::new(1, 6).unwrap();
    let e = fit_kkt(&data, &one_step, &KktSettings::default()).unwrap_err();
    assert!(e.to_string().contains("decision dimension m·H"), "{e}");
}
