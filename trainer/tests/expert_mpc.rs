//! The expert MPC (20): what it must equal, and how it reports what it cannot do, for both of
//! its solvers — the condensed active-set default (exact: the KKT conditions of (20) itself hold
//! to rounding) and clarabel (exact to its tolerances).

mod common;

use common::{condensed_mpc, helicopter, steady_state, step};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use trainer::riccati::lqr_gain;
use trainer::{ExpertMpc, ExpertProblem, ExpertSettings, SolveOutcome};

const TS: f64 = 0.02;

/// The two solvers: the default (condensed, active set) and clarabel with tight tolerances.
fn solvers() -> [ExpertSettings; 2] {
    [ExpertSettings::default(), ExpertSettings::tight()]
}

fn helicopter_expert_with(horizon: usize, u_max: f64, settings: ExpertSettings) -> ExpertMpc {
    let (a, b) = helicopter(TS);
    let problem = ExpertProblem::new(a, b, &[100.0, 1.0], &[0.01], horizon, &[-u_max], &[u_max]);
    ExpertMpc::new(problem, settings).unwrap()
}

/// The helicopter's MPC, N = 75, with input weight `r` and the pitch rate bounded by ±`rate`.
fn helicopter_rate_bounded(r: f64, rate: f64) -> ExpertProblem {
    let (a, b) = helicopter(TS);
    let mut problem = ExpertProblem::new(a, b, &[100.0, 1.0], &[r], 75, &[-24.0], &[24.0]);
    problem.x_min = Some(vec![f64::NEG_INFINITY, -rate]);
    problem.x_max = Some(vec![f64::INFINITY, rate]);
    problem
}

fn helicopter_expert(horizon: usize, u_max: f64) -> ExpertMpc {
    helicopter_expert_with(horizon, u_max, ExpertSettings::default())
}

fn reference_solution(mpc: &ExpertMpc, x0: &[f64], x_r: &[f64], u_r: &[f64]) -> (Vec<f64>, f64) {
    let p = mpc.problem();
    let bounds = match (&p.x_min, &p.x_max) {
        (Some(lo), Some(hi)) => Some((lo.as_slice(), hi.as_slice())),
        _ => None,
    };
    condensed_mpc(&p.a, &p.b, &p.q, &p.r, mpc.terminal_weight(), p.horizon, &p.u_min, &p.u_max, bounds, x0, x_r, u_r)
        .expect("the condensed reference solves")
}

#[test]
fn without_constraints_the_mpc_is_the_lqr_law_and_its_value_is_the_riccati_cost() {
    for settings in solvers() {
        without_constraints_with(settings);
    }
}

fn without_constraints_with(settings: ExpertSettings) {
    let mut mpc = helicopter_expert_with(75, f64::INFINITY, settings);
    let p = mpc.terminal_weight().clone();
    let (a, b) = helicopter(TS);
    let k = lqr_gain(&a, &b, &mpc.problem().r, &p).unwrap();
    for &(x0, x1, r) in &[(0.0, 0.0, 0.2), (0.3, -1.0, -0.2), (-0.05, 0.4, 0.0), (1.0, 2.0, 0.1)] {
        let (x_r, u_r) = steady_state(&a, &b, r);
        let x = [x0, x1];
        let mut u = [0.0];
        let rep = mpc.solve(&x, &x_r, &u_r, &mut u);
        assert_eq!(rep.outcome, SolveOutcome::Optimal);
        let dx = nalgebra::DVector::from_column_slice(&[x0 - x_r[0], x1 - x_r[1]]);
        let u_lqr = u_r[0] - (&k * &dx)[0];
        assert!((u[0] - u_lqr).abs() <= 1e-8 * (1.0 + u_lqr.abs()), "u = {} vs LQR {u_lqr}", u[0]);
        let v_lqr = (dx.transpose() * &p * &dx)[(0, 0)];
        assert!((rep.value - v_lqr).abs() <= 1e-8 * (1.0 + v_lqr), "V = {} vs xᵀPx = {v_lqr}", rep.value);
        let c0 = mpc.stage_cost(&x, &u, &x_r, &u_r);
        assert!((rep.tail - (v_lqr - c0)).abs() <= 1e-8 * (1.0 + v_lqr));
    }
}

#[test]
fn with_a_saturating_input_box_it_matches_the_condensed_formulation() {
    for settings in solvers() {
        saturating_box_with(settings);
    }
}

fn saturating_box_with(settings: ExpertSettings) {
    let mut mpc = helicopter_expert_with(75, 24.0, settings);
    let (a, b) = helicopter(TS);
    let mut saturated = 0;
    for &(x0, x1, r) in &[(0.2, 0.0, -0.2), (-0.2, 0.0, 0.2), (0.0, 0.0, 0.2), (0.1, 0.5, 0.0), (0.19, 0.02, 0.2)] {
        let (x_r, u_r) = steady_state(&a, &b, r);
        let mut u = [0.0];
        let rep = mpc.solve(&[x0, x1], &x_r, &u_r, &mut u);
        assert_eq!(rep.outcome, SolveOutcome::Optimal);
        let (u_ref, v_ref) = reference_solution(&mpc, &[x0, x1], &x_r, &u_r);
        assert!((u[0] - u_ref[0]).abs() <= 1e-6 * (1.0 + u_ref[0].abs()), "u = {} vs {}", u[0], u_ref[0]);
        assert!((rep.value - v_ref).abs() <= 1e-6 * (1.0 + v_ref), "V = {} vs {v_ref}", rep.value);
        if (u[0].abs() - 24.0).abs() < 1e-6 {
            saturated += 1;
        }
    }
    assert!(saturated >= 2, "the cases are meant to saturate the input");
}

#[test]
fn with_state_bounds_it_matches_the_condensed_formulation() {
    for settings in solvers() {
        state_bounds_with(settings);
    }
}

fn state_bounds_with(settings: ExpertSettings) {
    let (a, b) = helicopter(TS);
    let mut problem = ExpertProblem::new(a.clone(), b.clone(), &[100.0, 1.0], &[0.01], 40, &[-24.0], &[24.0]);
    problem.x_min = Some(vec![-0.25, -0.6]);
    problem.x_max = Some(vec![0.25, 0.6]);
    let mut mpc = ExpertMpc::new(problem, settings).unwrap();
    for &(x0, x1, r) in &[(0.2, 0.0, -0.2), (-0.2, 0.3, 0.2), (0.0, 0.0, 0.2)] {
        let (x_r, u_r) = steady_state(&a, &b, r);
        let mut u = [0.0];
        let rep = mpc.solve(&[x0, x1], &x_r, &u_r, &mut u);
        assert_eq!(rep.outcome, SolveOutcome::Optimal);
        let (u_ref, v_ref) = reference_solution(&mpc, &[x0, x1], &x_r, &u_r);
        assert!((u[0] - u_ref[0]).abs() <= 1e-6 * (1.0 + u_ref[0].abs()), "u = {} vs {}", u[0], u_ref[0]);
        assert!((rep.value - v_ref).abs() <= 1e-6 * (1.0 + v_ref), "V = {} vs {v_ref}", rep.value);
    }
}

#[test]
fn over_a_closed_loop_trajectory_every_solve_is_optimal_and_consistent_with_its_tail() {
    for settings in solvers() {
        closed_loop_with(settings);
    }
}

fn closed_loop_with(settings: ExpertSettings) {
    let mut mpc = helicopter_expert_with(75, 24.0, settings);
    let (a, b) = helicopter(TS);
    let mut x = vec![0.0, 0.0];
    let mut checked = 0;
    for k in 0..300 {
        // A square wave of period 2 s: steps at k = 0, 100, 200.
        let r = if (k / 100) % 2 == 0 { 0.2 } else { -0.2 };
        let (x_r, u_r) = steady_state(&a, &b, r);
        let mut u = [0.0];
        let rep = mpc.solve(&x, &x_r, &u_r, &mut u);
        assert_eq!(rep.outcome, SolveOutcome::Optimal, "sample {k}");
        assert!(u[0].abs() <= 24.0 + 1e-7);
        if k % 37 == 0 {
            let (u_ref, v_ref) = reference_solution(&mpc, &x, &x_r, &u_r);
            assert!((u[0] - u_ref[0]).abs() <= 1e-6 * (1.0 + u_ref[0].abs()), "sample {k}");
            assert!((rep.value - v_ref).abs() <= 1e-6 * (1.0 + v_ref), "sample {k}");
            // J(x, u*) = V_N*(x), and any other first input costs more (21).
            let j_star = mpc.cost_with_first_input(&x, &u, &x_r, &u_r);
            assert!(j_star.outcome.is_solved());
            assert!((j_star.value - rep.value).abs() <= 1e-6 * (1.0 + rep.value), "sample {k}");
            assert!((j_star.tail - rep.tail).abs() <= 1e-6 * (1.0 + rep.value), "sample {k}");
            let other = [(u[0] + 1.0).min(24.0) - if u[0] >= 23.0 { 2.0 } else { 0.0 }];
            let j_other = mpc.cost_with_first_input(&x, &other, &x_r, &u_r);
            assert!(
                j_other.value > rep.value,
                "sample {k}: J(x, {}) = {} ≤ V = {}",
                other[0],
                j_other.value,
                rep.value
            );
            checked += 1;
        }
        x = step(&a, &b, &x, &u);
    }
    assert!(checked >= 8);
    assert!((x[0] - 0.2).abs() < 0.05, "the loop tracks the reference: x = {x:?}");
}

#[test]
fn an_infeasible_state_is_an_outcome_not_a_panic() {
    for settings in [ExpertSettings::default(), ExpertSettings::clarabel()] {
        infeasible_with(settings);
    }
}

fn infeasible_with(settings: ExpertSettings) {
    let (a, b) = helicopter(TS);
    let mut problem = ExpertProblem::new(a, b, &[100.0, 1.0], &[0.01], 20, &[-1.0], &[1.0]);
    problem.x_min = Some(vec![-0.1, -0.1]);
    problem.x_max = Some(vec![0.1, 0.1]);
    let mut mpc = ExpertMpc::new(problem, settings).unwrap();
    let mut u = [0.0];
    let rep = mpc.solve(&[0.0, 5.0], &[0.0, 0.0], &[0.0], &mut u);
    assert_eq!(rep.outcome, SolveOutcome::Infeasible);
    assert!(rep.value.is_nan());
    assert!(u[0].abs() <= 1.0, "the reported input stays in the box");
    // The same solver still works afterwards.
    let rep = mpc.solve(&[0.0, 0.0], &[0.0, 0.0], &[0.0], &mut u);
    assert_eq!(rep.outcome, SolveOutcome::Optimal);
    assert!(u[0].abs() < 1e-6);
    // J with a first input outside the box is infeasible.
    assert_eq!(mpc.cost_with_first_input(&[0.0, 0.0], &[2.0], &[0.0, 0.0], &[0.0]).outcome, SolveOutcome::Infeasible);
}

#[test]
fn non_finite_data_is_refused_before_the_solver_sees_it() {
    let mut mpc = helicopter_expert(10, 24.0);
    let mut u = [7.0];
    let rep = mpc.solve(&[f64::NAN, 0.0], &[0.0, 0.0], &[0.0], &mut u);
    assert_eq!(rep.outcome, SolveOutcome::InvalidInput);
    assert_eq!(u[0], 7.0);
}

#[test]
fn set_up_mistakes_are_errors_that_name_the_field() {
    let (a, b) = helicopter(TS);
    let e = ExpertMpc::new(
        ExpertProblem::new(a.clone(), b.clone(), &[1.0, 1.0], &[0.0], 10, &[-1.0], &[1.0]),
        ExpertSettings::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("R must be positive definite"), "{e}");
    let e = ExpertMpc::new(
        ExpertProblem::new(a.clone(), b.clone(), &[1.0], &[1.0], 10, &[-1.0], &[1.0]),
        ExpertSettings::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("Q is"), "{e}");
    let e =
        ExpertMpc::new(ExpertProblem::new(a, b, &[1.0, 1.0], &[1.0], 10, &[1.0], &[-1.0]), ExpertSettings::default())
            .unwrap_err();
    assert!(e.to_string().contains("u_min[0]"), "{e}");
    let _ = DMatrix::<f64>::zeros(1, 1);
}

#[test]
fn a_horizon_too_long_to_condense_is_refused_with_the_way_out() {
    let (a, b) = helicopter(TS);
    let mut problem = ExpertProblem::new(a, b, &[100.0, 1.0], &[0.01], 5000, &[-24.0], &[24.0]);
    problem.x_min = Some(vec![-1.0, -1.0]);
    problem.x_max = Some(vec![1.0, 1.0]);
    let e = ExpertMpc::new(problem, ExpertSettings::default()).unwrap_err();
    assert!(e.to_string().contains("use expert.solver = \"clarabel\""), "{e}");
}

/// The worst KKT residual of problem (20) itself at the expert's plan, with the multipliers it
/// reports, relative to the size of the terms: stationarity of the Lagrangian by the adjoint
/// recursion, feasibility and complementarity by simulating the plan — nothing of the condensed
/// matrices the solver used.
fn kkt_of_problem_20(mpc: &mut ExpertMpc, x0: &[f64], x_r: &[f64], u_r: &[f64]) -> f64 {
    let p = mpc.problem().clone();
    let (n, m, h) = (p.n(), p.m(), p.horizon);
    let (mut plan, mut nu, mut sigma) = (vec![0.0; h * m], vec![0.0; h * m], vec![0.0; h * n]);
    mpc.plan_into(&mut plan);
    assert!(mpc.bound_multipliers(&mut nu, &mut sigma), "the active-set expert reports multipliers");
    let dv = |v: &[f64]| nalgebra::DVector::from_column_slice(v);
    let mut xs = vec![dv(x0)];
    for i in 0..h {
        let next = &p.a * &xs[i] + &p.b * dv(&plan[i * m..(i + 1) * m]);
        xs.push(next);
    }
    let (xr, ur) = (dv(x_r), dv(u_r));
    let mut worst: f64 = 0.0;
    let mut lambda = nalgebra::DVector::<f64>::zeros(n);
    for i in (0..h).rev() {
        // λ_{i+1} = 2 W_{i+1}(x_{i+1} − x_r) + σ_{i+1} + Aᵀ λ_{i+2}.
        let weight = if i + 1 == h { mpc.terminal_weight().clone() } else { p.q.clone() };
        let state_term = 2.0 * &weight * (&xs[i + 1] - &xr);
        lambda = &state_term + dv(&sigma[i * n..(i + 1) * n]) + p.a.transpose() * &lambda;
        let input_term = 2.0 * &p.r * (dv(&plan[i * m..(i + 1) * m]) - &ur);
        let adjoint_term = p.b.transpose() * &lambda;
        let grad = &input_term + &adjoint_term + dv(&nu[i * m..(i + 1) * m]);
        let scale = 1.0 + input_term.amax() + adjoint_term.amax() + state_term.amax();
        worst = worst.max(grad.amax() / scale);
    }
    let check = |value: f64, lo: f64, hi: f64, mult: f64| -> f64 {
        let scale = 1.0 + value.abs();
        let violation = (value - hi).max(lo - value).max(0.0) / scale;
        // An upper bound's multiplier is positive, a lower one's negative; each only where its
        // bound holds with equality.
        let slack = if mult > 0.0 {
            hi - value
        } else if mult < 0.0 {
            value - lo
        } else {
            0.0
        };
        violation.max(mult.abs() * slack / scale / (1.0 + mult.abs()))
    };
    for i in 0..h {
        for c in 0..m {
            worst = worst.max(check(plan[i * m + c], p.u_min[c], p.u_max[c], nu[i * m + c]));
        }
        for c in 0..n {
            let lo = p.x_min.as_ref().map_or(f64::NEG_INFINITY, |v| v[c]);
            let hi = p.x_max.as_ref().map_or(f64::INFINITY, |v| v[c]);
            worst = worst.max(check(xs[i + 1][c], lo, hi, sigma[i * n + c]));
        }
    }
    worst
}

#[test]
fn the_active_set_expert_satisfies_the_kkt_conditions_of_20_to_rounding_along_closed_loops() {
    let (a, b) = helicopter(TS);
    // The paper's MPC (R = 0.005), a strongly saturated one (R = 1e-4), and a pitch-rate bound
    // |θ̇| ≤ 0.5 rad/s that the steps make active (R = 1e-3).
    let rate_bounded = helicopter_rate_bounded(1e-3, 0.5);
    let cases = [
        ("R = 0.005", ExpertProblem::new(a.clone(), b.clone(), &[100.0, 1.0], &[0.005], 75, &[-24.0], &[24.0])),
        ("R = 1e-4", ExpertProblem::new(a.clone(), b.clone(), &[100.0, 1.0], &[1e-4], 75, &[-24.0], &[24.0])),
        ("|θ̇| ≤ 0.5", rate_bounded),
    ];
    for (name, problem) in cases {
        let mut mpc = ExpertMpc::new(problem, ExpertSettings::default()).unwrap();
        let (mut worst, mut active_states) = (0.0f64, 0);
        // The paper's closed loop: the MPC drives, a square reference of ±0.2 rad.
        let mut x = vec![0.0, 0.0];
        for k in 0..1000 {
            let r = if (k / 250) % 2 == 0 { 0.2 } else { -0.2 };
            let (x_r, u_r) = steady_state(&a, &b, r);
            let mut u = [0.0];
            let rep = mpc.solve(&x, &x_r, &u_r, &mut u);
            assert_eq!(rep.outcome, SolveOutcome::Optimal, "{name}, sample {k}");
            let residual = kkt_of_problem_20(&mut mpc, &x, &x_r, &u_r);
            assert!(residual <= 1e-11, "{name}, sample {k}: KKT residual {residual:e}");
            worst = worst.max(residual);
            let (mut nu, mut sigma) = (vec![0.0; 75], vec![0.0; 150]);
            mpc.bound_multipliers(&mut nu, &mut sigma);
            active_states += usize::from(sigma.iter().any(|&s| s != 0.0));
            x = step(&a, &b, &x, &u);
        }
        eprintln!("{name}: worst KKT residual {worst:.1e}, {active_states} states with an active state bound");
        if name.starts_with('|') {
            assert!(active_states >= 20, "{name}: the rate bound is meant to bind ({active_states} states)");
        }
    }
}

#[test]
fn the_active_set_expert_satisfies_the_kkt_conditions_of_20_to_rounding_from_random_states() {
    // States a closed loop does not visit in order: no useful warm start, pitch up to ±0.4 rad,
    // rate up to ±0.6 rad/s, references of ±0.2 rad; with and without a binding rate bound.
    let (a, b) = helicopter(TS);
    let rate_bounded = helicopter_rate_bounded(1e-3, 0.5);
    let boxed = ExpertProblem::new(a.clone(), b.clone(), &[100.0, 1.0], &[0.005], 75, &[-24.0], &[24.0]);
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    for (name, problem) in [("input box", boxed), ("|θ̇| ≤ 0.5", rate_bounded)] {
        let mut mpc = ExpertMpc::new(problem, ExpertSettings::default()).unwrap();
        let (mut solved, mut saturated, mut worst) = (0, 0, 0.0f64);
        for _ in 0..300 {
            let x = [rng.gen_range(-0.4..0.4), rng.gen_range(-0.6..0.6)];
            let (x_r, u_r) = steady_state(&a, &b, [-0.2, 0.0, 0.2][rng.gen_range(0..3)]);
            let mut u = [0.0];
            let rep = mpc.solve(&x, &x_r, &u_r, &mut u);
            if rep.outcome == SolveOutcome::Infeasible {
                // Only a rate beyond what one step can bring back inside the bound.
                assert!(name.starts_with('|') && x[1].abs() > 0.5, "{name}: {x:?} infeasible");
                continue;
            }
            assert_eq!(rep.outcome, SolveOutcome::Optimal, "{name}: {x:?}");
            let residual = kkt_of_problem_20(&mut mpc, &x, &x_r, &u_r);
            assert!(residual <= 1e-11, "{name}, x = {x:?}: KKT residual {residual:e}");
            worst = worst.max(residual);
            solved += 1;
            saturated += usize::from(u[0].abs() == 24.0);
        }
        eprintln!("{name}: {solved} states solved, {saturated} saturated, worst KKT residual {worst:.1e}");
        assert!(solved >= 150 && saturated >= 30, "{name}: the states are meant to saturate ({saturated} of {solved})");
    }
}

#[test]
fn a_plant_with_two_inputs_and_three_states_gives_the_same_mpc_on_both_solvers() {
    // Lightly damped, coupled, both inputs acting on every state; bounds on inputs and states.
    let a = DMatrix::from_row_slice(3, 3, &[1.0, 0.1, 0.0, -0.05, 0.98, 0.1, 0.0, -0.1, 0.95]);
    let b = DMatrix::from_row_slice(3, 2, &[0.0, 0.05, 0.1, 0.0, 0.05, 0.1]);
    let mut problem = ExpertProblem::new(a, b, &[10.0, 1.0, 1.0], &[0.1, 0.05], 20, &[-1.0, -2.0], &[1.0, 0.5]);
    problem.x_min = Some(vec![-1.0, f64::NEG_INFINITY, -0.8]);
    problem.x_max = Some(vec![1.0, f64::INFINITY, 0.8]);
    let mut exact = ExpertMpc::new(problem.clone(), ExpertSettings::default()).unwrap();
    let mut reference = ExpertMpc::new(problem, ExpertSettings::tight()).unwrap();
    let (x_r, u_r) = ([0.0; 3], [0.0; 2]);
    let (mut compared, mut at_bound) = (0, 0);
    for i in 0..60 {
        let t = i as f64 * 0.37;
        let x = [0.9 * t.sin(), 2.0 * (1.3 * t).cos(), 0.7 * (0.7 * t).sin()];
        let (mut u, mut u_ref) = ([0.0; 2], [0.0; 2]);
        let rep = exact.solve(&x, &x_r, &u_r, &mut u);
        let rep_ref = reference.solve(&x, &x_r, &u_r, &mut u_ref);
        assert_eq!(
            rep.outcome.is_solved(),
            rep_ref.outcome.is_solved(),
            "x = {x:?}: {} vs {}",
            rep.outcome,
            rep_ref.outcome
        );
        if !rep.outcome.is_solved() {
            continue;
        }
        assert!(kkt_of_problem_20(&mut exact, &x, &x_r, &u_r) <= 1e-11, "x = {x:?}");
        for c in 0..2 {
            assert!((u[c] - u_ref[c]).abs() <= 1e-6, "x = {x:?}: u = {u:?}, clarabel {u_ref:?}");
        }
        assert!((rep.value - rep_ref.value).abs() <= 1e-6 * (1.0 + rep.value), "x = {x:?}");
        compared += 1;
        at_bound += usize::from(u[0].abs() == 1.0 || u[1] == -2.0 || u[1] == 0.5);
    }
    assert!(compared >= 40 && at_bound >= 5, "{compared} states compared, {at_bound} at an input bound");
}

#[test]
fn general_state_rows_bind_the_plan_alike_on_both_solvers() {
    // The plant above with rows G x ≤ g instead of a box: a weighted sum of two states (an
    // output bound) and a difference of two (a rate-like bound), as a process plant's are.
    let a = DMatrix::from_row_slice(3, 3, &[1.0, 0.1, 0.0, -0.05, 0.98, 0.1, 0.0, -0.1, 0.95]);
    let b = DMatrix::from_row_slice(3, 2, &[0.0, 0.05, 0.1, 0.0, 0.05, 0.1]);
    let mut problem =
        ExpertProblem::new(a.clone(), b.clone(), &[10.0, 1.0, 1.0], &[0.1, 0.05], 20, &[-1.0, -2.0], &[1.0, 0.5]);
    problem.state_rows = vec![vec![1.0, 0.5, 0.0], vec![0.0, -1.0, 1.0], vec![-1.0, 0.0, -1.0]];
    problem.state_rhs = vec![0.35, 0.45, 0.35];
    let mut exact = ExpertMpc::new(problem.clone(), ExpertSettings::default()).unwrap();
    let mut reference = ExpertMpc::new(problem.clone(), ExpertSettings::tight()).unwrap();
    let (x_r, u_r) = ([0.0; 3], [0.0; 2]);
    let (mut compared, mut binding) = (0, 0);
    let mut plan = vec![0.0; 40];
    for i in 0..60 {
        let t = i as f64 * 0.37;
        let x = [0.5 * t.sin(), 0.4 * (1.3 * t).cos(), 0.3 * (0.7 * t).sin()];
        let (mut u, mut u_ref) = ([0.0; 2], [0.0; 2]);
        let rep = exact.solve(&x, &x_r, &u_r, &mut u);
        let rep_ref = reference.solve(&x, &x_r, &u_r, &mut u_ref);
        assert_eq!(rep.outcome.is_solved(), rep_ref.outcome.is_solved(), "x = {x:?}");
        if !rep.outcome.is_solved() {
            continue;
        }
        for c in 0..2 {
            assert!((u[c] - u_ref[c]).abs() <= 1e-6, "x = {x:?}: u = {u:?}, clarabel {u_ref:?}");
        }
        assert!((rep.value - rep_ref.value).abs() <= 1e-6 * (1.0 + rep.value), "x = {x:?}");
        // The rows hold on every predicted state, and some bind.
        exact.plan_into(&mut plan);
        let mut state = nalgebra::DVector::from_column_slice(&x);
        for k in 0..20 {
            state = &a * &state + &b * nalgebra::DVector::from_column_slice(&plan[2 * k..2 * k + 2]);
            for (row, g) in problem.state_rows.iter().zip(&problem.state_rhs) {
                let lhs: f64 = row.iter().zip(state.iter()).map(|(e, x)| e * x).sum();
                assert!(lhs <= g + 1e-9, "x = {x:?}, step {k}: {lhs} > {g}");
                binding += usize::from((lhs - g).abs() < 1e-9);
            }
        }
        compared += 1;
    }
    assert!(compared >= 40 && binding >= 20, "{compared} states compared, {binding} rows binding");
}
