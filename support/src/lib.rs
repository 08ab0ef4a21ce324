//! What the processes share beyond the learner, the protocol and the model: the θ file
//! ([`theta_file`]), CSV input ([`csvread`]), atomic file writes ([`fsutil`]), latency
//! statistics ([`stats`]), a process's real-time set-up ([`rt`]), the reading of typed
//! reports ([`report`]) and the command-line arguments every process shares ([`cli`]).
#![warn(missing_docs)]

pub mod cli;
pub mod csvread;
pub mod fsutil;
pub mod report;
pub mod rt;
pub mod stats;
pub mod theta_file;

pub use theta_file::ThetaJson;
