//! `bridge run`: the session, the threads, the ready file and the report.

use crate::bridged::Bridged;
use crate::inbound::{self, Dims};
use crate::outbound::{self, Shared};
use crate::report::{BridgeReport, TopicReport};
use crate::route::{RigKeys, Side};
use ipc::messages::{ActionMsg, ExpertMsg, InputDims, StateDims, StateMsg, TelemetryMsg, ThetaDims, ThetaMsg};
use ipc::{termination_requested, Namespace, Topic};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;
use zenoh::Wait;

/// What `bridge run` is told.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// This host's namespace.
    pub namespace: Namespace,
    /// Which host this is.
    pub side: Side,
    /// The rig's name in the keys.
    pub rig: Namespace,
    /// The dimensions of the scenario's messages.
    pub dims: Dims,
    /// The Zenoh session's configuration ([`crate::network::config`]).
    pub network: zenoh::Config,
    /// Written (empty) once every outbound topic has a subscriber on the other side.
    pub ready_file: Option<PathBuf>,
}

/// The dimensions of a scenario's messages (the same the controller and the trainer check).
pub fn dims(scenario: &model::Scenario) -> Dims {
    Dims {
        state: StateDims { n: scenario.n(), ny: scenario.model.c.nrows() },
        input: InputDims { m: scenario.m() },
        theta: ThetaDims { n_s: scenario.n_s, q: scenario.constraints.decision_dim() },
    }
}

/// The receive buffer of an outbound topic: the topic's deepest (the network may fall behind
/// by that many messages before any is overwritten).
fn buffer(topic: Topic) -> usize {
    topic.qos().subscriber_max_buffer_size
}

type Outbound = JoinHandle<Result<TopicReport, String>>;

fn spawn_outbound<T: Bridged>(
    opts: &RunOptions,
    dims: T::Dims,
    session: &zenoh::Session,
    keys: &RigKeys,
    shared: Shared,
) -> Result<Outbound, String>
where
    T::Dims: Send,
{
    let (ns, session, key) = (opts.namespace.clone(), session.clone(), keys.key(T::TOPIC));
    std::thread::Builder::new()
        .name(format!("out {}", T::TOPIC.path()))
        .spawn(move || outbound::run::<T>(&ns, dims, buffer(T::TOPIC), &session, key, &shared))
        .map_err(|e| format!("cannot start a thread: {e}"))
}

/// What a relay thread left: its report, or None with its error (or its panic) kept in
/// `first_error` unless an earlier thread's came first.
fn joined<T>(thread: JoinHandle<Result<T, String>>, what: &str, first_error: &mut Option<String>) -> Option<T> {
    match thread.join() {
        Ok(Ok(report)) => Some(report),
        Ok(Err(e)) => {
            first_error.get_or_insert(e);
            None
        }
        Err(_) => {
            first_error.get_or_insert_with(|| format!("{what} panicked"));
            None
        }
    }
}

/// Runs the bridge until SIGINT/SIGTERM and returns its report.
///
/// # Errors
/// The Zenoh session, a node, port or thread that cannot be made; a thread's set-up failure.
pub fn run(opts: &RunOptions) -> Result<BridgeReport, String> {
    let session =
        zenoh::open(opts.network.clone()).wait().map_err(|e| format!("cannot open the Zenoh session: {e}"))?;
    let keys = RigKeys::new(opts.rig.clone());
    let theta_in_use = (opts.side == Side::Rig).then(|| Arc::new(AtomicU64::new(0)));

    // Inbound first: a subscriber per key, whose callback only queues (Zenoh's threads must not
    // wait on ours); a full queue drops and counts.
    let (tx, rx) = mpsc::sync_channel(inbound::QUEUE);
    let mut subscribers = Vec::new();
    let mut queue_full = Vec::new();
    for &topic in opts.side.inbound() {
        let dropped = Arc::new(AtomicU64::new(0));
        let (tx, counter) = (tx.clone(), Arc::clone(&dropped));
        let subscriber = session
            .declare_subscriber(keys.key(topic))
            .callback(move |sample| {
                if tx.try_send((topic, sample)).is_err() {
                    counter.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| format!("Zenoh subscriber on {}: {e}", keys.key(topic)))?;
        subscribers.push(subscriber);
        queue_full.push((topic, dropped));
    }
    drop(tx);
    let (ready_tx, ready_rx) = mpsc::channel();
    let inbound_thread = {
        let (ns, side, dims, keys, in_use) =
            (opts.namespace.clone(), opts.side, opts.dims, keys.clone(), theta_in_use.clone());
        std::thread::Builder::new()
            .name("in".into())
            .spawn(move || {
                inbound::run(&ns, side, dims, &keys, &rx, in_use, || {
                    let _ = ready_tx.send(());
                })
            })
            .map_err(|e| format!("cannot start a thread: {e}"))?
    };

    let mut outbound = Vec::new();
    let mut matched = Vec::new();
    for &topic in opts.side.outbound() {
        let flag = Arc::new(AtomicBool::new(false));
        let shared = Shared {
            matched: Arc::clone(&flag),
            theta_in_use: theta_in_use.clone().filter(|_| topic == Topic::Action),
        };
        let d = opts.dims;
        outbound.push(match topic {
            Topic::State => spawn_outbound::<StateMsg>(opts, d.state, &session, &keys, shared)?,
            Topic::Action => spawn_outbound::<ActionMsg>(opts, d.input, &session, &keys, shared)?,
            Topic::Expert => spawn_outbound::<ExpertMsg>(opts, d.input, &session, &keys, shared)?,
            Topic::Theta => spawn_outbound::<ThetaMsg>(opts, d.theta, &session, &keys, shared)?,
            Topic::Telemetry => spawn_outbound::<TelemetryMsg>(opts, (), &session, &keys, shared)?,
        });
        matched.push(flag);
    }

    let set_up = ready_rx.recv().is_ok();
    let mut reported_ready = false;
    log::info!("bridge {} ({}) of rig {} on Zenoh {}", opts.namespace, opts.side.as_str(), keys.rig(), session.zid());
    while set_up && !termination_requested() && !outbound.iter().any(JoinHandle::is_finished) {
        if !reported_ready && matched.iter().all(|f| f.load(Ordering::Acquire)) {
            reported_ready = true;
            log::info!("every outbound topic has a subscriber on the other side");
            if let Some(path) = &opts.ready_file {
                std::fs::write(path, b"").map_err(|e| format!("--ready-file {}: {e}", path.display()))?;
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // A thread that ended by itself failed at set-up: stop the others and say why.
    if !termination_requested() {
        ipc::request_termination();
    }
    let mut topics = Vec::new();
    let mut first_error = None;
    for thread in outbound {
        topics.extend(joined(thread, "an outbound thread", &mut first_error));
    }
    topics.extend(joined(inbound_thread, "the inbound thread", &mut first_error).into_iter().flatten());
    if let Some(e) = first_error {
        return Err(e);
    }
    drop(subscribers);
    for (topic, dropped) in queue_full {
        if let Some(report) = topics.iter_mut().find(|t| t.topic == topic.path()) {
            report.queue_full = dropped.load(Ordering::Relaxed);
        }
    }
    let stop_reason = match ipc::termination_signal() {
        Some(2) => "SIGINT".to_string(),
        Some(15) => "SIGTERM".to_string(),
        Some(signal) => format!("signal {signal}"),
        None => "the namespace's services closed".to_string(),
    };
    let zenoh_id = session.zid().to_string();
    if let Err(e) = session.close().wait() {
        log::warn!("closing the Zenoh session: {e}");
    }
    Ok(BridgeReport {
        namespace: opts.namespace.to_string(),
        rig: keys.rig().to_string(),
        side: opts.side,
        zenoh_id,
        topics,
        stop_reason,
    })
}
