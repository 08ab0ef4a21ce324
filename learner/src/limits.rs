//! Compile-time capacities. Every fixed-size buffer in the hard loop and in shared-memory
//! messages is sized from these, so nothing is allocated after set-up.

/// Largest number of plant inputs m.
pub const MAX_INPUTS: usize = 8;
/// Largest learner horizon H: the policy decides the first H inputs of a plan.
pub const MAX_HORIZON: usize = 32;
/// Largest decision dimension m·H of the learner's QP (columns of θ_su, size of θ_uu): sixteen
/// steps of a three-input process plant.
pub const MAX_DECISION: usize = 48;
/// The capacities of the solver's `FixedStorage`, the workspace held by value where there is no
/// allocator: 32 variables and 128 rows (about 225 KiB; the Gram matrix of the rows is most of
/// it). A std process sizes its solver for its own problem instead (`HeapStorage`), up to
/// [`MAX_DECISION`] and [`MAX_ROWS`]; a board with other needs implements `Storage` itself.
pub const FIXED_DECISION: usize = 32;
/// Rows of the solver's `FixedStorage` (see [`FIXED_DECISION`]).
pub const FIXED_ROWS: usize = 128;
/// Largest number of plant states n: room for a process plant's delay lines (the Shell
/// fractionator's controller state has 33).
pub const MAX_STATES: usize = 40;
/// Largest feature dimension n_s. The default feature map s = [x; x − x_r; x_r] has n_s = 3n.
pub const MAX_FEATURES: usize = 3 * MAX_STATES;
/// Largest number of learner constraint rows d in M U ≤ W(s): room for the input box and two
/// state bounds on each of the 32 steps of the longest horizon of one input, and for the box,
/// the rate bounds and an output bound of three inputs on each of sixteen steps.
pub const MAX_ROWS: usize = 208;
/// Largest magnitude of a used entry of a state (x, x_r, r, y). Far above any physical state in
/// SI units and far below the overflow of the features' products, so a state beyond it is
/// refused as corrupt wherever it arrives.
pub const MAX_STATE_MAGNITUDE: f64 = 1e12;
