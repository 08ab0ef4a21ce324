//! plant_sim: the plant emulator's command line. `replay` simulates a recorded input sequence
//! open loop; the realtime and lockstep run modes (IPC) will be further subcommands.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "plant_sim", version, about = "mimic's plant emulator: the 1-DOF helicopter or any LTI plant")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a recorded input sequence open loop and write the trajectory.
    Replay {
        /// Recorded inputs: CSV with header `u0,…` and one row per sample.
        #[arg(long, value_name = "U.csv")]
        inputs: PathBuf,
        /// Output: CSV `t,x0,…,y0,…`, one row per sample (row 0 = x0); replaced atomically.
        #[arg(long, value_name = "X.csv")]
        out: PathBuf,
        /// Config file merged over the embedded default.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Sample period in seconds (overrides plant.sample_period).
        #[arg(long, value_name = "S", allow_negative_numbers = true)]
        ts: Option<f64>,
    },
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let cli = Cli::parse();
    match cli.command {
        Command::Replay { inputs, out, config, ts } => {
            let opts = plant_sim::replay::ReplayOptions { inputs, out, config, ts };
            match plant_sim::replay::run(&opts) {
                Ok(traj) => {
                    log::info!("{}: {} samples written", opts.out.display(), traj.len());
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("plant_sim replay: error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
