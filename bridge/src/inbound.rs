//! The network → this host's namespace: one thread, one iceoryx2 node, a publisher per inbound
//! topic; Zenoh's subscriber callbacks only queue what arrives.
//!
//! Each message is decoded straight into a loaned shared-memory sample and validated there
//! exactly as a reader of shared memory validates it (size, magic, layout version, kind,
//! dimensions, finiteness, θ ∈ Θ) and its sequence tracked per topic; what fails is counted
//! under its reason and the sample is returned unsent. What passes is published with the
//! original publisher's session and sequence ([`ipc::Publisher::relay`]).
//!
//! # The order of θ and its acknowledgement
//! On one host the trainer publishes θ_k before the acknowledgement of k that announces it
//! (`THETA_PUBLISHED`, `theta_version`), so the controller holds θ_k before the plant steps to
//! k + 1. Across the network the two travel on two keys from two threads, and may arrive in
//! either order; so the rig side holds an acknowledgement until the θ version it announces has
//! arrived (relayed, or refused: either way the controller will not get it from here), up to
//! [`HOLD_LIMIT`], and relays the acknowledgements in their order.

use crate::bridged::Bridged;
use crate::report::{Direction, TopicReport};
use ipc::messages::{
    expert_flags, ActionMsg, ExpertMsg, InputDims, MessageError, SequenceTracker, StateDims, StateMsg, TelemetryMsg,
    ThetaDims, ThetaMsg,
};
use ipc::wire::decode_into;
use ipc::{create_node, termination_requested, IpcNode, Namespace, PublishError, Publisher, Topic};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::sample::Sample;

/// The longest an acknowledgement waits for the θ it announces.
pub const HOLD_LIMIT: Duration = Duration::from_millis(500);
/// How often the publishers deliver their last sample to late subscribers in the namespace
/// (a controller or trainer that started after the bridge), when nothing arrives.
const UPDATE_CONNECTIONS_EVERY: Duration = Duration::from_millis(20);
/// Messages queued between Zenoh's callbacks and this thread.
pub const QUEUE: usize = 512;

/// The dimensions every inbound message must have.
#[derive(Debug, Clone, Copy)]
pub struct Dims {
    /// States.
    pub state: StateDims,
    /// Actions and advice.
    pub input: InputDims,
    /// θ.
    pub theta: ThetaDims,
}

/// One inbound topic: its publisher, tracker and counters.
struct Relay<T: Bridged> {
    publisher: Publisher<T>,
    dims: T::Dims,
    tracker: SequenceTracker,
    report: TopicReport,
}

impl<T: Bridged> Relay<T> {
    fn new(node: &IpcNode, ns: &Namespace, dims: T::Dims, key: String) -> Result<Relay<T>, String> {
        let publisher = Publisher::<T>::create(node, ns).map_err(|e| e.to_string())?;
        Ok(Relay { publisher, dims, tracker: T::tracker(), report: TopicReport::new(T::TOPIC, Direction::In, key) })
    }

    /// Decodes, validates and publishes `bytes`; `extra` may refuse the decoded message. Returns
    /// the relayed header's sequence, or `None` when refused or not sent.
    fn relay(&mut self, bytes: &[u8], extra: impl FnOnce(&T) -> Result<(), MessageError>) -> Option<u64> {
        let (dims, tracker) = (&self.dims, &self.tracker);
        let mut accepted = None;
        let sent = self.publisher.relay(|msg| {
            decode_into(bytes, msg)?;
            msg.validate(dims)?;
            msg.check_contents()?;
            extra(msg)?;
            let header = *msg.header();
            accepted = Some((header, tracker.check(header.session, header.sequence)?));
            Ok(())
        });
        match sent {
            Ok(_) | Err(PublishError::Notify(_)) => {
                let (header, continuity) = accepted?;
                self.tracker.accept(header.session, header.sequence);
                if let ipc::messages::Continuity::Gap { missed } = continuity {
                    self.report.missed = self.report.missed.saturating_add(missed);
                }
                self.report.forwarded += 1;
                Some(header.sequence)
            }
            Err(PublishError::Fill(error)) => {
                self.report.refused.add(error.refusal());
                log::warn!("{}: refused: {error}", self.report.key);
                None
            }
            Err(e) => {
                self.report.send_failed += 1;
                log::warn!("{}: not published: {e}", self.report.key);
                None
            }
        }
    }

    fn update_connections(&self) {
        if let Err(e) = self.publisher.update_connections() {
            log::warn!("{}: update_connections: {e}", self.report.key);
        }
    }
}

/// The θ version a message's bytes carry, if they are a θ message of this build with a version
/// that could be real: for the hold rule, which counts a θ refused for its contents as arrived
/// (the controller will not get it from here either), but not bytes that are no θ at all.
fn theta_version_of(bytes: &[u8]) -> Option<u64> {
    let version = ipc::wire::header_of::<ThetaMsg>(bytes)?.sequence;
    (version <= ipc::messages::MAX_THETA_VERSION).then_some(version)
}

/// An acknowledgement waiting for its θ.
struct Held {
    since: Instant,
    theta_version: u64,
    sample: Sample,
}

/// The rig side: advice and θ in.
struct RigInbound {
    expert: Relay<ExpertMsg>,
    theta: Relay<ThetaMsg>,
    held: VecDeque<Held>,
    /// The newest θ version that arrived (relayed or refused).
    newest_theta: u64,
    /// 1 + the newest θ version the controller's actions report in use; 0 until an action came.
    theta_in_use: Arc<AtomicU64>,
    /// A θ that came before any action (a restarted bridge, to which the other side resends
    /// the last θ): held until an action says which θ the controller has, at most
    /// [`HOLD_LIMIT`], so the controller is not sent one it has already.
    waiting_theta: Option<(Instant, Sample)>,
}

impl RigInbound {
    fn on_theta(&mut self, sample: Sample) {
        if self.theta_in_use.load(Ordering::Relaxed) == 0 {
            // A newer one supersedes it: the older one goes on now, the newer one waits.
            if let Some((_, older)) = self.waiting_theta.replace((Instant::now(), sample)) {
                self.relay_theta(&older.payload().to_bytes());
            }
        } else {
            // A θ held for the first action is older than this one: it goes first (an action
            // can make the θ in use known between the two, on the outbound thread).
            if let Some((_, older)) = self.waiting_theta.take() {
                self.relay_theta(&older.payload().to_bytes());
            }
            self.relay_theta(&sample.payload().to_bytes());
        }
        self.release(Instant::now());
    }

    fn relay_theta(&mut self, bytes: &[u8]) {
        // A θ the controller already has (a resend to a restarted bridge) goes no further.
        let in_use = self.theta_in_use.load(Ordering::Relaxed).checked_sub(1);
        self.theta.relay(bytes, |msg| match (msg.version(), in_use) {
            (v, Some(used)) if v == used => Err(MessageError::SequenceRepeated { what: "theta", found: v }),
            (v, Some(used)) if v < used => Err(MessageError::SequenceBackwards { what: "theta", last: used, found: v }),
            _ => Ok(()),
        });
        if let Some(v) = theta_version_of(bytes) {
            self.newest_theta = self.newest_theta.max(v);
        }
    }

    fn on_expert(&mut self, sample: Sample) {
        let bytes = sample.payload().to_bytes();
        let mut probe = ExpertMsg::zeroed();
        let waits_for = match decode_into(&bytes, &mut probe) {
            Ok(()) if probe.flags & expert_flags::THETA_PUBLISHED != 0 => probe.theta_version,
            _ => 0,
        };
        drop(bytes);
        if waits_for > self.newest_theta || !self.held.is_empty() {
            self.expert.report.held_for_theta += u64::from(waits_for > self.newest_theta);
            self.held.push_back(Held { since: Instant::now(), theta_version: waits_for, sample });
        } else {
            self.expert.relay(&sample.payload().to_bytes(), |_| Ok(()));
        }
    }

    /// Relays a waiting θ once an action came (or past the limit), then the held
    /// acknowledgements whose θ arrived, in order, and those past the limit.
    fn release(&mut self, now: Instant) {
        let known = self.theta_in_use.load(Ordering::Relaxed) > 0;
        if self.waiting_theta.as_ref().is_some_and(|(since, _)| known || now.duration_since(*since) >= HOLD_LIMIT) {
            if let Some((_, sample)) = self.waiting_theta.take() {
                self.relay_theta(&sample.payload().to_bytes());
            }
        }
        while let Some(front) = self.held.front() {
            let arrived = front.theta_version <= self.newest_theta;
            if !arrived && now.duration_since(front.since) < HOLD_LIMIT {
                break;
            }
            let held = self.held.pop_front().expect("front exists");
            if !arrived {
                self.expert.report.released_without_theta += 1;
                log::warn!("{}: acknowledgement relayed without θ {}", self.expert.report.key, held.theta_version);
            }
            self.expert.relay(&held.sample.payload().to_bytes(), |_| Ok(()));
        }
    }
}

/// The trainer side: states, actions and telemetry in.
struct TrainerInbound {
    state: Relay<StateMsg>,
    action: Relay<ActionMsg>,
    telemetry: Relay<TelemetryMsg>,
}

enum Inbound {
    Rig(Box<RigInbound>),
    Trainer(Box<TrainerInbound>),
}

/// Relays what `queue` receives (Zenoh samples of the inbound keys, tagged with their topic)
/// into `ns` until SIGINT/SIGTERM; returns the counters, one per inbound topic. `ready` is
/// called once the publishers exist.
///
/// # Errors
/// A node or publisher that cannot be created (set-up only).
pub fn run(
    ns: &Namespace,
    side: crate::route::Side,
    dims: Dims,
    keys: &crate::route::RigKeys,
    queue: &Receiver<(Topic, Sample)>,
    theta_in_use: Option<Arc<AtomicU64>>,
    ready: impl FnOnce(),
) -> Result<Vec<TopicReport>, String> {
    let (node, _) = create_node(ns, "bridge-in").map_err(|e| e.to_string())?;
    let mut inbound = match side {
        crate::route::Side::Rig => Inbound::Rig(Box::new(RigInbound {
            expert: Relay::new(&node, ns, dims.input, keys.key(Topic::Expert))?,
            theta: Relay::new(&node, ns, dims.theta, keys.key(Topic::Theta))?,
            held: VecDeque::new(),
            newest_theta: 0,
            theta_in_use: theta_in_use.unwrap_or_default(),
            waiting_theta: None,
        })),
        crate::route::Side::Trainer => Inbound::Trainer(Box::new(TrainerInbound {
            state: Relay::new(&node, ns, dims.state, keys.key(Topic::State))?,
            action: Relay::new(&node, ns, dims.input, keys.key(Topic::Action))?,
            telemetry: Relay::new(&node, ns, (), keys.key(Topic::Telemetry))?,
        })),
    };
    ready();
    let mut connected = Instant::now();
    while !termination_requested() {
        match queue.recv_timeout(UPDATE_CONNECTIONS_EVERY) {
            Ok((topic, sample)) => match &mut inbound {
                Inbound::Rig(rig) => match topic {
                    Topic::Theta => rig.on_theta(sample),
                    _ => rig.on_expert(sample),
                },
                Inbound::Trainer(t) => {
                    let bytes = sample.payload().to_bytes();
                    match topic {
                        Topic::State => t.state.relay(&bytes, |_| Ok(())),
                        Topic::Action => t.action.relay(&bytes, |_| Ok(())),
                        _ => t.telemetry.relay(&bytes, |_| Ok(())),
                    };
                }
            },
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if let Inbound::Rig(rig) = &mut inbound {
            rig.release(Instant::now());
        }
        if connected.elapsed() >= UPDATE_CONNECTIONS_EVERY {
            connected = Instant::now();
            match &inbound {
                Inbound::Rig(rig) => {
                    rig.expert.update_connections();
                    rig.theta.update_connections();
                }
                Inbound::Trainer(t) => {
                    t.state.update_connections();
                    t.action.update_connections();
                    t.telemetry.update_connections();
                }
            }
        }
    }
    // What waits is relayed before the end, as it would have been at its limit: nothing held
    // is lost by a stop.
    if let Inbound::Rig(rig) = &mut inbound {
        rig.release(Instant::now() + HOLD_LIMIT);
    }
    Ok(match inbound {
        Inbound::Rig(rig) => vec![rig.expert.report, rig.theta.report],
        Inbound::Trainer(t) => vec![t.state.report, t.action.report, t.telemetry.report],
    })
}
