//! Starting, watching, restarting and stopping the child processes of a running system.
//!
//! The launcher polls its children (no threads, no signals other than the stop flag): a child
//! that dies while the system runs — killed, or exited with a failure — is restarted after a
//! backoff that doubles up to a cap, and every start, exit and restart is reported as a
//! [`SupervisorEvent`]. A child that exits successfully is done (plant_sim ends the run that way
//! after `--duration`). [`Supervisor::shutdown`] sends SIGTERM, waits a grace period, then sends
//! SIGKILL to whatever is left.
//!
//! A child that ran for at least [`STABLE_RUN`] before it died starts a fresh streak: its backoff
//! is back to the initial wait and its restart allowance is renewed, so a system that runs for
//! hours is not given up after a few faults spread over that time. `restarts` still counts all.
//!
//! A child that exits with [`USAGE_EXIT_CODE`] refused its configuration or arguments: starting
//! it again would only repeat the refusal, so it is not restarted (the event says why).
//!
//! Each start of a child is an *instance*, numbered from 0. The files a child is given as
//! [`ChildArg::InstanceFile`] (its report, its log) and its output file are numbered per
//! instance ([`instance_path`]): instance 0 writes `trainer_report.json` and `trainer.log`,
//! instance 1 (the first restart) `trainer_report.1.json` and `trainer.1.log`, and so on, so a
//! restart never overwrites what the instance before it wrote.
//!
//! Children get `PR_SET_PDEATHSIG = SIGTERM`, so they stop even when the launcher itself is
//! killed with SIGKILL and cannot clean up.

use std::fs::File;
use std::io;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A child that ran this long before it died counts as having been stable: the failure starts
/// a new streak (initial backoff, full restart allowance).
pub const STABLE_RUN: Duration = Duration::from_secs(30);

/// The exit code of a process that refused its configuration or its arguments (clap's, for a
/// usage error): the supervisor does not restart it.
pub const USAGE_EXIT_CODE: i32 = 2;

/// `path` for instance `instance` of a child: unchanged for instance 0, `stem.N.ext` for N ≥ 1
/// (`out/trainer_report.json` → `out/trainer_report.2.json`; `out/run` → `out/run.2`).
pub fn instance_path(path: &Path, instance: u32) -> PathBuf {
    if instance == 0 {
        return path.to_path_buf();
    }
    support::fsutil::tagged_path(path, &instance.to_string())
}

/// One argument of a child.
#[derive(Debug, Clone, PartialEq)]
pub enum ChildArg {
    /// Passed as it is.
    Text(String),
    /// A file the instance writes: passed as [`instance_path`] of it for each instance.
    InstanceFile(PathBuf),
}

impl ChildArg {
    fn for_instance(&self, instance: u32) -> std::ffi::OsString {
        match self {
            ChildArg::Text(t) => t.into(),
            ChildArg::InstanceFile(p) => instance_path(p, instance).into_os_string(),
        }
    }
}

impl From<String> for ChildArg {
    fn from(s: String) -> ChildArg {
        ChildArg::Text(s)
    }
}

impl From<&str> for ChildArg {
    fn from(s: &str) -> ChildArg {
        ChildArg::Text(s.to_string())
    }
}

/// When a child that stopped is started again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RestartPolicy {
    /// Never: its exit is reported and it stays down.
    Never,
    /// After an abnormal exit (a signal or a non-zero code), up to `max_restarts` times in a row
    /// (see [`STABLE_RUN`]), waiting `initial_backoff`, doubled after each restart up to
    /// `max_backoff`.
    OnFailure {
        /// Restarts allowed before giving up.
        max_restarts: u32,
        /// First wait.
        initial_backoff: Duration,
        /// Longest wait.
        max_backoff: Duration,
    },
}

/// What to start.
#[derive(Debug, Clone)]
pub struct ChildSpec {
    /// A short name for messages (`controller`).
    pub name: String,
    /// The executable.
    pub program: PathBuf,
    /// Its arguments.
    pub args: Vec<ChildArg>,
    /// Where its stdout and stderr go (appended; numbered per instance like
    /// [`ChildArg::InstanceFile`]); `None` inherits the launcher's.
    pub log_file: Option<PathBuf>,
    /// The restart policy.
    pub restart: RestartPolicy,
}

/// Something that happened to a child.
#[derive(Debug, Clone, PartialEq)]
pub enum SupervisorEvent {
    /// Started with this pid (`attempt` 0 is the first start).
    Started {
        /// The child's name.
        name: String,
        /// Its pid.
        pid: u32,
        /// 0 for the first start, n for the n-th restart.
        attempt: u32,
    },
    /// Exited; `status` as the OS reported it (`signal 9`, `exit 0`).
    Exited {
        /// The child's name.
        name: String,
        /// How it ended.
        status: String,
        /// Whether it ended with success.
        success: bool,
    },
    /// Will be restarted after this wait.
    RestartScheduled {
        /// The child's name.
        name: String,
        /// The wait.
        after: Duration,
    },
    /// Could not be started, used up its restarts, or refused its configuration or arguments.
    GaveUp {
        /// The child's name.
        name: String,
        /// Why.
        reason: String,
    },
}

impl std::fmt::Display for SupervisorEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SupervisorEvent::Started { name, pid, attempt: 0 } => write!(f, "{name}: started (pid {pid})"),
            SupervisorEvent::Started { name, pid, attempt } => {
                write!(f, "{name}: restarted (pid {pid}, restart {attempt})")
            }
            SupervisorEvent::Exited { name, status, .. } => write!(f, "{name}: exited ({status})"),
            SupervisorEvent::RestartScheduled { name, after } => {
                write!(f, "{name}: restarting in {} ms", after.as_millis())
            }
            SupervisorEvent::GaveUp { name, reason } => write!(f, "{name}: given up: {reason}"),
        }
    }
}

struct Supervised {
    spec: ChildSpec,
    child: Option<Child>,
    /// When the running child was started.
    started_at: Instant,
    restarts: u32,
    /// Restarts since the last stable run (what `max_restarts` limits).
    streak: u32,
    backoff: Duration,
    restart_at: Option<Instant>,
    finished: Option<ExitStatus>,
    gave_up: bool,
}

/// The set of children of one running system.
pub struct Supervisor {
    children: Vec<Supervised>,
    stopping: bool,
    stable_run: Duration,
}

fn describe(status: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit {code}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => "unknown status".to_string(),
    }
}

fn start(spec: &ChildSpec, instance: u32) -> io::Result<Child> {
    let mut cmd = Command::new(&spec.program);
    cmd.args(spec.args.iter().map(|a| a.for_instance(instance))).stdin(Stdio::null());
    if let Some(path) = &spec.log_file {
        let out = File::options().create(true).append(true).open(instance_path(path, instance))?;
        let err = out.try_clone()?;
        cmd.stdout(out).stderr(err);
    }
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.spawn()
}

impl Default for Supervisor {
    fn default() -> Self {
        Supervisor::new()
    }
}

impl Supervisor {
    /// No children yet.
    pub fn new() -> Supervisor {
        Supervisor { children: Vec::new(), stopping: false, stable_run: STABLE_RUN }
    }

    /// The same with another stable-run period than [`STABLE_RUN`] (tests).
    pub fn with_stable_run(mut self, stable_run: Duration) -> Supervisor {
        self.stable_run = stable_run;
        self
    }

    /// Starts a child.
    ///
    /// # Errors
    /// When it cannot be started (no such program, log file not writable), with the name.
    pub fn spawn(&mut self, spec: ChildSpec) -> Result<SupervisorEvent, String> {
        let child =
            start(&spec, 0).map_err(|e| format!("{}: cannot start {}: {e}", spec.name, spec.program.display()))?;
        let event = SupervisorEvent::Started { name: spec.name.clone(), pid: child.id(), attempt: 0 };
        let backoff = match spec.restart {
            RestartPolicy::OnFailure { initial_backoff, .. } => initial_backoff,
            RestartPolicy::Never => Duration::ZERO,
        };
        self.children.push(Supervised {
            spec,
            child: Some(child),
            started_at: Instant::now(),
            restarts: 0,
            streak: 0,
            backoff,
            restart_at: None,
            finished: None,
            gave_up: false,
        });
        Ok(event)
    }

    /// Reaps children that exited and starts those whose restart is due. Never blocks.
    pub fn poll(&mut self) -> Vec<SupervisorEvent> {
        let mut events = Vec::new();
        let now = Instant::now();
        let (stopping, stable_run) = (self.stopping, self.stable_run);
        for s in &mut self.children {
            if let Some(child) = &mut s.child {
                match child.try_wait() {
                    Ok(Some(status)) => {
                        s.child = None;
                        events.push(SupervisorEvent::Exited {
                            name: s.spec.name.clone(),
                            status: describe(&status),
                            success: status.success(),
                        });
                        match s.spec.restart {
                            RestartPolicy::OnFailure { .. } if status.code() == Some(USAGE_EXIT_CODE) && !stopping => {
                                s.gave_up = true;
                                s.finished = Some(status);
                                events.push(SupervisorEvent::GaveUp {
                                    name: s.spec.name.clone(),
                                    reason: format!(
                                        "exit {USAGE_EXIT_CODE}: it refused its configuration or arguments; not restarted"
                                    ),
                                });
                            }
                            RestartPolicy::OnFailure { max_restarts, initial_backoff, max_backoff }
                                if !status.success() && !stopping =>
                            {
                                if now.duration_since(s.started_at) >= stable_run {
                                    s.streak = 0;
                                    s.backoff = initial_backoff;
                                }
                                if s.streak >= max_restarts {
                                    s.gave_up = true;
                                    s.finished = Some(status);
                                    events.push(SupervisorEvent::GaveUp {
                                        name: s.spec.name.clone(),
                                        reason: format!("{} restarts in a row used", s.streak),
                                    });
                                } else {
                                    s.restart_at = Some(now + s.backoff);
                                    events.push(SupervisorEvent::RestartScheduled {
                                        name: s.spec.name.clone(),
                                        after: s.backoff,
                                    });
                                    s.backoff = (s.backoff * 2).min(max_backoff);
                                }
                            }
                            _ => s.finished = Some(status),
                        }
                    }
                    Ok(None) => {}
                    Err(e) => log::warn!("{}: cannot query its state: {e}", s.spec.name),
                }
            }
            if let Some(at) = s.restart_at {
                if stopping {
                    s.restart_at = None;
                    s.gave_up = true;
                } else if now >= at {
                    s.restart_at = None;
                    match start(&s.spec, s.restarts + 1) {
                        Ok(child) => {
                            s.restarts += 1;
                            s.streak += 1;
                            s.started_at = Instant::now();
                            events.push(SupervisorEvent::Started {
                                name: s.spec.name.clone(),
                                pid: child.id(),
                                attempt: s.restarts,
                            });
                            s.child = Some(child);
                        }
                        Err(e) => {
                            s.gave_up = true;
                            events.push(SupervisorEvent::GaveUp {
                                name: s.spec.name.clone(),
                                reason: format!("cannot restart: {e}"),
                            });
                        }
                    }
                }
            }
        }
        events
    }

    /// The exit status of a child that finished for good (success, no restart policy, or gave
    /// up), by name.
    pub fn finished(&self, name: &str) -> Option<ExitStatus> {
        self.children.iter().find(|s| s.spec.name == name).and_then(|s| s.finished)
    }

    /// The pid of a running child, by name.
    pub fn pid(&self, name: &str) -> Option<u32> {
        self.children.iter().find(|s| s.spec.name == name).and_then(|s| s.child.as_ref().map(Child::id))
    }

    /// The output file of a child's newest instance (its log, numbered per instance), by name.
    pub fn log_file(&self, name: &str) -> Option<PathBuf> {
        let s = self.children.iter().find(|s| s.spec.name == name)?;
        s.spec.log_file.as_ref().map(|p| instance_path(p, s.restarts))
    }

    /// How often a child was restarted.
    pub fn restarts(&self, name: &str) -> u32 {
        self.children.iter().find(|s| s.spec.name == name).map_or(0, |s| s.restarts)
    }

    /// Whether a child has given up (failed to start or used its restarts).
    pub fn gave_up(&self, name: &str) -> bool {
        self.children.iter().any(|s| s.spec.name == name && s.gave_up)
    }

    /// Whether any child is still running or waiting to be restarted.
    pub fn any_alive(&self) -> bool {
        self.children.iter().any(|s| s.child.is_some() || s.restart_at.is_some())
    }

    /// Stops everything: no more restarts, SIGTERM to every running child, up to `grace` for
    /// them to exit, then SIGKILL. Returns the exit events.
    pub fn shutdown(&mut self, grace: Duration) -> Vec<SupervisorEvent> {
        self.stopping = true;
        for s in &mut self.children {
            s.restart_at = None;
            if let Some(child) = &s.child {
                // SAFETY: kill on a pid we own (a child not yet reaped, so the pid is not reused).
                unsafe {
                    libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
                }
            }
        }
        let deadline = Instant::now() + grace;
        let mut events = Vec::new();
        loop {
            events.extend(self.poll());
            if !self.any_alive() {
                break;
            }
            if Instant::now() >= deadline {
                for s in &mut self.children {
                    if let Some(child) = &mut s.child {
                        log::warn!(
                            "{}: did not stop within {} ms of SIGTERM, killing it",
                            s.spec.name,
                            grace.as_millis()
                        );
                        let _ = child.kill();
                    }
                }
                std::thread::sleep(Duration::from_millis(20));
                events.extend(self.poll());
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        events
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(name: &str, script: &str, restart: RestartPolicy) -> ChildSpec {
        ChildSpec {
            name: name.to_string(),
            program: PathBuf::from("/bin/sh"),
            args: vec!["-c".into(), script.into()],
            log_file: None,
            restart,
        }
    }

    fn wait_until(sup: &mut Supervisor, mut done: impl FnMut(&Supervisor) -> bool) -> Vec<SupervisorEvent> {
        let mut events = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(10);
        while !done(sup) && Instant::now() < deadline {
            events.extend(sup.poll());
            std::thread::sleep(Duration::from_millis(5));
        }
        events
    }

    const QUICK: RestartPolicy = RestartPolicy::OnFailure {
        max_restarts: 2,
        initial_backoff: Duration::from_millis(10),
        max_backoff: Duration::from_millis(40),
    };

    #[test]
    fn a_successful_exit_is_final_and_not_restarted() {
        let mut sup = Supervisor::new();
        sup.spawn(sh("ok", "exit 0", QUICK)).unwrap();
        wait_until(&mut sup, |s| s.finished("ok").is_some());
        assert!(sup.finished("ok").unwrap().success());
        assert_eq!(sup.restarts("ok"), 0);
        assert!(!sup.any_alive());
    }

    #[test]
    fn a_crashing_child_is_restarted_with_backoff_then_given_up() {
        let mut sup = Supervisor::new();
        sup.spawn(sh("crash", "exit 3", QUICK)).unwrap();
        let events = wait_until(&mut sup, |s| s.gave_up("crash"));
        assert_eq!(sup.restarts("crash"), 2);
        let waits = restart_waits(&events);
        assert_eq!(waits, vec![Duration::from_millis(10), Duration::from_millis(20)]);
        assert!(events.iter().any(|e| matches!(e, SupervisorEvent::Exited { status, .. } if status == "exit 3")));
    }

    /// The backoffs the supervisor scheduled, in order.
    fn restart_waits(events: &[SupervisorEvent]) -> Vec<Duration> {
        events
            .iter()
            .filter_map(|e| match e {
                SupervisorEvent::RestartScheduled { after, .. } => Some(*after),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_child_that_ran_stably_before_dying_starts_a_fresh_streak() {
        // Each run lasts 150 ms, longer than the 50 ms stable period: every failure restarts
        // with the initial backoff, and the two-restart allowance never runs out.
        let mut sup = Supervisor::new().with_stable_run(Duration::from_millis(50));
        sup.spawn(sh("flaky", "sleep 0.15; exit 3", QUICK)).unwrap();
        let events = wait_until(&mut sup, |s| s.restarts("flaky") >= 4);
        assert!(!sup.gave_up("flaky"), "{events:?}");
        let waits = restart_waits(&events);
        assert!(waits.len() >= 4 && waits.iter().all(|w| *w == Duration::from_millis(10)), "{waits:?}");
        sup.shutdown(Duration::from_secs(2));
    }

    #[test]
    fn a_killed_child_is_restarted_and_reported_with_its_signal() {
        let mut sup = Supervisor::new();
        sup.spawn(sh("victim", "sleep 30", QUICK)).unwrap();
        let pid = sup.pid("victim").unwrap();
        unsafe {
            libc::kill(pid as libc::pid_t, libc::SIGKILL);
        }
        let events = wait_until(&mut sup, |s| s.restarts("victim") == 1);
        assert!(events.iter().any(|e| matches!(e, SupervisorEvent::Exited { status, .. } if status == "signal 9")));
        assert_ne!(sup.pid("victim"), Some(pid));
        sup.shutdown(Duration::from_secs(2));
        assert!(!sup.any_alive());
    }

    #[test]
    fn shutdown_terminates_then_kills_what_ignores_sigterm() {
        let mut sup = Supervisor::new();
        sup.spawn(sh("polite", "sleep 30", RestartPolicy::Never)).unwrap();
        sup.spawn(sh("stubborn", "trap '' TERM; while true; do sleep 0.05; done", RestartPolicy::Never)).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let started = Instant::now();
        let events = sup.shutdown(Duration::from_millis(300));
        assert!(!sup.any_alive());
        assert!(started.elapsed() < Duration::from_secs(5));
        let exits: Vec<&SupervisorEvent> =
            events.iter().filter(|e| matches!(e, SupervisorEvent::Exited { .. })).collect();
        assert_eq!(exits.len(), 2, "{events:?}");
        assert_eq!(sup.restarts("polite"), 0, "no restart while stopping");
    }

    #[test]
    fn a_child_that_refuses_its_configuration_is_not_restarted() {
        let mut sup = Supervisor::new();
        sup.spawn(sh("picky", "exit 2", QUICK)).unwrap();
        let events = wait_until(&mut sup, |s| s.gave_up("picky"));
        assert_eq!(sup.restarts("picky"), 0, "{events:?}");
        assert!(restart_waits(&events).is_empty(), "{events:?}");
        assert!(
            events.iter().any(
                |e| matches!(e, SupervisorEvent::GaveUp { reason, .. } if reason.contains("refused its configuration"))
            ),
            "{events:?}"
        );
        assert_eq!(sup.finished("picky").and_then(|s| s.code()), Some(USAGE_EXIT_CODE));
    }

    #[test]
    fn instance_files_are_numbered_from_the_first_restart_on() {
        assert_eq!(instance_path(Path::new("out/trainer_report.json"), 0), Path::new("out/trainer_report.json"));
        assert_eq!(instance_path(Path::new("out/trainer_report.json"), 1), Path::new("out/trainer_report.1.json"));
        assert_eq!(instance_path(Path::new("out/trainer.log"), 12), Path::new("out/trainer.12.log"));
        assert_eq!(instance_path(Path::new("out/ready"), 3), Path::new("out/ready.3"));
    }

    #[test]
    fn each_instance_of_a_restarted_child_writes_its_own_files() {
        let dir = tempfile::tempdir().unwrap();
        let report = dir.path().join("victim_report.json");
        let log = dir.path().join("victim.log");
        let spec = ChildSpec {
            name: "victim".to_string(),
            program: PathBuf::from("/bin/sh"),
            // $0 is the instance's report: each instance writes its own and says which it is.
            args: vec![
                "-c".into(),
                "echo \"$0\" > \"$0\"; echo out; exit 3".into(),
                ChildArg::InstanceFile(report.clone()),
            ],
            log_file: Some(log.clone()),
            restart: QUICK,
        };
        let mut sup = Supervisor::new();
        sup.spawn(spec).unwrap();
        wait_until(&mut sup, |s| s.gave_up("victim"));
        assert_eq!(sup.restarts("victim"), 2);
        for n in 0..=2 {
            let path = instance_path(&report, n);
            let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert_eq!(text.trim(), path.display().to_string());
            assert_eq!(std::fs::read_to_string(instance_path(&log, n)).unwrap(), "out\n");
        }
        assert_eq!(sup.log_file("victim"), Some(instance_path(&log, 2)));
    }

    #[test]
    fn a_missing_program_is_an_error_naming_it() {
        let mut sup = Supervisor::new();
        let spec = ChildSpec {
            name: "ghost".to_string(),
            program: PathBuf::from("/nonexistent/ghost"),
            args: vec![],
            log_file: None,
            restart: RestartPolicy::Never,
        };
        let err = sup.spawn(spec).unwrap_err();
        assert!(err.starts_with("ghost: cannot start /nonexistent/ghost"), "{err}");
    }
}
