//! What a mimic scenario is: the configuration as data and its validation ([`config`]), plant
//! models and their exact discretization ([`plant`]), references ([`reference`]), the user's
//! description of the learner's constraints ([`constraints`]), and [`Scenario`], which builds
//! all of them once from a validated configuration.
//!
//! Nothing here knows about shared memory or processes.
#![warn(missing_docs)]
// Dense matrix code reads like its formulas with index loops; and `!(x >= y)` is how the
// validation says "fails, or is NaN" in one comparison.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub mod config;
pub mod constraints;
pub mod plant;
pub mod problem;
pub mod reference;
pub mod scenario;
pub mod schedule;
pub mod target;

pub use constraints::{ConstraintSpec, ConstraintSpecError, StateConstraintSpec};
pub use scenario::Scenario;
