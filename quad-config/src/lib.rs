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
/// `v` within `lo < v <= hi` (`lo_open`) or `lo <= v <= hi`, else refused naming `field`: the
/// one range check of every section.
pub fn check_range(
    field: &str,
    v: f64,
    lo: f64,
    hi: f64,
    lo_open: bool,
) -> Result<(), ConfigError> {
    let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
    if ok {
        Ok(())
    } else {
        let op = if lo_open { "<" } else { "<=" };
        Err(ConfigError::new(
            field,
            v,
            "out of range",
            format!("{lo} {op} {field} <= {hi}"),
        ))
    }
}

/// The plant step every process and lockstep integrate with: `0 < step_s <= 0.1` s.
pub fn check_plant_step(step_s: f64) -> Result<(), ConfigError> {
    if step_s.is_finite() && step_s > 0.0 && step_s <= 0.1 {
        Ok(())
    } else {
        Err(ConfigError::new(
            "plant.step_s",
            step_s,
            "out of range",
            "0 < step_s <= 0.1",
        ))
    }
}

/// Plant steps in one `period` of `step` seconds, refused (naming `field`) unless a whole
/// number >= 1: every process and the lockstep loop cut time into the same plant steps.
pub fn steps_per(period: f64, step: f64, field: &str) -> Result<u64, ConfigError> {
    let n = period / step;
    if !(n.is_finite() && (n - n.round()).abs() <= 1e-6 && n.round() >= 1.0) {
        return Err(ConfigError::new(
            field,
            period,
            format!("must be a whole number of plant steps ({step} s)"),
            "period = n * plant.step_s",
        ));
    }
    Ok(n.round() as u64)
}
