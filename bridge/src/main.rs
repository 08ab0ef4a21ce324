//! `bridge run`: relays a host's mimic services to and from Zenoh (see the library docs).

use bridge::network::NetworkArgs;
use bridge::route::Side;
use bridge::run::{dims, run, RunOptions};
use clap::{Parser, Subcommand};
use ipc::Namespace;
use std::path::PathBuf;
use std::process::ExitCode;
use support::cli::{LogArgs, SystemArgs};

#[derive(Debug, Parser)]
#[command(name = "bridge", about = "Relays mimic's trainer services between this host's namespace and Zenoh")]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    log: LogArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Relay until SIGINT/SIGTERM, then write the report.
    Run(RunCli),
}

#[derive(Debug, clap::Args)]
struct RunCli {
    #[command(flatten)]
    system: SystemArgs,
    /// Which host this is: `rig` (plant and controller) or `trainer`.
    #[arg(long, value_enum)]
    side: Side,
    /// The rig's name in the Zenoh keys (`mimic/<RIG>/…`); the namespace by default. Both
    /// bridges of a rig must give the same.
    #[arg(long, value_name = "RIG")]
    rig: Option<Namespace>,
    /// The learner horizon H (key `learner.horizon`): the size of θ the bridge lets through.
    #[arg(long, value_name = "H")]
    horizon: Option<usize>,
    #[command(flatten)]
    network: NetworkArgs,
    /// Write the JSON report here at exit (`-`: standard output).
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    /// Write this (empty) file once every outbound topic has a subscriber on the other side.
    #[arg(long, value_name = "FILE")]
    ready_file: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli.log.init();
    let Command::Run(r) = cli.command;
    let scenario = match model::Scenario::load_with(r.system.config.as_deref(), |o| {
        o.set("--horizon", "learner.horizon", r.horizon, |c, v| c.learner.horizon = v)
    }) {
        Ok(scenario) => scenario,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let network = match bridge::network::config(&r.network) {
        Ok(network) => network,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let opts = RunOptions {
        rig: r.rig.unwrap_or_else(|| r.system.namespace.clone()),
        namespace: r.system.namespace,
        side: r.side,
        dims: dims(&scenario),
        network,
        ready_file: r.ready_file,
    };
    match run(&opts) {
        Ok(report) => {
            let crossed: Vec<String> = report.topics.iter().map(|t| format!("{} {}", t.topic, t.forwarded)).collect();
            let refused: u64 = report.topics.iter().map(|t| t.refused.total()).sum();
            eprintln!("bridge: relayed {}; refused {refused}; stop: {}", crossed.join(", "), report.stop_reason);
            if let Some(path) = &r.report {
                let written = support::fsutil::write_output(path, |w| {
                    serde_json::to_writer_pretty(&mut *w, &report).map_err(std::io::Error::other)?;
                    writeln!(w)
                });
                if let Err(e) = written {
                    eprintln!("error: --report {}: {e}", path.display());
                    return ExitCode::FAILURE;
                }
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
