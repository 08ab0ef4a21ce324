//! `mimic`: the launcher. For now it runs the offline pipeline (learn the expert MPC's cost
//! from labelled states, check the learned controller on held-out states) with the real
//! binaries; the live three-process system is its next subcommand.

use clap::{Parser, Subcommand};
use mimic::binaries::Binaries;
use mimic::offline::{run_offline, OfflineOptions};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "mimic",
    version,
    about = "Learn an MPC's cost by inverse optimization and run the microsecond controller"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Label states with the expert MPC, learn θ by the LMI (17), check the learner on held-out states.
    Offline {
        /// Where every intermediate file goes.
        #[arg(long, default_value = "out/offline")]
        out: PathBuf,
        /// Training states.
        #[arg(long, default_value_t = 500)]
        train: usize,
        /// Held-out states.
        #[arg(long, default_value_t = 1000)]
        test: usize,
        /// Seed of the state generator.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Configuration (merged over the embedded helicopter default).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let cli = Cli::parse();
    let command = cli.command.unwrap_or(Command::Offline {
        out: "out/offline".into(),
        train: 500,
        test: 1000,
        seed: 1,
        config: None,
    });
    let bins = match Binaries::locate() {
        Ok(b) => b,
        Err(e) => {
            eprintln!("mimic: {e}");
            return ExitCode::from(2);
        }
    };
    match command {
        Command::Offline { out, train, test, seed, config } => {
            if train == 0 || test == 0 {
                eprintln!("mimic: --train and --test must be at least 1");
                return ExitCode::from(2);
            }
            let opts = OfflineOptions { out: out.clone(), train, test, seed, config };
            match run_offline(&bins, &opts) {
                Ok(r) => {
                    println!(
                        "mimic offline: learned the expert MPC's cost from {} states (files in {})",
                        r.train,
                        out.display()
                    );
                    println!(
                        "  held-out states:          {} ({:.1} % with the expert's input saturated)",
                        r.test,
                        100.0 * r.saturated_share
                    );
                    println!(
                        "  |u_learner - u_expert|:   max {:.3e} V, median {:.3e} V",
                        r.max_input_error, r.median_input_error
                    );
                    println!("  LMI (17) fit:             {:.3} s", r.fit_seconds);
                    println!(
                        "  compute per input (p50):  learner {:.0} ns, expert MPC {:.0} ns  ({:.0}x)",
                        r.learner_p50_ns,
                        r.expert_p50_ns,
                        r.expert_p50_ns / r.learner_p50_ns
                    );
                    if let Ok(json) = serde_json::to_string(&r) {
                        println!("{json}");
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("mimic offline: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
