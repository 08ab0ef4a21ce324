//! The learner's mathematics: the learned cost θ and its validation, the feature map, the
//! learner's constraints, the active-set QP solver and the policy h_θ(s).
//!
//! `#![no_std]` and without an allocator: everything the policy uses is sized by [`limits`] and
//! held by value, so it runs wherever a controller runs, a board without an operating system
//! included. The `alloc` feature (on with `std`) adds only the solver's heap storage, which the
//! expert MPC sizes from its problem ([`qp::HeapStorage`]).
//! Nothing here reads files, links clarabel or BLAS, or knows about processes; the controller's
//! tick is built from this crate alone.
#![no_std]
#![warn(missing_docs)]
// Dense matrix code reads like its formulas with index loops; and `!(x >= y)` is how the
// validation says "fails, or is NaN" in one comparison.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

#[cfg(feature = "alloc")]
extern crate alloc;
#[cfg(any(test, feature = "std"))]
extern crate std;

pub mod constraints;
pub mod features;
pub mod limits;
pub mod linalg;
mod math;
pub mod policy;
pub mod prefetch;
pub mod qp;
pub mod theta;

pub use constraints::{ConstraintError, LearnerConstraints};
pub use policy::Policy;
pub use qp::{ActiveSetSolver, SolveStatus, SolverSettings};
pub use theta::{Theta, ThetaError};
