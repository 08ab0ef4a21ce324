//! The realtime clock: a fixed rate on absolute deadlines.
//!
//! Tick j wakes at `epoch + j·period` (CLOCK_MONOTONIC, integer nanoseconds, `clock_nanosleep`
//! with TIMER_ABSTIME: no drift, however many ticks). Tick 0 publishes state 0. Tick k ≥ 1:
//!
//! 1. drains the action subscriber and keeps the newest [`ActionMsg`](ipc::messages::ActionMsg)
//!    with sequence k − 1 published no later than this tick's deadline — the `deadline_ns` that
//!    state k − 1 carried (zero-order hold: the plant samples the action at the deadline). None:
//!    a miss, the last input is held; more than `run.outage_ticks` misses in a row: an outage,
//!    the safe action. Answers published after their deadline are counted as late actions;
//! 2. steps the simulation by Ts with that input (whatever the tick rate: `--rate` only sets the
//!    wall-clock pacing);
//! 3. publishes state k with `deadline_ns` = the next tick's deadline (a state beyond what the
//!    receivers accept is not published: the run ends with [`RunError::StateOutOfRange`]);
//! 4. appends the finished row of sample k − 1 to the preallocated log (after the publish and
//!    its wake-up of the listeners, so nothing sits between receiving the action and the state
//!    reaching the controller).
//!
//! Per tick the report has `receive_step_ns` (1–2), `work_ns` (1–3: wake-up to state k sent and
//! its listeners woken, of which `notify_ns` is the wake-up) and `tick_ns` (1–4: the whole tick).
//!
//! The loop never allocates and never spins: between ticks the thread sleeps in
//! `clock_nanosleep`, in slices that end on SIGINT/SIGTERM. A tick that wakes after a later deadline has passed (the VM paused) runs
//! at once, so the grid is kept and a burst of catch-up ticks follows.

use super::core::{drain, Core, Slot};
use super::report::StopReason;
use super::{Ports, RunError};
use crate::clock::{monotonic_ns, Ticker};
use ipc::{self, PublishError};
use std::time::Duration;
use support::stats::LatencyRecorder;

/// What the realtime loop measured besides the counters.
pub(super) struct Figures {
    /// The ticker (its lateness recorder).
    pub ticker: Ticker,
    /// Last tick's wake-up minus its ideal time, nanoseconds.
    pub drift_ns: Option<i64>,
    /// Each tick's whole work, wake-up to the end of its bookkeeping (log row included).
    pub tick_ns: LatencyRecorder,
}

/// Asks the kernel for 1 ns timer slack on this thread (the default, 50 µs, is added to every
/// `clock_nanosleep` wake-up of a normal thread). Best effort: a failure only costs lateness.
fn set_timer_slack() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: prctl(PR_SET_TIMERSLACK, 1) takes plain integers and affects this thread only.
        let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
        if rc != 0 {
            log::info!("prctl(PR_SET_TIMERSLACK, 1) failed: {}", std::io::Error::last_os_error());
        }
    }
}

/// Runs `samples` realtime ticks at `period`.
pub(super) fn run(
    core: &mut Core,
    ports: &mut Ports,
    samples: u64,
    period: Duration,
    work: &mut LatencyRecorder,
    receive_step: &mut LatencyRecorder,
) -> Result<(StopReason, Option<RunError>, Figures), RunError> {
    let period_ns = u64::try_from(period.as_nanos()).unwrap_or(u64::MAX);
    set_timer_slack();
    // The first deadline one period from now; the Ticker's tick j is at epoch' + (j + 1)·period,
    // so epoch' = epoch − period gives tick j at epoch + j·period.
    let epoch = monotonic_ns() + period_ns;
    let mut ticker = Ticker::with_epoch(epoch - period_ns, period)
        .map_err(|e| RunError::Option { option: "--rate".to_string(), message: e.to_string() })?;
    let signalled = || (super::stop_reason_of(ipc::termination_signal().map(ipc::StopReason::Signal)), None);
    let mut tick_ns = LatencyRecorder::new();
    // A slow clock sleeps in slices that a SIGINT/SIGTERM ends (see crate::clock), so the run
    // stops within one slice, not one tick, and still writes its report and log.
    let Some(tick0) = ticker.wait_next(ipc::termination_requested) else {
        let (reason, error) = signalled();
        return Ok((reason, error, Figures { ticker, drift_ns: None, tick_ns }));
    };
    core.take_sample(0);
    if let Err(PublishError::Fill(detail)) = core.publish(&ports.state, 0, ticker.deadline_ns(1)) {
        let err = RunError::StateOutOfRange { k: 0, t: 0.0, detail };
        let figures = Figures { ticker, drift_ns: None, tick_ns: LatencyRecorder::new() };
        return Ok((StopReason::StateOutOfRange, Some(err), figures));
    }
    let mut learner = Slot::EMPTY;
    let mut expert = Slot::EMPTY;
    let mut last_wake = (tick0.deadline_ns, tick0.deadline_ns + tick0.lateness.as_nanos() as u64);
    let mut outcome = (StopReason::Completed, None);
    for k in 1..=samples {
        let Some(tick) = ticker.wait_next(ipc::termination_requested) else {
            outcome = signalled();
            break;
        };
        let wake = monotonic_ns();
        last_wake = (tick.deadline_ns, wake);
        if ipc::termination_requested() {
            outcome = signalled();
            break;
        }
        learner.received = false;
        expert.received = false;
        let c = &mut core.counters;
        drain(&mut ports.action, k - 1, tick.deadline_ns, &mut learner, &mut c.late_actions, &mut core.invalid);
        drain(&mut ports.expert, k - 1, tick.deadline_ns, &mut expert, &mut c.late_expert, &mut core.invalid);
        if let Err(e) = core.apply(k - 1, &learner, &expert) {
            core.commit_row();
            outcome = (StopReason::Diverged, Some(RunError::Diverged(e)));
            break;
        }
        receive_step.record(monotonic_ns().saturating_sub(wake));
        if k < samples {
            core.take_sample(k);
            // Other failures are counted and the tick goes on; a state every receiver would
            // refuse ends the run, naming it.
            if let Err(PublishError::Fill(detail)) = core.publish(&ports.state, k, ticker.deadline_ns(k + 1)) {
                core.commit_row();
                outcome =
                    (StopReason::StateOutOfRange, Some(RunError::StateOutOfRange { k, t: core.time_of(k), detail }));
                break;
            }
        }
        work.record(monotonic_ns().saturating_sub(wake));
        core.commit_row();
        tick_ns.record(monotonic_ns().saturating_sub(wake));
    }
    let (deadline, wake) = last_wake;
    let drift_ns = Some(i64::try_from(i128::from(wake) - i128::from(deadline)).unwrap_or(i64::MAX));
    Ok((outcome.0, outcome.1, Figures { ticker, drift_ns, tick_ns }))
}
