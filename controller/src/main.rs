//! The `controller` binary: argument parsing and error reporting only; the work is in the
//! library. Exit codes: 0 success, 2 bad input or usage (message `error: …` on stderr).

use clap::{Args, Parser, Subcommand};
use controller::{run_eval, EvalArgs, EvalSummary};
use std::path::PathBuf;
use std::process::ExitCode;

/// mimic's controller: the learned one-step QP policy.
#[derive(Debug, Parser)]
#[command(name = "controller", version, about)]
struct Cli {
    // A subcommand per mode, so that the real-time `run` mode can be added next to `eval`.
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Evaluate a learned cost θ offline on a file of states and write the inputs.
    Eval(EvalCli),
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
    /// Output: `u0,…,u{m−1},status`, one row per state (written atomically).
    #[arg(long, value_name = "U.csv")]
    out: PathBuf,
    /// Solve the whole sequence R more times, warm, timing each solve; print one JSON line.
    #[arg(long, value_name = "R", value_parser = clap::value_parser!(u32).range(1..))]
    bench: Option<u32>,
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let cli = Cli::parse();
    match cli.command {
        Command::Eval(e) => {
            let args =
                EvalArgs { theta: e.theta, constraints: e.constraints, states: e.states, out: e.out, bench: e.bench };
            match run_eval(&args) {
                Ok(summary) => report_eval(&args, &summary),
                Err(err) => {
                    eprintln!("error: {err}");
                    ExitCode::from(2)
                }
            }
        }
    }
}

fn report_eval(args: &EvalArgs, summary: &EvalSummary) -> ExitCode {
    let c = &summary.status_counts;
    eprintln!(
        "{}: {} rows written, {} not optimal (iteration_limit {}, infeasible {}, invalid_input {}, not_ready {})",
        args.out.display(),
        summary.states,
        summary.non_optimal(),
        c.iteration_limit,
        c.infeasible,
        c.invalid_input,
        c.not_ready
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
