//! `trainer push THETA.json --namespace NS [--version V]`: publishes a θ file to a running
//! system (issue 7.2).
//!
//! 1. The file is validated first ([`Theta::read_json_file`]: JSON form, finite numbers,
//!    symmetric θ_uu ⪰ I) and its dimensions checked against the configured plant; a bad file
//!    is refused with a message naming it, before any IPC is opened, so nothing is published.
//! 2. The current θ version is read (bounded wait, ~200 ms): the θ topic's history sample when a
//!    θ publisher is alive, and the `theta_version` of the controller's actions and the trainer's
//!    acknowledgements, whichever is largest. A `--version` above
//!    [`MAX_THETA_VERSION`] is refused before anything is opened: no θ could follow it.
//! 3. θ is published with version max(V, current + 1), then `update_connections()` is called
//!    for ~200 ms so a late subscriber gets it, and the command prints `{"version": v}`.
//! 4. When nobody subscribes to θ (no controller and no trainer runs in the namespace,
//!    a mistyped `--namespace` say), it says so on stderr and exits with
//!    [`EXIT_NOBODY_SUBSCRIBES`] instead of pretending θ was delivered.
//!
//! The θ topic allows two publishers (`ipc::Topic::qos`): a running `trainer run` and
//! one `push`. A running trainer watches the topic and continues its versions above a pushed
//! one, so its next θ still reaches the controller (whose versions only go up). History dies
//! with the publisher: a controller started after `push` exits does not get the pushed θ from
//! it (it gets the trainer's current one).

use crate::cli::{check_theta_dims, CliError};
use ipc::{create_node, Namespace, Publisher, Subscriber};
use ipc::{
    messages::ActionMsg, messages::ExpertMsg, messages::InputDims, messages::SequenceTracker, messages::ThetaDims,
    messages::ThetaMsg, messages::MAX_THETA_VERSION,
};
use learner::Theta;
use model::Scenario;
use std::path::Path;
use std::time::{Duration, Instant};
use support::ThetaJson;

/// How long `push` looks for the current version, and then keeps delivering.
const WAIT: Duration = Duration::from_millis(200);

/// What `trainer push` reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct PushReport {
    /// The version published.
    pub version: u64,
    /// Subscribers of the θ topic when `push` ended, its own not counted (a controller, a
    /// running trainer); 0: nobody received θ ([`nobody_subscribes`]). Not printed: the exit
    /// status tells it, and the printed line stays `{"version": v}`.
    #[serde(skip)]
    pub subscribers: usize,
}

/// The exit status of `trainer push` when θ was published but nobody subscribes to it.
pub const EXIT_NOBODY_SUBSCRIBES: u8 = 3;

/// The warning for a push that reached nobody: no controller (nor trainer) runs in `namespace`.
pub fn nobody_subscribes(namespace: &Namespace, version: u64) -> String {
    format!(
        "namespace {namespace}: nobody subscribes to theta (no controller and no trainer runs in this namespace): \
         version {version} was published but reached no one; start the system first, or check --namespace"
    )
}

/// Subscribers of the θ topic besides this push, after dropping this push's own readers (the
/// version look-up's subscribers are on the same topics and must not count as an audience).
fn theta_audience<R>(publisher: &Publisher<ThetaMsg>, own_readers: R) -> usize {
    drop(own_readers);
    publisher.subscriber_count()
}

/// Runs `trainer push`.
///
/// # Errors
/// A bad θ file (naming it and what is wrong; nothing is published), a bad configuration, or
/// an IPC failure (e.g. a running trainer owns the θ topic).
pub fn run_push(
    theta_path: &Path,
    namespace: &Namespace,
    config: Option<&Path>,
    horizon: Option<usize>,
    min_version: Option<u64>,
) -> Result<PushReport, CliError> {
    if let Some(v) = min_version.filter(|&v| v > MAX_THETA_VERSION) {
        return Err(CliError(format!(
            "--version {v} is above the largest theta version, {MAX_THETA_VERSION}: no later theta could follow \
             it, so learning would stop; nothing published"
        )));
    }
    let theta = Theta::read_json_file(theta_path).map_err(|e| CliError(e.to_string()))?;
    let scenario =
        Scenario::load_with(config, |o| o.set("--horizon", "learner.horizon", horizon, |c, v| c.learner.horizon = v))
            .map_err(|e| CliError(e.to_string()))?;
    let (n_s, m, q) = (scenario.n_s, scenario.m(), scenario.constraints.decision_dim());
    check_theta_dims(&theta, theta_path, n_s, q).map_err(|e| CliError(format!("{}; nothing published", e.0)))?;
    let ipc = |e: &dyn std::fmt::Display| CliError(format!("namespace {namespace}: {e}"));
    let (node, _) = create_node(namespace, "trainer-push").map_err(|e| ipc(&e))?;
    let mut thetas =
        Subscriber::<ThetaMsg>::create(&node, namespace, 4, ThetaDims { n_s, q }, SequenceTracker::strict("theta"))
            .map_err(|e| ipc(&e))?;
    let mut actions = Subscriber::<ActionMsg>::create(
        &node,
        namespace,
        4,
        InputDims { m },
        SequenceTracker::allowing_restarts("action"),
    )
    .map_err(|e| ipc(&e))?;
    let mut experts = Subscriber::<ExpertMsg>::create(
        &node,
        namespace,
        4,
        InputDims { m },
        SequenceTracker::allowing_restarts("expert"),
    )
    .map_err(|e| ipc(&e))?;
    let mut current = 0u64;
    let start = Instant::now();
    while start.elapsed() < WAIT {
        if let Ok(Some(t)) = thetas.latest() {
            current = current.max(t.version());
        }
        if let Ok(Some(a)) = actions.latest() {
            current = current.max(a.theta_version);
        }
        if let Ok(Some(e)) = experts.latest() {
            current = current.max(e.theta_version);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let version = min_version.unwrap_or(0).max(current.saturating_add(1));
    if version > MAX_THETA_VERSION {
        return Err(CliError(format!(
            "namespace {namespace}: the theta version in use is {current}, the largest there is; nothing published"
        )));
    }
    let publisher = Publisher::<ThetaMsg>::create(&node, namespace).map_err(|e| {
        CliError(format!(
            "namespace {namespace}: cannot publish theta: {e}. The theta topic takes two publishers (a running \
             trainer and one push): is another push running? Nothing published"
        ))
    })?;
    publisher
        .publish(version, |msg| {
            msg.write_theta(&theta);
            msg.trained_through_k = 0;
            Ok(())
        })
        .map_err(|e| ipc(&e))?;
    log::info!("{}: published as theta version {version}", theta_path.display());
    let start = Instant::now();
    while start.elapsed() < WAIT {
        if let Err(e) = publisher.update_connections() {
            log::warn!("update_connections: {e}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let subscribers = theta_audience(&publisher, (thetas, actions, experts));
    Ok(PushReport { version, subscribers })
}
