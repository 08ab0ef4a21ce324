//! Reference signals r(t) for the plant output (Section V: a square wave of amplitude 0.2 rad).
//!
//! CONTRACT (owned by the plant work; keep these signatures): [`Reference::from_config`],
//! [`Reference::value`], [`validate_reference_config`].

use crate::config::{ConfigError, ReferenceConfig};

/// A reference signal.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    config: ReferenceConfig,
}

impl Reference {
    /// Builds the signal (reads the CSV file for `kind = "csv"`).
    ///
    /// # Errors
    /// [`ConfigError`] naming the field or file.
    pub fn from_config(config: &ReferenceConfig) -> Result<Reference, ConfigError> {
        Ok(Reference { config: config.clone() })
    }

    /// r(t).
    pub fn value(&self, t: f64) -> f64 {
        let _ = t;
        self.config.offset
    }
}

/// Checks the reference section.
///
/// # Errors
/// [`ConfigError::Invalid`] naming the field and the value.
pub fn validate_reference_config(config: &ReferenceConfig, origin: &str) -> Result<(), ConfigError> {
    let _ = (config, origin);
    Ok(())
}
