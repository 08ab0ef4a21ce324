//! The command-line arguments every mimic process shares, with one type, one default and one
//! help text each, flattened into each binary's subcommands; and the one way they start logging.

use ipc::{Namespace, DEFAULT_NAMESPACE};
use std::path::PathBuf;

/// Which system a process joins and how it is configured: the arguments of every live
/// subcommand (`controller run`, `trainer run`, `trainer push`, `plant_sim run`).
#[derive(Debug, Clone, clap::Args)]
pub struct SystemArgs {
    /// Namespace of the running system: every service is named `<NS>/…`.
    #[arg(long, value_name = "NS", default_value = DEFAULT_NAMESPACE)]
    pub namespace: Namespace,
    /// Configuration file, merged over the embedded default (the helicopter).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// What a live process writes at exit.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct OutputArgs {
    /// Write the JSON report here at exit (`-`: standard output).
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Write the per-sample CSV log here at exit (`-`: standard output).
    #[arg(long, value_name = "FILE.csv")]
    pub log: Option<PathBuf>,
}

/// The level of a process's messages on standard error; global to every subcommand.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct LogArgs {
    /// Messages at this level and above go to standard error (error, warn, info, debug,
    /// trace, off); `RUST_LOG`, when set, adds env_logger's per-module directives to it.
    #[arg(long, value_name = "LEVEL", default_value = "warn", global = true)]
    pub log_level: log::LevelFilter,
}

impl LogArgs {
    /// Starts logging to standard error at this level, `RUST_LOG` applied on top.
    pub fn init(self) {
        let mut builder = env_logger::Builder::new();
        builder.filter_level(self.log_level);
        if let Ok(directives) = std::env::var("RUST_LOG") {
            builder.parse_filters(&directives);
        }
        // A second init (tests that call main twice) keeps the first logger.
        let _ = builder.try_init();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        system: SystemArgs,
        #[command(flatten)]
        output: OutputArgs,
        #[command(flatten)]
        log: LogArgs,
    }

    #[test]
    fn the_defaults_are_the_same_for_every_process() {
        let cli = Cli::try_parse_from(["p"]).unwrap();
        assert_eq!(cli.system.namespace.as_str(), "mimic");
        assert_eq!(cli.system.config, None);
        assert_eq!((cli.output.report, cli.output.log), (None, None));
        assert_eq!(cli.log.log_level, log::LevelFilter::Warn);
    }

    #[test]
    fn a_bad_namespace_or_level_is_refused_naming_the_flag() {
        let err = Cli::try_parse_from(["p", "--namespace", "a/b"]).unwrap_err().to_string();
        assert!(err.contains("--namespace") && err.contains("a/b"), "{err}");
        let err = Cli::try_parse_from(["p", "--log-level", "loud"]).unwrap_err().to_string();
        assert!(err.contains("--log-level") && err.contains("loud"), "{err}");
        let cli = Cli::try_parse_from(["p", "--namespace", "rig-1", "--log-level", "debug"]).unwrap();
        assert_eq!((cli.system.namespace.as_str(), cli.log.log_level), ("rig-1", log::LevelFilter::Debug));
    }
}
