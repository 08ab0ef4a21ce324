//! `controller run`: the hard loop of a running system.
//!
//! ```text
//! loop {
//!     wait for the state event (or poll: --spin; or sleep to the announced deadline and
//!     poll from there: --time-triggered)                    ← the only blocking point
//!     ── tick ──────────────────────────────────────────────────────────────────────
//!     newest state, validated, read in place (zero-copy)
//!     swap in a staged θ (an index flip)
//!     s = [x; x − x_r; x_r], u = h_θ(s)                       (Tick::process)
//!     publish u (loaned, written in place, sent; then the action's listeners woken)
//!     record compute, latency, wake-up into preallocated histograms
//!     ── off the tick ──────────────────────────────────────────────────────────────
//!     new θ? validate + factorize into the standby policy
//!     end of a telemetry window (1 s): publish TelemetryMsg, log a summary line
//! }
//! ```
//!
//! # Wake-up modes
//! - **event, rehearsed** (the default; `--event`): sleeps on the state topic's listener, and
//!   the plant's notify wakes it; but the loop also sleeps until [`WAKE_LEAD_NS`] before the
//!   announced state, rehearses the tick's solve as the time-triggered mode does (below), and
//!   goes back to sleep on the event. The reaction is the event's; the rehearsal only warms the
//!   caches, so a process that shares the CPU between ticks (the trainer's refits) costs the
//!   tick less. If the state is already there when the timer fires, the rehearsal is skipped.
//!   Price: a second wake-up per tick.
//! - **event alone** (`--no-rehearse`): one wake-up per state, by its event. Cheapest in CPU,
//!   but the loop's caches go cold while it sleeps. Either way, waking a sleeping thread on
//!   another CPU costs the *plant's* tick 4–6 µs on a VM (BENCHMARKS.md).
//! - **time-triggered** (`--time-triggered`): every realtime state announces when the next one
//!   comes (`StateMsg::deadline_ns`, the plant's next tick). The loop sleeps until
//!   [`WAKE_LEAD_NS`] before it, rehearses the tick's solve on the last state and an
//!   active-set change (`learner::Policy::rehearse`; results discarded, warm start put back:
//!   the tick's code and data are then warm even when another process shared the CPU in
//!   between), and polls the subscriber until
//!   [`POLL_BUDGET_NS`] after it; the listener stays attached as the fallback for a late or
//!   missing state (and in lockstep, whose states carry no deadline). The plant's notify then
//!   finds the listener still holding its last wake-up and costs no system call. Price: the
//!   poll window, about 5–10 % of a core at 1 kHz.
//!
//! In the two modes that sleep towards an announced state, the sleep listens on the state event, so
//! a state that comes sooner (a plant restarted at another rate, a deadline that was wrong)
//! ends it and is answered at once; it only stops listening when it wakes, just before the
//! state is due, so an on-time state's notify still wakes nobody. And an announced deadline is
//! slept towards only if it fits the plant's clock as the loop has seen it: at most
//! [`RESYNC_PERIODS`] times the spacing of the last two deadlines ahead. Otherwise (the first two
//! states of a plant session, one far ahead) the loop re-synchronises: it waits for the next
//! state on the event and learns the period again from the deadlines that follow.
//! - **spin** (`--spin`): polls all the time; lowest latency, one core at 100 %.
//!
//! The loop reads as its steps: [`Loop::wait`] (the wake-up modes, [`wake`]) →
//! [`Loop::tick`]: receive → process ([`crate::tick::Tick`]) → send → [`Loop::record`] → off the
//! tick, [`Loop::between_ticks`]: miss classification ([`misses`]), θ staging ([`theta`]),
//! telemetry ([`telemetry`]), /proc reading ([`procfs`]). The report is [`report::RunReport`].
//!
//! Nothing in the tick allocates, locks, formats or makes a syscall other than the IPC and the
//! CLOCK_MONOTONIC reads (vDSO). After each tick, off it, one clock_gettime reads the thread's
//! CPU time: a deadline miss is the controller's only if the thread also ran longer than
//! [`OWN_TIME_BUDGET_NS`] between two such reads (preempted by another thread, or its vCPU by
//! the hypervisor, it did not run). Allocations inside the tick are counted by
//! [`crate::alloc::TickAllocator`]; iceoryx2's one small block per publish comes from its pool,
//! and so does whatever else the loop's thread allocates once it runs ([`alloc::LoopGuard`]:
//! iceoryx2's connections to new peers, log lines), so it never calls malloc after start-up.
//!
//! # Bad input
//! - **A state that fails validation** (NaN or infinity, |value| above
//!   [`ipc::messages::MAX_STATE_MAGNITUDE`], wrong dimensions, a bad header, a sequence number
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

mod misses;
mod procfs;
pub mod report;
mod telemetry;
mod theta;
mod wake;

pub use crate::tick::status_code;
pub use misses::{classify_miss, overrun_is_ours, MissCause, Misses, OWN_TIME_BUDGET_NS};
pub use report::RunReport;
pub use wake::{WakeMode, POLL_BUDGET_NS, RESYNC_PERIODS, WAKE_LEAD_NS};

use crate::alloc::{self, LoopGuard, TickGuard};
use crate::learned::LearnedController;
use crate::slow_ticks::{SlowTick, SlowTicks};
use crate::tick::{Processed, Tick};
use ipc::refusal::{Refusal, RefusalCounts};
use ipc::{create_node, IpcNode, Namespace, Publisher, Subscriber, Topic, Waiter, Wake};
use ipc::{
    messages::monotonic_ns, messages::ActionMsg, messages::Continuity, messages::SequenceTracker, messages::StateDims,
    messages::StateMsg, messages::TelemetryMsg, messages::ThetaDims, messages::ThetaMsg,
};
use learner::qp::SolveStatus;
use learner::{SolverSettings, Theta};
use model::Scenario;
use procfs::thread_cpu_ns;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use support::stats::LatencyRecorder;
use support::{rt, rt::RtOptions};
use telemetry::TelemetryWindow;
use theta::stage_waiting_thetas;
use wake::{Wakeup, Woken};

/// Options of `controller run`.
#[derive(Debug, Clone)]
pub struct RunArgs {
    /// The system's namespace.
    pub namespace: Namespace,
    /// The configuration file it was loaded from (the embedded default otherwise).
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

/// The target for the compute time per tick (p99.9): ticks above it are kept in the report's
/// `slow_ticks`.
pub const COMPUTE_TARGET_NS: u64 = 2_000;

/// How many slow ticks the report keeps (the rest are counted): 40 bytes each. At 1 kHz a run
/// at p99.9 = the target has 3 600 in an hour.
pub const SLOW_TICKS_KEPT: usize = 4_096;

/// What the loop records, all preallocated at start: the run's histograms and counters (the
/// telemetry window's are in [`TelemetryWindow`]).
pub(crate) struct Record {
    compute: LatencyRecorder,
    latency: LatencyRecorder,
    wakeup: LatencyRecorder,
    action_notify: LatencyRecorder,
    woken: LatencyRecorder,
    theta_to_use: LatencyRecorder,
    slow_ticks: SlowTicks,
    misses: Misses,
    status_counts: [u64; SolveStatus::ALL.len()],
    invalid_states: RefusalCounts,
    theta_rejected: RefusalCounts,
    theta_swaps: u64,
    skipped_states: u64,
    missed_states: u64,
    plant_restarts: u64,
    publish_failures: u64,
    ticks: u64,
    /// Heap allocations inside ticks by step: receive, compute, publish.
    alloc_where: [u64; 3],
}

impl Record {
    fn new(theta_rejected: RefusalCounts) -> Record {
        Record {
            compute: LatencyRecorder::new(),
            latency: LatencyRecorder::new(),
            wakeup: LatencyRecorder::new(),
            action_notify: LatencyRecorder::new(),
            woken: LatencyRecorder::new(),
            theta_to_use: LatencyRecorder::new(),
            slow_ticks: SlowTicks::new(COMPUTE_TARGET_NS, SLOW_TICKS_KEPT),
            misses: Misses::default(),
            status_counts: [0; SolveStatus::ALL.len()],
            invalid_states: RefusalCounts::default(),
            theta_rejected,
            theta_swaps: 0,
            skipped_states: 0,
            missed_states: 0,
            plant_restarts: 0,
            publish_failures: 0,
            ticks: 0,
            alloc_where: [0; 3],
        }
    }
}

/// The stamps and sequence facts of a received state, copied out so the sample can be released
/// before the action is sent.
#[derive(Debug, Clone, Copy)]
struct Received {
    k: u64,
    publish_ns: u64,
    receive_ns: u64,
    deadline_ns: u64,
    continuity: Continuity,
}

/// An action sent: when (u in the plant's queue), whether the send and notify succeeded, and its status.
#[derive(Debug, Clone, Copy)]
struct Sent {
    at_ns: u64,
    ok: bool,
    /// The status code the action carried ([`status_code`]), counted by [`Loop::record`].
    code: u32,
}

/// The services the loop reads and writes.
struct Ports {
    states: Subscriber<StateMsg>,
    thetas: Subscriber<ThetaMsg>,
    actions: Publisher<ActionMsg>,
}

/// The running loop: its tick, ports, wake-up and records.
pub(crate) struct Loop {
    tick: Tick,
    ports: Ports,
    wakeup: Wakeup,
    record: Record,
    telemetry: TelemetryWindow,
    /// When the last state was answered (CLOCK_MONOTONIC ns): the tick's own last clock read.
    last_state_ns: u64,
    /// The publish stamp of the last θ staged (for θ publish → use).
    staged_publish_ns: u64,
    /// The last state refused, to be logged off the tick.
    last_invalid: Option<ipc::ReceiveFailure>,
    rejected_states_seen: u64,
    tick_heap_logged: u64,
    loop_heap_logged: u64,
    /// The thread's CPU time before the wait, and whether the last tick's miss awaits the check
    /// whether the thread ran that long. Unknown counts as 0: the miss is then ours.
    cpu_before_wait: u64,
    late_to_classify: bool,
}

impl Loop {
    /// Waits for the next state (see [`Wakeup::wait`]); `None`: termination.
    fn wait(&mut self) -> Option<Woken> {
        let controller = self.tick.controller();
        self.wakeup.wait(&self.ports.states, || controller.rehearse())
    }

    /// One tick: receive the newest state, process it into u, send u, record. A wait slice
    /// without a state only refreshes the action's connections.
    fn tick(&mut self, woken: Woken) {
        // A state can arrive without a wake-up: the history sample a plant hands a subscriber
        // that connected late is notified before our listener may have been connected.
        if matches!(woken.wake, Wake::Timeout) && !self.ports.states.has_samples().unwrap_or(false) {
            // Idle (no state for a wait slice): connect late subscribers and deliver our last
            // action to them. A restarted trainer reads the θ version in use from it (the dead
            // trainer's θ history is gone), also in lockstep while the plant waits for it.
            let _ = self.ports.actions.refresh_connections();
            return;
        }
        // Start the solve's cache misses now; they complete while the state is received.
        // (After a rehearsal just before the state all of it is warm already.)
        if !woken.warmed {
            self.tick.controller().prefetch();
        }
        // Connection set-up (a plant or trainer that just started) maps segments and
        // allocates: do it here, before the tick, so the tick's receive and send find it done.
        if self.ports.states.refresh_connections().is_err() || self.ports.actions.refresh_connections().is_err() {
            self.record.invalid_states.add(Refusal::ConnectionFailed);
        }
        let _tick = TickGuard::enter();
        let Some((received, processed)) = self.receive_and_process() else { return };
        let sent = self.send(&received, &processed);
        self.record(&received, &processed, &woken, sent);
    }

    /// Receives the newest state and, while its sample is held, turns it into u.
    fn receive_and_process(&mut self) -> Option<(Received, Processed)> {
        let heap_before = alloc::tick_system_allocations();
        let received = self.ports.states.latest();
        self.record.alloc_where[0] += alloc::tick_system_allocations() - heap_before;
        let state = match received {
            Ok(Some(state)) => state,
            Ok(None) => return None,
            Err(failure) => {
                self.record.invalid_states.add(Refusal::from(&failure));
                self.last_invalid = Some(failure);
                return None;
            }
        };
        let heap_before = alloc::tick_system_allocations();
        let processed = self.tick.process(state.x(), state.x_r());
        self.record.alloc_where[1] += alloc::tick_system_allocations() - heap_before;
        self.record.skipped_states += state.skipped() as u64;
        let received = Received {
            k: state.k(),
            publish_ns: state.header.publish_ns,
            receive_ns: state.receive_ns(),
            deadline_ns: state.deadline_ns,
            continuity: state.continuity(),
        };
        Some((received, processed))
    }

    /// Sends u for the state, then wakes the action's listeners (timed apart: the reaction ends
    /// when u is in the plant's queue).
    fn send(&mut self, received: &Received, processed: &Processed) -> Sent {
        if received.continuity == Continuity::NewSession {
            // A restarted plant counts k from 0 again: answer it in a new session of our own,
            // or its tracker would take the echoed k as going backwards (after our answers to
            // the old run, or their history sample).
            self.ports.actions.restart_session();
        }
        let code = status_code(processed.outcome.status());
        let u = self.tick.u();
        let heap_before = alloc::tick_system_allocations();
        let sent = self.ports.actions.send(received.k, |msg| {
            msg.state_publish_ns = received.publish_ns;
            msg.state_receive_ns = received.receive_ns;
            msg.compute_ns = processed.compute_ns;
            msg.theta_version = processed.theta_version;
            msg.status = code;
            msg.set_u(u)
        });
        let at_ns = monotonic_ns();
        let notified = if sent.is_ok() { self.ports.actions.notify() } else { Ok(0) };
        self.record.action_notify.record(monotonic_ns().saturating_sub(at_ns));
        self.record.alloc_where[2] += alloc::tick_system_allocations() - heap_before;
        Sent { at_ns, ok: sent.is_ok() && notified.is_ok(), code }
    }

    /// Records the tick into the preallocated histograms and counters, classifies a missed
    /// deadline as far as the stamps tell, and tells the wake-up when the next state is due.
    fn record(&mut self, received: &Received, processed: &Processed, woken: &Woken, sent: Sent) {
        let rec = &mut self.record;
        if processed.swapped_in.is_some() {
            rec.theta_swaps += 1;
            rec.theta_to_use.record(processed.start_ns.saturating_sub(self.staged_publish_ns));
        }
        // Samples since the previous state of this plant session (None: a new one).
        let steps = match received.continuity {
            Continuity::Gap { missed } => {
                rec.missed_states = rec.missed_states.saturating_add(missed);
                Some(missed.saturating_add(1))
            }
            Continuity::NewSession => {
                rec.plant_restarts += 1;
                None
            }
            Continuity::First => None,
            Continuity::Next => Some(1),
        };
        if !sent.ok {
            rec.publish_failures += 1;
        }
        rec.ticks += 1;
        self.telemetry.ticks += 1;
        rec.status_counts[sent.code as usize] += 1;
        self.telemetry.compute.record(processed.compute_ns);
        rec.slow_ticks.record(SlowTick {
            k: received.k,
            start_ns: processed.start_ns,
            compute_ns: processed.compute_ns,
            iterations: processed.iterations,
            rehearsed: woken.warmed,
        });
        self.telemetry.latency.record(sent.at_ns.saturating_sub(received.publish_ns));
        rec.wakeup.record(received.receive_ns.saturating_sub(received.publish_ns));
        rec.woken.record(woken.at_ns.saturating_sub(received.publish_ns));
        if received.deadline_ns != 0 && sent.at_ns > received.deadline_ns {
            let cause = classify_miss(received.publish_ns, received.receive_ns, sent.at_ns, received.deadline_ns);
            // Ours, unless the thread did not run that long (checked off the tick).
            self.late_to_classify = rec.misses.count(cause);
        }
        self.last_state_ns = sent.at_ns;
        self.wakeup.answered(received.deadline_ns, steps, sent.at_ns);
    }

    /// Off the tick: reports a tick allocation, finishes a miss's classification, stages waiting
    /// θs, logs a refused state, ends a telemetry window. Returns the time it looked (ns).
    fn between_ticks(&mut self, ticked: bool) -> u64 {
        let tick_heap_total: u64 = self.record.alloc_where.iter().sum();
        if tick_heap_total > self.tick_heap_logged {
            // Should never happen (the target is 0); name the step and the tick so it can be
            // traced to what changed then (a port connecting mid-tick, a library's log line).
            log::warn!(
                "tick {}: {} allocation(s) reached the system allocator (receive/compute/publish so far: {:?})",
                self.record.ticks,
                tick_heap_total - self.tick_heap_logged,
                self.record.alloc_where
            );
            self.tick_heap_logged = tick_heap_total;
        }
        let loop_heap = alloc::loop_system_allocations();
        if loop_heap > self.loop_heap_logged {
            // Should never happen either: a pool ran dry, or a block outgrew them.
            log::warn!(
                "tick {}: {} allocation(s) of the loop's thread reached the system allocator (largest {} bytes)",
                self.record.ticks,
                loop_heap - self.loop_heap_logged,
                alloc::loop_system_largest()
            );
            self.loop_heap_logged = loop_heap;
        }
        if self.late_to_classify {
            self.late_to_classify = false;
            let spent = thread_cpu_ns().map_or(u64::MAX, |now| now.saturating_sub(self.cpu_before_wait));
            self.record.misses.count_overrun(overrun_is_ours(spent));
        }
        let controller = self.tick.controller();
        if let Some(publish_ns) =
            stage_waiting_thetas(&mut self.ports.thetas, controller, &mut self.record.theta_rejected)
        {
            self.staged_publish_ns = publish_ns;
        }
        if let Some(failure) = self.last_invalid.take() {
            // A flood of bad states must not become a log line per tick: the first ten, then
            // every 1000th (all are counted in the report's invalid_states).
            self.rejected_states_seen += 1;
            if self.rejected_states_seen <= 10 || self.rejected_states_seen.is_multiple_of(1000) {
                log::warn!("state rejected ({} so far): {failure}", self.rejected_states_seen);
            }
        }
        let now_ns = monotonic_ns();
        self.telemetry.end_if_due(now_ns, &mut self.record, self.tick.version());
        // The baseline for the next tick's miss check: one clock_gettime per tick, off the
        // tick. Only CPU time this thread uses from here on can make its next miss its own.
        if ticked {
            self.cpu_before_wait = thread_cpu_ns().unwrap_or(0);
        }
        now_ns
    }

    /// Why the loop should end now, if it should (`max_ticks`, `idle_exit`).
    fn stop_condition(&self, args: &RunArgs, now_ns: u64) -> Option<String> {
        if args.max_ticks.is_some_and(|max| self.record.ticks >= max) {
            return Some("max_ticks reached".to_string());
        }
        if args.idle_exit.is_some_and(|idle| u128::from(now_ns.saturating_sub(self.last_state_ns)) >= idle.as_nanos()) {
            return Some(format!("no state for {} ms", args.idle_exit.map_or(0, |d| d.as_millis())));
        }
        None
    }

    /// Runs until a stop: wait → tick (receive → process → send → record) → between ticks.
    fn run(&mut self, args: &RunArgs) -> String {
        loop {
            let ticks_before = self.record.ticks;
            let Some(woken) = self.wait() else { return self.wakeup.stop_reason() };
            self.tick(woken);
            let now_ns = self.between_ticks(self.record.ticks != ticks_before);
            if let Some(reason) = self.stop_condition(args, now_ns) {
                return reason;
            }
        }
    }
}

/// The policy of the scenario's plant, started from `theta` (read from the `--theta` file) if given.
fn build_controller(
    args: &RunArgs,
    scenario: Scenario,
    theta: Option<Theta>,
) -> Result<(LearnedController, StateDims, ThetaDims), String> {
    let (n, q, n_s) = (scenario.n(), scenario.constraints.decision_dim(), scenario.n_s);
    let ny = scenario.model.c.nrows();
    let mut settings = SolverSettings::default();
    if let Some(limit) = args.max_iterations {
        settings.max_iterations = limit;
    }
    let mut controller = LearnedController::new(scenario.constraints, n, settings)?;
    if let Some(theta) = theta {
        let path = args.theta.as_deref().map_or("--theta".to_string(), |p| p.display().to_string());
        controller.stage_theta(&theta, 0).map_err(|e| format!("{path}: {e}"))?;
        controller.swap_if_staged();
    }
    Ok((controller, StateDims { n, ny }, ThetaDims { n_s, q }))
}

/// Opens the loop's services and its waiter.
fn open_ports(
    args: &RunArgs,
    node: &IpcNode,
    ns: &Namespace,
    states: StateDims,
    thetas: ThetaDims,
) -> Result<(Ports, Publisher<TelemetryMsg>, Waiter), String> {
    let e = |e: ipc::IpcError| e.to_string();
    let ports = Ports {
        states: Subscriber::<StateMsg>::create(node, ns, 2, states, SequenceTracker::allowing_restarts("state"))
            .map_err(e)?,
        thetas: Subscriber::<ThetaMsg>::create(
            node,
            ns,
            4,
            thetas,
            SequenceTracker::strict("theta").accepted_by_reader(),
        )
        .map_err(e)?,
        actions: Publisher::<ActionMsg>::create(node, ns).map_err(e)?,
    };
    let telemetry = Publisher::<TelemetryMsg>::create(node, ns).map_err(e)?;
    let waiter = match args.wake {
        WakeMode::Spin => Waiter::spin(),
        WakeMode::Event | WakeMode::TimeTriggered => Waiter::create(node, ns, Topic::State).map_err(e)?,
    };
    Ok((ports, telemetry, waiter))
}

/// A controller started late, or restarted, takes the current θ before its first tick: the
/// trainer re-delivers its history sample to new subscribers at least every 100 ms. θ refusals
/// are counted from here on.
fn take_running_theta(args: &RunArgs, ports: &mut Ports, controller: &mut LearnedController) -> RefusalCounts {
    let mut rejected = RefusalCounts::default();
    let until = Instant::now() + args.theta_wait;
    while Instant::now() < until && !ipc::termination_requested() {
        let _ = ports.thetas.refresh_connections();
        if stage_waiting_thetas(&mut ports.thetas, controller, &mut rejected).is_some() {
            controller.swap_if_staged();
            log::info!("θ version {} taken from the running system at start", controller.version());
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    rejected
}

/// Runs the hard loop until SIGINT/SIGTERM (or `max_ticks`, or `idle_exit`).
///
/// # Errors
/// Set-up failures (a θ the policy refuses, IPC), each naming what failed; the loop itself
/// never fails. `scenario` is the configuration [`RunArgs::config`] names and `theta` the θ
/// the [`RunArgs::theta`] file holds, both read by the caller.
pub fn run(args: &RunArgs, scenario: Scenario, theta: Option<Theta>) -> Result<RunReport, String> {
    let (mut controller, state_dims, theta_dims) = build_controller(args, scenario, theta)?;
    let ns = args.namespace.clone();
    let (node, start) = create_node(&ns, "controller").map_err(|e| e.to_string())?;
    let (mut ports, telemetry, waiter) = open_ports(args, &node, &ns, state_dims, theta_dims)?;

    let realtime_setup = rt::apply_and_log(&args.rt);
    let theta_rejected = take_running_theta(args, &mut ports, &mut controller);
    alloc::init_pool();
    let allocation_counting = alloc::counting_is_active();
    let (heap0, pool0) = (alloc::tick_system_allocations(), alloc::tick_pool_allocations());
    let (loop_heap0, loop_pool0) = (alloc::loop_system_allocations(), alloc::loop_pool_allocations());

    // Everything the loop touches is allocated here.
    let telemetry_period_ns = u64::try_from(args.telemetry_period.as_nanos()).unwrap_or(u64::MAX);
    let wakeup = Wakeup::new(args.wake, args.rehearse, waiter);
    log::info!(
        "controller: namespace {}, n = {}, m·H = {}, n_s = {}, {} wake-up{}, θ version {}",
        ns.as_str(),
        state_dims.n,
        theta_dims.q,
        theta_dims.n_s,
        args.wake.describe(),
        if wakeup.rehearses() { " with rehearsal" } else { "" },
        controller.version()
    );
    let mut lp = Loop {
        tick: Tick::new(controller),
        ports,
        wakeup,
        record: Record::new(theta_rejected),
        telemetry: TelemetryWindow::new(telemetry, telemetry_period_ns, monotonic_ns()),
        last_state_ns: monotonic_ns(),
        staged_publish_ns: 0,
        last_invalid: None,
        rejected_states_seen: 0,
        tick_heap_logged: 0,
        loop_heap_logged: alloc::loop_system_allocations(),
        cpu_before_wait: thread_cpu_ns().unwrap_or(0),
        late_to_classify: false,
    };
    if let Some(path) = &args.ready_file {
        std::fs::write(path, b"").map_err(|e| format!("--ready-file {}: {e}", path.display()))?;
    }
    let stop_reason = {
        // From here on the thread's allocations come from the pools (see `alloc`).
        let _loop = LoopGuard::enter();
        lp.run(args)
    };

    lp.telemetry.merge_into(&mut lp.record);
    let counters = report::Counters {
        tick_heap_allocations: alloc::tick_system_allocations() - heap0,
        tick_pool_allocations: alloc::tick_pool_allocations() - pool0,
        loop_heap_allocations: alloc::loop_system_allocations() - loop_heap0,
        loop_pool_allocations: alloc::loop_pool_allocations() - loop_pool0,
        allocation_counting,
        dead_nodes_cleaned: start.dead_nodes_cleaned,
    };
    let report = RunReport::of(&lp, counters, realtime_setup, stop_reason, args.wake);
    drop(lp);
    drop(node);
    if let Some(path) = &args.report {
        report::write_report(path, &report)?;
    }
    Ok(report)
}
