//! End-to-end checks of the IPC layer over real iceoryx2 shared memory: every test uses its own
//! namespace (`test-<pid>-<nanos>-<n>`), because /dev/shm and /tmp/iceoryx2 are shared by the
//! whole machine. Publisher and subscriber live on one thread, each with its own node.

use ipc::{
    create_node, list_nodes, IpcError, Namespace, NodeLiveness, Publisher, ReceiveFailure, Subscriber, Topic,
    TopicMessage, Waiter, Wake,
};
use ipc::{
    messages::monotonic_ns, messages::ActionMsg, messages::Continuity, messages::InputDims, messages::MessageError,
    messages::SequenceTracker, messages::StateDims, messages::StateMsg, messages::ThetaDims, messages::ThetaMsg,
};
use learner::Theta;
use std::time::{Duration, Instant};

const DIMS: StateDims = StateDims { n: 2, ny: 1 };

fn ns() -> Namespace {
    Namespace::unique("test").unwrap()
}

fn state_subscriber(node: &ipc::IpcNode, ns: &Namespace, buffer: usize) -> Subscriber<StateMsg> {
    Subscriber::create(node, ns, buffer, DIMS, SequenceTracker::allowing_restarts("state")).unwrap()
}

fn action_subscriber(node: &ipc::IpcNode, ns: &Namespace) -> Subscriber<ActionMsg> {
    Subscriber::create(node, ns, 4, InputDims { m: 1 }, SequenceTracker::allowing_restarts("action")).unwrap()
}

fn publish_state(publisher: &Publisher<StateMsg>, k: u64) {
    let x = [0.01 * k as f64, -0.5];
    publisher.publish(k, |m| m.fill(k as f64 * 0.02, &x, &[0.2, 0.0], &[0.2], &x[..1])).unwrap();
}

fn theta(scale: f64) -> Theta {
    Theta::new(&[vec![0.5 * scale], vec![0.1], vec![2.0]], &[vec![1.5]]).unwrap()
}

#[test]
fn states_arrive_in_order_and_validated() {
    let ns = ns();
    let (plant, _) = create_node(&ns, "plant").unwrap();
    let (controller, _) = create_node(&ns, "controller").unwrap();
    let publisher = Publisher::<StateMsg>::create(&plant, &ns).unwrap();
    let mut subscriber = state_subscriber(&controller, &ns, 16);
    let before = monotonic_ns();
    for k in 0..5 {
        publish_state(&publisher, k);
    }
    for k in 0..5 {
        let got = subscriber.oldest().unwrap().expect("a sample per publish");
        assert_eq!(got.k(), k);
        assert_eq!(got.x(), &[0.01 * k as f64, -0.5]);
        assert_eq!(got.y(), &[0.01 * k as f64]);
        assert_eq!(got.continuity(), if k == 0 { Continuity::First } else { Continuity::Next });
        assert!(got.header.publish_ns >= before && got.receive_ns() >= got.header.publish_ns);
        assert_eq!(got.header.session, publisher.session());
    }
    assert!(subscriber.oldest().unwrap().is_none());
}

#[test]
fn latest_drains_to_the_newest_and_reports_the_gap() {
    let ns = ns();
    let (plant, _) = create_node(&ns, "plant").unwrap();
    let (controller, _) = create_node(&ns, "controller").unwrap();
    let publisher = Publisher::<StateMsg>::create(&plant, &ns).unwrap();
    let mut subscriber = state_subscriber(&controller, &ns, 4);
    publish_state(&publisher, 0);
    assert_eq!(subscriber.latest().unwrap().unwrap().k(), 0);
    // Ten more than the buffer holds: the oldest are overwritten, the newest survives.
    for k in 1..=10 {
        publish_state(&publisher, k);
    }
    let newest = subscriber.latest().unwrap().unwrap();
    assert_eq!(newest.k(), 10);
    assert_eq!(newest.skipped(), 3, "buffer of 4: three older samples drained unread");
    assert_eq!(newest.continuity(), Continuity::Gap { missed: 9 });
    drop(newest);
    assert!(subscriber.latest().unwrap().is_none());
}

#[test]
fn invalid_samples_are_refused_with_the_reason() {
    let ns = ns();
    let (plant, _) = create_node(&ns, "plant").unwrap();
    let (controller, _) = create_node(&ns, "controller").unwrap();
    let publisher = Publisher::<StateMsg>::create(&plant, &ns).unwrap();
    let mut subscriber = state_subscriber(&controller, &ns, 16);

    publisher.publish(1, |m| m.fill(0.0, &[f64::NAN, 0.0], &[0.0, 0.0], &[0.0], &[0.0])).unwrap();
    let err = subscriber.oldest().unwrap_err();
    assert!(
        matches!(
            err,
            ReceiveFailure::Invalid { sequence: 1, error: MessageError::NonFinite { what: "state.x", index: 0, .. } }
        ),
        "{err:?}"
    );

    publisher.publish(2, |m| m.fill(0.0, &[0.0; 3], &[0.0; 3], &[0.0], &[0.0])).unwrap();
    let err = subscriber.oldest().unwrap_err();
    assert!(matches!(err, ReceiveFailure::Invalid { error: MessageError::Dimension { what: "state.n", .. }, .. }));

    publish_state(&publisher, 5);
    assert_eq!(subscriber.oldest().unwrap().unwrap().continuity(), Continuity::First);
    publish_state(&publisher, 3);
    let err = subscriber.oldest().unwrap_err();
    assert_eq!(
        err,
        ReceiveFailure::Invalid {
            sequence: 3,
            error: MessageError::SequenceBackwards { what: "state", last: 5, found: 3 }
        }
    );
    publish_state(&publisher, 8);
    assert_eq!(subscriber.oldest().unwrap().unwrap().continuity(), Continuity::Gap { missed: 2 });

    // A closure that refuses sends nothing.
    let over = [0.0; learner::limits::MAX_STATES + 1];
    let refused = publisher.publish(9, |m| m.fill(0.0, &over, &over, &[], &[]));
    assert!(matches!(refused, Err(ipc::PublishError::Fill(MessageError::TooLong { .. }))));
    assert!(subscriber.oldest().unwrap().is_none());
}

#[test]
fn a_late_theta_subscriber_gets_the_current_theta_from_history() {
    let ns = ns();
    let (trainer, _) = create_node(&ns, "trainer").unwrap();
    let publisher = Publisher::<ThetaMsg>::create(&trainer, &ns).unwrap();
    for version in 1..=3 {
        let t = theta(version as f64);
        publisher
            .publish(version, |m| {
                m.write_theta(&t);
                m.trained_through_k = 100 * version;
                Ok(())
            })
            .unwrap();
    }
    // The controller starts after three versions were published.
    let (controller, _) = create_node(&ns, "controller").unwrap();
    let dims = ThetaDims { n_s: 3, q: 1 };
    let mut subscriber =
        Subscriber::<ThetaMsg>::create(&controller, &ns, 2, dims, SequenceTracker::strict("theta")).unwrap();
    let mut waiter = Waiter::create(&controller, &ns, Topic::Theta).unwrap();
    // Nothing until the publisher sends again or updates its connections: iceoryx2 connects a new
    // subscriber then, not when it is created.
    assert!(subscriber.latest().unwrap().is_none());
    publisher.update_connections().unwrap();
    assert!(matches!(waiter.wait(Duration::from_secs(2)), Some(Wake::Notified { .. })));
    let got = subscriber.latest().unwrap().expect("history sample after update_connections");
    assert_eq!(got.version(), 3);
    assert_eq!(got.trained_through_k, 300);
    assert_eq!(got.to_theta().unwrap(), theta(3.0));
    drop(got);
    // A backwards version is refused, a skipped one reported.
    publisher
        .publish(2, |m| {
            m.write_theta(&theta(2.0));
            Ok(())
        })
        .unwrap();
    assert!(matches!(
        subscriber.latest().unwrap_err(),
        ReceiveFailure::Invalid { error: MessageError::SequenceBackwards { what: "theta", last: 3, found: 2 }, .. }
    ));
    publisher
        .publish(5, |m| {
            m.write_theta(&theta(5.0));
            Ok(())
        })
        .unwrap();
    assert_eq!(subscriber.latest().unwrap().unwrap().continuity(), Continuity::Gap { missed: 1 });
}

#[test]
fn two_namespaces_do_not_see_each_other() {
    let (a, b) = (ns(), ns());
    let (node_a, _) = create_node(&a, "plant").unwrap();
    let (node_b, _) = create_node(&b, "controller").unwrap();
    let publisher_a = Publisher::<StateMsg>::create(&node_a, &a).unwrap();
    // The same role in another namespace is a separate service: its own publisher is allowed.
    let publisher_b = Publisher::<StateMsg>::create(&node_b, &b).unwrap();
    let mut subscriber_b = state_subscriber(&node_b, &b, 4);
    let mut waiter_b = Waiter::create(&node_b, &b, Topic::State).unwrap();
    publish_state(&publisher_a, 1);
    publisher_a.update_connections().unwrap();
    assert_eq!(waiter_b.wait(Duration::from_millis(50)), Some(Wake::Timeout));
    assert!(subscriber_b.latest().unwrap().is_none());
    publish_state(&publisher_b, 7);
    assert_eq!(subscriber_b.latest().unwrap().unwrap().k(), 7);
}

#[test]
fn a_second_publisher_in_one_namespace_is_refused() {
    let ns = ns();
    let (one, _) = create_node(&ns, "plant").unwrap();
    let (two, _) = create_node(&ns, "plant2").unwrap();
    let _first = Publisher::<StateMsg>::create(&one, &ns).unwrap();
    let err = Publisher::<StateMsg>::create(&two, &ns).unwrap_err();
    assert!(matches!(err, IpcError::Port { port: "publisher", .. }), "{err}");
    assert!(err.to_string().contains("same namespace"), "{err}");
}

#[test]
fn the_waiter_wakes_on_publish_and_times_out_otherwise() {
    let ns = ns();
    let (controller, _) = create_node(&ns, "controller").unwrap();
    let (plant, _) = create_node(&ns, "plant").unwrap();
    let mut waiter = Waiter::create(&plant, &ns, Topic::Action).unwrap();
    let mut actions = action_subscriber(&plant, &ns);
    let publisher = Publisher::<ActionMsg>::create(&controller, &ns).unwrap();

    let start = Instant::now();
    assert_eq!(waiter.wait(Duration::from_millis(30)), Some(Wake::Timeout));
    let waited = start.elapsed();
    assert!(waited >= Duration::from_millis(25), "returned after {waited:?}");

    publisher
        .publish(4, |m| {
            m.theta_version = 2;
            m.set_u(&[1.25])
        })
        .unwrap();
    assert_eq!(waiter.wait(Duration::from_secs(2)), Some(Wake::Notified { count: 1 }));
    let action = actions.latest().unwrap().unwrap();
    assert_eq!((action.k(), action.u(), action.theta_version), (4, &[1.25][..], 2));
    assert_eq!(waiter.drain(), Some(0));
    assert_eq!(Waiter::spin().wait(Duration::from_secs(10)), Some(Wake::Poll));
}

/// Publishes action 1 on another thread 100 ms from now, and keeps the publisher 500 ms more so
/// that the waiter has seen it.
fn publish_an_action_after_100_ms(ns: &Namespace) -> std::thread::JoinHandle<()> {
    let publisher_ns = ns.clone();
    std::thread::spawn(move || {
        // Ports are not Send: the publishing side lives on its own thread with its own node.
        let (controller, _) = create_node(&publisher_ns, "controller").unwrap();
        let publisher = Publisher::<ActionMsg>::create(&controller, &publisher_ns).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        publisher.publish(1, |m| m.set_u(&[0.5])).unwrap();
        std::thread::sleep(Duration::from_millis(500));
    })
}

#[test]
fn a_blocked_waiter_wakes_when_another_thread_publishes_and_sleeps_again_once_drained() {
    let ns = ns();
    let (plant, _) = create_node(&ns, "plant").unwrap();
    let mut waiter = Waiter::create(&plant, &ns, Topic::Action).unwrap();
    let _actions = action_subscriber(&plant, &ns);
    let sender = publish_an_action_after_100_ms(&ns);
    // Blocked in the wait when the notification comes: woken by it, long before the timeout.
    let start = Instant::now();
    assert_eq!(waiter.wait(Duration::from_secs(10)), Some(Wake::Notified { count: 1 }));
    let waited = start.elapsed();
    assert!(waited >= Duration::from_millis(50) && waited < Duration::from_secs(5), "woke after {waited:?}");
    // Collected: the next wait sleeps its whole timeout again.
    let start = Instant::now();
    assert_eq!(waiter.wait(Duration::from_millis(30)), Some(Wake::Timeout));
    assert!(start.elapsed() >= Duration::from_millis(25));
    sender.join().unwrap();
}

#[test]
fn a_sleep_to_a_far_deadline_is_ended_by_a_notification() {
    let ns = ns();
    let (plant, _) = create_node(&ns, "plant").unwrap();
    let mut waiter = Waiter::create(&plant, &ns, Topic::Action).unwrap();
    let _actions = action_subscriber(&plant, &ns);
    let sender = publish_an_action_after_100_ms(&ns);
    // Asleep towards a deadline an hour away (a wrong announcement, or a plant restarted at
    // another rate): the sample that comes meanwhile ends the sleep, not the hour.
    let hour_ahead = monotonic_ns() + 3_600_000_000_000;
    assert_eq!(waiter.sleep_until(hour_ahead), Some(Wake::Notified { count: 1 }));
    assert!(monotonic_ns() < hour_ahead);
    sender.join().unwrap();
}

/// Waits for sample `k` on `subscriber`, sleeping in `waiter` while it is not there; returns how
/// many waits of 2 s timed out on the way (each one a lost wake-up: the sample was sent). A wait
/// that ends early with nothing collected — a spurious wake-up, which [`Wake::Timeout`] also
/// reports — only means looking again.
fn await_sample<T: TopicMessage>(subscriber: &mut Subscriber<T>, waiter: &mut Waiter, k: u64) -> u64 {
    const WAIT: Duration = Duration::from_secs(2);
    let mut timeouts = 0;
    loop {
        if let Some(sample) = subscriber.latest().unwrap() {
            assert_eq!(sample.header().sequence, k, "{}", T::WHAT);
            return timeouts;
        }
        let started = std::time::Instant::now();
        match waiter.wait(WAIT) {
            Some(Wake::Notified { .. }) => {}
            Some(Wake::Timeout) if started.elapsed() >= WAIT => timeouts += 1,
            Some(Wake::Timeout) => {}
            other => panic!("{} {k}: the wait ended with {other:?}", T::WHAT),
        }
        assert!(timeouts < 3, "{} {k}: woken by nothing in {timeouts} waits of 2 s", T::WHAT);
    }
}

#[test]
fn no_wake_up_is_lost_when_notifications_race_the_sleeper() {
    // Ping-pong between two threads over two topics: each side sleeps the moment it has replied,
    // so the other side's notification lands anywhere in the sleeper's check-then-sleep window.
    // A lost wake-up shows as a wait that times out with the sample already sent.
    const ROUND_TRIPS: u64 = 3_000;
    let ns = ns();
    let (plant, _) = create_node(&ns, "plant").unwrap();
    let mut action_waiter = Waiter::create(&plant, &ns, Topic::Action).unwrap();
    let mut actions = action_subscriber(&plant, &ns);
    let states = Publisher::<StateMsg>::create(&plant, &ns).unwrap();
    let controller_ns = ns.clone();
    let ready = std::sync::Arc::new(std::sync::Barrier::new(2));
    let controller_ready = ready.clone();
    let controller = std::thread::spawn(move || {
        let ns = controller_ns;
        let (node, _) = create_node(&ns, "controller").unwrap();
        let mut state_waiter = Waiter::create(&node, &ns, Topic::State).unwrap();
        let mut states = state_subscriber(&node, &ns, 4);
        let publisher = Publisher::<ActionMsg>::create(&node, &ns).unwrap();
        controller_ready.wait();
        let mut timeouts = 0;
        for k in 0..ROUND_TRIPS {
            timeouts += await_sample(&mut states, &mut state_waiter, k);
            publisher.publish(k, |m| m.set_u(&[k as f64])).unwrap();
        }
        timeouts
    });
    ready.wait();
    let mut timeouts = 0;
    for k in 0..ROUND_TRIPS {
        publish_state(&states, k);
        timeouts += await_sample(&mut actions, &mut action_waiter, k);
    }
    assert_eq!((timeouts, controller.join().unwrap()), (0, 0), "(plant, controller) waits that timed out");
}

#[test]
fn segments_are_owner_only() {
    let ns = ns();
    let (node, _) = create_node(&ns, "plant").unwrap();
    let _p = Publisher::<StateMsg>::create(&node, &ns).unwrap();
    let _w = Waiter::create(&node, &ns, Topic::State).unwrap();
    // iceoryx2's own global node counter is world read-write by design; every other
    // iceoryx2 file must be owner-only.
    let offending: Vec<_> = ipc::owner_only_segments(std::path::Path::new("/dev/shm"), "iox2_")
        .unwrap()
        .into_iter()
        .filter(|(name, _)| !name.ends_with(".global_mgmt"))
        .collect();
    assert!(offending.is_empty(), "group/other-accessible segments: {offending:?}");
    // Nothing iceoryx2 keeps under /tmp/iceoryx2 (static configs, sockets, tags) is world-writable.
    fn world_writable(dir: &std::path::Path, found: &mut Vec<String>) {
        use std::os::unix::fs::PermissionsExt;
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for entry in entries.flatten() {
            let Ok(meta) = entry.metadata() else { continue };
            if meta.permissions().mode() & 0o002 != 0 {
                found.push(entry.path().display().to_string());
            }
            if meta.is_dir() {
                world_writable(&entry.path(), found);
            }
        }
    }
    let mut found = Vec::new();
    world_writable(std::path::Path::new("/tmp/iceoryx2"), &mut found);
    assert!(found.is_empty(), "world-writable: {found:?}");
}

/// Re-runs this test binary as a child that executes only `child_role`, with an env var telling
/// it what to do.
fn spawn_child(role: &str, ns: &Namespace) -> std::process::Child {
    std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_role", "--nocapture", "--test-threads=1"])
        .env("MIMIC_IPC_CHILD", role)
        .env("MIMIC_IPC_NS", ns.as_str())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .unwrap()
}

fn wait_for_line(child: &mut std::process::Child, wanted: &str) {
    use std::io::BufRead;
    let out = child.stdout.as_mut().unwrap();
    let mut reader = std::io::BufReader::new(out);
    let mut line = String::new();
    loop {
        line.clear();
        assert!(reader.read_line(&mut line).unwrap() > 0, "child ended before printing {wanted:?}");
        if line.contains(wanted) {
            return;
        }
    }
}

/// The child side of the two process tests below; does nothing when run normally.
#[test]
fn child_role() {
    let Ok(role) = std::env::var("MIMIC_IPC_CHILD") else { return };
    let ns = Namespace::new(&std::env::var("MIMIC_IPC_NS").unwrap()).unwrap();
    let (node, _) = create_node(&ns, "victim").unwrap();
    let _publisher = Publisher::<StateMsg>::create(&node, &ns).unwrap();
    let mut waiter = Waiter::create(&node, &ns, Topic::Action).unwrap();
    println!("READY");
    match role.as_str() {
        "wait" => {
            let mut wakes = 0;
            while let Some(_wake) = waiter.wait(Duration::from_secs(30)) {
                wakes += 1;
                assert!(wakes < 1000);
            }
            println!("STOPPED {:?}", waiter.stop_reason());
        }
        _ => std::thread::sleep(Duration::from_secs(60)), // to be killed
    }
}

#[test]
fn sigterm_ends_a_blocking_wait_cleanly() {
    let ns = ns();
    let mut child = spawn_child("wait", &ns);
    wait_for_line(&mut child, "READY");
    std::thread::sleep(Duration::from_millis(50));
    let sent = Instant::now();
    // SAFETY: plain kill(2) of our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    wait_for_line(&mut child, &format!("STOPPED Some(Signal({}))", libc::SIGTERM));
    let status = child.wait().unwrap();
    assert!(status.success(), "child exit: {status:?}");
    assert!(sent.elapsed() < Duration::from_secs(10), "stop took {:?}", sent.elapsed());
    // It cleaned up after itself: no node of the namespace is left.
    assert!(list_nodes(Some(&ns)).unwrap().is_empty());
}

#[test]
fn a_new_node_cleans_up_after_a_killed_one() {
    let ns = ns();
    let mut child = spawn_child("sleep", &ns);
    wait_for_line(&mut child, "READY");
    child.kill().unwrap(); // SIGKILL: no chance to clean up
    child.wait().unwrap();
    let stale = list_nodes(Some(&ns)).unwrap();
    // Another process on the machine may already have cleaned it; if not, it is listed dead.
    assert!(stale.iter().all(|n| n.liveness == NodeLiveness::Dead), "{stale:?}");
    let (_node, report) = create_node(&ns, "plant").unwrap();
    eprintln!("stale nodes before: {}, start report: {report:?}", stale.len());
    let left: Vec<_> =
        list_nodes(Some(&ns)).unwrap().into_iter().filter(|n| n.liveness == NodeLiveness::Dead).collect();
    assert!(left.is_empty(), "dead nodes left: {left:?}");
    // The killed process's publisher slot is free again (each topic allows one publisher).
    let (node, _) = create_node(&ns, "plant-restarted").unwrap();
    assert!(Publisher::<StateMsg>::create(&node, &ns).is_ok());
}
