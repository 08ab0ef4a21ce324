//! `trainer run`: the live trainer process (issue 5, point 4; ARCHITECTURE.md "The live
//! protocol").
//!
//! # Threads
//! - **The IPC thread** (the caller's) owns the node, the state and action subscribers, the
//!   expert and θ publishers and the waiters. Per state k it solves the expert MPC (20) for
//!   u^et_k (one-step delayed corrective advice, DESIGN.md §2 timing), hands the sample
//!   (ŝ_k, u^et_k, J) to the learning thread, publishes θ when a fit comes back, and acknowledges
//!   k with an [`ExpertMsg`].
//! - **The learning thread** ([`learning::learning_loop`]) owns the dataset and the batch fits
//!   (LMI (17) or regression (14)); it gets samples and fit requests over a channel and sends
//!   back each fitted θ. The online method needs no thread: one [`OnlineLearner`] step costs
//!   about a microsecond and runs on the IPC thread.
//!
//! # Clocks
//! - **lockstep**: every state is processed in order; at a refit point (every `refit_every`
//!   samples, and at the last sample before t_cut) the IPC thread waits for that fit and
//!   publishes θ_k before it acknowledges k, so the learner's action at k + 1 uses θ_k (paper
//!   semantics); the ack then carries [`expert_flags::THETA_PUBLISHED`].
//! - **realtime**: the IPC thread never waits for a fit: it skips to the newest state (the
//!   states it could not keep up with are counted as skipped), fits run in the background (one
//!   at a time; requests made meanwhile are merged) and their θ is published when ready.
//!   When it has caught up, it does not sleep on the state event: each state announces when
//!   the next one comes (`deadline_ns`), so it sleeps until [`REALTIME_LAG_NS`] after that and
//!   reads it then (the event stays the fallback for a late state). A sleeping listener would
//!   make the plant's publish wake it across CPUs, which costs the plant's tick 4–6 µs on a VM;
//!   the expert's advice is one step delayed anyway, so 50 µs later costs nothing. Up to
//!   [`REALTIME_LAG_NS`] *before* the announced time it does listen, so a state that comes
//!   early (a plant restarted at another rate, a deadline far off) ends the sleep at once.
//!
//! # t_cut
//! From the first sample with t ≥ t_cut on, no sample is added and no θ is published (θ is
//! frozen; a background fit finishing later is discarded), but u^et_k is still computed and
//! published (ACTION_VALID only) so the input error after t_cut is measured.
//!
//! # θ versions
//! At start the trainer reads the θ topic's history (≤ 200 ms) and continues from its
//! version + 1; without one it starts at 1, and publishes the `--theta` file as version 1.
//! A trainer restarted after a SIGKILL finds no history (a dead publisher delivers none): it
//! takes the version in use from the controller's actions instead (their `theta_version`, read
//! in the same 200 ms and on every action later), so its versions continue strictly above the
//! ones before the kill and its `--theta` file is not published over a learned θ.

pub mod learning;
pub mod report;

use crate::cli::CliError;
use crate::online::OnlineLearner;
use crate::{ExpertMpc, ExpertProblem, ExpertSettings};
use learning::{BatchMethod, FitDone, ToLearner};
use report::{latency_json, ErrorStats, InvalidCounts, LogRow};
use shared::config::{Config, LearnMethod, RunMode};
use shared::ipc::{create_node, termination_signal, Namespace, Publisher, Subscriber, Topic, Waiter, Wake};
use shared::limits::MAX_INPUTS;
use shared::messages::{
    expert_flags, ActionMsg, Continuity, ExpertMsg, InputDims, SequenceTracker, StateDims, StateMsg, ThetaDims,
    ThetaMsg, MAX_THETA_VERSION,
};
use shared::stats::LatencyRecorder;
use shared::ThetaJson;
use shared::{ConstraintSpec, Theta};
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Realtime, caught up: how long after the announced arrival of the next state the IPC thread
/// wakes to read it (the plant's own wake-up is late by tens of µs).
pub const REALTIME_LAG_NS: u64 = 50_000;

/// How often the θ (and expert) publisher delivers its history to late subscribers: a
/// (re)started controller waits for it before its first tick, so this bounds that part of its
/// restart time (a check of a counter when nobody new connected).
const UPDATE_CONNECTIONS_EVERY: Duration = Duration::from_millis(20);
/// How long the start waits for the θ topic's history sample.
const HISTORY_WAIT: Duration = Duration::from_millis(200);
/// In lockstep, how long the trainer waits for the controller's action k before logging the
/// input error of k as missing (the wait ends as soon as the action arrives).
const ACTION_WAIT: Duration = Duration::from_millis(100);
/// After this many consecutive samples without the controller's action, the lockstep trainer
/// stops waiting for actions until one arrives again (no controller in the loop).
const ACTION_ABSENT_STREAK: u32 = 5;
/// Actions kept for matching by sequence number.
const ACTION_RING: usize = 64;

/// The options of `trainer run` (CLI flags override the configuration).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The IPC namespace.
    pub namespace: Namespace,
    /// Configuration file (merged over the embedded default).
    pub config: Option<PathBuf>,
    /// Learning method (default: `learner.method`).
    pub method: Option<LearnMethod>,
    /// Clock (default: `run.mode`).
    pub mode: Option<RunMode>,
    /// t_cut in seconds, 0 = never (default: `run.t_cut`).
    pub t_cut: Option<f64>,
    /// Initial θ, published as version 1 when no θ exists yet.
    pub theta: Option<PathBuf>,
    /// JSON report written at exit.
    pub report: Option<PathBuf>,
    /// CSV log of every sample, written at exit.
    pub log: Option<PathBuf>,
    /// New samples between fits (default: `run.refit_every`).
    pub refit_every: Option<usize>,
    /// Fraction of dataset growth that also triggers a fit (default: `run.refit_growth`).
    pub refit_growth: Option<f64>,
    /// States whose samples the dataset keeps, the newest (default: `run.max_samples`).
    pub max_samples: Option<usize>,
    /// Interior-point iteration bound of each batch fit (default: [`crate::lmi::LmiSettings`]'s).
    pub lmi_max_iter: Option<u32>,
    /// Pin both threads to this CPU (applied before the learning thread starts); reported
    /// granted or refused, never fatal.
    pub cpu: Option<usize>,
    /// Created once every port exists and the initial θ is published (`--ready-file`).
    pub ready_file: Option<PathBuf>,
}

/// One action of the controller, kept for matching with the state of the same k.
#[derive(Debug, Clone, Copy)]
struct SeenAction {
    k: u64,
    u: [f64; MAX_INPUTS],
    theta_version: u64,
}

/// The θ publisher with the version counter.
struct ThetaOut {
    publisher: Publisher<ThetaMsg>,
    /// The θ topic as a reader: a `trainer push` publishes on it too, and the next version must
    /// stay above whatever the controller has seen.
    watch: Subscriber<ThetaMsg>,
    next_version: u64,
    continued_from: Option<u64>,
    first: Option<u64>,
    last: Option<u64>,
    published: u64,
    /// The sample index the newest published θ was trained through (None: initial θ or none).
    trained_through: Option<u64>,
    publish_failures: u64,
    /// The newest θ version the controller's actions said it used (0: none seen).
    in_use: u64,
}

impl ThetaOut {
    fn publish(&mut self, theta: &Theta, trained_through: Option<u64>) -> bool {
        self.observe();
        if self.in_use >= self.next_version {
            log::info!("the controller uses theta version {}; continuing above it", self.in_use);
            self.next_version = self.in_use.saturating_add(1);
        }
        let version = self.next_version;
        if version > MAX_THETA_VERSION {
            // Receivers refuse it, and nothing could follow it: say so instead of publishing a θ
            // that every controller drops.
            self.publish_failures += 1;
            log::error!("theta not published: its version {version} would be above the largest, {MAX_THETA_VERSION}");
            return false;
        }
        let through = trained_through.unwrap_or(0);
        match self.publisher.publish(version, |msg| {
            msg.write_theta(theta);
            msg.trained_through_k = through;
            Ok(())
        }) {
            Ok(_) | Err(shared::ipc::PublishError::Notify(_)) => {
                self.next_version = version.saturating_add(1);
                self.first.get_or_insert(version);
                self.last = Some(version);
                self.published += 1;
                self.trained_through = trained_through;
                log::info!("published theta version {version} (trained through k = {trained_through:?})");
                true
            }
            Err(e) => {
                self.publish_failures += 1;
                log::error!("theta version {version} not published: {e}");
                false
            }
        }
    }
    /// Reads θs published by others on the topic (a `trainer push`) and keeps the next version
    /// above them. Called every loop iteration: a pushed θ is readable only while its
    /// publisher lives.
    fn observe(&mut self) {
        // An invalid sample ends the loop (it is released); the next call looks again.
        while let Ok(Some(msg)) = self.watch.oldest() {
            if msg.version() >= self.next_version {
                log::info!(
                    "theta version {} was published by someone else (trainer push); continuing above it",
                    msg.version()
                );
                self.next_version = msg.version().saturating_add(1);
            }
        }
    }

    fn current(&self) -> u64 {
        self.last.or(self.continued_from).unwrap_or(0)
    }
}

/// Fit bookkeeping for the report.
#[derive(Debug, Default)]
struct FitStats {
    count: u64,
    failed: u64,
    discarded_after_t_cut: u64,
    last: Option<crate::FitReport>,
    /// The last failed fit: its sample, status and reason (kept after later successes).
    last_error: Option<String>,
    /// Dataset rows forgotten (the window's oldest) when the last fit ran.
    forgotten: u64,
}

fn err(context: &str) -> impl Fn(&dyn std::fmt::Display) -> CliError + '_ {
    move |e| CliError(format!("{context}: {e}"))
}

/// Reads the θ topic's history sample (bounded wait): the version to continue from, and θ.
/// Without one (a restarted trainer: its dead predecessor's history is not delivered), the
/// version the controller's actions report in use, if any (θ unknown then), read from
/// `actions`, the run's own action subscriber (the actions read here are only the θ in use).
fn read_theta_history(
    node: &shared::ipc::IpcNode,
    ns: &Namespace,
    dims: ThetaDims,
    invalid: &mut InvalidCounts,
    actions: &mut Subscriber<ActionMsg>,
) -> Result<Option<(u64, Option<Theta>)>, CliError> {
    let mut sub = Subscriber::<ThetaMsg>::create(node, ns, 4, dims, SequenceTracker::strict("theta"))
        .map_err(|e| err("theta subscriber")(&e))?;
    let start = Instant::now();
    let mut found = None;
    let mut in_use = 0u64;
    while start.elapsed() < HISTORY_WAIT {
        while let Ok(Some(a)) = actions.oldest() {
            in_use = in_use.max(a.theta_version);
        }
        match sub.latest() {
            Ok(Some(msg)) => {
                let theta = msg.to_theta().ok();
                found = Some((msg.version(), theta));
            }
            Ok(None) if found.is_some() => break,
            Ok(None) => {}
            Err(f) => invalid.record("theta", &f),
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(match found {
        Some((v, theta)) if v >= in_use => Some((v, theta)),
        Some(_) | None if in_use > 0 => {
            log::info!("no theta history; the controller's actions use version {in_use}: continuing above it");
            Some((in_use, None))
        }
        other => other,
    })
}

/// The run's settings from the flags and the configuration, each checked with the bounds and
/// words of its configuration key.
struct CheckedOptions {
    method: LearnMethod,
    mode: RunMode,
    t_cut: Option<f64>,
    refit_every: usize,
    refit_growth: f64,
    max_samples: usize,
}

/// Checks the flags of `trainer run` against `config`, before anything is opened: a refusal
/// here is a usage error, which `main` reports with exit status 2 so that `mimic run` does not
/// restart a trainer that would only refuse the same flags again.
///
/// # Errors
/// The first refused flag, named.
pub fn check_run_flags(opts: &RunOptions) -> Result<(), CliError> {
    let config = Config::load(opts.config.as_deref()).map_err(|e| CliError(e.to_string()))?;
    check_options(opts, &config).map(|_| ())
}

fn check_options(opts: &RunOptions, config: &Config) -> Result<CheckedOptions, CliError> {
    let method = opts.method.unwrap_or(config.learner.method);
    let mode = opts.mode.unwrap_or(config.run.mode);
    let t_cut = opts.t_cut.unwrap_or(config.run.t_cut);
    if !(t_cut.is_finite() && t_cut >= 0.0) {
        return Err(CliError(format!("--t-cut: {t_cut} is not a number of seconds ≥ 0 (0 = never)")));
    }
    let t_cut = (t_cut > 0.0).then_some(t_cut);
    let refit_every = opts.refit_every.unwrap_or(config.run.refit_every);
    if refit_every == 0 {
        return Err(CliError("--refit-every / run.refit_every: 0 samples; give at least 1".into()));
    }
    let refit_growth = opts.refit_growth.unwrap_or(config.run.refit_growth);
    if !(refit_growth.is_finite() && (0.0..=1.0).contains(&refit_growth)) {
        return Err(CliError(format!("--refit-growth: {refit_growth} is not a fraction in [0, 1]")));
    }
    let max_samples = match opts.max_samples {
        None => config.run.max_samples,
        Some(n) => {
            // The same bounds as the configuration's, with the flag's name.
            let mut checked = config.clone();
            checked.run.max_samples = n;
            checked.validate("--max-samples").map_err(|e| CliError(e.to_string()))?;
            n
        }
    };
    Ok(CheckedOptions { method, mode, t_cut, refit_every, refit_growth, max_samples })
}

/// Runs the trainer until SIGINT/SIGTERM; writes the report and the log; returns the report.
///
/// # Errors
/// A bad configuration, θ file or flag, or an IPC set-up failure (e.g. another trainer already
/// publishes θ in this namespace), with a message naming the file, field or service.
pub fn run_trainer(opts: &RunOptions) -> Result<serde_json::Value, CliError> {
    let config = Config::load(opts.config.as_deref()).map_err(|e| CliError(e.to_string()))?;
    let model = shared::plant::nominal_model(&config.plant).map_err(|e| CliError(e.to_string()))?;
    let (n, m, ny) = (model.n(), model.m(), model.p());
    let n_s = shared::features::feature_dim(n);
    let CheckedOptions { method, mode, t_cut, refit_every, refit_growth, max_samples } = check_options(opts, &config)?;
    let ts = config.plant.sample_period;
    let spec = ConstraintSpec::for_config(&config, &model);
    let constraints = spec.compile(Some(m), n_s).map_err(|e| CliError(format!("learner constraints: {e}")))?;
    let problem = ExpertProblem::from_config(&model.a, &model.b, &config.expert, &config.plant);
    let expert_settings =
        ExpertSettings { time_limit_s: config.expert.time_budget_ms.map(|ms| ms / 1e3), ..ExpertSettings::default() };
    let mut mpc = ExpertMpc::new(problem, expert_settings).map_err(|e| err("expert")(&e))?;
    let initial_theta = match &opts.theta {
        None => None,
        Some(path) => {
            let theta = Theta::read_json_file(path).map_err(|e| CliError(e.to_string()))?;
            if theta.n_s() != n_s || theta.m() != m {
                return Err(CliError(format!(
                    "{}: theta is {}×{} (n_s × m) but the configured plant needs {n_s}×{m}",
                    path.display(),
                    theta.n_s(),
                    theta.m()
                )));
            }
            Some(theta)
        }
    };

    // ---- IPC set-up ----
    let ns = &opts.namespace;
    let (node, _) = create_node(ns, "trainer").map_err(|e| CliError(e.to_string()))?;
    let mut invalid = InvalidCounts::default();
    // The ports the controller publishes to first (its actions and their event), and for the
    // whole run: made and dropped later, each would connect to the controller inside a tick.
    let mut actions = Subscriber::<ActionMsg>::create(
        &node,
        ns,
        Topic::Action.qos().subscriber_max_buffer_size,
        InputDims { m },
        SequenceTracker::allowing_restarts("action"),
    )
    .map_err(|e| CliError(e.to_string()))?;
    let mut action_waiter = Waiter::create(&node, ns, Topic::Action).map_err(|e| CliError(e.to_string()))?;
    let history = read_theta_history(&node, ns, ThetaDims { n_s, m }, &mut invalid, &mut actions)?;
    let publisher = Publisher::<ThetaMsg>::create(&node, ns).map_err(|e| CliError(e.to_string()))?;
    let watch =
        Subscriber::<ThetaMsg>::create(&node, ns, 8, ThetaDims { n_s, m }, SequenceTracker::allowing_restarts("theta"))
            .map_err(|e| CliError(e.to_string()))?;
    let mut theta_out = ThetaOut {
        publisher,
        watch,
        next_version: history.as_ref().map_or(1, |(v, _)| v.saturating_add(1)),
        continued_from: history.as_ref().map(|(v, _)| *v),
        first: None,
        last: None,
        published: 0,
        trained_through: None,
        publish_failures: 0,
        in_use: 0,
    };
    let mut expert_pub = Publisher::<ExpertMsg>::create(&node, ns).map_err(|e| CliError(e.to_string()))?;
    let mut states = Subscriber::<StateMsg>::create(
        &node,
        ns,
        Topic::State.qos().subscriber_max_buffer_size,
        StateDims { n, ny },
        SequenceTracker::allowing_restarts("state"),
    )
    .map_err(|e| CliError(e.to_string()))?;
    let mut state_waiter = Waiter::create(&node, ns, Topic::State).map_err(|e| CliError(e.to_string()))?;

    match (&history, &initial_theta) {
        (None, Some(theta)) => {
            theta_out.publish(theta, None);
        }
        (Some((v, _)), Some(_)) => {
            log::info!("theta version {v} exists already: the --theta file is not published, versions continue")
        }
        _ => {}
    }

    // ---- learning ----
    let mut online = match method {
        LearnMethod::Online => {
            let theta0 = match (&initial_theta, history.as_ref().and_then(|(_, t)| *t)) {
                (Some(t), _) => *t,
                (None, Some(t)) => t,
                (None, None) => OnlineLearner::neutral_theta(n_s, m).map_err(|e| err("online learner")(&e))?,
            };
            Some(OnlineLearner::new(constraints.clone(), theta0, 0.5).map_err(|e| err("online learner")(&e))?)
        }
        _ => None,
    };
    // Before the learning thread starts, so that it inherits the affinity.
    let realtime_setup =
        shared::rt::apply_and_log(&shared::rt::RtOptions { cpu: opts.cpu, ..shared::rt::RtOptions::default() });
    let (to_learner, learner_inbox) = mpsc::channel::<ToLearner>();
    let (learner_outbox, fits_rx) = mpsc::channel::<FitDone>();
    let learner_thread = match method {
        LearnMethod::Online => None,
        LearnMethod::Inverse | LearnMethod::Regression => {
            let batch = if method == LearnMethod::Inverse { BatchMethod::Inverse } else { BatchMethod::Regression };
            let c = constraints.clone();
            let max_iter = opts.lmi_max_iter;
            let horizon_samples = t_cut.unwrap_or(config.run.duration) / ts;
            // The regression stores the applied action's row too.
            let rows_per_state = if batch == BatchMethod::Regression { 2 } else { 1 };
            let capacity = (horizon_samples.clamp(64.0, 20_000.0) as usize) * rows_per_state;
            let max_rows = max_samples.saturating_mul(rows_per_state);
            Some(
                std::thread::Builder::new()
                    .name("trainer-learning".into())
                    .spawn(move || {
                        learning::learning_loop(
                            batch,
                            c,
                            n_s,
                            m,
                            capacity,
                            max_rows,
                            max_iter,
                            learner_inbox,
                            learner_outbox,
                        )
                    })
                    .map_err(|e| err("cannot start the learning thread")(&e))?,
            )
        }
    };
    log::info!(
        "trainer run: namespace {ns}, {mode:?}, method {method:?}, refit every {refit_every} samples (or {:.1} % growth) on the newest {max_samples}, t_cut {t_cut:?}, theta versions from {}",
        100.0 * refit_growth,
        theta_out.next_version
    );
    if let Some(path) = &opts.ready_file {
        std::fs::write(path, b"").map_err(|e| CliError(format!("--ready-file {}: {e}", path.display())))?;
    }

    // ---- state ----
    let mut ring = [SeenAction { k: u64::MAX, u: [0.0; MAX_INPUTS], theta_version: 0 }; ACTION_RING];
    let mut controller_seen = false;
    let mut actions_absent_streak = 0u32;
    let mut expert_ns = LatencyRecorder::new();
    let mut rows: Vec<LogRow> = Vec::with_capacity(if opts.log.is_some() { 16_384 } else { 0 });
    let (mut err_before, mut err_after) = (ErrorStats::default(), ErrorStats::default());
    let mut fits = FitStats::default();
    let (mut states_received, mut samples, mut applied_rows, mut expert_solves, mut expert_failures) =
        (0u64, 0u64, 0u64, 0u64, 0u64);
    let (mut skipped_states, mut plant_restarts, mut actions_matched, mut actions_missing) = (0u64, 0u64, 0u64, 0u64);
    let mut since_fit = 0usize;
    let mut fit_in_flight = false;
    let mut fit_pending: Option<u64> = None;
    let mut t_cut_k: Option<u64> = None;
    let mut last_connections = Instant::now();
    let mut learner_died = false;
    // Realtime: when the next state is due (the last state's deadline_ns), once caught up.
    let mut next_state_due: Option<u64> = None;
    let stop: String;
    let (mut s, mut u_et) = (vec![0.0; n_s], vec![0.0; m]);

    // Drains the action subscriber into the ring.
    // Also keeps the newest θ version the controller reports in use (`in_use`).
    let drain_actions = |actions: &mut Subscriber<ActionMsg>,
                         ring: &mut [SeenAction; ACTION_RING],
                         invalid: &mut InvalidCounts,
                         seen: &mut bool,
                         in_use: &mut u64| loop {
        match actions.oldest() {
            Ok(Some(a)) => {
                let slot = &mut ring[(a.k() % ACTION_RING as u64) as usize];
                slot.k = a.k();
                slot.u[..m].copy_from_slice(&a.u()[..m]);
                slot.theta_version = a.theta_version;
                *in_use = (*in_use).max(a.theta_version);
                *seen = true;
            }
            Ok(None) => break,
            Err(f) => invalid.record("action", &f),
        }
    };

    // Handles a finished fit: count it and publish its θ (unless past t_cut).
    let handle_fit = |done: FitDone, fits: &mut FitStats, theta_out: &mut ThetaOut, frozen: bool| {
        fits.count += 1;
        fits.last = Some(done.report);
        fits.forgotten = done.forgotten;
        match (done.theta, frozen) {
            (Some(_), true) => {
                fits.discarded_after_t_cut += 1;
                log::info!("fit through k = {} finished after t_cut: discarded (theta frozen)", done.through_k);
            }
            (Some(theta), false) => {
                theta_out.publish(&theta, Some(done.through_k));
            }
            (None, _) => {
                // The θ in use stays; the next scheduled fit tries again on more data.
                fits.failed += 1;
                let reason = format!(
                    "fit through k = {} gave no theta: status {}{}",
                    done.through_k,
                    done.report.status,
                    done.error.as_deref().map(|e| format!(" ({e})")).unwrap_or_default()
                );
                log::warn!("{reason}; keeping theta version {}", theta_out.current());
                fits.last_error = Some(reason);
            }
        }
    };

    'run: loop {
        theta_out.observe();
        if let Some(signal) = termination_signal() {
            stop = signal_name(signal);
            break;
        }
        if last_connections.elapsed() >= UPDATE_CONNECTIONS_EVERY {
            if let Err(e) = theta_out.publisher.update_connections() {
                log::warn!("theta update_connections: {e}");
            }
            last_connections = Instant::now();
        }
        // Background fits that finished (realtime; in lockstep the wait below takes them).
        loop {
            match fits_rx.try_recv() {
                Ok(done) => {
                    fit_in_flight = false;
                    handle_fit(done, &mut fits, &mut theta_out, t_cut_k.is_some());
                    if let Some(k) = fit_pending.take() {
                        if t_cut_k.is_none() && to_learner.send(ToLearner::Fit { through_k: k }).is_ok() {
                            fit_in_flight = true;
                        }
                    }
                }
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => {
                    if learner_thread.is_some() && !learner_died {
                        learner_died = true;
                        log::error!("the learning thread ended unexpectedly; no more fits");
                    }
                    break;
                }
            }
        }
        drain_actions(&mut actions, &mut ring, &mut invalid, &mut controller_seen, &mut theta_out.in_use);
        let next = match mode {
            RunMode::Lockstep => states.oldest(),
            RunMode::Realtime => states.latest(),
        };
        let state: StateMsg = match next {
            Err(f) => {
                invalid.record("state", &f);
                continue;
            }
            Ok(None) => {
                let slept = match next_state_due.take() {
                    // Listening until just before the state is due, so one that comes early (a
                    // restarted plant, a wrong deadline) ends the sleep; then napping, so the
                    // plant's notify finds nobody asleep. The notification of the state just
                    // read is collected first, or it would end the sleep at once.
                    Some(due) => {
                        state_waiter.drain().is_some()
                            && match state_waiter.sleep_until(due.saturating_sub(REALTIME_LAG_NS)) {
                                Some(Wake::Timeout) => {
                                    state_waiter.nap_until(due.saturating_add(REALTIME_LAG_NS)).is_some()
                                }
                                woke => woke.is_some(),
                            }
                    }
                    None => state_waiter.wait(Duration::from_millis(50)).is_some(),
                };
                if !slept {
                    stop = stop_text(&state_waiter);
                    break;
                }
                continue;
            }
            Ok(Some(rec)) => {
                match rec.continuity() {
                    Continuity::Gap { missed } => skipped_states = skipped_states.saturating_add(missed),
                    Continuity::NewSession => {
                        plant_restarts += 1;
                        // Our acks echo the plant's k, which starts at 0 again.
                        expert_pub.restart_session();
                        log::info!("the plant restarted (new session) at k = {}", rec.k());
                    }
                    Continuity::First | Continuity::Next => {}
                }
                *rec
            }
        };
        states_received += 1;
        if mode == RunMode::Realtime && state.deadline_ns != 0 {
            next_state_due = Some(state.deadline_ns);
        }
        let k = state.k();
        let t = state.sim_time;
        let x = state.x();
        let x_r = state.x_r();
        let r = state.r().first().copied().unwrap_or(0.0);
        shared::features::write_features(x, x_r, &mut s);

        // ---- the expert's advice u^et_k ----
        let started = Instant::now();
        let (solved, value) = match model.steady_state(r) {
            Ok((_, u_r)) => {
                let rep = mpc.solve(x, x_r, u_r.as_slice(), &mut u_et);
                if !rep.outcome.is_solved() {
                    log::warn!("k = {k}: the expert MPC did not solve: {}", rep.outcome);
                }
                (rep.outcome.is_solved(), rep.value)
            }
            Err(e) => {
                log::warn!("k = {k}: no steady state for r = {r}: {e}");
                (false, f64::NAN)
            }
        };
        let solve_ns = u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX);
        expert_solves += 1;
        expert_ns.record(solve_ns);
        if !solved {
            expert_failures += 1;
        }

        // ---- the learner's action for k (input error; regression's applied-action row) ----
        drain_actions(&mut actions, &mut ring, &mut invalid, &mut controller_seen, &mut theta_out.in_use);
        let mut action = find_action(&ring, k);
        if action.is_none()
            && mode == RunMode::Lockstep
            && (controller_seen || actions_absent_streak < ACTION_ABSENT_STREAK)
        {
            let deadline = Instant::now() + ACTION_WAIT;
            while action.is_none() {
                let now = Instant::now();
                if now >= deadline {
                    break;
                }
                if action_waiter.wait(deadline - now).is_none() {
                    break;
                }
                drain_actions(&mut actions, &mut ring, &mut invalid, &mut controller_seen, &mut theta_out.in_use);
                action = find_action(&ring, k);
            }
        }
        if action.is_some() {
            actions_matched += 1;
            actions_absent_streak = 0;
        } else {
            actions_missing += 1;
            actions_absent_streak = actions_absent_streak.saturating_add(1);
            if actions_absent_streak >= ACTION_ABSENT_STREAK {
                // Wait again only once an action shows up.
                controller_seen = false;
            }
        }

        // ---- t_cut ----
        if let Some(cut) = t_cut {
            if t >= cut && t_cut_k.is_none() {
                t_cut_k = Some(k);
                fit_pending = None;
                log::info!(
                    "t_cut = {cut} s reached at k = {k}: no more samples, theta frozen at version {:?}",
                    theta_out.last
                );
            }
        }
        let learning = solved && t_cut_k.is_none();

        // ---- dataset and fits ----
        if learning {
            samples += 1;
            since_fit += 1;
            match method {
                LearnMethod::Online => {
                    if let Some(learner) = online.as_mut() {
                        learner.step(&s, &u_et);
                    }
                }
                LearnMethod::Inverse | LearnMethod::Regression => {
                    let _ = to_learner.send(ToLearner::Sample { s: s.clone(), u: u_et.clone(), value, expert: true });
                    if method == LearnMethod::Regression {
                        if let (Some(a), Ok((_, u_r))) = (action, model.steady_state(r)) {
                            let j = mpc.cost_with_first_input(x, &a.u[..m], x_r, u_r.as_slice());
                            if j.outcome.is_solved() {
                                applied_rows += 1;
                                let _ = to_learner.send(ToLearner::Sample {
                                    s: s.clone(),
                                    u: a.u[..m].to_vec(),
                                    value: j.value,
                                    expert: false,
                                });
                            }
                        }
                    }
                }
            }
            // A refit on the schedule, and at the last sample before t_cut.
            let last_before_cut = t_cut.is_some_and(|cut| t + ts >= cut - 1e-9 * cut.abs().max(1.0));
            if refit_due(since_fit, samples, refit_every, refit_growth) || last_before_cut {
                since_fit = 0;
                match method {
                    LearnMethod::Online => {
                        if let Some(learner) = online.as_ref() {
                            let theta = *learner.theta();
                            fits.count += 1;
                            theta_out.publish(&theta, Some(k));
                        }
                    }
                    LearnMethod::Inverse | LearnMethod::Regression if !learner_died => match mode {
                        RunMode::Lockstep => {
                            if to_learner.send(ToLearner::Fit { through_k: k }).is_err() {
                                learner_died = true;
                            } else {
                                // Paper semantics: θ_k is published before the ack for k.
                                loop {
                                    match fits_rx.recv_timeout(Duration::from_millis(100)) {
                                        Ok(done) => {
                                            let through = done.through_k;
                                            handle_fit(done, &mut fits, &mut theta_out, false);
                                            if through >= k {
                                                break;
                                            }
                                        }
                                        Err(mpsc::RecvTimeoutError::Timeout) => {
                                            if let Some(signal) = termination_signal() {
                                                stop = signal_name(signal);
                                                break 'run;
                                            }
                                            if let Err(e) = theta_out.publisher.update_connections() {
                                                log::warn!("theta update_connections: {e}");
                                            }
                                        }
                                        Err(mpsc::RecvTimeoutError::Disconnected) => {
                                            learner_died = true;
                                            log::error!("the learning thread ended unexpectedly; no more fits");
                                            break;
                                        }
                                    }
                                }
                            }
                        }
                        RunMode::Realtime => {
                            if fit_in_flight {
                                fit_pending = Some(k);
                            } else if to_learner.send(ToLearner::Fit { through_k: k }).is_ok() {
                                fit_in_flight = true;
                            }
                        }
                    },
                    _ => {}
                }
            }
        }

        // ---- the acknowledgement ----
        let theta_now = theta_out.current();
        let theta_k_published = t_cut_k.is_none() && theta_out.trained_through == Some(k);
        let sent = expert_pub.publish(k, |msg| {
            msg.theta_version = theta_now;
            msg.compute_ns = solve_ns;
            if solved {
                msg.set_u(&u_et)?;
            }
            if theta_k_published {
                msg.flags |= expert_flags::THETA_PUBLISHED;
            }
            Ok(())
        });
        if let Err(e) = sent {
            log::warn!("expert message {k} not sent: {e}");
        }

        // ---- log and input error ----
        let mut row = LogRow {
            k,
            t,
            u_expert: [f64::NAN; MAX_INPUTS],
            u_learner: [f64::NAN; MAX_INPUTS],
            input_error: f64::NAN,
            theta_used: action.map(|a| a.theta_version),
            theta_published: theta_now,
            expert_solve_ns: solve_ns,
        };
        if solved {
            row.u_expert[..m].copy_from_slice(&u_et);
        }
        if let Some(a) = action {
            row.u_learner[..m].copy_from_slice(&a.u[..m]);
            if solved {
                let e = (0..m).map(|i| (a.u[i] - u_et[i]).powi(2)).sum::<f64>().sqrt();
                row.input_error = e;
                if t_cut_k.is_some() {
                    err_after.add(e);
                } else {
                    err_before.add(e);
                }
            }
        }
        if opts.log.is_some() {
            rows.push(row);
        }
    }

    // ---- shut down ----
    drop(to_learner);
    if let Some(handle) = learner_thread {
        // A fit in progress cannot be interrupted; give it a moment, then leave it to the exit.
        let deadline = Instant::now() + Duration::from_secs(2);
        while !handle.is_finished() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        if handle.is_finished() {
            let _ = handle.join();
        }
    }
    let fits_json = serde_json::json!({
        "count": fits.count,
        "failed": fits.failed,
        "discarded_after_t_cut": fits.discarded_after_t_cut,
        "last_status": fits.last.map(|r| r.status.as_str()),
        "last_objective": fits.last.map(|r| r.objective).filter(|v| v.is_finite()),
        "last_solve_time": fits.last.map(|r| r.solve_time),
        "last_samples": fits.last.map(|r| r.samples),
        "last_error": fits.last_error,
    });
    let report = serde_json::json!({
        "namespace": ns.as_str(),
        "mode": format!("{mode:?}").to_lowercase(),
        "method": format!("{method:?}").to_lowercase(),
        "stop": stop,
        "states_received": states_received,
        "samples": samples,
        "applied_action_rows": applied_rows,
        "expert_solves": expert_solves,
        "expert_failures": expert_failures,
        "skipped_states": skipped_states,
        "plant_restarts": plant_restarts,
        "actions_matched": actions_matched,
        "actions_missing": actions_missing,
        "fits": fits_json,
        "dataset": {
            "max_samples": max_samples,
            "forgotten_at_last_fit": fits.forgotten,
        },
        "theta_versions": {
            "continued_from": theta_out.continued_from,
            "first": theta_out.first,
            "last": theta_out.last,
            "published": theta_out.published,
            "publish_failures": theta_out.publish_failures,
        },
        "t_cut": t_cut,
        "t_cut_k": t_cut_k,
        "invalid_messages": { "total": invalid.total(), "by_topic": invalid.0 },
        "expert_solve_ns": latency_json(&expert_ns),
        "input_error": err_before.to_json(),
        "input_error_after_t_cut": err_after.to_json(),
        "realtime_setup": realtime_setup,
    });
    let mut failures = Vec::new();
    if let Some(path) = &opts.log {
        if let Err(e) = report::write_log(path, m, &rows) {
            failures.push(e.0);
        }
    }
    if let Some(path) = &opts.report {
        let text = serde_json::to_string_pretty(&report).map_err(|e| err("report")(&e))?;
        if let Err(e) = crate::cli::write_text(path, &(text + "\n")) {
            failures.push(e.0);
        }
    }
    if !failures.is_empty() {
        return Err(CliError(failures.join("; ")));
    }
    Ok(report)
}

/// Whether a fit is due after `since_fit` new samples, `samples` in all: every `refit_every`
/// samples, or sooner once the dataset grew by the fraction `growth` since the last fit (at
/// least one sample; `growth` = 0 turns this off). Early on, when each sample moves θ most,
/// this refits after every sample, as the paper's θ_{t−1} at time t does, at a fraction of the
/// cost of refitting always (a fit costs about linearly in the dataset's size).
fn refit_due(since_fit: usize, samples: u64, refit_every: usize, growth: f64) -> bool {
    let at_last_fit = samples.saturating_sub(since_fit as u64) as f64;
    since_fit >= refit_every || (growth > 0.0 && since_fit as f64 >= (growth * at_last_fit).max(1.0))
}

fn find_action(ring: &[SeenAction; ACTION_RING], k: u64) -> Option<SeenAction> {
    let a = ring[(k % ACTION_RING as u64) as usize];
    (a.k == k).then_some(a)
}

fn signal_name(signal: i32) -> String {
    match signal {
        2 => "SIGINT".into(),
        15 => "SIGTERM".into(),
        s => format!("signal {s}"),
    }
}

fn stop_text(waiter: &Waiter) -> String {
    match waiter.stop_reason() {
        Some(shared::ipc::StopReason::Signal(s)) => signal_name(s),
        Some(shared::ipc::StopReason::Failed(e)) => format!("listener failed: {e:?}"),
        None => "stopped".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::refit_due;

    /// The fit points of a run of `samples` samples under a schedule.
    fn fit_points(samples: u64, every: usize, growth: f64) -> Vec<u64> {
        let mut since = 0;
        let mut points = Vec::new();
        for k in 1..=samples {
            since += 1;
            if refit_due(since, k, every, growth) {
                points.push(k);
                since = 0;
            }
        }
        points
    }

    #[test]
    fn without_growth_a_fit_comes_every_refit_every_samples() {
        assert_eq!(fit_points(200, 50, 0.0), vec![50, 100, 150, 200]);
    }

    #[test]
    fn with_growth_every_sample_is_fitted_early_and_the_interval_grows_to_refit_every() {
        let points = fit_points(10_000, 10, 0.02);
        // Every sample while fewer than 50 are known (2 % of < 50 is under one sample).
        assert_eq!(&points[..50], &(1..=50).collect::<Vec<u64>>()[..]);
        let gaps: Vec<u64> = points.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(gaps.windows(2).all(|g| g[1] >= g[0]), "intervals never shrink");
        assert_eq!(*gaps.last().unwrap(), 10, "then every refit_every samples");
        // In between, the interval is the 2 % growth of the dataset, rounded up.
        for w in points.windows(2).filter(|w| (50..400).contains(&w[0])) {
            assert_eq!(w[1] - w[0], (0.02 * w[0] as f64).ceil() as u64, "after the fit at {}", w[0]);
        }
    }
}
