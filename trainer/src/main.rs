//! `trainer`: the offline commands (see `trainer --help` and the library's `cli` module).

use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;
use trainer::cli::{run_expert, run_fit, FitOptions, Method};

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

#[derive(Subcommand)]
enum Command {
    /// Fit theta to a dataset; prints one JSON line (objective, solve time, iterations, status),
    /// also when the solve fails (then the exit status is 1 and no theta is written).
    Fit {
        /// D.csv: header s0,…,u0,…[,value][,expert].
        #[arg(long)]
        data: PathBuf,
        /// C.toml: the learner's constraints (u_min, u_max, M, W, [state]).
        #[arg(long)]
        constraints: PathBuf,
        /// THETA.json to write (replaced only when the fit succeeds).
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
        /// D.csv to write.
        #[arg(long)]
        out: PathBuf,
        /// Also write the learner's constraints for this expert as a C.toml.
        #[arg(long)]
        constraints_out: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    env_logger::init();
    let args = Args::parse();
    let result = match args.command {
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
                        println!("{}", serde_json::to_string(report).expect("the report serializes"));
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
            println!("{line}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("trainer: {e}");
            ExitCode::FAILURE
        }
    }
}
