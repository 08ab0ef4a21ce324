//! `plant_sim run --mode lockstep` end to end: the real binary against a fake controller (and a
//! fake trainer) in this process, each under its own namespace.

mod common;

use common::*;
use ipc::Namespace;
use std::time::Duration;

/// Saturates at first (30 V > 24 V), then regulates the pitch.
fn law(x: &[f64]) -> f64 {
    30.0 - 100.0 * x[0] - 5.0 * x[1]
}

fn expert_law(x: &[f64]) -> f64 {
    7.0 - 20.0 * x[0]
}

#[test]
fn every_sample_gets_the_controllers_action_and_matches_an_offline_run() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let controller = spawn_controller(&ns, law, Answering::All);
    let out = plant_sim(
        &[
            "run",
            "--mode",
            "lockstep",
            "--namespace",
            ns.as_str(),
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
    let sent = controller.finish();
    let report = read_report(&dir.path().join("report.json"));
    assert_eq!(report["mode"], "lockstep");
    assert_eq!(report["stopped_by"], "completed");
    assert_eq!(report["ticks"], 100);
    assert_eq!(report["misses"], 0);
    assert_eq!(report["on_time"], 100);
    assert_eq!(report["learner_ticks"], 100);
    assert_eq!(report["invalid_messages"]["total"], 0);
    assert_eq!(report["states_published"], 100);
    assert_eq!(report["duration_s"], 2.0);
    assert!(report["lateness_ns"].is_null() && report["drift_ns"].is_null());
    assert_eq!(sent, 100);

    let log = Log::read(&dir.path().join("log.csv"));
    assert_eq!(
        log.header.join(","),
        "k,t,x0,x1,r0,y0,u_applied0,u_learner0,u_expert0,source",
        "the documented columns"
    );
    assert_eq!(log.rows.len(), 100);
    let config = model::config::Config::default_config();
    let mut sim = plant_sim::Simulator::from_config(&config.plant, "default").unwrap();
    let mut saturated = 0;
    for k in 0..100 {
        assert_eq!(log.num(k, "k"), k as f64);
        assert_eq!(log.num(k, "t"), k as f64 * 0.02);
        let x = [log.num(k, "x0"), log.num(k, "x1")];
        for (i, (a, b)) in x.iter().zip(sim.state()).enumerate() {
            assert!((a - b).abs() <= 1e-12, "sample {k}: x{i} = {a}, offline {b}");
        }
        assert_eq!(log.num(k, "y0"), x[0]);
        assert_eq!(log.num(k, "r0"), 0.2);
        // Exactly the fake controller's action, for exactly this sample's state.
        let u = law(&x);
        assert_eq!(log.num(k, "u_learner0"), u, "sample {k}");
        assert_eq!(log.num(k, "u_applied0"), u.clamp(-24.0, 24.0), "sample {k}");
        assert!(log.num(k, "u_expert0").is_nan());
        assert_eq!(log.text(k, "source"), "learner");
        saturated += usize::from(u > 24.0);
        sim.step(&[law(sim.state())]).unwrap();
    }
    assert!(saturated > 0, "the law saturates at first, so the clamp is exercised");
}

#[test]
fn the_expert_drives_until_t_cut_when_the_trainer_is_awaited() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let config = write_config(dir.path(), "[run]\ndriver = \"expert\"\n");
    let controller = spawn_controller(&ns, law, Answering::All);
    let trainer = spawn_trainer(&ns, expert_law);
    let out = plant_sim(
        &[
            "run",
            "--mode",
            "lockstep",
            "--wait-trainer",
            "--namespace",
            ns.as_str(),
            "--config",
            config.to_str().unwrap(),
            "--duration",
            "1",
            "--t-cut",
            "0.5",
            "--log",
            "log.csv",
            "--report",
            "report.json",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    controller.finish();
    trainer.finish();
    let report = read_report(&dir.path().join("report.json"));
    assert_eq!(report["driver"], "expert");
    assert_eq!(report["t_cut_s"], 0.5);
    assert_eq!((report["expert_ticks"].as_u64(), report["learner_ticks"].as_u64()), (Some(25), Some(25)));
    let log = Log::read(&dir.path().join("log.csv"));
    assert_eq!(log.rows.len(), 50);
    for k in 0..50 {
        let x = [log.num(k, "x0"), log.num(k, "x1")];
        assert_eq!(log.num(k, "u_learner0"), law(&x));
        assert_eq!(log.num(k, "u_expert0"), expert_law(&x), "every sample got its expert message");
        let (want_source, want_u) = if k < 25 { ("expert", expert_law(&x)) } else { ("learner", law(&x)) };
        assert_eq!(log.text(k, "source"), want_source, "sample {k}");
        assert_eq!(log.num(k, "u_applied0"), want_u.clamp(-24.0, 24.0), "sample {k}");
    }
}

#[test]
fn the_driver_flag_overrides_the_config() {
    let dir = tempfile::tempdir().unwrap();
    let expert_config = write_config(dir.path(), "[run]\ndriver = \"expert\"\n");
    // --driver learner over a config where the expert drives; --driver expert over the default
    // (learner). The trainer answers in both runs, so only the driver decides the source.
    for (flag, config) in [("learner", Some(&expert_config)), ("expert", None)] {
        let ns = Namespace::unique("test").unwrap();
        let controller = spawn_controller(&ns, law, Answering::All);
        let trainer = spawn_trainer(&ns, expert_law);
        let mut args = vec!["run", "--mode", "lockstep", "--wait-trainer", "--namespace", ns.as_str()];
        if let Some(c) = config {
            args.extend(["--config", c.to_str().unwrap()]);
        }
        args.extend(["--driver", flag, "--duration", "1", "--log", "log.csv", "--report", "report.json"]);
        let out = plant_sim(&args, dir.path());
        assert!(out.status.success(), "--driver {flag}: {}", stderr(&out));
        controller.finish();
        trainer.finish();
        let report = read_report(&dir.path().join("report.json"));
        let want_expert_ticks = if flag == "expert" { 50 } else { 0 };
        assert_eq!(report["driver"], flag);
        assert_eq!(report["expert_ticks"], want_expert_ticks, "--driver {flag}");
        assert_eq!(report["learner_ticks"], 50 - want_expert_ticks, "--driver {flag}");
        let log = Log::read(&dir.path().join("log.csv"));
        assert_eq!(log.rows.len(), 50);
        for k in 0..50 {
            let x = [log.num(k, "x0"), log.num(k, "x1")];
            let u = if flag == "expert" { expert_law(&x) } else { law(&x) };
            assert_eq!(log.text(k, "source"), flag, "--driver {flag}, sample {k}");
            assert_eq!(log.num(k, "u_applied0"), u.clamp(-24.0, 24.0), "--driver {flag}, sample {k}");
        }
    }
}

#[test]
fn a_lockstep_wait_without_controller_times_out_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let config = write_config(dir.path(), "[run]\nlockstep_timeout = 0.3\n");
    let out = plant_sim(
        &[
            "run",
            "--mode",
            "lockstep",
            "--namespace",
            ns.as_str(),
            "--config",
            config.to_str().unwrap(),
            "--report",
            "report.json",
        ],
        dir.path(),
    );
    assert!(!out.status.success());
    let err = stderr(&out);
    for needle in ["lockstep", "0.3 s", "run.lockstep_timeout", "the controller's action", "sample 0"] {
        assert!(err.contains(needle), "{needle:?} missing from: {err}");
    }
    assert!(err.contains(&format!("{ns}/controller/action")), "{err}");
    let report = read_report(&dir.path().join("report.json"));
    assert_eq!(report["stopped_by"], "lockstep_timeout");
    assert_eq!(report["ticks"], 0);
}

#[test]
fn a_missing_trainer_is_named_when_it_is_awaited() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let config = write_config(dir.path(), "[run]\nlockstep_timeout = 0.3\n");
    let controller = spawn_controller(&ns, law, Answering::All);
    let out = plant_sim(
        &[
            "run",
            "--mode",
            "lockstep",
            "--wait-trainer",
            "--namespace",
            ns.as_str(),
            "--config",
            config.to_str().unwrap(),
        ],
        dir.path(),
    );
    controller.finish();
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("the trainer's expert message") && err.contains("sample 0"), "{err}");
    assert!(err.contains(&format!("{ns}/trainer/expert")), "{err}");
}

#[test]
fn bad_flags_and_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["run", "--rate", "-5"], "--rate: -5 is not a non-negative rate in Hz"),
        // The bounds of run.rate_hz, in its words: a period of at most a day, at least 1 µs.
        (&["run", "--rate", "1e-10"], "--rate: 0.0000000001 Hz is outside 0.000011574074074074073..=1000000 Hz"),
        (&["run", "--rate", "1e9"], "--rate: 1000000000 Hz is outside 0.000011574074074074073..=1000000 Hz"),
        (&["run", "--duration", "0"], "--duration: 0 is not a positive number"),
        (&["run", "--duration", "0.001"], "--duration: 0.001 s is shorter than one sample period"),
        (&["run", "--t-cut", "nan"], "--t-cut: NaN"),
        (&["run", "--namespace", "a/b"], "invalid value 'a/b' for '--namespace <NS>'"),
        (&["run", "--config", "missing.toml"], "missing.toml"),
        (&["run", "--report", "no/such/dir/r.json"], "--report: no/such/dir/r.json"),
        (&["run", "--mode", "fast"], "fast"),
        (&["run", "--driver", "boss"], "invalid value 'boss' for '--driver <DRIVER>'"),
        (&["run", "--driver", "Expert"], "invalid value 'Expert' for '--driver <DRIVER>'"),
    ];
    for (args, want) in cases {
        let out = plant_sim(args, dir.path());
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = stderr(&out);
        assert!(err.contains(want), "{args:?}: {want:?} not in {err}");
    }
}

/// The fake controller process of the restart tests (run by them, not on its own).
#[test]
#[ignore = "helper process: started and SIGKILLed by the controller-restart tests"]
fn controller_process() {
    controller_process_main();
}

const HELPER: &str = "controller_process";

#[test]
fn a_sigkilled_and_restarted_controller_continues_the_lockstep_run_without_losing_or_doubling_samples() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let plant = spawn_plant_sim(
        &[
            "run",
            "--mode",
            "lockstep",
            "--namespace",
            ns.as_str(),
            "--duration",
            "2",
            "--log",
            "log.csv",
            "--report",
            "report.json",
        ],
        dir.path(),
    );
    // The first controller answers samples 0..40 and hangs on sample 40; it is then SIGKILLed,
    // leaving its node, its publisher (the action topic's only one) and its listener behind.
    let mut first = ControllerProcess::start(HELPER, &ns, 1, Some(40));
    assert_eq!(first.wait_for_line("stalled at"), "stalled at 40");
    first.kill();
    // The plant keeps waiting for action 40 (default run.lockstep_timeout 10 s), refreshing its
    // state publisher's connections every wait slice.
    std::thread::sleep(Duration::from_millis(300));
    // The new controller cleans the dead node up at start, takes its publisher slot, receives
    // the pending state 40 from the history and answers it with the second law.
    let second = ControllerProcess::start(HELPER, &ns, 2, None);
    let out = wait_with_limit(plant, Duration::from_secs(60));
    second.terminate();
    assert!(out.status.success(), "{}", stderr(&out));

    let report = read_report(&dir.path().join("report.json"));
    assert_eq!(report["stopped_by"], "completed");
    assert_eq!(report["ticks"], 100);
    assert_eq!(report["misses"], 0, "lockstep waits: no sample goes without its action");
    assert_eq!(report["learner_ticks"], 100);
    assert_eq!(report["states_published"], 100, "no state published twice");
    assert_eq!(report["late_actions"], 0, "no action for a past sample (none answered twice)");
    assert_eq!(report["invalid_messages"]["total"], 0, "the new session is not an error");

    let log = Log::read(&dir.path().join("log.csv"));
    assert_eq!(log.rows.len(), 100);
    let (law1, law2) = (process_law(1), process_law(2));
    let config = model::config::Config::default_config();
    let mut sim = plant_sim::Simulator::from_config(&config.plant, "default").unwrap();
    for k in 0..100 {
        assert_eq!(log.num(k, "k"), k as f64, "one row per sample, in order");
        let x = [log.num(k, "x0"), log.num(k, "x1")];
        for (i, (a, b)) in x.iter().zip(sim.state()).enumerate() {
            assert!((a - b).abs() <= 1e-12, "sample {k}: x{i} = {a}, offline {b}");
        }
        // Samples before the kill answered by the first controller, from 40 on by the second,
        // each for exactly this sample's state.
        let law = if k < 40 { law1 } else { law2 };
        assert_eq!(log.num(k, "u_learner0"), law(&x), "sample {k}");
        assert_eq!(log.num(k, "u_applied0"), law(&x).clamp(-24.0, 24.0), "sample {k}");
        assert_eq!(log.text(k, "source"), "learner", "sample {k}");
        sim.step(&[law(sim.state())]).unwrap();
    }
}

#[test]
fn a_controller_outage_longer_than_the_lockstep_timeout_ends_the_run_naming_the_action_awaited() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let config = write_config(dir.path(), "[run]\nlockstep_timeout = 0.5\n");
    let plant = spawn_plant_sim(
        &[
            "run",
            "--mode",
            "lockstep",
            "--namespace",
            ns.as_str(),
            "--config",
            config.to_str().unwrap(),
            "--duration",
            "2",
            "--log",
            "log.csv",
            "--report",
            "report.json",
        ],
        dir.path(),
    );
    let mut first = ControllerProcess::start(HELPER, &ns, 1, Some(30));
    assert_eq!(first.wait_for_line("stalled at"), "stalled at 30");
    first.kill();
    let out = wait_with_limit(plant, Duration::from_secs(60));
    assert!(!out.status.success(), "the run must fail when the controller never comes back");
    let err = stderr(&out);
    for needle in ["lockstep", "0.5 s", "run.lockstep_timeout", "the controller's action", "sample 30", "t = 0.6 s"] {
        assert!(err.contains(needle), "{needle:?} missing from: {err}");
    }
    assert!(err.contains(&format!("{ns}/controller/action")), "{err}");
    let report = read_report(&dir.path().join("report.json"));
    assert_eq!(report["stopped_by"], "lockstep_timeout");
    assert_eq!(report["ticks"], 30, "samples 0..30 were stepped, 30 was not");
    assert_eq!(report["states_published"], 31);
    let log = Log::read(&dir.path().join("log.csv"));
    assert_eq!(log.rows.len(), 30, "the log holds every stepped sample");
    assert_eq!(log.num(29, "k"), 29.0);
}

#[test]
fn a_reader_that_subscribes_again_gets_the_pending_state_while_other_publishers_keep_waking_the_plant() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("test").unwrap();
    let config = write_config(dir.path(), "[run]\nlockstep_timeout = 3\n");
    let controller = spawn_controller(&ns, law, Answering::All);
    let relay = spawn_relay_that_resubscribes(&ns, expert_law, 10);
    let out = plant_sim(
        &[
            "run",
            "--mode",
            "lockstep",
            "--wait-trainer",
            "--namespace",
            ns.as_str(),
            "--config",
            config.to_str().unwrap(),
            "--duration",
            "1",
            "--report",
            "report.json",
        ],
        dir.path(),
    );
    controller.finish();
    assert!(out.status.success(), "the pending state reached the new subscriber: {}", stderr(&out));
    assert_eq!(relay.finish(), 50, "every sample answered once, sample 10 after the resubscription");
    let report = read_report(&dir.path().join("report.json"));
    assert_eq!((report["ticks"].as_u64(), report["states_published"].as_u64()), (Some(50), Some(50)));
}
