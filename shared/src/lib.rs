//! What two or more mimic processes need beyond the learner's mathematics (the `learner` crate,
//! re-exported here): the θ file and the user's constraint description, messages and services,
//! configuration and plant models.
//!
//! Nothing here is process-specific, and nothing here links clarabel or BLAS.
#![warn(missing_docs)]
// Dense matrix code reads like its formulas with index loops; and `!(x >= y)` is how the
// validation says "fails, or is NaN" in one comparison.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub use learner::{features, limits, linalg, policy, prefetch, qp};

pub mod config;
pub mod constraints;
pub mod csvread;
pub mod fsutil;
pub mod ipc;
pub mod messages;
pub mod plant;
pub mod reference;
pub mod refusal;
pub mod report;
pub mod rt;
pub mod stats;
pub mod theta;

pub use constraints::{ConstraintError, ConstraintSpec, ConstraintSpecError, LearnerConstraints};
pub use policy::Policy;
pub use qp::{ActiveSetSolver, SolveStatus, SolverSettings};
pub use theta::{Theta, ThetaError, ThetaJson};
