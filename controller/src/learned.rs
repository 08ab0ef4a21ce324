//! The learned controller: h_θ(s) with double-buffered θ for hot swaps.
//!
//! Two policies share the constraints: the *active* one serves ticks; a new θ is validated and
//! factorized into the *standby* one off the tick ([`LearnedController::stage_theta`]), and
//! [`LearnedController::swap_if_staged`] makes it active at the next tick boundary by flipping
//! an index. So the tick never pays for a factorization, and a rejected θ never disturbs the one
//! in use.

use learner::constraints::LearnerConstraints;
use learner::features::write_features;
use learner::limits::MAX_FEATURES;
use learner::policy::PolicyError;
use learner::qp::{HeapStorage, SolveReport};
use learner::{Policy, SolverSettings, Theta};

/// Why a θ was not staged.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum StageError {
    /// The version is not above the one in use (or staged): θ versions only go up.
    #[error("theta version {version} is not above the current version {current}")]
    VersionNotIncreasing {
        /// The offered version.
        version: u64,
        /// The newest version in use or staged.
        current: u64,
    },
    /// θ is not in Θ, or does not fit the constraints' dimensions.
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// The learned controller. See the module documentation.
pub struct LearnedController {
    /// On the heap, allocated once here: a policy holds its gain, θ and constraints by value
    /// (hundreds of kB at the learner's capacities), too much to move on a thread's stack; its
    /// solver's workspace is sized for this problem (a few hundred bytes for the helicopter, a
    /// few hundred kB for a process plant at a long learner horizon).
    policies: [Box<Policy<HeapStorage>>; 2],
    versions: [u64; 2],
    active: usize,
    staged: bool,
    has_theta: bool,
    n: usize,
    s: [f64; MAX_FEATURES],
}

impl LearnedController {
    /// A controller for n states over `constraints` (built for n_s = 3n), with no θ yet: until
    /// one is staged and swapped in, ticks return the policy's `NotReady` fallback.
    ///
    /// # Errors
    /// When the constraints were not built for n_s = 3n.
    pub fn new(constraints: LearnerConstraints, n: usize, settings: SolverSettings) -> Result<Self, String> {
        if constraints.n_s() != learner::features::feature_dim(n) {
            return Err(format!(
                "the constraints are for n_s = {} features but {n} states give n_s = {}",
                constraints.n_s(),
                learner::features::feature_dim(n)
            ));
        }
        let policy = |c: LearnerConstraints| {
            Policy::<HeapStorage>::with_storage(c, settings).map(Box::new).map_err(|e| e.to_string())
        };
        Ok(LearnedController {
            policies: [policy(constraints.clone())?, policy(constraints)?],
            versions: [0, 0],
            active: 0,
            staged: false,
            has_theta: false,
            n,
            s: [0.0; MAX_FEATURES],
        })
    }

    /// Off the tick: validates θ and does all per-θ work in the standby policy. A θ staged but
    /// not yet swapped in is replaced. Allocation-free.
    ///
    /// # Errors
    /// [`StageError`] naming the reason; the θ in use is untouched.
    pub fn stage_theta(&mut self, theta: &Theta, version: u64) -> Result<(), StageError> {
        let current = if self.staged { self.versions[1 - self.active] } else { self.versions[self.active] };
        if self.has_theta && version <= current {
            return Err(StageError::VersionNotIncreasing { version, current });
        }
        let standby = 1 - self.active;
        self.policies[standby].set_theta(theta)?;
        self.versions[standby] = version;
        self.staged = true;
        Ok(())
    }

    /// At a tick boundary: makes a staged θ active. Returns its version when it swapped.
    #[inline]
    pub fn swap_if_staged(&mut self) -> Option<u64> {
        if !self.staged {
            return None;
        }
        self.active = 1 - self.active;
        self.staged = false;
        self.has_theta = true;
        // The new policy starts warm from its own last active set, which belongs to its old θ.
        self.policies[self.active].solver_mut().reset_warm_start();
        Some(self.versions[self.active])
    }

    /// The tick's work: s = [x; x − x_r; x_r], u = h_θ(s). `x` and `x_r` need n entries, `u` m.
    /// Never panics and never writes NaN (non-optimal outcomes carry the policy's fallback).
    #[inline]
    pub fn compute(&mut self, x: &[f64], x_r: &[f64], u: &mut [f64]) -> SolveReport {
        let n = self.n;
        let n_s = 3 * n;
        if x.len() < n || x_r.len() < n {
            // Dimensions are validated on receipt; this only keeps the slicing total.
            return self.policies[self.active].evaluate(&[], u);
        }
        write_features(&x[..n], &x_r[..n], &mut self.s[..n_s]);
        self.policies[self.active].evaluate(&self.s[..n_s], u)
    }

    /// Prefetches what the next [`compute`](Self::compute) reads (the features buffer and the
    /// policy the tick will use): called at wake-up, before the receive, so the solve does not
    /// stall on the cache misses a sleep leaves behind (see `learner::prefetch`). With a θ
    /// staged, that is the standby policy, which the tick swaps in: it was factorized off the
    /// tick, possibly on the other CPU, so its lines are the coldest of all.
    pub fn prefetch(&self) {
        learner::prefetch::prefetch(&self.s[..(3 * self.n).min(self.s.len())]);
        learner::prefetch::prefetch(&self.n);
        learner::prefetch::prefetch(&self.active);
        self.policies[self.next_tick_policy()].prefetch();
    }

    /// Runs the next tick's solve once ahead of time on the last features, with the policy that
    /// tick will use (the staged one when a θ waits), and discards it: the tick then finds the
    /// solver's code and data warm, not only the data lines [`prefetch`](Self::prefetch) asks
    /// for. The warm start is put back, so the tick's result is bit for bit what it would have
    /// been (`Policy::rehearse`). Off the tick only: it costs two solves (the second runs an
    /// active-set change).
    pub fn rehearse(&mut self) {
        let n_s = (3 * self.n).min(MAX_FEATURES);
        let next = self.next_tick_policy();
        self.policies[next].rehearse(&self.s[..n_s]);
    }

    /// The policy the next tick will use: the staged one when a θ waits to be swapped in.
    fn next_tick_policy(&self) -> usize {
        if self.staged {
            1 - self.active
        } else {
            self.active
        }
    }

    /// The version of the θ in use (0 before any).
    pub fn version(&self) -> u64 {
        if self.has_theta {
            self.versions[self.active]
        } else {
            0
        }
    }

    /// Whether a θ is in use.
    pub fn has_theta(&self) -> bool {
        self.has_theta
    }

    /// Inputs m.
    pub fn m(&self) -> usize {
        self.policies[0].constraints().m()
    }

    /// States n.
    pub fn n(&self) -> usize {
        self.n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use learner::qp::SolveStatus;
    use model::constraints::ConstraintSpec;

    fn controller() -> LearnedController {
        let c = ConstraintSpec::input_box(&[-1.0], &[1.0]).compile(Some(1), 6).unwrap();
        LearnedController::new(c, 2, SolverSettings::default()).unwrap()
    }

    fn theta(gain: f64) -> Theta {
        // θ_uu = 1, θ_su on the error features: u = −gain·(x − x_r)₀.
        Theta::new(&[vec![0.0], vec![0.0], vec![gain], vec![0.0], vec![0.0], vec![0.0]], &[vec![1.0]]).unwrap()
    }

    #[test]
    fn before_any_theta_the_tick_gives_the_fallback() {
        let mut c = controller();
        let mut u = [5.0];
        assert_eq!(c.compute(&[0.3, 0.0], &[0.0, 0.0], &mut u).status, SolveStatus::NotReady);
        assert_eq!(u[0], 0.0);
        assert_eq!(c.version(), 0);
    }

    #[test]
    fn a_staged_theta_takes_effect_only_at_the_swap() {
        let mut c = controller();
        c.stage_theta(&theta(1.0), 1).unwrap();
        assert_eq!(c.swap_if_staged(), Some(1));
        let mut u = [0.0];
        c.compute(&[0.5, 0.0], &[0.2, 0.0], &mut u);
        assert!((u[0] + 0.3).abs() < 1e-15);
        c.stage_theta(&theta(2.0), 2).unwrap();
        c.compute(&[0.5, 0.0], &[0.2, 0.0], &mut u);
        assert!((u[0] + 0.3).abs() < 1e-15, "still the old θ until the swap");
        assert_eq!(c.swap_if_staged(), Some(2));
        assert_eq!(c.swap_if_staged(), None);
        c.compute(&[0.5, 0.0], &[0.2, 0.0], &mut u);
        assert!((u[0] + 0.6).abs() < 1e-15);
        assert_eq!(c.version(), 2);
    }

    #[test]
    fn rehearsals_before_and_after_a_staged_theta_change_no_tick() {
        let (mut plain, mut rehearsed) = (controller(), controller());
        rehearsed.rehearse(); // before any θ: harmless
        let (mut a, mut b) = ([0.0], [0.0]);
        for k in 0..200u32 {
            if k % 50 == 0 {
                let gain = 1.0 + f64::from(k) / 25.0;
                for c in [&mut plain, &mut rehearsed] {
                    c.stage_theta(&theta(gain), u64::from(k) + 1).unwrap();
                }
            }
            rehearsed.rehearse(); // the staged policy, if any, on the last features
            plain.swap_if_staged();
            rehearsed.swap_if_staged();
            let x = [0.8 * (f64::from(k) * 0.2).sin(), 0.0];
            let (ra, rb) = (plain.compute(&x, &[0.1, 0.0], &mut a), rehearsed.compute(&x, &[0.1, 0.0], &mut b));
            assert_eq!(ra.status, rb.status);
            assert_eq!(a[0].to_bits(), b[0].to_bits(), "tick {k}");
        }
        assert_eq!(rehearsed.version(), 151);
    }

    #[test]
    fn versions_only_go_up_and_a_rejected_theta_leaves_the_active_one() {
        let mut c = controller();
        c.stage_theta(&theta(1.0), 5).unwrap();
        c.swap_if_staged();
        assert_eq!(c.stage_theta(&theta(2.0), 5), Err(StageError::VersionNotIncreasing { version: 5, current: 5 }));
        assert_eq!(c.stage_theta(&theta(2.0), 3), Err(StageError::VersionNotIncreasing { version: 3, current: 5 }));
        let wrong_dims = Theta::new(&[vec![1.0]], &[vec![1.0]]).unwrap();
        assert!(matches!(c.stage_theta(&wrong_dims, 6), Err(StageError::Policy(_))));
        assert_eq!(c.swap_if_staged(), None);
        let mut u = [0.0];
        c.compute(&[0.5, 0.0], &[0.2, 0.0], &mut u);
        assert!((u[0] + 0.3).abs() < 1e-15);
    }
}
