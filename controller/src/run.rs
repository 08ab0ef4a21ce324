//! `controller run`: the hard loop of a running system.
//!
//! ```text
//! loop {
//!     wait for the state event (or poll: --spin; or sleep to the announced deadline and
//!     poll from there: --time-triggered)                    ← the only blocking point
//!     ── tick ──────────────────────────────────────────────────────────────────────
//!     newest state, validated, read in place (zero-copy)
//!     swap in a staged θ (an index flip)
//!     s = [x; x − x_r; x_r], u = h_θ(s)                       (LearnedController::compute)
//!     publish u (loaned, written in place, sent; then the action's listeners woken)
//!     record compute, latency, wake-up into preallocated histograms
//!     ── off the tick ──────────────────────────────────────────────────────────────
//!     new θ? validate + factorize into the standby policy
//!     end of a telemetry window (1 s): publish TelemetryMsg, log a summary line
//! }
//! ```
//!
//! # Wake-up modes
//! - **event** (default): sleeps on the state topic's listener; the plant's notify wakes it.
//!   Cheapest in CPU, but waking a sleeping thread on another CPU costs the *plant's* tick
//!   4–6 µs on a VM (BENCHMARKS.md), and the loop's caches go cold while it sleeps.
//! - **time-triggered** (`--time-triggered`): every realtime state announces when the next one
//!   comes (`StateMsg::deadline_ns`, the plant's next tick). The loop sleeps until
//!   [`WAKE_LEAD_NS`] before it, rehearses the tick's solve on the last state and an
//!   active-set change (`shared::Policy::rehearse`; results discarded, warm start put back:
//!   the tick's code and data are then warm even when another process shared the CPU in
//!   between), and polls the subscriber until
//!   [`POLL_BUDGET_NS`] after it; the listener stays attached as the fallback for a late or
//!   missing state (and in lockstep, whose states carry no deadline). The plant's notify then
//!   finds the listener still holding its last wake-up and costs no system call. Price: the
//!   poll window, about 5–10 % of a core at 1 kHz.
//! - **event, rehearsed** (`--event --rehearse`): still woken by the state's event, but the
//!   loop also sleeps until [`WAKE_LEAD_NS`] before the announced state, rehearses the tick's
//!   solve as the time-triggered mode does, and goes back to sleep on the event. The reaction is
//!   the event's; the rehearsal only warms the caches, so a process that shares the CPU between
//!   ticks (the trainer's refits) costs the tick less. If the state is already there when the
//!   timer fires, the rehearsal is skipped. Price: a second wake-up per tick.
//!
//! In both modes that sleep towards an announced state, the sleep listens on the state event, so
//! a state that comes sooner (a plant restarted at another rate, a deadline that was wrong)
//! ends it and is answered at once; it only stops listening when it wakes, just before the
//! state is due, so an on-time state's notify still wakes nobody. And an announced deadline is
//! slept towards only if it fits the plant's clock as the loop has seen it: at most
//! [`RESYNC_PERIODS`] times the spacing of the last two deadlines ahead. Otherwise (the first two
//! states of a plant session, one far ahead) the loop re-synchronises: it waits for the next
//! state on the event and learns the period again from the deadlines that follow.
//! - **spin** (`--spin`): polls all the time; lowest latency, one core at 100 %.
//!
//! Nothing in the tick allocates, locks, formats or makes a syscall other than the IPC and the
//! CLOCK_MONOTONIC reads (vDSO). After each tick, off it, one clock_gettime reads the thread's
//! CPU time: a deadline miss is the controller's only if the thread also ran longer than
//! [`OWN_TIME_BUDGET_NS`] between two such reads (preempted by another thread, or its vCPU by
//! the hypervisor, it did not run). Allocations inside the tick are counted by
//! [`crate::alloc::TickAllocator`]; iceoryx2's one small block per publish comes from its pool.
//!
//! # Bad input (issue 7.2)
//! - **A state that fails validation** (NaN or infinity, |value| above
//!   [`shared::messages::MAX_STATE_MAGNITUDE`], wrong dimensions, a bad header, a sequence number
//!   that goes backwards within the plant's session) is skipped: it is never answered, so no
//!   action is computed from it and none can carry NaN; the plant's miss and outage rule then
//!   applies its safe action. It is counted by reason in the report's `invalid_states` and
//!   logged with the reason (`state rejected: …`) off the tick.
//! - **A sequence gap** (states lost or overwritten) is not an error: the newest state is
//!   answered and the missed ones are counted in `missed_states`.
//! - **A θ that fails** (NaN or infinity, wrong dimensions, θ_uu not symmetric or not ⪰ I, a
//!   version that does not increase) is refused off the tick and counted by reason in
//!   `theta_rejected_reasons` (also during the start-up wait); the θ in use is kept, and the log
//!   line names the version, the reason and the version kept.
//! - Whatever the state, the solver's outcome is a finite action inside the input box
//!   (non-optimal outcomes carry the documented fallback).

use crate::alloc::{self, TickGuard};
use crate::learned::LearnedController;
use crate::slow_ticks::{SlowTick, SlowTicks};
use serde::Serialize;
use shared::config::Config;
use shared::constraints::ConstraintSpec;
use shared::ipc::{create_node, Namespace, Publisher, Subscriber, Topic, Waiter, Wake};
use shared::messages::{
    monotonic_ns, ActionMsg, SequenceTracker, StateDims, StateMsg, TelemetryMsg, ThetaDims, ThetaMsg,
};
use shared::qp::SolveStatus;
use shared::rt::{self, RtOptions, RtStep};
use shared::stats::{LatencyRecorder, LatencySummary};
use shared::ThetaJson;
use shared::{SolverSettings, Theta};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Options of `controller run`.
#[derive(Debug, Clone)]
pub struct RunArgs {
    /// The system's namespace.
    pub namespace: String,
    /// Configuration (the embedded default otherwise).
    pub config: Option<PathBuf>,
    /// A θ file to start from (version 0: any trainer θ replaces it).
    pub theta: Option<PathBuf>,
    /// How the loop waits for the next state.
    pub wake: WakeMode,
    /// Event wake-up: also rehearse the tick's solve [`WAKE_LEAD_NS`] before each announced
    /// state (the time-triggered mode always does; busy-polling needs not).
    pub rehearse: bool,
    /// Length of a telemetry window: a [`TelemetryMsg`] with the window's percentiles is
    /// published (and a summary line logged) at the end of each.
    pub telemetry_period: Duration,
    /// JSON report written at exit.
    pub report: Option<PathBuf>,
    /// Real-time set-up.
    pub rt: RtOptions,
    /// Stop after this many ticks (for tests and benchmarks); run until SIGINT/SIGTERM otherwise.
    pub max_ticks: Option<u64>,
    /// Stop when no state arrived for this long (the plant is gone for good); `None`: wait forever.
    pub idle_exit: Option<Duration>,
    /// At start, wait up to this long for the running system's current θ (0: do not wait).
    pub theta_wait: Duration,
    /// Written (empty) once set-up is done and the loop is about to start: a launcher starts
    /// the plant's clock only then.
    pub ready_file: Option<PathBuf>,
    /// Overrides the solver's hard bound on active-set iterations per tick
    /// ([`SolverSettings::max_iterations`]); a tick that reaches it publishes the fallback with
    /// status `iteration_limit` (counted in the report's `status_counts`).
    pub max_iterations: Option<u32>,
}

/// How `controller run` waits for states (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WakeMode {
    /// Sleep on the state event.
    #[default]
    Event,
    /// Sleep until just before the announced next state, then poll; the event as fallback.
    TimeTriggered,
    /// Busy-poll.
    Spin,
}

impl WakeMode {
    fn describe(self) -> &'static str {
        match self {
            WakeMode::Event => "event",
            WakeMode::TimeTriggered => "time-triggered",
            WakeMode::Spin => "busy-poll",
        }
    }
}

/// Time-triggered wake-up: how long before the announced deadline the loop wakes. Its own
/// sleep ends late by about what the plant's does, and it must be polling before the plant
/// publishes.
pub const WAKE_LEAD_NS: u64 = 50_000;

/// Time-triggered wake-up: how long after the announced deadline the loop polls before it falls
/// back to sleeping on the event (a late plant tick, a lost state, the end of the run).
pub const POLL_BUDGET_NS: u64 = 200_000;

/// The issue's target for the compute time per tick (p99.9): ticks above it are kept in the
/// report's `slow_ticks`.
pub const COMPUTE_TARGET_NS: u64 = 2_000;

/// How many slow ticks the report keeps (the rest are counted): 40 bytes each. At 1 kHz a run
/// at p99.9 = the target has 3 600 in an hour.
pub const SLOW_TICKS_KEPT: usize = 4_096;

/// Status codes written into [`ActionMsg::status`]: the index of the status in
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

/// Counts by reason, in fixed storage (no allocation when counting).
#[derive(Debug, Clone, Default)]
struct ReasonCounts {
    entries: [(&'static str, u64); 16],
    len: usize,
}

impl ReasonCounts {
    fn add(&mut self, reason: &'static str) {
        for e in &mut self.entries[..self.len] {
            if e.0 == reason {
                e.1 += 1;
                return;
            }
        }
        if self.len < self.entries.len() {
            self.entries[self.len] = (reason, 1);
            self.len += 1;
        }
    }

    fn to_map(&self) -> serde_json::Map<String, serde_json::Value> {
        self.entries[..self.len].iter().map(|(k, v)| (k.to_string(), serde_json::Value::from(*v))).collect()
    }

    fn total(&self) -> u64 {
        self.entries[..self.len].iter().map(|e| e.1).sum()
    }
}

/// A miss is the controller's only if its own time (receive → publish) was above this as well
/// as above what the deadline left after the state's publication: a state published a few µs
/// before its deadline leaves no time to anyone, and the controller's own time is 1–5 µs
/// (BENCHMARKS.md). 50 µs is the issue's bound on state → action for the event wake-up.
pub const OWN_TIME_BUDGET_NS: u64 = 50_000;

/// Why an action missed its deadline, as far as the tick can tell ([`classify_miss`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissCause {
    /// The state was published at or after its action's deadline.
    PlantLate,
    /// The state left less time than the controller's normal own time
    /// ([`OWN_TIME_BUDGET_NS`]), and its own time fitted that budget.
    PlantLeftTooLittle,
    /// The own time would have fitted, but the wake-up came too late.
    SchedulerLate,
    /// The own time overran both what was left and the budget: the controller's, unless the
    /// thread did not run for that long ([`overrun_is_ours`], checked off the tick).
    OwnTimeOverran,
}

/// Whether an [`MissCause::OwnTimeOverran`] miss is the controller's, from the CPU time its
/// thread used from before the wait to after the publish (CLOCK_THREAD_CPUTIME_ID, which
/// leaves out time another thread ran and, with the kernel's steal-time accounting, time the
/// hypervisor ran someone else on this vCPU): only if the thread really ran beyond the
/// budget. The span covers the tick and some more (the wait's return, a rehearsal), so a
/// real overrun of ours is never excused; interrupt handling on the CPU counts as ours (the
/// kernel charges it to the thread), which errs the same way.
pub fn overrun_is_ours(thread_cpu_spent_ns: u64) -> bool {
    thread_cpu_spent_ns > OWN_TIME_BUDGET_NS
}

/// Classifies a missed deadline from the tick's stamps (CLOCK_MONOTONIC ns): the state's
/// publication, its receipt, the action's publication, and the deadline (`action_ns` is past it).
pub fn classify_miss(state_publish_ns: u64, receive_ns: u64, action_ns: u64, deadline_ns: u64) -> MissCause {
    let own_ns = action_ns.saturating_sub(receive_ns);
    if state_publish_ns >= deadline_ns {
        MissCause::PlantLate
    } else if state_publish_ns.saturating_add(own_ns) <= deadline_ns {
        // Even a wake-up at the state's publication would have been on time.
        MissCause::SchedulerLate
    } else if own_ns <= OWN_TIME_BUDGET_NS {
        MissCause::PlantLeftTooLittle
    } else {
        MissCause::OwnTimeOverran
    }
}

/// Deadline misses, split by cause.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Misses {
    /// All actions published after their deadline.
    pub total: u64,
    /// Our own time (receive → publish) exceeded the time the deadline left after the state's
    /// publication and [`OWN_TIME_BUDGET_NS`], and the thread ran (used CPU) longer than that
    /// budget meanwhile ([`overrun_is_ours`]): the controller's fault.
    pub controller_late: u64,
    /// Our own time fitted, but the wake-up came too late, or the thread was preempted between
    /// its wake-up and the publish (`preempted`): the scheduler's fault.
    pub scheduler_late: u64,
    /// Of `scheduler_late`: receive → publish was too long, but the thread used no more than
    /// [`OWN_TIME_BUDGET_NS`] of CPU meanwhile: it was preempted by another thread, or its vCPU
    /// by the hypervisor (the thread's CPU time, read off the tick).
    pub preempted: u64,
    /// The state was published after its action's deadline (the plant's tick was late), or
    /// so shortly before it that not even the controller's normal own time fitted
    /// (`plant_left_too_little`).
    pub plant_late: u64,
    /// Of `plant_late`: published before the deadline, but with less time left than the own
    /// time, which was within [`OWN_TIME_BUDGET_NS`].
    pub plant_left_too_little: u64,
}

/// The JSON report of `controller run`.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// Ticks (actions published).
    pub ticks: u64,
    /// Forming s and solving, per tick.
    pub compute_ns: LatencySummary,
    /// State publish (plant) → action sent (controller): from the plant's stamp just before its
    /// send to the return of the controller's send, when u is in the plant's queue. Waking the
    /// action's listeners comes after, in `action_notify_ns`.
    pub latency_ns: LatencySummary,
    /// State publish → the controller has it (wake-up lateness plus transport, then the
    /// connection refresh before the tick and the receive).
    pub wakeup_ns: LatencySummary,
    /// State publish → the wait returned (or the poll saw the state), before any work of the
    /// tick: the part of `wakeup_ns` that is the plant's send and notify, the kernel's and the
    /// hypervisor's wake-up; 0 when the state came after the wait had ended.
    pub woken_ns: LatencySummary,
    /// Per tick, after the action is sent: waking its event's listeners (a `FUTEX_WAKE` when the
    /// trainer's Waiter sleeps, nothing otherwise).
    pub action_notify_ns: LatencySummary,
    /// θ publish (trainer) → the first tick that uses it.
    pub theta_to_use_ns: LatencySummary,
    /// The ticks whose compute time exceeded [`COMPUTE_TARGET_NS`], with their stamps.
    pub slow_ticks: SlowTicks,
    /// θ swaps made.
    pub theta_swaps: u64,
    /// θ messages refused (validation or versions).
    pub theta_rejected: u64,
    /// Why, by reason: the message's (`non_finite`, `dimension`, `sequence_backwards`,
    /// `sequence_repeated`, `session_restart_backwards`, …), θ's (`theta_not_above_identity`,
    /// `theta_not_symmetric`, …) or the controller's (`version_not_increasing`).
    pub theta_rejected_reasons: serde_json::Map<String, serde_json::Value>,
    /// Version of the θ in use at exit.
    pub theta_version: u64,
    /// Deadline misses (realtime only; lockstep states carry no deadline).
    pub deadline_misses: Misses,
    /// Tick outcomes by solver status.
    pub status_counts: serde_json::Map<String, serde_json::Value>,
    /// State messages refused (skipped, never answered), by reason (`non_finite`,
    /// `out_of_range`, `dimension`, `sequence_backwards`, …).
    pub invalid_states: serde_json::Map<String, serde_json::Value>,
    /// States that arrived while a newer one was already there (skipped, never answered).
    pub skipped_states: u64,
    /// States never answered, from gaps in the sequence numbers (skipped ones, and those
    /// overwritten in the receive buffer while the controller was not running).
    pub missed_states: u64,
    /// Plant restarts seen (a new session of the state publisher after the first): each is
    /// answered from its k = 0 on in a new action session.
    pub plant_restarts: u64,
    /// Actions that could not be published.
    pub publish_failures: u64,
    /// Allocations inside ticks that reached the system allocator (target 0).
    pub tick_heap_allocations: u64,
    /// The same, by step of the tick: receive, compute, publish.
    pub tick_heap_allocations_by_step: [u64; 3],
    /// iceoryx2's per-publish blocks served from the preallocated pool.
    pub tick_pool_allocations: u64,
    /// Whether the allocation counters are live in this binary.
    pub allocation_counting: bool,
    /// Real-time set-up, step by step.
    pub realtime_setup: Vec<RtStep>,
    /// Dead nodes of earlier runs cleaned at start.
    pub dead_nodes_cleaned: u64,
    /// Why the loop ended.
    pub stop_reason: String,
    /// Peak resident memory (VmHWM), KiB.
    pub peak_rss_kib: Option<u64>,
    /// How the loop waited for states: `event`, `time-triggered` or `busy-poll`.
    pub wake_mode: &'static str,
    /// Time-triggered mode: states that arrived inside the poll window (the rest came through
    /// the event fallback).
    pub time_triggered_polled: u64,
    /// Whether the loop rehearses the tick's solve before each announced state
    /// (time-triggered, or event wake-up with `--rehearse`).
    pub rehearse: bool,
    /// Rehearsals run (a tick whose state was already there when the loop woke for its
    /// rehearsal has none).
    pub rehearsals: u64,
    /// Time-triggered and rehearsed modes: states whose announced deadline the loop did not
    /// sleep towards, waiting for the next state on the event instead: the first two of each
    /// plant session (its period is learnt from them), the first after a deadline that broke the
    /// spacing, and any deadline more than [`RESYNC_PERIODS`] periods ahead.
    pub resyncs: u64,
    /// Time-triggered and rehearsed modes: states that were there before the loop woke for them
    /// (they ended its sleep, or were waiting when it began): a plant restarted at another
    /// rate, or a plant and a loop both late on a loaded machine.
    pub woken_early: u64,
    /// Telemetry messages published.
    pub telemetry_published: u64,
    /// CPU time the process used (user + system, getrusage), seconds: what a wake-up mode
    /// costs (busy-poll ≈ the wall time, event ≈ the work).
    pub cpu_s: Option<f64>,
}

/// The report key of a receive failure: the validation reason, or `receive_failed`.
fn receive_reason(failure: &shared::ipc::ReceiveFailure) -> &'static str {
    match failure {
        shared::ipc::ReceiveFailure::Invalid { error, .. } => error.reason(),
        shared::ipc::ReceiveFailure::Receive(_) => "receive_failed",
    }
}

/// Validates a received θ (θ ∈ Θ, [`ThetaMsg::to_theta`]) and stages it with its version.
///
/// # Errors
/// The reason key for the report and the message for the log; the θ in use is untouched.
fn stage_received(controller: &mut LearnedController, msg: &ThetaMsg) -> Result<(), (&'static str, String)> {
    let theta = msg.to_theta().map_err(|e| (e.reason(), e.to_string()))?;
    controller.stage_theta(&theta, msg.version()).map_err(|e| {
        let reason = match e {
            crate::learned::StageError::VersionNotIncreasing { .. } => "version_not_increasing",
            crate::learned::StageError::Policy(_) => "policy_refused",
        };
        (reason, e.to_string())
    })
}

/// A `kB` field of `/proc/self/status` (`VmRSS`, `VmHWM`), read into a stack buffer: called
/// once per telemetry window, it must not allocate (it is still a system call, so never in the
/// tick).
fn proc_status_kib(field: &str) -> Option<u64> {
    use std::io::Read;
    let mut buf = [0u8; 4096];
    let mut file = std::fs::File::open("/proc/self/status").ok()?;
    let mut len = 0;
    while len < buf.len() {
        match file.read(&mut buf[len..]) {
            Ok(0) => break,
            Ok(read) => len += read,
            Err(_) => return None,
        }
    }
    let text = std::str::from_utf8(&buf[..len]).ok()?;
    let line = text.lines().find(|l| l.strip_prefix(field).is_some_and(|rest| rest.starts_with(':')))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// getrusage(`who`): `RUSAGE_SELF` (the process) or `RUSAGE_THREAD` (the calling thread).
fn rusage(who: libc::c_int) -> Option<libc::rusage> {
    // SAFETY: getrusage writes into the zeroed struct we own.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    (unsafe { libc::getrusage(who, &mut usage) } == 0).then_some(usage)
}

/// CPU time of the calling thread, ns (CLOCK_THREAD_CPUTIME_ID, exact to now, not to the last
/// scheduler tick as getrusage's): a system call, so off the tick only.
fn thread_cpu_ns() -> Option<u64> {
    shared::messages::clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

fn cpu_seconds() -> Option<f64> {
    let usage = rusage(libc::RUSAGE_SELF)?;
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    Some(secs(usage.ru_utime) + secs(usage.ru_stime))
}

/// Reads the θ messages waiting, in arrival order (two publishers may interleave: the trainer
/// and a push), until none is left or one fails to be received (the rest wait for the next
/// call). Each valid one is staged, so the newest valid one ends up staged (the strict tracker
/// refuses versions that go back, and only a staged θ sets the version the next must be above);
/// each refused one is counted by reason in `rejected` and
/// logged with the version kept. Returns the publish stamp of the last θ staged. Off the tick
/// (validation is an eigenvalue decomposition, staging a factorization).
fn stage_waiting_thetas(
    thetas: &mut Subscriber<ThetaMsg>,
    controller: &mut LearnedController,
    rejected: &mut ReasonCounts,
) -> Option<u64> {
    let mut staged_publish_ns = None;
    loop {
        match thetas.oldest() {
            Ok(Some(msg)) => {
                let version = msg.version();
                match stage_received(controller, &msg) {
                    Ok(()) => {
                        let header = msg.header;
                        drop(msg);
                        thetas.confirm(&header);
                        staged_publish_ns = Some(header.publish_ns);
                        log::debug!("θ version {version} staged");
                    }
                    Err((key, reason)) => {
                        rejected.add(key);
                        log::warn!("θ version {version} rejected: {reason}; keeping version {}", controller.version());
                    }
                }
            }
            Ok(None) => return staged_publish_ns,
            Err(failure) => {
                rejected.add(receive_reason(&failure));
                log::warn!("θ message rejected: {failure}; keeping version {}", controller.version());
                return staged_publish_ns;
            }
        }
    }
}

fn peak_rss_kib() -> Option<u64> {
    proc_status_kib("VmHWM")
}

/// p50, p99, p99.9 and max of a window, for [`TelemetryMsg`].
fn telemetry_quantiles(s: &LatencySummary) -> [u64; 4] {
    [s.p50_ns, s.p99_ns, s.p999_ns, s.max_ns]
}

/// How a sleep towards an announced state ended ([`poll_around`], [`rehearse_before`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ahead {
    /// The state came before the loop was due to wake for it (a plant restarted at another
    /// rate, an announced time that was wrong), or was there already: tick it now.
    Early,
    /// Time-triggered: the state came inside the poll window, after the rehearsal.
    Polled,
    /// Event wake-up: rehearsed; now wait on the event.
    Rehearsed,
    /// Time-triggered: the poll window passed empty; wait on the event.
    Wait,
}

/// Sleeps until [`WAKE_LEAD_NS`] before `deadline_ns`, listening: stale notifications (of
/// states already answered) are collected first, so only a state that comes from now on ends
/// the sleep early. `Some(true)`: a state is waiting (it was there or came early); `Some(false)`:
/// the wake-up time came (the caller looks for the state); `None`: termination (as
/// [`Waiter::wait`]).
fn sleep_towards(waiter: &mut Waiter, states: &Subscriber<StateMsg>, deadline_ns: u64) -> Option<bool> {
    waiter.drain()?;
    // A receive error is the tick's to report: let it see it at once.
    if states.has_samples().unwrap_or(true) {
        return Some(true);
    }
    match waiter.sleep_until(deadline_ns.saturating_sub(WAKE_LEAD_NS))? {
        Wake::Timeout => Some(false),
        Wake::Notified { .. } | Wake::Poll => Some(true),
    }
}

/// Time-triggered wake-up: sleeps until [`WAKE_LEAD_NS`] before `deadline_ns` (ended early by a
/// state that comes sooner), runs `warm`, then polls until a state is there or
/// [`POLL_BUDGET_NS`] after the deadline. `None`: termination (as [`Waiter::wait`]).
fn poll_around(
    waiter: &mut Waiter,
    states: &Subscriber<StateMsg>,
    deadline_ns: u64,
    warm: impl FnOnce(),
) -> Option<Ahead> {
    if sleep_towards(waiter, states, deadline_ns)? {
        return Some(Ahead::Early);
    }
    warm();
    let give_up = deadline_ns.saturating_add(POLL_BUDGET_NS);
    loop {
        // A receive error is the tick's to report: stop polling and let it see it.
        if states.has_samples().unwrap_or(true) {
            return Some(Ahead::Polled);
        }
        if monotonic_ns() >= give_up {
            return Some(Ahead::Wait);
        }
        std::hint::spin_loop();
    }
}

/// Event wake-up with rehearsal: sleeps until [`WAKE_LEAD_NS`] before `deadline_ns` (ended
/// early by a state that comes sooner) and runs `warm` unless the state is already waiting;
/// the caller then waits on the event as usual. `None`: termination (as [`Waiter::wait`]).
fn rehearse_before(
    waiter: &mut Waiter,
    states: &Subscriber<StateMsg>,
    deadline_ns: u64,
    warm: impl FnOnce(),
) -> Option<Ahead> {
    // A receive error is the tick's to report: let it see it at once.
    if sleep_towards(waiter, states, deadline_ns)? || states.has_samples().unwrap_or(true) {
        return Some(Ahead::Early);
    }
    warm();
    Some(Ahead::Rehearsed)
}

/// How far ahead an announced deadline may be, in periods of the plant as the loop has seen it
/// (the spacing of the last two deadlines), for the loop to sleep towards it. A plant announces
/// its next tick, about one period ahead; one much further is not to be trusted (a corrupt or
/// forged state, a plant whose rate changed), so the loop waits for the next state on the event
/// instead and re-learns the period from the states that follow.
pub const RESYNC_PERIODS: u64 = 4;

/// What the loop knows of the plant's clock from the deadlines its states announce.
#[derive(Debug, Clone, Copy, Default)]
struct PlantClock {
    /// The last state's announced deadline (0: none).
    last_deadline_ns: u64,
    /// The spacing of the last two announced deadlines, per sample (`None`: not known yet, or
    /// the last two did not follow each other).
    period_ns: Option<u64>,
}

impl PlantClock {
    /// Takes a state's announced deadline (`steps` samples after the previous state's: `None` for
    /// the first state of a plant session) and returns it if the loop may sleep towards it: the
    /// period is known from the two deadlines before and this one is at most [`RESYNC_PERIODS`]
    /// of it after `now_ns`. Whatever the verdict, the period is then learnt again from this
    /// deadline and the one before, for the next state.
    fn announce(&mut self, deadline_ns: u64, steps: Option<u64>, now_ns: u64) -> Option<u64> {
        let trusted = deadline_ns != 0
            && steps.is_some()
            && self
                .period_ns
                .is_some_and(|period| deadline_ns.saturating_sub(now_ns) <= period.saturating_mul(RESYNC_PERIODS));
        self.period_ns = match steps {
            Some(steps) if steps > 0 && self.last_deadline_ns != 0 && deadline_ns > self.last_deadline_ns => {
                Some((deadline_ns - self.last_deadline_ns) / steps)
            }
            _ => None,
        };
        self.last_deadline_ns = deadline_ns;
        trusted.then_some(deadline_ns)
    }
}

/// Runs the hard loop until SIGINT/SIGTERM (or `max_ticks`, or `idle_exit`).
///
/// # Errors
/// Set-up failures (config, θ file, IPC), each naming what failed; the loop itself never fails.
pub fn run(args: &RunArgs) -> Result<RunReport, String> {
    let config = Config::load(args.config.as_deref()).map_err(|e| e.to_string())?;
    let model = shared::plant::nominal_model(&config.plant).map_err(|e| e.to_string())?;
    let (n, m) = (model.n(), model.m());
    let n_s = shared::features::feature_dim(n);
    let ny = model.c.nrows();
    let spec = ConstraintSpec::for_config(&config, &model);
    let constraints = spec.compile(Some(m), n_s).map_err(|e| format!("learner constraints: {e}"))?;
    let mut settings = SolverSettings::default();
    if let Some(limit) = args.max_iterations {
        settings.max_iterations = limit;
    }
    let mut controller = LearnedController::new(constraints, n, settings)?;
    if let Some(path) = &args.theta {
        let theta = Theta::read_json_file(path).map_err(|e| e.to_string())?;
        controller.stage_theta(&theta, 0).map_err(|e| format!("{}: {e}", path.display()))?;
        controller.swap_if_staged();
    }

    let ns = Namespace::new(&args.namespace).map_err(|e| format!("--namespace {}: {e}", args.namespace))?;
    let (node, start) = create_node(&ns, "controller").map_err(|e| e.to_string())?;
    let mut states =
        Subscriber::<StateMsg>::create(&node, &ns, 2, StateDims { n, ny }, SequenceTracker::allowing_restarts("state"))
            .map_err(|e| e.to_string())?;
    let mut thetas = Subscriber::<ThetaMsg>::create(
        &node,
        &ns,
        4,
        ThetaDims { n_s, m },
        SequenceTracker::strict("theta").accepted_by_reader(),
    )
    .map_err(|e| e.to_string())?;
    let mut actions = Publisher::<ActionMsg>::create(&node, &ns).map_err(|e| e.to_string())?;
    let telemetry = Publisher::<TelemetryMsg>::create(&node, &ns).map_err(|e| e.to_string())?;
    let mut waiter = match args.wake {
        WakeMode::Spin => Waiter::spin(),
        WakeMode::Event | WakeMode::TimeTriggered => {
            Waiter::create(&node, &ns, Topic::State).map_err(|e| e.to_string())?
        }
    };

    let realtime_setup = rt::apply_and_log(&args.rt);
    // θ refusals are counted from here on, the start-up wait included.
    let mut theta_rejected = ReasonCounts::default();
    // A controller started late, or restarted, takes the current θ before its first tick: the
    // trainer re-delivers its history sample to new subscribers at least every 100 ms.
    let theta_wait_until = Instant::now() + args.theta_wait;
    while Instant::now() < theta_wait_until && !shared::ipc::termination_requested() {
        let _ = thetas.refresh_connections();
        if stage_waiting_thetas(&mut thetas, &mut controller, &mut theta_rejected).is_some() {
            controller.swap_if_staged();
            log::info!("θ version {} taken from the running system at start", controller.version());
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    alloc::init_pool();
    let allocation_counting = alloc::counting_is_active();
    let (heap0, pool0) = (alloc::tick_system_allocations(), alloc::tick_pool_allocations());

    // Everything the loop touches is allocated here. The tick records compute time and latency
    // into the telemetry window's recorders, merged into the run's totals at each window's end.
    let mut compute = LatencyRecorder::new();
    let mut latency = LatencyRecorder::new();
    let mut compute_window = LatencyRecorder::new();
    let mut latency_window = LatencyRecorder::new();
    let mut wakeup = LatencyRecorder::new();
    let mut action_notify = LatencyRecorder::new();
    let mut woken = LatencyRecorder::new();
    let mut theta_to_use = LatencyRecorder::new();
    let mut slow_ticks = SlowTicks::new(COMPUTE_TARGET_NS, SLOW_TICKS_KEPT);
    let mut misses = Misses::default();
    let mut status_counts = [0u64; SolveStatus::ALL.len()];
    let mut invalid_states = ReasonCounts::default();
    let mut theta_swaps = 0u64;
    let mut skipped_states = 0u64;
    let mut missed_states = 0u64;
    let mut plant_restarts = 0u64;
    let mut publish_failures = 0u64;
    let mut ticks = 0u64;
    // Heap allocations inside ticks by step: receive, compute, publish.
    let mut alloc_where = [0u64; 3];
    let mut tick_heap_logged = 0u64;
    let mut u = [0.0f64; shared::limits::MAX_INPUTS];
    let mut staged_publish_ns = 0u64;
    let mut last_invalid: Option<shared::ipc::ReceiveFailure> = None;
    let mut rejected_states_seen = 0u64;
    // When the last state was answered (CLOCK_MONOTONIC ns): the tick's own last clock read.
    let mut last_state_ns = monotonic_ns();
    let mut window_start_ns = monotonic_ns();
    let mut window_ticks = 0u64;
    let mut telemetry_published = 0u64;
    let telemetry_period_ns = u64::try_from(args.telemetry_period.as_nanos()).unwrap_or(u64::MAX).max(1);
    // Time-triggered mode and rehearsals: when the next state is due (the last state's
    // deadline_ns).
    let rehearse = args.wake == WakeMode::TimeTriggered || (args.wake == WakeMode::Event && args.rehearse);
    let mut next_state_due: Option<u64> = None;
    let mut plant_clock = PlantClock::default();
    let mut resyncs = 0u64;
    let mut woken_early = 0u64;
    let mut time_triggered_polled = 0u64;
    let mut rehearsals = 0u64;
    // The thread's CPU time before the wait, and whether the last tick's miss awaits the check
    // whether the thread ran that long. Unknown counts as 0: the miss is then ours.
    let mut cpu_before_wait = thread_cpu_ns().unwrap_or(0);
    let mut late_to_classify = false;
    let wait_timeout = Duration::from_millis(50);
    log::info!(
        "controller: namespace {}, n = {n}, m = {m}, n_s = {n_s}, {} wake-up{}, θ version {}",
        ns.as_str(),
        args.wake.describe(),
        if rehearse { " with rehearsal" } else { "" },
        controller.version()
    );

    if let Some(path) = &args.ready_file {
        std::fs::write(path, b"").map_err(|e| format!("--ready-file {}: {e}", path.display()))?;
    }
    let stop_reason = loop {
        let ticks_before = ticks;
        // Time-triggered: sleep to just before the announced state, warm up, poll for it. Event
        // with rehearsal: sleep to just before it, warm up. Every other case, and a poll window
        // that passed empty, waits on the state event.
        let warm = || {
            controller.rehearse();
            rehearsals += 1;
        };
        let ahead = match next_state_due.take() {
            Some(due) if args.wake == WakeMode::TimeTriggered => poll_around(&mut waiter, &states, due, warm),
            Some(due) => rehearse_before(&mut waiter, &states, due, warm),
            None => Some(Ahead::Wait),
        };
        // Whether the tick's code and data were just rehearsed.
        let warmed = matches!(ahead, Some(Ahead::Polled | Ahead::Rehearsed));
        let wake = match ahead {
            Some(Ahead::Polled) => {
                time_triggered_polled += 1;
                Some(Wake::Poll)
            }
            Some(Ahead::Early) => {
                woken_early += 1;
                Some(Wake::Poll)
            }
            Some(Ahead::Rehearsed | Ahead::Wait) => waiter.wait(wait_timeout),
            None => None,
        };
        let Some(wake) = wake else {
            break match waiter.stop_reason() {
                Some(r) => format!("{r:?}"),
                None => "stopped".to_string(),
            };
        };
        let woken_ns = monotonic_ns();
        // ── tick ──
        if !matches!(wake, Wake::Timeout) {
            // Start the solve's cache misses now; they complete while the state is received.
            // (After a rehearsal just before the state all of it is warm already.)
            if !warmed {
                controller.prefetch();
            }
            // Connection set-up (a plant or trainer that just started) maps segments and
            // allocates: do it here, before the tick, so the tick's receive and send find it done.
            if states.refresh_connections().is_err() || actions.refresh_connections().is_err() {
                invalid_states.add("connection_failed");
            }
            let tick = TickGuard::enter();
            let heap_before = alloc::tick_system_allocations();
            let received = states.latest();
            alloc_where[0] += alloc::tick_system_allocations() - heap_before;
            match received {
                Ok(Some(state)) => {
                    if let Some(_version) = controller.swap_if_staged() {
                        theta_swaps += 1;
                        theta_to_use.record(monotonic_ns().saturating_sub(staged_publish_ns));
                    }
                    let heap_before = alloc::tick_system_allocations();
                    let t0 = monotonic_ns();
                    let report = controller.compute(state.x(), state.x_r(), &mut u[..m]);
                    let t1 = monotonic_ns();
                    alloc_where[1] += alloc::tick_system_allocations() - heap_before;
                    let compute_ns = t1 - t0;
                    let k = state.k();
                    let (state_publish_ns, receive_ns, deadline_ns) =
                        (state.header.publish_ns, state.receive_ns(), state.deadline_ns);
                    skipped_states += state.skipped() as u64;
                    // Samples since the previous state of this plant session (None: a new one).
                    let steps = match state.continuity() {
                        shared::messages::Continuity::Gap { missed } => {
                            missed_states = missed_states.saturating_add(missed);
                            Some(missed.saturating_add(1))
                        }
                        // A restarted plant counts k from 0 again: answer it in a new session
                        // of our own, or its tracker would take the echoed k as going backwards
                        // (after our answers to the old run, or their history sample).
                        shared::messages::Continuity::NewSession => {
                            actions.restart_session();
                            plant_restarts += 1;
                            None
                        }
                        shared::messages::Continuity::First => None,
                        shared::messages::Continuity::Next => Some(1),
                    };
                    drop(state);
                    let version = controller.version();
                    let code = status_code(report.status);
                    let heap_before = alloc::tick_system_allocations();
                    let sent = actions.send(k, |msg| {
                        msg.state_publish_ns = state_publish_ns;
                        msg.state_receive_ns = receive_ns;
                        msg.compute_ns = compute_ns;
                        msg.theta_version = version;
                        msg.status = code;
                        msg.set_u(&u[..m])
                    });
                    // u is in the plant's queue: the reaction ends here. Waking the action's
                    // listeners (the trainer; the plant only in lockstep) follows, timed apart.
                    let t2 = monotonic_ns();
                    let notified = if sent.is_ok() { actions.notify() } else { Ok(0) };
                    action_notify.record(monotonic_ns().saturating_sub(t2));
                    alloc_where[2] += alloc::tick_system_allocations() - heap_before;
                    if sent.is_err() || notified.is_err() {
                        publish_failures += 1;
                    }
                    ticks += 1;
                    window_ticks += 1;
                    status_counts[code as usize] += 1;
                    compute_window.record(compute_ns);
                    slow_ticks.record(SlowTick {
                        k,
                        start_ns: t0,
                        compute_ns,
                        iterations: report.iterations,
                        rehearsed: warmed,
                    });
                    latency_window.record(t2.saturating_sub(state_publish_ns));
                    wakeup.record(receive_ns.saturating_sub(state_publish_ns));
                    woken.record(woken_ns.saturating_sub(state_publish_ns));
                    if deadline_ns != 0 && t2 > deadline_ns {
                        misses.total += 1;
                        match classify_miss(state_publish_ns, receive_ns, t2, deadline_ns) {
                            MissCause::PlantLate => misses.plant_late += 1,
                            MissCause::PlantLeftTooLittle => {
                                misses.plant_late += 1;
                                misses.plant_left_too_little += 1;
                            }
                            MissCause::SchedulerLate => misses.scheduler_late += 1,
                            // Ours, unless the thread did not run that long (checked off the tick).
                            MissCause::OwnTimeOverran => late_to_classify = true,
                        }
                    }
                    last_state_ns = t2;
                    // Sleep towards the next state only if its announced time fits the plant's
                    // clock as seen so far; otherwise wait for it on the event (re-synchronise).
                    let due = plant_clock.announce(deadline_ns, steps, t2);
                    if rehearse && deadline_ns != 0 {
                        if due.is_some() {
                            next_state_due = due;
                        } else {
                            resyncs += 1;
                        }
                    }
                }
                Ok(None) => {}
                Err(failure) => {
                    invalid_states.add(receive_reason(&failure));
                    last_invalid = Some(failure);
                }
            }
            drop(tick);
        } else {
            // Idle (no state for a wait slice): connect late subscribers and deliver our last
            // action to them. A restarted trainer reads the θ version in use from it (the dead
            // trainer's θ history is gone), also in lockstep while the plant waits for it.
            let _ = actions.refresh_connections();
        }
        // ── off the tick ──
        let tick_heap_total: u64 = alloc_where.iter().sum();
        if tick_heap_total > tick_heap_logged {
            // Should never happen (the target is 0); name the step and the tick so it can be
            // traced to what changed then (a port connecting mid-tick, a library's log line).
            log::warn!(
                "tick {ticks}: {} allocation(s) reached the system allocator (receive/compute/publish so far: {alloc_where:?})",
                tick_heap_total - tick_heap_logged
            );
            tick_heap_logged = tick_heap_total;
        }
        if late_to_classify {
            late_to_classify = false;
            let spent = thread_cpu_ns().map_or(u64::MAX, |now| now.saturating_sub(cpu_before_wait));
            if overrun_is_ours(spent) {
                misses.controller_late += 1;
            } else {
                misses.scheduler_late += 1;
                misses.preempted += 1;
            }
        }
        if let Some(publish_ns) = stage_waiting_thetas(&mut thetas, &mut controller, &mut theta_rejected) {
            staged_publish_ns = publish_ns;
        }
        if let Some(failure) = last_invalid.take() {
            // A flood of bad states must not become a log line per tick: the first ten, then
            // every 1000th (all are counted in the report's invalid_states).
            rejected_states_seen += 1;
            if rejected_states_seen <= 10 || rejected_states_seen.is_multiple_of(1000) {
                log::warn!("state rejected ({rejected_states_seen} so far): {failure}");
            }
        }
        let now_ns = monotonic_ns();
        if now_ns.saturating_sub(window_start_ns) >= telemetry_period_ns {
            let (compute_s, latency_s) = (compute_window.summary(), latency_window.summary());
            let sent = telemetry.publish(telemetry_published + 1, |msg| {
                msg.window_ns = now_ns - window_start_ns;
                msg.window_ticks = window_ticks;
                msg.ticks = ticks;
                msg.invalid_states = invalid_states.total();
                msg.missed_states = missed_states;
                msg.theta_swaps = theta_swaps;
                msg.theta_rejected = theta_rejected.total();
                msg.theta_version = controller.version();
                msg.deadline_misses = misses.total;
                msg.rss_kib = proc_status_kib("VmRSS").unwrap_or(0);
                msg.compute_ns = telemetry_quantiles(&compute_s);
                msg.reaction_ns = telemetry_quantiles(&latency_s);
                Ok(())
            });
            match sent {
                Ok(_) => telemetry_published += 1,
                Err(e) => log::warn!("telemetry not published: {e}"),
            }
            log::info!(
                "ticks {ticks}, θ v{}, last {:.1} s: compute p50 {} ns p99.9 {} ns, latency p50 {} ns, misses {}",
                controller.version(),
                (now_ns - window_start_ns) as f64 / 1e9,
                compute_s.p50_ns,
                compute_s.p999_ns,
                latency_s.p50_ns,
                misses.total
            );
            compute.merge(&compute_window);
            latency.merge(&latency_window);
            compute_window.reset();
            latency_window.reset();
            window_start_ns = now_ns;
            window_ticks = 0;
            // Telemetry subscribers that came since: connect them off the tick.
            let _ = telemetry.refresh_connections();
        }
        // The baseline for the next tick's miss check: one clock_gettime per tick, off the
        // tick. Only CPU time this thread uses from here on can make its next miss its own.
        if ticks != ticks_before {
            cpu_before_wait = thread_cpu_ns().unwrap_or(0);
        }
        if args.max_ticks.is_some_and(|max| ticks >= max) {
            break "max_ticks reached".to_string();
        }
        if args.idle_exit.is_some_and(|idle| u128::from(now_ns.saturating_sub(last_state_ns)) >= idle.as_nanos()) {
            break format!("no state for {} ms", args.idle_exit.map_or(0, |d| d.as_millis()));
        }
    };

    compute.merge(&compute_window);
    latency.merge(&latency_window);
    let statuses = SolveStatus::ALL.map(SolveStatus::as_str);
    let report = RunReport {
        ticks,
        compute_ns: compute.summary(),
        latency_ns: latency.summary(),
        wakeup_ns: wakeup.summary(),
        woken_ns: woken.summary(),
        action_notify_ns: action_notify.summary(),
        theta_to_use_ns: theta_to_use.summary(),
        slow_ticks,
        theta_swaps,
        theta_rejected: theta_rejected.total(),
        theta_rejected_reasons: theta_rejected.to_map(),
        theta_version: controller.version(),
        deadline_misses: misses,
        status_counts: statuses.iter().zip(status_counts).map(|(k, v)| (k.to_string(), v.into())).collect(),
        invalid_states: invalid_states.to_map(),
        skipped_states,
        missed_states,
        plant_restarts,
        publish_failures,
        tick_heap_allocations: alloc::tick_system_allocations() - heap0,
        tick_heap_allocations_by_step: alloc_where,
        tick_pool_allocations: alloc::tick_pool_allocations() - pool0,
        allocation_counting,
        realtime_setup,
        dead_nodes_cleaned: start.dead_nodes_cleaned,
        stop_reason,
        peak_rss_kib: peak_rss_kib(),
        wake_mode: args.wake.describe(),
        time_triggered_polled,
        rehearse,
        rehearsals,
        resyncs,
        woken_early,
        telemetry_published,
        cpu_s: cpu_seconds(),
    };
    drop(telemetry);
    drop(actions);
    drop(states);
    drop(thetas);
    drop(waiter);
    drop(node);
    if let Some(path) = &args.report {
        write_report(path, &report)?;
    }
    Ok(report)
}

/// Writes the report as pretty JSON through [`shared::fsutil::write_output`], so that a failed
/// write (a full disk) leaves the previous report whole instead of truncated.
fn write_report(path: &std::path::Path, report: &impl Serialize) -> Result<(), String> {
    let json = serde_json::to_string_pretty(report).map_err(|e| format!("{}: {e}", path.display()))?;
    shared::fsutil::write_output(path, |w| writeln!(w, "{json}")).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEADLINE: u64 = 10_000_000;

    #[test]
    fn every_solver_outcome_has_its_own_status_code_and_report_key() {
        // The tick counts outcomes in an array indexed by the code: every code must fit it.
        for (index, status) in SolveStatus::ALL.into_iter().enumerate() {
            assert_eq!(status_code(status) as usize, index, "{status:?}");
        }
        assert_eq!(status_code(SolveStatus::Inaccurate), 5);
    }

    #[test]
    fn a_state_published_after_its_deadline_is_the_plants_miss() {
        assert_eq!(classify_miss(DEADLINE, DEADLINE + 20_000, DEADLINE + 22_000, DEADLINE), MissCause::PlantLate);
        assert_eq!(classify_miss(DEADLINE + 5, DEADLINE + 10, DEADLINE + 900_000, DEADLINE), MissCause::PlantLate);
    }

    #[test]
    fn a_late_wake_up_is_the_schedulers_miss_when_the_own_time_would_have_fitted() {
        // Published 500 µs before the deadline, woken 520 µs later, 3 µs of own time.
        let publish = DEADLINE - 500_000;
        assert_eq!(classify_miss(publish, publish + 520_000, publish + 523_000, DEADLINE), MissCause::SchedulerLate);
    }

    #[test]
    fn a_state_that_leaves_less_than_the_normal_own_time_is_the_plants_miss() {
        // Published 2 µs before the deadline, woken at once, 4 µs of own time.
        let publish = DEADLINE - 2_000;
        assert_eq!(classify_miss(publish, publish + 100, publish + 4_100, DEADLINE), MissCause::PlantLeftTooLittle);
        // The whole budget is still the plant's; one ns more is not.
        let receive = publish;
        assert_eq!(
            classify_miss(publish, receive, receive + OWN_TIME_BUDGET_NS, DEADLINE),
            MissCause::PlantLeftTooLittle
        );
        assert_eq!(
            classify_miss(publish, receive, receive + OWN_TIME_BUDGET_NS + 1, DEADLINE),
            MissCause::OwnTimeOverran
        );
    }

    #[test]
    fn an_overrun_is_ours_only_if_the_thread_ran_longer_than_the_budget() {
        assert!(overrun_is_ours(OWN_TIME_BUDGET_NS + 1));
        assert!(overrun_is_ours(u64::MAX), "an unknown CPU time counts as ours");
        // 150 µs from receive to publish but 8 µs of CPU: the thread was made to wait.
        assert!(!overrun_is_ours(8_000));
        assert!(!overrun_is_ours(OWN_TIME_BUDGET_NS));
    }

    #[test]
    fn the_threads_cpu_time_grows_with_its_work_and_not_with_its_sleep() {
        let start = thread_cpu_ns().expect("CLOCK_THREAD_CPUTIME_ID");
        let wall = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(20));
        let slept = thread_cpu_ns().unwrap() - start;
        assert!(u128::from(slept) < wall.elapsed().as_nanos() / 2, "asleep 20 ms, {slept} ns of CPU");
        // Work until 2 ms of CPU are used; they cannot take less wall time than that (less 5 %:
        // the CPU time comes from the scheduler's clock, the wall time from CLOCK_MONOTONIC).
        let (start, wall) = (thread_cpu_ns().unwrap(), std::time::Instant::now());
        let mut x = 1u64;
        while thread_cpu_ns().unwrap() - start < 2_000_000 {
            x = std::hint::black_box(x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1));
        }
        assert!(wall.elapsed().as_nanos() >= 1_900_000, "{:?}", wall.elapsed());
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn a_steady_plants_deadlines_are_slept_towards_from_its_third_state_on() {
        let mut clock = PlantClock::default();
        let t = 1_000 * MS;
        // The first state of a session: no period known yet; the second gives it.
        assert_eq!(clock.announce(t + 2 * MS, None, t), None);
        assert_eq!(clock.announce(t + 4 * MS, Some(1), t + 2 * MS), None);
        assert_eq!(clock.period_ns, Some(2 * MS));
        assert_eq!(clock.announce(t + 6 * MS, Some(1), t + 4 * MS), Some(t + 6 * MS));
        assert_eq!(clock.announce(t + 8 * MS, Some(1), t + 6 * MS), Some(t + 8 * MS));
        // Two states lost in between: the spacing per sample is still the period.
        assert_eq!(clock.announce(t + 14 * MS, Some(3), t + 12 * MS), Some(t + 14 * MS));
        assert_eq!(clock.period_ns, Some(2 * MS));
        // A deadline already past (a late plant tick) is not far ahead: no sleep is needed.
        assert_eq!(clock.announce(t + 16 * MS, Some(1), t + 17 * MS), Some(t + 16 * MS));
    }

    #[test]
    fn a_deadline_far_beyond_the_period_is_not_slept_towards_and_the_period_is_learnt_again() {
        let mut clock = PlantClock::default();
        let t = 1_000 * MS;
        clock.announce(t + 2 * MS, None, t);
        clock.announce(t + 4 * MS, Some(1), t + 2 * MS);
        assert_eq!(clock.announce(t + 6 * MS, Some(1), t + 4 * MS), Some(t + 6 * MS));
        let hour = 3_600_000 * MS;
        assert_eq!(clock.announce(t + hour, Some(1), t + 6 * MS), None, "an hour ahead");
        // The plant's next state is back on its grid, near enough to sleep towards; it breaks
        // the spacing, so the one after goes by the event, and from then on the period is known.
        assert_eq!(clock.announce(t + 10 * MS, Some(1), t + 8 * MS), Some(t + 10 * MS));
        assert_eq!(clock.announce(t + 12 * MS, Some(1), t + 10 * MS), None);
        assert_eq!(clock.announce(t + 14 * MS, Some(1), t + 12 * MS), Some(t + 14 * MS));
        // Exactly at the bound is trusted, a nanosecond beyond is not.
        let (bound, now) = (RESYNC_PERIODS * 2 * MS, t + 14 * MS);
        let mut beyond = clock;
        assert_eq!(beyond.announce(now + bound + 1, Some(1), now), None);
        assert_eq!(clock.announce(now + bound, Some(1), now), Some(now + bound));
    }

    #[test]
    fn a_plant_restarted_at_another_rate_is_resynchronised_on_its_first_state() {
        let mut clock = PlantClock::default();
        let t = 1_000 * MS;
        // 0.2 Hz: five seconds between deadlines, trusted.
        clock.announce(t + 5_000 * MS, None, t);
        clock.announce(t + 10_000 * MS, Some(1), t + 5_000 * MS);
        assert_eq!(clock.announce(t + 15_000 * MS, Some(1), t + 10_000 * MS), Some(t + 15_000 * MS));
        // A new session at 1 kHz: its first deadline is not taken on the old period's word; its
        // own period is learnt from its first two.
        assert_eq!(clock.announce(t + 11_001 * MS, None, t + 11_000 * MS), None);
        assert_eq!(clock.announce(t + 11_002 * MS, Some(1), t + 11_001 * MS), None);
        assert_eq!(clock.period_ns, Some(MS));
        assert_eq!(clock.announce(t + 11_003 * MS, Some(1), t + 11_002 * MS), Some(t + 11_003 * MS));
        assert_eq!(clock.announce(t + 11_009 * MS, Some(1), t + 11_003 * MS), None, "6 periods ahead");
    }

    #[test]
    fn an_own_time_above_the_budget_and_above_what_was_left_is_the_controllers_to_answer_for() {
        // Published 100 µs before the deadline, woken at once, 150 µs of own time.
        let publish = DEADLINE - 100_000;
        assert_eq!(classify_miss(publish, publish + 1_000, publish + 151_000, DEADLINE), MissCause::OwnTimeOverran);
    }
}
