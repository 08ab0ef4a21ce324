//! `trainer`: the offline commands (see `trainer --help` and the library's `cli` module).
//! Exit codes: 0 success, 2 a bad flag or a configuration `trainer run` refuses, 1 any other
//! failure.

use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;
use trainer::cli::{run_expert, run_fit, FitOptions, Method};
use trainer::run::{run_trainer, RunOptions};

#[derive(Parser)]
#[command(name = "trainer", about = "mimic's teacher: the expert MPC and the learning of theta")]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum MethodArg {
    /// The LMI (17): suboptimality loss, exact for in-class experts.
    Inverse,
    /// Least squares on the cost values J(s, u) (14); needs the `value` column.
    Regression,
    /// Passes of projected subgradient steps on the suboptimality loss.
    Online,
}

#[derive(Clone, Copy, ValueEnum)]
enum ModeArg {
    /// Every state in order; refits finish before the ack (deterministic).
    Lockstep,
    /// Skip to the newest state; refits in the background.
    Realtime,
}

#[derive(Subcommand)]
enum Command {
    /// Publish a theta file to a running system: validated first (a bad file is refused and
    /// nothing published), version max(V, current + 1); prints {"version": v}.
    /// Exit status 3 when nobody subscribes to theta in the namespace (no controller and no
    /// trainer runs there): theta was published but reached no one.
    Push {
        /// THETA.json: {"theta_su": [[…]], "theta_uu": [[…]]}.
        theta: PathBuf,
        /// IPC namespace of the running system.
        #[arg(long)]
        namespace: ipc::Namespace,
        /// Configuration file (for the dimensions; default: the embedded helicopter).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Smallest version to publish.
        #[arg(long, value_name = "V")]
        version: Option<u64>,
    },
    /// The live trainer: expert advice per state, the dataset, refits, theta publication,
    /// lockstep acknowledgements. Runs until SIGINT/SIGTERM, then writes the report and log.
    Run {
        /// IPC namespace of the running system.
        #[arg(long)]
        namespace: ipc::Namespace,
        /// Configuration file (merged over the embedded default, the helicopter).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Learning method (default: learner.method of the configuration).
        #[arg(long, value_enum)]
        method: Option<MethodArg>,
        /// Clock (default: run.mode of the configuration).
        #[arg(long, value_enum)]
        mode: Option<ModeArg>,
        /// The expert leaves at S seconds of simulated time and theta freezes (0 = never;
        /// default: run.t_cut).
        #[arg(long, value_name = "S")]
        t_cut: Option<f64>,
        /// Initial theta, published as version 1 when no theta exists yet.
        #[arg(long, value_name = "FILE")]
        theta: Option<PathBuf>,
        /// JSON report written at exit (`-`: standard output, and the final line goes to
        /// standard error).
        #[arg(long, value_name = "FILE")]
        report: Option<PathBuf>,
        /// CSV log of every sample, written at exit (`-`: standard output, as for --report).
        #[arg(long, value_name = "FILE.csv")]
        log: Option<PathBuf>,
        /// New samples between fits (default: run.refit_every).
        #[arg(long, value_name = "N")]
        refit_every: Option<usize>,
        /// Also refit once the dataset has grown by this fraction since the last fit; 0 = only
        /// every --refit-every samples (default: run.refit_growth).
        #[arg(long, value_name = "FRACTION")]
        refit_growth: Option<f64>,
        /// Keep the samples of at most N states, the newest; older ones are forgotten
        /// (default: run.max_samples).
        #[arg(long, value_name = "N")]
        max_samples: Option<usize>,
        /// Interior-point iteration bound of each LMI (17) / regression fit (default 200). A fit
        /// that reaches it publishes nothing: the θ in use stays (counted in the report's
        /// `fits.failed`, reason in `fits.last_error`).
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
        lmi_max_iter: Option<u32>,
        /// Pin the trainer (both its threads) to this CPU: on a rig, the controller's, where
        /// it runs below the controller's SCHED_FIFO priority and keeps that CPU from idling.
        #[arg(long, value_name = "N")]
        cpu: Option<usize>,
        /// Create this file once every port exists and the initial theta is published: start
        /// the controller after it, so that no port of ours connects during its ticks.
        #[arg(long, value_name = "FILE")]
        ready_file: Option<PathBuf>,
    },
    /// Fit theta to a dataset; prints one JSON line (objective, solve time, iterations, status),
    /// also when the solve fails (then the exit status is 1 and no theta is written).
    Fit {
        /// D.csv: header s0,…,u0,…[,value][,expert].
        #[arg(long)]
        data: PathBuf,
        /// C.toml: the learner's constraints (u_min, u_max, M, W, [state]).
        #[arg(long)]
        constraints: PathBuf,
        /// THETA.json to write (replaced only when the fit succeeds; `-`: standard output, and
        /// the JSON line goes to standard error).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, value_enum, default_value = "inverse")]
        method: MethodArg,
        /// Interior-point iteration bound (inverse and regression; default 200).
        #[arg(long)]
        max_iter: Option<u32>,
    },
    /// Label states with the expert MPC's actions, values and features.
    Expert {
        /// Configuration file (merged over the embedded default, the helicopter).
        #[arg(long)]
        config: Option<PathBuf>,
        /// X.csv: header x0,…,x{n−1},r[,u0,…,u{m−1}] (state, output reference, optional applied input).
        #[arg(long)]
        states: PathBuf,
        /// D.csv to write (`-`: standard output, and the summary goes to standard error).
        #[arg(long)]
        out: PathBuf,
        /// Also write the learner's constraints for this expert as a C.toml.
        #[arg(long)]
        constraints_out: Option<PathBuf>,
    },
}

/// Whether the command's final JSON line goes to standard error, because an output file is
/// `-` (standard output) and the two must not mix; more than one output on `-` is refused.
fn summary_to_stderr(command: &Command) -> Result<bool, String> {
    let outputs: Vec<(&str, &PathBuf)> = match command {
        Command::Push { .. } => Vec::new(),
        Command::Run { report, log, .. } => [("--report", report.as_ref()), ("--log", log.as_ref())]
            .into_iter()
            .filter_map(|(f, p)| Some((f, p?)))
            .collect(),
        Command::Fit { out, .. } => vec![("--out", out)],
        Command::Expert { out, constraints_out, .. } => {
            [("--out", Some(out)), ("--constraints-out", constraints_out.as_ref())]
                .into_iter()
                .filter_map(|(f, p)| Some((f, p?)))
                .collect()
        }
    };
    let on_stdout: Vec<&str> =
        outputs.iter().filter(|(_, p)| support::fsutil::is_stdout(p)).map(|(flag, _)| *flag).collect();
    if on_stdout.len() > 1 {
        return Err(format!("{} are both `-`: only one output can go to standard output", on_stdout.join(" and ")));
    }
    Ok(on_stdout.len() == 1)
}

fn main() -> ExitCode {
    env_logger::init();
    let args = Args::parse();
    let to_stderr = match summary_to_stderr(&args.command) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("trainer: {e}");
            return ExitCode::FAILURE;
        }
    };
    let print_summary = |line: &str| {
        if to_stderr {
            eprintln!("{line}");
        } else {
            println!("{line}");
        }
    };
    let result = match args.command {
        Command::Push { theta, namespace, config, version } => {
            match trainer::push::run_push(&theta, &namespace, config.as_deref(), version) {
                Ok(r) if r.subscribers == 0 => {
                    println!("{}", serde_json::to_string(&r).expect("the report serializes"));
                    eprintln!("trainer: {}", trainer::push::nobody_subscribes(&namespace, r.version));
                    return ExitCode::from(trainer::push::EXIT_NOBODY_SUBSCRIBES);
                }
                result => {
                    result.map(|r| serde_json::to_string(&r).expect("the report serializes")).map_err(|e| e.to_string())
                }
            }
        }
        Command::Run {
            namespace,
            config,
            method,
            mode,
            t_cut,
            theta,
            report,
            log,
            refit_every,
            refit_growth,
            max_samples,
            lmi_max_iter,
            cpu,
            ready_file,
        } => {
            let options = RunOptions {
                namespace,
                config,
                method: method.map(|m| match m {
                    MethodArg::Inverse => model::config::LearnMethod::Inverse,
                    MethodArg::Regression => model::config::LearnMethod::Regression,
                    MethodArg::Online => model::config::LearnMethod::Online,
                }),
                mode: mode.map(|m| match m {
                    ModeArg::Lockstep => model::config::RunMode::Lockstep,
                    ModeArg::Realtime => model::config::RunMode::Realtime,
                }),
                t_cut,
                theta,
                report,
                log,
                refit_every,
                refit_growth,
                max_samples,
                lmi_max_iter,
                cpu,
                ready_file,
            };
            // A configuration or flag it refuses is a usage error (exit 2): `mimic run` does not
            // restart a trainer that would only refuse it again.
            if let Err(e) = trainer::run::check_run_flags(&options) {
                eprintln!("trainer: {e}");
                return ExitCode::from(2);
            }
            run_trainer(&options)
                .map(|r| serde_json::to_string(&r).expect("the report serializes"))
                .map_err(|e| e.to_string())
        }
        Command::Fit { data, constraints, out, method, max_iter } => {
            let method = match method {
                MethodArg::Inverse => Method::Inverse,
                MethodArg::Regression => Method::Regression,
                MethodArg::Online => Method::Online,
            };
            match run_fit(&data, &constraints, &out, method, FitOptions { max_iter }) {
                Ok(r) => Ok(serde_json::to_string(&r).expect("the report serializes")),
                Err(e) => {
                    // A solve that ran still reports, as the one JSON line on stdout.
                    if let Some(report) = e.report() {
                        print_summary(&serde_json::to_string(report).expect("the report serializes"));
                    }
                    Err(e.to_string())
                }
            }
        }
        Command::Expert { config, states, out, constraints_out } => {
            run_expert(config.as_deref(), &states, &out, constraints_out.as_deref())
                .map(|r| serde_json::to_string(&r).expect("the summary serializes"))
                .map_err(|e| e.to_string())
        }
    };
    match result {
        Ok(line) => {
            print_summary(&line);
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("trainer: {e}");
            ExitCode::FAILURE
        }
    }
}
