//! End-to-end tests of `trainer run` and `trainer push`: the real `trainer` binary under a
//! unique namespace, with a fake plant (this test's thread) and a fake controller (a thread with
//! its own node) speaking the live protocol over iceoryx2 (ARCHITECTURE.md "The live protocol").
//!
//! No timed assertions: every wait is bounded only to turn a hang into a clear failure.

use ipc::{create_node, Namespace, Publisher, Subscriber, Topic, Waiter};
use ipc::{
    messages::expert_flags, messages::ActionMsg, messages::ExpertMsg, messages::InputDims, messages::SequenceTracker,
    messages::StateDims, messages::StateMsg, messages::ThetaDims, messages::ThetaMsg,
};
use learner::{LearnerConstraints, Policy, SolverSettings, Theta};
use model::config::Config;
use model::plant::DiscreteModel;
use model::ConstraintSpec;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use support::ThetaJson;
use trainer::run::report::TrainerReport;
use trainer::{ExpertMpc, ExpertProblem, ExpertSettings};

/// Longest any single wait may take before the test fails with a message (not a timing check).
const HANG: Duration = Duration::from_secs(60);

fn trainer_bin() -> &'static str {
    env!("CARGO_BIN_EXE_trainer")
}

struct Fixture {
    config: Config,
    model: DiscreteModel,
    n_s: usize,
}

fn fixture() -> Fixture {
    let config = Config::default_config();
    let model = model::plant::nominal_model(&config.plant).unwrap();
    let n_s = learner::features::feature_dim(model.n());
    Fixture { config, model, n_s }
}

fn expert(f: &Fixture) -> ExpertMpc {
    let problem = ExpertProblem::from_config(&f.model, &f.config).unwrap();
    ExpertMpc::new(problem, ExpertSettings::default()).unwrap()
}

fn constraints(f: &Fixture) -> LearnerConstraints {
    ConstraintSpec::for_config(&f.config, &f.model).unwrap().compile(Some(1), f.n_s).unwrap()
}

/// The reference of sample k: a square wave of ±0.2 rad switching every 40 samples.
fn reference(k: u64) -> f64 {
    if (k / 40) & 1 == 0 {
        0.2
    } else {
        -0.2
    }
}

/// A deterministic small perturbation of the measured state (stands in for sensor noise, so
/// the data are not on one trajectory only).
fn wiggle(k: u64) -> [f64; 2] {
    let a = (k as f64 * 1.7).sin();
    let b = (k as f64 * 2.3).cos();
    [0.01 * a, 0.05 * b]
}

/// A running `trainer run`, killed on drop if still alive.
struct TrainerProcess {
    child: Option<Child>,
    dir: tempfile::TempDir,
}

impl TrainerProcess {
    fn start(ns: &Namespace, extra: &[&str]) -> TrainerProcess {
        let dir = tempfile::tempdir().unwrap();
        let report = dir.path().join("report.json");
        let log = dir.path().join("log.csv");
        let stderr = std::fs::File::create(dir.path().join("stderr.txt")).unwrap();
        let mut cmd = Command::new(trainer_bin());
        cmd.args(["run", "--namespace", ns.as_str(), "--report"])
            .arg(&report)
            .arg("--log")
            .arg(&log)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr);
        TrainerProcess { child: Some(cmd.spawn().unwrap()), dir }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(self.path("stderr.txt")).unwrap_or_default()
    }

    /// Sends SIGTERM and waits for the exit; returns (status success, stdout).
    fn terminate(&mut self) -> (bool, String) {
        let mut child = self.child.take().expect("running");
        let killed = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status().unwrap();
        assert!(killed.success());
        let start = Instant::now();
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                let mut out = String::new();
                use std::io::Read;
                child.stdout.take().unwrap().read_to_string(&mut out).unwrap();
                return (status.success(), out);
            }
            assert!(start.elapsed() < HANG, "trainer did not end after SIGTERM; stderr:\n{}", self.stderr());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The report, read as its type: a field missing or renamed fails the test, naming it.
    fn report(&self) -> TrainerReport {
        let text = std::fs::read_to_string(self.path("report.json"))
            .unwrap_or_else(|e| panic!("no report: {e}; stderr:\n{}", self.stderr()));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("unreadable report: {e}\n{text}"))
    }
}

impl Drop for TrainerProcess {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// A fake controller: answers every state k with ActionMsg k, u = h_θ(s) with the newest θ it
/// received (u = 0 before the first), until `stop` is set.
fn spawn_controller(ns: Namespace, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let f = fixture();
        let (node, _) = create_node(&ns, "controller").unwrap();
        let mut states = Subscriber::<StateMsg>::create(
            &node,
            &ns,
            16,
            StateDims { n: 2, ny: 1 },
            SequenceTracker::allowing_restarts("state"),
        )
        .unwrap();
        let mut thetas = Subscriber::<ThetaMsg>::create(
            &node,
            &ns,
            4,
            ThetaDims { n_s: f.n_s, q: 1 },
            SequenceTracker::strict("theta"),
        )
        .unwrap();
        let actions = Publisher::<ActionMsg>::create(&node, &ns).unwrap();
        let mut waiter = Waiter::create(&node, &ns, Topic::State).unwrap();
        let mut policy = Policy::new(constraints(&f), SolverSettings::default());
        let mut version = 0u64;
        let mut s = vec![0.0; f.n_s];
        while !stop.load(Ordering::Relaxed) {
            if let Ok(Some(t)) = thetas.latest() {
                if let Ok(theta) = t.to_theta() {
                    policy.set_theta(&theta).unwrap();
                    version = t.version();
                }
            }
            match states.oldest() {
                Ok(Some(state)) => {
                    learner::features::write_features(state.x(), state.x_r(), &mut s);
                    let mut u = [0.0];
                    if version > 0 {
                        policy.evaluate(&s, &mut u);
                    }
                    let k = state.k();
                    drop(state);
                    actions
                        .publish(k, |a| {
                            a.theta_version = version;
                            a.set_u(&u)
                        })
                        .unwrap();
                }
                Ok(None) => {
                    let _ = waiter.wait(Duration::from_millis(20));
                }
                Err(e) => panic!("controller: invalid state {e}"),
            }
        }
    })
}

/// What the fake plant saw for sample k.
#[derive(Debug, Clone, Copy)]
struct Ack {
    k: u64,
    u: Option<f64>,
    flags: u32,
    theta_version: u64,
}

/// The fake plant in lockstep, setting (1a): publishes state k, waits for ActionMsg k and
/// ExpertMsg k (calling update_connections while it waits, as the real plant does), applies
/// u^et_k to the nominal model. Collects every θ message on the way (checked strictly
/// increasing by the subscriber's tracker). Returns the states sent, the acks, and the θs with
/// the ack index after which each was seen.
struct Plant {
    node: ipc::IpcNode,
    states: Publisher<StateMsg>,
    experts: Subscriber<ExpertMsg>,
    actions: Subscriber<ActionMsg>,
    thetas: Subscriber<ThetaMsg>,
    expert_waiter: Waiter,
    action_waiter: Waiter,
}

#[derive(Debug, Clone, Copy)]
struct SentState {
    x: [f64; 2],
    x_r: [f64; 2],
    u_r: f64,
}

#[derive(Debug, Clone, Copy)]
struct SeenTheta {
    theta: Theta,
    version: u64,
    trained_through_k: u64,
    /// Number of acks received when it was read.
    acks_before: usize,
}

impl Plant {
    fn new(ns: &Namespace, n_s: usize) -> Plant {
        let (node, _) = create_node(ns, "plant").unwrap();
        let states = Publisher::<StateMsg>::create(&node, ns).unwrap();
        let experts = Subscriber::<ExpertMsg>::create(
            &node,
            ns,
            64,
            InputDims { m: 1 },
            SequenceTracker::allowing_restarts("expert"),
        )
        .unwrap();
        let actions = Subscriber::<ActionMsg>::create(
            &node,
            ns,
            64,
            InputDims { m: 1 },
            SequenceTracker::allowing_restarts("action"),
        )
        .unwrap();
        let thetas =
            Subscriber::<ThetaMsg>::create(&node, ns, 4, ThetaDims { n_s, q: 1 }, SequenceTracker::strict("theta"))
                .unwrap();
        let expert_waiter = Waiter::create(&node, ns, Topic::Expert).unwrap();
        let action_waiter = Waiter::create(&node, ns, Topic::Action).unwrap();
        Plant { node, states, experts, actions, thetas, expert_waiter, action_waiter }
    }

    fn collect_thetas(&mut self, seen: &mut Vec<SeenTheta>, acks_before: usize) {
        loop {
            match self.thetas.oldest() {
                Ok(Some(t)) => seen.push(SeenTheta {
                    theta: t.to_theta().expect("every published theta is in Θ"),
                    version: t.version(),
                    trained_through_k: t.trained_through_k,
                    acks_before,
                }),
                Ok(None) => return,
                Err(e) => panic!("theta refused by the strict tracker or validation: {e}"),
            }
        }
    }

    fn wait_expert(&mut self, k: u64, thetas: &mut Vec<SeenTheta>, acks: usize) -> Ack {
        let start = Instant::now();
        loop {
            self.collect_thetas(thetas, acks);
            match self.experts.oldest() {
                Ok(Some(e)) if e.k() == k => {
                    let ack = Ack { k, u: e.u().first().copied(), flags: e.flags, theta_version: e.theta_version };
                    drop(e);
                    // θ published before the ack is already in our buffer.
                    self.collect_thetas(thetas, acks);
                    return ack;
                }
                Ok(Some(e)) => panic!("expert message {} while waiting for {k}", e.k()),
                Ok(None) => {
                    assert!(start.elapsed() < HANG, "no ExpertMsg {k}");
                    self.states.update_connections().unwrap();
                    let _ = self.expert_waiter.wait(Duration::from_millis(100));
                }
                Err(e) => panic!("invalid expert message: {e}"),
            }
        }
    }

    fn wait_action(&mut self, k: u64) -> f64 {
        let start = Instant::now();
        loop {
            match self.actions.oldest() {
                Ok(Some(a)) if a.k() == k => return a.u()[0],
                Ok(Some(_)) => {}
                Ok(None) => {
                    assert!(start.elapsed() < HANG, "no ActionMsg {k}");
                    self.states.update_connections().unwrap();
                    let _ = self.action_waiter.wait(Duration::from_millis(100));
                }
                Err(e) => panic!("invalid action: {e}"),
            }
        }
    }

    /// Runs samples `k0..k1` from `x`; returns the states sent and the acks.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        f: &Fixture,
        x: &mut [f64; 2],
        k0: u64,
        k1: u64,
        with_controller: bool,
        thetas: &mut Vec<SeenTheta>,
        sent: &mut Vec<SentState>,
        acks: &mut Vec<Ack>,
    ) {
        let _ = &self.node;
        for k in k0..k1 {
            let r = reference(k);
            let (x_r, u_r) = f.model.steady_state(r).unwrap();
            let w = wiggle(k);
            let measured = [x[0] + w[0], x[1] + w[1]];
            let xr = [x_r[0], x_r[1]];
            self.states
                .publish(k, |m| m.fill(k as f64 * f.config.plant.sample_period, &measured, &xr, &[r], &measured[..1]))
                .unwrap();
            sent.push(SentState { x: measured, x_r: xr, u_r: u_r[0] });
            if with_controller {
                self.wait_action(k);
            }
            let ack = self.wait_expert(k, thetas, acks.len());
            acks.push(ack);
            // Setting (1a): the expert drives the nominal model.
            let u = ack.u.expect("ACTION_VALID").clamp(-24.0, 24.0);
            let next =
                f.model.step(&nalgebra::DVector::from_column_slice(&x[..]), &nalgebra::DVector::from_element(1, u));
            *x = [next[0], next[1]];
        }
    }
}

/// Offline expert actions for the same states, in the same order (the MPC is deterministic).
fn offline_expert(f: &Fixture, sent: &[SentState]) -> Vec<f64> {
    let mut mpc = expert(f);
    sent.iter()
        .map(|st| {
            let mut u = [0.0];
            let rep = mpc.solve(&st.x, &st.x_r, &[st.u_r], &mut u);
            assert!(rep.outcome.is_solved());
            u[0]
        })
        .collect()
}

/// Held-out states: a closed-loop run of the offline expert on the nominal model from another
/// initial state, with another reference phase and other perturbations than the training run.
/// Returns the largest |h_θ(s) − u^et(s)|.
fn held_out_error(f: &Fixture, theta: &Theta) -> f64 {
    let mut mpc = expert(f);
    let mut policy = Policy::new(constraints(f), SolverSettings::default());
    policy.set_theta(theta).unwrap();
    let mut worst = 0.0f64;
    let mut s = vec![0.0; f.n_s];
    let mut x = [0.05, -0.1];
    for k in 0..200u64 {
        let r = reference(k + 20);
        let (x_r, u_r) = f.model.steady_state(r).unwrap();
        let w = wiggle(k + 777);
        let measured = [x[0] + w[0], x[1] + w[1]];
        let mut u_e = [0.0];
        assert!(mpc.solve(&measured, x_r.as_slice(), u_r.as_slice(), &mut u_e).outcome.is_solved());
        learner::features::write_features(&measured, x_r.as_slice(), &mut s);
        let mut u_l = [0.0];
        policy.evaluate(&s, &mut u_l);
        worst = worst.max((u_l[0] - u_e[0]).abs());
        let next =
            f.model.step(&nalgebra::DVector::from_column_slice(&x[..]), &nalgebra::DVector::from_element(1, u_e[0]));
        x = [next[0], next[1]];
    }
    worst
}

/// What "learns the expert" means on the held-out states: within 5e-4 V (1e-5 of the 48 V input
/// range). The training runs are short (160 samples, four steps of the square wave), so θ is
/// pinned down to 1e-8 V away from saturation but not yet at the first unsaturated samples after
/// a step, where the held-out trajectory's largest error sits (1.4–1.6e-4 V with the default
/// R = 0.005, measured); a θ that has not learned is off by volts.
const LEARNED_V: f64 = 5e-4;

fn write_theta_file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A lockstep run of samples 0..n from x = 0 with the fake controller answering and `trainer
/// run` started with `trainer_args`, stopped with SIGTERM at the end.
struct LockstepRun {
    f: Fixture,
    trainer: TrainerProcess,
    /// Whether the trainer exited cleanly, and its stdout.
    exit: (bool, String),
    thetas: Vec<SeenTheta>,
    sent: Vec<SentState>,
    acks: Vec<Ack>,
}

fn lockstep_with_controller(trainer_args: &[&str], n: u64) -> LockstepRun {
    let f = fixture();
    let ns = Namespace::unique("test").unwrap();
    let mut plant = Plant::new(&ns, f.n_s);
    let stop = Arc::new(AtomicBool::new(false));
    let controller = spawn_controller(ns.clone(), stop.clone());
    let mut trainer = TrainerProcess::start(&ns, trainer_args);
    let (mut thetas, mut sent, mut acks) = (Vec::new(), Vec::new(), Vec::new());
    let mut x = [0.0, 0.0];
    plant.run(&f, &mut x, 0, n, true, &mut thetas, &mut sent, &mut acks);
    let exit = trainer.terminate();
    stop.store(true, Ordering::Relaxed);
    controller.join().unwrap();
    LockstepRun { f, trainer, exit, thetas, sent, acks }
}

#[test]
fn lockstep_run_gives_the_experts_actions_publishes_increasing_thetas_and_learns_the_expert() {
    // Refits exactly every 40 samples (no early refits on dataset growth).
    let n = 160;
    let LockstepRun { f, trainer, exit: (ok, stdout), thetas, sent, acks } =
        lockstep_with_controller(&["--refit-every", "40", "--method", "inverse", "--refit-growth", "0"], n);

    // u^et_k equals an offline solve of the same state.
    let offline = offline_expert(&f, &sent);
    for (ack, u) in acks.iter().zip(&offline) {
        assert!(ack.flags & expert_flags::ACTION_VALID != 0, "k = {}", ack.k);
        let got = ack.u.unwrap();
        assert!((got - u).abs() <= 1e-9, "k = {}: trainer {got}, offline {u}", ack.k);
    }
    // A fit every 40 samples; θ_k published before the ack for k (paper semantics).
    let refits: Vec<u64> = acks.iter().filter(|a| a.flags & expert_flags::THETA_PUBLISHED != 0).map(|a| a.k).collect();
    assert_eq!(refits, vec![39, 79, 119, 159], "stderr:\n{}", trainer.stderr());
    for &k in &refits {
        let t = thetas.iter().find(|t| t.trained_through_k == k).expect("a theta trained through k");
        assert!(t.acks_before <= k as usize, "theta through {k} seen only after ack {}", t.acks_before);
        assert_eq!(acks[k as usize].theta_version, t.version);
    }
    let versions: Vec<u64> = thetas.iter().map(|t| t.version).collect();
    assert_eq!(versions, vec![1, 2, 3, 4]);
    // The learned θ reproduces the expert on held-out states.
    let last = thetas.last().unwrap();
    let worst = held_out_error(&f, &last.theta);
    assert!(worst <= LEARNED_V, "held-out |h_theta - u_expert| max {worst}");

    assert!(ok, "trainer exit; stderr:\n{}", trainer.stderr());
    let report = trainer.report();
    assert_eq!(report.stop, "SIGTERM");
    assert_eq!(report.samples, n);
    assert_eq!(report.expert_solves, n);
    assert_eq!(report.skipped_states, 0);
    assert_eq!(report.fits.count, 4);
    assert_eq!(report.fits.last_status.as_deref(), Some("optimal"));
    assert_eq!(report.theta_versions.first, Some(1));
    assert_eq!(report.theta_versions.last, Some(4));
    // Lockstep waits for each fit: the learning thread is not moved to the background class,
    // where any other load would starve it and stall the run.
    let steps: Vec<&str> = report.realtime_setup.iter().map(|s| s.step.as_str()).collect();
    assert!(!steps.iter().any(|s| s.starts_with("learning thread")), "{steps:?}");
    // The trainer waits (bounded) for ActionMsg k; only a stalled machine could make it miss one.
    let matched = report.actions_matched;
    assert!(matched + 5 >= n && matched + report.actions_missing == n, "{report:?}");
    assert_eq!(report.invalid_messages.total, 0);
    assert!(report.expert_solve_ns.p50_ns.unwrap() > 0);
    assert!(stdout.contains("\"samples\":160"), "{stdout}");
    // The log has one row per sample, with the learner's action and the input error.
    let log = std::fs::read_to_string(trainer.path("log.csv")).unwrap();
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(
        lines[0],
        "k,t,u_expert0,u_learner0,input_error,theta_version_used_by_learner,theta_version_published,expert_solve_ns,u_advice0"
    );
    assert_eq!(lines.len(), n as usize + 1);
    // Between the refits at 119 and 159 the controller used θ version 3 (θ_119), and the
    // trainer had published 3 until it published 4 before the ack of 159.
    let rows = testkit::CsvLog::read(&trainer.path("log.csv")).rows;
    for k in 120..160usize {
        let row = &rows[k];
        assert_eq!(row[0], k.to_string());
        assert!(row[5].is_empty() || row[5] == "3", "k = {k}: {}", lines[k + 1]);
        assert_eq!(row[6], if k == 159 { "4" } else { "3" });
        assert!(
            row[5].is_empty() || row[4].parse::<f64>().unwrap() <= 1e-3,
            "input error at k = {k}: {}",
            lines[k + 1]
        );
    }
}

#[test]
fn a_noisy_expert_advises_within_the_box_and_its_log_keeps_the_noiseless_mpc_beside_it() {
    let config_dir = tempfile::tempdir().unwrap();
    let config =
        write_theta_file(config_dir.path(), "noisy.toml", "[expert]\naction_noise_std = 0.5\naction_noise_seed = 3\n");
    let theta_out = config_dir.path().join("theta_out.json");
    let (config, theta_out_arg) = (config.display().to_string(), theta_out.display().to_string());
    let args = ["--config", &config, "--refit-every", "50", "--refit-growth", "0", "--theta-out", &theta_out_arg];
    let n = 200;
    let LockstepRun { f, trainer, exit: (ok, _), thetas, sent, acks } = lockstep_with_controller(&args, n);
    assert!(ok, "stderr:\n{}", trainer.stderr());
    let offline = offline_expert(&f, &sent);
    let log = testkit::CsvLog::read(&trainer.path("log.csv"));
    let mut sum_sq = 0.0;
    for (k, (ack, exact)) in acks.iter().zip(&offline).enumerate() {
        let advice = ack.u.expect("advice for every solved state");
        assert!(advice.abs() <= 24.0, "k = {k}: {advice} is outside the input box");
        assert!((log.num(k, "u_expert0") - exact).abs() <= 1e-9, "k = {k}: u_expert0 is the noiseless MPC's");
        assert_eq!(log.num(k, "u_advice0"), advice, "k = {k}: u_advice0 is what was sent");
        // The fake controller's action may miss a state; where it came, the error is the MPC's.
        if !log.text(k, "u_learner0").is_empty() {
            let error = (log.num(k, "u_learner0") - exact).abs();
            assert!((log.num(k, "input_error") - error).abs() <= 1e-12, "k = {k}: the error is against the MPC");
        }
        sum_sq += (advice - exact).powi(2);
    }
    let std = (sum_sq / n as f64).sqrt();
    assert!((0.4..0.6).contains(&std), "the advice's noise has σ = 0.5 (clipped where saturated): {std}");
    let report = trainer.report();
    assert_eq!((report.action_noise_std, report.action_noise_seed), (0.5, 3));
    // --theta-out holds the last θ published, with its version.
    let last = thetas.last().expect("thetas published");
    assert_eq!(Theta::read_json_file(&theta_out).unwrap(), last.theta);
    let file: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&theta_out).unwrap()).unwrap();
    assert_eq!(file["version"], serde_json::json!(last.version), "{file}");
}

#[test]
fn with_max_samples_the_trainer_fits_on_the_newest_window_and_still_learns_the_expert() {
    let LockstepRun { f, trainer, exit: (ok, _), thetas, .. } = lockstep_with_controller(
        &["--refit-every", "40", "--method", "inverse", "--refit-growth", "0", "--max-samples", "50"],
        160,
    );
    let worst = held_out_error(&f, &thetas.last().expect("a theta").theta);
    assert!(worst <= LEARNED_V, "held-out |h_theta - u_expert| max {worst} from the newest 50 samples");
    assert!(ok, "trainer exit; stderr:\n{}", trainer.stderr());
    let report = trainer.report();
    assert_eq!(report.samples, 160, "every sample is counted");
    assert_eq!(report.fits.count, 4);
    assert_eq!(report.fits.last_samples, Some(50), "the last fit ran on the window: {report:?}");
    assert_eq!(report.dataset.max_samples, 50);
    assert_eq!(report.dataset.forgotten_at_last_fit, 110);
}

#[test]
fn a_max_samples_below_what_theta_needs_is_refused_naming_the_flag() {
    let ns = Namespace::unique("test").unwrap();
    let out =
        Command::new(trainer_bin()).args(["run", "--namespace", ns.as_str(), "--max-samples", "3"]).output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--max-samples") && stderr.contains("3 is outside 7..="), "{stderr}");
}

#[test]
fn t_cut_stops_theta_publication_but_keeps_expert_acks() {
    let f = fixture();
    let ns = Namespace::unique("test").unwrap();
    let mut plant = Plant::new(&ns, f.n_s);
    // Ts = 0.02 s: t_cut = 1 s is sample 50; the last sample before it (49) gets a final fit.
    let mut trainer = TrainerProcess::start(&ns, &["--refit-every", "30", "--t-cut", "1.0", "--refit-growth", "0"]);
    let (mut thetas, mut sent, mut acks) = (Vec::new(), Vec::new(), Vec::new());
    let mut x = [0.0, 0.0];
    plant.run(&f, &mut x, 0, 90, false, &mut thetas, &mut sent, &mut acks);
    let offline = offline_expert(&f, &sent);
    for (ack, u) in acks.iter().zip(&offline) {
        assert!((ack.u.expect("ACTION_VALID after t_cut too") - u).abs() <= 1e-9, "k = {}", ack.k);
    }
    let refits: Vec<u64> = acks.iter().filter(|a| a.flags & expert_flags::THETA_PUBLISHED != 0).map(|a| a.k).collect();
    assert_eq!(refits, vec![29, 49]);
    assert_eq!(thetas.iter().map(|t| t.trained_through_k).collect::<Vec<_>>(), vec![29, 49]);
    assert!(thetas.iter().all(|t| t.acks_before <= 49), "no theta after t_cut");
    assert!(acks[50..].iter().all(|a| a.theta_version == 2));
    let (ok, _) = trainer.terminate();
    assert!(ok, "stderr:\n{}", trainer.stderr());
    let report = trainer.report();
    assert_eq!(report.samples, 50);
    assert_eq!(report.expert_solves, 90);
    assert_eq!(report.t_cut_k, Some(50));
    assert_eq!(report.theta_versions.last, Some(2));
}

#[test]
fn sigterm_ends_an_idle_trainer_cleanly_with_its_report() {
    let ns = Namespace::unique("test").unwrap();
    let mut trainer = TrainerProcess::start(&ns, &[]);
    // Wait (bounded) for the trainer's node to appear, so the signal reaches a running loop.
    let start = Instant::now();
    while !ipc::list_nodes(Some(&ns)).unwrap().iter().any(|n| n.name.as_deref() == Some(&format!("{ns}/trainer"))) {
        assert!(start.elapsed() < HANG, "the trainer node never appeared; stderr:\n{}", trainer.stderr());
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    let (ok, _) = trainer.terminate();
    assert!(ok, "stderr:\n{}", trainer.stderr());
    let report = trainer.report();
    assert_eq!(report.stop, "SIGTERM");
    assert_eq!(report.samples, 0);
    assert!(report.theta_versions.last.is_none());
}

#[test]
fn the_ready_file_appears_only_once_the_trainer_listens_to_the_controllers_actions() {
    // What a launcher relies on to start the controller after it: no port of the trainer's
    // may connect to the controller's action publisher or notifier inside a tick.
    let ns = Namespace::unique("test").unwrap();
    let marker = tempfile::tempdir().unwrap();
    let ready = marker.path().join("trainer.ready");
    let (node, _) = create_node(&ns, "controller").unwrap();
    let actions = Publisher::<ActionMsg>::create(&node, &ns).unwrap();
    let mut trainer = TrainerProcess::start(&ns, &["--ready-file", ready.to_str().unwrap()]);
    // Look often: a file written before the ports would be seen before they exist.
    let start = Instant::now();
    while !ready.exists() {
        assert!(start.elapsed() < HANG, "no ready file; stderr:\n{}", trainer.stderr());
        std::thread::sleep(Duration::from_micros(100));
    }
    let subscribers = actions.send(0, |a| a.set_u(&[0.0])).unwrap();
    let listeners = actions.notify().unwrap();
    assert_eq!((subscribers, listeners), (1, 1), "the trainer's action subscriber and its listener");
    let (ok, _) = trainer.terminate();
    assert!(ok, "stderr:\n{}", trainer.stderr());
}

#[test]
fn a_bad_initial_theta_is_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let bad =
        write_theta_file(dir.path(), "bad.json", r#"{"theta_su": [[0],[0],[0],[0],[0],[0]], "theta_uu": [[0.5]]}"#);
    let ns = Namespace::unique("test").unwrap();
    let out =
        Command::new(trainer_bin()).args(["run", "--namespace", ns.as_str(), "--theta"]).arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("bad.json"), "{stderr}");
}

const GOOD_THETA: &str = r#"{"theta_su": [[0.5],[0.1],[2.0],[0.0],[0.0],[0.3]], "theta_uu": [[1.5]]}"#;

/// A fake controller that keeps publishing actions made with θ version `version`.
fn spawn_action_source(ns: Namespace, version: u64, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let (node, _) = create_node(&ns, "controller").unwrap();
        let actions = Publisher::<ActionMsg>::create(&node, &ns).unwrap();
        let mut k = 0u64;
        while !stop.load(Ordering::Relaxed) {
            actions
                .publish(k, |a| {
                    a.theta_version = version;
                    a.set_u(&[0.0])
                })
                .unwrap();
            k += 1;
            std::thread::sleep(Duration::from_millis(10));
        }
    })
}

#[test]
fn push_publishes_a_good_file_with_the_version_after_the_current_one() {
    let f = fixture();
    let ns = Namespace::unique("test").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let good = write_theta_file(dir.path(), "good.json", GOOD_THETA);
    let (node, _) = create_node(&ns, "monitor").unwrap();
    let mut thetas =
        Subscriber::<ThetaMsg>::create(&node, &ns, 4, ThetaDims { n_s: f.n_s, q: 1 }, SequenceTracker::strict("theta"))
            .unwrap();
    // The running controller uses θ version 7.
    let stop = Arc::new(AtomicBool::new(false));
    let source = spawn_action_source(ns.clone(), 7, stop.clone());
    let mut child = Command::new(trainer_bin())
        .arg("push")
        .arg(&good)
        .args(["--namespace", ns.as_str()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let mut received = None;
    let status = loop {
        if let Ok(Some(t)) = thetas.latest() {
            received = Some((t.version(), t.to_theta().unwrap()));
        }
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(start.elapsed() < HANG, "push did not end");
        std::thread::sleep(Duration::from_millis(5));
    };
    stop.store(true, Ordering::Relaxed);
    source.join().unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), r#"{"version":8}"#);
    let (version, theta) = received.expect("the pushed theta arrived");
    assert_eq!(version, 8);
    assert_eq!(theta, Theta::read_json_file(&good).unwrap());

    // --version V above the current one wins.
    let out = Command::new(trainer_bin())
        .arg("push")
        .arg(&good)
        .args(["--namespace", ns.as_str(), "--version", "20"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), r#"{"version":20}"#);
}

#[test]
fn push_refuses_a_bad_file_and_publishes_nothing() {
    let f = fixture();
    let ns = Namespace::unique("test").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (node, _) = create_node(&ns, "monitor").unwrap();
    let mut thetas =
        Subscriber::<ThetaMsg>::create(&node, &ns, 4, ThetaDims { n_s: f.n_s, q: 1 }, SequenceTracker::strict("theta"))
            .unwrap();
    let cases = [
        ("below_identity.json", r#"{"theta_su": [[0],[0],[0],[0],[0],[0]], "theta_uu": [[0.5]]}"#, "theta_uu"),
        ("nan.json", r#"{"theta_su": [[NaN],[0],[0],[0],[0],[0]], "theta_uu": [[1.0]]}"#, "not a theta file"),
        ("wrong_dims.json", r#"{"theta_su": [[0],[0],[0]], "theta_uu": [[1.0]]}"#, "3×1"),
    ];
    for (name, text, what) in cases {
        let path = write_theta_file(dir.path(), name, text);
        let out =
            Command::new(trainer_bin()).arg("push").arg(&path).args(["--namespace", ns.as_str()]).output().unwrap();
        assert!(!out.status.success(), "{name} accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(name) && stderr.contains(what), "{name}: {stderr}");
    }
    let missing = dir.path().join("missing.json");
    let out =
        Command::new(trainer_bin()).arg("push").arg(&missing).args(["--namespace", ns.as_str()]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.json"));
    assert!(thetas.latest().unwrap().is_none(), "nothing was published");
    // No process of the pushes ever joined the namespace.
    let nodes = ipc::list_nodes(Some(&ns)).unwrap();
    assert!(nodes.iter().all(|n| n.name.as_deref() == Some(&format!("{ns}/monitor"))), "{nodes:?}");
}

/// A push into a namespace where nothing runs publishes θ to no one: it says so, naming the
/// namespace, and exits with its own status instead of the success a delivery would report.
#[test]
fn push_into_a_namespace_where_nobody_subscribes_says_so_and_exits_with_status_3() {
    let ns = Namespace::unique("nobody").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let good = write_theta_file(dir.path(), "good.json", GOOD_THETA);
    let out = Command::new(trainer_bin()).arg("push").arg(&good).args(["--namespace", ns.as_str()]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(i32::from(trainer::push::EXIT_NOBODY_SUBSCRIBES)), "{stderr}");
    assert!(stderr.contains(&format!("namespace {ns}")), "{stderr}");
    assert!(stderr.contains("nobody subscribes to theta") && stderr.contains("no controller"), "{stderr}");
    // What was published is still reported.
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), r#"{"version":1}"#);
}

#[test]
fn a_theta_pushed_into_a_running_system_is_delivered_and_the_trainer_continues_above_it() {
    let f = fixture();
    let ns = Namespace::unique("test").unwrap();
    let mut plant = Plant::new(&ns, f.n_s);
    let mut trainer =
        TrainerProcess::start(&ns, &["--refit-every", "20", "--method", "inverse", "--refit-growth", "0"]);
    let (mut thetas, mut sent, mut acks) = (Vec::new(), Vec::new(), Vec::new());
    let mut x = [0.0, 0.0];
    plant.run(&f, &mut x, 0, 20, false, &mut thetas, &mut sent, &mut acks);
    assert_eq!(thetas.iter().map(|t| t.version).collect::<Vec<_>>(), vec![1], "the first fit");

    // A user pushes a θ file while the trainer runs.
    let pushed = thetas[0].theta;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pushed.json");
    std::fs::write(&path, serde_json::to_string(&pushed.to_file(None)).unwrap()).unwrap();
    // The controller reads θ every tick; so does this fake plant while the push runs (a θ
    // reaches readers that are connected while its publisher lives).
    let mut push = Command::new(trainer_bin())
        .args(["push"])
        .arg(&path)
        .args(["--namespace", ns.as_str(), "--version", "50"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        plant.collect_thetas(&mut thetas, acks.len());
        if let Some(status) = push.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "push did not finish");
        std::thread::sleep(Duration::from_millis(5));
    };
    plant.collect_thetas(&mut thetas, acks.len());
    assert!(status.success(), "push failed");
    assert!(
        thetas.iter().any(|t| t.version == 50),
        "the pushed θ arrived: {:?}",
        thetas.iter().map(|t| t.version).collect::<Vec<_>>()
    );

    // The trainer's next fit is published above the pushed version, so a controller (whose
    // versions only go up; the plant's strict tracker checks the same) still takes it.
    plant.run(&f, &mut x, 20, 40, false, &mut thetas, &mut sent, &mut acks);
    let versions: Vec<u64> = thetas.iter().map(|t| t.version).collect();
    assert_eq!(versions, vec![1, 50, 51], "stderr:\n{}", trainer.stderr());
    let (ok, _) = trainer.terminate();
    assert!(ok, "trainer exit; stderr:\n{}", trainer.stderr());
}

/// Publishes states `ks` back to back, each announcing the next state at `deadline_ns`, and
/// collects the trainer's acks until the one for the last of them.
fn burst(plant: &mut Plant, f: &Fixture, ks: std::ops::Range<u64>, deadline_ns: u64) -> Vec<u64> {
    let last = ks.end - 1;
    for k in ks {
        let w = wiggle(k);
        let (x, r) = ([0.05 + w[0], w[1]], reference(k));
        let (x_r, _) = f.model.steady_state(r).unwrap();
        let xr = [x_r[0], x_r[1]];
        plant
            .states
            .publish(k, |m| {
                m.deadline_ns = deadline_ns;
                m.fill(k as f64 * f.config.plant.sample_period, &x, &xr, &[r], &x[..1])
            })
            .unwrap();
    }
    let (mut acked, start) = (Vec::new(), Instant::now());
    loop {
        match plant.experts.oldest() {
            Ok(Some(e)) => {
                acked.push(e.k());
                if e.k() == last {
                    return acked;
                }
            }
            Ok(None) => {
                assert!(start.elapsed() < HANG, "no ExpertMsg {last}; acked {acked:?}");
                let _ = plant.expert_waiter.wait(Duration::from_millis(100));
            }
            Err(e) => panic!("invalid expert message: {e}"),
        }
    }
}

#[test]
fn in_realtime_every_state_is_answered_in_order_and_only_a_backlog_long_past_is_skipped_to_the_newest() {
    let f = fixture();
    let ns = Namespace::unique("test").unwrap();
    let marker = tempfile::tempdir().unwrap();
    let ready = marker.path().join("trainer.ready");
    let mut plant = Plant::new(&ns, f.n_s);
    let mut trainer = TrainerProcess::start(
        &ns,
        &["--mode", "realtime", "--refit-every", "1000", "--ready-file", ready.to_str().unwrap()],
    );
    let start = Instant::now();
    while !ready.exists() {
        assert!(start.elapsed() < HANG, "no ready file; stderr:\n{}", trainer.stderr());
        std::thread::sleep(Duration::from_millis(5));
    }
    plant.states.update_connections().unwrap();
    // Thirty states at once whose successors are announced a second ahead: a late wake-up, not
    // a backlog. Every one is answered, in order.
    let now = ipc::messages::monotonic_ns();
    assert_eq!(burst(&mut plant, &f, 0..30, now + 1_000_000_000), (0..30).collect::<Vec<_>>());
    // Thirty more, each announcing a successor due a second ago: the trainer is far behind the
    // plant, answers the first it reads, then only the newest.
    let acked = burst(&mut plant, &f, 30..60, now - 1_000_000_000);
    assert_eq!(acked.first(), Some(&30));
    assert!(acked.windows(2).all(|w| w[0] < w[1]), "in order: {acked:?}");
    let (ok, _) = trainer.terminate();
    assert!(ok, "stderr:\n{}", trainer.stderr());
    let report = trainer.report();
    assert_eq!(report.states_received as usize, 30 + acked.len(), "{report:?}");
    assert_eq!(report.skipped_states as usize, 30 - acked.len(), "{report:?}");
    assert!(report.skipped_states > 0, "the backlog long past is skipped: acked {acked:?}");
    // Realtime never waits for a fit: it runs in the background class, behind the expert.
    let steps: Vec<&str> = report.realtime_setup.iter().map(|s| s.step.as_str()).collect();
    assert!(steps.contains(&"learning thread: sched_idle"), "{steps:?}");
}

/// A θ of a learner horizon H (n_s × H) is pushed with `--horizon H`; without it the
/// configured horizon (1) refuses it, naming both shapes, and nothing is published.
#[test]
fn a_theta_of_a_learner_horizon_is_pushed_with_that_horizon_and_refused_without_it() {
    let f = fixture();
    let ns = Namespace::unique("push-h").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let su: Vec<Vec<f64>> = (0..f.n_s).map(|i| vec![0.1 * i as f64, 0.0]).collect();
    let theta = learner::Theta::new(&su, &[vec![1.0, 0.0], vec![0.0, 1.0]]).unwrap();
    let path = dir.path().join("theta_h2.json");
    std::fs::write(&path, serde_json::to_string(&theta.to_file(None)).unwrap()).unwrap();
    let push = |extra: &[&str]| {
        Command::new(trainer_bin())
            .arg("push")
            .arg(&path)
            .args(["--namespace", ns.as_str()])
            .args(extra)
            .output()
            .unwrap()
    };
    let refused = push(&[]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && stderr.contains("6×2") && stderr.contains("6×1"), "{stderr}");
    assert!(stderr.contains("nothing published"), "{stderr}");
    let pushed = push(&["--horizon", "2"]);
    assert_eq!(pushed.status.code(), Some(i32::from(trainer::push::EXIT_NOBODY_SUBSCRIBES)), "published, to no one");
    assert_eq!(String::from_utf8_lossy(&pushed.stdout).trim(), r#"{"version":1}"#);
}
