//! What two or more mimic processes need: the learned cost θ and its validation, the feature
//! map, the learner's constraints, the learner QP solver and policy h_θ(s), and plant models.
//!
//! Nothing here is process-specific, and nothing here links clarabel or BLAS: the controller's
//! hard loop is built from this crate alone.
#![warn(missing_docs)]
// Dense matrix code reads like its formulas with index loops; and `!(x >= y)` is how the
// validation says "fails, or is NaN" in one comparison.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub mod config;
pub mod constraints;
pub mod csvread;
pub mod features;
pub mod fsutil;
pub mod ipc;
pub mod limits;
pub mod linalg;
pub mod messages;
pub mod plant;
pub mod policy;
pub mod prefetch;
pub mod qp;
pub mod reference;
pub mod refusal;
pub mod report;
pub mod rt;
pub mod stats;
pub mod theta;

pub use constraints::{ConstraintError, ConstraintSpec, LearnerConstraints};
pub use policy::Policy;
pub use qp::{ActiveSetSolver, SolveStatus, SolverSettings};
pub use theta::{Theta, ThetaError};
