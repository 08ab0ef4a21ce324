//! `plant_sim run --mode lockstep` end to end: the real binary against a fake controller (and a
//! fake trainer) in this process, each under its own namespace.

mod common;

use common::*;
use shared::ipc::Namespace;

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
    let config = shared::config::Config::default_config();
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
        (&["run", "--rate", "-5"], "--rate: -5 is not a positive rate"),
        (&["run", "--duration", "0"], "--duration: 0 is not a positive number"),
        (&["run", "--duration", "0.001"], "--duration: 0.001 s is shorter than one sample period"),
        (&["run", "--t-cut", "nan"], "--t-cut: NaN"),
        (&["run", "--namespace", "a/b"], "--namespace: \"a/b\""),
        (&["run", "--config", "missing.toml"], "missing.toml"),
        (&["run", "--report", "no/such/dir/r.json"], "--report: no/such/dir/r.json"),
        (&["run", "--mode", "fast"], "fast"),
    ];
    for (args, want) in cases {
        let out = plant_sim(args, dir.path());
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = stderr(&out);
        assert!(err.contains(want), "{args:?}: {want:?} not in {err}");
    }
}
