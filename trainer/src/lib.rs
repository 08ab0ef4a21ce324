//! mimic's teacher: the expert MPC (20), the dataset of features, expert actions
//! and cost values, inverse learning through the LMI (17) (and, for a learner horizon H > 1,
//! through the KKT conditions of the H-step QP), the regression baseline (14), a cheap online
//! update, and the offline commands of the `trainer` binary.
//!
//! The expert runs on the learner's active-set solver (condensed) or on clarabel (sparse);
//! clarabel does the batch fits. The controller never links this crate.
#![warn(missing_docs)]
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

// clarabel's SDP cones call LAPACK through blas-src/lapack-src, which do not link a library by
// themselves: link Debian's OpenBLAS (libopenblas-dev) here.
#[link(name = "openblas")]
extern "C" {}

pub mod clarabel_util;
pub mod expert;
pub mod riccati;

pub use clarabel_util::SolveOutcome;
pub use expert::{ExpertError, ExpertMpc, ExpertProblem, ExpertReport, ExpertSettings, ExpertSolver};
pub mod dataset;
pub mod fit;
pub mod kkt;
pub mod lmi;

pub use dataset::Dataset;
pub use fit::{FitError, FitReport, FitResult};
pub mod cli;
pub mod online;
pub mod push;
pub mod regression;
pub mod run;
