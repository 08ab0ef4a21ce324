//! The trainer on another host: the real processes with the trainer in a namespace of its own
//! behind two bridges that relay over Zenoh on loopback (explicit endpoints, scouting off).

use ipc::Namespace;
use mimic::binaries::Binaries;
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};
use testkit::files::{read_report_as, CsvLog};
use testkit::process::{sigterm_all, spawn_run_logged};

/// A stretch of samples without advice: its first and last sample times, s.
type Gap = (f64, f64);

fn free_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    format!("tcp/127.0.0.1:{port}")
}

/// `mimic run ARGS --out DIR` to its end; the summary's JSON line.
fn mimic_run(args: &[&str], dir: &Path) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_mimic")).arg("run").args(args).arg("--out").arg(dir).output().unwrap();
    assert!(out.status.success(), "mimic run {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    testkit::files::last_json_line(&out.stdout)
}

/// Samples k whose action used a θ other than the one acknowledged at k − 1 or at k − 2: in
/// lockstep θ_k is out before the plant steps to k + 1, and the controller stages it between
/// ticks, so the action of k + 1 uses θ_k, or θ_{k−1} when the state of k + 1 woke the
/// controller before it had staged θ_k (which is the usual case: it sleeps on the state's event).
/// Which of the two is timing; anything else (older, or newer than acknowledged) is wrong.
fn theta_out_of_order(dir: &Path) -> Vec<(usize, u64, u64, u64)> {
    let log = CsvLog::read(&dir.join("trainer_log.csv"));
    let used = log.numbers("theta_version_used_by_learner");
    let published = log.numbers("theta_version_published");
    (2..used.len())
        .filter(|&k| used[k] != published[k - 1] && used[k] != published[k - 2])
        .map(|k| (k, used[k] as u64, published[k - 1] as u64, published[k - 2] as u64))
        .collect()
}

/// The θ version each action of the learner used, by k, from the trainer's log.
fn versions_used(dir: &Path) -> Vec<String> {
    CsvLog::read(&dir.join("trainer_log.csv"))
        .texts("theta_version_used_by_learner")
        .into_iter()
        .map(String::from)
        .collect()
}

/// The k of the trainer's log rows without the learner's action (its θ version left empty).
fn actions_missing(dir: &Path) -> Vec<usize> {
    versions_used(dir).iter().enumerate().filter(|(_, v)| v.is_empty()).map(|(k, _)| k).collect()
}

#[test]
fn in_lockstep_across_zenoh_the_learner_converges_and_each_action_uses_the_theta_acknowledged_before_it() {
    let dir = tempfile::tempdir().unwrap();
    let (local, remote) = (dir.path().join("local"), dir.path().join("remote"));
    let one_host = mimic_run(&["--duration", "20"], &local);
    let bridged = mimic_run(&["--duration", "20", "--over-zenoh"], &remote);
    let at_10 = |s: &serde_json::Value| s["input_error_at"].as_array().unwrap()[1]["value"].as_f64().unwrap();
    assert!(at_10(&bridged) <= 1e-5, "input error at t = 10 s across the bridge: {}", at_10(&bridged));
    assert!(at_10(&one_host) <= 1e-5);
    // The θ each action used is the one acknowledged just before, across the network as on one
    // host, and the trainer published as many versions (its refits wait in lockstep).
    assert_eq!(versions_used(&remote).len(), 1000);
    assert_eq!(theta_out_of_order(&local), [], "(k, used, acknowledged at k − 1, at k − 2), one host");
    assert_eq!(theta_out_of_order(&remote), [], "(k, used, acknowledged at k − 1, at k − 2), across the bridge");
    assert_eq!(bridged["theta_version"], one_host["theta_version"]);
    for b in bridged["bridges"].as_array().unwrap() {
        assert_eq!(b["refused"], 0, "{b}");
        assert!(b["relayed_out"].as_u64().unwrap() >= 1000 && b["relayed_in"].as_u64().unwrap() >= 1000, "{b}");
    }
    read_report_as::<bridge::report::BridgeReport>(&remote.join("bridge_rig_report.json"));
}

/// One rig's processes by hand: plant and controller in `rig`, trainer in `trainer_ns`, a
/// bridge on each side.
struct Rig {
    children: Vec<(&'static str, Child)>,
}

impl Drop for Rig {
    fn drop(&mut self) {
        let mut children: Vec<Child> = self.children.drain(..).map(|(_, c)| c).collect();
        sigterm_all(&mut children);
    }
}

fn bridge_args<'a>(side: &'a str, rig: &'a str, flag: &'a str, endpoint: &'a str, report: &'a str) -> Vec<&'a str> {
    vec!["--side", side, "--rig", rig, flag, endpoint, "--report", report]
}

#[test]
fn a_killed_bridge_costs_the_realtime_controller_no_tick_and_advice_resumes_within_a_second_of_its_restart() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).display().to_string();
    let bins = Binaries::locate().expect("workspace binaries");
    let rig = Namespace::unique("zkill").unwrap();
    let trainer_ns = Namespace::unique("zkill-t").unwrap();
    let endpoint = free_endpoint();
    let (rig_report, trainer_report) = (d("bridge_rig.json"), d("bridge_trainer.json"));
    let spawn_bridge = |side: &str, ns: &Namespace, log: &str, report: &str| {
        let flag = if side == "rig" { "--listen" } else { "--connect" };
        spawn_run_logged(
            &bins.bridge,
            ns.as_str(),
            &dir.path().join(log),
            &bridge_args(side, rig.as_str(), flag, &endpoint, report),
        )
    };
    let mut system = Rig { children: Vec::new() };
    system.children.push(("bridge_rig", spawn_bridge("rig", &rig, "bridge_rig.log", &rig_report)));
    system
        .children
        .push(("bridge_trainer", spawn_bridge("trainer", &trainer_ns, "bridge_trainer.log", &trainer_report)));
    let ready = dir.path().join("trainer.ready");
    let trainer_args = ["--mode", "realtime", "--ready-file", ready.to_str().unwrap()];
    system.children.push((
        "trainer",
        spawn_run_logged(&bins.trainer, trainer_ns.as_str(), &dir.path().join("trainer.log"), &trainer_args),
    ));
    assert!(testkit::files::wait_for_file(&ready, Duration::from_secs(30)), "the trainer became ready");
    let ready = dir.path().join("controller.ready");
    let (controller_report, plant_report, plant_log) = (d("controller.json"), d("plant.json"), d("plant.csv"));
    let controller_args = ["--report", controller_report.as_str(), "--ready-file", ready.to_str().unwrap()];
    system.children.push((
        "controller",
        spawn_run_logged(&bins.controller, rig.as_str(), &dir.path().join("controller.log"), &controller_args),
    ));
    assert!(testkit::files::wait_for_file(&ready, Duration::from_secs(30)), "the controller became ready");
    let plant_args =
        ["--mode", "realtime", "--rate", "50", "--duration", "14", "--report", &plant_report, "--log", &plant_log];
    let mut plant = spawn_run_logged(&bins.plant_sim, rig.as_str(), &dir.path().join("plant.log"), &plant_args);
    let started = Instant::now();
    let at = |s: f64| {
        let wait = Duration::from_secs_f64(s).saturating_sub(started.elapsed());
        std::thread::sleep(wait);
    };
    // The rig's bridge killed at 4 s and restarted at 5 s; the trainer's at 8 s and 9 s.
    for (index, kill_s, restart_s) in [(0usize, 4.0, 5.0), (1, 8.0, 9.0)] {
        at(kill_s);
        let (name, child) = &mut system.children[index];
        child.kill().unwrap();
        child.wait().unwrap();
        at(restart_s);
        let name = *name;
        let (side, ns) = if name == "bridge_rig" { ("rig", &rig) } else { ("trainer", &trainer_ns) };
        let report = if side == "rig" { &rig_report } else { &trainer_report };
        system.children[index].1 = spawn_bridge(side, ns, &format!("{name}.2.log"), report);
    }
    assert!(plant.wait().unwrap().success(), "the plant ran to its end");
    drop(system);

    let plant = read_report_as::<plant_sim::run::RunReport>(Path::new(&plant_report));
    assert_eq!(plant["misses"], 0, "the plant missed no action of the controller: {plant}");
    let controller = read_report_as::<controller::run::RunReport>(Path::new(&controller_report));
    assert_eq!(controller["missed_states"], 0, "the controller answered every state");
    assert_eq!(controller["theta_rejected"], 0, "no θ the controller had already came back to it");
    // The samples without the expert's advice: two gaps, each from a kill to at most a second
    // after the restart (1 s down + 1 s = 100 samples at 50 Hz), advice everywhere else after the
    // first second.
    let log = CsvLog::read(Path::new(&plant_log));
    let t = log.numbers("t");
    let without: Vec<f64> = log
        .texts("u_expert0")
        .iter()
        .zip(&t)
        .filter(|(u, &t)| t >= 1.0 && u.parse::<f64>().map_or(true, |v| !v.is_finite()))
        .map(|(_, &t)| t)
        .collect();
    let mut gaps: Vec<Gap> = Vec::new();
    for &t in &without {
        match gaps.last_mut() {
            Some(gap) if t - gap.1 < 0.05 => gap.1 = t,
            _ => gaps.push((t, t)),
        }
    }
    eprintln!("advice missing from … to … s: {gaps:?}");
    // Down for a second each (the kill and the restart 1 s apart): advice cannot cross then, and
    // must be back within a second of the restart. A late sample elsewhere is this loaded
    // machine's scheduler (the advice target itself is measured in BENCHMARKS.md): a few, short.
    let (outages, others): (Vec<Gap>, Vec<Gap>) = gaps.iter().partition(|(from, to)| to - from >= 0.5);
    assert_eq!(outages.len(), 2, "advice missing during each of the two outages: {gaps:?}");
    for (from, to) in &outages {
        assert!(to - from <= 2.0, "advice resumed within a second of the restart: missing from {from} s to {to} s");
    }
    assert!(others.iter().all(|(from, to)| to - from <= 0.1), "no other long gap in the advice: {gaps:?}");
    let bridge = read_report_as::<bridge::report::BridgeReport>(Path::new(&trainer_report));
    assert_eq!(bridge["topics"][0]["refused"]["total"], 0, "{bridge}");
}

/// Who trains the two rigs of [`two_rigs_in_lockstep`].
#[derive(Clone, Copy, PartialEq, Eq)]
enum Trainers {
    /// A trainer per rig, each in its own namespace.
    PerRig,
    /// One trainer serving both rigs' namespaces with one learner (`--pool`).
    Pooled,
}

/// Two rigs (plant and controller each) and the trainer host on one Zenoh network, a bridge on
/// each side of each rig, run for 10 s in lockstep to the plants' ends. In `dir`: `plant{i}.json`,
/// `{i}-bridge_rig.json`, `{i}-bridge_trainer.json`; per rig `{i}-trainer.json` and
/// `{i}-trainer_log.csv`, or for the pool `trainer.<ns>.json` and `trainer_log.<ns>.csv`. Returns
/// the rigs' namespaces and their trainers'.
fn two_rigs_in_lockstep(dir: &Path, trainers: Trainers) -> Vec<(Namespace, Namespace)> {
    let bins = Binaries::locate().expect("workspace binaries");
    let endpoints = [free_endpoint(), free_endpoint()];
    let connect_both = ["--connect", endpoints[0].as_str(), "--connect", endpoints[1].as_str()];
    let mut system = Rig { children: Vec::new() };
    let rigs: Vec<(Namespace, Namespace)> =
        (0..2).map(|_| (Namespace::unique("zrig").unwrap(), Namespace::unique("ztrn").unwrap())).collect();
    let f = |name: String| dir.join(name);
    let start_trainer = |system: &mut Rig, ns: &str, name: &str, extra: &[&str]| {
        let (ready, report, log) =
            (f(format!("{name}.ready")), f(format!("{name}.json")), f(format!("{name}_log.csv")));
        let mut args = vec!["--ready-file", ready.to_str().unwrap(), "--report", report.to_str().unwrap()];
        args.extend(["--log", log.to_str().unwrap()]);
        args.extend(extra);
        system.children.push(("trainer", spawn_run_logged(&bins.trainer, ns, &f(format!("{name}.log")), &args)));
        assert!(testkit::files::wait_for_file(&ready, Duration::from_secs(30)), "{name} became ready");
    };
    if trainers == Trainers::Pooled {
        start_trainer(&mut system, rigs[0].1.as_str(), "trainer", &["--pool", rigs[1].1.as_str()]);
    }
    for (i, (rig, trainer_ns)) in rigs.iter().enumerate() {
        let rig_report = f(format!("{i}-bridge_rig.json")).display().to_string();
        let args = bridge_args("rig", rig.as_str(), "--listen", &endpoints[i], &rig_report);
        let log = f(format!("{i}-bridge_rig.log"));
        system.children.push(("bridge_rig", spawn_run_logged(&bins.bridge, rig.as_str(), &log, &args)));
        // The trainer host's bridge of this rig connects to both rigs: one Zenoh network, where
        // only the rig's name in the keys keeps the two apart.
        let trainer_report = f(format!("{i}-bridge_trainer.json")).display().to_string();
        let mut args = vec!["--side", "trainer", "--rig", rig.as_str(), "--report", trainer_report.as_str()];
        args.extend(connect_both);
        let log = f(format!("{i}-bridge_trainer.log"));
        system.children.push(("bridge_trainer", spawn_run_logged(&bins.bridge, trainer_ns.as_str(), &log, &args)));
        if trainers == Trainers::PerRig {
            start_trainer(&mut system, trainer_ns.as_str(), &format!("{i}-trainer"), &[]);
        }
        let ready = f(format!("controller{i}.ready"));
        let args = ["--ready-file", ready.to_str().unwrap()];
        let log = f(format!("controller{i}.log"));
        system.children.push(("controller", spawn_run_logged(&bins.controller, rig.as_str(), &log, &args)));
        assert!(testkit::files::wait_for_file(&ready, Duration::from_secs(30)), "controller {i} became ready");
    }
    // Both bridges of each rig have met before the plants start (each puts what the other reads).
    std::thread::sleep(Duration::from_secs(2));
    let mut plants = Vec::new();
    for (i, (rig, _)) in rigs.iter().enumerate() {
        let report = f(format!("plant{i}.json")).display().to_string();
        let args = ["--mode", "lockstep", "--wait-trainer", "--duration", "10", "--report", report.as_str()];
        plants.push(spawn_run_logged(&bins.plant_sim, rig.as_str(), &f(format!("plant{i}.log")), &args));
    }
    for (i, plant) in plants.iter_mut().enumerate() {
        assert!(plant.wait().unwrap().success(), "plant {i} ran to its end in lockstep with its trainer");
    }
    drop(system);
    for i in 0..2 {
        for side in ["bridge_rig", "bridge_trainer"] {
            let bridge = read_report_as::<bridge::report::BridgeReport>(&f(format!("{i}-{side}.json")));
            for topic in bridge["topics"].as_array().unwrap() {
                assert_eq!(topic["refused"]["total"], 0, "{side} {i}: {topic}");
            }
        }
    }
    rigs
}

#[test]
fn two_rigs_on_one_zenoh_network_are_each_served_by_their_own_trainer_and_nothing_crosses_between_them() {
    let dir = tempfile::tempdir().unwrap();
    two_rigs_in_lockstep(dir.path(), Trainers::PerRig);
    for i in 0..2 {
        let plant = read_report_as::<plant_sim::run::RunReport>(&dir.path().join(format!("plant{i}.json")));
        let trainer =
            read_report_as::<trainer::run::report::TrainerReport>(&dir.path().join(format!("{i}-trainer.json")));
        assert_eq!(plant["ticks"], 500);
        assert_eq!(trainer["states_received"], plant["states_published"], "trainer {i} saw its own rig's states only");
        assert_eq!(trainer["invalid_messages"]["total"], 0, "trainer {i}");
        assert_eq!(trainer["pooled_with"], serde_json::json!([]));
        assert_eq!(trainer["fits"]["from_pool"], 0, "trainer {i} fitted on its own rig's samples only");
        let last_fit = trainer["fits"]["last_samples"].as_u64().unwrap();
        assert!(last_fit <= trainer["samples"].as_u64().unwrap(), "trainer {i}'s dataset: {last_fit} rows");
    }
}

#[test]
fn one_pooled_trainer_learns_from_both_rigs_into_one_dataset_and_publishes_every_theta_to_both() {
    let dir = tempfile::tempdir().unwrap();
    let rigs = two_rigs_in_lockstep(dir.path(), Trainers::Pooled);
    let mut samples = Vec::new();
    for (i, (_, trainer_ns)) in rigs.iter().enumerate() {
        let other = rigs[1 - i].1.as_str();
        let plant = read_report_as::<plant_sim::run::RunReport>(&dir.path().join(format!("plant{i}.json")));
        let trainer = read_report_as::<trainer::run::report::TrainerReport>(
            &dir.path().join(format!("trainer.{trainer_ns}.json")),
        );
        assert_eq!(plant["ticks"], 500);
        assert_eq!(trainer["namespace"], trainer_ns.as_str());
        assert_eq!(trainer["pooled_with"], serde_json::json!([other]));
        assert_eq!(trainer["states_received"], plant["states_published"], "rig {i}: each rig's states answered");
        assert_eq!(trainer["invalid_messages"]["total"], 0, "rig {i}");
        samples.push(trainer["samples"].as_u64().unwrap());
        let last_fit = trainer["fits"]["last_samples"].as_u64().unwrap();
        assert!(
            last_fit > trainer["samples"].as_u64().unwrap() + 400,
            "rig {i}'s last fit ran on both rigs' samples: {last_fit} rows, {} of its own",
            trainer["samples"]
        );
        // θ learnt from the pool drives each rig's controller: its input error against its own
        // rig's expert, from t = 5 s on.
        let log = CsvLog::read(&dir.path().join(format!("trainer_log.{trainer_ns}.csv")));
        let late: Vec<f64> = log
            .numbers("t")
            .iter()
            .zip(log.numbers("input_error"))
            .filter(|(t, _)| **t >= 5.0)
            .map(|(_, e)| e)
            .collect();
        assert!(late.len() >= 240, "rig {i}: {} late samples", late.len());
        let worst = late.iter().copied().fold(0.0, f64::max);
        assert!(worst <= 1e-5, "rig {i}: input error from t = 5 s up to {worst:e} V");
        eprintln!("rig {i}: input error from t = 5 s ≤ {worst:e} V; fits {}", trainer["fits"]);
        // The other rig's fits were published to this rig too.
        let fits = &trainer["fits"];
        assert!(fits["from_pool"].as_u64().unwrap() >= 10, "rig {i}: {fits}");
        assert_eq!(fits["failed"], 0, "rig {i}: {fits}");
    }
    assert!(samples.iter().all(|&s| s >= 450), "both rigs learnt from: {samples:?}");
}

#[test]
fn in_lockstep_a_killed_bridge_is_restarted_and_the_run_resumes_where_it_stood() {
    let dir = tempfile::tempdir().unwrap();
    let (local, remote) = (dir.path().join("local"), dir.path().join("remote"));
    let one_host = mimic_run(&["--duration", "100"], &local);
    let ns = Namespace::unique("zlock").unwrap();
    let mimic = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--duration", "100", "--over-zenoh", "--namespace", ns.as_str(), "--out"])
        .arg(&remote)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Each bridge SIGKILLed once while the plant waits on it; the launcher restarts it.
    let kill = |side: &str| {
        let pattern = format!("--namespace {ns}[-a-z]* --side {side}");
        let status = Command::new("pkill").args(["-KILL", "-f", "--", &pattern]).status().unwrap();
        assert!(status.success(), "a {side} bridge was running to kill ({pattern})");
    };
    let plant_log = remote.join("plant_log.csv");
    let start = Instant::now();
    while !remote.join("plant_sim.log").exists() {
        assert!(start.elapsed() < Duration::from_secs(60), "the plant started");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(1500));
    kill("rig");
    std::thread::sleep(Duration::from_millis(1500));
    kill("trainer");
    let out = mimic.wait_with_output().unwrap();
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    assert!(
        text(&out.stdout).contains("{\""),
        "mimic run printed no summary: {}{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    let bridged = testkit::files::last_json_line(&out.stdout);
    // The run says which children failed (the two killed bridges, and nothing else).
    let failures: Vec<&str> = bridged["failures"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
    assert_eq!(failures.len(), 2, "{failures:?}");
    assert!(failures.iter().all(|f| f.starts_with("bridge_") && f.ends_with("signal 9")), "{failures:?}");
    assert!(!out.status.success(), "a run with failed children says so in its exit status");
    assert!(plant_log.exists());
    assert_eq!(bridged["samples"], 5000, "the plant ran every sample");
    let restarts: Vec<(String, u64)> = bridged["restarts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r[0].as_str().unwrap().to_string(), r[1].as_u64().unwrap()))
        .collect();
    assert!(
        restarts.contains(&("bridge_rig".into(), 1)) && restarts.contains(&("bridge_trainer".into(), 1)),
        "{restarts:?}"
    );
    // The trainer missed no state (the resends carried what the outages held up): each action
    // used the θ acknowledged just before, as on one host, and as many θ versions came out.
    assert_eq!(versions_used(&remote).len(), 5000);
    assert_eq!(actions_missing(&remote), [] as [usize; 0], "states whose action the trainer never got");
    assert_eq!(theta_out_of_order(&remote), [], "(k, used, acknowledged at k − 1, at k − 2)");
    assert_eq!(bridged["theta_version"], one_host["theta_version"]);
}
