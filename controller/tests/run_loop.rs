//! `controller run` end to end: the real binary answers a fake plant's states over iceoryx2,
//! swaps θ between ticks, allocates nothing in its ticks, publishes its telemetry windows, and
//! answers a realtime plant in its time-triggered and rehearsed event wake-up modes.

use controller::run::RunReport;
use ipc::{create_node, Namespace, Publisher, Subscriber, Topic, Waiter, Wake};
use ipc::{
    messages::monotonic_ns, messages::ActionMsg, messages::InputDims, messages::SequenceTracker, messages::StateMsg,
    messages::TelemetryMsg, messages::ThetaMsg,
};
use learner::{Policy, SolverSettings, Theta};
use model::constraints::ConstraintSpec;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use support::ThetaJson;

fn theta(gain: f64) -> Theta {
    // u = −gain·(θ − r)/θ_uu − 0.1·θ̇ on the helicopter's features [x; x − x_r; x_r].
    Theta::new(&[vec![0.0], vec![0.1], vec![gain], vec![0.0], vec![0.0], vec![0.0]], &[vec![1.0]]).unwrap()
}

fn reference_policy(theta: &Theta) -> Policy {
    let c = ConstraintSpec::input_box(&[-24.0], &[24.0]).compile(Some(1), 6).unwrap();
    let mut p = Policy::new(c, SolverSettings::default());
    p.set_theta(theta).unwrap();
    p
}

fn start_controller(ns: &Namespace, dir: &Path, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(["run", "--namespace", ns.as_str(), "--report"])
        .arg(dir.join("report.json"))
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the controller binary starts")
}

/// A fake lockstep plant: publishes state k, waits for action k.
struct FakePlant {
    states: Publisher<StateMsg>,
    actions: Subscriber<ActionMsg>,
    waiter: Waiter,
}

impl FakePlant {
    fn new(node: &ipc::IpcNode, ns: &Namespace) -> FakePlant {
        FakePlant {
            states: Publisher::create(node, ns).unwrap(),
            actions: Subscriber::create(node, ns, 16, InputDims { m: 1 }, SequenceTracker::allowing_restarts("action"))
                .unwrap(),
            waiter: Waiter::create(node, ns, Topic::Action).unwrap(),
        }
    }

    /// Sends x, r as sample k and returns the controller's (u, θ version); retries delivery
    /// while the controller is still connecting.
    fn exchange(&mut self, k: u64, x: [f64; 2], r: f64) -> (f64, u64) {
        self.states.publish(k, |msg| msg.fill(k as f64 * 0.02, &x, &[r, 0.0], &[r], &[x[0]])).unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            assert!(Instant::now() < deadline, "no action for sample {k}");
            if let Some(a) = self.actions.latest().unwrap() {
                if a.k() == k {
                    return (a.u()[0], a.theta_version);
                }
            }
            match self.waiter.wait(Duration::from_millis(100)) {
                Some(Wake::Timeout) => {
                    // A controller that connected after the send gets the history sample now.
                    self.states.update_connections().unwrap();
                }
                Some(_) => {}
                None => panic!("test interrupted"),
            }
        }
    }
}

fn finish(mut child: Child, dir: &Path) -> RunReport {
    let status = child.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "controller failed: {stderr}");
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn the_loop_answers_every_state_with_the_policy_and_swaps_theta_between_ticks() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("ctl-loop").unwrap();
    let (t1, t2) = (theta(30.0), theta(60.0));
    std::fs::write(dir.path().join("theta.json"), serde_json::to_string(&t1.to_file(None)).unwrap()).unwrap();
    let child = start_controller(
        &ns,
        dir.path(),
        &["--max-ticks", "300", "--theta", dir.path().join("theta.json").to_str().unwrap()],
    );
    let (node, _) = create_node(&ns, "fake-plant").unwrap();
    let mut plant = FakePlant::new(&node, &ns);
    let thetas = Publisher::<ThetaMsg>::create(&node, &ns).unwrap();
    let mut p1 = reference_policy(&t1);
    let mut p2 = reference_policy(&t2);
    let mut swapped_at = None;
    for k in 0..300u64 {
        let x = [0.3 * (k as f64 * 0.05).sin(), 0.5 * (k as f64 * 0.07).cos()];
        let r = if (k / 50) % 2 == 0 { 0.2 } else { -0.2 };
        if k == 150 {
            thetas
                .publish(7, |msg| {
                    msg.write_theta(&t2);
                    Ok(())
                })
                .unwrap();
        }
        let (u, version) = plant.exchange(k, x, r);
        let s = [x[0], x[1], x[0] - r, x[1], r, 0.0];
        let mut expected = [0.0];
        let policy = if version == 7 { &mut p2 } else { &mut p1 };
        policy.evaluate(&s, &mut expected);
        assert_eq!(u, expected[0], "sample {k}: the controller's u is h_θ(s) of θ version {version}");
        if version == 7 && swapped_at.is_none() {
            swapped_at = Some(k);
        }
        assert!(version == 0 || version == 7);
    }
    // θ published just before sample 150 is in use at sample 150 or, at the latest, 151.
    let at = swapped_at.expect("θ version 7 was swapped in");
    assert!((150..=151).contains(&at), "swapped at {at}");
    let report = finish(child, dir.path());
    assert_eq!(report.ticks, 300);
    assert_eq!(report.theta_swaps, 1, "version 7 replaced the θ from the file (loaded before the loop)");
    assert_eq!(report.theta_version, 7);
    assert_eq!(report.status_counts["optimal"], 300);
    assert_eq!(report.tick_heap_allocations, 0, "{report:?}");
}

#[test]
fn a_state_that_arrives_without_a_wake_up_is_answered_within_a_wait_slice() {
    // A plant's history sample reaches a late subscriber with a notification its listener may
    // not yet have been connected to; here the state is sent with no notification at all.
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("ctl-unnotified").unwrap();
    let ready = dir.path().join("ready");
    let child = start_controller(&ns, dir.path(), &["--max-ticks", "1", "--ready-file", ready.to_str().unwrap()]);
    let deadline = Instant::now() + Duration::from_secs(20);
    while !ready.exists() {
        assert!(Instant::now() < deadline, "the controller never got ready");
        std::thread::sleep(Duration::from_millis(10));
    }
    let (node, _) = create_node(&ns, "fake-plant").unwrap();
    let states = Publisher::<StateMsg>::create(&node, &ns).unwrap();
    let mut actions =
        Subscriber::<ActionMsg>::create(&node, &ns, 16, InputDims { m: 1 }, SequenceTracker::allowing_restarts("a"))
            .unwrap();
    states.send(0, |msg| msg.fill(0.0, &[0.1, 0.0], &[0.2, 0.0], &[0.2], &[0.1])).unwrap();
    let action = loop {
        assert!(Instant::now() < deadline, "the unnotified state was never answered");
        if let Some(a) = actions.latest().unwrap() {
            break a;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(action.k(), 0);
    let report = finish(child, dir.path());
    assert_eq!(report.ticks, 1);
}

#[test]
fn a_bad_theta_is_rejected_and_the_previous_one_stays() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("ctl-bad").unwrap();
    let t1 = theta(30.0);
    std::fs::write(dir.path().join("theta.json"), serde_json::to_string(&t1.to_file(None)).unwrap()).unwrap();
    let child = start_controller(
        &ns,
        dir.path(),
        &["--max-ticks", "40", "--theta", dir.path().join("theta.json").to_str().unwrap()],
    );
    let (node, _) = create_node(&ns, "fake-plant").unwrap();
    let mut plant = FakePlant::new(&node, &ns);
    let thetas = Publisher::<ThetaMsg>::create(&node, &ns).unwrap();
    let mut p1 = reference_policy(&t1);
    for k in 0..40u64 {
        if k == 10 {
            // θ_uu = 0.5 is outside Θ (θ_uu ⪰ I): written raw, as a faulty trainer would.
            thetas
                .publish(3, |msg| {
                    msg.write_theta(&t1);
                    msg.theta_uu[0][0] = 0.5;
                    Ok(())
                })
                .unwrap();
        }
        if k == 20 {
            thetas
                .publish(4, |msg| {
                    msg.write_theta(&t1);
                    msg.theta_su[2][0] = f64::NAN;
                    Ok(())
                })
                .unwrap();
        }
        let x = [0.1, 0.0];
        let (u, version) = plant.exchange(k, x, 0.2);
        assert_eq!(version, 0);
        let mut expected = [0.0];
        p1.evaluate(&[0.1, 0.0, -0.1, 0.0, 0.2, 0.0], &mut expected);
        assert_eq!(u, expected[0]);
    }
    let report = finish(child, dir.path());
    assert_eq!(report.theta_rejected, 2, "{report:?}");
    assert_eq!(report.theta_version, 0);
}

#[test]
fn the_tick_allocates_nothing_from_the_heap_over_a_hundred_thousand_ticks() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("ctl-alloc").unwrap();
    let t1 = theta(30.0);
    std::fs::write(dir.path().join("theta.json"), serde_json::to_string(&t1.to_file(None)).unwrap()).unwrap();
    let ticks = 100_000u64;
    let child = start_controller(
        &ns,
        dir.path(),
        &["--max-ticks", &ticks.to_string(), "--theta", dir.path().join("theta.json").to_str().unwrap()],
    );
    let (node, _) = create_node(&ns, "fake-plant").unwrap();
    let mut plant = FakePlant::new(&node, &ns);
    for k in 0..ticks {
        // Saturating and unsaturated states alternate, so the active set changes.
        let x = [0.5 * (k as f64 * 0.01).sin(), 0.0];
        plant.exchange(k, x, 0.0);
    }
    let report = finish(child, dir.path());
    assert_eq!(report.ticks, ticks);
    assert!(report.allocation_counting, "the counting allocator is installed");
    assert_eq!(report.tick_heap_allocations, 0, "{report:?}");
    // iceoryx2 0.10 makes one small allocation per loan; it comes from the pool.
    assert!(report.tick_pool_allocations <= ticks + 1);
}

#[test]
fn telemetry_windows_summarize_the_ticks_and_add_up_to_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("ctl-telemetry").unwrap();
    std::fs::write(dir.path().join("theta.json"), serde_json::to_string(&theta(30.0).to_file(None)).unwrap()).unwrap();
    let ticks = 600u64;
    let child = start_controller(
        &ns,
        dir.path(),
        &[
            "--max-ticks",
            &ticks.to_string(),
            "--telemetry-ms",
            "50",
            "--theta",
            dir.path().join("theta.json").to_str().unwrap(),
        ],
    );
    let (node, _) = create_node(&ns, "fake-plant").unwrap();
    let mut plant = FakePlant::new(&node, &ns);
    let mut telemetry =
        Subscriber::<TelemetryMsg>::create(&node, &ns, 16, (), SequenceTracker::strict("telemetry")).unwrap();
    let mut windows: Vec<TelemetryMsg> = Vec::new();
    let mut collect = |telemetry: &mut Subscriber<TelemetryMsg>| {
        while let Some(msg) = telemetry.oldest().expect("telemetry validates") {
            windows.push(*msg);
        }
    };
    for k in 0..ticks {
        plant.exchange(k, [0.1 * (k as f64 * 0.03).sin(), 0.0], 0.2);
        // 600 samples over about 1.2 s: some 20 windows of 50 ms.
        std::thread::sleep(Duration::from_millis(2));
        collect(&mut telemetry);
    }
    let report = finish(child, dir.path());
    collect(&mut telemetry);

    assert!(windows.len() >= 5, "a window every 50 ms over more than 1.2 s: got {}", windows.len());
    for pair in windows.windows(2) {
        assert!(pair[1].header.sequence > pair[0].header.sequence);
        assert!(pair[1].ticks >= pair[0].ticks, "ticks since start never go back");
    }
    let last = windows.last().unwrap();
    assert!(last.ticks <= ticks);
    assert!(last.rss_kib > 1_000 && last.rss_kib < 64 * 1024, "resident memory {} KiB", last.rss_kib);
    // Windows are disjoint: their tick counts add up to the running total (the first message
    // may be missed only if it was overwritten, which 16 buffered messages rule out here).
    assert_eq!(windows[0].header.sequence, 1);
    assert_eq!(windows.iter().map(|w| w.window_ticks).sum::<u64>(), last.ticks);
    for w in windows.iter().filter(|w| w.window_ticks > 0) {
        for q in [w.compute_ns, w.reaction_ns] {
            assert!(q[0] > 0 && q[0] <= q[1] && q[1] <= q[2] && q[2] <= q[3], "p50 ≤ p99 ≤ p99.9 ≤ max: {q:?}");
        }
        assert!(w.window_ns >= 50_000_000, "a window lasts at least its period: {} ns", w.window_ns);
        assert_eq!(w.theta_version, 0);
    }
    // The report's maximum is the largest of the windows' maxima (the last, partial window
    // is merged at exit but not published).
    let windows_max = windows.iter().map(|w| w.compute_ns[3]).max().unwrap();
    assert!(report.compute_ns.max_ns >= windows_max, "{report:?}");
    assert_eq!(report.compute_ns.count, ticks);
    // The slow-tick log holds exactly the ticks above the target, in tick order, the slowest
    // (the exact max) among them.
    let slow = &report.slow_ticks;
    let (threshold, max_ns) = (slow.threshold_ns, report.compute_ns.max_ns);
    let kept = &slow.kept;
    assert_eq!(threshold, 2_000);
    assert_eq!(slow.count, kept.len() as u64, "a short run keeps them all: {slow:?}");
    assert!(kept.iter().all(|t| t.compute_ns > threshold), "{slow:?}");
    assert!(kept.windows(2).all(|p| p[0].start_ns < p[1].start_ns), "{slow:?}");
    let slowest = kept.iter().map(|t| t.compute_ns).max();
    assert_eq!(slowest, (max_ns > threshold).then_some(max_ns), "{slow:?}");
    // Every tick's action is sent, then its listeners are woken, each timed on its own.
    assert_eq!(report.latency_ns.count, ticks);
    assert_eq!(report.action_notify_ns.count, ticks);
    // The wait's return comes before the receive's stamp.
    assert_eq!(report.woken_ns.count, ticks);
    assert!(report.woken_ns.p50_ns <= report.wakeup_ns.p50_ns, "{report:?}");
    assert_eq!(report.telemetry_published, windows.len() as u64);
}

/// Drives the controller (started with `mode_args`) from a fake 500 Hz realtime plant whose
/// states announce their deadlines: every answer that comes by the next state is h_θ(s), and
/// every state is answered or counted as missed. Returns the controller's report.
fn answer_a_realtime_plant(name: &str, mode_args: &[&str]) -> RunReport {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique(name).unwrap();
    let t1 = theta(30.0);
    std::fs::write(dir.path().join("theta.json"), serde_json::to_string(&t1.to_file(None)).unwrap()).unwrap();
    let samples = 400u64;
    let theta_path = dir.path().join("theta.json");
    let args =
        [&["--idle-exit", "1", "--theta-wait-ms", "0", "--theta", theta_path.to_str().unwrap()], mode_args].concat();
    let child = start_controller(&ns, dir.path(), &args);
    let (node, _) = create_node(&ns, "fake-plant").unwrap();
    let mut plant = FakePlant::new(&node, &ns);
    // Until the controller is connected, lockstep exchanges (no deadline, the event path).
    let mut p1 = reference_policy(&t1);
    plant.exchange(0, [0.0, 0.0], 0.0);
    // Then a 500 Hz realtime plant: state k announces its action's deadline, the next tick.
    let period = 2_000_000u64;
    let mut tick_ns = monotonic_ns() + period;
    let mut answered = 0u64;
    let mut clock = Waiter::spin();
    for k in 1..=samples {
        let x = [0.3 * (k as f64 * 0.05).sin(), 0.0];
        plant
            .states
            .publish(k, |msg| {
                msg.deadline_ns = tick_ns + period;
                msg.fill(k as f64 * 0.02, &x, &[0.0, 0.0], &[0.0], &[x[0]])
            })
            .unwrap();
        tick_ns += period;
        clock.sleep_until(tick_ns).unwrap();
        // A late answer (the scheduler's) is looked for until the next state, not counted here.
        if let Some(a) = plant.actions.latest().unwrap() {
            if a.k() == k {
                let mut expected = [0.0];
                p1.evaluate(&[x[0], x[1], x[0], x[1], 0.0, 0.0], &mut expected);
                assert_eq!(a.u()[0], expected[0], "sample {k}");
                answered += 1;
            }
        }
    }
    let report = finish(child, dir.path());
    let ticks = report.ticks;
    // missed_states counts every gap in the sequence (the skipped states among them).
    let missed = report.missed_states;
    assert_eq!(ticks + missed, samples + 1, "every state is answered or counted as missed: {report:?}");
    assert!(answered > 0 && answered <= ticks, "answered {answered} by the next tick: {report:?}");
    assert_eq!(report.status_counts["optimal"], ticks);
    report
}

#[test]
fn time_triggered_wake_up_answers_a_realtime_plant_from_its_poll_window() {
    let report = answer_a_realtime_plant("ctl-timetrig", &["--time-triggered"]);
    assert_eq!(report.wake_mode.describe(), "time-triggered");
    assert!(report.rehearse);
    let ticks = report.ticks;
    // How many came inside the poll window is the scheduler's to decide (on a loaded machine
    // the state may come first and end the sleep); that the mode sleeps towards the announced
    // states and rehearses is ours.
    let polled = report.time_triggered_polled;
    let early = report.woken_early;
    assert!(polled + early >= 1 && polled + early <= ticks, "{report:?}");
    assert!(report.rehearsals >= 1, "{report:?}");
}

#[test]
fn by_default_the_event_wake_up_rehearses_and_answers_with_the_policy_it_rehearsed() {
    let report = answer_a_realtime_plant("ctl-rehearse", &[]);
    assert_eq!(report.wake_mode.describe(), "event");
    assert!(report.rehearse);
    // Woken by the event, never by polling; rehearsed before states that had not come yet (how
    // many, the scheduler decides: a late timer finds the state there and skips it).
    assert_eq!(report.time_triggered_polled, 0, "{report:?}");
    let (ticks, rehearsals) = (report.ticks, report.rehearsals);
    assert!(rehearsals >= 1 && rehearsals <= ticks, "{report:?}");
    assert_eq!(report.tick_heap_allocations, 0, "{report:?}");
}

#[test]
fn event_wake_up_with_no_rehearse_never_rehearses() {
    let report = answer_a_realtime_plant("ctl-event", &["--event", "--no-rehearse"]);
    assert_eq!(report.wake_mode.describe(), "event");
    assert!(!report.rehearse);
    assert_eq!(report.rehearsals, 0, "{report:?}");
}

#[test]
fn rehearsal_with_busy_polling_is_refused_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("ctl-spin-rehearse").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(["run", "--namespace", ns.as_str(), "--spin", "--rehearse", "--report"])
        .arg(dir.path().join("report.json"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--rehearse") && stderr.contains("--spin"), "{stderr}");
    assert!(!dir.path().join("report.json").exists(), "refused before the loop started");
}

/// SIGTERM, then the report; a controller that does not end within the hang guard is killed
/// and the test fails.
fn terminate(mut child: Child, dir: &Path) -> RunReport {
    testkit::sigterm_and_wait(&mut child, Duration::from_secs(30), "the controller did not end on SIGTERM");
    finish(child, dir)
}

/// A fake 500 Hz realtime plant whose state 100 announces its deadline an hour ahead (a corrupt
/// or forged state): the controller (started with `mode_args`) goes on answering the states
/// after it. Returns the controller's report.
fn answer_after_a_deadline_an_hour_ahead(name: &str, mode_args: &[&str]) -> RunReport {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique(name).unwrap();
    let t1 = theta(30.0);
    let theta_path = dir.path().join("theta.json");
    std::fs::write(&theta_path, serde_json::to_string(&t1.to_file(None)).unwrap()).unwrap();
    let child = start_controller(
        &ns,
        dir.path(),
        &[&["--theta-wait-ms", "0", "--theta", theta_path.to_str().unwrap()], mode_args].concat(),
    );
    let (node, _) = create_node(&ns, "fake-plant").unwrap();
    let mut plant = FakePlant::new(&node, &ns);
    plant.exchange(0, [0.0, 0.0], 0.0);
    let (samples, forged) = (400u64, 100u64);
    let period = 2_000_000u64;
    let hour = 3_600_000_000_000u64;
    let mut tick_ns = monotonic_ns() + period;
    let mut clock = Waiter::spin();
    for k in 1..=samples {
        let deadline = if k == forged { tick_ns + hour } else { tick_ns + period };
        plant
            .states
            .publish(k, |msg| {
                msg.deadline_ns = deadline;
                msg.fill(k as f64 * 0.02, &[0.1, 0.0], &[0.0, 0.0], &[0.0], &[0.1])
            })
            .unwrap();
        tick_ns += period;
        clock.sleep_until(tick_ns).unwrap();
    }
    // The last state's answer, however late: the controller is awake and at the end.
    let guard = Instant::now();
    let answered_last = loop {
        if plant.actions.latest().unwrap().map(|a| a.k()) == Some(samples) {
            break true;
        }
        if guard.elapsed() > Duration::from_secs(10) {
            break false;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let report = terminate(child, dir.path());
    assert!(answered_last, "the last state was never answered: {report:?}");
    let ticks = report.ticks;
    // Every state after the forged one was answered or lost to the VM's scheduling (counted as
    // missed); most were answered. Asleep for the hour, it would have answered none.
    assert!(ticks > forged + (samples - forged) / 2, "{ticks} ticks of {} states: {report:?}", samples + 1);
    assert!(report.resyncs >= 1, "the hour-ahead deadline was not slept towards: {report:?}");
    report
}

#[test]
fn time_triggered_wake_up_does_not_sleep_towards_a_deadline_an_hour_ahead() {
    let report = answer_after_a_deadline_an_hour_ahead("ctl-tt-hour", &["--time-triggered"]);
    assert_eq!(report.wake_mode.describe(), "time-triggered");
}

#[test]
fn rehearsed_event_wake_up_does_not_sleep_towards_a_deadline_an_hour_ahead() {
    let report = answer_after_a_deadline_an_hour_ahead("ctl-rh-hour", &["--event", "--rehearse"]);
    assert!(report.rehearse);
}

/// `controller run` with its stack limited to 8 MiB (the usual `ulimit -s`), whatever the
/// test's own limit is.
fn controller_with_8_mib_of_stack(ns: &Namespace, dir: &Path, extra: &[&str]) -> std::process::Output {
    use std::os::unix::process::CommandExt;
    let mut command = Command::new(env!("CARGO_BIN_EXE_controller"));
    command.args(["run", "--namespace", ns.as_str(), "--theta-wait-ms", "0", "--report"]).arg(dir.join("report.json"));
    command.args(extra);
    // SAFETY: setrlimit is async-signal-safe; the closure allocates nothing.
    unsafe {
        command.pre_exec(|| {
            let limit = libc::rlimit { rlim_cur: 8 * 1024 * 1024, rlim_max: libc::RLIM_INFINITY };
            if libc::setrlimit(libc::RLIMIT_STACK, &limit) == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            }
        });
    }
    command.output().expect("the controller binary starts")
}

#[test]
fn a_stack_prefault_beyond_the_stack_limit_is_refused_naming_the_limit_and_one_within_it_is_done() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("ctl-prefault").unwrap();
    // 9000 KiB of an 8192 KiB stack: refused before the loop starts, not a stack overflow.
    let out = controller_with_8_mib_of_stack(&ns, dir.path(), &["--prefault-kib", "9000"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{:?}: {stderr}", out.status);
    assert!(stderr.contains("--prefault-kib 9000") && stderr.contains("KiB of stack left"), "{stderr}");
    assert!(!dir.path().join("report.json").exists(), "refused before the loop started");
    // Half the stack fits: pre-faulted and reported granted.
    let out = controller_with_8_mib_of_stack(&ns, dir.path(), &["--prefault-kib", "4096", "--idle-exit", "0.2"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    let report: RunReport =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap()).unwrap();
    let steps = &report.realtime_setup;
    assert_eq!(steps[0].step, "prefault 4096 KiB of stack", "{report:?}");
    assert!(steps[0].granted, "{report:?}");
}
