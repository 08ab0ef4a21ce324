//! The tick as a unit: a received state in, the action and its outcome out.
//!
//! [`Tick`] owns the policy ([`LearnedController`], with its double-buffered θ) and the output
//! buffer, so the whole of what the hard loop does between receiving a state and sending its
//! action is one call, [`Tick::process`], testable without shared memory: it swaps in a staged θ
//! (an index flip), forms s = [x; x − x_r; x_r], solves u = h_θ(s) and stamps the compute
//! window. It allocates nothing, never panics and never writes NaN (non-optimal outcomes carry
//! the policy's documented fallback).

use crate::learned::LearnedController;
use ipc::messages::monotonic_ns;
use learner::limits::MAX_INPUTS;
use learner::qp::SolveStatus;

/// Status codes written into `ActionMsg::status`: the index of the status in
/// [`SolveStatus::ALL`].
pub fn status_code(status: SolveStatus) -> u32 {
    match status {
        SolveStatus::Optimal => 0,
        SolveStatus::IterationLimit => 1,
        SolveStatus::Infeasible => 2,
        SolveStatus::InvalidInput => 3,
        SolveStatus::NotReady => 4,
        SolveStatus::Inaccurate => 5,
    }
}

/// What a tick's action is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// u is the QP's optimum for the θ in use.
    Solved,
    /// The solver did not reach an optimum (iteration bound, infeasible rows, inaccuracy) or no
    /// θ is in use yet: u is the policy's fallback, with the solver's status.
    Fallback(SolveStatus),
    /// The state did not fit the policy (dimensions, non-finite features): u is the fallback.
    RefusedInput,
}

impl Outcome {
    /// The solver status behind the outcome (what `ActionMsg::status` and the report count).
    pub fn status(self) -> SolveStatus {
        match self {
            Outcome::Solved => SolveStatus::Optimal,
            Outcome::Fallback(status) => status,
            Outcome::RefusedInput => SolveStatus::InvalidInput,
        }
    }

    fn of(status: SolveStatus) -> Outcome {
        match status {
            SolveStatus::Optimal => Outcome::Solved,
            SolveStatus::InvalidInput => Outcome::RefusedInput,
            other => Outcome::Fallback(other),
        }
    }
}

/// One tick's result besides u ([`Tick::u`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Processed {
    /// What u is.
    pub outcome: Outcome,
    /// The solver's iterations (rows added plus dropped).
    pub iterations: u32,
    /// The θ version that was swapped in at this tick's start, if one was.
    pub swapped_in: Option<u64>,
    /// CLOCK_MONOTONIC ns at the start of the compute window (after the swap).
    pub start_ns: u64,
    /// Forming s and solving.
    pub compute_ns: u64,
    /// The version of the θ that computed u (0 before any).
    pub theta_version: u64,
}

/// The tick: policy and output buffer (see the module documentation).
pub struct Tick {
    controller: LearnedController,
    u: [f64; MAX_INPUTS],
    m: usize,
}

impl Tick {
    /// A tick around `controller`, u zero until the first [`process`](Self::process).
    pub fn new(controller: LearnedController) -> Tick {
        let m = controller.m().min(MAX_INPUTS);
        Tick { controller, u: [0.0; MAX_INPUTS], m }
    }

    /// Turns a received state (x and x_r, n entries each) into the action [`u`](Self::u): swaps
    /// in a staged θ first, so a θ takes effect at a tick boundary.
    #[inline]
    pub fn process(&mut self, x: &[f64], x_r: &[f64]) -> Processed {
        let swapped_in = self.controller.swap_if_staged();
        let start_ns = monotonic_ns();
        let report = self.controller.compute(x, x_r, &mut self.u[..self.m]);
        let compute_ns = monotonic_ns() - start_ns;
        Processed {
            outcome: Outcome::of(report.status),
            iterations: report.iterations,
            swapped_in,
            start_ns,
            compute_ns,
            theta_version: self.controller.version(),
        }
    }

    /// The last action computed (m entries).
    #[inline]
    pub fn u(&self) -> &[f64] {
        &self.u[..self.m]
    }

    /// The policy, to stage θ into, prefetch and rehearse between ticks.
    pub fn controller(&mut self) -> &mut LearnedController {
        &mut self.controller
    }

    /// The version of the θ in use (0 before any).
    pub fn version(&self) -> u64 {
        self.controller.version()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use learner::{SolverSettings, Theta};
    use model::constraints::ConstraintSpec;

    fn tick() -> Tick {
        let c = ConstraintSpec::input_box(&[-1.0], &[1.0]).compile(Some(1), 6).unwrap();
        Tick::new(LearnedController::new(c, 2, SolverSettings::default()).unwrap())
    }

    fn theta(gain: f64) -> Theta {
        Theta::new(&[vec![0.0], vec![0.0], vec![gain], vec![0.0], vec![0.0], vec![0.0]], &[vec![1.0]]).unwrap()
    }

    #[test]
    fn every_solver_outcome_has_its_own_status_code_and_report_key() {
        // The loop counts outcomes in an array indexed by the code: every code must fit it.
        for (index, status) in SolveStatus::ALL.into_iter().enumerate() {
            assert_eq!(status_code(status) as usize, index, "{status:?}");
            assert_eq!(Outcome::of(status).status(), status);
        }
        assert_eq!(status_code(SolveStatus::Inaccurate), 5);
    }

    #[test]
    fn before_any_theta_the_tick_answers_with_the_fallback() {
        let mut t = tick();
        let done = t.process(&[0.3, 0.0], &[0.0, 0.0]);
        assert_eq!(done.outcome, Outcome::Fallback(SolveStatus::NotReady));
        assert_eq!(t.u(), &[0.0]);
        assert_eq!((done.theta_version, done.swapped_in), (0, None));
    }

    #[test]
    fn a_staged_theta_is_swapped_in_by_the_next_tick_and_named_in_its_result() {
        let mut t = tick();
        t.controller().stage_theta(&theta(1.0), 4).unwrap();
        let done = t.process(&[0.5, 0.0], &[0.2, 0.0]);
        assert_eq!((done.outcome, done.swapped_in, done.theta_version), (Outcome::Solved, Some(4), 4));
        assert!((t.u()[0] + 0.3).abs() < 1e-15);
        assert_eq!(t.process(&[0.5, 0.0], &[0.2, 0.0]).swapped_in, None);
    }

    #[test]
    fn a_state_of_the_wrong_dimensions_is_refused_with_the_fallback() {
        let mut t = tick();
        t.controller().stage_theta(&theta(1.0), 1).unwrap();
        let done = t.process(&[0.5], &[0.2]);
        assert_eq!(done.outcome, Outcome::RefusedInput);
        assert!(t.u()[0].is_finite());
    }
}
