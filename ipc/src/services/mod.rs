//! iceoryx2 services of a running mimic system.
//!
//! # Services
//! Every name starts with a user-given, validated [`Namespace`] `<ns>`, so two systems on one
//! machine (and every test) keep apart; /dev/shm and /tmp/iceoryx2 are shared by the machine.
//!
//! | service                     | payload                                    | publisher  | subscribers          |
//! |-----------------------------|--------------------------------------------|------------|----------------------|
//! | `<ns>/plant/state`          | [`StateMsg`]    | plant_sim  | controller, trainer  |
//! | `<ns>/controller/action`    | [`ActionMsg`]  | controller | plant_sim, trainer   |
//! | `<ns>/trainer/expert`       | [`ExpertMsg`]  | trainer    | plant_sim            |
//! | `<ns>/trainer/theta`        | [`ThetaMsg`]    | trainer    | controller           |
//! | `<ns>/controller/telemetry` | [`TelemetryMsg`] | controller | launcher, monitors |
//!
//! Each has an event service `<name>/event` on which its [`Publisher`] notifies after every send,
//! so a reader can sleep in a [`Waiter`] instead of spinning.
//!
//! # Who creates what
//! Processes may start in any order, so every process uses `open_or_create` with the *same* QoS,
//! taken from one place ([`Topic::qos`]); the first one creates the service, the others open it.
//! iceoryx2 opens an existing service when it offers *at least* what is requested; mimic then
//! checks that it has *exactly* the topic's settings (publishers, subscribers, nodes, history,
//! buffers, overflow; listeners, notifiers and event ids of the event service), so a service that
//! another process created first with looser settings (room for a second state publisher, say) is
//! refused with [`IpcError::ForeignSettings`] naming the setting. Another message layout iceoryx2
//! refuses itself (it compares type name, size and alignment; the header's
//! [`LAYOUT_VERSION`](crate::messages::LAYOUT_VERSION) catches the rest). Either way the process
//! fails at start with a clear error instead of misreading memory or sharing a topic.
//!
//! # Late joiners
//! Every topic keeps a history of 1 sample. A subscriber created after a sample was sent
//! receives that sample only when the publisher next sends or calls
//! [`Publisher::update_connections`]; history dies with the publisher. So the trainer calls
//! `update_connections()` on its θ publisher periodically (say every 100 ms) and the plant does so
//! on its state publisher while it waits in lockstep: a controller started late or restarted
//! then gets the current θ and the pending state at once.
//!
//! # Start-up hygiene
//! [`create_node`] removes the resources of dead nodes (processes killed with SIGKILL) before
//! anything else, explicitly rather than relying on the iceoryx2 default, and reports how many it
//! cleaned. It also installs the SIGINT/SIGTERM flag read by [`termination_requested`]. Before
//! that it refuses to start when a directory iceoryx2 keeps its files in belongs to another user
//! or is open to others without the sticky bit ([`dirs`]: such a user could delete this system's
//! files and cut its processes off), and a node creation that fails leaves no details file.
//!
//! # Permissions
//! iceoryx2 0.10 has no configuration for segment permissions: they are compile-time constants in
//! `iceoryx2-cal`. Without its `dev_permissions` feature (which we do not enable) every service
//! and node segment is created owner-only (`0600` shared memory, `0700`/`0750` directories,
//! owner-only Unix sockets for events; with the `futex-event` feature, futexes inside such
//! segments). The one exception is
//! iceoryx2's global node-id counter segment (`GlobalManagementSegment`, one `AtomicU32` in
//! `/dev/shm/<prefix>…global_mgmt`), created world read-write by design (`enable_global_access(true)`, no option to change it);
//! another user could reset the counter and make node ids collide. [`create_node`] therefore
//! narrows that one file to `0600` when this user owns it ([`restrict_global_segment`]): iceoryx2's
//! root directory (`/tmp/iceoryx2`, `0750`) already keeps other users out of the domain, so no
//! legitimate reader loses access. [`owner_only_segments`] checks the segments at run time.
//!
//! # Tick safety
//! [`Publisher::publish`], [`Subscriber::latest`], [`Subscriber::oldest`], [`Waiter::wait`] and
//! [`termination_requested`] allocate nothing in steady state and make no system call other than
//! the IPC's own (the event's socket send and receive, or `futex` wake and wait with the
//! `futex-event` feature); `ipc/benches/ipc_latency.rs` counts
//! allocations to check. Everything that creates nodes, services or ports allocates and is for
//! set-up only.

pub mod dirs;
mod endpoints;
#[cfg(feature = "futex-event")]
pub mod futex_event;
mod signal;
mod wait;

pub use endpoints::{PublishError, Publisher, ReceiveFailure, Received, Subscriber};
pub use signal::{request_termination, termination_requested, termination_signal};
pub use wait::{StopReason, Waiter, Wake, SLEEP_SLICE};

use crate::messages::{ActionMsg, ExpertMsg, Message, StateMsg, TelemetryMsg, ThetaMsg};
use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::prelude::{NodeName, ServiceName, SignalHandlingMode};
use std::fmt;

/// The iceoryx2 service variant used everywhere: iceoryx2's own inter-process service with
/// single-threaded ports (Publisher/Subscriber are not `Send`; use one thread per node), so any
/// iceoryx2 client in the same namespace (Rust, C, C++, Python) can subscribe, publish and wait
/// on the events.
#[cfg(not(feature = "futex-event"))]
pub type IpcService = iceoryx2::service::ipc::Service;

/// The iceoryx2 service variant used everywhere: `ipc::Service` but for its event trigger, a
/// futex (`futex_event`), which wakes a listener sooner; clients built on iceoryx2's own
/// `ipc::Service` then cannot use this system's events (see `futex_event`).
#[cfg(feature = "futex-event")]
pub type IpcService = futex_event::MimicService;

/// An iceoryx2 node of a mimic process.
pub type IpcNode = Node<IpcService>;

/// Longest namespace accepted: service names are limited to 255 bytes and node names to 128.
pub const MAX_NAMESPACE_LEN: usize = 64;

/// Why a namespace was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NamespaceError {
    /// The namespace is empty.
    #[error("the IPC namespace is empty; give a name such as \"mimic\" or \"lab-1\"")]
    Empty,
    /// The namespace is longer than [`MAX_NAMESPACE_LEN`] bytes.
    #[error("the IPC namespace is {len} bytes long; at most {MAX_NAMESPACE_LEN} are allowed")]
    TooLong {
        /// Its length in bytes.
        len: usize,
    },
    /// A character outside `[A-Za-z0-9._-]`, or a first character that is not a letter or digit.
    #[error(
        "the IPC namespace has {found:?} at position {index}; use letters, digits, '.', '_' and '-', starting with a letter or digit"
    )]
    InvalidCharacter {
        /// The character.
        found: char,
        /// Its position (in characters).
        index: usize,
    },
}

/// The namespace of every process started by hand without `--namespace`.
pub const DEFAULT_NAMESPACE: &str = "mimic";

/// A validated namespace prefix: 1 to [`MAX_NAMESPACE_LEN`] characters from `[A-Za-z0-9._-]`,
/// starting with a letter or digit. No `/`, so `<ns>/plant/state` of one system can never be
/// another system's name.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Namespace(String);

impl Namespace {
    /// Validates `name`.
    ///
    /// # Errors
    /// A [`NamespaceError`] naming the problem.
    pub fn new(name: &str) -> Result<Namespace, NamespaceError> {
        if name.is_empty() {
            return Err(NamespaceError::Empty);
        }
        if name.len() > MAX_NAMESPACE_LEN {
            return Err(NamespaceError::TooLong { len: name.len() });
        }
        for (index, found) in name.chars().enumerate() {
            let ok = found.is_ascii_alphanumeric() || (index > 0 && matches!(found, '.' | '_' | '-'));
            if !ok {
                return Err(NamespaceError::InvalidCharacter { found, index });
            }
        }
        Ok(Namespace(name.to_string()))
    }

    /// A namespace unique to this process and moment, `<prefix>-<pid>-<nanos>`, for tests and
    /// benchmarks.
    ///
    /// # Errors
    /// As [`Namespace::new`], if `prefix` is not valid.
    pub fn unique(prefix: &str) -> Result<Namespace, NamespaceError> {
        use std::sync::atomic::{AtomicU32, Ordering};
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        Namespace::new(&format!("{prefix}-{}-{nanos}-{n}", std::process::id()))
    }

    /// The namespace text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The full service name of a topic, `<ns>/<topic path>`.
    pub fn service_name(&self, topic: Topic) -> String {
        format!("{}/{}", self.0, topic.path())
    }

    /// The full name of a topic's event service, `<ns>/<topic path>/event`.
    pub fn event_service_name(&self, topic: Topic) -> String {
        format!("{}/{}/event", self.0, topic.path())
    }
}

impl fmt::Display for Namespace {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::str::FromStr for Namespace {
    type Err = NamespaceError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Namespace::new(s)
    }
}

/// The services of a mimic system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// `plant/state`: [`StateMsg`].
    State,
    /// `controller/action`: [`ActionMsg`].
    Action,
    /// `trainer/expert`: [`ExpertMsg`].
    Expert,
    /// `trainer/theta`: [`ThetaMsg`].
    Theta,
    /// `controller/telemetry`: [`TelemetryMsg`].
    Telemetry,
}

/// The QoS of a publish-subscribe service and its event service. Identical in every process
/// (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples kept for late subscribers.
    pub history_size: usize,
    /// Largest receive buffer a subscriber may ask for.
    pub subscriber_max_buffer_size: usize,
    /// Samples a subscriber may hold at once ([`Subscriber::latest`] needs 2).
    pub subscriber_max_borrowed_samples: usize,
    /// Publishers: 1, so a second plant (or controller, trainer) in the same namespace fails at
    /// start instead of interleaving samples.
    pub max_publishers: usize,
    /// Subscribers.
    pub max_subscribers: usize,
    /// Nodes (processes) that may open the service.
    pub max_nodes: usize,
    /// Notifiers on the event service.
    pub max_notifiers: usize,
    /// Listeners on the event service.
    pub max_listeners: usize,
    /// Largest event id the event service carries (a notifier sends the payload's message kind).
    pub event_id_max_value: usize,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 5] = [Topic::State, Topic::Action, Topic::Expert, Topic::Theta, Topic::Telemetry];

    /// The service path below the namespace.
    pub const fn path(self) -> &'static str {
        match self {
            Topic::State => "plant/state",
            Topic::Action => "controller/action",
            Topic::Expert => "trainer/expert",
            Topic::Theta => "trainer/theta",
            Topic::Telemetry => "controller/telemetry",
        }
    }

    /// The QoS. Safe overflow is always on: a publisher never blocks on a slow reader, the
    /// oldest unread sample is overwritten instead (and the reader sees a sequence gap).
    pub const fn qos(self) -> Qos {
        let common = Qos {
            history_size: 1,
            subscriber_max_buffer_size: 16,
            subscriber_max_borrowed_samples: 4,
            max_publishers: 1,
            max_subscribers: 8,
            max_nodes: 16,
            max_notifiers: 4,
            max_listeners: 8,
            // iceoryx2's default, set explicitly so that an iceoryx2 configuration file with
            // another default cannot make two mimic processes disagree.
            event_id_max_value: 255,
        };
        match self {
            // The trainer keeps every state for its dataset: allow a deep buffer.
            Topic::State => Qos { subscriber_max_buffer_size: 256, ..common },
            Topic::Action | Topic::Expert => Qos { subscriber_max_buffer_size: 64, ..common },
            // Two publishers: the running trainer and a `trainer push` of a θ file.
            Topic::Theta => Qos { subscriber_max_buffer_size: 8, max_publishers: 2, ..common },
            Topic::Telemetry => common,
        }
    }
}

/// The topic a payload type travels on.
pub trait TopicMessage: Message {
    /// The topic.
    const TOPIC: Topic;
}
impl TopicMessage for StateMsg {
    const TOPIC: Topic = Topic::State;
}
impl TopicMessage for ActionMsg {
    const TOPIC: Topic = Topic::Action;
}
impl TopicMessage for ExpertMsg {
    const TOPIC: Topic = Topic::Expert;
}
impl TopicMessage for ThetaMsg {
    const TOPIC: Topic = Topic::Theta;
}
impl TopicMessage for TelemetryMsg {
    const TOPIC: Topic = Topic::Telemetry;
}

/// Set-up failures (node, service and port creation). They allocate; none occurs in a tick.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The namespace is not valid.
    #[error(transparent)]
    Namespace(#[from] NamespaceError),
    /// A node or service name was refused by iceoryx2.
    #[error("invalid iceoryx2 name {name:?}: {detail}")]
    Name {
        /// The name.
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The node could not be created.
    #[error("cannot create iceoryx2 node {name:?}: {detail}")]
    Node {
        /// The node name.
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// A service could not be opened or created.
    #[error("cannot open or create service {service:?}: {detail}{hint}")]
    Service {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        detail: String,
        /// A hint for the common causes, or empty.
        hint: &'static str,
    },
    /// An existing service's settings differ from the ones mimic creates it with: another
    /// process (another program, or mimic built from another revision) created it, and opening
    /// it anyway could let that process in (a second publisher, say).
    #[error(
        "service {service:?} has {field} = {found}; mimic needs exactly {needs}: another process created it with \
         other settings; stop that process or use another --namespace"
    )]
    ForeignSettings {
        /// The service name.
        service: String,
        /// The setting, as iceoryx2's static configuration names it.
        field: &'static str,
        /// What the existing service has.
        found: String,
        /// What mimic creates it with.
        needs: String,
    },
    /// A directory iceoryx2 keeps its files in is not safe to use ([`dirs`]).
    #[error("{}: {detail}", path.display())]
    UnsafeDirectory {
        /// The directory (or link).
        path: std::path::PathBuf,
        /// Its owner and mode, why it is unsafe and the fix.
        detail: String,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("cannot create a {port} on {service:?}: {detail}{hint}")]
    Port {
        /// The service name.
        service: String,
        /// Which kind of port.
        port: &'static str,
        /// iceoryx2's reason.
        detail: String,
        /// A hint for the common causes, or empty.
        hint: &'static str,
    },
}

/// How long [`create_node`] waits for another process that is cleaning the same dead node.
pub const DEAD_NODE_CLEANUP_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(500);

/// What [`create_node`] did at start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeStartReport {
    /// Dead nodes whose stale resources were removed.
    pub dead_nodes_cleaned: u64,
    /// Dead nodes that could not be cleaned (permissions, or another process is cleaning them).
    pub dead_nodes_failed: u64,
}

/// Where iceoryx2 0.10 looks for its configuration file, in its order: `config/iceoryx2.toml`
/// below the working directory, `~/.config/iceoryx2/iceoryx2.toml`, `/etc/iceoryx2/iceoryx2.toml`.
fn iceoryx2_config_files() -> Vec<std::path::PathBuf> {
    let mut files = vec![std::path::PathBuf::from("config/iceoryx2.toml")];
    if let Some(home) = std::env::var_os("HOME") {
        files.push(std::path::Path::new(&home).join(".config/iceoryx2/iceoryx2.toml"));
    }
    files.push(std::path::PathBuf::from("/etc/iceoryx2/iceoryx2.toml"));
    files
}

/// The iceoryx2 configuration mimic uses: iceoryx2's global one when one of its configuration
/// files exists (iceoryx2 loads it and reports a broken one), its defaults otherwise (without
/// asking iceoryx2, which would warn in every process's log that no file was loaded); with
/// dead-node cleanup on node destruction switched on explicitly. Cleanup on creation is
/// switched off here because [`create_node`] does it itself and reports the count.
pub fn config() -> Config {
    let mut config = if iceoryx2_config_files().iter().any(|f| f.exists()) {
        Config::global_config().clone()
    } else {
        Config::default()
    };
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = true;
    config.global.service.cleanup_dead_nodes_on_open = true;
    config
}

/// Creates the node `<ns>/<role>` with mimic's iceoryx2 configuration ([`config`]); see
/// [`create_node_with_config`].
///
/// # Errors
/// As [`create_node_with_config`].
pub fn create_node(ns: &Namespace, role: &str) -> Result<(IpcNode, NodeStartReport), IpcError> {
    create_node_with_config(ns, role, &config())
}

/// Serializes node creation in this process, so that what a failed attempt left in iceoryx2's
/// node directory is known to be its own ([`dirs::remove_failed_node_details`]).
static NODE_CREATION: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Creates the node `<ns>/<role>` (role: `plant`, `controller`, `trainer`, …) with the iceoryx2
/// configuration `config` (its root directory, say), after checking that the directories
/// iceoryx2 uses are safe ([`dirs::check_ipc_directories`]); then removes the stale resources of
/// every dead node on the machine (processes killed without cleaning up; iceoryx2 would do it by
/// default, here it is explicit and counted), and installs the SIGINT/SIGTERM flag read by
/// [`termination_requested`]. A creation that fails leaves no node details behind.
///
/// Set-up only (allocates).
///
/// # Errors
/// [`IpcError::UnsafeDirectory`] if a directory iceoryx2 uses belongs to another user or is
/// open to others, [`IpcError::Name`] if the node name is refused, [`IpcError::Node`] if
/// iceoryx2 cannot create the node (permissions on /tmp/iceoryx2 or /dev/shm, usually).
pub fn create_node_with_config(
    ns: &Namespace,
    role: &str,
    config: &Config,
) -> Result<(IpcNode, NodeStartReport), IpcError> {
    let name = format!("{ns}/{role}");
    let node_name =
        NodeName::new(&name).map_err(|e| IpcError::Name { name: name.clone(), detail: format!("{e:?}") })?;
    dirs::check_ipc_directories(config)?;
    let node = {
        let _serialized = NODE_CREATION.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let before = dirs::node_dir_entries(config);
        NodeBuilder::new()
            .name(&node_name)
            .config(config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<IpcService>()
            .map_err(|e| {
                let removed = dirs::remove_failed_node_details(config, &before);
                let cleaned = if removed > 0 { " (the details file it left was removed)" } else { "" };
                IpcError::Node { name: name.clone(), detail: format!("{e}{cleaned}") }
            })?
    };
    // Again, now that iceoryx2 has made what was missing: a directory that another user created
    // in between is caught here (the node is dropped, which removes its files).
    dirs::check_ipc_directories(config)?;
    // Blocking (bounded): if another process is cleaning the same dead node right now, wait for
    // it, so that when this returns no dead node's resources are left (a killed process's
    // publisher slot is free again).
    let cleanup = node.blocking_cleanup_dead_nodes(DEAD_NODE_CLEANUP_TIMEOUT);
    if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
        log::info!(
            "node {name}: removed stale resources of {} dead node(s), {} could not be cleaned",
            cleanup.cleanups,
            cleanup.failed_cleanups
        );
    }
    restrict_global_segment();
    signal::install(&node);
    Ok((node, NodeStartReport { dead_nodes_cleaned: cleanup.cleanups, dead_nodes_failed: cleanup.failed_cleanups }))
}

/// Whether a node's process lives, as iceoryx2 sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeLiveness {
    /// The process is alive.
    Alive,
    /// The process died without cleaning up; the next [`create_node`] removes its resources.
    Dead,
    /// This process may not inspect it (another user's node).
    Inaccessible,
    /// Inconsistent resources.
    Undefined,
}

/// A node listed by [`list_nodes`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// Its name (`<ns>/<role>`), when readable.
    pub name: Option<String>,
    /// Its process id, when readable.
    pub pid: Option<i32>,
    /// Alive or dead.
    pub liveness: NodeLiveness,
}

/// The iceoryx2 nodes on the machine whose name starts with `<ns>/` (all nodes for `None`).
/// For diagnostics (is a controller running in this namespace?) and tests; set-up only.
///
/// # Errors
/// iceoryx2's listing failure, as text.
pub fn list_nodes(ns: Option<&Namespace>) -> Result<Vec<NodeInfo>, String> {
    use iceoryx2::node::{NodeState, NodeView};
    use iceoryx2::prelude::CallbackProgression;
    let prefix = ns.map(|ns| format!("{ns}/"));
    let mut nodes = Vec::new();
    Node::<IpcService>::list(&config(), |state| {
        let (details, liveness) = match &state {
            NodeState::Alive(view) => (view.details().clone(), NodeLiveness::Alive),
            NodeState::Dead(view) => (view.details().clone(), NodeLiveness::Dead),
            NodeState::Inaccessible(_) => (None, NodeLiveness::Inaccessible),
            NodeState::Undefined(_) => (None, NodeLiveness::Undefined),
        };
        let name = details.as_ref().map(|d| d.name().as_str().to_string());
        let pid = details.as_ref().map(|d| d.process_id().value());
        let wanted = match (&prefix, &name) {
            (None, _) => true,
            (Some(p), Some(n)) => n.starts_with(p.as_str()),
            (Some(_), None) => false,
        };
        if wanted {
            nodes.push(NodeInfo { name, pid, liveness });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| e.to_string())?;
    Ok(nodes)
}

/// Narrows iceoryx2's world-writable global management segment (see the module docs,
/// "Permissions") to owner read-write, if this user owns it and it is wider. The one place where
/// mimic sets a permission. Set-up only; a failure is logged, never fatal (the segment then stays
/// as iceoryx2 made it).
pub fn restrict_global_segment() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let config = config();
    let prefix = config.global.prefix.as_str().to_string();
    let suffix = config.global.node.global_mgmt_suffix.as_str().to_string();
    // SAFETY: geteuid has no preconditions and cannot fail.
    let euid = unsafe { libc::geteuid() };
    let Ok(entries) = std::fs::read_dir("/dev/shm") else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !(name.starts_with(&prefix) && name.ends_with(&suffix)) {
            continue;
        }
        let Ok(meta) = entry.metadata() else { continue };
        if meta.uid() != euid || meta.permissions().mode() & 0o077 == 0 {
            continue;
        }
        match std::fs::set_permissions(entry.path(), std::fs::Permissions::from_mode(0o600)) {
            Ok(()) => log::debug!("{}: narrowed to 0600", entry.path().display()),
            Err(e) => log::warn!("{}: cannot narrow to 0600: {e}", entry.path().display()),
        }
    }
}

/// Checks that no file in `dir` (normally `/dev/shm`) whose name contains `marker` is
/// accessible by group or others; returns the offending paths with their modes. Diagnostics
/// and tests only (allocates, reads the directory).
pub fn owner_only_segments(dir: &std::path::Path, marker: &str) -> std::io::Result<Vec<(String, u32)>> {
    use std::os::unix::fs::PermissionsExt;
    let mut offending = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.contains(marker) {
            continue;
        }
        let Ok(meta) = entry.metadata() else { continue };
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            offending.push((name, mode));
        }
    }
    Ok(offending)
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::Name { name: name.to_string(), detail: e.to_string() })
}

fn hint_for(detail: &str) -> &'static str {
    if detail.contains("IncompatibleTypes") {
        " (the service carries another payload type: another program created it, or a mimic process built from \
         another revision; stop it or use another --namespace)"
    } else if detail.contains("DoesNotSupport") || detail.contains("IncompatibleOverflow") {
        " (another process created the service with other QoS: build all processes from one revision)"
    } else if detail.contains("ExceedsMaxSupportedPublishers") || detail.contains("ExceedsMaxNumberOfNodes") {
        " (is another system running in the same namespace? give each one its own namespace)"
    } else if detail.contains("InsufficientPermissions") {
        " (segments are owner-only: run all processes as the same user)"
    } else {
        ""
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn namespaces_are_validated_with_clear_errors() {
        assert!(Namespace::new("mimic").is_ok());
        assert!(Namespace::new("lab-1.run_2").is_ok());
        assert_eq!(Namespace::new(""), Err(NamespaceError::Empty));
        assert_eq!(Namespace::new("a/b"), Err(NamespaceError::InvalidCharacter { found: '/', index: 1 }));
        assert_eq!(Namespace::new("-x"), Err(NamespaceError::InvalidCharacter { found: '-', index: 0 }));
        assert_eq!(Namespace::new("héli"), Err(NamespaceError::InvalidCharacter { found: 'é', index: 1 }));
        assert_eq!(Namespace::new(&"x".repeat(65)), Err(NamespaceError::TooLong { len: 65 }));
        assert!(Namespace::new(&"x".repeat(64)).is_ok());
        let err = Namespace::new("a b").unwrap_err().to_string();
        assert!(err.contains("' '") && err.contains("position 1"), "{err}");
    }

    #[test]
    fn service_names_follow_the_layout() {
        let ns = Namespace::new("lab").unwrap();
        let names: Vec<String> = Topic::ALL.iter().map(|&t| ns.service_name(t)).collect();
        assert_eq!(
            names,
            [
                "lab/plant/state",
                "lab/controller/action",
                "lab/trainer/expert",
                "lab/trainer/theta",
                "lab/controller/telemetry"
            ]
        );
        assert_eq!(ns.event_service_name(Topic::Theta), "lab/trainer/theta/event");
        // The longest namespace still gives names iceoryx2 accepts.
        let long = Namespace::new(&"x".repeat(MAX_NAMESPACE_LEN)).unwrap();
        for topic in Topic::ALL {
            assert!(ServiceName::new(&long.event_service_name(topic)).is_ok());
        }
        assert!(NodeName::new(&format!("{long}/controller")).is_ok());
    }

    #[test]
    fn unique_namespaces_differ() {
        let a = Namespace::unique("test").unwrap();
        let b = Namespace::unique("test").unwrap();
        assert_ne!(a, b);
    }

    /// A configuration whose iceoryx2 root is `root`.
    fn config_with_root(root: &std::path::Path) -> Config {
        use iceoryx2::prelude::SemanticString as _;
        let mut config = config();
        let text = format!("{}/", root.display());
        config.global.set_root_path(&iceoryx2::prelude::Path::new(text.as_bytes()).unwrap());
        config
    }

    /// Every file below `dir` whose name is `name`.
    fn files_named(dir: &std::path::Path, name: &str) -> Vec<std::path::PathBuf> {
        let mut found = Vec::new();
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                found.extend(files_named(&path, name));
            } else if entry.file_name() == name {
                found.push(path);
            }
        }
        found
    }

    /// iceoryx2 writes a node's details file before its monitor token; when the token cannot be
    /// made (here: its companion files' paths are too long for the platform, while the details
    /// file's path still fits), iceoryx2 leaves the details behind. create_node removes them.
    #[test]
    fn a_failed_node_creation_leaves_no_details_file_behind() {
        use iceoryx2::prelude::SemanticString as _;
        let ns = Namespace::unique("failnode").unwrap();
        let dir = tempfile::tempdir().unwrap();
        // The node id's length (a decimal number; it grows slowly with a machine-wide counter).
        let probe = config_with_root(&dir.path().join("probe"));
        let (node, _) = create_node_with_config(&ns, "probe", &probe).unwrap();
        let id_len = std::fs::read_dir(probe.global.node_dir().as_str())
            .unwrap()
            .flatten()
            .filter(|e| e.path().is_dir())
            .map(|e| e.file_name().len())
            .max()
            .unwrap();
        drop(node);
        // The details file and the token are `<node dir>/<id>/iox2_node.details` and
        // `<node dir>/iox2_<id>.node_monitor`: `node dir + id + 19` bytes each; the token's
        // companions are 8 and 11 bytes longer. A node directory (below a short root, which other
        // paths extend further) that puts the first two just under the platform's path limit
        // makes the token fail after the details were written, with room for the id to grow by a
        // digit or two, or shrink by a few.
        let path_limit = 255;
        let mut config = config_with_root(&dir.path().join("iox"));
        let root_len = config.global.root_path().as_str().len();
        let node_dir_len = path_limit - 2 - 19 - id_len;
        let directory = format!("nodes/{}", "n".repeat(node_dir_len - root_len - "nodes/".len()));
        config.global.node.directory = iceoryx2::prelude::Path::new(directory.as_bytes()).unwrap();
        let node_dir = std::path::PathBuf::from(config.global.node_dir().as_str());
        assert_eq!(node_dir.as_os_str().len(), node_dir_len);
        let err = create_node_with_config(&ns, "doomed", &config).unwrap_err();
        assert!(matches!(err, IpcError::Node { .. }), "{err}");
        assert!(err.to_string().contains(&format!("{ns}/doomed")), "{err}");
        let left = files_named(dir.path(), "iox2_node.details");
        assert!(left.is_empty(), "left behind: {left:?}");
        // Nothing else of the failed node is left either.
        let entries: Vec<_> = std::fs::read_dir(&node_dir).into_iter().flatten().flatten().collect();
        assert!(entries.is_empty(), "left in the node directory: {entries:?}");
    }

    #[test]
    fn qos_allows_latest_and_history() {
        for topic in Topic::ALL {
            let q = topic.qos();
            assert!(q.history_size >= 1 && q.subscriber_max_borrowed_samples >= 2);
            assert!(q.history_size <= q.subscriber_max_buffer_size);
        }
    }
}
