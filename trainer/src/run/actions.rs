//! The controller's actions as `trainer run` sees them: kept in a ring by sample index, so the
//! action of state k is found when k is processed (for the input error and, in the regression,
//! the applied-action row), and waited for in lockstep while a controller is in the loop.

use super::report::InvalidCounts;
use ipc::messages::ActionMsg;
use ipc::{Subscriber, Waiter};
use learner::limits::MAX_INPUTS;
use std::time::{Duration, Instant};

/// In lockstep, how long the trainer waits for the controller's action k before logging the
/// input error of k as missing (the wait ends as soon as the action arrives). A relay that
/// restarted (the Zenoh bridge) gets the pending state and the controller's last action from
/// two publishers' refreshes, each within a wait slice, so the action may trail the state by
/// tens of milliseconds, more on a loaded machine; the plant waits for us meanwhile anyway.
const ACTION_WAIT: Duration = Duration::from_millis(500);
/// After this many consecutive samples without the controller's action, the lockstep trainer
/// stops waiting for actions until one arrives again (no controller in the loop).
const ACTION_ABSENT_STREAK: u32 = 5;
/// Actions kept for matching by sequence number.
const ACTION_RING: usize = 64;

/// One action of the controller, kept for matching with the state of the same k.
#[derive(Debug, Clone, Copy)]
pub(super) struct SeenAction {
    pub(super) k: u64,
    pub(super) u: [f64; MAX_INPUTS],
    pub(super) theta_version: u64,
}

/// The action subscriber, its event and the ring of the newest actions.
pub(super) struct Actions {
    subscriber: Subscriber<ActionMsg>,
    waiter: Waiter,
    ring: [SeenAction; ACTION_RING],
    m: usize,
    /// An action arrived since the last absent streak: lockstep waits for the next ones.
    controller_seen: bool,
    absent_streak: u32,
    /// States whose action was found.
    pub(super) matched: u64,
    /// States without their action.
    pub(super) missing: u64,
}

impl Actions {
    /// Matching actions of `m` inputs from `subscriber`, woken by `waiter`.
    pub(super) fn new(subscriber: Subscriber<ActionMsg>, waiter: Waiter, m: usize) -> Actions {
        Actions {
            subscriber,
            waiter,
            ring: [SeenAction { k: u64::MAX, u: [0.0; MAX_INPUTS], theta_version: 0 }; ACTION_RING],
            m,
            controller_seen: false,
            absent_streak: 0,
            matched: 0,
            missing: 0,
        }
    }

    /// The subscriber, for the θ history read at start (it only looks at the θ in use).
    pub(super) fn subscriber(&mut self) -> &mut Subscriber<ActionMsg> {
        &mut self.subscriber
    }

    /// Drains the action subscriber into the ring; keeps the newest θ version the controller
    /// reports in use in `in_use`.
    pub(super) fn drain(&mut self, invalid: &mut InvalidCounts, in_use: &mut u64) {
        loop {
            match self.subscriber.oldest() {
                Ok(Some(a)) => {
                    let slot = &mut self.ring[(a.k() % ACTION_RING as u64) as usize];
                    slot.k = a.k();
                    slot.u[..self.m].copy_from_slice(&a.u()[..self.m]);
                    slot.theta_version = a.theta_version;
                    *in_use = (*in_use).max(a.theta_version);
                    self.controller_seen = true;
                }
                Ok(None) => break,
                Err(f) => invalid.record("action", &f),
            }
        }
    }

    /// The action of state k, waited for up to [`ACTION_WAIT`] when `wait` (lockstep) while a
    /// controller is in the loop; counted as matched or missing.
    pub(super) fn of_state(
        &mut self,
        k: u64,
        wait: bool,
        invalid: &mut InvalidCounts,
        in_use: &mut u64,
    ) -> Option<SeenAction> {
        self.drain(invalid, in_use);
        let mut action = self.find(k);
        if action.is_none() && wait && (self.controller_seen || self.absent_streak < ACTION_ABSENT_STREAK) {
            let deadline = Instant::now() + ACTION_WAIT;
            while action.is_none() {
                let now = Instant::now();
                if now >= deadline {
                    break;
                }
                if self.waiter.wait(deadline - now).is_none() {
                    break;
                }
                self.drain(invalid, in_use);
                action = self.find(k);
            }
        }
        if action.is_some() {
            self.matched += 1;
            self.absent_streak = 0;
        } else {
            self.missing += 1;
            self.absent_streak = self.absent_streak.saturating_add(1);
            if self.absent_streak >= ACTION_ABSENT_STREAK {
                // Wait again only once an action shows up.
                self.controller_seen = false;
            }
        }
        action
    }

    fn find(&self, k: u64) -> Option<SeenAction> {
        let a = self.ring[(k % ACTION_RING as u64) as usize];
        (a.k == k).then_some(a)
    }
}
