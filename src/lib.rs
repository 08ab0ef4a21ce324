//! The `mimic` launcher: starts, supervises and stops the three processes of a running system
//! (plant_sim, controller, trainer) and runs experiments with them.
#![warn(missing_docs)]

pub mod binaries;
pub mod offline;
pub mod progress;
pub mod reproduce;
pub mod summary;
pub mod supervisor;
pub mod system;
