//! Bad messages over real shared memory (issue 7.2): the real controller, plant_sim and
//! `trainer push` binaries, each in its own namespace, fed hand-made messages by this test, which
//! plays the other processes through `ipc` (a topic takes one publisher, so the test
//! *is* the plant, the controller or the trainer it needs).
//!
//! Each refusal is observed, not waited for by time: the test reads the binary's log (stderr)
//! and waits for the line that names the refused message before sending the next one.
//! Needs the workspace's binaries built (`cargo build --workspace`).

use ipc::refusal::Refusal;
use ipc::{create_node, IpcNode, Namespace, Publisher, Subscriber, Topic, Waiter, Wake};
use ipc::{
    messages::ActionMsg, messages::InputDims, messages::SequenceTracker, messages::StateDims, messages::StateMsg,
    messages::ThetaMsg, messages::MAX_THETA_VERSION,
};
use learner::Theta;
use mimic::binaries::Binaries;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};
use support::ThetaJson;

/// Generous: the machine is shared; nothing here measures time.
const PATIENCE: Duration = Duration::from_secs(30);

/// A binary under test, its stderr read line by line.
struct Proc {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl Proc {
    fn spawn(program: &Path, args: &[&str]) -> Proc {
        let mut child = Command::new(program)
            .args(args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{}: {e}", program.display()));
        let stderr = child.stderr.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Proc { child, lines, seen: Vec::new() }
    }

    /// Waits for a log line containing every one of `parts`; returns it.
    fn expect_line(&mut self, parts: &[&str]) -> String {
        let deadline = Instant::now() + PATIENCE;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if parts.iter().all(|p| line.contains(p)) {
                        return line;
                    }
                }
                Err(RecvTimeoutError::Timeout) => panic!("no log line with {parts:?}; seen:\n{}", self.seen.join("\n")),
                Err(RecvTimeoutError::Disconnected) => {
                    panic!("the process ended without a log line with {parts:?}; seen:\n{}", self.seen.join("\n"))
                }
            }
        }
    }

    /// SIGTERM, then waits; the run must end cleanly. Returns the rest of its log.
    fn terminate(mut self) -> Vec<String> {
        // SAFETY: a signal to our own child, not yet reaped.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let status = self.child.wait().unwrap();
        self.seen.extend(self.lines.iter());
        assert!(status.success(), "exit {status}; log:\n{}", self.seen.join("\n"));
        self.seen
    }

    /// Waits for the process to end by itself. Returns its exit success and its log.
    fn finish(mut self) -> (bool, Vec<String>) {
        let status = self.child.wait().unwrap();
        self.seen.extend(self.lines.iter());
        (status.success(), self.seen)
    }
}

/// The controller's report, read as its type first: a missing or renamed field fails by name.
fn controller_report(path: &Path) -> serde_json::Value {
    testkit::read_report_as::<controller::run::RunReport>(path)
}

fn theta_file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// θ of an LQR-like law for the helicopter (n_s = 6, m = 1), scaled by `gain`.
fn lqr_theta(gain: f64) -> Theta {
    let su: Vec<Vec<f64>> = [0.0, 0.0, 40.0, 2.0, 0.0, 0.0].iter().map(|v| vec![v * gain]).collect();
    Theta::new(&su, &[vec![1.0]]).unwrap()
}

/// The test as the plant: publishes states, reads the controller's actions.
struct FakePlant {
    states: Publisher<StateMsg>,
    actions: Subscriber<ActionMsg>,
    waiter: Waiter,
}

/// A state the controller answers with a non-zero, unsaturated action.
const X: [f64; 2] = [0.1, 0.0];
const X_R: [f64; 2] = [0.15, 0.0];

impl FakePlant {
    fn new(node: &IpcNode, ns: &Namespace) -> FakePlant {
        FakePlant {
            states: Publisher::create(node, ns).unwrap(),
            actions: Subscriber::create(node, ns, 16, InputDims { m: 1 }, SequenceTracker::allowing_restarts("a"))
                .unwrap(),
            waiter: Waiter::create(node, ns, Topic::Action).unwrap(),
        }
    }

    fn publish(&self, k: u64, x: &[f64], x_r: &[f64], y: f64) {
        self.states.publish(k, |m| m.fill(0.02 * k as f64, x, x_r, &[x_r[0]], &[y])).unwrap();
    }

    /// Publishes the standard state k and returns the answer (u, θ version) to it.
    fn ask(&mut self, k: u64) -> (f64, u64) {
        self.publish(k, &X, &X_R, X[0]);
        self.answer(k)
    }

    /// Waits for the action answering k (re-offering the state to a late controller).
    fn answer(&mut self, k: u64) -> (f64, u64) {
        let deadline = Instant::now() + PATIENCE;
        loop {
            assert!(Instant::now() < deadline, "no action for state {k}");
            if let Some(a) = self.actions.oldest().unwrap() {
                // States are asked one at a time: any other answer is to a state that should
                // have been refused (or a duplicate).
                assert_eq!(a.k(), k, "an action for state {} while waiting for {k}: {:?}", a.k(), a.u());
                assert_eq!(a.u().len(), 1);
                return (a.u()[0], a.theta_version);
            }
            if let Some(Wake::Timeout) = self.waiter.wait(Duration::from_millis(50)) {
                self.states.update_connections().unwrap();
            }
        }
    }
}

/// How a test spoils a θ message before it is sent.
type Spoil = Box<dyn Fn(&mut ThetaMsg)>;

/// A state case: k, x, x_r, y, and the words of the controller's log line.
type StateCase<'a> = (u64, &'a [f64], &'a [f64], f64, &'a [&'a str]);

/// θ with NaN or Inf, wrong dimensions, θ_uu not ⪰ I, versions that go back (within a session,
/// from a second publisher, repeated): each refused with its reason in the report and the log,
/// the previous θ kept (its actions identical and finite), and a good θ still taken afterwards.
#[test]
fn the_controller_refuses_bad_theta_keeps_the_last_good_one_and_says_why() {
    let bins = Binaries::locate().expect("workspace binaries (cargo build --workspace)");
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("badtheta").unwrap();
    let report = dir.path().join("controller.json");
    let mut controller = Proc::spawn(
        &bins.controller,
        &["run", "--namespace", ns.as_str(), "--theta-wait-ms", "0", "--report", report.to_str().unwrap()],
    );
    let (node, _) = create_node(&ns, "test-trainer-and-plant").unwrap();
    let trainer = Publisher::<ThetaMsg>::create(&node, &ns).unwrap();
    let mut plant = FakePlant::new(&node, &ns);

    let good = lqr_theta(1.0);
    trainer
        .publish(5, |m| {
            m.write_theta(&good);
            Ok(())
        })
        .unwrap();
    // Until the controller has taken θ 5, ask again (and re-offer θ to a late subscriber).
    let mut k = 0;
    let (u_good, _) = loop {
        let answer = plant.ask(k);
        k += 1;
        if answer.1 == 5 {
            break answer;
        }
        trainer.update_connections().unwrap();
    };
    assert!(u_good.is_finite() && u_good != 0.0);

    let other = lqr_theta(0.5);
    // (version, how the message is spoiled, the log line's words)
    let cases: Vec<(u64, Spoil, &[&str])> = vec![
        (
            6,
            Box::new(move |m| {
                m.write_theta(&other);
                m.theta_su[2][0] = f64::NAN;
            }),
            &["θ message rejected", "sample 6", "theta.theta_su[2] = NaN is not finite", "keeping version 5"],
        ),
        (
            7,
            Box::new(move |m| {
                m.write_theta(&other);
                m.theta_uu[0][0] = f64::INFINITY;
            }),
            &["sample 7", "theta.theta_uu[0] = inf is not finite"],
        ),
        (
            8,
            Box::new(move |m| {
                m.write_theta(&other);
                m.n_s = 3;
            }),
            &["sample 8", "theta.n_s = 3, expected 6"],
        ),
        // A refused θ with the largest version a θ may have: only a θ the controller took may
        // set the version the next must be above, or this one would freeze learning.
        (
            MAX_THETA_VERSION,
            Box::new(move |m| {
                m.write_theta(&other);
                m.theta_uu[0][0] = 0.5;
            }),
            &["rejected", "theta_uu >= I", "0.5", "keeping version 5"],
        ),
        (
            u64::MAX,
            Box::new(move |m| m.write_theta(&other)),
            &["θ message rejected", "version 18446744073709551615 is above the largest accepted"],
        ),
        // Valid but beyond what the policy can factorize (2·θ_uu overflows).
        (
            10,
            Box::new(move |m| {
                m.write_theta(&other);
                m.theta_uu[0][0] = 1e308;
            }),
            &["θ version 10 rejected", "theta_uu[0][0] = 1e308 is out of range", "keeping version 5"],
        ),
        (3, Box::new(move |m| m.write_theta(&other)), &["sample 3", "sequence 3 after 5 (went backwards)"]),
        (5, Box::new(move |m| m.write_theta(&other)), &["sample 5", "sequence 5 repeated"]),
    ];
    for (version, spoil, words) in &cases {
        trainer
            .publish(*version, |m| {
                spoil(m);
                Ok(())
            })
            .unwrap();
        controller.expect_line(words);
        // The θ in use is unchanged: the same state gets the same, finite action from version 5.
        let (u, v) = plant.ask(k);
        k += 1;
        assert_eq!((u, v), (u_good, 5), "after the bad θ version {version}");
    }
    // A restarted trainer (a new publisher session) must continue above the last version.
    {
        let restarted = Publisher::<ThetaMsg>::create(&node, &ns).unwrap();
        restarted
            .publish(4, |m| {
                m.write_theta(&lqr_theta(0.5));
                Ok(())
            })
            .unwrap();
        controller.expect_line(&["sample 4", "publisher session changed and sequence 4 is not after 5"]);
        let (u, v) = plant.ask(k);
        k += 1;
        assert_eq!((u, v), (u_good, 5));
    }
    // A good θ is still taken.
    trainer
        .publish(11, |m| {
            m.write_theta(&lqr_theta(0.5));
            Ok(())
        })
        .unwrap();
    let (u_new, _) = loop {
        let answer = plant.ask(k);
        k += 1;
        if answer.1 == 11 {
            break answer;
        }
    };
    assert!(u_new.is_finite() && (u_new - u_good).abs() > 1e-6, "θ 11 is in use: {u_new} vs {u_good}");

    drop((trainer, plant, node));
    controller.terminate();
    let r = controller_report(&report);
    assert_eq!(r["theta_version"], 11, "{r}");
    assert_eq!(r["theta_swaps"], 2, "θ 5 and θ 11 only: {r}");
    assert_eq!(r["theta_rejected"], 9, "{r}");
    let reasons = &r["theta_rejected_reasons"];
    for (reason, count) in [
        ("non_finite", 2),
        ("dimension", 1),
        ("theta_not_above_identity", 1),
        ("version_out_of_range", 1),
        ("theta_out_of_range", 1),
        ("sequence_backwards", 1),
        ("sequence_repeated", 1),
        ("session_restart_backwards", 1),
    ] {
        assert_eq!(reasons[reason], count, "{reason} in {reasons}");
    }
    // No bad θ ever reached the solver: every tick was solved, or waiting for the first θ.
    let counts = &r["status_counts"];
    let (optimal, not_ready) = (counts["optimal"].as_u64().unwrap(), counts["not_ready"].as_u64().unwrap());
    assert_eq!(optimal + not_ready, r["ticks"].as_u64().unwrap(), "{r}");
    assert!(optimal >= 9, "{r}");
}

/// A controller started with the LQR-like θ of gain 1 as version 0, reporting to `report`.
fn controller_with_theta(dir: &Path, ns: &Namespace, report: &Path) -> Proc {
    let bins = Binaries::locate().expect("workspace binaries (cargo build --workspace)");
    let theta = theta_file(dir, "theta.json", &serde_json::to_string(&lqr_theta(1.0).to_file(None)).unwrap());
    Proc::spawn(
        &bins.controller,
        &[
            "run",
            "--namespace",
            ns.as_str(),
            "--theta-wait-ms",
            "0",
            "--theta",
            theta.to_str().unwrap(),
            "--report",
            report.to_str().unwrap(),
        ],
    )
}

/// States with NaN or Inf, out of range, of the wrong dimension or going back are skipped (never
/// answered, so no action can carry NaN), counted by reason and logged; a sequence gap is
/// answered and counted as missed states.
#[test]
fn the_controller_skips_bad_states_counts_them_and_never_emits_nan() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("badstate").unwrap();
    let report = dir.path().join("controller.json");
    let mut controller = controller_with_theta(dir.path(), &ns, &report);
    let (node, _) = create_node(&ns, "test-plant").unwrap();
    let mut plant = FakePlant::new(&node, &ns);
    let (u0, v0) = plant.ask(0);
    assert!(u0.is_finite() && v0 == 0);

    let nan = f64::NAN;
    // (k, x, x_r, y, the log line's words)
    let cases: &[StateCase] = &[
        (1, &[nan, 0.0], &X_R, 0.1, &["state rejected", "sample 1", "state.x[0] = NaN is not finite"]),
        (2, &[0.1, 1e300], &X_R, 0.1, &["sample 2", "state.x[1] = 1e300 is out of range"]),
        (3, &X, &[f64::INFINITY, 0.0], 0.1, &["sample 3", "state.x_r[0] = inf is not finite"]),
        (4, &X, &X_R, f64::NEG_INFINITY, &["sample 4", "state.y[0] = -inf is not finite"]),
        (5, &[0.1, 0.0, 0.0], &[0.2, 0.0, 0.0], 0.1, &["sample 5", "state.n = 3, expected 2"]),
    ];
    for (k, x, x_r, y, words) in cases {
        plant.publish(*k, x, x_r, *y);
        controller.expect_line(words);
    }
    // A gap: 6, 7 and 8 never sent (1..=5 were refused, so 8 states are missing after 0).
    let (u9, _) = plant.ask(9);
    assert_eq!(u9, u0, "the same state, the same θ, the same action");
    // Backwards within the session: refused.
    plant.publish(7, &X, &X_R, X[0]);
    controller.expect_line(&["sample 7", "sequence 7 after 9 (went backwards)"]);
    let (u10, _) = plant.ask(10);
    assert_eq!(u10, u0);
    // No action was ever sent for a refused state, and every action sent was finite.
    if let Some(a) = plant.actions.oldest().unwrap() {
        panic!("an unexpected action for state {}: {:?}", a.k(), a.u());
    }

    drop((plant, node));
    controller.terminate();
    let r = controller_report(&report);
    assert_eq!(r["ticks"], 3, "states 0, 9 and 10 answered: {r}");
    assert_eq!(r["status_counts"]["optimal"], 3, "{r}");
    assert_eq!(r["missed_states"], 8, "{r}");
    let invalid = &r["invalid_states"];
    for (reason, count) in [("non_finite", 3), ("out_of_range", 1), ("dimension", 1), ("sequence_backwards", 1)] {
        assert_eq!(invalid[reason], count, "{reason} in {invalid}");
    }
}

/// Forged sequence jumps that add up past 2⁶⁴ (a jump to k = 2⁶⁴ − 1, a new session, another
/// jump): the controller keeps answering and its missed-state count saturates instead of
/// wrapping (or, in a debug build, panicking inside the tick).
#[test]
fn forged_sequence_jumps_saturate_the_missed_state_count() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("seqjump").unwrap();
    let report = dir.path().join("controller.json");
    let controller = controller_with_theta(dir.path(), &ns, &report);
    let (node, _) = create_node(&ns, "test-plant").unwrap();
    let mut plant = FakePlant::new(&node, &ns);
    let (u0, _) = plant.ask(0);
    assert_eq!(plant.ask(u64::MAX).0, u0, "2⁶⁴ − 2 states missed, then answered");
    plant.states.restart_session();
    assert_eq!(plant.ask(0).0, u0, "a new session");
    assert_eq!(plant.ask(5).0, u0, "4 more missed: the count is past 2⁶⁴");
    assert_eq!(plant.ask(6).0, u0);
    drop((plant, node));
    controller.terminate();
    let r = controller_report(&report);
    assert_eq!(r["ticks"], 5, "{r}");
    assert_eq!(r["missed_states"], u64::MAX, "saturated: {r}");
    assert_eq!(r["plant_restarts"], 1, "{r}");
}

/// The test as the controller of a plant_sim run: its ports exist before the plant starts, so
/// no sample is lost to a late join.
struct FakeController {
    _node: IpcNode,
    actions: Publisher<ActionMsg>,
    states: Subscriber<StateMsg>,
    waiter: Waiter,
}

impl FakeController {
    fn new(ns: &Namespace) -> FakeController {
        let (node, _) = create_node(ns, "test-controller").unwrap();
        let actions = Publisher::<ActionMsg>::create(&node, ns).unwrap();
        let states =
            Subscriber::create(&node, ns, 64, StateDims { n: 2, ny: 1 }, SequenceTracker::allowing_restarts("s"))
                .unwrap();
        let waiter = Waiter::create(&node, ns, Topic::State).unwrap();
        FakeController { _node: node, actions, states, waiter }
    }

    /// Answers every state k with the actions `answers(k)`, in order, 100 ms apart (a second
    /// answer is a controller that recovered), until `plant` exits.
    fn serve(&mut self, plant: &mut Proc, mut answers: impl FnMut(u64) -> Vec<Vec<f64>>) {
        let deadline = Instant::now() + PATIENCE;
        while plant.child.try_wait().unwrap().is_none() {
            assert!(Instant::now() < deadline, "plant_sim did not finish");
            let _ = self.waiter.wait(Duration::from_millis(20));
            while let Some(s) = self.states.oldest().unwrap() {
                let k = s.k();
                drop(s);
                for (i, u) in answers(k).iter().enumerate() {
                    if i > 0 {
                        std::thread::sleep(Duration::from_millis(100));
                    }
                    self.actions.publish(k, |a| a.set_u(u)).unwrap();
                }
            }
        }
    }
}

/// Starts `plant_sim run` in `ns` with the config text, the clock flags, a report and a log.
fn start_plant(ns: &Namespace, dir: &Path, config: &str, clock: &[&str]) -> Proc {
    let bins = Binaries::locate().expect("workspace binaries (cargo build --workspace)");
    std::fs::write(dir.join("plant.toml"), config).unwrap();
    let (config, report, log) = (dir.join("plant.toml"), dir.join("plant.json"), dir.join("plant.csv"));
    let mut args = vec!["run", "--namespace", ns.as_str(), "--config", config.to_str().unwrap()];
    args.extend_from_slice(clock);
    args.extend(["--report", report.to_str().unwrap(), "--log", log.to_str().unwrap()]);
    Proc::spawn(&bins.plant_sim, &args)
}

/// The plant's CSV log as (k, u_applied0, source) per row; asserts every applied input is finite.
fn applied_inputs(log: &Path) -> Vec<(u64, f64, String)> {
    let log = testkit::CsvLog::read(log);
    (0..log.rows.len())
        .map(|r| {
            let (k, u): (u64, f64) = (log.text(r, "k").parse().unwrap(), log.num(r, "u_applied0"));
            assert!(u.is_finite(), "sample {k}: applied {u}");
            (k, u, log.text(r, "source").to_string())
        })
        .collect()
}

/// The test as the controller answers NaN (and wrong-sized) actions: plant_sim refuses and
/// counts them, holds, then applies its fixed safe action; no NaN is ever applied.
#[test]
fn plant_sim_refuses_nan_actions_and_applies_the_safe_action() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("badaction").unwrap();
    let mut controller = FakeController::new(&ns);
    let samples = 60u64;
    let mut plant = start_plant(
        &ns,
        dir.path(),
        "[run]\nsafe_action = \"fixed\"\nsafe_input = [1.5]\noutage_ticks = 3\n",
        &["--mode", "realtime", "--rate", "100", "--duration", "1.2"],
    );
    // Valid answers (u = 2) up to sample 19, then garbage only: NaN, and every fifth a u of the
    // wrong length.
    const FIRST_BAD: u64 = 20;
    let mut sent_bad = 0u64;
    controller.serve(&mut plant, |k| {
        if k >= FIRST_BAD {
            sent_bad += 1;
        }
        vec![if k < FIRST_BAD {
            vec![2.0]
        } else if k % 5 == 0 {
            vec![1.0, 1.0]
        } else {
            vec![f64::NAN]
        }]
    });
    let (ok, plant_log) = plant.finish();
    assert!(ok, "plant_sim failed:\n{}", plant_log.join("\n"));
    // Read as the plant's own report type: a renamed or missing field fails here, by name.
    let text = std::fs::read_to_string(dir.path().join("plant.json")).unwrap();
    let r: plant_sim::run::RunReport = serde_json::from_str(&text).unwrap();
    assert_eq!(r.ticks, samples, "{text}");
    let invalid = r.invalid_messages;
    let (non_finite, dimension) = (invalid.get(Refusal::NonFinite), invalid.get(Refusal::Dimension));
    let refused = non_finite + dimension;
    // Every bad action the plant received is refused and counted (the last one or two may come
    // after its final tick).
    assert!(refused <= sent_bad && refused + 2 >= sent_bad, "{refused} of {sent_bad} counted: {invalid:?}");
    assert_eq!(invalid.total(), refused, "nothing else was refused: {invalid:?}");
    assert!(non_finite > 0 && dimension > 0, "{invalid:?}");
    let logged = |words: &[&str]| plant_log.iter().any(|l| words.iter().all(|w| l.contains(w)));
    assert!(logged(&["(non_finite); first: action: sample", "action.u[0] = NaN is not finite"]), "{plant_log:?}");
    assert!(logged(&["(dimension); first: action: sample", "action.m = 2, expected 1"]), "{plant_log:?}");
    assert!(r.safe_action_ticks >= samples - FIRST_BAD - 3, "{text}");

    // The log: what was applied is always finite; from FIRST_BAD on never the learner's; after
    // outage_ticks misses, the safe input.
    let rows = applied_inputs(&dir.path().join("plant.csv"));
    assert_eq!(rows.len() as u64, samples);
    for (k, u, source) in &rows {
        if *k >= FIRST_BAD {
            assert_ne!(source, "learner", "sample {k} applied a refused action");
        }
        if *k >= FIRST_BAD + 3 {
            assert_eq!((source.as_str(), *u), ("safe", 1.5), "sample {k}");
        }
    }
}

/// In lockstep a NaN (or wrong-sized) action is no answer: plant_sim refuses and counts it and
/// keeps waiting for a valid action for the same sample, which it then applies; when none comes,
/// the lockstep timeout ends the run with a message naming the sample. No NaN is ever applied.
#[test]
fn in_lockstep_a_refused_action_is_not_an_answer_and_the_timeout_names_the_sample() {
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("badaction-ls").unwrap();
    let mut controller = FakeController::new(&ns);
    let mut plant =
        start_plant(&ns, dir.path(), "[run]\nlockstep_timeout = 1.0\n", &["--mode", "lockstep", "--duration", "1.0"]);
    // The valid answer to sample k: distinct per sample, so the log shows which was applied.
    let good = |k: u64| 0.1 * k as f64;
    // Sample 10: NaN first, then (a recovered controller) the valid answer; whether the plant
    // reads the bad one before the good one arrives or both at once, it refuses the first and
    // applies the second. Sample 20: a u of the wrong length first. Sample 30: NaN only.
    const NAN_ONLY: u64 = 30;
    controller.serve(&mut plant, |k| match k {
        10 => vec![vec![f64::NAN], vec![good(k)]],
        20 => vec![vec![1.0, 1.0], vec![good(k)]],
        NAN_ONLY => vec![vec![f64::NAN]],
        _ => vec![vec![good(k)]],
    });
    let (ok, plant_log) = plant.finish();
    assert!(!ok, "the run must fail at the timeout:\n{}", plant_log.join("\n"));
    let logged = |words: &[&str]| plant_log.iter().any(|l| words.iter().all(|w| l.contains(w)));
    assert!(logged(&["sample 30", "the controller's action", "run.lockstep_timeout"]), "{plant_log:?}");
    assert!(logged(&["(non_finite); first: action: sample 10", "action.u[0] = NaN is not finite"]), "{plant_log:?}");
    assert!(logged(&["(dimension); first: action: sample 20", "action.m = 2, expected 1"]), "{plant_log:?}");
    let r = testkit::read_report_as::<plant_sim::run::RunReport>(&dir.path().join("plant.json"));
    assert_eq!(r["ticks"], NAN_ONLY, "samples 0..29 were stepped, 30 waited for: {r}");
    let invalid = &r["invalid_messages"];
    assert_eq!(invalid["non_finite"], 2, "{invalid}");
    assert_eq!(invalid["dimension"], 1, "{invalid}");
    let rows = applied_inputs(&dir.path().join("plant.csv"));
    assert_eq!(rows.len() as u64, NAN_ONLY, "one row per stepped sample");
    for (k, u, source) in &rows {
        assert_eq!((source.as_str(), *u), ("learner", good(*k)), "sample {k}: the valid answer, never the refused one");
    }
}

/// Pushes `file` until the controller answers with a θ version above `above`; returns it. A
/// pushed θ lives only while `push` runs (it re-delivers for ~200 ms, see trainer/src/push.rs):
/// on a loaded machine the controller may connect after it is gone, so it is pushed again.
fn push_until_taken(
    plant: &mut FakePlant,
    push: &dyn Fn(&Path) -> std::process::Output,
    file: &Path,
    above: u64,
    k: &mut u64,
) -> u64 {
    for _ in 0..10 {
        let out = push(file);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let until = Instant::now() + Duration::from_secs(2);
        while Instant::now() < until {
            let (_, v) = plant.ask(*k);
            *k += 1;
            if v > above {
                return v;
            }
        }
    }
    panic!("{} was never taken", file.display());
}

/// `trainer push` of a bad θ file is refused before anything is published: non-zero exit, a
/// message naming the file and the problem, and a running controller that sees no θ message at
/// all (its version unchanged, nothing rejected); a good file afterwards is still taken.
#[test]
fn trainer_push_refuses_bad_files_before_publishing() {
    let bins = Binaries::locate().expect("workspace binaries (cargo build --workspace)");
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("badpush").unwrap();
    let report = dir.path().join("controller.json");
    let controller = Proc::spawn(
        &bins.controller,
        &["run", "--namespace", ns.as_str(), "--theta-wait-ms", "0", "--report", report.to_str().unwrap()],
    );
    let (node, _) = create_node(&ns, "test-plant").unwrap();
    let mut plant = FakePlant::new(&node, &ns);
    let push = |file: &Path| {
        Command::new(&bins.trainer)
            .args(["push"])
            .arg(file)
            .args(["--namespace", ns.as_str()])
            .env("RUST_LOG", "warn")
            .output()
            .unwrap()
    };
    let mut k = 0;
    let good = serde_json::to_string(&lqr_theta(1.0).to_file(None)).unwrap();
    let v1 = push_until_taken(&mut plant, &push, &theta_file(dir.path(), "good.json", &good), 0, &mut k);
    let (u_good, _) = plant.ask(k);
    k += 1;

    // (file content, words the error must contain)
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "nan.json",
            r#"{"theta_su": [[NaN],[0],[0],[0],[0],[0]], "theta_uu": [[1]]}"#,
            &["nan.json", "not a theta file"],
        ),
        ("inf.json", r#"{"theta_su": [[1e999],[0],[0],[0],[0],[0]], "theta_uu": [[1]]}"#, &["inf.json", "line 1"]),
        (
            "dims.json",
            r#"{"theta_su": [[1],[0],[0]], "theta_uu": [[1]]}"#,
            &["dims.json", "3×1", "6×1", "nothing published"],
        ),
        (
            "psd.json",
            r#"{"theta_su": [[1],[0],[0],[0],[0],[0]], "theta_uu": [[0.5]]}"#,
            &["psd.json", "theta_uu >= I", "0.5"],
        ),
        (
            "ragged.json",
            r#"{"theta_su": [[1],[0],[0,1],[0],[0],[0]], "theta_uu": [[1]]}"#,
            &["ragged.json", "theta_su row 2: 2 entries where 1 were expected"],
        ),
        ("missing.json", r#"{"theta_su": [[1],[0],[0],[0],[0],[0]]}"#, &["missing.json", "theta_uu"]),
        ("empty.json", "", &["empty.json", "not a theta file"]),
        (
            "huge.json",
            r#"{"theta_su": [[1],[0],[0],[0],[0],[0]], "theta_uu": [[1e308]]}"#,
            &["huge.json", "theta_uu[0][0] = 1e308 is out of range"],
        ),
    ];
    for (name, text, words) in cases {
        let out = push(&theta_file(dir.path(), name, text));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name} was accepted");
        for w in *words {
            assert!(stderr.contains(w), "{name}: `{w}` not in: {stderr}");
        }
        assert_eq!(plant.ask(k), (u_good, v1), "after pushing {name}");
        k += 1;
    }
    // A missing file too.
    let out = push(&dir.path().join("absent.json"));
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("absent.json"));
    // A version no later θ could follow: refused, or every later θ would be refused as older.
    let out = Command::new(&bins.trainer)
        .arg("push")
        .arg(dir.path().join("good.json"))
        .args(["--namespace", ns.as_str(), "--version", &u64::MAX.to_string()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "--version 2^64-1 was accepted: {stderr}");
    assert!(stderr.contains("--version 18446744073709551615 is above the largest theta version"), "{stderr}");
    assert_eq!(plant.ask(k), (u_good, v1), "after pushing --version 2^64-1");
    k += 1;

    let good2 = serde_json::to_string(&lqr_theta(0.5).to_file(None)).unwrap();
    let v2 = push_until_taken(&mut plant, &push, &theta_file(dir.path(), "good2.json", &good2), v1, &mut k);
    drop((plant, node));
    controller.terminate();
    let r = controller_report(&report);
    assert_eq!(r["theta_rejected"], 0, "a bad file never reached the controller: {r}");
    assert!(r["theta_swaps"].as_u64().unwrap() >= 2, "{r}");
    assert_eq!(r["theta_version"], v2, "{r}");
}

#[test]
fn mimic_run_refuses_a_rate_outside_the_bounds_of_run_rate_hz_before_starting_anything() {
    let dir = tempfile::tempdir().unwrap();
    for (rate, want) in [
        ("1e-10", "--rate: 0.0000000001 Hz is outside 0.000011574074074074073..=1000000 Hz"),
        ("1e9", "--rate: 1000000000 Hz is outside 0.000011574074074074073..=1000000 Hz"),
    ] {
        let out_dir = dir.path().join(rate);
        let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
            .args(["run", "--mode", "realtime", "--duration", "1", "--rate", rate, "--out"])
            .arg(&out_dir)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "--rate {rate} was accepted: {stderr}");
        assert!(stderr.contains(want), "{stderr}");
        assert!(!out_dir.exists(), "no process was started and nothing written for --rate {rate}");
    }
}
