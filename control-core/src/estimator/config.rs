//! Estimator tuning: the sensor noise the filters assume, correction gains and health limits.

use crate::config::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Use the GPS stamp (time of validity) to correct against the past estimate; off = treat
    /// every GPS sample as valid when it arrives.
    pub latency_compensation: bool,
    /// `position_valid` drops when no GPS sample was accepted for this long (s).
    pub gps_timeout_s: f64,
    /// Tilt correction gain from the accelerometer (rad/s per unit normalized error).
    pub tilt_gain: f64,
    /// Heading correction gain from the magnetometer (rad/s per rad).
    pub yaw_gain: f64,
    /// Gyro-bias integral gain (1/s per unit error).
    pub gyro_bias_gain: f64,
    /// Accelerometer white-noise density the observer assumes (m/s²/√Hz), with margin for
    /// attitude errors.
    pub accel_noise_density: f64,
    /// NED acceleration-bias random walk the observer assumes (m/s²/√s).
    pub accel_bias_walk: f64,
    /// GPS noise the observer assumes (1σ): horizontal and vertical position (m), velocity
    /// (m/s). Omitted: taken from the receiver's data sheet, i.e. the scenario's GPS config.
    pub gps_position_std_h: Option<f64>,
    pub gps_position_std_v: Option<f64>,
    pub gps_velocity_std: Option<f64>,
    /// A GPS sample whose normalized innovation exceeds this many σ on any axis is rejected.
    pub innovation_gate_sigma: f64,
    /// Corrections are spread over the following steps with this time constant (s) ...
    pub spread_time_constant_s: f64,
    /// ... and never move the output faster than this (m/s for position, m/s² for velocity).
    pub spread_max_position_rate: f64,
    pub spread_max_velocity_rate: f64,
    /// Acceleration the vehicle may have had, unseen, during an IMU outage (m/s², 1σ,
    /// constant over the gap): the observer's uncertainty grows by it across the outage
    /// (σ_v = a·gap), so fixes after it pass the gate.
    pub outage_accel_std: f64,
    /// Barometer samples older than this (s) no longer aid the vertical: GPS fixes get their
    /// unaided weight back.
    pub baro_timeout_s: f64,
    /// The barometer is zeroed on the mean of its first this many samples (0.5 s at 50 Hz:
    /// its 0.1 m noise averaged to 2 cm), before the vehicle has moved.
    pub baro_zeroing_samples: u32,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            latency_compensation: true,
            gps_timeout_s: 0.5,
            tilt_gain: 1.0,
            yaw_gain: 1.0,
            gyro_bias_gain: 0.3,
            accel_noise_density: 0.02,
            accel_bias_walk: 0.005,
            gps_position_std_h: None,
            gps_position_std_v: None,
            gps_velocity_std: None,
            innovation_gate_sigma: 6.0,
            spread_time_constant_s: 0.1,
            spread_max_position_rate: 0.2,
            spread_max_velocity_rate: 3.0,
            outage_accel_std: 3.0,
            baro_timeout_s: 0.5,
            baro_zeroing_samples: 25,
        }
    }
}

fn check(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::new(
            format!("estimator.{field}"),
            v,
            "out of range",
            format!("{lo} < {field} <= {hi}"),
        ))
    }
}

/// The GPS noise a receiver's data sheet gives: what the observer assumes unless told otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsNoise {
    pub position_std_h: f64,
    pub position_std_v: f64,
    pub velocity_std: f64,
    /// The vertical position noise to assume when a barometer aids the vertical: the
    /// receiver's slow error weighted by its correlation time (see `sensors::GpsConfig`).
    pub position_std_v_aided: f64,
}

/// A barometer's data sheet: what the observer assumes of it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaroNoise {
    /// White altitude noise (m, 1σ).
    pub noise_std: f64,
    /// Bias random walk (m/√s).
    pub bias_walk: f64,
}

impl EstimatorConfig {
    /// Explicit values win over the data sheet.
    pub fn gps_noise(&self, sheet: &GpsNoise) -> GpsNoise {
        GpsNoise {
            position_std_h: self.gps_position_std_h.unwrap_or(sheet.position_std_h),
            position_std_v: self.gps_position_std_v.unwrap_or(sheet.position_std_v),
            velocity_std: self.gps_velocity_std.unwrap_or(sheet.velocity_std),
            position_std_v_aided: sheet.position_std_v_aided,
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        check("gps_timeout_s", self.gps_timeout_s, 0.0, 3600.0)?;
        check("tilt_gain", self.tilt_gain, 0.0, 100.0)?;
        check("yaw_gain", self.yaw_gain, 0.0, 100.0)?;
        check("gyro_bias_gain", self.gyro_bias_gain, 0.0, 10.0)?;
        check("accel_noise_density", self.accel_noise_density, 0.0, 100.0)?;
        check("accel_bias_walk", self.accel_bias_walk, 0.0, 100.0)?;
        for (name, v, max) in [
            ("gps_position_std_h", self.gps_position_std_h, 1000.0),
            ("gps_position_std_v", self.gps_position_std_v, 1000.0),
            ("gps_velocity_std", self.gps_velocity_std, 100.0),
        ] {
            if let Some(v) = v {
                check(name, v, 0.0, max)?;
            }
        }
        check(
            "innovation_gate_sigma",
            self.innovation_gate_sigma,
            0.0,
            1e6,
        )?;
        check(
            "spread_time_constant_s",
            self.spread_time_constant_s,
            0.0,
            10.0,
        )?;
        check(
            "spread_max_position_rate",
            self.spread_max_position_rate,
            0.0,
            1e3,
        )?;
        check(
            "spread_max_velocity_rate",
            self.spread_max_velocity_rate,
            0.0,
            1e4,
        )?;
        check("outage_accel_std", self.outage_accel_std, 0.0, 1e3)?;
        check("baro_timeout_s", self.baro_timeout_s, 0.0, 3600.0)?;
        if !(1..=100_000).contains(&self.baro_zeroing_samples) {
            return Err(ConfigError::new(
                "estimator.baro_zeroing_samples",
                self.baro_zeroing_samples,
                "out of range",
                "1 <= baro_zeroing_samples <= 100000",
            ));
        }
        Ok(())
    }
}
