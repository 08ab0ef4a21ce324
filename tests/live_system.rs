//! The live system end to end: the real trainer, controller and plant_sim over shared memory.
//! Needs the workspace's binaries built (`cargo test --workspace` builds them).

use ipc::{create_node, Namespace, Publisher, Subscriber, Topic, Waiter};
use ipc::{messages::ActionMsg, messages::InputDims, messages::SequenceTracker, messages::StateMsg};
use learner::Theta;
use mimic::binaries::Binaries;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use support::ThetaJson;

/// `<name>_report.json` of a `mimic run --out dir` (controller, plant or trainer).
/// Read as the process's report type first, so a missing or renamed field fails by name.
fn report(dir: &std::path::Path, name: &str) -> serde_json::Value {
    let path = dir.join(format!("{name}_report.json"));
    match name {
        "controller" => testkit::read_report_as::<controller::run::RunReport>(&path),
        "plant" => testkit::read_report_as::<plant_sim::run::RunReport>(&path),
        "trainer" => testkit::read_report_as::<trainer::run::report::TrainerReport>(&path),
        other => panic!("no report type for {other}"),
    }
}

/// `mimic run ARGS --config CONFIG --out DIR`, which must succeed; its JSON summary.
fn mimic_run(args: &[&str], config: &std::path::Path, dir: &std::path::Path) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .arg("run")
        .args(args)
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    summary(&out.stdout)
}

fn summary(stdout: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(stdout);
    let line = text.lines().find(|l| l.starts_with('{')).unwrap_or_else(|| panic!("no JSON summary in {text}"));
    serde_json::from_str(line).unwrap()
}

#[test]
fn in_lockstep_the_learner_converges_to_the_expert_within_ten_seconds() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--mode", "lockstep", "--duration", "20", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let s = summary(&out.stdout);
    assert_eq!(s["samples"], 1000, "20 s at Ts = 0.02 s");
    assert_eq!(s["failures"].as_array().unwrap().len(), 0, "{s}");
    // The unconstrained helicopter MPC is an LQR law, inside the hypothesis class; with the
    // expert's advice for 10 s (50 LMI refits) the learner must reproduce it to far better than
    // the paper's 1e-4 V at 10 s. 1e-5 V (the paper's figure at 100 s) leaves room for the
    // LMI's tolerance while still failing on any real error (a wrong feature, sign or delay).
    let at_10 = s["input_error_at"].as_array().unwrap().iter().find(|e| e["t"] == 10.0).expect("error at t = 10 s")
        ["value"]
        .as_f64()
        .unwrap_or_else(|| panic!("the input error at t = 10 s is known: {s}"));
    assert!(at_10 < 1e-5, "input error at 10 s: {at_10} V");
    assert!(s["theta_swaps"].as_u64().unwrap() >= 5, "θ was re-learned and swapped in while running: {s}");
    assert!(s["tracking_rms"].as_f64().unwrap().is_finite());
    for file in
        ["plant_log.csv", "trainer_log.csv", "controller_report.json", "plant_report.json", "trainer_report.json"]
    {
        assert!(dir.path().join(file).is_file(), "{file}");
    }
    // A clean end leaves nothing behind: every process dropped its node (and with it its
    // services' shared memory).
    let ns = Namespace::new(s["namespace"].as_str().unwrap()).unwrap();
    let left = ipc::list_nodes(Some(&ns)).unwrap();
    assert!(left.is_empty(), "nodes left in {ns:?} after the run: {left:?}");
}

/// `mimic run --horizon H` in lockstep on the hard expert (R = 1e-4: after each step of the square
/// wave the MPC saturates for up to 27 samples), the learner driving, the expert leaving at 40 s
/// as the reference steps, the 10 s after it held out; the trainer's report.
fn hard_expert_run(horizon: usize) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("hard.toml");
    std::fs::write(
        &config,
        "[expert]\nr = [1e-4]\n[run]\nduration = 50.0\nt_cut = 40.0\nrefit_every = 250\nrefit_growth = 0.25\n",
    )
    .unwrap();
    let s = mimic_run(&["--mode", "lockstep", "--horizon", &horizon.to_string()], &config, dir.path());
    assert_eq!(s["failures"].as_array().unwrap().len(), 0);
    report(dir.path(), "trainer")
}

#[test]
fn a_learner_horizon_learns_live_the_mpc_whose_saturation_outlasts_one_step() {
    let one_step = hard_expert_run(1);
    let after_cut = |r: &serde_json::Value| r["input_error_after_t_cut"]["max"].as_f64().unwrap();
    // The control: one quadratic of the first input cannot represent this MPC.
    assert!(after_cut(&one_step) > 1.0, "H = 1 after t_cut: {} V", after_cut(&one_step));

    let plan = hard_expert_run(20);
    assert_eq!(plan["horizon"], 20);
    let (samples, beyond) = (plan["samples"].as_u64().unwrap(), plan["samples_beyond_horizon"].as_u64().unwrap());
    assert_eq!(samples, 2000, "40 s of advice at Ts = 0.02 s");
    // Each step's arc starts with plans saturated beyond 20 inputs: those samples are left out.
    assert!(beyond > 0 && beyond < samples / 10, "{beyond} of {samples} samples beyond the horizon");
    assert_eq!(plan["fits"]["last_samples"].as_u64().unwrap(), samples - beyond);
    assert_eq!(plan["fits"]["failed"], 0);
    // With θ frozen at t_cut the 20-step learner drives through the next step's saturated arc
    // with the expert's input (issue 20's target: at most 1e-3 V).
    assert!(after_cut(&plan) <= 1e-3, "H = 20 after t_cut: {} V", after_cut(&plan));
}

#[test]
fn a_late_started_controller_takes_the_current_theta_before_its_first_tick() {
    let dir = tempfile::tempdir().unwrap();
    let bins = Binaries::locate().expect("workspace binaries");
    let ns = Namespace::unique("late").unwrap();
    // θ of an LQR-like law, as a file the trainer publishes as version 1.
    let theta = Theta::new(&[vec![0.0], vec![0.0], vec![40.0], vec![2.0], vec![0.0], vec![0.0]], &[vec![1.0]]).unwrap();
    let theta_path = dir.path().join("theta.json");
    std::fs::write(&theta_path, serde_json::to_string(&theta.to_file(None)).unwrap()).unwrap();
    let log = |name: &str| std::fs::File::create(dir.path().join(format!("{name}.log"))).unwrap();
    let mut trainer = Command::new(&bins.trainer)
        .args(["run", "--namespace", ns.as_str(), "--theta"])
        .arg(&theta_path)
        .stdout(Stdio::null())
        .stderr(log("trainer"))
        .spawn()
        .unwrap();
    // The trainer has been running for a while when the controller starts.
    std::thread::sleep(Duration::from_millis(800));
    let mut controller = Command::new(&bins.controller)
        .args(["run", "--namespace", ns.as_str(), "--max-ticks", "1", "--theta-wait-ms", "2000"])
        .stdout(Stdio::null())
        .stderr(log("controller"))
        .spawn()
        .unwrap();
    let (node, _) = create_node(&ns, "test-plant").unwrap();
    let states = Publisher::<StateMsg>::create(&node, &ns).unwrap();
    let mut actions =
        Subscriber::<ActionMsg>::create(&node, &ns, 16, InputDims { m: 1 }, SequenceTracker::allowing_restarts("a"))
            .unwrap();
    let mut waiter = Waiter::create(&node, &ns, Topic::Action).unwrap();
    states.publish(0, |m| m.fill(0.0, &[0.1, 0.0], &[0.2, 0.0], &[0.2], &[0.1])).unwrap();
    let logs = || {
        let read = |name: &str| std::fs::read_to_string(dir.path().join(format!("{name}.log"))).unwrap_or_default();
        format!("controller's log:\n{}\ntrainer's log:\n{}", read("controller"), read("trainer"))
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut refreshed = Instant::now();
    let version = loop {
        if let Some(a) = actions.latest().unwrap() {
            break a.theta_version;
        }
        if let Some(status) = controller.try_wait().unwrap() {
            // Its action may have arrived since the read above.
            match actions.latest().unwrap() {
                Some(a) => break a.theta_version,
                None => panic!("the controller ended ({status}) without an action we could read\n{}", logs()),
            }
        }
        assert!(Instant::now() < deadline, "no action from the late controller in 20 s\n{}", logs());
        // By the clock, whatever wakes us: a controller that subscribed after state 0 was sent
        // gets it (the history sample) only when the publisher refreshes its connections.
        if refreshed.elapsed() >= Duration::from_millis(50) {
            states.update_connections().unwrap();
            refreshed = Instant::now();
        }
        let _ = waiter.wait(Duration::from_millis(50));
    };
    // Version 1 (the file) or a newer one if the trainer's first fit on state 0 came first;
    // never 0, which is the controller's "no θ yet".
    assert!(version >= 1, "the first action already uses the running system's θ, got version {version}");
    let _ = controller.wait();
    // SAFETY: a signal to our own child, not yet reaped.
    unsafe {
        libc::kill(trainer.id() as libc::pid_t, libc::SIGTERM);
    }
    assert!(trainer.wait().unwrap().success(), "the trainer ends cleanly on SIGTERM");
}

#[test]
fn in_realtime_at_one_kilohertz_theta_is_hot_swapped_while_the_loop_runs() {
    let dir = tempfile::tempdir().unwrap();
    // Refits every 10 new samples, so that θ changes often in a short run.
    let config = dir.path().join("fast_refits.toml");
    std::fs::write(&config, "[run]\nrefit_every = 10\n").unwrap();
    // 60 simulated seconds at Ts = 0.02 s, paced at 1 kHz: 3000 ticks in 3 s of wall time.
    let s = mimic_run(&["--mode", "realtime", "--rate", "1000", "--duration", "60"], &config, dir.path());
    assert_eq!(s["samples"], 3000);
    assert!(s["theta_swaps"].as_u64().unwrap() >= 5, "{s}");
    assert_eq!(s["wake_mode"], "event", "the default wake-up: {s}");
    let by_cause = &s["controller_misses"];
    for key in ["controller", "scheduler", "preempted", "plant", "unanswered_states"] {
        assert!(by_cause[key].is_u64(), "the summary splits the misses by cause: {s}");
    }
    assert!(by_cause["preempted"].as_u64() <= by_cause["scheduler"].as_u64(), "{s}");
    let controller = report(dir.path(), "controller");
    // Timing is the machine's business (reported in the benchmarks, not asserted: how many
    // ticks are late, and for which cause, depends on the scheduler); behaviour is ours: every
    // tick answered, no heap allocation in any tick.
    // A loaded machine may wake the controller late, so that it answers the newest state and
    // counts the older ones as missed: every state is either answered or counted. Not exactly
    // 3000: the first few, published before its first wake-up, have no predecessor to show a
    // gap against, and the last few may still be unread when the launcher stops it.
    let ticks = controller["ticks"].as_u64().unwrap();
    let accounted = ticks + controller["missed_states"].as_u64().unwrap();
    assert!((2900..=3000).contains(&accounted), "{controller}");
    assert!(ticks >= 1500, "most states are answered: {controller}");
    assert_eq!(controller["tick_heap_allocations"], 0);
    // Until the trainer's first fit there is no θ (no --theta given): those ticks are not_ready
    // and carry the safe fallback; every other tick is solved to optimality.
    let counts = &controller["status_counts"];
    let solved_or_waiting = counts["optimal"].as_u64().unwrap() + counts["not_ready"].as_u64().unwrap();
    assert_eq!(solved_or_waiting, controller["ticks"].as_u64().unwrap(), "{counts}");
    assert!(counts["optimal"].as_u64().unwrap() >= 1000, "{counts}");
}

/// `mimic run --rt`: each process applies its part of the rig layout and reports every step,
/// granted or refused (a refusal — no privileges, a CPU that is not there — never stops a run).
#[test]
fn the_rt_layout_reaches_every_process_and_each_reports_its_steps() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--rt", "--mode", "realtime", "--rate", "200", "--duration", "4", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let report = |name: &str| report(dir.path(), name);
    let steps = |r: &serde_json::Value| -> Vec<String> {
        r["realtime_setup"].as_array().unwrap().iter().map(|s| s["step"].as_str().unwrap().to_string()).collect()
    };
    for (name, expected) in [
        ("plant", ["cpu 0", "sched_fifo 80", "mlockall"].as_slice()),
        ("controller", ["cpu 1", "sched_fifo 80", "mlockall"].as_slice()),
        ("trainer", ["cpu 1"].as_slice()),
    ] {
        let r = report(name);
        let done = steps(&r);
        for step in expected {
            assert!(done.iter().any(|s| s == step), "{name}: {step} not in {done:?}");
        }
        for s in r["realtime_setup"].as_array().unwrap() {
            assert!(s["granted"].as_bool().unwrap() || s["reason"].as_str().is_some(), "{name}: {s}");
        }
    }
    assert_eq!(report("plant")["ticks"], 200, "the run completes whatever was granted");
    assert_eq!(report("controller")["wake_mode"], "time-triggered", "the rig layout's wake-up");
}

/// `--controller-args` come after the layout's arguments, and the last wake-up mode given wins.
#[test]
fn the_rt_layouts_wake_up_can_be_overridden_with_the_event_and_its_rehearsal() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--rt", "--controller-args", "--event --rehearse", "--mode", "realtime", "--rate", "200"])
        .args(["--duration", "2", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let report = report(dir.path(), "controller");
    assert_eq!(report["wake_mode"], "event");
    assert_eq!(report["rehearse"], true, "{report}");
    let ticks = report["ticks"].as_u64().unwrap();
    assert!(ticks > 0, "the event-driven controller answered: {report}");
    // Rehearsed before the states that had not come yet when its timer fired (the scheduler
    // decides how many; that it rehearses at all is ours).
    let rehearsals = report["rehearsals"].as_u64().unwrap();
    assert!(rehearsals >= 1 && rehearsals <= ticks, "{report}");
    // The summary carries it whether or not there were misses; its misses line names it.
    assert_eq!(summary(&out.stdout)["rehearse"], true);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!stdout.contains("misses by cause") || stdout.contains("event wake-up, rehearsed"), "{stdout}");
}

/// A process plant given as first-order-plus-dead-time channels: the Wood–Berry column (two
/// inputs, two outputs, delays of one to seven minutes) at Ts = 60 s, its 14-state exact
/// realization simulated by plant_sim and used by the expert; the learner drives.
#[test]
fn an_fopdt_plant_with_delays_runs_live_and_the_learner_learns_its_mpc() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("wood_berry.toml");
    let zeros = |n: usize| format!("[{}]", vec!["0.0"; n].join(", "));
    let q = format!("[1.0, 1.0, 1.0, 1.0, {}]", ["0.0"; 10].join(", "));
    std::fs::write(
        &config,
        format!(
            "[plant]\nkind = \"fopdt\"\nsample_period = 60.0\nu_min = [-1.0, -1.0]\nu_max = [1.0, 1.0]\nx0 = {}\n\
             [plant.fopdt]\ngains = [[12.8, -18.9], [6.6, -19.4]]\ntime_constants = [[1002.0, 1260.0], [654.0, 864.0]]\n\
             delays = [[60.0, 180.0], [420.0, 180.0]]\n[expert]\nq = {q}\nr = [1.0, 1.0]\n\
             [reference]\nperiod = 6000.0\namplitude = 0.5\n[run]\nduration = 12000.0\n",
            zeros(14)
        ),
    )
    .unwrap();
    let s = mimic_run(&["--mode", "lockstep"], &config, dir.path());
    assert_eq!(s["samples"], 200);
    assert_eq!(s["failures"].as_array().unwrap().len(), 0, "{s}");
    let last = s["input_error_last"].as_f64().unwrap();
    assert!(last < 1e-6, "the learner's last input against the expert's: {last}");
    let trainer = report(dir.path(), "trainer");
    assert!(trainer["fits"]["count"].as_u64().unwrap() > 10 && trainer["fits"]["failed"] == 0, "{trainer}");
}

/// The shipped Shell fractionator, two days of it with the learner driving the last 16 hours
/// (at a learner horizon of 5, whose fits take a fraction of a second): the three processes run
/// in lockstep on the 33-state, three-input plant with its disturbances, and the learner holds
/// every input and rate bound while it tracks.
#[test]
fn the_shipped_fractionator_runs_live_and_the_learner_keeps_its_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let config = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/fractionator.toml");
    let s = mimic_run(&["--duration", "172800", "--t-cut", "115200", "--horizon", "5"], &config, dir.path());
    assert_eq!(s["samples"], 720, "two days at Ts = 4 min");
    assert_eq!(s["failures"].as_array().unwrap().len(), 0, "{s}");
    let trainer = report(dir.path(), "trainer");
    assert!(trainer["fits"]["count"].as_u64().unwrap() > 5 && trainer["fits"]["failed"] == 0, "{trainer}");
    let log = testkit::CsvLog::read(&dir.path().join("plant_log.csv"));
    let (mut learner_rows, mut previous) = (0, [0.0; 3]);
    for k in 0..log.rows.len() {
        let u: Vec<f64> = (0..3).map(|j| log.num(k, &format!("u_applied{j}"))).collect();
        if log.text(k, "source") == "learner" {
            learner_rows += 1;
            for j in 0..3 {
                assert!(u[j].abs() <= 0.5 + 1e-12, "k = {k}: u{j} = {}", u[j]);
                assert!((u[j] - previous[j]).abs() <= 0.2 + 1e-9, "k = {k}: u{j} moved by {}", u[j] - previous[j]);
            }
        }
        previous.copy_from_slice(&u);
    }
    assert_eq!(learner_rows, 240, "the learner drives after t_cut");
    // The learner's plans against the expert's advice on the states it drove.
    let after = trainer["input_error_after_t_cut"]["max"].as_f64().unwrap();
    assert!(after < 0.05, "largest input error after t_cut: {after}");
}
