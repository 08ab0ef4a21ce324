//! The plant's states as `trainer run` reads them: every state in order (lockstep, and realtime
//! while it keeps up; realtime more than [`REALTIME_BACKLOG_NS`] behind: the newest), and, when
//! none is there, the wait for the next one (realtime, caught up: a sleep until just after its
//! announced arrival, so the plant's publish wakes nobody).

use super::report::InvalidCounts;
use super::{stop_text, REALTIME_BACKLOG_NS, REALTIME_LAG_NS};
use ipc::{messages::Continuity, messages::StateMsg};
use ipc::{Subscriber, Waiter, Wake};
use model::config::RunMode;
use std::time::Duration;

/// What one look at the state topic gave. Returned once per state: boxing the state would
/// allocate each time.
#[allow(clippy::large_enum_variant)]
pub(super) enum Received {
    /// A state, with how it follows the one before.
    State(StateMsg, Continuity),
    /// No state to process (a refused one, or a wait that ended): look again.
    Again,
    /// The state's listener stopped (a signal, or a failure): why.
    Stop(String),
}

/// The state subscriber, its event, and when the next state is due.
pub(super) struct States {
    subscriber: Subscriber<StateMsg>,
    waiter: Waiter,
    mode: RunMode,
    /// Realtime: when the next state is due (the last state's deadline_ns), once caught up.
    next_due: Option<u64>,
    /// Realtime: the last state's deadline_ns, kept (unlike `next_due`) across reads.
    last_due: Option<u64>,
}

impl States {
    /// States from `subscriber`, woken by `waiter`, read as `mode` reads them.
    pub(super) fn new(subscriber: Subscriber<StateMsg>, waiter: Waiter, mode: RunMode) -> States {
        States { subscriber, waiter, mode, next_due: None, last_due: None }
    }

    /// The next state to process, or a wait for it.
    pub(super) fn receive(&mut self, invalid: &mut InvalidCounts) -> Received {
        // The arrival of the state after the last one read: passed by more than the backlog
        // allows, the states up to now are too old to be worth answering.
        let behind = self.last_due.is_some_and(|due| ipc::messages::monotonic_ns() > due + REALTIME_BACKLOG_NS);
        let next = match self.mode {
            RunMode::Realtime if behind => self.subscriber.latest(),
            RunMode::Realtime | RunMode::Lockstep => self.subscriber.oldest(),
        };
        match next {
            Err(f) => {
                invalid.record("state", &f);
                Received::Again
            }
            Ok(None) if self.wait() => Received::Again,
            Ok(None) => Received::Stop(stop_text(&self.waiter)),
            Ok(Some(rec)) => {
                let state = *rec;
                if self.mode == RunMode::Realtime && state.deadline_ns != 0 {
                    self.next_due = Some(state.deadline_ns);
                    self.last_due = Some(state.deadline_ns);
                }
                Received::State(state, rec.continuity())
            }
        }
    }

    /// Waits for the next state: false when the listener stopped.
    fn wait(&mut self) -> bool {
        match self.next_due.take() {
            // Listening until just before the state is due, so one that comes early (a
            // restarted plant, a wrong deadline) ends the sleep; then napping, so the plant's
            // notify finds nobody asleep. The notification of the state just read is collected
            // first, or it would end the sleep at once.
            Some(due) => {
                self.waiter.drain().is_some()
                    && match self.waiter.sleep_until(due.saturating_sub(REALTIME_LAG_NS)) {
                        Some(Wake::Timeout) => self.waiter.nap_until(due.saturating_add(REALTIME_LAG_NS)).is_some(),
                        woke => woke.is_some(),
                    }
            }
            None => self.waiter.wait(Duration::from_millis(50)).is_some(),
        }
    }
}
