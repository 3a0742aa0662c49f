//! INDI's tuning: the outer (acceleration) and inner (angular acceleration) loop gains, the
//! synchronized low-pass applied to the measured accelerations and to the actuator state, and
//! the actuator model the increments are taken against.

use crate::config::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IndiConfig {
    /// Position loop: natural frequency (rad/s) and damping of the PD on position and
    /// velocity that sets the reference acceleration (the incremental law needs no
    /// integrator: disturbances are in the measured acceleration).
    pub position_omega: f64,
    pub position_zeta: f64,
    /// Attitude loop: rate reference = `attitude_gain` · quaternion error (1/s) …
    pub attitude_gain: f64,
    /// … and angular-acceleration reference = `rate_gain` · rate error (1/s).
    pub rate_gain: f64,
    /// Cut-off (Hz) of the second-order Butterworth low-pass applied alike to the gyro
    /// (before differentiating it), to the accelerometer and to the modelled actuator state.
    pub filter_cutoff_hz: f64,
    /// Time constant (s) of the first-order actuator model (0: the command acts at once, as
    /// on the paper's vehicle).
    pub actuator_tau_s: f64,
    /// Tilt limit of the thrust vector (deg).
    pub tilt_max_deg: f64,
}

impl Default for IndiConfig {
    fn default() -> Self {
        Self {
            position_omega: 2.5,
            position_zeta: 1.0,
            attitude_gain: 8.0,
            rate_gain: 25.0,
            filter_cutoff_hz: 15.0,
            actuator_tau_s: 0.0,
            tilt_max_deg: 45.0,
        }
    }
}

fn check(field: &str, v: f64, lo: f64, hi: f64, lo_open: bool) -> Result<(), ConfigError> {
    quad_config::check_range(&format!("controller.indi.{field}"), v, lo, hi, lo_open)
}

impl IndiConfig {
    /// Every field against its range; the filter must stay below the Nyquist frequency of the
    /// control rate `rate_hz`.
    pub fn validate(&self, rate_hz: f64) -> Result<(), ConfigError> {
        check("position_omega", self.position_omega, 0.0, 100.0, true)?;
        check("position_zeta", self.position_zeta, 0.0, 10.0, true)?;
        check("attitude_gain", self.attitude_gain, 0.0, 1000.0, true)?;
        check("rate_gain", self.rate_gain, 0.0, 10_000.0, true)?;
        check(
            "filter_cutoff_hz",
            self.filter_cutoff_hz,
            0.0,
            0.45 * rate_hz,
            true,
        )
        .map_err(|mut e| {
            // The bound comes from another field: name it.
            e.allowed += &format!(" (0.45 × controller.rate_hz = {rate_hz} Hz)");
            e
        })?;
        check("actuator_tau_s", self.actuator_tau_s, 0.0, 1.0, false)?;
        check("tilt_max_deg", self.tilt_max_deg, 0.0, 89.0, true)?;
        Ok(())
    }
}
