//! Process faults and solver faults, for real (issue 7, points 1 and 3): the real binaries are
//! started, SIGKILLed and restarted; solver faults are provoked through configuration and
//! flags. Each test has its own namespace. Realtime runs tick at 200 Hz so a loaded 2-core
//! machine keeps up; nothing here asserts timing — only behaviour (who answered, with which θ,
//! what was applied, what was counted). The one figure measured (controller restart → first
//! action) is printed, not asserted; BENCHMARKS.md "Faults" records it.
//!
//! The tests run one at a time (a file-wide lock): each starts three processes, and several
//! such systems at once on two cores would turn every run into a scheduling test.
//!
//! Needs the workspace's binaries built (`cargo test` builds them for the root package's tests).

use ipc::{create_node, list_nodes, Namespace, NodeLiveness, Subscriber};
use ipc::{
    messages::ActionMsg, messages::InputDims, messages::SequenceTracker, messages::ThetaDims, messages::ThetaMsg,
};
use learner::Theta;
use mimic::binaries::Binaries;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use support::ThetaJson;

/// One system at a time (see the module docs).
fn one_at_a_time() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A temporary directory, the binaries and a unique namespace.
struct Rig {
    dir: tempfile::TempDir,
    bins: Binaries,
    ns: Namespace,
}

impl Rig {
    fn new(prefix: &str) -> Rig {
        Rig {
            dir: tempfile::tempdir().unwrap(),
            bins: Binaries::locate().expect("workspace binaries"),
            ns: Namespace::unique(prefix).unwrap(),
        }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    /// A θ file of an LQR-like law (pitch-error gain `gain`, rate gain `gain / 20`).
    fn theta_file(&self, name: &str, gain: f64) -> PathBuf {
        let theta =
            Theta::new(&[vec![0.0], vec![0.0], vec![gain], vec![gain / 20.0], vec![0.0], vec![0.0]], &[vec![1.0]])
                .unwrap();
        self.write(name, &serde_json::to_string(&theta.to_file(None)).unwrap())
    }

    /// Starts `program run --namespace NS args…`, its output in `<log>.log`.
    fn start(&self, program: &Path, log: &str, args: &[&str]) -> Child {
        testkit::spawn_run_logged(program, self.ns.as_str(), &self.path(&format!("{log}.log")), args)
    }

    fn log_text(&self, log: &str) -> String {
        std::fs::read_to_string(self.path(&format!("{log}.log"))).unwrap_or_default()
    }

    /// A process's report, read as its type first (by its name: controller…, plant… or the fast
    /// plant's, trainer…),
    /// so a missing or renamed field fails by name; then as JSON.
    fn json(&self, name: &str) -> serde_json::Value {
        let path = self.path(name);
        let file = name.rsplit('/').next().unwrap_or(name);
        if file.starts_with("controller") {
            testkit::read_report_as::<controller::run::RunReport>(&path)
        } else if file.starts_with("trainer") {
            testkit::read_report_as::<trainer::run::report::TrainerReport>(&path)
        } else if file.starts_with("plant") || file == "fast.json" {
            testkit::read_report_as::<plant_sim::run::RunReport>(&path)
        } else {
            panic!("{name}: no report type for this file")
        }
    }
}

fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: a signal to our own child, not yet reaped (its pid cannot have been reused).
    unsafe {
        libc::kill(child.id() as libc::pid_t, sig);
    }
}

/// SIGKILL, then reap.
fn kill9(child: &mut Child) {
    signal(child, libc::SIGKILL);
    let _ = child.wait();
}

/// SIGTERM, then wait (bounded) for a clean exit; true when it exited with success.
fn stop(child: &mut Child) -> bool {
    signal(child, libc::SIGTERM);
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status.success();
        }
        if Instant::now() > deadline {
            kill9(child);
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits for a child to exit by itself (bounded); true on success.
fn finish(child: &mut Child, limit: Duration) -> bool {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status.success();
        }
        if Instant::now() > deadline {
            kill9(child);
            panic!("a child did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// An action as the test saw it on the action topic.
#[derive(Debug, Clone, Copy)]
struct SeenAction {
    at: Instant,
    session: u64,
    theta_version: u64,
    status: u32,
    u: f64,
}

/// A θ as published on the θ topic.
#[derive(Debug, Clone, Copy)]
struct SeenTheta {
    at: Instant,
    version: u64,
}

#[derive(Default)]
struct Seen {
    actions: Vec<SeenAction>,
    thetas: Vec<SeenTheta>,
}

/// A reader of the action and θ topics in the test process (its own node, on its own thread):
/// what the controller answered and with which θ, and which θ versions were published.
struct Observer {
    seen: Arc<Mutex<Seen>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Observer {
    fn start(ns: &Namespace) -> Observer {
        let seen = Arc::new(Mutex::new(Seen::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (s, st, ns) = (Arc::clone(&seen), Arc::clone(&stop), ns.clone());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let (node, _) = create_node(&ns, "test-observer").unwrap();
            let mut actions = Subscriber::<ActionMsg>::create(
                &node,
                &ns,
                64,
                InputDims { m: 1 },
                SequenceTracker::allowing_restarts("a"),
            )
            .unwrap();
            // Every θ published, even one that goes backwards (that is what we look for).
            let mut thetas = Subscriber::<ThetaMsg>::create(
                &node,
                &ns,
                8,
                ThetaDims { n_s: 6, q: 1 },
                SequenceTracker::allowing_restarts("t"),
            )
            .unwrap();
            ready_tx.send(()).unwrap();
            while !st.load(Ordering::Relaxed) {
                let _ = actions.refresh_connections();
                let _ = thetas.refresh_connections();
                let mut batch = Vec::new();
                while let Ok(Some(a)) = actions.oldest() {
                    batch.push(SeenAction {
                        at: Instant::now(),
                        session: a.header.session,
                        theta_version: a.theta_version,
                        status: a.status,
                        u: a.u()[0],
                    });
                }
                let mut tb = Vec::new();
                while let Ok(Some(t)) = thetas.oldest() {
                    tb.push(SeenTheta { at: Instant::now(), version: t.version() });
                }
                {
                    let mut g = s.lock().unwrap();
                    g.actions.extend(batch);
                    g.thetas.extend(tb);
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        });
        ready_rx.recv_timeout(Duration::from_secs(10)).expect("observer started");
        Observer { seen, stop, thread: Some(thread) }
    }

    fn actions(&self) -> Vec<SeenAction> {
        self.seen.lock().unwrap().actions.clone()
    }

    fn thetas(&self) -> Vec<SeenTheta> {
        self.seen.lock().unwrap().thetas.clone()
    }

    /// Waits (bounded) until `cond` holds on what was seen.
    fn wait_for(&self, what: &str, limit: Duration, cond: impl Fn(&Seen) -> bool) {
        let deadline = Instant::now() + limit;
        while !cond(&self.seen.lock().unwrap()) {
            assert!(Instant::now() < deadline, "waited {limit:?} for {what}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Observer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A row of the plant's log: k, source, u_applied0, u_learner0.
type Row = (u64, String, f64, f64);

/// A system's reports: controller, plant, trainer (if it ran), and the plant's rows.
type Reports = (serde_json::Value, serde_json::Value, Option<serde_json::Value>, Vec<Row>);

/// The plant's CSV log: (k, source, u_applied0, u_learner0) per row.
fn plant_rows(path: &Path) -> Vec<Row> {
    let log = testkit::CsvLog::read(path);
    let (k, source) = (log.texts("k"), log.texts("source"));
    let (applied, learner) = (log.numbers("u_applied0"), log.numbers("u_learner0"));
    (0..log.rows.len()).map(|r| (k[r].parse().unwrap(), source[r].to_string(), applied[r], learner[r])).collect()
}

/// utime + stime of a process, in seconds.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Fields after the command (which is in parentheses and may contain spaces).
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the whole line: 12 and 13 after the command.
    let ticks: u64 = f[11].parse::<u64>().unwrap() + f[12].parse::<u64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    ticks as f64 / hz
}

fn u64_of(v: &serde_json::Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or_else(|| panic!("no {key} in {v}"))
}

/// Realtime at 200 Hz (Ts = 0.02 s: simulated time runs at 4× wall time).
const RATE: &str = "200";

/// 1. SIGKILL the trainer in a realtime run: the controller keeps answering with the last valid
///    θ; a restarted trainer's θ versions continue strictly above the ones before the kill
///    (its dead predecessor's θ history is gone; it reads the version in use from the actions).
#[test]
fn a_killed_trainer_leaves_the_loop_running_on_the_last_theta_and_a_restarted_one_continues_its_versions() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-trainer");
    let config = rig.write("c.toml", "[run]\nrefit_every = 10\n");
    let c = config.to_str().unwrap();
    let obs = Observer::start(&rig.ns);
    let mut trainer = rig.start(&rig.bins.trainer, "trainer1", &["--config", c, "--mode", "realtime"]);
    let controller_report = rig.path("controller.json");
    let mut controller = rig.start(
        &rig.bins.controller,
        "controller",
        &["--config", c, "--report", controller_report.to_str().unwrap()],
    );
    std::thread::sleep(Duration::from_millis(500));
    let plant_report = rig.path("plant.json");
    // 40 s simulated: 2000 ticks, 10 s of wall time.
    let mut plant = rig.start(
        &rig.bins.plant_sim,
        "plant",
        &[
            "--config",
            c,
            "--mode",
            "realtime",
            "--rate",
            RATE,
            "--duration",
            "40",
            "--report",
            plant_report.to_str().unwrap(),
        ],
    );
    // The loop runs on learned θ (a few versions) before the kill.
    obs.wait_for("actions on θ version ≥ 3", Duration::from_secs(30), |s| {
        s.actions.iter().any(|a| a.theta_version >= 3)
    });
    kill9(&mut trainer);
    let killed_at = Instant::now();
    let before_kill = obs.actions().iter().map(|a| a.theta_version).max().unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    // Everything the observer recorded by now came from the killed trainer (one published just
    // before the kill may have reached the observer only after it).
    let published_before = obs.thetas().iter().map(|t| t.version).max().unwrap();
    let restarted_at = Instant::now();
    let mut trainer2 = rig.start(
        &rig.bins.trainer,
        "trainer2",
        &["--config", c, "--mode", "realtime", "--report", rig.path("trainer2.json").to_str().unwrap()],
    );
    assert!(finish(&mut plant, Duration::from_secs(60)), "plant: {}", rig.log_text("plant"));
    std::thread::sleep(Duration::from_millis(300));
    assert!(stop(&mut controller), "controller: {}", rig.log_text("controller"));
    assert!(stop(&mut trainer2), "trainer2: {}", rig.log_text("trainer2"));

    let actions = obs.actions();
    let thetas = obs.thetas();
    // While the trainer was dead (after any θ in flight had landed), the controller went on
    // answering, with the θ it had.
    let dead: Vec<&SeenAction> =
        actions.iter().filter(|a| a.at > killed_at + Duration::from_millis(200) && a.at < restarted_at).collect();
    assert!(!dead.is_empty(), "no action while the trainer was dead");
    let kept = dead[0].theta_version;
    assert!(kept >= before_kill && kept <= published_before, "θ {kept} in use after the kill");
    assert!(dead.iter().all(|a| a.theta_version == kept && a.status == 0 && a.u.is_finite()), "{dead:?}");
    // The restarted trainer's versions all lie above every version before the kill, and the
    // controller took them.
    let after: Vec<u64> = thetas.iter().filter(|t| t.at > restarted_at).map(|t| t.version).collect();
    assert!(!after.is_empty(), "the restarted trainer published no θ: {}", rig.log_text("trainer2"));
    assert!(
        after.iter().all(|&v| v > published_before),
        "versions after the restart {after:?}, before {published_before}"
    );
    assert!(after.windows(2).all(|w| w[1] > w[0]), "{after:?}");
    let c_rep = rig.json("controller.json");
    assert_eq!(u64_of(&c_rep, "theta_rejected"), 0, "no θ refused: {c_rep}");
    assert!(u64_of(&c_rep, "theta_version") > published_before, "{c_rep}");
    let t_rep = rig.json("trainer2.json");
    assert!(t_rep["theta_versions"]["continued_from"].as_u64().unwrap() >= kept, "{t_rep}");
    // "Loses no tick": every state the plant published was answered, or is counted as missed
    // (a state overwritten while the controller waited for a core) — nothing vanishes.
    let p_rep = rig.json("plant.json");
    assert_eq!(
        u64_of(&c_rep, "ticks") + u64_of(&c_rep, "missed_states"),
        u64_of(&p_rep, "states_published"),
        "controller {c_rep}\nplant {p_rep}"
    );
    assert_eq!(c_rep["invalid_states"]["total"], 0, "{c_rep}");
}

/// Starts trainer (θ file as version 1, no refits: θ stays version 1), controller and a 200 Hz
/// realtime plant with `config`; SIGKILLs the controller, checks the safe action while it is
/// gone, restarts it and checks it answers at once with version 1. Returns the plant's rows and
/// the restart → first action time.
fn controller_outage(rig: &Rig, config_text: &str) -> (Vec<Row>, serde_json::Value, Duration) {
    // No refits (refit_every beyond the run, growth off): θ stays the file's version 1, so
    // "the current θ" is known exactly.
    let config =
        rig.write("c.toml", &format!("{config_text}refit_every = 100000\nrefit_growth = 0.0\noutage_ticks = 3\n"));
    let c = config.to_str().unwrap();
    let theta = rig.theta_file("theta.json", 40.0);
    let th = theta.to_str().unwrap();
    let obs = Observer::start(&rig.ns);
    let mut trainer = rig.start(&rig.bins.trainer, "trainer", &["--config", c, "--mode", "realtime", "--theta", th]);
    let mut controller = rig.start(&rig.bins.controller, "controller1", &["--config", c, "--theta-wait-ms", "2000"]);
    std::thread::sleep(Duration::from_millis(500));
    let (report, log) = (rig.path("plant.json"), rig.path("plant.csv"));
    // 40 s simulated: 2000 ticks, 10 s of wall time.
    let mut plant = rig.start(
        &rig.bins.plant_sim,
        "plant",
        &[
            "--config",
            c,
            "--mode",
            "realtime",
            "--rate",
            RATE,
            "--duration",
            "40",
            "--report",
            report.to_str().unwrap(),
            "--log",
            log.to_str().unwrap(),
        ],
    );
    obs.wait_for("200 actions", Duration::from_secs(30), |s| s.actions.len() >= 200);
    kill9(&mut controller);
    let before = *obs.actions().last().unwrap();
    assert_eq!(before.theta_version, 1);
    // 1 s = 200 ticks without the controller: far beyond outage_ticks = 3.
    std::thread::sleep(Duration::from_secs(1));
    let restart = Instant::now();
    let controller_report = rig.path("controller2.json");
    let mut controller2 = rig.start(
        &rig.bins.controller,
        "controller2",
        &["--config", c, "--theta-wait-ms", "2000", "--report", controller_report.to_str().unwrap()],
    );
    obs.wait_for("an action of the restarted controller", Duration::from_secs(30), |s| {
        s.actions.iter().any(|a| a.session != before.session)
    });
    let first = *obs.actions().iter().find(|a| a.session != before.session).unwrap();
    let restart_to_first_action = first.at.duration_since(restart);
    // The current θ before its first tick: the same version as before the kill, solved.
    assert_eq!(first.theta_version, before.theta_version, "{first:?}");
    assert_eq!(first.status, 0, "optimal, not not_ready: {first:?}");
    assert!(finish(&mut plant, Duration::from_secs(60)), "plant: {}", rig.log_text("plant"));
    std::thread::sleep(Duration::from_millis(300));
    assert!(stop(&mut controller2), "controller2: {}", rig.log_text("controller2"));
    assert!(stop(&mut trainer), "trainer: {}", rig.log_text("trainer"));
    let c_rep = rig.json("controller2.json");
    assert_eq!(c_rep["status_counts"]["not_ready"], 0, "{c_rep}");
    let p_rep = rig.json("plant.json");
    assert!(u64_of(&p_rep, "outage_episodes") >= 1, "{p_rep}");
    assert!(u64_of(&p_rep, "safe_action_ticks") >= 1, "{p_rep}");
    let rows = plant_rows(&log);
    assert_eq!(rows.len() as u64, u64_of(&p_rep, "ticks"));
    // The loop resumed: the learner's actions are applied again after the outage.
    let last_safe = rows.iter().rposition(|r| r.1 == "safe").expect("safe rows in the log");
    assert!(rows[last_safe..].iter().any(|r| r.1 == "learner"), "no learner action after the outage");
    (rows, p_rep, restart_to_first_action)
}

/// 2a. SIGKILL the controller (safe action "hold"): the plant holds the last applied input and
///     counts the outage; the restarted controller answers with the current θ at once.
#[test]
fn a_killed_controller_makes_the_plant_hold_its_last_input_and_a_restarted_one_resumes_with_the_current_theta() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-hold");
    let (rows, _, took) = controller_outage(&rig, "[run]\nsafe_action = \"hold\"\n");
    let first_safe = rows.iter().position(|r| r.1 == "safe").unwrap();
    let held = rows[..first_safe].iter().rev().find(|r| r.1 == "learner").expect("a learner row before the outage").2;
    // Every sample of the outage applies that input (misses hold it too).
    for r in rows[first_safe..].iter().take_while(|r| r.1 != "learner") {
        assert_eq!(r.2, held, "k = {}: {} applied {} instead of the held {held}", r.0, r.1, r.2);
    }
    eprintln!("faults: controller restart -> first action (hold run): {:.1} ms", took.as_secs_f64() * 1e3);
}

/// 2b. The same with safe action "fixed": the configured input is applied during the outage.
#[test]
fn a_killed_controller_makes_the_plant_apply_the_fixed_safe_input() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-fixed");
    let (rows, _, took) = controller_outage(&rig, "[run]\nsafe_action = \"fixed\"\nsafe_input = [1.5]\n");
    let safe: Vec<f64> = rows.iter().filter(|r| r.1 == "safe").map(|r| r.2).collect();
    assert!(!safe.is_empty());
    assert!(safe.iter().all(|&u| u == 1.5), "{safe:?}");
    eprintln!("faults: controller restart -> first action (fixed run): {:.1} ms", took.as_secs_f64() * 1e3);
}

/// 3. SIGKILL plant_sim: controller and trainer wait without spinning a core, and answer a new
///    plant_sim in the same namespace, whose k starts again at 0 in a new session.
#[test]
fn a_killed_plant_leaves_controller_and_trainer_idle_and_a_new_plant_is_served_from_k_zero() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-plant");
    let config = rig.write("c.toml", "[run]\nrefit_every = 10\n");
    let c = config.to_str().unwrap();
    let theta = rig.theta_file("theta.json", 40.0);
    let (c_report, t_report) = (rig.path("controller.json"), rig.path("trainer.json"));
    let mut trainer = rig.start(
        &rig.bins.trainer,
        "trainer",
        &[
            "--config",
            c,
            "--mode",
            "realtime",
            "--theta",
            theta.to_str().unwrap(),
            "--report",
            t_report.to_str().unwrap(),
        ],
    );
    let mut controller =
        rig.start(&rig.bins.controller, "controller", &["--config", c, "--report", c_report.to_str().unwrap()]);
    let obs = Observer::start(&rig.ns);
    std::thread::sleep(Duration::from_millis(500));
    let plant_args = |name: &str, duration: &str| -> Vec<String> {
        ["--config", c, "--mode", "realtime", "--rate", RATE, "--duration", duration]
            .iter()
            .map(|s| s.to_string())
            .chain(["--report".into(), rig.path(&format!("{name}.json")).display().to_string()])
            .chain(["--log".into(), rig.path(&format!("{name}.csv")).display().to_string()])
            .collect()
    };
    let args1 = plant_args("plant1", "100");
    let mut plant1 = rig.start(&rig.bins.plant_sim, "plant1", &args1.iter().map(String::as_str).collect::<Vec<_>>());
    obs.wait_for("200 actions", Duration::from_secs(30), |s| s.actions.len() >= 200);
    kill9(&mut plant1);
    let answered_before = obs.actions().len();
    std::thread::sleep(Duration::from_millis(300));
    // One second of waiting: CPU time of each (a spinning process would use ~1 s).
    let (c0, t0) = (cpu_seconds(controller.id()), cpu_seconds(trainer.id()));
    let waited = Instant::now();
    std::thread::sleep(Duration::from_secs(1));
    let (c1, t1) = (cpu_seconds(controller.id()), cpu_seconds(trainer.id()));
    let wall = waited.elapsed().as_secs_f64();
    assert!((c1 - c0) / wall < 0.2, "the controller used {:.3} s of CPU in {wall:.3} s without a plant", c1 - c0);
    assert!((t1 - t0) / wall < 0.2, "the trainer used {:.3} s of CPU in {wall:.3} s without a plant", t1 - t0);
    // Nothing was answered meanwhile (there was nothing to answer).
    assert!(obs.actions().len() <= answered_before + 1);

    // 4 s simulated: 200 ticks, 1 s of wall time.
    let args2 = plant_args("plant2", "4");
    let mut plant2 = rig.start(&rig.bins.plant_sim, "plant2", &args2.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(finish(&mut plant2, Duration::from_secs(60)), "plant2: {}", rig.log_text("plant2"));
    std::thread::sleep(Duration::from_millis(300));
    assert!(stop(&mut controller), "controller: {}", rig.log_text("controller"));
    assert!(stop(&mut trainer), "trainer: {}", rig.log_text("trainer"));

    let p2 = rig.json("plant2.json");
    let rows = plant_rows(&rig.path("plant2.csv"));
    // The new plant was answered from its k = 0 on, and none of the answers was refused as a
    // step backwards from the old run's numbers.
    assert!(u64_of(&p2, "learner_ticks") > 0, "{p2}");
    assert!(rows.iter().any(|r| r.1 == "learner" && r.0 < 20), "the first samples of the new plant were answered");
    assert_eq!(p2["invalid_messages"]["sequence_backwards"], 0, "{p2}");
    assert!(rows.iter().all(|r| r.1 != "learner" || (r.3.is_finite() && r.3.abs() <= 24.0)));
    let c_rep = rig.json("controller.json");
    assert_eq!(u64_of(&c_rep, "plant_restarts"), 1, "{c_rep}");
    let t_rep = rig.json("trainer.json");
    assert_eq!(u64_of(&t_rep, "plant_restarts"), 1, "{t_rep}");
    // The trainer served the new plant too: its acks were not refused either.
    assert_eq!(p2["invalid_messages"]["sequence_backwards"], 0);
    assert!(u64_of(&t_rep, "states_received") > u64_of(&t_rep, "plant_restarts"), "{t_rep}");
}

/// A controller that sleeps towards the announced next state of a slow plant (0.5 Hz: two
/// seconds between states), whose plant is SIGKILLed and replaced by one at 200 Hz: the new
/// plant's states end the sleep, and the controller answers it from its first ticks instead of
/// sleeping through its whole run. Returns the new plant's report.
fn a_plant_restarted_faster(rig: &Rig, mode: &[&str]) -> serde_json::Value {
    let theta = rig.theta_file("theta.json", 40.0);
    let c_report = rig.path("controller.json");
    let controller_args =
        [&["--theta", theta.to_str().unwrap(), "--theta-wait-ms", "0", "--report", c_report.to_str().unwrap()], mode]
            .concat();
    let mut controller = rig.start(&rig.bins.controller, "controller", &controller_args);
    let obs = Observer::start(&rig.ns);
    std::thread::sleep(Duration::from_millis(500));
    let mut slow =
        rig.start(&rig.bins.plant_sim, "slow", &["--mode", "realtime", "--rate", "0.5", "--duration", "100"]);
    // States 0 to 2 answered: the controller knows the slow plant's period (from the first
    // two) and sleeps towards state 3, two seconds away.
    obs.wait_for("3 actions", Duration::from_secs(60), |s| s.actions.len() >= 3);
    kill9(&mut slow);
    let report = rig.path("fast.json");
    // 300 ticks in 1.5 s: over before the slow plant's next state would have come.
    let fast_args = ["--mode", "realtime", "--rate", "200", "--duration", "6", "--report", report.to_str().unwrap()];
    let mut fast = rig.start(&rig.bins.plant_sim, "fast", &fast_args);
    assert!(finish(&mut fast, Duration::from_secs(60)), "fast plant: {}", rig.log_text("fast"));
    assert!(stop(&mut controller), "controller: {}", rig.log_text("controller"));
    let c_rep = rig.json("controller.json");
    assert_eq!(u64_of(&c_rep, "plant_restarts"), 1, "{c_rep}");
    assert!(u64_of(&c_rep, "resyncs") >= 1, "the new plant's first state re-synchronises: {c_rep}");
    rig.json("fast.json")
}

/// The fast plant of [`a_plant_restarted_faster`] got answers for most of its ticks (a miss now
/// and then is the VM's; before the fix it was every one of them).
fn assert_answered_most(plant: &serde_json::Value) {
    let (ticks, misses) = (u64_of(plant, "ticks"), u64_of(plant, "misses"));
    assert_eq!(ticks, 300, "{plant}");
    assert!(misses < ticks / 2, "{misses} of {ticks} ticks missed: {plant}");
}

#[test]
fn a_time_triggered_controller_answers_a_plant_restarted_at_a_faster_rate() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-resync-tt");
    assert_answered_most(&a_plant_restarted_faster(&rig, &["--time-triggered"]));
}

#[test]
fn a_rehearsing_controller_answers_a_plant_restarted_at_a_faster_rate() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-resync-rh");
    assert_answered_most(&a_plant_restarted_faster(&rig, &["--event", "--rehearse"]));
}

/// 4. After SIGKILLing all three, their nodes are dead in the namespace; a new system in the
///    same namespace starts and runs (no "already exists"), and no node is left afterwards.
#[test]
fn stale_shared_memory_of_killed_processes_is_cleaned_when_a_new_system_starts_in_the_namespace() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-stale");
    let theta = rig.theta_file("theta.json", 40.0);
    let th = theta.to_str().unwrap();
    let mut trainer = rig.start(&rig.bins.trainer, "trainer", &["--mode", "realtime", "--theta", th]);
    let mut controller = rig.start(&rig.bins.controller, "controller", &[]);
    let obs = Observer::start(&rig.ns);
    std::thread::sleep(Duration::from_millis(500));
    let mut plant =
        rig.start(&rig.bins.plant_sim, "plant", &["--mode", "realtime", "--rate", RATE, "--duration", "100"]);
    obs.wait_for("100 actions", Duration::from_secs(30), |s| s.actions.len() >= 100);
    drop(obs);
    for child in [&mut plant, &mut controller, &mut trainer] {
        kill9(child);
    }
    let dead: Vec<String> = list_nodes(Some(&rig.ns))
        .unwrap()
        .into_iter()
        .filter(|n| n.liveness == NodeLiveness::Dead)
        .filter_map(|n| n.name)
        .collect();
    for role in ["plant", "controller", "trainer"] {
        let name = format!("{}/{role}", rig.ns.as_str());
        assert!(dead.contains(&name), "{name} is not listed as dead: {dead:?}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--mode", "lockstep", "--duration", "2", "--namespace", rig.ns.as_str(), "--theta", th, "--out"])
        .arg(rig.path("run"))
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    assert!(!text.contains("already exists"), "{text}");
    let left = list_nodes(Some(&rig.ns)).unwrap();
    assert!(left.is_empty(), "nodes left in the namespace: {left:?}");
}

/// The JSON summary line `mimic run` prints.
fn summary(stdout: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(stdout);
    let line = text.lines().find(|l| l.starts_with('{')).unwrap_or_else(|| panic!("no JSON summary in {text}"));
    serde_json::from_str(line).unwrap()
}

/// The pid of `parent`'s child process named `name` (from /proc), if running.
fn child_pid(parent: u32, name: &str) -> Option<u32> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else { continue };
        let comm = &stat[open + 1..close];
        let ppid = stat[close + 2..].split_whitespace().nth(1).and_then(|p| p.parse::<u32>().ok());
        if comm == name && ppid == Some(parent) {
            return Some(pid);
        }
    }
    None
}

/// 5. `mimic run` (realtime): SIGKILL one of its children once the plant runs; the launcher
///    restarts it after its backoff, the run completes, and the summary reports the restart
///    and the failure.
fn launcher_restarts(victim: &str) -> (serde_json::Value, Rig) {
    let rig = Rig::new(&format!("fault-launch-{victim}"));
    let config = rig.write("c.toml", "[run]\nrefit_every = 10\n");
    // 40 s simulated at 200 Hz: 2000 ticks, 10 s of wall time.
    let mimic = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--mode", "realtime", "--rate", RATE, "--duration", "40", "--namespace", rig.ns.as_str()])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(rig.path("run"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    // Once the plant runs (the clock started), give the loop a second, then kill.
    while child_pid(mimic.id(), "plant_sim").is_none() {
        assert!(Instant::now() < deadline, "mimic run did not start plant_sim");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(1));
    let pid = child_pid(mimic.id(), victim).unwrap_or_else(|| panic!("no {victim} child"));
    // SAFETY: a child of our child, alive a moment ago; at worst the signal finds no process.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGKILL);
    }
    let out = mimic.wait_with_output().unwrap();
    // The run goes on to its end, but a child that died is a failure of the run even though
    // it was restarted: the exit status is 1 and the summary names it.
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let s = summary(&out.stdout);
    assert_eq!(s["samples"], 2000, "the run completed: {s}");
    let restarts: Vec<(String, u64)> = s["restarts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r[0].as_str().unwrap().to_string(), r[1].as_u64().unwrap()))
        .collect();
    assert!(restarts.contains(&(victim.to_string(), 1)), "{s}");
    let failures: Vec<&str> = s["failures"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
    assert_eq!(failures, vec![format!("{victim}: signal 9")], "{s}");
    // Each instance wrote its own files: the killed one its output, the restarted one all of
    // them (the killed one's report and CSV log are never written: it had no time to).
    let log = std::fs::read_to_string(rig.path(&format!("run/{victim}.log"))).unwrap();
    assert!(!log.contains("panicked"), "{log}");
    let log1 = std::fs::read_to_string(rig.path(&format!("run/{victim}.1.log"))).unwrap();
    assert!(!log1.contains("panicked"), "{log1}");
    assert!(rig.path(&format!("run/{victim}_report.1.json")).is_file(), "the restarted {victim} wrote its report");
    assert!(!rig.path(&format!("run/{victim}.2.log")).exists(), "one restart, two instances");
    // The summary never prints NaN, and each figure it cannot compute says why.
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!text.contains("NaN"), "{text}");
    for e in s["input_error_at"].as_array().unwrap() {
        assert!(e["value"].is_f64() != e["unknown"].is_string(), "a value or the reason it is unknown: {e}");
    }
    // The plant is the authority on misses; what no controller report explains is said.
    let plant_misses = u64_of(&rig.json("run/plant_report.json"), "misses");
    assert_eq!(u64_of(&s, "plant_misses"), plant_misses, "{s}");
    let explained: u64 = ["controller", "scheduler", "plant", "unanswered_states"]
        .iter()
        .map(|k| u64_of(&s["controller_misses"], k))
        .sum();
    assert_eq!(explained + u64_of(&s, "unexplained_misses"), plant_misses.max(explained), "{s}");
    (s, rig)
}

#[test]
fn the_launcher_restarts_a_killed_controller_and_reports_it() {
    let _one = one_at_a_time();
    let (s, rig) = launcher_restarts("controller");
    // The restarted controller took the system's θ (its report is the second instance's).
    let c_rep = rig.json("run/controller_report.1.json");
    assert!(u64_of(&c_rep, "theta_version") >= 1, "{c_rep}");
    assert_eq!(c_rep["status_counts"]["not_ready"], 0, "{c_rep}");
    assert!(u64_of(&rig.json("run/plant_report.json"), "outage_episodes") >= 1, "{s}");
    // The killed instance wrote no report: the summary lists both and says so, and the plant's
    // misses while no controller ran are not explained by any controller report.
    let controllers = s["controllers"].as_array().unwrap();
    assert_eq!(controllers.len(), 2, "{s}");
    assert!(controllers[0]["unknown"].as_str().unwrap().contains("controller_report.json"), "{s}");
    assert_eq!(controllers[1]["ticks"], c_rep["ticks"], "{s}");
    assert!(u64_of(&s, "unexplained_misses") >= 1, "the outage's misses are not the controller's count: {s}");
}

#[test]
fn the_launcher_restarts_a_killed_trainer_and_reports_it() {
    let _one = one_at_a_time();
    let (s, rig) = launcher_restarts("trainer");
    // The restarted trainer's versions went on above the old ones: the controller refused none.
    let c_rep = rig.json("run/controller_report.json");
    assert_eq!(u64_of(&c_rep, "theta_rejected"), 0, "{c_rep}");
    let t_rep = rig.json("run/trainer_report.1.json");
    assert!(rig.path("run/trainer_log.1.csv").is_file(), "the restarted trainer's rows");
    // The input error at t = 1 s is not the restarted trainer's first row: no row of its log
    // covers it, and the killed instance wrote none.
    let at_1 = &s["input_error_at"][0];
    assert_eq!(at_1["t"], 1.0, "{s}");
    assert!(at_1["unknown"].as_str().unwrap().contains("no trainer row covers t = 1 s"), "{s}");
    let from = t_rep["theta_versions"]["continued_from"].as_u64().expect("the restarted trainer continued");
    assert!(t_rep["theta_versions"]["first"].as_u64().unwrap() > from, "{t_rep}");
    assert!(u64_of(&s, "theta_swaps") >= 1);
}

/// Runs a lockstep system by hand (so each process gets its own flags) for `duration` seconds;
/// returns the reports (controller, plant, trainer) and the plant's rows.
fn lockstep_system(
    rig: &Rig,
    config: &str,
    duration: &str,
    controller_args: &[&str],
    trainer_args: Option<&[&str]>,
) -> Reports {
    let config = rig.write("c.toml", config);
    let c = config.to_str().unwrap();
    let mut trainer = trainer_args.map(|extra| {
        let mut args = vec!["--config", c, "--mode", "lockstep"];
        let report = rig.path("trainer.json");
        let report = report.to_str().unwrap().to_string();
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--report", &report]);
        rig.start(&rig.bins.trainer, "trainer", &args)
    });
    let report = rig.path("controller.json");
    let mut args = vec!["--config", c, "--report", report.to_str().unwrap()];
    args.extend_from_slice(controller_args);
    let mut controller = rig.start(&rig.bins.controller, "controller", &args);
    let (p_report, p_log) = (rig.path("plant.json"), rig.path("plant.csv"));
    let mut args = vec![
        "--config",
        c,
        "--mode",
        "lockstep",
        "--duration",
        duration,
        "--report",
        p_report.to_str().unwrap(),
        "--log",
        p_log.to_str().unwrap(),
    ];
    if trainer.is_some() {
        args.push("--wait-trainer");
    }
    let mut plant = rig.start(&rig.bins.plant_sim, "plant", &args);
    assert!(finish(&mut plant, Duration::from_secs(120)), "plant: {}", rig.log_text("plant"));
    assert!(stop(&mut controller), "controller: {}", rig.log_text("controller"));
    if let Some(t) = trainer.as_mut() {
        assert!(stop(t), "trainer: {}", rig.log_text("trainer"));
    }
    let t_rep = trainer.map(|_| rig.json("trainer.json"));
    (rig.json("controller.json"), rig.json("plant.json"), t_rep, plant_rows(&p_log))
}

/// Every applied learner action (first input) is finite and inside the input box ±`bound`.
fn assert_actions_in_box(rows: &[Row], bound: f64) {
    for r in rows {
        assert!(r.2.is_finite() && r.2.abs() <= bound, "k = {}: applied {}", r.0, r.2);
        assert!(r.3.is_finite() && r.3.abs() <= bound, "k = {}: learner {}", r.0, r.3);
    }
}

/// 6a/6c. A state box the plant starts outside of (pitch 0.5 rad, box ±0.05 rad): the learner's
///        QP (the box pulled back through the model) is infeasible, and so is the expert MPC.
///        Each tick still answers, with status `infeasible` and the documented fallback inside
///        the input box; the expert's failures are counted; the loop runs to the end.
#[test]
fn an_infeasible_state_box_gives_counted_infeasible_ticks_and_expert_failures_and_the_loop_goes_on() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-infeasible");
    let theta = rig.theta_file("theta.json", 40.0);
    let config =
        "[plant]\nx0 = [0.5, 0.0]\n[expert]\nx_min = [-0.05, -10.0]\nx_max = [0.05, 10.0]\n[run]\nrefit_every = 10\n";
    let th = theta.to_str().unwrap();
    let (c_rep, p_rep, t_rep, rows) = lockstep_system(&rig, config, "4", &["--theta", th], Some(&["--theta", th]));
    let t_rep = t_rep.unwrap();
    assert_eq!(u64_of(&p_rep, "ticks"), 200, "{p_rep}");
    assert_eq!(u64_of(&c_rep, "ticks"), 200, "{c_rep}");
    assert!(c_rep["status_counts"]["infeasible"].as_u64().unwrap() >= 1, "{c_rep}");
    assert_actions_in_box(&rows, 24.0);
    assert!(rows.iter().all(|r| r.1 == "learner"), "every sample answered in lockstep");
    assert_eq!(u64_of(&t_rep, "expert_solves"), 200, "{t_rep}");
    assert!(u64_of(&t_rep, "expert_failures") >= 1, "{t_rep}");
}

/// 6c. An expert MPC that runs over its budget (clarabel's `expert.time_budget_ms`, here 1 ns:
///     every solve is over it): no advice for any sample, each counted as an expert failure, the acks still
///     sent (the lockstep plant waits for them) and the loop runs to the end on the θ file.
#[test]
fn an_expert_over_its_time_budget_gives_counted_failures_and_the_loop_goes_on() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-budget");
    let theta = rig.theta_file("theta.json", 40.0);
    let th = theta.to_str().unwrap();
    let config = "[expert]\nsolver = \"clarabel\"\ntime_budget_ms = 0.000001\n[run]\nrefit_every = 10\n";
    let (c_rep, p_rep, t_rep, rows) = lockstep_system(&rig, config, "2", &["--theta", th], Some(&["--theta", th]));
    let t_rep = t_rep.unwrap();
    assert_eq!(u64_of(&p_rep, "ticks"), 100, "{p_rep}");
    assert_eq!(u64_of(&t_rep, "expert_solves"), 100, "{t_rep}");
    assert_eq!(u64_of(&t_rep, "expert_failures"), 100, "{t_rep}");
    // No advice, so no sample and no fit: the θ file stays in use.
    assert_eq!(u64_of(&t_rep, "samples"), 0, "{t_rep}");
    assert_eq!(u64_of(&c_rep, "theta_version"), 1, "{c_rep}");
    assert!(rows.iter().all(|r| r.1 == "learner"));
    assert_actions_in_box(&rows, 24.0);
}

/// 6b. The learner's solver has a hard iteration bound. With `--max-iterations 1`, a plant
///     with two inputs started far from its reference needs both input bounds at once (two
///     rows added from a cold start): those ticks end at the bound with status
///     `iteration_limit` and the fallback clamped into the box; they are counted and the loop
///     goes on.
#[test]
fn the_iteration_limit_of_the_learner_qp_is_a_counted_outcome_and_the_loop_goes_on() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-iterations");
    let config = "[plant]\nkind = \"lti\"\nsample_period = 0.1\nu_min = [-1.0, -2.0]\nu_max = [1.0, 2.0]\n\
                  x0 = [5.0, 5.0]\n[plant.lti]\nA = [[0.0, 1.0], [-1.0, -0.1]]\nB = [[0.0, 1.0], [1.0, 0.0]]\n\
                  [expert]\nhorizon = 20\nq = [1.0, 1.0]\nr = [1.0, 0.5]\n";
    // u = −10 (x − x_r) per input, far outside the box at x0.
    let theta = Theta::new(
        &[vec![0.0, 0.0], vec![0.0, 0.0], vec![10.0, 0.0], vec![0.0, 10.0], vec![0.0, 0.0], vec![0.0, 0.0]],
        &[vec![1.0, 0.0], vec![0.0, 1.0]],
    )
    .unwrap();
    let theta = rig.write("theta.json", &serde_json::to_string(&theta.to_file(None)).unwrap());
    let th = theta.to_str().unwrap();
    // 10 s at Ts = 0.1 s: 100 samples.
    let (c_rep, p_rep, _, rows) = lockstep_system(&rig, config, "10", &["--theta", th, "--max-iterations", "1"], None);
    assert_eq!(u64_of(&p_rep, "ticks"), 100);
    assert_eq!(u64_of(&c_rep, "ticks"), 100);
    assert!(c_rep["status_counts"]["iteration_limit"].as_u64().unwrap() >= 1, "{c_rep}");
    assert_actions_in_box(&rows, 1.0);
}

/// 6d. An LMI that clarabel cannot solve (its iteration limit, `--lmi-max-iter 2`): every fit
///     fails, the trainer keeps the θ in use (the file's version 1), counts the failed fits with
///     the last reason, and the loop goes on to the end.
#[test]
fn a_failing_lmi_keeps_the_previous_theta_and_is_counted_and_the_loop_goes_on() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-lmi");
    let theta = rig.theta_file("theta.json", 40.0);
    let th = theta.to_str().unwrap();
    let (c_rep, p_rep, t_rep, rows) =
        lockstep_system(&rig, "[run]\nrefit_every = 10\n", "4", &[], Some(&["--theta", th, "--lmi-max-iter", "2"]));
    let t_rep = t_rep.unwrap();
    assert_eq!(u64_of(&p_rep, "ticks"), 200, "{p_rep}");
    let fits = &t_rep["fits"];
    assert!(fits["count"].as_u64().unwrap() >= 5, "{t_rep}");
    assert_eq!(fits["failed"], fits["count"], "{t_rep}");
    let reason = fits["last_error"].as_str().expect("the last failure's reason");
    assert!(reason.contains("iteration_limit"), "{reason}");
    assert_eq!(t_rep["theta_versions"]["published"], 1, "only the initial θ: {t_rep}");
    assert_eq!(u64_of(&c_rep, "theta_version"), 1, "{c_rep}");
    assert_eq!(c_rep["status_counts"]["optimal"], 200, "{c_rep}");
    assert_actions_in_box(&rows, 24.0);
}

/// A plant whose state leaves the range every receiver accepts (an unstable one: x grows
/// tenfold per sample, so it passes 1e12 at sample 13) stops with the state named and the
/// range, instead of publishing states the controller refuses and then blaming it for not
/// answering.
#[test]
fn a_plant_state_beyond_the_receivers_range_stops_the_plant_naming_the_state_not_the_controller() {
    let _one = one_at_a_time();
    let rig = Rig::new("fault-range");
    let theta = rig.theta_file("theta.json", 1.0);
    let config = rig.write(
        "c.toml",
        "[plant]\nkind = \"lti\"\nx0 = [1.0, 1.0]\nu_min = [-1.0]\nu_max = [1.0]\n\
         [plant.lti]\nA = [[10.0, 0.0], [0.0, 10.0]]\nB = [[0.0], [1e-3]]\ndiscrete = true\n\
         [reference]\namplitude = 0.0\n[run]\nlockstep_timeout = 2.0\n",
    );
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--mode", "lockstep", "--duration", "2", "--no-trainer", "--namespace", rig.ns.as_str()])
        .arg("--theta")
        .arg(&theta)
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(rig.path("run"))
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(!out.status.success(), "{text}");
    assert!(text.contains("sample 13 (t = "), "{text}");
    assert!(text.contains("beyond what the controller and the trainer accept: state.x[0] = "), "{text}");
    assert!(text.contains("out of range (|value| > 1e12)"), "{text}");
    assert!(!text.contains("is that process running"), "{text}");
    let p_rep = rig.json("run/plant_report.json");
    assert_eq!(p_rep["stopped_by"], "state_out_of_range", "{p_rep}");
    // Every state it did publish was answered: none was refused.
    let c_rep = rig.json("run/controller_report.json");
    assert_eq!(u64_of(&c_rep, "ticks"), 13, "{c_rep}");
}
