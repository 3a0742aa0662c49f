//! The one configuration error every layer reports: which field, what value, why, and what is
//! allowed. A crate of its own so the control core, the runtime, the plant and the sensors share
//! it without depending on each other.

use thiserror::Error;

/// A refused configuration value.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("{field} = {value}: {reason} (allowed: {allowed})")]
pub struct ConfigError {
    pub field: String,
    pub value: String,
    pub reason: String,
    pub allowed: String,
}

impl ConfigError {
    pub fn new(
        field: impl Into<String>,
        value: impl std::fmt::Display,
        reason: impl Into<String>,
        allowed: impl Into<String>,
    ) -> Self {
        Self {
            field: field.into(),
            value: value.to_string(),
            reason: reason.into(),
            allowed: allowed.into(),
        }
    }
}
