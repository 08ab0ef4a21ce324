//! `plant_sim run --mode realtime` end to end: the real binary against a fake controller in this
//! process. Only structure is asserted (counts add up, sources follow the outage rule), never a
//! timing figure: this VM's scheduler is noisy, so any tick may be a miss.

mod common;

use common::*;
use ipc::{create_node, list_nodes, Namespace, Subscriber, Topic, Waiter};
use ipc::{messages::SequenceTracker, messages::StateMsg};
use std::time::{Duration, Instant};

fn law(x: &[f64]) -> f64 {
    7.0 - 20.0 * x[0]
}

fn u64_of(v: &serde_json::Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("{v} is not a count"))
}

/// The counters of a realtime report add up.
fn check_counts(report: &serde_json::Value, ticks: u64) {
    assert_eq!(report["mode"], "realtime");
    assert_eq!(u64_of(&report["ticks"]), ticks);
    assert_eq!(u64_of(&report["misses"]) + u64_of(&report["on_time"]), ticks);
    assert_eq!(u64_of(&report["learner_ticks"]), u64_of(&report["on_time"]));
    assert_eq!(u64_of(&report["hold_ticks"]) + u64_of(&report["safe_action_ticks"]), u64_of(&report["misses"]));
    assert_eq!(u64_of(&report["lateness_ns"]["count"]), ticks + 1, "tick 0 publishes state 0");
    for key in ["p50", "p99", "p999", "max"] {
        assert!(report["lateness_ns"][key].is_u64(), "lateness_ns.{key}");
    }
    assert!(report["drift_ns"].is_i64());
    assert!(report["late_actions"].is_u64() && report["invalid_messages"]["total"].is_u64());
}

#[test]
fn ticks_are_counted_and_a_silent_controller_gets_the_safe_action() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    // 500 Hz for 1 s: Ts = 2 ms, the rate is 1/Ts. The controller answers samples k < 250 only.
    let config = write_config(
        dir.path(),
        "[plant]\nsample_period = 0.002\n[run]\nsafe_action = \"fixed\"\nsafe_input = [3.0]\noutage_ticks = 5\n",
    );
    let controller = spawn_controller(&ns, law, Answering::Until(250));
    let out = plant_sim(
        &[
            "run",
            "--mode",
            "realtime",
            "--namespace",
            ns.as_str(),
            "--config",
            config.to_str().unwrap(),
            "--duration",
            "1",
            "--log",
            "log.csv",
            "--report",
            "report.json",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    controller.finish();
    let report = read_report(&dir.path().join("report.json"));
    check_counts(&report, 500);
    assert_eq!(report["stopped_by"], "completed");
    assert_eq!(report["rate_hz"], 500.0);
    let log = Log::read(&dir.path().join("log.csv"));
    assert_eq!(log.rows.len(), 500);
    // From sample 250 on no action can come: after 5 held misses the fixed safe input applies
    // to every remaining sample, whatever happened before.
    for k in 255..500 {
        assert_eq!(log.text(k, "source"), "safe", "sample {k}");
        assert_eq!(log.num(k, "u_applied0"), 3.0, "sample {k}");
        assert!(log.num(k, "u_learner0").is_nan());
    }
    assert!(u64_of(&report["outage_episodes"]) >= 1);
    assert!(u64_of(&report["safe_action_ticks"]) >= 245);
    assert!(u64_of(&report["outage_ticks"]) >= 250);
    // Every applied learner action is the law at that sample's state, for that sample.
    let mut learner_rows = 0;
    for k in 0..500 {
        let x = [log.num(k, "x0"), log.num(k, "x1")];
        match log.text(k, "source") {
            "learner" => {
                learner_rows += 1;
                assert_eq!(log.num(k, "u_learner0"), law(&x), "sample {k}");
                assert_eq!(log.num(k, "u_applied0"), law(&x), "sample {k}");
            }
            "hold" | "safe" => assert!(log.num(k, "u_learner0").is_nan(), "sample {k}"),
            other => panic!("sample {k}: source {other}"),
        }
        assert_eq!(log.num(k, "t"), k as f64 * 0.002);
    }
    assert_eq!(learner_rows, u64_of(&report["learner_ticks"]));
}

#[test]
fn a_restarted_controller_ends_the_outage() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let config = write_config(dir.path(), "[plant]\nsample_period = 0.002\n[run]\noutage_ticks = 5\n");
    // Answers k < 100, "dies", and a new publisher (new session) answers k ≥ 200.
    let controller = spawn_controller(&ns, law, Answering::Restart(100, 200));
    let out = plant_sim(
        &[
            "run",
            "--mode",
            "realtime",
            "--namespace",
            ns.as_str(),
            "--config",
            config.to_str().unwrap(),
            "--duration",
            "0.6",
            "--log",
            "log.csv",
            "--report",
            "report.json",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    controller.finish();
    let report = read_report(&dir.path().join("report.json"));
    check_counts(&report, 300);
    let log = Log::read(&dir.path().join("log.csv"));
    for k in 105..200 {
        assert_eq!(log.text(k, "source"), "safe", "sample {k}");
    }
    // Hold-last safe action: the input of the last applied sample before the outage.
    assert!(u64_of(&report["outage_episodes"]) >= 1);
    assert_eq!(u64_of(&report["invalid_messages"]["total"]), 0, "a new session is not an error");
    // The restarted controller's answers are applied again (not asserted per sample: any tick
    // may miss on this VM, but not all 100 of them).
    assert!((200..300).any(|k| log.text(k, "source") == "learner"), "the loop resumed");
}

#[test]
fn the_rate_sets_only_the_pacing_and_simulated_time_advances_ts_per_tick() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let controller = spawn_controller(&ns, law, Answering::All);
    // Ts = 0.02 s (the default) at 1 kHz: 2 simulated seconds are 100 ticks, 0.1 s of wall time.
    let out = plant_sim(
        &[
            "run",
            "--mode",
            "realtime",
            "--namespace",
            ns.as_str(),
            "--rate",
            "1000",
            "--duration",
            "2",
            "--log",
            "log.csv",
            "--report",
            "report.json",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    controller.finish();
    let report = read_report(&dir.path().join("report.json"));
    check_counts(&report, 100);
    assert_eq!(report["rate_hz"], 1000.0);
    assert_eq!(report["sample_period_s"], 0.02);
    assert_eq!(report["duration_s"], 2.0);
    let log = Log::read(&dir.path().join("log.csv"));
    assert_eq!(log.rows.len(), 100);
    assert_eq!(log.num(99, "t"), 99.0 * 0.02);
}

#[test]
fn sigterm_ends_the_plant_cleanly_with_a_report() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    // 60 simulated seconds at 50 Hz: far longer than the test waits.
    let mut child = spawn_plant_sim(
        &["run", "--mode", "realtime", "--namespace", ns.as_str(), "--duration", "60", "--report", "report.json"],
        dir.path(),
    );
    // Wait for its first state: by then its signal handler is installed.
    let (node, _) = create_node(&ns, "observer").unwrap();
    let mut states =
        Subscriber::<StateMsg>::create(&node, &ns, 16, HELI, SequenceTracker::allowing_restarts("state")).unwrap();
    let mut waiter = Waiter::create(&node, &ns, Topic::State).unwrap();
    let guard = Instant::now();
    let mut seen = 0;
    while seen < 3 {
        assert!(guard.elapsed() < Duration::from_secs(30), "no state from the plant (hang guard)");
        let _ = waiter.wait(Duration::from_millis(50));
        while let Ok(Some(_)) = states.oldest() {
            seen += 1;
        }
    }
    let status = testkit::sigterm_and_wait(&mut child, Duration::from_secs(60), "plant_sim did not end on SIGTERM");
    let out = child.wait_with_output().unwrap();
    assert!(status.success(), "{status:?}: {}", stderr(&out));
    let report = read_report(&dir.path().join("report.json"));
    assert_eq!(report["stopped_by"], "sigterm");
    let ticks = u64_of(&report["ticks"]);
    assert!((2..3000).contains(&ticks), "{ticks}");
    assert_eq!(u64_of(&report["misses"]) + u64_of(&report["on_time"]), ticks);
    drop((states, waiter));
    // Its node is gone (not left behind as a dead node with stale shared memory).
    let nodes = list_nodes(Some(&ns)).unwrap();
    assert!(
        nodes.iter().all(|n| n.name.as_deref() != Some(&format!("{ns}/plant"))),
        "the plant's node is still listed: {nodes:?}"
    );
    drop(node);
}

#[test]
fn real_time_set_up_is_reported_step_by_step_and_a_refused_step_does_not_stop_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let controller = spawn_controller(&ns, law, Answering::All);
    // CPU 100000 does not exist: refused with the OS's reason, and the run goes on unpinned.
    let out = plant_sim(
        &[
            "run",
            "--mode",
            "realtime",
            "--namespace",
            ns.as_str(),
            "--rate",
            "1000",
            "--duration",
            "1",
            "--cpu",
            "100000",
            "--report",
            "report.json",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    controller.finish();
    let report = read_report(&dir.path().join("report.json"));
    check_counts(&report, 50);
    let steps = report["realtime_setup"].as_array().unwrap();
    assert_eq!(steps[0]["step"], "cpu 100000", "{report}");
    assert_eq!(steps[0]["granted"], false);
    assert!(steps[0]["reason"].as_str().is_some_and(|r| !r.is_empty()), "{report}");
    assert!(stderr(&out).contains("real-time set-up: cpu 100000: refused"), "{}", stderr(&out));
}

#[test]
fn sigterm_ends_a_slow_plant_between_ticks_and_it_still_writes_its_report_and_log() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    // One tick per 100 s: its first state would come long after the test's hang guard.
    let mut child = spawn_plant_sim(
        &[
            "run",
            "--mode",
            "realtime",
            "--namespace",
            ns.as_str(),
            "--rate",
            "0.01",
            "--duration",
            "60",
            "--report",
            "report.json",
            "--log",
            "log.csv",
        ],
        dir.path(),
    );
    // Its node is listed once create_node returned, and the signal handler is installed there;
    // then it sleeps towards its first tick.
    let guard = Instant::now();
    while !list_nodes(Some(&ns)).unwrap().iter().any(|n| n.name.as_deref() == Some(&format!("{ns}/plant"))) {
        assert!(guard.elapsed() < Duration::from_secs(30), "the plant's node never appeared (hang guard)");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(1));
    let status = testkit::sigterm_and_wait(
        &mut child,
        Duration::from_secs(30),
        "plant_sim slept through SIGTERM towards its 100 s tick",
    );
    let out = child.wait_with_output().unwrap();
    assert!(status.success(), "{status:?}: {}", stderr(&out));
    let report = read_report(&dir.path().join("report.json"));
    assert_eq!(report["stopped_by"], "sigterm", "{report}");
    assert_eq!(u64_of(&report["ticks"]), 0, "{report}");
    assert!(dir.path().join("log.csv").exists(), "the log is written too");
}
