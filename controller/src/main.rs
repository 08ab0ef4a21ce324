//! The `controller` binary: argument parsing and error reporting only; the work is in the
//! library. Exit codes: 0 success, 2 bad input or usage (a bad flag, configuration or θ file:
//! starting again would be refused again, so `mimic run` does not restart it), 1 a run that
//! failed after it started (message `error: …` on stderr either way).

use clap::{Args, Parser, Subcommand};
use controller::run::{run, RunArgs, WakeMode};
use controller::{run_eval, EvalArgs, EvalSummary};
use model::Scenario;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use support::cli::{LogArgs, SystemArgs};
use support::rt::RtOptions;
use support::ThetaJson;

// Counts what the hard loop's ticks allocate and serves iceoryx2's per-publish block from a
// preallocated pool (controller::alloc).
#[global_allocator]
static ALLOCATOR: controller::alloc::TickAllocator = controller::alloc::TickAllocator;

/// mimic's controller: the learned QP policy.
#[derive(Debug, Parser)]
#[command(name = "controller", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    log: LogArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Evaluate a learned cost θ offline on a file of states and write the inputs.
    Eval(EvalCli),
    /// Run the hard loop of a live system: answer every plant state with u = h_θ(s).
    Run(RunCli),
}

#[derive(Debug, Args)]
struct RunCli {
    #[command(flatten)]
    system: SystemArgs,
    /// Start from this θ (version 0: any θ from the trainer replaces it).
    #[arg(long, value_name = "THETA.json")]
    theta: Option<PathBuf>,
    // The three wake-up modes: the last one given wins, so a launcher's default (`mimic run
    // --rt` passes --time-triggered) can be overridden by arguments that come after it.
    /// Busy-poll for states instead of sleeping until the state event (lowest latency, one core).
    #[arg(long, overrides_with_all = ["time_triggered", "event"])]
    spin: bool,
    /// Sleep until just before the next state is due (the plant announces it), rehearse the
    /// tick's solve, then poll; the state event stays the fallback. Spares the plant's tick the
    /// cross-CPU wake-up and keeps the tick's caches warm, at about 5–10 % of a core at 1 kHz.
    #[arg(long, overrides_with_all = ["spin", "event"])]
    time_triggered: bool,
    /// Sleep until the state event wakes the loop (the default; overrides an earlier
    /// --time-triggered or --spin).
    #[arg(long, overrides_with_all = ["spin", "time_triggered"])]
    event: bool,
    /// Event wake-up: also wake 50 µs before each state the plant announces, rehearse the tick's
    /// solve (warms its code and data), and sleep on the event again (the default; about 1 % of
    /// a core at 1 kHz). Implied by --time-triggered; refused with --spin, which never sleeps.
    #[arg(long, overrides_with = "no_rehearse")]
    rehearse: bool,
    /// Event wake-up without the rehearsal: one wake-up per state, by its event only.
    #[arg(long, overrides_with = "rehearse")]
    no_rehearse: bool,
    /// Length of a telemetry window in milliseconds: its percentiles are published on
    /// `<ns>/controller/telemetry` and logged at its end.
    #[arg(long, value_name = "MS", default_value_t = 1000, value_parser = clap::value_parser!(u64).range(10..=3_600_000))]
    telemetry_ms: u64,
    /// Write the JSON report here at exit (`-`: standard output).
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    /// Real-time: SCHED_FIFO priority (1-99).
    #[arg(long, value_name = "P", value_parser = clap::value_parser!(i32).range(1..=99))]
    rt_priority: Option<i32>,
    /// Real-time: lock all memory (mlockall).
    #[arg(long)]
    lock_memory: bool,
    /// Real-time: pin to this CPU.
    #[arg(long, value_name = "N")]
    cpu: Option<usize>,
    /// Real-time: pre-fault this many KiB of stack at start.
    #[arg(long, value_name = "KIB", default_value_t = 256)]
    prefault_kib: usize,
    /// Stop after this many ticks.
    #[arg(long, value_name = "N")]
    max_ticks: Option<u64>,
    /// Stop when no state arrived for this many seconds.
    #[arg(long, value_name = "S")]
    idle_exit: Option<f64>,
    /// At start, wait up to this many milliseconds for the running system's current θ.
    #[arg(long, value_name = "MS", default_value_t = 300)]
    theta_wait_ms: u64,
    /// Hard bound on the QP solver's active-set iterations per tick (default 500); a tick that
    /// reaches it publishes the safe fallback with status `iteration_limit`.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    max_iterations: Option<u32>,
    /// Learner horizon H: each tick solves the H-step QP of θ and applies its first input
    /// (overrides learner.horizon; must be the trainer's).
    #[arg(long, value_name = "H")]
    horizon: Option<usize>,
    /// Create this file once set-up is done and the loop starts.
    #[arg(long, value_name = "FILE")]
    ready_file: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct EvalCli {
    /// θ as JSON: `theta_su` (n_s rows of m numbers) and `theta_uu` (m rows of m numbers).
    #[arg(long, value_name = "THETA.json")]
    theta: PathBuf,
    /// The learner's constraints as TOML: `u_min`, `u_max`, rows `M` with `W`, optional [state].
    #[arg(long, value_name = "C.toml")]
    constraints: PathBuf,
    /// The states: header `s0,…,s{n_s−1}`, one state per row.
    #[arg(long, value_name = "S.csv")]
    states: PathBuf,
    /// Output: `u0,…,u{m−1},status`, one row per state (a regular file is replaced atomically; `-` is standard output).
    #[arg(long, value_name = "U.csv")]
    out: PathBuf,
    /// Solve the whole sequence R more times, warm, timing each solve; print one JSON line.
    #[arg(long, value_name = "R", value_parser = clap::value_parser!(u32).range(1..))]
    bench: Option<u32>,
    /// Also write the states' QPs in a general QP solver's form, with our plans, as JSON (for a
    /// comparison against another solver: scripts/horizon_daqp.py).
    #[arg(long, value_name = "QPS.json")]
    dump_qps: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli.log.init();
    match cli.command {
        Command::Run(r) => run_command(r),
        Command::Eval(e) => eval_command(e),
    }
}

/// `controller run`: the flags checked (exit 2 for a refused one), the scenario loaded, the loop.
fn run_command(r: RunCli) -> ExitCode {
    let horizon = r.horizon;
    let idle_exit = match run_flags_refused(&r) {
        Ok(idle_exit) => idle_exit,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let args = RunArgs {
        namespace: r.system.namespace,
        config: r.system.config,
        theta: r.theta,
        wake: if r.spin {
            WakeMode::Spin
        } else if r.time_triggered {
            WakeMode::TimeTriggered
        } else {
            WakeMode::Event
        },
        // The rehearsal is the default wherever the loop sleeps (BENCHMARKS.md, "Defaults").
        rehearse: !r.spin && !r.no_rehearse,
        telemetry_period: Duration::from_millis(r.telemetry_ms),
        report: r.report,
        rt: RtOptions {
            fifo_priority: r.rt_priority,
            lock_memory: r.lock_memory,
            cpu: r.cpu,
            prefault_stack_kib: r.prefault_kib,
        },
        max_ticks: r.max_ticks,
        idle_exit,
        theta_wait: Duration::from_millis(r.theta_wait_ms),
        ready_file: r.ready_file,
        max_iterations: r.max_iterations,
    };
    // Loaded before the run so that a refused input is told apart (exit 2) from a run
    // that failed.
    let scenario = match Scenario::load_with(args.config.as_deref(), |o| {
        o.set("--horizon", "learner.horizon", horizon, |c, v| c.learner.horizon = v)
    }) {
        Ok(scenario) => scenario,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let theta = match args.theta.as_deref().map(learner::Theta::read_json_file).transpose() {
        Ok(theta) => theta,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&args, scenario, theta) {
        Ok(report) => {
            eprintln!(
                "controller: {} ticks, compute p50 {} ns p99.9 {} ns, θ version {} ({} swaps, {} rejected), stop: {}",
                report.ticks,
                report.compute_ns.p50_ns,
                report.compute_ns.p999_ns,
                report.theta_version,
                report.theta_swaps,
                report.theta_rejected,
                report.stop_reason
            );
            ExitCode::SUCCESS
        }
        Err(err) => {
            eprintln!("error: {err}");
            ExitCode::FAILURE
        }
    }
}

/// The flags of `controller run` that clap cannot check alone; returns `--idle-exit`.
fn run_flags_refused(r: &RunCli) -> Result<Option<Duration>, String> {
    let idle_exit = match r.idle_exit {
        Some(s) if !(s.is_finite() && s > 0.0) => {
            return Err(format!("--idle-exit {s}: must be a positive number of seconds"));
        }
        s => s.map(Duration::from_secs_f64),
    };
    // The loop runs on this thread: a pre-fault beyond its stack would overflow it.
    if let Some(limit) = support::rt::prefault_stack_limit_kib().filter(|&limit| r.prefault_kib > limit) {
        return Err(format!(
            "--prefault-kib {}: this thread has {limit} KiB of stack left to pre-fault (RLIMIT_STACK less what is in \
             use and a {} KiB margin); raise `ulimit -s` or ask for less",
            r.prefault_kib,
            support::rt::STACK_MARGIN_KIB
        ));
    }
    if r.spin && r.rehearse {
        return Err(
            "--rehearse: a busy-polling loop (--spin) never sleeps, so it has nothing to rehearse for; use it \
                    with the event wake-up"
                .to_string(),
        );
    }
    Ok(idle_exit)
}

/// `controller eval`: a θ evaluated on a file of states.
fn eval_command(e: EvalCli) -> ExitCode {
    if e.bench.is_some() && support::fsutil::is_stdout(&e.out) {
        eprintln!(
            "error: --out -: the inputs and the --bench report would both go to standard output; write the inputs to a file"
        );
        return ExitCode::from(2);
    }
    let args = EvalArgs {
        theta: e.theta,
        constraints: e.constraints,
        states: e.states,
        out: e.out,
        bench: e.bench,
        dump_qps: e.dump_qps,
    };
    match run_eval(&args) {
        Ok(summary) => report_eval(&args, &summary),
        Err(err) => {
            eprintln!("error: {err}");
            ExitCode::from(2)
        }
    }
}

fn report_eval(args: &EvalArgs, summary: &EvalSummary) -> ExitCode {
    let c = &summary.status_counts;
    let out =
        if support::fsutil::is_stdout(&args.out) { "standard output".into() } else { args.out.display().to_string() };
    eprintln!(
        "{out}: {} rows written, {} not optimal (iteration_limit {}, infeasible {}, invalid_input {}, not_ready {}, \
         inaccurate {})",
        summary.states,
        summary.non_optimal(),
        c.iteration_limit,
        c.infeasible,
        c.invalid_input,
        c.not_ready,
        c.inaccurate
    );
    for (line, status) in &summary.first_non_optimal {
        eprintln!("{}: line {line}: {}", args.states.display(), status.as_str());
    }
    if let Some(bench) = &summary.bench {
        match serde_json::to_string(bench) {
            Ok(line) => println!("{line}"),
            Err(err) => {
                eprintln!("error: cannot format the benchmark report: {err}");
                return ExitCode::from(2);
            }
        }
    }
    ExitCode::SUCCESS
}
