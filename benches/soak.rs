//! The realtime soak of issue 7.6: plant_sim at 1 kHz driving the real `controller` for ten
//! minutes while θ is hot-swapped every second; the controller's own telemetry (one
//! `TelemetryMsg` per minute: percentiles of that minute, resident memory at its end) shows
//! whether memory grows or the latency percentiles rise from the first minute to the last.
//!
//! ```text
//! cargo build --release --workspace --bins
//! cargo bench --bench soak -- [SECONDS] [--window S] [--time-triggered | --spin | --rehearse] [--cpu N] [--plant-cpu N]
//!     [--rt-priority P] [--trainer CPU [--trainer-args "ARGS"]] [--controller-priority P] [--json FILE]
//!     [--logs DIR]
//! ```
//!
//! `SECONDS` is the wall time (default 600); `--window S` the telemetry window (default 60: a
//! row per minute); `--plant-cpu N` pins the plant, `--rt-priority P` gives plant and controller
//! SCHED_FIFO P and locked memory, `--controller-priority P` the controller another priority
//! than the plant; `--logs DIR` keeps the processes' logs and reports; `--time-triggered` /
//! `--spin` / `--rehearse` / `--cpu N` are passed to `controller run` (none of the three:
//! event wake-up).
//!
//! Without `--trainer` the θ pusher is this program (a second θ publisher, as a `trainer push`
//! is): versions 1, 2, 3, … once a second, alternating between two gains, each one validated
//! and factorized by the controller off the tick and swapped in at a tick. `--trainer CPU` runs
//! the real trainer instead, pinned to CPU, and θ comes from its refits (its resident memory is
//! printed per window); `--trainer-args` passes more arguments to `trainer run`.
//!
//! The binaries are taken from `MIMIC_BIN_DIR` or next to this program (`target/release`).
//! Figures are per minute: ticks, controller compute and state publish → action publish
//! (p50 / p99 / p99.9 / max), VmRSS; then first against last minute. What the scheduler
//! causes shows in the plant's lateness and the misses by cause, which are printed too.

use controller::run::RunReport as ControllerReport;
use ipc::{create_node, Namespace, Publisher, Subscriber};
use ipc::{messages::SequenceTracker, messages::TelemetryMsg, messages::ThetaMsg};
use learner::Theta;
use mimic::binaries::Binaries;
use plant_sim::run::RunReport as PlantReport;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use support::ThetaJson;
use trainer::run::report::TrainerReport;

/// Parsed command line.
struct Options {
    seconds: u64,
    rate_hz: f64,
    controller_args: Vec<String>,
    plant_args: Vec<String>,
    json: Option<PathBuf>,
    /// Keep the processes' logs and reports in this directory (a temporary one otherwise).
    logs: Option<PathBuf>,
    window_s: u64,
    /// Run the trainer too, pinned to this CPU: θ then comes from its refits.
    trainer_cpu: Option<usize>,
    /// More arguments for `trainer run` (`--trainer-args "--max-samples 5000"`).
    trainer_args: Vec<String>,
}

fn parse_args() -> Result<Options, String> {
    let mut opts = Options {
        seconds: 600,
        rate_hz: 1000.0,
        controller_args: Vec::new(),
        plant_args: Vec::new(),
        json: None,
        logs: None,
        window_s: 60,
        trainer_cpu: None,
        trainer_args: Vec::new(),
    };
    let mut controller_priority = None;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            // cargo bench passes --bench to every bench program.
            "--bench" => {}
            "--time-triggered" | "--spin" | "--rehearse" => opts.controller_args.push(arg),
            "--cpu" => {
                let cpu = args.next().ok_or("--cpu needs a CPU number")?;
                cpu.parse::<usize>().map_err(|_| format!("--cpu {cpu}: not a CPU number"))?;
                opts.controller_args.extend(["--cpu".to_string(), cpu]);
            }
            "--plant-cpu" => {
                let cpu = args.next().ok_or("--plant-cpu needs a CPU number")?;
                cpu.parse::<usize>().map_err(|_| format!("--plant-cpu {cpu}: not a CPU number"))?;
                opts.plant_args.extend(["--cpu".to_string(), cpu]);
            }
            "--rt-priority" => {
                let p = args.next().ok_or("--rt-priority needs a priority")?;
                p.parse::<u8>().ok().filter(|p| (1..=99).contains(p)).ok_or(format!("--rt-priority {p}: not 1-99"))?;
                for a in [&mut opts.controller_args, &mut opts.plant_args] {
                    a.extend(["--rt-priority".to_string(), p.clone(), "--lock-memory".to_string()]);
                }
            }
            "--controller-priority" => {
                let p = args.next().ok_or("--controller-priority needs a priority")?;
                let p = p
                    .parse::<u8>()
                    .ok()
                    .filter(|p| (1..=99).contains(p))
                    .ok_or(format!("--controller-priority {p}: not 1-99"))?;
                controller_priority = Some(p);
            }
            "--trainer" => {
                let cpu = args.next().ok_or("--trainer needs the CPU to pin it to")?;
                opts.trainer_cpu =
                    Some(cpu.parse::<usize>().map_err(|_| format!("--trainer {cpu}: not a CPU number"))?);
            }
            "--trainer-args" => {
                let more = args.next().ok_or("--trainer-args needs the arguments, in one string")?;
                opts.trainer_args.extend(more.split_whitespace().map(str::to_string));
            }
            "--rate" => {
                let rate = args.next().ok_or("--rate needs a number of Hz")?;
                opts.rate_hz = rate
                    .parse::<f64>()
                    .ok()
                    .filter(|r| r.is_finite() && *r > 0.0)
                    .ok_or(format!("--rate {rate}: not a positive number of Hz"))?;
            }
            "--window" => {
                let w = args.next().ok_or("--window needs a number of seconds")?;
                opts.window_s = w
                    .parse::<u64>()
                    .ok()
                    .filter(|&v| v >= 1)
                    .ok_or(format!("--window {w}: not a whole number of seconds"))?;
            }
            "--logs" => opts.logs = Some(PathBuf::from(args.next().ok_or("--logs needs a directory")?)),
            "--json" => opts.json = Some(PathBuf::from(args.next().ok_or("--json needs a file")?)),
            s => {
                opts.seconds =
                    s.parse::<u64>().map_err(|_| format!("{s}: expected a wall time in seconds, or a flag"))?;
            }
        }
    }
    if let Some(p) = controller_priority {
        // Replaces --rt-priority's value for the controller alone (above the plant's, on the
        // plant's CPU, the state's event preempts the plant instead of waiting for its sleep).
        match opts.controller_args.iter().position(|a| a == "--rt-priority") {
            Some(i) => opts.controller_args[i + 1] = p.to_string(),
            None => {
                opts.controller_args.extend(["--rt-priority".to_string(), p.to_string(), "--lock-memory".to_string()])
            }
        }
    }
    if opts.seconds < 2 * opts.window_s {
        return Err(format!(
            "{} s is less than two telemetry windows of {} s: there would be no first and last to compare",
            opts.seconds, opts.window_s
        ));
    }
    Ok(opts)
}

/// The pushed θ: u = −gain·(θ − θ_r) − damping·(θ̇ − θ̇_r) before saturation, on the features
/// [x; x − x_r; x_r] of the helicopter (θ_uu = 1). Both gains track the square wave with the
/// input saturating on each step.
fn theta(gain: f64, damping: f64) -> Theta {
    Theta::new(&[vec![0.0], vec![0.0], vec![gain], vec![damping], vec![0.0], vec![0.0]], &[vec![1.0]])
        .expect("a θ with θ_uu = 1 is in Θ")
}

/// One minute of the controller's telemetry.
#[derive(serde::Serialize)]
struct Minute {
    minute: u64,
    ticks: u64,
    compute_ns: [u64; 4],
    latency_ns: [u64; 4],
    rss_kib: u64,
    theta_version: u64,
    theta_swaps: u64,
    deadline_misses: u64,
    trainer_rss_kib: Option<u64>,
}

impl Minute {
    fn from_msg(minute: u64, m: &TelemetryMsg) -> Minute {
        Minute {
            minute,
            ticks: m.window_ticks,
            compute_ns: m.compute_ns,
            latency_ns: m.reaction_ns,
            rss_kib: m.rss_kib,
            theta_version: m.theta_version,
            theta_swaps: m.theta_swaps,
            deadline_misses: m.deadline_misses,
            trainer_rss_kib: None,
        }
    }

    fn print(&self) {
        let q = |v: [u64; 4]| format!("{:>6} {:>6} {:>7} {:>8}", v[0], v[1], v[2], v[3]);
        println!(
            "{:>6} {:>7} | {} | {} | {:>7} | {:>6} {:>6}{}",
            self.minute,
            self.ticks,
            q(self.compute_ns),
            q(self.latency_ns),
            self.rss_kib,
            self.theta_version,
            self.deadline_misses,
            self.trainer_rss_kib.map_or(String::new(), |k| format!(" | trainer RSS {k} KiB"))
        );
    }
}

/// CPU time the hypervisor gave to others while this VM wanted it (the `steal` column of
/// /proc/stat, all CPUs), seconds, and the number of CPUs: what the host, not our code, took
/// from the run.
fn host_steal_s() -> Option<(f64, usize)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let steal: f64 = stat.lines().next()?.split_whitespace().nth(8)?.parse().ok()?;
    let cpus =
        stat.lines().filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit)).count();
    // SAFETY: sysconf has no preconditions.
    let ticks_per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    (ticks_per_s > 0).then(|| (steal / ticks_per_s as f64, cpus.max(1)))
}

/// VmRSS of process `pid`, KiB.
fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()
}

fn spawn(path: &Path, args: &[String], log: &Path) -> Result<Child, String> {
    let log_file = std::fs::File::create(log).map_err(|e| format!("{}: {e}", log.display()))?;
    Command::new(path)
        .args(args)
        .stdout(Stdio::null())
        .stderr(log_file)
        .spawn()
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Waits (30 s at most) for `child` to create its ready file; kills it if it exits or is late.
fn wait_ready(child: &mut Child, name: &str, ready: &Path, log: &Path) -> Result<(), String> {
    let started = Instant::now();
    while !ready.exists() {
        if started.elapsed() > Duration::from_secs(30) || child.try_wait().ok().flatten().is_some() {
            let _ = child.kill();
            return Err(format!("the {name} did not start: {}", std::fs::read_to_string(log).unwrap_or_default()));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

/// A process's report, read as its own type: a missing or renamed field is an error naming it.
fn read_report<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

fn main() {
    if let Err(e) = run() {
        eprintln!("soak: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let opts = parse_args()?;
    let bins = Binaries::locate()?;
    let config = model::config::Config::load(None).map_err(|e| e.to_string())?;
    let ts = config.plant.sample_period;
    let samples = (opts.seconds as f64 * opts.rate_hz).round();
    let tmp = tempfile::tempdir().map_err(|e| format!("temporary directory: {e}"))?;
    let dir = match &opts.logs {
        Some(d) => {
            std::fs::create_dir_all(d).map_err(|e| format!("--logs {}: {e}", d.display()))?;
            d.as_path()
        }
        None => tmp.path(),
    };
    let ns = Namespace::unique("soak").map_err(|e| e.to_string())?;
    let thetas = [theta(60.0, 3.0), theta(80.0, 4.0)];
    let theta0 = dir.join("theta0.json");
    std::fs::write(&theta0, serde_json::to_string(&thetas[0].to_file(None)).map_err(|e| e.to_string())?)
        .map_err(|e| format!("{}: {e}", theta0.display()))?;

    let (node, _) = create_node(&ns, "soak").map_err(|e| e.to_string())?;
    let mut telemetry = Subscriber::<TelemetryMsg>::create(&node, &ns, 16, (), SequenceTracker::strict("telemetry"))
        .map_err(|e| e.to_string())?;
    let theta_pub = Publisher::<ThetaMsg>::create(&node, &ns).map_err(|e| e.to_string())?;

    // The trainer first: it publishes the θ file as version 1, then each refit's θ; the
    // controller starts once the trainer's ports exist, so none connects during a tick.
    let trainer_ready = dir.join("trainer.ready");
    let _ = std::fs::remove_file(&trainer_ready);
    let mut trainer = match opts.trainer_cpu {
        None => None,
        Some(cpu) => {
            let args: Vec<String> = [
                "run",
                "--namespace",
                ns.as_str(),
                "--mode",
                "realtime",
                "--cpu",
                &cpu.to_string(),
                "--theta",
                &theta0.display().to_string(),
                "--report",
                &dir.join("trainer.json").display().to_string(),
                "--ready-file",
                &trainer_ready.display().to_string(),
            ]
            .iter()
            .map(|s| s.to_string())
            .chain(opts.trainer_args.iter().cloned())
            .collect();
            Some(spawn(&bins.trainer, &args, &dir.join("trainer.log"))?)
        }
    };
    let ready = dir.join("controller.ready");
    // A --logs directory may hold an earlier run's.
    let _ = std::fs::remove_file(&ready);
    let mut controller_args: Vec<String> = [
        "run",
        "--namespace",
        ns.as_str(),
        "--telemetry-ms",
        &(opts.window_s * 1000).to_string(),
        "--theta-wait-ms",
        "0",
        "--idle-exit",
        "3",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    controller_args.extend(["--theta".into(), theta0.display().to_string()]);
    controller_args.extend(["--report".into(), dir.join("controller.json").display().to_string()]);
    controller_args.extend(["--ready-file".into(), ready.display().to_string()]);
    controller_args.extend(opts.controller_args.iter().cloned());
    if let Some(trainer) = trainer.as_mut() {
        wait_ready(trainer, "trainer", &trainer_ready, &dir.join("trainer.log"))?;
    }
    let mut controller = spawn(&bins.controller, &controller_args, &dir.join("controller.log"))?;
    wait_ready(&mut controller, "controller", &ready, &dir.join("controller.log"))?;
    let plant_args: Vec<String> = [
        "run".to_string(),
        "--namespace".into(),
        ns.as_str().into(),
        "--mode".into(),
        "realtime".into(),
        "--rate".into(),
        opts.rate_hz.to_string(),
        "--duration".into(),
        format!("{}", samples * ts),
        "--report".into(),
        dir.join("plant.json").display().to_string(),
    ]
    .to_vec();
    let plant_args = [plant_args, opts.plant_args.clone()].concat();
    let steal_at_start = host_steal_s();
    let plant_started = Instant::now();
    let mut plant = spawn(&bins.plant_sim, &plant_args, &dir.join("plant.log"))?;

    println!(
        "soak: {} s at {} Hz, {}, controller {}, plant {}, namespace {}",
        opts.seconds,
        opts.rate_hz,
        match opts.trainer_cpu {
            None => "θ swapped every second".to_string(),
            Some(cpu) => format!("trainer on CPU {cpu} (θ from its refits)"),
        },
        if opts.controller_args.is_empty() { "event wake-up".to_string() } else { opts.controller_args.join(" ") },
        if opts.plant_args.is_empty() { "default".to_string() } else { opts.plant_args.join(" ") },
        ns.as_str()
    );
    println!(
        "{:>6} {:>7} | {:^29} | {:^29} | {:>7} | {:>6} {:>6}",
        "window", "ticks", "compute ns p50 p99 p99.9 max", "latency ns p50 p99 p99.9 max", "RSS KiB", "θ ver", "misses"
    );
    let mut minutes: Vec<Minute> = Vec::new();
    let mut version = 0u64;
    let mut next_push = Instant::now() + Duration::from_secs(1);
    let plant_status = loop {
        if let Some(status) = plant.try_wait().map_err(|e| e.to_string())? {
            break status;
        }
        if let Some(status) = controller.try_wait().map_err(|e| e.to_string())? {
            let _ = plant.kill();
            return Err(format!("the controller exited during the soak ({status}); log in {}", dir.display()));
        }
        if trainer.is_none() && Instant::now() >= next_push {
            next_push += Duration::from_secs(1);
            version += 1;
            let pushed = theta_pub.publish(version, |msg| {
                msg.write_theta(&thetas[(version % 2) as usize]);
                Ok(())
            });
            if let Err(e) = pushed {
                eprintln!("soak: θ version {version} not published: {e}");
            }
        }
        while let Some(msg) = telemetry.oldest().map_err(|e| format!("telemetry: {e}"))? {
            let mut minute = Minute::from_msg(minutes.len() as u64 + 1, &msg);
            minute.trainer_rss_kib = trainer.as_ref().and_then(|t| rss_kib(t.id()));
            minute.print();
            minutes.push(minute);
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (steal_at_end, run_s) = (host_steal_s(), plant_started.elapsed().as_secs_f64());
    let controller_status = controller.wait().map_err(|e| e.to_string())?;
    let trainer_report = match trainer.take() {
        None => None,
        Some(mut t) => {
            // SAFETY: a signal to our own child, not yet reaped.
            unsafe {
                libc::kill(t.id() as libc::pid_t, libc::SIGTERM);
            }
            let status = t.wait().map_err(|e| e.to_string())?;
            if !status.success() {
                return Err(format!("trainer {status}; log in {}", dir.display()));
            }
            Some(read_report::<TrainerReport>(&dir.join("trainer.json"))?)
        }
    };
    if !plant_status.success() || !controller_status.success() {
        return Err(format!("plant_sim {plant_status}, controller {controller_status}; logs in {}", dir.display()));
    }
    let c: ControllerReport = read_report(&dir.join("controller.json"))?;
    let p: PlantReport = read_report(&dir.join("plant.json"))?;
    // The last full minute is the one before the plant stopped (the final window is partial).
    let full: Vec<&Minute> =
        minutes.iter().filter(|m| m.ticks as f64 >= 0.9 * opts.window_s as f64 * opts.rate_hz).collect();
    let (Some(first), Some(last)) = (full.first(), full.last()) else {
        return Err(format!("fewer than two full minutes of telemetry ({} windows)", minutes.len()));
    };
    let ratio = |a: u64, b: u64| if a == 0 { f64::NAN } else { b as f64 / a as f64 };
    println!("\nfirst full window ({}) against the last ({}):", first.minute, last.minute);
    println!(
        "  resident memory: {} KiB → {} KiB ({:+} KiB); peak (VmHWM) {} KiB",
        first.rss_kib,
        last.rss_kib,
        last.rss_kib as i64 - first.rss_kib as i64,
        c.peak_rss_kib.map_or("unknown".to_string(), |k| k.to_string())
    );
    for (name, a, b) in [("compute", first.compute_ns, last.compute_ns), ("latency", first.latency_ns, last.latency_ns)]
    {
        println!(
            "  {name}: p50 ×{:.2}, p99 ×{:.2}, p99.9 ×{:.2}, max ×{:.2} (last / first)",
            ratio(a[0], b[0]),
            ratio(a[1], b[1]),
            ratio(a[2], b[2]),
            ratio(a[3], b[3])
        );
    }
    println!(
        "controller: {} ticks, {} θ swaps ({} pushed, {} rejected), {} heap allocations in ticks, misses {} (controller {}, scheduler {} of which preempted {}, plant {} of which left too little time {}), {} missed states, CPU {:.1} s",
        c.ticks,
        c.theta_swaps,
        version,
        c.theta_rejected,
        c.tick_heap_allocations,
        c.deadline_misses.total,
        c.deadline_misses.controller_late,
        c.deadline_misses.scheduler_late,
        c.deadline_misses.preempted,
        c.deadline_misses.plant_late,
        c.deadline_misses.plant_left_too_little,
        c.missed_states,
        c.cpu_s.unwrap_or(f64::NAN)
    );
    println!(
        "controller wake-up: {}{} ({} rehearsals)",
        c.wake_mode.describe(),
        if c.rehearse { ", rehearsed" } else { "" },
        c.rehearsals
    );
    // Iterations tell our slow solves (an active-set change) from time lost around them;
    // scripts/trace_slow_ticks.sh says where that time went.
    let slow = &c.slow_ticks;
    let changing = slow.kept.iter().filter(|t| t.iterations > 0).count();
    println!(
        "controller slow ticks (compute > {} ns): {} ({} kept, {changing} of them with an active-set change)",
        slow.threshold_ns,
        slow.count,
        slow.kept.len()
    );
    let host_steal_s = match (steal_at_start, steal_at_end) {
        (Some((a, cpus)), Some((b, _))) => {
            println!(
                "host: {:.2} s of CPU time stolen by the hypervisor during the run ({:.2} % of {cpus} CPUs' time)",
                b - a,
                100.0 * (b - a) / (run_s * cpus as f64)
            );
            Some(b - a)
        }
        _ => None,
    };
    let q = |v: Option<u64>| v.map_or("unknown".to_string(), |v| v.to_string());
    println!(
        "plant: {} ticks, {} misses, wake-up lateness p50 {} ns p99 {} ns max {} ns, tick p50 {} ns",
        p.ticks,
        p.misses,
        q(p.lateness_ns.map(|l| l.p50)),
        q(p.lateness_ns.map(|l| l.p99)),
        q(p.lateness_ns.map(|l| l.max)),
        q(p.tick_ns.map(|t| t.p50))
    );
    if let Some(t) = &trainer_report {
        println!(
            "trainer: {} states answered by the expert ({} skipped to the newest), {} fits, θ versions {}..{}",
            t.states_received,
            t.skipped_states,
            t.fits.count,
            q(t.theta_versions.first),
            q(t.theta_versions.last)
        );
    }
    if let Some(path) = &opts.json {
        let doc = serde_json::json!({
            "seconds": opts.seconds,
            "rate_hz": opts.rate_hz,
            "controller_args": opts.controller_args,
            "plant_args": opts.plant_args,
            "theta_pushed": version,
            "minutes": minutes,
            "controller_report": c,
            "plant_report": p,
            "trainer_report": trainer_report,
            "host_steal_s": host_steal_s,
        });
        let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
        std::fs::write(path, text + "\n").map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}
