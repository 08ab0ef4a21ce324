//! Helpers for the `plant_sim run` tests: the real binary, and tiny fake controller and trainer
//! threads (each with its own iceoryx2 node; ports are created inside the thread, they are not
//! `Send`).
#![allow(dead_code)]

use ipc::{create_node, Namespace, Publisher, Subscriber, Topic, Waiter};
use ipc::{
    messages::expert_flags, messages::ActionMsg, messages::ExpertMsg, messages::SequenceTracker, messages::StateDims,
    messages::StateMsg,
};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// The helicopter's dimensions.
pub const HELI: StateDims = StateDims { n: 2, ny: 1 };

/// A control law u = f(x) for one input.
pub type Law = fn(&[f64]) -> f64;

/// Which samples a fake controller answers.
#[derive(Debug, Clone, Copy)]
pub enum Answering {
    /// Every sample.
    All,
    /// Samples k < K only (then silent, ports dropped: the controller "died").
    Until(u64),
    /// Samples k < K1, then silent, then from K2 on with a new publisher (a restart).
    Restart(u64, u64),
}

/// A fake process running in a thread.
pub struct Fake {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<u64>>,
}

impl Fake {
    /// Runs `body` on a thread of its own, with the namespace, the stop flag it polls and the
    /// sender it signals once its ports exist; returns after that signal.
    fn spawn(
        ns: &Namespace,
        body: impl FnOnce(Namespace, Arc<AtomicBool>, mpsc::Sender<()>) -> u64 + Send + 'static,
    ) -> Fake {
        let (ns, stop) = (ns.clone(), Arc::new(AtomicBool::new(false)));
        let (ready, started) = mpsc::channel();
        let flag = Arc::clone(&stop);
        let handle = std::thread::spawn(move || body(ns, flag, ready));
        started.recv_timeout(Duration::from_secs(30)).expect("the fake process started");
        Fake { stop, handle: Some(handle) }
    }

    /// Stops it and returns how many messages it sent.
    pub fn finish(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.take().map(|h| h.join().unwrap()).unwrap_or(0)
    }
}

impl Drop for Fake {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// A fake controller answering states with `law`; returns once its subscriber exists.
pub fn spawn_controller(ns: &Namespace, law: Law, answering: Answering) -> Fake {
    Fake::spawn(ns, move |ns, stop, ready| {
        let (node, _) = create_node(&ns, "controller").unwrap();
        let mut states =
            Subscriber::<StateMsg>::create(&node, &ns, 16, HELI, SequenceTracker::allowing_restarts("state")).unwrap();
        let mut waiter = Waiter::create(&node, &ns, Topic::State).unwrap();
        let mut actions = Some(Publisher::<ActionMsg>::create(&node, &ns).unwrap());
        ready.send(()).unwrap();
        let mut sent = 0;
        while !stop.load(Ordering::Relaxed) {
            if waiter.wait(Duration::from_millis(20)).is_none() {
                break;
            }
            while let Ok(Some(state)) = states.oldest() {
                let k = state.header.sequence;
                let answer = match answering {
                    Answering::All => true,
                    Answering::Until(kk) => k < kk,
                    Answering::Restart(k1, k2) => k < k1 || k >= k2,
                };
                if let Answering::Until(kk) | Answering::Restart(kk, _) = answering {
                    if k >= kk && actions.is_some() && !answer {
                        actions = None; // "killed": the publisher goes away
                    }
                }
                if !answer {
                    continue;
                }
                if actions.is_none() {
                    actions = Some(Publisher::<ActionMsg>::create(&node, &ns).unwrap());
                    // "restarted"
                }
                let u = law(state.x());
                let publish_ns = state.header.publish_ns;
                actions
                    .as_ref()
                    .unwrap()
                    .publish(k, |a| {
                        a.state_publish_ns = publish_ns;
                        a.set_u(&[u])
                    })
                    .unwrap();
                sent += 1;
            }
        }
        sent
    })
}

/// A fake trainer answering every state with an expert message carrying `law`'s input and the
/// θ-published acknowledgement.
pub fn spawn_trainer(ns: &Namespace, law: Law) -> Fake {
    Fake::spawn(ns, move |ns, stop, ready| {
        let (node, _) = create_node(&ns, "trainer").unwrap();
        let mut states =
            Subscriber::<StateMsg>::create(&node, &ns, 64, HELI, SequenceTracker::allowing_restarts("state")).unwrap();
        let mut waiter = Waiter::create(&node, &ns, Topic::State).unwrap();
        let experts = Publisher::<ExpertMsg>::create(&node, &ns).unwrap();
        ready.send(()).unwrap();
        let mut sent = 0;
        while !stop.load(Ordering::Relaxed) {
            if waiter.wait(Duration::from_millis(20)).is_none() {
                break;
            }
            while let Ok(Some(state)) = states.oldest() {
                let u = law(state.x());
                experts
                    .publish(state.header.sequence, |e| {
                        e.flags = expert_flags::THETA_PUBLISHED;
                        e.set_u(&[u])
                    })
                    .unwrap();
                sent += 1;
            }
        }
        sent
    })
}

/// A fake relay of the trainer's topics (the rig's Zenoh bridge) that loses its state subscriber at
/// `lost_at` and subscribes again later, while its expert publisher keeps refreshing its own
/// connections every 20 ms, as the bridge does, which wakes the plant's wait each time.
pub fn spawn_relay_that_resubscribes(ns: &Namespace, law: Law, lost_at: u64) -> Fake {
    Fake::spawn(ns, move |ns, stop, ready| {
        let (node, _) = create_node(&ns, "bridge").unwrap();
        let subscribe = || {
            Subscriber::<StateMsg>::create(&node, &ns, 64, HELI, SequenceTracker::allowing_restarts("state")).unwrap()
        };
        let mut states = Some(subscribe());
        let mut waiter = Waiter::create(&node, &ns, Topic::State).unwrap();
        let experts = Publisher::<ExpertMsg>::create(&node, &ns).unwrap();
        ready.send(()).unwrap();
        let (mut sent, mut lost_since, mut resubscribed) = (0, None::<std::time::Instant>, false);
        while !stop.load(Ordering::Relaxed) {
            if waiter.wait(Duration::from_millis(20)).is_none() {
                break;
            }
            experts.update_connections().unwrap();
            if lost_since.is_some_and(|t| t.elapsed() >= Duration::from_millis(300)) {
                (lost_since, resubscribed) = (None, true);
                states = Some(subscribe());
            }
            while let Some(Ok(Some(state))) = states.as_mut().map(|s| s.oldest()) {
                let k = state.header.sequence;
                if k == lost_at && !resubscribed {
                    lost_since = Some(std::time::Instant::now());
                    break;
                }
                let u = law(state.x());
                experts
                    .publish(k, |e| {
                        e.flags = expert_flags::THETA_PUBLISHED;
                        e.set_u(&[u])
                    })
                    .unwrap();
                sent += 1;
            }
            if lost_since.is_some() {
                states = None;
            }
        }
        sent
    })
}

/// Runs `plant_sim` with `args` in `dir` to the end.
pub fn plant_sim(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_plant_sim")).args(args).current_dir(dir).output().unwrap()
}

/// Starts `plant_sim` with `args` in `dir`.
pub fn spawn_plant_sim(args: &[&str], dir: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_plant_sim"))
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

pub use testkit::{stderr_text as stderr, CsvLog as Log};

/// The plant's JSON report, read as its `RunReport` first: a missing or renamed field fails by name.
pub fn read_report(path: &Path) -> serde_json::Value {
    testkit::read_report_as::<plant_sim::run::RunReport>(path)
}

/// Writes a config file and returns its path.
pub fn write_config(dir: &Path, text: &str) -> PathBuf {
    testkit::write_file(dir, "config.toml", text)
}

/// Environment of a fake controller *process* (see [`ControllerProcess`]).
pub const PROCESS_NS_VAR: &str = "MIMIC_TEST_CONTROLLER_NS";
/// Which law the process answers with: "1" or "2" (see [`process_law`]).
pub const PROCESS_LAW_VAR: &str = "MIMIC_TEST_CONTROLLER_LAW";
/// The process stops answering at this sample (and prints `stalled at K`), if set.
pub const PROCESS_STALL_VAR: &str = "MIMIC_TEST_CONTROLLER_STALL_AT";

/// The two laws of the fake controller process: the log shows which process answered a sample.
pub fn process_law(which: u32) -> Law {
    fn first(x: &[f64]) -> f64 {
        30.0 - 100.0 * x[0] - 5.0 * x[1]
    }
    fn second(x: &[f64]) -> f64 {
        5.0 - 40.0 * x[0] - 2.0 * x[1]
    }
    if which == 2 {
        second
    } else {
        first
    }
}

/// The body of the fake controller process: the test binary re-executed on its ignored helper
/// test (`--ignored --exact <name>`), with the namespace, the law and the optional stall sample in
/// its environment. Answers each state with its law, prints `ready` once its ports exist and
/// `stalled at K` when it reaches the stall sample (from then on it answers nothing, as a hung
/// controller would, until it is killed). Ends cleanly on SIGTERM.
pub fn controller_process_main() {
    let Ok(ns) = std::env::var(PROCESS_NS_VAR) else {
        eprintln!("{PROCESS_NS_VAR} is not set: this helper only runs as a process started by a test");
        return;
    };
    let ns = Namespace::new(&ns).unwrap();
    let law = process_law(std::env::var(PROCESS_LAW_VAR).ok().and_then(|v| v.parse().ok()).unwrap_or(1));
    let stall_at: Option<u64> = std::env::var(PROCESS_STALL_VAR).ok().and_then(|v| v.parse().ok());
    let (node, _) = create_node(&ns, "controller").unwrap();
    let mut states =
        Subscriber::<StateMsg>::create(&node, &ns, 16, HELI, SequenceTracker::allowing_restarts("state")).unwrap();
    let mut waiter = Waiter::create(&node, &ns, Topic::State).unwrap();
    let actions = Publisher::<ActionMsg>::create(&node, &ns).unwrap();
    println!("ready");
    let mut stalled = false;
    while waiter.wait(Duration::from_millis(20)).is_some() {
        while let Ok(Some(state)) = states.oldest() {
            let k = state.header.sequence;
            if stall_at.is_some_and(|s| k >= s) {
                if !stalled {
                    stalled = true;
                    println!("stalled at {k}");
                }
                continue;
            }
            let u = law(state.x());
            let publish_ns = state.header.publish_ns;
            actions
                .publish(k, |a| {
                    a.state_publish_ns = publish_ns;
                    a.set_u(&[u])
                })
                .unwrap();
        }
    }
}

/// A fake controller in its own process, so a test can SIGKILL it as a rig engineer's crash would
/// (a thread cannot be killed that way). Its stdout lines arrive on a channel.
pub struct ControllerProcess {
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl ControllerProcess {
    /// Starts the current test binary on `helper_test` (an ignored test calling
    /// [`controller_process_main`]) and waits for its `ready` line.
    pub fn start(helper_test: &str, ns: &Namespace, law: u32, stall_at: Option<u64>) -> ControllerProcess {
        let mut cmd = Command::new(std::env::current_exe().unwrap());
        cmd.args(["--ignored", "--exact", helper_test, "--nocapture", "--test-threads=1"])
            .env(PROCESS_NS_VAR, ns.as_str())
            .env(PROCESS_LAW_VAR, law.to_string())
            .env_remove(PROCESS_STALL_VAR)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        if let Some(s) = stall_at {
            cmd.env(PROCESS_STALL_VAR, s.to_string());
        }
        let mut child = cmd.spawn().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut p = ControllerProcess { child, lines };
        p.wait_for_line("ready");
        p
    }

    /// Waits (up to 60 s) for a stdout line containing `prefix` and returns the line from there
    /// (libtest may print its `test NAME ... ` before the helper's first line).
    pub fn wait_for_line(&mut self, prefix: &str) -> String {
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    if let Some(at) = line.find(prefix) {
                        return line[at..].to_string();
                    }
                }
                Err(e) => panic!("the controller process printed no {prefix:?} line: {e}"),
            }
        }
    }

    /// SIGKILL: no clean-up, its iceoryx2 resources stay behind (a dead node).
    pub fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }

    /// SIGTERM and wait: it ends cleanly.
    pub fn terminate(mut self) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        self.child.wait().unwrap();
    }
}

impl Drop for ControllerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Waits for `child` to exit (up to `limit`), killing it and failing otherwise.
pub fn wait_with_limit(mut child: Child, limit: Duration) -> Output {
    let deadline = std::time::Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!("plant_sim did not end within {limit:?}; stderr: {}", String::from_utf8_lossy(&out.stderr));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    child.wait_with_output().unwrap()
}
