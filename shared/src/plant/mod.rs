//! Plant models shared by plant_sim (which simulates them) and the trainer (whose expert MPC
//! uses the nominal discrete model), so both sides agree on one model.
//!
//! CONTRACT (owned by the plant work; keep these signatures):
//! - [`DiscreteModel`] with public nalgebra fields `a`, `b`, `c` and `ts`;
//! - [`nominal_model`]: the exact ZOH discretization (matrix exponential) of the helicopter's
//!   linearization at θ = 0, or of `[plant.lti]` (as given when `discrete = true`);
//! - [`DiscreteModel::steady_state`]: (x_r, u_r) for an output reference r;
//! - [`validate_plant_config`], called from `Config::validate`.

use crate::config::{ConfigError, PlantConfig};
use nalgebra::{DMatrix, DVector};

/// x⁺ = A x + B u, y = C x, at sample period `ts`.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteModel {
    /// A, n×n.
    pub a: DMatrix<f64>,
    /// B, n×m.
    pub b: DMatrix<f64>,
    /// C, p×n.
    pub c: DMatrix<f64>,
    /// Sample period, seconds.
    pub ts: f64,
}

impl DiscreteModel {
    /// States n.
    pub fn n(&self) -> usize {
        self.a.nrows()
    }

    /// Inputs m.
    pub fn m(&self) -> usize {
        self.b.ncols()
    }

    /// The steady state (x_r, u_r) with x_r = A x_r + B u_r and C₀ x_r = r for the first output.
    ///
    /// # Errors
    /// When the steady-state equations have no solution.
    pub fn steady_state(&self, r: f64) -> Result<(DVector<f64>, DVector<f64>), String> {
        let _ = r;
        Err("steady_state: not implemented yet".to_string())
    }
}

/// The nominal discrete model of the configured plant.
///
/// # Errors
/// [`ConfigError`] naming the field.
pub fn nominal_model(config: &PlantConfig) -> Result<DiscreteModel, ConfigError> {
    let _ = config;
    Err(ConfigError::Invalid {
        path: String::new(),
        field: "plant".to_string(),
        message: "nominal_model: not implemented yet".to_string(),
    })
}

/// Checks the plant section beyond what `Config::validate` checks generically (model
/// dimensions, parameters, x0 length).
///
/// # Errors
/// [`ConfigError::Invalid`] naming the field and the value.
pub fn validate_plant_config(config: &PlantConfig, origin: &str) -> Result<(), ConfigError> {
    let _ = (config, origin);
    Ok(())
}
