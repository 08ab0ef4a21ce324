//! A scenario: a configuration validated once, with everything the processes build from it —
//! the nominal model, the reference, the feature dimension and the learner's constraints —
//! built once, by [`Scenario::build`].
//!
//! Every binary loads its configuration through here, applying its command-line overrides to
//! the parsed [`Config`] first ([`Scenario::load_with`]), so a flag and its configuration key
//! are checked by the same code with the same bounds and the same message.

use crate::config::{Config, ConfigError};
use crate::constraints::ConstraintSpec;
use crate::plant::DiscreteModel;
use crate::reference::Reference;
use learner::LearnerConstraints;
use std::path::Path;

/// A validated configuration and what is built from it.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The configuration, CLI overrides included, validated.
    pub config: Config,
    /// The name its errors give: the file, or `<embedded default config>`.
    pub origin: String,
    /// The nominal discrete model x⁺ = A x + B u, y = C x at the sample period.
    pub model: DiscreteModel,
    /// The reference r(t).
    pub reference: Reference,
    /// The feature dimension n_s = 3n of s = [x; x − x_r; x_r].
    pub n_s: usize,
    /// The learner's constraints as the user's description (input box, state rows).
    pub constraint_spec: ConstraintSpec,
    /// The same, compiled into the learner's M u ≤ W(s).
    pub constraints: LearnerConstraints,
}

impl Scenario {
    /// Validates `config` (once) and builds the model, the reference and the constraints.
    ///
    /// # Errors
    /// [`ConfigError`] naming `origin`, the field and the value.
    pub fn build(config: Config, origin: &str) -> Result<Scenario, ConfigError> {
        let (model, reference) = config.check(origin)?;
        let n_s = learner::features::feature_dim(model.n());
        let constraint_spec = ConstraintSpec::for_config(&config, &model)?;
        let constraints = constraint_spec.compile(Some(model.m()), n_s).map_err(|e| ConfigError::Invalid {
            path: origin.to_string(),
            // Too many rows at a horizon above 1 is the horizon's doing: H copies of each row.
            field: match e {
                learner::ConstraintError::Capacity { .. } if config.learner.horizon > 1 => "learner.horizon",
                _ => "expert.x_min/expert.x_max",
            }
            .to_string(),
            message: format!("the learner's constraints: {e}"),
        })?;
        Ok(Scenario { config, origin: origin.to_string(), model, reference, n_s, constraint_spec, constraints })
    }

    /// Reads the file (merged over the embedded default; the default when `path` is `None`)
    /// and builds the scenario.
    ///
    /// # Errors
    /// As [`Config::read`] and [`Scenario::build`].
    pub fn load(path: Option<&Path>) -> Result<Scenario, ConfigError> {
        Scenario::load_with(path, |_| {})
    }

    /// [`Scenario::load`], with command-line overrides applied to the parsed configuration
    /// before its one validation: a flag is held to its key's bounds, and a value the key's
    /// check refuses is reported as [`ConfigError::Flag`], naming the flag and the key.
    ///
    /// # Errors
    /// As [`Scenario::load`].
    pub fn load_with(path: Option<&Path>, overrides: impl FnOnce(&mut Overrides)) -> Result<Scenario, ConfigError> {
        let (config, origin) = Config::read(path)?;
        let mut o = Overrides { config, set: Vec::new() };
        overrides(&mut o);
        let Overrides { config, set } = o;
        Scenario::build(config, &origin).map_err(|e| match e {
            ConfigError::Invalid { path, field, message } => match set.iter().find(|(_, key)| *key == field) {
                Some((flag, _)) => ConfigError::Flag { flag: flag.to_string(), path, field, message },
                None => ConfigError::Invalid { path, field, message },
            },
            other => other,
        })
    }

    /// The number of states n.
    pub fn n(&self) -> usize {
        self.model.n()
    }

    /// The number of inputs m.
    pub fn m(&self) -> usize {
        self.model.m()
    }
}

/// The command-line flags a binary applies over the configuration, each with the key it sets.
#[derive(Debug)]
pub struct Overrides {
    config: Config,
    set: Vec<(&'static str, &'static str)>,
}

impl Overrides {
    /// If the flag was given, sets its key with `apply`; a refused value will name `flag` and
    /// `key` (the dotted field name the configuration's check reports, `run.rate_hz`).
    pub fn set<T>(
        &mut self,
        flag: &'static str,
        key: &'static str,
        value: Option<T>,
        apply: impl FnOnce(&mut Config, T),
    ) {
        if let Some(v) = value {
            apply(&mut self.config, v);
            self.set.push((flag, key));
        }
    }

    /// The configuration as overridden so far.
    pub fn config(&self) -> &Config {
        &self.config
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_scenario_is_the_helicopter_with_its_input_box() {
        let s = Scenario::load(None).unwrap();
        assert_eq!((s.n(), s.m(), s.n_s), (2, 1, 6));
        assert_eq!(s.origin, crate::config::DEFAULT_ORIGIN);
        assert_eq!(s.constraints.d(), 2, "u_min ≤ u ≤ u_max, one row each");
        assert_eq!(s.model, crate::plant::nominal_model(&s.config.plant).unwrap());
    }

    #[test]
    fn a_flag_is_held_to_its_keys_bounds_and_named_with_the_key() {
        let err = Scenario::load_with(None, |o| o.set("--rate", "run.rate_hz", Some(-5.0), |c, v| c.run.rate_hz = v))
            .unwrap_err();
        let key_err = Config::from_toml_str("[run]\nrate_hz = -5.0\n", "mine.toml").unwrap_err();
        let (ConfigError::Flag { flag, field, message, .. }, ConfigError::Invalid { message: key_message, .. }) =
            (&err, &key_err)
        else {
            panic!("{err:?} / {key_err:?}")
        };
        assert_eq!((flag.as_str(), field.as_str()), ("--rate", "run.rate_hz"));
        assert_eq!(message, key_message, "the flag and the key are refused in the same words");
        assert!(err.to_string().starts_with("--rate: "), "{err}");
        let ok = Scenario::load_with(None, |o| o.set("--rate", "run.rate_hz", Some(250.0), |c, v| c.run.rate_hz = v))
            .unwrap();
        assert_eq!(ok.config.run.rate_hz, 250.0);
    }

    #[test]
    fn a_flag_not_given_leaves_the_key_and_its_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mine.toml");
        std::fs::write(&path, "[run]\nrate_hz = -5.0\n").unwrap();
        let err =
            Scenario::load_with(Some(&path), |o| o.set("--rate", "run.rate_hz", None::<f64>, |c, v| c.run.rate_hz = v))
                .unwrap_err();
        assert!(matches!(&err, ConfigError::Invalid { field, .. } if field == "run.rate_hz"), "{err:?}");
        assert!(err.to_string().contains("mine.toml"), "{err}");
    }

    #[test]
    fn a_file_that_fails_validation_is_named_and_nothing_is_built() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, "[plant]\nsample_period = -1.0\n").unwrap();
        let err = Scenario::load(Some(&path)).unwrap_err().to_string();
        assert!(err.contains("bad.toml") && err.contains("plant.sample_period"), "{err}");
    }
}
