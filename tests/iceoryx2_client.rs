//! Any iceoryx2 client can take part in a running system: a process built on iceoryx2's own
//! `ipc::Service` (as the C, C++ and Python bindings are), in the system's namespace, waits on
//! the state's event service with a Listener and is woken, and subscribes to the controller's
//! telemetry and receives it, while the real plant_sim and controller run.
//!
//! The client here is this test process: a plain iceoryx2 node with mimic's iceoryx2
//! configuration ([`::ipc::config`]), opening the services by name with no settings of its
//! own. Needs the workspace's binaries built (`cargo build --workspace --bins`).

use ::ipc::messages::{kind, StateMsg, TelemetryMsg};
use ::ipc::{Namespace, Topic};
use iceoryx2::node::NodeBuilder;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ServiceName;
use iceoryx2::service::ipc;
use mimic::binaries::Binaries;
use std::process::Child;
use std::time::{Duration, Instant};

/// Enough to tell "woken by the plant's states" from a stray notification; at 200 Hz the plant
/// sends that many in a quarter of a second.
const EVENTS_WANTED: u64 = 50;

/// Generous, for a loaded machine: the processes start, create their services, and run.
const PATIENCE: Duration = Duration::from_secs(60);

/// The plant and the controller of one system; SIGTERM to both when dropped.
struct System {
    children: Vec<Child>,
    dir: tempfile::TempDir,
}

impl System {
    fn start(ns: &Namespace) -> System {
        let bins = Binaries::locate().expect("workspace binaries (cargo build --workspace --bins)");
        let dir = tempfile::tempdir().unwrap();
        let spawn = |program: &std::path::Path, log: &str, args: &[&str]| {
            testkit::spawn_run_logged(program, ns.as_str(), &dir.path().join(log), args)
        };
        let controller = spawn(&bins.controller, "controller.log", &["--telemetry-ms", "200"]);
        // 200 Hz so a loaded 2-core machine keeps up; long enough to outlast the test.
        let plant =
            spawn(&bins.plant_sim, "plant.log", &["--mode", "realtime", "--rate", "200", "--duration", "10000"]);
        System { children: vec![controller, plant], dir }
    }

    fn logs(&self) -> String {
        ["controller.log", "plant.log"]
            .iter()
            .map(|f| format!("{f}:\n{}", std::fs::read_to_string(self.dir.path().join(f)).unwrap_or_default()))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

impl Drop for System {
    fn drop(&mut self) {
        testkit::sigterm_all(&mut self.children);
    }
}

/// Retries `open` until the service exists (its process may still be starting).
fn open_when_created<T, E: std::fmt::Debug>(what: &str, mut open: impl FnMut() -> Result<T, E>) -> T {
    let deadline = Instant::now() + PATIENCE;
    loop {
        match open() {
            Ok(t) => return t,
            Err(e) if Instant::now() > deadline => panic!("{what} did not appear: {e:?}"),
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

/// What the client saw.
#[derive(Debug, Default)]
struct Seen {
    state_events: u64,
    states: u64,
    telemetry: u64,
}

/// The client's ports, all on iceoryx2's own `ipc::Service`.
struct Client {
    listener: Listener<ipc::Service>,
    states: Subscriber<ipc::Service, StateMsg, ()>,
    telemetry: Subscriber<ipc::Service, TelemetryMsg, ()>,
}

impl Client {
    /// Waits on the state's event and drains both subscribers until the client has been woken
    /// [`EVENTS_WANTED`] times and has received telemetry, or time is up.
    fn watch(&self) -> Seen {
        let mut seen = Seen::default();
        let deadline = Instant::now() + PATIENCE;
        while (seen.state_events < EVENTS_WANTED || seen.telemetry == 0) && Instant::now() < deadline {
            let wait = Duration::from_millis(100);
            self.listener.timed_wait(|activation| seen.state_events += activation.count.max(1), wait).unwrap();
            while let Some(sample) = self.states.receive().unwrap() {
                seen.states += u64::from(sample.payload().header.kind == kind::STATE);
            }
            while let Some(sample) = self.telemetry.receive().unwrap() {
                seen.telemetry += u64::from(sample.payload().header.kind == kind::TELEMETRY);
            }
        }
        seen
    }
}

#[test]
#[cfg_attr(
    feature = "futex-event",
    ignore = "the futex trigger is not iceoryx2's own: plain listeners are never woken"
)]
fn a_plain_iceoryx2_client_is_woken_by_the_state_event_and_receives_the_controller_telemetry() {
    let ns = Namespace::unique("client").unwrap();
    let system = System::start(&ns);
    let node = NodeBuilder::new().config(&::ipc::config()).create::<ipc::Service>().unwrap();

    let service = |topic| ServiceName::new(&ns.service_name(topic)).unwrap();
    let event_name = ServiceName::new(&ns.event_service_name(Topic::State)).unwrap();
    let event = open_when_created("the state's event service", || node.service_builder(&event_name).event().open());
    let states = open_when_created("the state service", || {
        node.service_builder(&service(Topic::State)).publish_subscribe::<StateMsg>().open()
    });
    let telemetry = open_when_created("the telemetry service", || {
        node.service_builder(&service(Topic::Telemetry)).publish_subscribe::<TelemetryMsg>().open()
    });
    let client = Client {
        listener: event.listener_builder().create().unwrap(),
        states: states.subscriber_builder().create().unwrap(),
        telemetry: telemetry.subscriber_builder().create().unwrap(),
    };

    let seen = client.watch();
    assert!(seen.states > 0, "no state reached the client: {seen:?}\n{}", system.logs());
    assert!(
        seen.state_events >= EVENTS_WANTED,
        "the client's listener on {event_name} was woken {} times (wanted {EVENTS_WANTED}) while {} states \
         arrived: {seen:?}\n{}",
        seen.state_events,
        seen.states,
        system.logs()
    );
    assert!(seen.telemetry > 0, "the client received no telemetry: {seen:?}\n{}", system.logs());
}
