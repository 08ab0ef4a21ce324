//! The user's description of the learner's constraints, [`ConstraintSpec`]: what users write
//! in TOML and what a configured system implies, compiled into the learner's fixed-capacity
//! [`LearnerConstraints`] (rows, order and meaning: [`learner::constraints`]).

pub use learner::constraints::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// State constraints through the nominal model x⁺ = A x + B u.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateConstraintSpec {
    /// Nominal A (n rows of n numbers).
    #[serde(rename = "A")]
    pub a: Vec<Vec<f64>>,
    /// Nominal B (n rows of m numbers).
    #[serde(rename = "B")]
    pub b: Vec<Vec<f64>>,
    /// Lower bound on the predicted states x₁ … x_H (n numbers; use a large magnitude for "none").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_min: Option<Vec<f64>>,
    /// Upper bound on the predicted states x₁ … x_H (n numbers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_max: Option<Vec<f64>>,
    /// General rows H x_k ≤ h on the predicted states (rows of n numbers).
    #[serde(rename = "H", default, skip_serializing_if = "Vec::is_empty")]
    pub h_rows: Vec<Vec<f64>>,
    /// Right-hand side of the general rows.
    #[serde(rename = "h", default, skip_serializing_if = "Vec::is_empty")]
    pub h_rhs: Vec<f64>,
}

/// The user's description of the learner's constraints (the `C.toml` of `controller eval`).
///
/// ```toml
/// u_min = [-24.0]
/// u_max = [24.0]
/// M = [[1.0]]          # optional constant rows M u ≤ W
/// W = [20.0]
/// horizon = 1          # optional: the learner horizon H (the rows hold on every step)
/// [state]              # optional: G x_k ≤ g on x₁ … x_H, x = the first n features
/// A = [[1.0, 0.02], [-0.03, 0.99]]
/// B = [[0.0], [0.0006]]
/// x_min = [-0.5, -2.0]
/// x_max = [0.5, 2.0]
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConstraintSpec {
    /// Lower input bounds (m numbers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_min: Option<Vec<f64>>,
    /// Upper input bounds (m numbers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_max: Option<Vec<f64>>,
    /// Constant rows (each m numbers).
    #[serde(rename = "M", default, skip_serializing_if = "Vec::is_empty")]
    pub m_rows: Vec<Vec<f64>>,
    /// Right-hand side of the constant rows.
    #[serde(rename = "W", default, skip_serializing_if = "Vec::is_empty")]
    pub w: Vec<f64>,
    /// The learner horizon H: the decision is the first H inputs of a plan (1 when absent).
    /// Before `state`: TOML puts a table's keys after every plain key.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub horizon: usize,
    /// State constraints through the nominal model, on every predicted state x₁ … x_H.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<StateConstraintSpec>,
}

fn one() -> usize {
    1
}

fn is_one(h: &usize) -> bool {
    *h == 1
}

impl Default for ConstraintSpec {
    fn default() -> ConstraintSpec {
        ConstraintSpec { u_min: None, u_max: None, m_rows: Vec::new(), w: Vec::new(), state: None, horizon: 1 }
    }
}

/// Why a constraint file could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConstraintSpecError {
    /// The file could not be read or parsed.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What went wrong, with line and column where the parser gives them.
        message: String,
    },
    /// The description is not valid constraints.
    #[error(transparent)]
    Invalid(#[from] ConstraintError),
}

impl ConstraintSpec {
    /// Parses TOML text; `origin` names the file in messages.
    ///
    /// # Errors
    /// [`ConstraintSpecError::File`] with the parser's line and column.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<ConstraintSpec, ConstraintSpecError> {
        toml::from_str(text).map_err(|e| ConstraintSpecError::File {
            path: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })
    }

    /// Reads a TOML file.
    ///
    /// # Errors
    /// [`ConstraintSpecError::File`] naming the file.
    pub fn read_toml_file(path: &Path) -> Result<ConstraintSpec, ConstraintSpecError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConstraintSpecError::File { path: name.clone(), message: e.to_string() })?;
        ConstraintSpec::from_toml_str(&text, &name)
    }

    /// The input dimension m this description implies, if it says.
    pub fn input_dim(&self) -> Option<usize> {
        self.input_dim_source().map(|(_, m)| m)
    }

    /// Validates the description against the input dimension m and feature dimension n_s and
    /// compiles it into the learner's rows: the input box, then M u ≤ W, then the state rows.
    ///
    /// Pass `m = None` to take m from the description. State constraints read the first n
    /// features, so they need n ≤ n_s.
    ///
    /// # Errors
    /// A [`ConstraintError`] naming the field and what is wrong.
    pub fn compile(&self, m: Option<usize>, n_s: usize) -> Result<LearnerConstraints, ConstraintError> {
        let m = match (m, self.input_dim_source()) {
            (Some(m), Some((what, found))) if found != m => {
                return Err(ConstraintError::Mismatch { what, found, against: "theta (inputs m)", expected: m })
            }
            (Some(m), _) | (None, Some((_, m))) => m,
            (None, None) => return Err(ConstraintError::UnknownInputDimension),
        };
        let mut c = LearnerConstraints::with_horizon(m, n_s, self.horizon)?;
        c.add_input_box(self.u_min.as_deref(), self.u_max.as_deref())?;
        c.add_rows(&self.m_rows, &self.w)?;
        if let Some(s) = &self.state {
            c.add_state_rows(&s.a, &s.b, s.x_min.as_deref(), s.x_max.as_deref(), &s.h_rows, &s.h_rhs)?;
        }
        Ok(c)
    }

    /// The input dimension and the field it was read from.
    fn input_dim_source(&self) -> Option<(&'static str, usize)> {
        self.u_min
            .as_ref()
            .map(|v| ("u_min", v.len()))
            .or(self.u_max.as_ref().map(|v| ("u_max", v.len())))
            .or(self.m_rows.first().map(|v| ("M row 0", v.len())))
            .or(self.state.as_ref().and_then(|s| s.b.first().map(|v| ("state.B row 0", v.len()))))
    }

    /// The learner's constraints of a configured system: the plant's input box and, when the
    /// expert has a state box (`expert.x_min`/`expert.x_max`) or general state rows (output and
    /// rate bounds, [`crate::problem`]), those on the predicted states pulled back through the
    /// nominal model. The trainer's learning and the controller's policy both use this, so they
    /// agree on U(s).
    ///
    /// # Errors
    /// As [`crate::problem::state_problem`] (never for a configuration that `Config::validate`
    /// accepted).
    pub fn for_config(
        config: &crate::config::Config,
        model: &crate::plant::DiscreteModel,
    ) -> Result<ConstraintSpec, crate::config::ConfigError> {
        let rows = |m: &nalgebra::DMatrix<f64>| -> Vec<Vec<f64>> {
            (0..m.nrows()).map(|i| m.row(i).iter().copied().collect()).collect()
        };
        let mut spec = ConstraintSpec::input_box(&config.plant.u_min, &config.plant.u_max);
        spec.horizon = config.learner.horizon;
        let general = crate::problem::state_problem(config, model, "<configuration>")?;
        if config.expert.x_min.is_some() || config.expert.x_max.is_some() || !general.rows.is_empty() {
            spec.state = Some(StateConstraintSpec {
                a: rows(&model.a),
                b: rows(&model.b),
                x_min: config.expert.x_min.clone(),
                x_max: config.expert.x_max.clone(),
                h_rows: general.rows,
                h_rhs: general.rhs,
            });
        }
        Ok(spec)
    }

    /// An input box only.
    pub fn input_box(u_min: &[f64], u_max: &[f64]) -> ConstraintSpec {
        ConstraintSpec { u_min: Some(u_min.to_vec()), u_max: Some(u_max.to_vec()), ..ConstraintSpec::default() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_rows_are_pulled_back_through_the_model() {
        let text = r#"
            u_min = [-1.0]
            u_max = [1.0]
            [state]
            A = [[1.0, 0.1], [0.0, 1.0]]
            B = [[0.0], [0.5]]
            x_max = [2.0, 3.0]
        "#;
        let spec = ConstraintSpec::from_toml_str(text, "c.toml").unwrap();
        let c = spec.compile(Some(1), 6).unwrap();
        assert_eq!(c.d(), 4);
        // Row for x⁺₁ ≤ 3: B row 1 = 0.5; rhs 3 − (0·x0 + 1·x1).
        assert_eq!(c.row(3)[0], 0.5);
        let mut w = [0.0; 4];
        c.write_rhs(&[1.0, 2.0, 0.0, 0.0, 0.0, 0.0], &mut w);
        assert!((w[2] - (2.0 - (1.0 + 0.2))).abs() < 1e-15);
        assert!((w[3] - (3.0 - 2.0)).abs() < 1e-15);
    }

    #[test]
    fn errors_name_the_field() {
        let bad = ConstraintSpec { u_min: Some(vec![1.0]), u_max: Some(vec![0.0]), ..Default::default() };
        let e = bad.compile(None, 2).unwrap_err();
        assert!(e.to_string().contains("u_min[0]/u_max[0]: lower bound 1 is above upper bound 0"), "{e}");

        let bad = ConstraintSpec { m_rows: vec![vec![1.0, 2.0], vec![1.0]], w: vec![0.0, 0.0], ..Default::default() };
        let e = bad.compile(None, 2).unwrap_err();
        assert_eq!(e.to_string(), "M row 1: 1 numbers where 2 were expected");

        let bad = ConstraintSpec { m_rows: vec![vec![1.0]], w: vec![], ..Default::default() };
        let e = bad.compile(None, 2).unwrap_err();
        assert_eq!(e.to_string(), "W: 0 numbers where 1 were expected");

        let bad = ConstraintSpec { u_max: Some(vec![f64::NAN]), ..Default::default() };
        assert!(bad.compile(None, 2).unwrap_err().to_string().starts_with("u_max[0]: NaN"));

        let e = ConstraintSpec::input_box(&[0.0, 0.0], &[1.0, 1.0]).compile(Some(1), 2).unwrap_err();
        assert!(matches!(e, ConstraintError::Mismatch { found: 2, expected: 1, .. }));

        assert_eq!(ConstraintSpec::default().compile(None, 2).unwrap_err(), ConstraintError::UnknownInputDimension);
    }

    #[test]
    fn the_configured_system_gets_its_input_box_and_the_experts_state_box() {
        let mut config = crate::config::Config::default_config();
        let model = crate::plant::nominal_model(&config.plant).unwrap();
        let spec = ConstraintSpec::for_config(&config, &model).unwrap();
        assert_eq!((spec.u_min.as_deref(), spec.u_max.as_deref()), (Some(&[-24.0][..]), Some(&[24.0][..])));
        assert!(spec.state.is_none());
        config.expert.x_max = Some(vec![0.5, 2.0]);
        let spec = ConstraintSpec::for_config(&config, &model).unwrap();
        let c = spec.compile(Some(1), 6).unwrap();
        assert_eq!(c.d(), 4);
        assert!(c.depends_on_state());
    }

    #[test]
    fn unknown_toml_keys_are_refused_with_their_name() {
        let e = ConstraintSpec::from_toml_str("u_maxx = [1.0]\n", "c.toml").unwrap_err();
        let text = e.to_string();
        assert!(text.starts_with("c.toml:") && text.contains("u_maxx"), "{text}");
    }
}
