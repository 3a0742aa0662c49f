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
            value: readable(value.to_string()),
            reason: reason.into(),
            allowed: allowed.into(),
        }
    }
}
/// A number whose decimal form is too long to read (`1e300` is written with 300 zeros) in
/// exponent form where that is shorter; anything else as it is.
fn readable(value: String) -> String {
    match value.parse::<f64>() {
        Ok(x) if value.len() > 16 && x.is_finite() => {
            let e = format!("{x:e}");
            if e.len() < value.len() {
                e
            } else {
                value
            }
        }
        _ => value,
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

/// The finest plant step accepted (s). RK4 on this vehicle is exact to rounding well above it
/// (the fastest dynamics, a 10 ms motor lag, are 1000 steps long), and below it an 80 s flight
/// takes minutes of integration for nothing.
pub const MIN_PLANT_STEP_S: f64 = 1e-5;

/// The plant step every process and lockstep integrate with: `1e-5 <= step_s <= 0.1` s.
pub fn check_plant_step(step_s: f64) -> Result<(), ConfigError> {
    if (MIN_PLANT_STEP_S..=0.1).contains(&step_s) {
        Ok(())
    } else {
        Err(ConfigError::new(
            "plant.step_s",
            step_s,
            "out of range",
            "1e-5 <= step_s <= 0.1 s",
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refused_number_is_written_readably() {
        let e = check_range("vehicle.iy", 1e300, 0.0, 1000.0, true).expect_err("refused");
        assert_eq!(e.value, "1e300");
        assert_eq!(
            e.to_string(),
            "vehicle.iy = 1e300: out of range (allowed: 0 < vehicle.iy <= 1000)"
        );
        let e = check_range("x", 1e-300, 1.0, 2.0, false).expect_err("refused");
        assert_eq!(e.value, "1e-300");
        assert_eq!(ConfigError::new("x", 0.0073, "r", "a").value, "0.0073");
        assert_eq!(ConfigError::new("x", "fast", "r", "a").value, "fast");
        assert_eq!(ConfigError::new("x", f64::NAN, "r", "a").value, "NaN");
        // A long mantissa stays as it is (its exponent form is no shorter).
        assert_eq!(
            ConfigError::new("x", 1.0541843789978678, "r", "a").value,
            "1.0541843789978678"
        );
    }

    #[test]
    fn a_plant_step_finer_than_makes_sense_is_refused() {
        assert!(check_plant_step(0.001).is_ok() && check_plant_step(1e-5).is_ok());
        let e = check_plant_step(1e-7).expect_err("refused");
        assert_eq!(
            e.to_string(),
            "plant.step_s = 0.0000001: out of range (allowed: 1e-5 <= step_s <= 0.1 s)"
        );
    }
}
