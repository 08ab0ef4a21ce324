//! mimic's controller: the learned one-step QP h_θ(s) (paper eq. (5)) as a library, plus the
//! thin `controller` binary.
//!
//! - [`eval`]: `controller eval`, the policy evaluated offline on a file of states, with an
//!   optional per-solve benchmark;
//! - [`csv_io`]: the state (`s0,…`) and input (`u0,…,status`) CSV files;
//! - [`run`]: `controller run`, the hard loop of a running system, with [`tick`] (a state in,
//!   the action and its outcome out), [`learned`] (the double-buffered policy) and [`alloc`]
//!   (the allocator that counts what the tick allocates and pools what the loop's thread does);
//!   its real-time set-up is `support::rt`, which the plant uses too; [`slow_ticks`] keeps the
//!   ticks whose compute time exceeded the target, to be matched against a kernel trace;
//!
//! The mathematics (θ, constraints, the active-set solver, the policy) is in the `learner` crate; this
//! crate links neither clarabel nor BLAS.
#![warn(missing_docs)]

pub mod alloc;
pub mod csv_io;
pub mod eval;
pub mod learned;
pub mod run;
pub mod slow_ticks;
pub mod tick;

pub use eval::{run_eval, BenchReport, EvalArgs, EvalError, EvalSummary};
pub use support::{stats::LatencyRecorder, stats::LatencySummary};
