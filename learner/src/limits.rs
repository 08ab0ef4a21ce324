//! Compile-time capacities. Every fixed-size buffer in the hard loop and in shared-memory
//! messages is sized from these, so nothing is allocated after set-up.

/// Largest number of plant inputs m (columns of θ_su, size of θ_uu).
pub const MAX_INPUTS: usize = 8;
/// Largest number of plant states n.
pub const MAX_STATES: usize = 16;
/// Largest feature dimension n_s. The default feature map s = [x; x − x_r; x_r] has n_s = 3n.
pub const MAX_FEATURES: usize = 3 * MAX_STATES;
/// Largest number of learner constraint rows d in M(s) u ≤ W(s).
pub const MAX_ROWS: usize = 64;
/// Largest magnitude of a used entry of a state (x, x_r, r, y). Far above any physical state in
/// SI units and far below the overflow of the features' products, so a state beyond it is
/// refused as corrupt wherever it arrives.
pub const MAX_STATE_MAGNITUDE: f64 = 1e12;
