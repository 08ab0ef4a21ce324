//! `plant_sim run`: the live plant on one of its two clocks (lockstep, realtime), talking to the
//! controller and the trainer over iceoryx2 (ARCHITECTURE.md, "The live protocol").
//!
//! - [`lockstep`]: each sample waits for the controller's action (and, with `--wait-trainer` or
//!   while the expert drives, the trainer's message), with `run.lockstep_timeout`;
//! - [`realtime`]: a fixed rate on absolute deadlines, zero-order hold of the latest action that
//!   arrived in time, misses, outages and the safe action.
//!
//! # Samples and answers
//! The run has `ticks = round(duration / Ts)` samples k = 0 … ticks − 1 (the duration is
//! simulated time, in both modes). State k (`<ns>/plant/state`, sequence k, simulated time
//! k·Ts, the measured x, x_r, r, y, a CLOCK_MONOTONIC publish stamp and, in realtime, the
//! action's deadline) is answered by an [`ActionMsg`] with sequence k on
//! `<ns>/controller/action`, and optionally by an [`ExpertMsg`] with sequence k on
//! `<ns>/trainer/expert`. The input applied over [k·Ts, (k+1)·Ts) is the expert's while it
//! drives (`run.driver = "expert"` and t < t_cut), else the controller's; without either in
//! time, the last input is held (a miss), and after more than `run.outage_ticks` misses in a
//! row the safe action (`run.safe_action`: hold, or the fixed `run.safe_input`) applies until an
//! action arrives in time again (an outage episode).
//!
//! # Exit
//! SIGINT/SIGTERM end the run at the next tick (or wait slice); the report and the log are
//! written, the iceoryx2 node is dropped (its shared memory removed) and the exit status is 0.
//! A lockstep timeout writes them too, then fails with a message naming the sample, what was
//! awaited, the service and the timeout.

mod core;
pub mod lockstep;
pub mod realtime;
pub mod report;
pub mod rows;

pub use report::{Quantiles, RunReport, StopReason};
pub use rows::{SampleLog, Source};

use self::core::{Core, Safe};
use ipc::{self, IpcError, Namespace, Publisher, Subscriber, Topic, Waiter};
use ipc::{
    messages::ActionMsg, messages::ExpertMsg, messages::InputDims, messages::SequenceTracker, messages::StateMsg,
};
use learner::limits::MAX_INPUTS;
use model::Scenario;
use model::{config::ConfigError, config::Driver, config::RunMode, config::SafeAction};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use support::stats::LatencyRecorder;

/// Largest number of samples a run may have (a realtime log row is ≈ 100 bytes: 10⁸ rows would
/// be 10 GB; refuse instead of failing to allocate).
pub const MAX_SAMPLES: u64 = 50_000_000;

/// What `plant_sim run` needs. `None` fields take the config's `[run]` value.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Config file merged over the embedded default.
    pub config: Option<PathBuf>,
    /// IPC namespace.
    pub namespace: Namespace,
    /// Overrides `run.mode`.
    pub mode: Option<RunMode>,
    /// Overrides `run.rate_hz` (realtime tick rate).
    pub rate_hz: Option<f64>,
    /// Overrides `run.duration` (simulated seconds).
    pub duration: Option<f64>,
    /// Overrides `run.t_cut`.
    pub t_cut: Option<f64>,
    /// Overrides `run.driver`.
    pub driver: Option<Driver>,
    /// Lockstep: also wait for the trainer's message k.
    pub wait_trainer: bool,
    /// Where to write the JSON report.
    pub report: Option<PathBuf>,
    /// Where to write the CSV log.
    pub log: Option<PathBuf>,
    /// Real-time set-up of the thread that runs the clock (priority, affinity, memory lock),
    /// applied after set-up, before the first tick; each step is reported granted or refused.
    pub rt: support::rt::RtOptions,
}

impl Default for RunOptions {
    /// The configuration's `[run]` for everything, in the namespace [`ipc::DEFAULT_NAMESPACE`].
    fn default() -> RunOptions {
        RunOptions {
            config: None,
            namespace: Namespace::new(ipc::DEFAULT_NAMESPACE).expect("the default namespace is valid"),
            mode: None,
            rate_hz: None,
            duration: None,
            t_cut: None,
            driver: None,
            wait_trainer: false,
            report: None,
            log: None,
            rt: support::rt::RtOptions::default(),
        }
    }
}

/// Why a run failed. Every variant names the flag, file, field or service concerned.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The configuration could not be used.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A command-line option has a bad value.
    #[error("{option}: {message}")]
    Option {
        /// The option (`--rate`).
        option: String,
        /// What is wrong.
        message: String,
    },
    /// iceoryx2 set-up failed.
    #[error("IPC set-up: {0}")]
    Ipc(#[from] IpcError),
    /// A lockstep wait ran out of time.
    #[error(
        "lockstep: waited {timeout_s} s (run.lockstep_timeout) for {awaited} for sample {k} (t = {t} s) on \
         {service} and none came; is that process running in this namespace? (the report and log, if asked for, \
         were written)"
    )]
    LockstepTimeout {
        /// The sample.
        k: u64,
        /// Its simulated time.
        t: f64,
        /// What was awaited.
        awaited: &'static str,
        /// The service.
        service: String,
        /// The timeout, seconds.
        timeout_s: f64,
    },
    /// The plant state diverged.
    #[error("the plant: {0}")]
    Diverged(crate::sim::StepError),
    /// The state to publish is one every receiver refuses (beyond their range).
    #[error(
        "sample {k} (t = {t} s): the plant's state is beyond what the controller and the trainer accept: {detail}; \
         the plant stopped rather than publish a state they refuse (the report and log, if asked for, were written)"
    )]
    StateOutOfRange {
        /// The sample.
        k: u64,
        /// Its simulated time.
        t: f64,
        /// The receivers' check that failed, with the entry and the value.
        detail: ipc::messages::MessageError,
    },
    /// The IPC wait failed.
    #[error("waiting on {service}: {detail}")]
    Wait {
        /// The service.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The reference cannot be tracked.
    #[error("{origin}: reference: {message}")]
    Reference {
        /// The config file.
        origin: String,
        /// What is wrong.
        message: String,
    },
    /// An output file could not be written.
    #[error("{path}: cannot write: {source}")]
    Write {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

/// The iceoryx2 ports of the plant (all on the calling thread: they are not `Send`).
pub(crate) struct Ports {
    state: Publisher<StateMsg>,
    action: Subscriber<ActionMsg>,
    expert: Subscriber<ExpertMsg>,
    action_waiter: Waiter,
    expert_waiter: Waiter,
    action_service: String,
    expert_service: String,
}

pub(crate) fn stop_reason_of(reason: Option<ipc::StopReason>) -> StopReason {
    match reason {
        Some(ipc::StopReason::Signal(libc::SIGINT)) => StopReason::Sigint,
        Some(ipc::StopReason::Signal(_)) => StopReason::Sigterm,
        Some(ipc::StopReason::Failed(_)) | None => StopReason::WaitFailed,
    }
}

/// The settings of a run, after the flags were applied over the config.
#[derive(Debug, Clone)]
pub struct Settings {
    /// The configuration with the flags applied, validated, and what is built from it.
    pub scenario: Scenario,
    /// The namespace.
    pub namespace: Namespace,
    /// The clock.
    pub mode: RunMode,
    /// Samples (ticks).
    pub samples: u64,
    /// Realtime tick period.
    pub period: Duration,
}

fn bad(option: &str, message: String) -> RunError {
    RunError::Option { option: option.to_string(), message }
}

/// Loads the config and applies the flags.
///
/// # Errors
/// [`RunError::Config`] naming the file and field, [`RunError::Option`] naming the flag.
pub fn settings(opts: &RunOptions) -> Result<Settings, RunError> {
    let namespace = opts.namespace.clone();
    // Each flag overrides its key and is checked by the key's own validation, in its words.
    let scenario = Scenario::load_with(opts.config.as_deref(), |o| {
        o.set("--mode", "run.mode", opts.mode, |c, v| c.run.mode = v);
        o.set("--rate", "run.rate_hz", opts.rate_hz, |c, v| c.run.rate_hz = v);
        o.set("--duration", "run.duration", opts.duration, |c, v| c.run.duration = v);
        o.set("--driver", "run.driver", opts.driver, |c, v| c.run.driver = v);
        o.set("--t-cut", "run.t_cut", opts.t_cut, |c, v| c.run.t_cut = v);
    })?;
    let config = &scenario.config;
    let ts = config.plant.sample_period;
    let samples_f = (config.run.duration / ts).round();
    let duration_flag = if opts.duration.is_some() { "--duration" } else { "run.duration" };
    if samples_f < 1.0 {
        return Err(bad(
            duration_flag,
            format!("{} s is shorter than one sample period Ts = {ts} s", config.run.duration),
        ));
    }
    if samples_f > MAX_SAMPLES as f64 {
        return Err(bad(
            duration_flag,
            format!(
                "{} s is {samples_f} samples of Ts = {ts} s; at most {MAX_SAMPLES} are supported",
                config.run.duration
            ),
        ));
    }
    let period_s = config.run.tick_period(ts);
    let period_ns = (period_s * 1e9).round();
    if !(period_ns >= 1.0 && period_ns < u64::MAX as f64) {
        let flag = if opts.rate_hz.is_some() { "--rate" } else { "run.rate_hz" };
        return Err(bad(flag, format!("a tick period of {period_s} s is not in 1 ns ..= 584 years")));
    }
    let mode = config.run.mode;
    Ok(Settings {
        scenario,
        namespace,
        mode,
        samples: samples_f as u64,
        period: Duration::from_nanos(period_ns as u64),
    })
}

fn open_ports(node: &ipc::IpcNode, ns: &Namespace, m: usize) -> Result<Ports, RunError> {
    let dims = InputDims { m };
    // Subscribers and waiters first, so no answer to state 0 can be missed.
    let action = Subscriber::<ActionMsg>::create(node, ns, 16, dims, SequenceTracker::allowing_restarts("action"))?;
    let expert = Subscriber::<ExpertMsg>::create(node, ns, 16, dims, SequenceTracker::allowing_restarts("expert"))?;
    let action_waiter = Waiter::create(node, ns, Topic::Action)?;
    let expert_waiter = Waiter::create(node, ns, Topic::Expert)?;
    let state = Publisher::<StateMsg>::create(node, ns)?;
    Ok(Ports {
        state,
        action,
        expert,
        action_waiter,
        expert_waiter,
        action_service: ns.service_name(Topic::Action),
        expert_service: ns.service_name(Topic::Expert),
    })
}

fn build_core(s: &Settings, log_rows: usize) -> Result<Core, RunError> {
    let c = &s.scenario.config;
    let (model, reference) = (&s.scenario.model, s.scenario.reference.clone());
    let sim = crate::sim::Simulator::with_model(&c.plant, model.clone(), &s.scenario.origin)?;
    let (n, m, p, ts) = (sim.n(), sim.m(), sim.p(), sim.ts());
    use model::config::PlantKind;
    if let (PlantKind::Helicopter | PlantKind::Lti, Err(e)) = (c.plant.kind, model.steady_state_gain()) {
        // Only a problem if the reference is ever non-zero.
        if let Some(k) = (0..s.samples).find(|&k| reference.value(k as f64 * ts) != 0.0) {
            return Err(RunError::Reference {
                origin: s.scenario.origin.clone(),
                message: format!("r({} s) = {}: {e}", k as f64 * ts, reference.value(k as f64 * ts)),
            });
        }
    }
    let target = model::target::Target::new(c, model, &s.scenario.origin)?;
    let safe = match c.run.safe_action {
        SafeAction::Hold => Safe::Hold,
        SafeAction::Fixed => {
            let mut u = [0.0; MAX_INPUTS];
            u[..m].copy_from_slice(&c.run.safe_input[..m]);
            Safe::Fixed(u)
        }
    };
    let expert_until = match c.run.driver {
        Driver::Learner => None,
        Driver::Expert => Some(c.run.t_cut().unwrap_or(f64::INFINITY)),
    };
    let log = SampleLog::with_capacity(log_rows, n, p, m, ts);
    Ok(Core::new(sim, reference, target, safe, c.run.outage_ticks, expert_until, log))
}

/// Runs the plant live. Returns the report (also written to `--report`, with the log to
/// `--log`).
///
/// # Errors
/// [`RunError`] for bad flags, config or IPC set-up (nothing is written then), and for a
/// lockstep timeout or a diverged plant (after the report and log were written).
pub fn run(opts: &RunOptions) -> Result<RunReport, RunError> {
    let s = settings(opts)?;
    let log_rows = if opts.log.is_some() { s.samples as usize } else { 0 };
    let mut core = build_core(&s, log_rows)?;
    // Check the output locations before running, not after a long run.
    for (flag, path) in [("--report", &opts.report), ("--log", &opts.log)] {
        if let Some(p) = path {
            check_writable_dir(flag, p)?;
        }
    }
    if [&opts.report, &opts.log].iter().all(|p| p.as_deref().is_some_and(support::fsutil::is_stdout)) {
        return Err(bad("--log", "--report and --log are both `-`: only one output can go to standard output".into()));
    }
    let (node, _start) = ipc::create_node(&s.namespace, "plant")?;
    let mut ports = open_ports(&node, &s.namespace, core_m(&s))?;
    let mut work = LatencyRecorder::new();
    let mut waits = LatencyRecorder::new();
    let mut receive_step = LatencyRecorder::new();
    // Last: mlockall(MCL_CURRENT) then covers everything set up above.
    let realtime_setup = support::rt::apply_and_log(&opts.rt);
    let wall = Instant::now();
    let rc = &s.scenario.config.run;
    let (stopped_by, failure, figures) = match s.mode {
        RunMode::Lockstep => {
            let timeout = Duration::from_secs_f64(rc.lockstep_timeout);
            let (stop, err) =
                lockstep::run(&mut core, &mut ports, s.samples, opts.wait_trainer, timeout, &mut work, &mut waits);
            (stop, err, None)
        }
        RunMode::Realtime => {
            let (stop, err, fig) =
                realtime::run(&mut core, &mut ports, s.samples, s.period, &mut work, &mut receive_step)?;
            (stop, err, Some(fig))
        }
    };
    let wall_s = wall.elapsed().as_secs_f64();
    // Drop the ports and the node now: the shared memory is gone before the files are written.
    drop(ports);
    drop(node);
    for line in core.invalid.describe() {
        log::warn!("{line}");
    }
    let c = core.counters;
    let report = RunReport {
        mode: s.mode,
        stopped_by,
        namespace: s.namespace.to_string(),
        driver: rc.driver,
        wait_trainer: opts.wait_trainer,
        samples_planned: s.samples,
        ticks: c.ticks,
        misses: c.misses,
        on_time: c.on_time,
        late_actions: c.late_actions,
        outage_ticks: c.outage_ticks,
        outage_episodes: c.outage_episodes,
        safe_action_ticks: c.safe_action_ticks,
        hold_ticks: c.hold_ticks,
        learner_ticks: c.learner_ticks,
        expert_ticks: c.expert_ticks,
        invalid_messages: core.invalid.counts(),
        states_published: c.states_published,
        publish_errors: c.publish_errors,
        lateness_ns: figures.as_ref().map(|f| Quantiles::of(f.ticker.lateness())),
        drift_ns: figures.as_ref().and_then(|f| f.drift_ns),
        work_ns: Quantiles::of(&work),
        tick_ns: figures.as_ref().map(|f| Quantiles::of(&f.tick_ns)),
        receive_step_ns: (s.mode == RunMode::Realtime).then(|| Quantiles::of(&receive_step)),
        notify_ns: Quantiles::of(&core.notify_ns),
        listeners_notified: c.listeners_notified,
        relaxed_targets: c.relaxed_targets,
        wait_ns: (s.mode == RunMode::Lockstep).then(|| Quantiles::of(&waits)),
        duration_s: c.ticks as f64 * core.ts(),
        wall_s,
        sample_period_s: core.ts(),
        rate_hz: (s.mode == RunMode::Realtime).then(|| 1e9 / s.period.as_nanos() as f64),
        t_cut_s: rc.t_cut(),
        log_rows_dropped: core.log.dropped(),
        realtime_setup,
    };
    if let Some(path) = &opts.log {
        core.log.write_csv(path).map_err(|source| RunError::Write { path: path.display().to_string(), source })?;
    }
    if let Some(path) = &opts.report {
        write_report(path, &report)?;
    }
    match failure {
        Some(e) => Err(e),
        None => Ok(report),
    }
}

fn core_m(s: &Settings) -> usize {
    s.scenario.config.plant.u_min.len()
}

fn check_writable_dir(flag: &str, path: &Path) -> Result<(), RunError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(bad(flag, format!("{}: the directory {} does not exist", path.display(), dir.display())));
    }
    if path.is_dir() {
        return Err(bad(flag, format!("{} is a directory", path.display())));
    }
    Ok(())
}

/// Writes the report as pretty JSON through `support::fsutil::write_output` (a regular file
/// atomically, `-` to standard output, a device or FIFO in place).
///
/// # Errors
/// [`RunError::Write`] naming the file.
pub fn write_report(path: &Path, report: &RunReport) -> Result<(), RunError> {
    let werr = |source: std::io::Error| RunError::Write { path: path.display().to_string(), source };
    let text = serde_json::to_string_pretty(report).map_err(|e| werr(std::io::Error::other(e)))?;
    support::fsutil::write_output(path, |w| writeln!(w, "{text}")).map_err(werr)
}
