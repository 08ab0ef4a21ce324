//! plant_sim: mimic's plant emulator and the clock of the system.
//!
//! - [`sim`]: the helicopter (nonlinear, RK4 under zero-order hold) or an LTI plant, with input
//!   saturation, seeded sensor noise and input disturbance;
//! - [`replay`]: open-loop simulation of a recorded input sequence (`plant_sim replay`);
//! - [`run`]: the live run (`plant_sim run`): lockstep or realtime, over iceoryx2;
//! - [`clock`]: the fixed-rate ticker on absolute CLOCK_MONOTONIC deadlines, with a
//!   preallocated lateness histogram ([`support::stats::LatencyRecorder`]).
#![warn(missing_docs)]

pub mod clock;
pub mod replay;
pub mod run;
pub mod sim;

pub use clock::{TickInfo, Ticker};
pub use sim::{Simulator, StepError};
pub use support::stats::LatencyRecorder;
