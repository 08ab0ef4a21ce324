//! plant_sim: the plant emulator's command line. `replay` simulates a recorded input sequence
//! open loop; `run` is the live plant (lockstep or realtime) over iceoryx2. Exit codes: 0
//! success, 2 a bad flag, configuration or option value, 1 a run that failed.

use clap::{Parser, Subcommand};
use model::config::{Driver, RunMode};
use std::path::PathBuf;
use std::process::ExitCode;
use support::cli::{LogArgs, OutputArgs, SystemArgs};

#[derive(Parser)]
#[command(name = "plant_sim", version, about = "mimic's plant emulator: the 1-DOF helicopter or any LTI plant")]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    log: LogArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Run the plant live: publish each sample on <ns>/plant/state, apply the actions from
    /// <ns>/controller/action (and <ns>/trainer/expert), on a realtime or lockstep clock.
    Run {
        #[command(flatten)]
        system: SystemArgs,
        /// The clock (overrides run.mode).
        #[arg(long, value_enum)]
        mode: Option<RunMode>,
        /// Realtime tick rate in Hz (overrides run.rate_hz; default 1/Ts). Simulated time still
        /// advances Ts per tick.
        #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
        rate: Option<f64>,
        /// Simulated seconds to run (overrides run.duration): round(S / Ts) samples.
        #[arg(long, value_name = "S", allow_negative_numbers = true)]
        duration: Option<f64>,
        /// Seconds after which the expert's advice ends (overrides run.t_cut; 0 = never).
        #[arg(long = "t-cut", value_name = "S", allow_negative_numbers = true)]
        t_cut: Option<f64>,
        /// Whose action is applied (overrides run.driver): learner (setting (1b)) or expert
        /// (setting (1a): the trainer's expert action until t_cut; lockstep then waits for it).
        #[arg(long, value_enum)]
        driver: Option<Driver>,
        /// Lockstep: also wait for the trainer's message for each sample.
        #[arg(long)]
        wait_trainer: bool,
        /// The report has ticks, misses, outages, lateness, …; the log's columns are
        /// k,t,x…,r…,y…,u_applied…,u_learner…,u_expert…,source.
        #[command(flatten)]
        output: OutputArgs,
        /// Real-time: SCHED_FIFO priority (1-99) for the clock's thread.
        #[arg(long, value_name = "P", value_parser = clap::value_parser!(i32).range(1..=99))]
        rt_priority: Option<i32>,
        /// Real-time: lock all memory (mlockall).
        #[arg(long)]
        lock_memory: bool,
        /// Real-time: pin to this CPU.
        #[arg(long, value_name = "N")]
        cpu: Option<usize>,
    },
    /// Simulate a recorded input sequence open loop and write the trajectory.
    Replay {
        /// Recorded inputs: CSV with header `u0,…` and one row per sample.
        #[arg(long, value_name = "U.csv")]
        inputs: PathBuf,
        /// Output: CSV `t,x0,…,y0,…`, one row per sample (row 0 = x0); a regular file is replaced atomically, `-` is standard output.
        #[arg(long, value_name = "X.csv")]
        out: PathBuf,
        /// Configuration file, merged over the embedded default (the helicopter).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Sample period in seconds (overrides plant.sample_period).
        #[arg(long, value_name = "S", allow_negative_numbers = true)]
        ts: Option<f64>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli.log.init();
    match cli.command {
        Command::Run {
            system: SystemArgs { namespace, config },
            mode,
            rate,
            duration,
            t_cut,
            driver,
            wait_trainer,
            output: OutputArgs { report, log },
            rt_priority,
            lock_memory,
            cpu,
        } => {
            let opts = plant_sim::run::RunOptions {
                config,
                namespace,
                mode,
                rate_hz: rate,
                duration,
                t_cut,
                driver,
                wait_trainer,
                report,
                log,
                rt: support::rt::RtOptions { fifo_priority: rt_priority, lock_memory, cpu, prefault_stack_kib: 256 },
            };
            match plant_sim::run::run(&opts) {
                Ok(r) => {
                    eprintln!(
                        "plant_sim run: {} {:?}: {} ticks, {} misses, {} outage episode(s), {:.3} s wall",
                        format!("{:?}", r.mode).to_lowercase(),
                        r.stopped_by,
                        r.ticks,
                        r.misses,
                        r.outage_episodes,
                        r.wall_s
                    );
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("plant_sim run: error: {e}");
                    // A refused configuration or option is a usage error, as clap's are.
                    match e {
                        plant_sim::run::RunError::Config(_)
                        | plant_sim::run::RunError::Option { .. }
                        | plant_sim::run::RunError::Reference { .. } => ExitCode::from(2),
                        _ => ExitCode::FAILURE,
                    }
                }
            }
        }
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
