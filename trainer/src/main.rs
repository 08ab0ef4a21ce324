//! `trainer`: the offline commands (see `trainer --help` and the library's `cli` module).
//! Exit codes: 0 success, 2 a bad flag or a configuration `trainer run` refuses, 1 any other
//! failure.

use clap::{Parser, Subcommand};
use model::config::{ExpertSolver, LearnLoss, LearnMethod, RunMode};
use std::path::PathBuf;
use std::process::ExitCode;
use support::cli::{LogArgs, OutputArgs, SystemArgs};
use trainer::cli::{run_expert, run_fit, FitOptions};
use trainer::run::{run_trainer, RunOptions};

#[derive(Parser)]
#[command(name = "trainer", about = "mimic's teacher: the expert MPC and the learning of theta")]
struct Args {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    log: LogArgs,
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
        #[command(flatten)]
        system: SystemArgs,
        /// Smallest version to publish.
        #[arg(long, value_name = "V")]
        version: Option<u64>,
        /// The learner horizon H of the running system (overrides learner.horizon): θ must be
        /// n_s × m·H.
        #[arg(long, value_name = "H")]
        horizon: Option<usize>,
    },
    /// The live trainer: expert advice per state, the dataset, refits, theta publication,
    /// lockstep acknowledgements. Runs until SIGINT/SIGTERM, then writes the report and log.
    Run {
        #[command(flatten)]
        system: SystemArgs,
        /// Also serve the rig in this namespace (repeatable): rigs of the same kind, one
        /// configuration, each with its own expert and acknowledgements, all learning one theta
        /// from their pooled samples, published to every rig. Each rig's report, log and
        /// --theta-out get its namespace before the extension (report.NS.json); one JSON line per
        /// rig is printed.
        #[arg(long, value_name = "NS")]
        pool: Vec<ipc::Namespace>,
        /// Learning method (overrides learner.method).
        #[arg(long, value_enum)]
        method: Option<LearnMethod>,
        /// Learner horizon H: learn the cost of the first H inputs of the expert's plan
        /// (overrides learner.horizon).
        #[arg(long, value_name = "H")]
        horizon: Option<usize>,
        /// The clock (overrides run.mode).
        #[arg(long, value_enum)]
        mode: Option<RunMode>,
        /// The expert leaves at S seconds of simulated time and theta freezes (0 = never;
        /// overrides run.t_cut).
        #[arg(long, value_name = "S", allow_negative_numbers = true)]
        t_cut: Option<f64>,
        /// Initial theta, published as version 1 when no theta exists yet.
        #[arg(long, value_name = "FILE")]
        theta: Option<PathBuf>,
        /// THETA.json to write at exit: the last theta this trainer published, with its version
        /// (not written when it published none).
        #[arg(long, value_name = "FILE")]
        theta_out: Option<PathBuf>,
        #[command(flatten)]
        output: OutputArgs,
        /// New samples between fits (overrides run.refit_every).
        #[arg(long, value_name = "N")]
        refit_every: Option<usize>,
        /// Also refit once the dataset has grown by this fraction since the last fit; 0 = only
        /// every --refit-every samples (overrides run.refit_growth).
        #[arg(long, value_name = "FRACTION", allow_negative_numbers = true)]
        refit_growth: Option<f64>,
        /// Keep the samples of at most N states, the newest; older ones are forgotten
        /// (overrides run.max_samples).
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
        method: LearnMethod,
        /// Interior-point iteration bound (inverse and regression; default 200).
        #[arg(long)]
        max_iter: Option<u32>,
        /// The loss of the inverse methods (learner.loss).
        #[arg(long, value_enum, default_value = "suboptimality")]
        loss: LearnLoss,
        /// The augmented loss's distance weight κ_d in (0, 1) (learner.distance_weight).
        #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
        distance_weight: f64,
        /// Leave out advice within this distance of a bound but not on it, a saturated input
        /// noise may have moved inside (learner.saturation_margin; inverse and online).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        saturation_margin: f64,
    },
    /// Label states with the expert MPC's actions, values and features.
    Expert {
        /// Configuration file, merged over the embedded default (the helicopter).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// X.csv: header x0,…,x{n−1},r[,u0,…,u{m−1}] (state, output reference, optional applied input); with several tracked outputs (reference.outputs) r0,r1,… in place of r.
        #[arg(long)]
        states: PathBuf,
        /// D.csv to write (`-`: standard output, and the summary goes to standard error).
        #[arg(long)]
        out: PathBuf,
        /// Also write the learner's constraints for this expert as a C.toml.
        #[arg(long)]
        constraints_out: Option<PathBuf>,
        /// The expert's solver, instead of the configuration's `expert.solver`.
        #[arg(long, value_enum)]
        solver: Option<ExpertSolver>,
    },
}

/// Whether the command's final JSON line goes to standard error, because an output file is
/// `-` (standard output) and the two must not mix; more than one output on `-` is refused.
fn summary_to_stderr(command: &Command) -> Result<bool, String> {
    let outputs: Vec<(&str, &PathBuf)> = match command {
        Command::Push { .. } => Vec::new(),
        Command::Run { output, theta_out, .. } => {
            [("--report", output.report.as_ref()), ("--log", output.log.as_ref()), ("--theta-out", theta_out.as_ref())]
                .into_iter()
                .filter_map(|(f, p)| Some((f, p?)))
                .collect()
        }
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
    let args = Args::parse();
    args.log.init();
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
        Command::Push { theta, system: SystemArgs { namespace, config }, version, horizon } => {
            match trainer::push::run_push(&theta, &namespace, config.as_deref(), horizon, version) {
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
            system: SystemArgs { namespace, config },
            pool,
            method,
            horizon,
            mode,
            t_cut,
            theta,
            theta_out,
            output: OutputArgs { report, log },
            refit_every,
            refit_growth,
            max_samples,
            lmi_max_iter,
            cpu,
            ready_file,
        } => {
            let options = RunOptions {
                namespace,
                pool,
                config,
                method,
                horizon,
                mode,
                t_cut,
                theta,
                theta_out,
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
            let scenario = match trainer::run::load_scenario(&options) {
                Ok(scenario) => scenario,
                Err(e) => {
                    eprintln!("trainer: {e}");
                    return ExitCode::from(2);
                }
            };
            run_trainer(&options, scenario)
                .map(|reports| {
                    let lines: Vec<String> =
                        reports.iter().map(|r| serde_json::to_string(r).expect("the report serializes")).collect();
                    lines.join("\n")
                })
                .map_err(|e| e.to_string())
        }
        Command::Fit { data, constraints, out, method, max_iter, loss, distance_weight, saturation_margin } => {
            let distance_weight = (loss == LearnLoss::Augmented).then_some(distance_weight);
            let options = FitOptions { max_iter, distance_weight, saturation_margin };
            match run_fit(&data, &constraints, &out, method, options) {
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
        Command::Expert { config, states, out, constraints_out, solver } => {
            run_expert(config.as_deref(), &states, &out, constraints_out.as_deref(), solver)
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
