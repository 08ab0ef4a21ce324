//! The active-set solver against clarabel on 10⁴ random QPs: m = 1..8, d = 2..64, boxes and
//! general rows, duplicate and parallel rows, degenerate vertices, redundant rows and empty
//! feasible sets. Every optimal answer must satisfy the KKT conditions to 1e-9 (relative) and
//! agree with clarabel's minimizer; every empty set must be reported infeasible by both.

mod common;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};
use common::*;
use learner::qp::{ActiveSetSolver, SolveStatus, SolverSettings};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

// clarabel's SDP support links LAPACK/BLAS from the system OpenBLAS.
#[link(name = "openblas")]
extern "C" {}

const KKT_TOLERANCE: f64 = 1e-9;

struct Reference {
    status: SolverStatus,
    u: Vec<f64>,
}

/// clarabel with tight tolerances, and with its defaults when the tight run stalls
/// (InsufficientProgress on nearly dependent rows).
fn clarabel_solve(qp: &Qp) -> Reference {
    let tight = clarabel_solve_with(qp, 1e-11);
    if matches!(tight.status, SolverStatus::Solved | SolverStatus::PrimalInfeasible) {
        return tight;
    }
    clarabel_solve_with(qp, 1e-8)
}

fn clarabel_solve_with(qp: &Qp, tol: f64) -> Reference {
    let m = qp.m;
    let p_rows: Vec<Vec<f64>> =
        (0..m).map(|i| (0..m).map(|j| if j >= i { qp.h[i][j] } else { 0.0 }).collect()).collect();
    let p = CscMatrix::from(p_rows.iter().map(|r| r.iter()));
    let a_rows: Vec<Vec<f64>> = qp.rows.iter().map(|r| r[..m].to_vec()).collect();
    let a = CscMatrix::from(a_rows.iter().map(|r| r.iter()));
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(tol)
        .tol_gap_rel(tol)
        .tol_feas(tol)
        .presolve_enable(false)
        .build()
        .unwrap();
    let cones = [NonnegativeConeT(qp.rows.len())];
    let mut solver = DefaultSolver::new(&p, &qp.f, &a, &qp.w, &cones, settings).unwrap();
    solver.solve();
    Reference { status: solver.solution.status, u: solver.solution.x.clone() }
}

fn solve_ours(solver: &mut ActiveSetSolver, qp: &Qp) -> (SolveStatus, Vec<f64>, Vec<f64>) {
    solver.set_problem(&qp.flat_hessian(), qp.m, &qp.flat_rows()).unwrap();
    let mut u = vec![0.0; qp.m];
    let rep = solver.solve_qp(&qp.f, &qp.w, &mut u);
    let mut mu = vec![0.0; qp.rows.len()];
    solver.multipliers(&mut mu);
    (rep.status, u, mu)
}

fn objective(qp: &Qp, u: &[f64]) -> f64 {
    let m = qp.m;
    let quad: f64 = (0..m).map(|i| (0..m).map(|j| u[i] * qp.h[i][j] * u[j]).sum::<f64>()).sum();
    0.5 * quad + qp.f.iter().zip(u).map(|(a, b)| a * b).sum::<f64>()
}

/// Runs `count` QPs of one family and checks each; returns the worst KKT residual seen.
fn check_family(name: &str, seed: u64, count: usize, make: fn(&mut ChaCha8Rng, usize, usize) -> Qp) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut solver = ActiveSetSolver::new(SolverSettings::default());
    let mut worst: f64 = 0.0;
    let mut clarabel_unsolved = 0;
    for case in 0..count {
        let m = rng.gen_range(1..=8);
        let d = rng.gen_range(2..=64);
        let qp = make(&mut rng, m, d);
        let (status, u, mu) = solve_ours(&mut solver, &qp);
        let reference = clarabel_solve(&qp);
        assert_eq!(
            status,
            SolveStatus::Optimal,
            "{name} case {case} (m={m}, d={d}): {status:?}, clarabel {:?}",
            reference.status
        );
        let residual = kkt(&qp, &u, &mu);
        assert!(residual.worst() <= KKT_TOLERANCE, "{name} case {case} (m={m}, d={d}): KKT {residual:?}");
        worst = worst.max(residual.worst());
        if !matches!(reference.status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            // Our answer is certified by its KKT residual above; there is nothing to compare.
            clarabel_unsolved += 1;
            continue;
        }
        // Strict convexity: one minimizer. Compare in the H-norm scale clarabel's accuracy allows.
        let scale = 1.0 + u.iter().map(|x| x.abs()).fold(0.0, f64::max);
        let diff = u.iter().zip(&reference.u).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(diff <= 1e-5 * scale, "{name} case {case} (m={m}, d={d}): |u − u_clarabel| = {diff:e}");
        // And ours is at least as good (clarabel stops at a tolerance, we at a vertex).
        let (ours, theirs) = (objective(&qp, &u), objective(&qp, &reference.u));
        assert!(
            ours <= theirs + 1e-7 * (1.0 + theirs.abs()),
            "{name} case {case}: objective {ours} vs clarabel {theirs}"
        );
        if let Some(known) = &qp.known_solution {
            let err = u.iter().zip(known).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(
                err <= 1e-8 * (1.0 + known.iter().map(|x| x.abs()).fold(0.0, f64::max)),
                "{name} case {case}: known vertex missed by {err:e}"
            );
        }
    }
    eprintln!("{name}: {count} QPs, worst relative KKT residual {worst:.2e}, clarabel unsolved {clarabel_unsolved}");
    assert!(clarabel_unsolved * 100 <= count, "{name}: clarabel failed on {clarabel_unsolved} of {count}");
    worst
}

#[test]
fn general_rows_and_boxes_match_clarabel() {
    check_family("general", 1, 3000, feasible_general);
}

#[test]
fn duplicate_parallel_and_redundant_rows_match_clarabel() {
    check_family("duplicates", 2, 2500, duplicates_and_parallel);
}

#[test]
fn degenerate_vertices_are_found_exactly() {
    check_family("degenerate", 3, 2500, degenerate_vertex);
}

#[test]
fn empty_feasible_sets_are_reported_infeasible_like_clarabel() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut solver = ActiveSetSolver::new(SolverSettings::default());
    for case in 0..2000 {
        let m = rng.gen_range(1..=8);
        let d = rng.gen_range(2..=64);
        let qp = infeasible(&mut rng, m, d);
        let (status, u, _) = solve_ours(&mut solver, &qp);
        assert_eq!(status, SolveStatus::Infeasible, "case {case} (m={m}, d={d})");
        assert!(u.iter().all(|x| x.is_finite()), "the fallback is finite");
        let reference = clarabel_solve(&qp);
        assert!(
            matches!(reference.status, SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible),
            "case {case}: clarabel says {:?}",
            reference.status
        );
    }
}
