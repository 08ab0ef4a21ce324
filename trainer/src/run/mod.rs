//! `trainer run`: the live trainer process (ARCHITECTURE.md "The live protocol").
//!
//! # Steps
//! `setup` refuses what it must before the first state; then the IPC thread's loop
//! (`trainer_loop`) runs named steps per state: between states, receive (`states`),
//! process (the expert's advice, the controller's action from `actions`, t_cut, the sample,
//! the refit and θ's publication through `fits` and `theta_out`), send the acknowledgement,
//! record the row; the report is a [`report::TrainerReport`].
//!
//! # Threads
//! - **The IPC thread** (one per rig, [`rigs`]) owns the node, the state and action subscribers, the
//!   expert and θ publishers and the waiters. Per state k it solves the expert MPC (20) for
//!   u^et_k (one-step delayed corrective advice), hands the sample
//!   (ŝ_k, u^et_k, J) to the learning thread, publishes θ when a fit comes back, and acknowledges
//!   k with an [`ExpertMsg`](ipc::messages::ExpertMsg).
//! - **The learning thread** ([`learning::learning_loop`]) owns the dataset and the batch fits
//!   (LMI (17) or regression (14)); it gets samples and fit requests over a channel and sends
//!   back each fitted θ. The online method needs no thread: one [`OnlineLearner`](crate::online::OnlineLearner) step costs
//!   microseconds and runs on the IPC thread.
//!
//! # A pool of rigs
//! `--pool NS` (repeatable) serves more rigs of the same kind, each in its namespace (on a
//! trainer host, each behind its bridge): one IPC thread per rig, with its own expert MPC (warm
//! started along its own rig's states), acknowledgements, θ versions and report; one learner
//! for all (the learning thread with every rig's samples in one dataset of at most
//! `run.max_samples` rows, or the online learner behind a mutex). Every fit is published to
//! every rig; each rig's refit schedule counts its own samples, so a pool of P rigs fits about
//! P times as often. In lockstep each rig still waits, at its refit points, for the fit through
//! its own sample k, so each rig keeps the paper's semantics (θ_k before the ack of k).
//!
//! # Clocks
//! - **lockstep**: every state is processed in order; at a refit point (every `refit_every`
//!   samples, and at the last sample before t_cut) the IPC thread waits for that fit and
//!   publishes θ_k before it acknowledges k, so θ_k is there before the plant steps to k + 1
//!   (which action first uses it is the controller's staging: ARCHITECTURE.md "Per sample k");
//!   the ack then carries [`THETA_PUBLISHED`](ipc::messages::expert_flags::THETA_PUBLISHED).
//!   The fit is then on the loop's path, so the learning thread keeps the normal scheduling
//!   class (in the background class, any other load on the CPUs would stall the run).
//! - **realtime**: the IPC thread never waits for a fit: it answers every state in order (the
//!   expert takes microseconds, the subscriber buffers 256 states across a late wake-up), and
//!   only when it is more than [`REALTIME_BACKLOG_NS`] behind — an expert slower than the plant,
//!   clarabel at 1 kHz — it skips to the newest state, counting the ones it passed over as
//!   skipped. Fits run in the background (on the learning thread, in SCHED_IDLE, one at a
//!   time; requests made meanwhile are merged) and their θ is published when ready.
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

mod actions;
mod advice_noise;
mod fits;
pub mod learning;
pub mod report;
mod rigs;
mod setup;
mod states;
mod theta_out;
mod trainer_loop;

use crate::cli::CliError;
use ipc::{Namespace, Waiter};
use model::{config::Config, config::LearnMethod, config::RunMode, Scenario};
use report::TrainerReport;
use std::path::PathBuf;
use std::time::Duration;

/// Realtime, caught up: how long after the announced arrival of the next state the IPC thread
/// wakes to read it (the plant's own wake-up is late by tens of µs).
pub const REALTIME_LAG_NS: u64 = 50_000;

/// Realtime: how far behind the states' arrival the IPC thread may fall before it skips to the
/// newest. Far above a late wake-up on a loaded machine (milliseconds), far below the age at
/// which advice stops mattering; at 1 kHz, 20 states.
pub const REALTIME_BACKLOG_NS: u64 = 20_000_000;

/// How often the θ (and expert) publisher delivers its history to late subscribers: a
/// (re)started controller waits for it before its first tick, so this bounds that part of its
/// restart time (a check of a counter when nobody new connected).
const UPDATE_CONNECTIONS_EVERY: Duration = Duration::from_millis(20);
/// How long the start waits for the θ topic's history sample.
const HISTORY_WAIT: Duration = Duration::from_millis(200);
/// The options of `trainer run` (CLI flags override the configuration).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The IPC namespace.
    pub namespace: Namespace,
    /// More rigs of the same kind to serve, in these namespaces (`--pool`): each gets its own
    /// expert and acknowledgements, and all share one learner (one dataset, every θ published
    /// to all). Empty: one rig.
    pub pool: Vec<Namespace>,
    /// Configuration file (merged over the embedded default).
    pub config: Option<PathBuf>,
    /// Learning method (default: `learner.method`).
    pub method: Option<LearnMethod>,
    /// Learner horizon H (default: `learner.horizon`).
    pub horizon: Option<usize>,
    /// Clock (default: `run.mode`).
    pub mode: Option<RunMode>,
    /// t_cut in seconds, 0 = never (default: `run.t_cut`).
    pub t_cut: Option<f64>,
    /// Initial θ, published as version 1 when no θ exists yet.
    pub theta: Option<PathBuf>,
    /// THETA.json written at exit: the last θ published (none when nothing was published).
    pub theta_out: Option<PathBuf>,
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

/// The run's settings from the flags and the configuration, each checked by its key's
/// validation ([`load_scenario`]).
pub(crate) struct CheckedOptions {
    method: LearnMethod,
    mode: RunMode,
    t_cut: Option<f64>,
    refit_every: usize,
    refit_growth: f64,
    max_samples: usize,
}

/// Loads the configuration with the flags of `trainer run` applied over their keys, validated
/// once, before anything is opened: a refusal here is a usage error, which `main` reports with
/// exit status 2 so that `mimic run` does not restart a trainer that would only refuse the
/// same flags again.
///
/// # Errors
/// The configuration's or the first refused flag's, named with its key; a namespace served
/// twice (`--pool`).
pub fn load_scenario(opts: &RunOptions) -> Result<Scenario, CliError> {
    let all = rigs::namespaces(opts);
    if let Some((_, ns)) = all.iter().enumerate().find(|(i, ns)| all[..*i].contains(ns)) {
        return Err(CliError(format!(
            "--pool {ns}: this namespace is served already (by --namespace or an earlier --pool)"
        )));
    }
    Scenario::load_with(opts.config.as_deref(), |o| {
        o.set("--method", "learner.method", opts.method, |c, v| c.learner.method = v);
        o.set("--horizon", "learner.horizon", opts.horizon, |c, v| c.learner.horizon = v);
        o.set("--mode", "run.mode", opts.mode, |c, v| c.run.mode = v);
        o.set("--t-cut", "run.t_cut", opts.t_cut, |c, v| c.run.t_cut = v);
        o.set("--refit-every", "run.refit_every", opts.refit_every, |c, v| c.run.refit_every = v);
        o.set("--refit-growth", "run.refit_growth", opts.refit_growth, |c, v| c.run.refit_growth = v);
        o.set("--max-samples", "run.max_samples", opts.max_samples, |c, v| c.run.max_samples = v);
    })
    .map_err(|e| CliError(e.to_string()))
}

impl CheckedOptions {
    /// The run's settings, read from the validated configuration the flags were applied to.
    pub(crate) fn of(config: &Config) -> CheckedOptions {
        let r = &config.run;
        CheckedOptions {
            method: config.learner.method,
            mode: r.mode,
            t_cut: r.t_cut(),
            refit_every: r.refit_every,
            refit_growth: r.refit_growth,
            max_samples: r.max_samples,
        }
    }
}

/// Runs the trainer until SIGINT/SIGTERM; writes each rig's report, log and last θ (in a pool
/// under names with the rig's namespace, [`rigs::rig_path`]); returns the reports, one per rig
/// (`--namespace` first, then `--pool` in order).
///
/// # Errors
/// A bad θ file, or an IPC set-up failure (e.g. another trainer already
/// publishes θ in this namespace), with a message naming the file, field or service; with the
/// files that could not be written. The rigs that ran have their files written all the same.
pub fn run_trainer(opts: &RunOptions, scenario: Scenario) -> Result<Vec<TrainerReport>, CliError> {
    let plan = setup::plan(opts, scenario)?;
    // Before any thread starts: the rigs' threads and the learning thread inherit the pinning.
    let realtime_setup =
        support::rt::apply_and_log(&support::rt::RtOptions { cpu: opts.cpu, ..support::rt::RtOptions::default() });
    let run = rigs::run_rigs(opts, &plan, realtime_setup);
    let mut failures: Vec<String> = run.failure.into_iter().map(|e| e.0).collect();
    let mut reports = Vec::new();
    for (output, ns) in run.outputs.into_iter().zip(rigs::namespaces(opts)) {
        let Some(output) = output else { continue };
        if let Err(e) = write_outputs(&rigs::RigFiles::of(opts, ns), &output.report, output.log, output.latest) {
            failures.push(e.0);
        }
        reports.push(output.report);
    }
    if failures.is_empty() {
        Ok(reports)
    } else {
        Err(CliError(failures.join("; ")))
    }
}

/// Writes the log, the report and the last θ (each attempted; the failures named together).
fn write_outputs(
    paths: &rigs::RigFiles,
    report: &TrainerReport,
    log: Option<report::LogWriter>,
    latest: Option<(u64, learner::Theta)>,
) -> Result<(), CliError> {
    let mut failures = Vec::new();
    if let (Some(path), Some((version, theta))) = (&paths.theta_out, latest) {
        use support::theta_file::ThetaJson;
        let json = serde_json::to_string_pretty(&theta.to_file(Some(version))).map_err(|e| CliError(e.to_string()))?;
        if let Err(e) = crate::cli::write_text(path, &(json + "\n")) {
            failures.push(e.0);
        }
    }
    if let Some(log) = log {
        if let Err(e) = log.finish() {
            failures.push(e.0);
        }
    }
    if let Some(path) = &paths.report {
        let text = serde_json::to_string_pretty(report).map_err(|e| CliError(format!("report: {e}")))?;
        if let Err(e) = crate::cli::write_text(path, &(text + "\n")) {
            failures.push(e.0);
        }
    }
    if failures.is_empty() {
        Ok(())
    } else {
        Err(CliError(failures.join("; ")))
    }
}

/// Whether a fit is due after `since_fit` new samples, `samples` in all: every `refit_every`
/// samples, or sooner once the dataset grew by the fraction `growth` since the last fit (at
/// least one sample; `growth` = 0 turns this off). Early on, when each sample moves θ most,
/// this refits after every sample, as the paper's θ_{t−1} at time t does, at a fraction of the
/// cost of refitting always (a fit costs about linearly in the dataset's size).
pub(crate) fn refit_due(since_fit: usize, samples: u64, refit_every: usize, growth: f64) -> bool {
    let at_last_fit = samples.saturating_sub(since_fit as u64) as f64;
    since_fit >= refit_every || (growth > 0.0 && since_fit as f64 >= (growth * at_last_fit).max(1.0))
}

pub(crate) fn signal_name(signal: i32) -> String {
    match signal {
        2 => "SIGINT".into(),
        15 => "SIGTERM".into(),
        s => format!("signal {s}"),
    }
}

pub(crate) fn stop_text(waiter: &Waiter) -> String {
    match waiter.stop_reason() {
        Some(ipc::StopReason::Signal(s)) => signal_name(s),
        Some(ipc::StopReason::Failed(e)) => format!("listener failed: {e:?}"),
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
