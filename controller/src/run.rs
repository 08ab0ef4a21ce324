//! `controller run`: the hard loop of a running system.
//!
//! ```text
//! loop {
//!     wait for the state event (or poll, with --spin)      ← the only blocking point
//!     ── tick ──────────────────────────────────────────────────────────────────────
//!     newest state, validated, read in place (zero-copy)
//!     swap in a staged θ (an index flip)
//!     s = [x; x − x_r; x_r], u = h_θ(s)                       (LearnedController::compute)
//!     publish u (loaned, written in place, sent)
//!     record compute, latency, wake-up into preallocated histograms
//!     ── off the tick ──────────────────────────────────────────────────────────────
//!     new θ? validate + factorize into the standby policy
//!     once a second: log a summary line
//! }
//! ```
//!
//! Nothing in the tick allocates, locks, formats or makes a syscall other than the IPC and the
//! CLOCK_MONOTONIC reads (vDSO). Allocations inside the tick are counted by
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
use crate::rt::{self, RtOptions, RtStep};
use serde::Serialize;
use shared::config::Config;
use shared::constraints::{ConstraintSpec, LearnerConstraints};
use shared::ipc::{create_node, Namespace, Publisher, Subscriber, Topic, Waiter, Wake};
use shared::messages::{monotonic_ns, ActionMsg, SequenceTracker, StateDims, StateMsg, ThetaDims, ThetaMsg};
use shared::qp::SolveStatus;
use shared::stats::{LatencyRecorder, LatencySummary};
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
    /// Busy-poll instead of waiting for the state event.
    pub spin: bool,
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

/// Status codes written into [`ActionMsg::status`].
pub fn status_code(status: SolveStatus) -> u32 {
    match status {
        SolveStatus::Optimal => 0,
        SolveStatus::IterationLimit => 1,
        SolveStatus::Infeasible => 2,
        SolveStatus::InvalidInput => 3,
        SolveStatus::NotReady => 4,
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

/// Deadline misses, split by cause.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Misses {
    /// All actions published after their deadline.
    pub total: u64,
    /// Our own time (receive → publish) exceeded the time the deadline left after the state's
    /// publication: the controller's fault.
    pub controller_late: u64,
    /// Our own time fitted, but the wake-up came too late: the scheduler's fault.
    pub scheduler_late: u64,
    /// The state was published after its action's deadline (the plant's tick was late).
    pub plant_late: u64,
}

/// The JSON report of `controller run`.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// Ticks (actions published).
    pub ticks: u64,
    /// Forming s and solving, per tick.
    pub compute_ns: LatencySummary,
    /// State publish (plant) → action publish (controller).
    pub latency_ns: LatencySummary,
    /// State publish → the controller has it (wake-up lateness plus transport).
    pub wakeup_ns: LatencySummary,
    /// θ publish (trainer) → the first tick that uses it.
    pub theta_to_use_ns: LatencySummary,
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

fn peak_rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()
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
    let constraints =
        LearnerConstraints::compile(&spec, Some(m), n_s).map_err(|e| format!("learner constraints: {e}"))?;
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
    let mut thetas =
        Subscriber::<ThetaMsg>::create(&node, &ns, 4, ThetaDims { n_s, m }, SequenceTracker::strict("theta"))
            .map_err(|e| e.to_string())?;
    let mut actions = Publisher::<ActionMsg>::create(&node, &ns).map_err(|e| e.to_string())?;
    let mut waiter =
        if args.spin { Waiter::spin() } else { Waiter::create(&node, &ns, Topic::State).map_err(|e| e.to_string())? };

    let realtime_setup = rt::apply(&args.rt);
    for step in &realtime_setup {
        match &step.reason {
            None => log::info!("real-time set-up: {}: granted", step.step),
            Some(r) => log::warn!("real-time set-up: {}: refused ({r})", step.step),
        }
    }
    // θ refusals are counted from here on, the start-up wait included.
    let mut theta_rejected = ReasonCounts::default();
    // A controller started late, or restarted, takes the current θ before its first tick: the
    // trainer re-delivers its history sample to new subscribers at least every 100 ms.
    let theta_wait_until = Instant::now() + args.theta_wait;
    while Instant::now() < theta_wait_until && !shared::ipc::termination_requested() {
        let _ = thetas.refresh_connections();
        match thetas.oldest() {
            Ok(Some(msg)) => {
                let version = msg.version();
                match stage_received(&mut controller, &msg) {
                    Ok(()) => {
                        controller.swap_if_staged();
                        log::info!("θ version {version} taken from the running system at start");
                        break;
                    }
                    Err((key, reason)) => {
                        theta_rejected.add(key);
                        log::warn!("θ version {version} rejected at start: {reason}");
                    }
                }
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(5)),
            Err(failure) => {
                theta_rejected.add(receive_reason(&failure));
                log::warn!("θ message rejected at start: {failure}");
            }
        }
    }
    alloc::init_pool();
    let allocation_counting = alloc::counting_is_active();
    let (heap0, pool0) = (alloc::tick_system_allocations(), alloc::tick_pool_allocations());

    // Everything the loop touches is allocated here.
    let mut compute = LatencyRecorder::new();
    let mut latency = LatencyRecorder::new();
    let mut wakeup = LatencyRecorder::new();
    let mut theta_to_use = LatencyRecorder::new();
    let mut misses = Misses::default();
    let mut status_counts = [0u64; 5];
    let mut invalid_states = ReasonCounts::default();
    let mut theta_swaps = 0u64;
    let mut skipped_states = 0u64;
    let mut missed_states = 0u64;
    let mut plant_restarts = 0u64;
    let mut publish_failures = 0u64;
    let mut ticks = 0u64;
    // Heap allocations inside ticks by step: receive, compute, publish.
    let mut alloc_where = [0u64; 3];
    let mut u = [0.0f64; shared::limits::MAX_INPUTS];
    let mut staged_publish_ns = 0u64;
    let mut last_invalid: Option<shared::ipc::ReceiveFailure> = None;
    let mut rejected_states_seen = 0u64;
    // When the last state was answered (CLOCK_MONOTONIC ns): the tick's own last clock read.
    let mut last_state_ns = monotonic_ns();
    let mut last_log = Instant::now();
    let wait_timeout = Duration::from_millis(50);
    log::info!(
        "controller: namespace {}, n = {n}, m = {m}, n_s = {n_s}, {} wake-up, θ version {}",
        ns.as_str(),
        if args.spin { "busy-poll" } else { "event" },
        controller.version()
    );

    if let Some(path) = &args.ready_file {
        std::fs::write(path, b"").map_err(|e| format!("--ready-file {}: {e}", path.display()))?;
    }
    let stop_reason = loop {
        let Some(wake) = waiter.wait(wait_timeout) else {
            break match waiter.stop_reason() {
                Some(r) => format!("{r:?}"),
                None => "stopped".to_string(),
            };
        };
        // ── tick ──
        if !matches!(wake, Wake::Timeout) {
            // Start the solve's cache misses now; they complete while the state is received.
            controller.prefetch();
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
                    match state.continuity() {
                        shared::messages::Continuity::Gap { missed } => missed_states += missed,
                        // A restarted plant counts k from 0 again: answer it in a new session
                        // of our own, or its tracker would take the echoed k as going backwards
                        // (after our answers to the old run, or their history sample).
                        shared::messages::Continuity::NewSession => {
                            actions.restart_session();
                            plant_restarts += 1;
                        }
                        shared::messages::Continuity::First | shared::messages::Continuity::Next => {}
                    }
                    drop(state);
                    let version = controller.version();
                    let code = status_code(report.status);
                    let heap_before = alloc::tick_system_allocations();
                    let sent = actions.publish(k, |msg| {
                        msg.state_publish_ns = state_publish_ns;
                        msg.state_receive_ns = receive_ns;
                        msg.compute_ns = compute_ns;
                        msg.theta_version = version;
                        msg.status = code;
                        msg.set_u(&u[..m])
                    });
                    let t2 = monotonic_ns();
                    alloc_where[2] += alloc::tick_system_allocations() - heap_before;
                    if sent.is_err() {
                        publish_failures += 1;
                    }
                    ticks += 1;
                    status_counts[code as usize] += 1;
                    compute.record(compute_ns);
                    latency.record(t2.saturating_sub(state_publish_ns));
                    wakeup.record(receive_ns.saturating_sub(state_publish_ns));
                    if deadline_ns != 0 && t2 > deadline_ns {
                        misses.total += 1;
                        if state_publish_ns >= deadline_ns {
                            // The state itself came after its action's deadline.
                            misses.plant_late += 1;
                        } else if state_publish_ns + (t2 - receive_ns) > deadline_ns {
                            // Even a wake-up at the state's publication would have been late.
                            misses.controller_late += 1;
                        } else {
                            misses.scheduler_late += 1;
                        }
                    }
                    last_state_ns = t2;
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
        // Every θ in arrival order (two publishers may interleave: the trainer and a push); only
        // the newest valid one ends up staged, the strict tracker refuses versions that go back.
        loop {
            match thetas.oldest() {
                Ok(Some(msg)) => {
                    let version = msg.version();
                    let publish_ns = msg.header.publish_ns;
                    match stage_received(&mut controller, &msg) {
                        Ok(()) => {
                            staged_publish_ns = publish_ns;
                            log::debug!("θ version {version} staged");
                        }
                        Err((key, reason)) => {
                            theta_rejected.add(key);
                            log::warn!(
                                "θ version {version} rejected: {reason}; keeping version {}",
                                controller.version()
                            );
                        }
                    }
                }
                Ok(None) => break,
                Err(failure) => {
                    theta_rejected.add(receive_reason(&failure));
                    log::warn!("θ message rejected: {failure}; keeping version {}", controller.version());
                    break;
                }
            }
        }
        if let Some(failure) = last_invalid.take() {
            // A flood of bad states must not become a log line per tick: the first ten, then
            // every 1000th (all are counted in the report's invalid_states).
            rejected_states_seen += 1;
            if rejected_states_seen <= 10 || rejected_states_seen.is_multiple_of(1000) {
                log::warn!("state rejected ({rejected_states_seen} so far): {failure}");
            }
        }
        if last_log.elapsed() >= Duration::from_secs(1) {
            last_log = Instant::now();
            log::info!(
                "ticks {ticks}, θ v{}, compute p50 {} ns p99.9 {} ns, latency p50 {} ns, misses {}",
                controller.version(),
                compute.quantile(0.5).unwrap_or(0),
                compute.quantile(0.999).unwrap_or(0),
                latency.quantile(0.5).unwrap_or(0),
                misses.total
            );
        }
        if args.max_ticks.is_some_and(|max| ticks >= max) {
            break "max_ticks reached".to_string();
        }
        if args
            .idle_exit
            .is_some_and(|idle| u128::from(monotonic_ns().saturating_sub(last_state_ns)) >= idle.as_nanos())
        {
            break format!("no state for {} ms", args.idle_exit.map_or(0, |d| d.as_millis()));
        }
    };

    let statuses = ["optimal", "iteration_limit", "infeasible", "invalid_input", "not_ready"];
    let report = RunReport {
        ticks,
        compute_ns: compute.summary(),
        latency_ns: latency.summary(),
        wakeup_ns: wakeup.summary(),
        theta_to_use_ns: theta_to_use.summary(),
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
    };
    drop(actions);
    drop(states);
    drop(thetas);
    drop(waiter);
    drop(node);
    if let Some(path) = &args.report {
        let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
        std::fs::write(path, json + "\n").map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(report)
}
