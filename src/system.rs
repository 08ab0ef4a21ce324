//! `mimic run`: one live system — trainer, controller and plant_sim over shared memory — started,
//! supervised and stopped, with a summary at the end.
//!
//! Start order does not matter to the processes (every service is opened-or-created), but the
//! launcher starts the trainer and the controller first and the plant last, because the plant
//! is the clock: its run ends the system. A controller or trainer that dies is restarted with a
//! doubling backoff (the plant holds or applies its safe action meanwhile); the plant is not
//! restarted. Ctrl-C (SIGINT) or SIGTERM stops everything cleanly and still prints the summary.

use crate::binaries::Binaries;
use crate::supervisor::{ChildSpec, RestartPolicy, Supervisor, SupervisorEvent};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Options of `mimic run`.
#[derive(Debug, Clone)]
pub struct SystemOptions {
    /// Configuration file (the embedded default otherwise).
    pub config: Option<PathBuf>,
    /// Namespace; a unique one when `None`.
    pub namespace: Option<String>,
    /// Where reports and logs go.
    pub out: PathBuf,
    /// `lockstep` or `realtime` (config `run.mode` otherwise).
    pub mode: Option<String>,
    /// Simulated seconds (config `run.duration` otherwise).
    pub duration: Option<f64>,
    /// Realtime tick rate (config `run.rate_hz` otherwise).
    pub rate: Option<f64>,
    /// The expert leaves at this time (config `run.t_cut` otherwise).
    pub t_cut: Option<f64>,
    /// `inverse`, `regression` or `online` (config `learner.method` otherwise).
    pub method: Option<String>,
    /// Run without the trainer (the controller keeps its θ; needs `theta`).
    pub no_trainer: bool,
    /// Initial θ for controller and trainer.
    pub theta: Option<PathBuf>,
    /// Extra arguments passed to the controller.
    pub controller_args: Vec<String>,
    /// Extra arguments passed to plant_sim.
    pub plant_args: Vec<String>,
    /// Extra arguments passed to the trainer.
    pub trainer_args: Vec<String>,
    /// The real-time rig layout ([`rt_layout_args`]).
    pub rt_layout: bool,
    /// Print child events as they happen.
    pub verbose: bool,
}

/// A namespace no other system on the machine uses: `mimic-<pid>-<nanoseconds>`.
pub fn fresh_namespace() -> String {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    format!("mimic-{}-{nanos}", std::process::id())
}

/// `mimic run --rt`: the layout that meets every timing target with the trainer in the loop on a
/// two-CPU machine over ten minutes (BENCHMARKS.md, soak run 6): the plant alone on CPU 0, the
/// controller on CPU 1, both SCHED_FIFO 80 with locked memory, the controller time-triggered
/// (it sleeps to just before each state, rehearses its solve and polls, so neither the plant
/// wakes it nor the trainer's refits leave its tick cold), and the trainer on CPU 1 below them.
/// `--controller-args --event` gives the event wake-up instead, which is a preemption there
/// since the trainer keeps CPU 1 from idling (layout H: met in 10-second runs, 73 µs p99 over
/// ten minutes). Each process reports every step granted or refused (priorities need root
/// or CAP_SYS_NICE and CAP_IPC_LOCK). The arguments go before `--controller-args` & co., which
/// can add to them.
pub fn rt_layout_args(process: &str) -> &'static [&'static str] {
    match process {
        "plant_sim" => &["--cpu", "0", "--rt-priority", "80", "--lock-memory"],
        "controller" => &["--cpu", "1", "--rt-priority", "80", "--lock-memory", "--time-triggered"],
        "trainer" => &["--cpu", "1"],
        _ => &[],
    }
}

/// The controller's late actions by cause, from its report (`deadline_misses`, `missed_states`).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct ControllerMisses {
    /// Late, and its thread ran (used CPU) longer than its 50 µs budget: its own fault.
    pub controller: u64,
    /// Woken late, or preempted inside the tick.
    pub scheduler: u64,
    /// Of `scheduler`: preempted inside the tick (by another thread, or its vCPU by the
    /// hypervisor: its thread used no more than the budget of CPU).
    pub preempted: u64,
    /// The state itself came after its deadline, or too shortly before it for the
    /// controller's normal own time (`plant_left_too_little`).
    pub plant: u64,
    /// Of `plant`: the state left less time than the controller's normal own time.
    pub plant_left_too_little: u64,
    /// States never answered (a newer one had replaced them).
    pub unanswered_states: u64,
}

/// The numbers a user wants after a run.
#[derive(Debug, Clone, Serialize)]
pub struct SystemSummary {
    /// Namespace used.
    pub namespace: String,
    /// Where the reports and logs are.
    pub out: String,
    /// Samples the plant ran.
    pub samples: u64,
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// ‖u_learner − u_expert‖ at these times (s → V), from the trainer's log.
    pub input_error_at: Vec<(f64, f64)>,
    /// Final input error (V).
    pub input_error_last: Option<f64>,
    /// RMS of y − r over the run (rad).
    pub tracking_rms: Option<f64>,
    /// Controller compute time per tick, p50 / p99 / p99.9 / max (ns).
    pub compute_ns: [u64; 4],
    /// State publish → action publish, p50 / p99 / p99.9 / max (ns).
    pub latency_ns: [u64; 4],
    /// θ version in use at the end and swaps made.
    pub theta_version: u64,
    /// θ swaps made by the controller.
    pub theta_swaps: u64,
    /// Plant deadline misses (realtime).
    pub plant_misses: u64,
    /// The controller's late actions by cause (realtime): controller, scheduler (of which
    /// preempted), plant; and the states it never answered.
    pub controller_misses: ControllerMisses,
    /// How the controller waited: `event`, `time-triggered` or `busy-poll`.
    pub wake_mode: String,
    /// Whether it rehearsed each tick's solve before the state (time-triggered, or
    /// `--event --rehearse`).
    pub rehearse: bool,
    /// Restarts of the controller and the trainer.
    pub restarts: Vec<(String, u32)>,
    /// Child exits that were failures.
    pub failures: Vec<String>,
    /// Stopped by SIGINT/SIGTERM before the plant finished.
    pub interrupted: bool,
}

pub(crate) fn read_json(path: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// Columns of a CSV file by header name (numbers; empty cells are NaN); `None` when the file
/// or a column is missing.
pub(crate) fn read_columns(path: &Path, names: &[&str]) -> Option<Vec<Vec<f64>>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let idx: Vec<usize> = names.iter().map(|n| header.iter().position(|h| h == n)).collect::<Option<_>>()?;
    let mut cols = vec![Vec::new(); names.len()];
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        for (c, &i) in idx.iter().enumerate() {
            cols[c].push(cells.get(i).and_then(|s| s.parse().ok()).unwrap_or(f64::NAN));
        }
    }
    Some(cols)
}

fn quad(v: &serde_json::Value) -> [u64; 4] {
    let g = |k: &str| v.get(k).and_then(serde_json::Value::as_u64).unwrap_or(0);
    [g("p50_ns"), g("p99_ns"), g("p999_ns"), g("max_ns")]
}

/// Starts the system, waits for the plant to finish (or a stop signal), stops the rest and
/// summarizes.
///
/// # Errors
/// A child that cannot be started, or a plant that failed, with what it printed (see the log
/// files in `out`).
pub fn run_system(bins: &Binaries, opts: &SystemOptions) -> Result<SystemSummary, String> {
    run_system_observed(bins, opts, &mut || {})
}

/// [`run_system`], calling `observe` about every 20 ms while the plant runs (e.g. to show
/// progress).
///
/// # Errors
/// As [`run_system`].
pub fn run_system_observed(
    bins: &Binaries,
    opts: &SystemOptions,
    observe: &mut dyn FnMut(),
) -> Result<SystemSummary, String> {
    // Refused here, before any child starts, by the check the plant applies to it.
    if let Some(rate) = opts.rate {
        shared::config::check_rate_hz(rate).map_err(|message| format!("--rate: {message}"))?;
    }
    if opts.rt_layout {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cpus < 2 {
            return Err(format!(
                "--rt puts the plant and the controller on CPUs 0 and 1, but this process may use {cpus} CPU"
            ));
        }
    }
    std::fs::create_dir_all(&opts.out).map_err(|e| format!("{}: {e}", opts.out.display()))?;
    let namespace = opts.namespace.clone().unwrap_or_else(fresh_namespace);
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .map_err(|e| format!("cannot handle signal {signal}: {e}"))?;
    }
    let out = |name: &str| opts.out.join(name).display().to_string();
    let mut common = vec!["run".to_string(), "--namespace".to_string(), namespace.clone()];
    if let Some(c) = &opts.config {
        common.extend(["--config".to_string(), c.display().to_string()]);
    }
    let restart = RestartPolicy::OnFailure {
        max_restarts: 5,
        initial_backoff: Duration::from_millis(100),
        max_backoff: Duration::from_secs(2),
    };
    let layout = |process: &str| {
        let args = if opts.rt_layout { rt_layout_args(process) } else { &[] };
        args.iter().map(|a| a.to_string()).collect::<Vec<String>>()
    };
    let mut trainer_args = common.clone();
    trainer_args.extend(layout("trainer"));
    trainer_args.extend(["--report".into(), out("trainer_report.json"), "--log".into(), out("trainer_log.csv")]);
    if let Some(m) = &opts.method {
        trainer_args.extend(["--method".into(), m.clone()]);
    }
    if let Some(m) = &opts.mode {
        trainer_args.extend(["--mode".into(), m.clone()]);
    }
    if let Some(t) = opts.t_cut {
        trainer_args.extend(["--t-cut".into(), t.to_string()]);
    }
    let trainer_ready = opts.out.join(".trainer_ready");
    let _ = std::fs::remove_file(&trainer_ready);
    trainer_args.extend(["--ready-file".into(), trainer_ready.display().to_string()]);
    let mut controller_args = common.clone();
    controller_args.extend(["--report".into(), out("controller_report.json")]);
    controller_args.extend(layout("controller"));
    controller_args.extend(opts.controller_args.iter().cloned());
    let ready_file = opts.out.join(".controller_ready");
    let _ = std::fs::remove_file(&ready_file);
    controller_args.extend(["--ready-file".into(), ready_file.display().to_string()]);
    if let Some(theta) = &opts.theta {
        controller_args.extend(["--theta".into(), theta.display().to_string()]);
        trainer_args.extend(["--theta".into(), theta.display().to_string()]);
    }
    let mut plant_args = common.clone();
    plant_args.extend(["--report".into(), out("plant_report.json"), "--log".into(), out("plant_log.csv")]);
    if let Some(m) = &opts.mode {
        plant_args.extend(["--mode".into(), m.clone()]);
    }
    if let Some(d) = opts.duration {
        plant_args.extend(["--duration".into(), d.to_string()]);
    }
    if let Some(r) = opts.rate {
        plant_args.extend(["--rate".into(), r.to_string()]);
    }
    if let Some(t) = opts.t_cut {
        plant_args.extend(["--t-cut".into(), t.to_string()]);
    }
    if !opts.no_trainer {
        plant_args.push("--wait-trainer".into());
    }
    plant_args.extend(layout("plant_sim"));
    plant_args.extend(opts.plant_args.iter().cloned());
    trainer_args.extend(opts.trainer_args.iter().cloned());

    let mut sup = Supervisor::new();
    let mut failures = Vec::new();
    let started = Instant::now();
    let report = |e: &SupervisorEvent, failures: &mut Vec<String>| {
        if let SupervisorEvent::Exited { name, status, success: false } = e {
            failures.push(format!("{name}: {status}"));
        }
        if opts.verbose {
            eprintln!("mimic: {e}");
        } else {
            log::info!("{e}");
        }
    };
    let spec = |name: &str, program: &Path, args: Vec<String>, restart: RestartPolicy| ChildSpec {
        name: name.to_string(),
        program: program.to_path_buf(),
        args,
        log_file: Some(opts.out.join(format!("{name}.log"))),
        restart,
    };
    // Each process waits for the one before it: the trainer's ports exist before the
    // controller's first tick (connecting later, they would connect inside a tick), and the
    // plant, the clock, starts only when the controller's loop runs (it first takes the
    // current θ), so a realtime run does not begin with misses of a controller starting up.
    let wait_ready = |sup: &mut Supervisor, name: &str, file: &Path, failures: &mut Vec<String>| {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !file.exists() {
            for e in sup.poll() {
                report(&e, failures);
            }
            if stop.load(Ordering::Relaxed) || sup.gave_up(name) || Instant::now() > deadline {
                sup.shutdown(Duration::from_secs(5));
                return Err(format!(
                    "the {name} did not become ready (see {})",
                    opts.out.join(format!("{name}.log")).display()
                ));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = std::fs::remove_file(file);
        Ok(())
    };
    if !opts.no_trainer {
        let e = sup.spawn(spec("trainer", &bins.trainer, trainer_args, restart))?;
        report(&e, &mut failures);
        wait_ready(&mut sup, "trainer", &trainer_ready, &mut failures)?;
    }
    let e = sup.spawn(spec("controller", &bins.controller, controller_args, restart))?;
    report(&e, &mut failures);
    wait_ready(&mut sup, "controller", &ready_file, &mut failures)?;
    let e = sup.spawn(spec("plant_sim", &bins.plant_sim, plant_args, RestartPolicy::Never))?;
    report(&e, &mut failures);

    while !stop.load(Ordering::Relaxed) && sup.finished("plant_sim").is_none() {
        for e in sup.poll() {
            report(&e, &mut failures);
        }
        observe();
        std::thread::sleep(Duration::from_millis(20));
    }
    for e in sup.shutdown(Duration::from_secs(5)) {
        report(&e, &mut failures);
    }
    // A restarted controller or trainer writes its ready file again; nothing reads it then.
    let _ = std::fs::remove_file(&ready_file);
    let _ = std::fs::remove_file(&trainer_ready);
    let wall_s = started.elapsed().as_secs_f64();
    let plant_status = sup.finished("plant_sim");
    if !stop.load(Ordering::Relaxed) && !plant_status.is_some_and(|s| s.success()) {
        let log = std::fs::read_to_string(opts.out.join("plant_sim.log")).unwrap_or_default();
        let tail: Vec<&str> = log.lines().rev().take(5).collect();
        return Err(format!(
            "plant_sim failed ({}); its last lines:\n{}",
            plant_status.map_or("no status".to_string(), |s| s.to_string()),
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        ));
    }

    let controller = read_json(&opts.out.join("controller_report.json")).unwrap_or_default();
    let plant = read_json(&opts.out.join("plant_report.json")).unwrap_or_default();
    let mut input_error_at = Vec::new();
    let mut input_error_last = None;
    if let Some(cols) = read_columns(&opts.out.join("trainer_log.csv"), &["t", "input_error"]) {
        for target in [1.0, 10.0, 50.0, 100.0, 200.0] {
            if let Some(i) = cols[0].iter().position(|&t| t >= target - 1e-9) {
                input_error_at.push((target, cols[1][i]));
            }
        }
        input_error_last = cols[1].iter().rev().copied().find(|v| v.is_finite());
    }
    let tracking_rms = read_columns(&opts.out.join("plant_log.csv"), &["y0", "r0"]).and_then(|c| {
        let e: Vec<f64> = c[0].iter().zip(&c[1]).map(|(y, r)| y - r).filter(|v| v.is_finite()).collect();
        (!e.is_empty()).then(|| (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt())
    });
    let get = |v: &serde_json::Value, k: &str| v.get(k).and_then(serde_json::Value::as_u64).unwrap_or(0);
    Ok(SystemSummary {
        namespace,
        out: opts.out.display().to_string(),
        samples: get(&plant, "ticks"),
        wall_s,
        input_error_at,
        input_error_last,
        tracking_rms,
        compute_ns: quad(&controller["compute_ns"]),
        latency_ns: quad(&controller["latency_ns"]),
        theta_version: get(&controller, "theta_version"),
        theta_swaps: get(&controller, "theta_swaps"),
        plant_misses: get(&plant, "misses"),
        controller_misses: ControllerMisses {
            controller: get(&controller["deadline_misses"], "controller_late"),
            scheduler: get(&controller["deadline_misses"], "scheduler_late"),
            preempted: get(&controller["deadline_misses"], "preempted"),
            plant: get(&controller["deadline_misses"], "plant_late"),
            plant_left_too_little: get(&controller["deadline_misses"], "plant_left_too_little"),
            unanswered_states: get(&controller, "missed_states"),
        },
        wake_mode: controller.get("wake_mode").and_then(|v| v.as_str()).unwrap_or("unknown").to_string(),
        rehearse: controller.get("rehearse").and_then(|v| v.as_bool()).unwrap_or(false),
        restarts: ["controller", "trainer"].iter().map(|n| (n.to_string(), sup.restarts(n))).collect(),
        failures,
        interrupted: stop.load(Ordering::Relaxed),
    })
}
