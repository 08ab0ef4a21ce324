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

/// The helicopter's MPC with R = 1e-4 (saturated arcs of up to 27 samples), N = 75, driving
/// itself through reference steps of ±0.2 rad every 4 s: per state the features, the plan's
/// first `h` inputs and whether it is active beyond them.
fn closed_loop(h: usize, samples: usize) -> Vec<Labelled> {
    let (a, b) = helicopter(TS);
    let problem = ExpertProblem::new(a.clone(), b.clone(), &[100.0, 1.0], &[1e-4], 75, &[-24.0], &[24.0]);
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

#[test]
fn the_horizon_fit_learns_the_saturated_mpcs_first_input_on_held_out_states() {
    let h = 10;
    let samples = closed_loop(h, 1600);
    let (train, test) = samples.split_at(1200);
    let mut data = Dataset::with_capacity(6, h, train.len());
    for (s, plan, beyond) in train {
        data.push_plan(s, plan, f64::NAN, *beyond).unwrap();
    }
    let beyond = train.iter().filter(|(_, _, b)| *b).count();
    assert!(beyond > 0 && beyond < train.len() / 5, "some plans saturate beyond H = {h}: {beyond}");
    let mut constraints = LearnerConstraints::with_horizon(1, 6, h).unwrap();
    constraints.add_input_box(Some(&[-24.0]), Some(&[24.0])).unwrap();
    let fit = fit_kkt(&data, &constraints, &KktSettings::default()).unwrap();
    assert!(fit.report.status.is_solved(), "{:?}", fit.report);
    assert_eq!(fit.report.samples, train.len() - beyond, "the plans active beyond H are left out");
    let theta = fit.theta.unwrap();
    assert_eq!(theta.decision_dim(), h);

    let mut policy = Policy::new(constraints, SolverSettings::default());
    policy.set_theta(&theta).unwrap();
    let (mut worst_inside, mut saturated, mut u) = (0.0f64, 0, [0.0]);
    for (s, plan, beyond) in test {
        assert!(policy.evaluate(s, &mut u).status.is_optimal());
        if !beyond {
            worst_inside = worst_inside.max((u[0] - plan[0]).abs());
            saturated += usize::from(plan[0].abs() >= 24.0 - 1e-9);
        }
    }
    assert!(saturated > 10, "the held-out states saturate the input: {saturated}");
    assert!(worst_inside <= 1e-8, "held-out states inside the horizon: |u − u_expert| up to {worst_inside:e} V");
}

#[test]
fn without_usable_samples_the_fit_is_refused_by_name() {
    let mut data = Dataset::with_capacity(6, 2, 1);
    data.push_plan(&[0.0; 6], &[24.0, 24.0], f64::NAN, true).unwrap();
    let mut constraints = LearnerConstraints::with_horizon(1, 6, 2).unwrap();
    constraints.add_input_box(Some(&[-24.0]), Some(&[24.0])).unwrap();
    let e = fit_kkt(&data, &constraints, &KktSettings::default()).unwrap_err();
    assert!(e.to_string().contains("every plan is active beyond it"), "{e}");
    let one_step = LearnerConstraints::new(1, 6).unwrap();
    let e = fit_kkt(&data, &one_step, &KktSettings::default()).unwrap_err();
    assert!(e.to_string().contains("decision dimension m·H"), "{e}");
}
