//! The lockstep clock: publish state k, wait for the controller's action for k
//! (and, with `--wait-trainer` or while the expert drives, the trainer's message for k), step,
//! repeat. Deterministic: the trajectory depends only on the answers, never on timing.
//!
//! Every wait sleeps in an iceoryx2 Listener ([`Waiter`]) in slices of [`SLICE`], and once a
//! slice the state publisher's connections are updated, whatever woke the wait, so a controller,
//! trainer or bridge that starts (or restarts) late gets the pending state k from the history
//! and the loop resumes.
//! A wait longer than `run.lockstep_timeout` ends the run with [`super::RunError::LockstepTimeout`];
//! a state beyond what the receivers accept is not published and ends the run with
//! [`super::RunError::StateOutOfRange`], since no answer to it would come.

use super::core::{drain, Answer, Core, Slot};
use super::report::StopReason;
use super::{Ports, RunError};
use ipc::{self, PublishError, Subscriber, Waiter};
use ipc::{messages::monotonic_ns, messages::StateMsg};
use std::time::{Duration, Instant};
use support::stats::LatencyRecorder;

/// Longest single sleep in a wait: connections are refreshed at least this often.
pub const SLICE: Duration = Duration::from_millis(50);

/// Why a wait ended without the answer.
pub(super) enum WaitEnd {
    Timeout,
    Stopped(StopReason),
}

/// Waits until `slot` holds the answer to sample `k` or `timeout` passes.
#[allow(clippy::too_many_arguments)]
fn wait_for<T: Answer>(
    sub: &mut Subscriber<T>,
    waiter: &mut Waiter,
    state_pub: &ipc::Publisher<StateMsg>,
    k: u64,
    timeout: Duration,
    slot: &mut Slot,
    late: &mut u64,
    core: &mut Core,
) -> Result<(), WaitEnd> {
    let start = Instant::now();
    let mut refreshed = start;
    loop {
        drain(sub, k, 0, slot, late, &mut core.invalid);
        if slot.received {
            return Ok(());
        }
        let elapsed = start.elapsed();
        if elapsed >= timeout {
            return Err(WaitEnd::Timeout);
        }
        waiter
            .wait((timeout - elapsed).min(SLICE))
            .ok_or_else(|| WaitEnd::Stopped(super::stop_reason_of(waiter.stop_reason())))?;
        // A reader that connected since the last send gets state k now. By the clock, not on a
        // quiet slice only: a bridge's publisher refreshing its own connections wakes this
        // wait more often than once a slice.
        if refreshed.elapsed() >= SLICE {
            refreshed = Instant::now();
            if let Err(e) = state_pub.update_connections() {
                log::debug!("update_connections on the state topic: {e}");
            }
        }
    }
}

/// Runs `samples` lockstep samples. Returns how the loop ended and, on a timeout, what it
/// waited for.
pub(super) fn run(
    core: &mut Core,
    ports: &mut Ports,
    samples: u64,
    wait_trainer: bool,
    timeout: Duration,
    work: &mut LatencyRecorder,
    waits: &mut LatencyRecorder,
) -> (StopReason, Option<RunError>) {
    let mut t_got: Option<u64> = None;
    for k in 0..samples {
        if let Some(sig) = ipc::termination_signal() {
            return (super::stop_reason_of(Some(ipc::StopReason::Signal(sig))), None);
        }
        core.take_sample(k);
        match core.publish(&ports.state, k, 0) {
            Ok(()) => {}
            Err(PublishError::Fill(detail)) => {
                // Nobody would answer it: waiting would only end in a timeout that blames them.
                core.commit_row();
                return (
                    StopReason::StateOutOfRange,
                    Some(RunError::StateOutOfRange { k, t: core.time_of(k), detail }),
                );
            }
            Err(e) => log::warn!("sample {k}: state not published: {e}"),
        }
        if let Some(t) = t_got {
            work.record(monotonic_ns().saturating_sub(t));
        }
        core.commit_row();
        let t_wait = monotonic_ns();
        let mut learner = Slot::EMPTY;
        let mut expert = Slot::EMPTY;
        let mut late = 0;
        let mut late_expert = 0;
        let need_expert = wait_trainer || core.expert_drives(k);
        let waited = wait_for(
            &mut ports.action,
            &mut ports.action_waiter,
            &ports.state,
            k,
            timeout,
            &mut learner,
            &mut late,
            core,
        )
        .map_err(|e| (e, "the controller's action", ports.action_service.clone()))
        .and_then(|()| {
            if need_expert {
                wait_for(
                    &mut ports.expert,
                    &mut ports.expert_waiter,
                    &ports.state,
                    k,
                    timeout,
                    &mut expert,
                    &mut late_expert,
                    core,
                )
                .map_err(|e| {
                    (e, "the trainer's expert message (action or acknowledgement)", ports.expert_service.clone())
                })
            } else {
                drain(&mut ports.expert, k, 0, &mut expert, &mut late_expert, &mut core.invalid);
                Ok(())
            }
        });
        core.counters.late_actions += late;
        core.counters.late_expert += late_expert;
        let got = monotonic_ns();
        t_got = Some(got);
        waits.record(got.saturating_sub(t_wait));
        match waited {
            Ok(()) => {}
            Err((WaitEnd::Stopped(reason), _, _)) => return (reason, None),
            Err((WaitEnd::Timeout, awaited, service)) => {
                let err = RunError::LockstepTimeout {
                    k,
                    t: core.time_of(k),
                    awaited,
                    service,
                    timeout_s: timeout.as_secs_f64(),
                };
                return (StopReason::LockstepTimeout, Some(err));
            }
        }
        if let Err(e) = core.apply(k, &learner, &expert) {
            core.commit_row();
            return (StopReason::Diverged, Some(RunError::Diverged(e)));
        }
    }
    if let Some(t) = t_got {
        work.record(monotonic_ns().saturating_sub(t));
    }
    core.commit_row();
    (StopReason::Completed, None)
}
