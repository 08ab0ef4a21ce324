//! The rigs a `trainer run` serves, each on an IPC thread of its own: one rig, or a pool of rigs
//! of one kind (`--pool`) that share one learner.
//!
//! The start has two phases, so that the learner can begin from a θ a rig already uses: every
//! rig's thread opens its ports (on that thread: its waiters wake it on a signal) and reads its
//! θ history; then the learner starts, from the first rig's θ that has one, and each rig gets
//! its ends of it and builds its loop. The ready file comes when every rig is ready. A rig whose
//! loop ends (a signal, a failed listener) ends the run: the others are asked to stop too, so a
//! pool never goes on learning from a part of its rigs without saying so.

use super::fits::Learner;
use super::report::{LogWriter, TrainerReport};
use super::setup::{self, Plan};
use super::RunOptions;
use crate::cli::CliError;
use ipc::Namespace;
use learner::Theta;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender};

type RtSteps = Vec<support::rt::RtStep>;

/// What one rig's run leaves: its report, its log to put in place, its last θ published.
pub(super) struct RigOutput {
    pub(super) report: TrainerReport,
    pub(super) log: Option<LogWriter>,
    pub(super) latest: Option<(u64, Theta)>,
}

/// A rig's thread tells the run's thread how far it got.
enum Event {
    /// The ports are open; θ of the rig's history, when it had one.
    Opened(usize, Option<Box<Theta>>),
    /// The loop is built and runs.
    Ready,
    /// The rig's run ended (Err: it could not start, or its thread panicked).
    Done(usize, Box<Result<RigOutput, CliError>>),
}

/// The namespaces a run serves: `--namespace`, then each `--pool` entry.
pub(super) fn namespaces(opts: &RunOptions) -> Vec<&Namespace> {
    std::iter::once(&opts.namespace).chain(&opts.pool).collect()
}

/// A rig's file in a pool: `PATH` with the rig's namespace before the extension
/// (`report.json` → `report.<ns>.json`), so that each rig's report, log and θ stand apart; alone,
/// `PATH` itself, as is `-` (standard output) always.
pub(super) fn rig_path(path: &Path, ns: &Namespace, pooled: bool) -> PathBuf {
    if !pooled || support::fsutil::is_stdout(path) {
        return path.to_path_buf();
    }
    support::fsutil::tagged_path(path, ns.as_str())
}

/// Where one rig's outputs go: the run's `--log`, `--report` and `--theta-out`, each through
/// [`rig_path`].
pub(super) struct RigFiles {
    pub(super) log: Option<PathBuf>,
    pub(super) report: Option<PathBuf>,
    pub(super) theta_out: Option<PathBuf>,
}

impl RigFiles {
    pub(super) fn of(opts: &RunOptions, ns: &Namespace) -> RigFiles {
        let pooled = !opts.pool.is_empty();
        let path = |p: &Option<PathBuf>| p.as_deref().map(|p| rig_path(p, ns, pooled));
        RigFiles { log: path(&opts.log), report: path(&opts.report), theta_out: path(&opts.theta_out) }
    }
}

/// Runs every rig's loop until a signal (or one rig's end) stops them. A rig that cannot start
/// (or whose thread panics) stops the others; what every rig that ran leaves is kept.
pub(super) fn run_rigs(opts: &RunOptions, plan: &Plan, realtime_setup: RtSteps) -> RigsRun {
    let namespaces = namespaces(opts);
    let (events_tx, events) = mpsc::channel::<Event>();
    std::thread::scope(|scope| {
        let mut learner_txs = Vec::new();
        for (index, ns) in namespaces.iter().enumerate() {
            let (learner_tx, learner_rx) = mpsc::channel::<(Learner, RtSteps)>();
            learner_txs.push(learner_tx);
            let pooled_with: Vec<String> =
                namespaces.iter().filter(|other| *other != ns).map(|other| other.as_str().to_string()).collect();
            let rig_events = events_tx.clone();
            let log = RigFiles::of(opts, ns).log;
            // The loop holds θ by value (64 kB at the learner's capacities) through several frames
            // in an unoptimized build.
            let spawned = std::thread::Builder::new().name(format!("trainer-{ns}")).stack_size(16 << 20).spawn_scoped(
                scope,
                move || {
                    let run = || rig_thread(plan, ns, index, pooled_with, log.as_deref(), &rig_events, learner_rx);
                    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(run))
                        .unwrap_or_else(|_| Err(CliError(format!("{ns}: the rig's thread panicked"))));
                    let _ = rig_events.send(Event::Done(index, Box::new(result)));
                },
            );
            if let Err(e) = spawned {
                ipc::request_termination();
                let _ = events_tx
                    .send(Event::Done(index, Box::new(Err(CliError(format!("{ns}: cannot start its thread: {e}"))))));
            }
        }
        drop(events_tx);
        conduct(opts, plan, &namespaces, learner_txs, realtime_setup, &events)
    })
}

/// One rig's thread: its ports, then (once the learner exists) its loop, run to its end.
fn rig_thread(
    plan: &Plan,
    ns: &Namespace,
    index: usize,
    pooled_with: Vec<String>,
    log: Option<&Path>,
    events: &Sender<Event>,
    learner: Receiver<(Learner, RtSteps)>,
) -> Result<RigOutput, CliError> {
    let ports = setup::open_ports(plan, ns, log)?;
    let _ = events.send(Event::Opened(index, ports.history_theta.map(Box::new)));
    // No learner: the run stopped before it started (another rig could not open its ports).
    let (learner, realtime_setup) =
        learner.recv().map_err(|_| CliError(format!("{ns}: the run stopped before the learner started")))?;
    let mut rig = setup::rig_loop(plan, ns, pooled_with, ports, learner, realtime_setup)?;
    let _ = events.send(Event::Ready);
    let stop = rig.run();
    // The first rig to end ends the run.
    ipc::request_termination();
    let latest = rig.latest_theta();
    let (report, log) = rig.finish(stop);
    Ok(RigOutput { report, log, latest })
}

/// What the rigs left: the output of each rig that ran (in the order of [`namespaces`]), and
/// the first error, which ended the run or kept it from starting.
pub(super) struct RigsRun {
    pub(super) outputs: Vec<Option<RigOutput>>,
    pub(super) failure: Option<CliError>,
}

/// The run's thread: starts the learner once every rig has opened its ports, writes the ready
/// file once every rig is ready, and collects the rigs' outputs.
fn conduct(
    opts: &RunOptions,
    plan: &Plan,
    namespaces: &[&Namespace],
    learner_txs: Vec<Sender<(Learner, RtSteps)>>,
    realtime_setup: RtSteps,
    events: &Receiver<Event>,
) -> RigsRun {
    let rigs = namespaces.len();
    let mut outputs: Vec<Option<RigOutput>> = (0..rigs).map(|_| None).collect();
    let mut histories: Vec<Option<Option<Box<Theta>>>> = vec![None; rigs];
    let mut learner_txs = Some(learner_txs);
    let mut learning_thread = None;
    let (mut ready, mut ready_written) = (0, false);
    let mut failure: Option<CliError> = None;
    // Every thread ends with Done, so the channel closes once all have.
    while let Ok(event) = events.recv() {
        match event {
            Event::Opened(index, theta) => histories[index] = Some(theta),
            Event::Ready => ready += 1,
            Event::Done(index, done) => match *done {
                Ok(output) => outputs[index] = Some(output),
                Err(e) => {
                    failure.get_or_insert(e);
                    ipc::request_termination();
                    // The rigs waiting for the learner wait no longer.
                    learner_txs = None;
                }
            },
        }
        if failure.is_none() && histories.iter().all(Option::is_some) {
            if let Some(txs) = learner_txs.take() {
                let history = histories.iter().flatten().flatten().next().map(|theta| **theta);
                let mut setup = realtime_setup.clone();
                match setup::start_learner(opts, plan, history, rigs, &mut setup) {
                    Ok(shared) => {
                        learning_thread = shared.thread;
                        for (tx, learner) in txs.iter().zip(shared.rigs) {
                            let _ = tx.send((learner, setup.clone()));
                        }
                    }
                    Err(e) => {
                        failure = Some(e);
                        ipc::request_termination();
                    }
                }
            }
        }
        if failure.is_none() && ready == rigs && !ready_written {
            ready_written = true;
            if let Some(path) = &opts.ready_file {
                if let Err(e) = std::fs::write(path, b"") {
                    failure = Some(CliError(format!("--ready-file {}: {e}", path.display())));
                    ipc::request_termination();
                }
            }
        }
    }
    if let Some(thread) = learning_thread {
        thread.shut_down();
    }
    RigsRun { outputs, failure }
}

#[cfg(test)]
mod tests {
    use super::rig_path;
    use ipc::Namespace;
    use std::path::Path;

    #[test]
    fn in_a_pool_each_rigs_file_carries_its_namespace_before_the_extension_and_alone_the_path_is_kept() {
        let ns: Namespace = "rig_a".parse().unwrap();
        assert_eq!(rig_path(Path::new("out/report.json"), &ns, true), Path::new("out/report.rig_a.json"));
        assert_eq!(rig_path(Path::new("out/log"), &ns, true), Path::new("out/log.rig_a"));
        assert_eq!(rig_path(Path::new("out/report.json"), &ns, false), Path::new("out/report.json"));
        assert_eq!(rig_path(Path::new("-"), &ns, true), Path::new("-"), "standard output stays itself");
    }
}
