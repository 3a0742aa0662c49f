//! The true kinematics the emulators sample, and the simplest measurement: the true state
//! sampled at the control rate with optional white noise and quantization per signal (the
//! lockstep reproduction's `--sensors truth`).

use crate::noise::NoisyChannel;
use control_core::Measurement;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// What the plant really does at an instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrueKinematics {
    /// NED position (m), velocity (m/s) and acceleration (m/s²).
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub acceleration: Vector3<f64>,
    /// Roll, pitch, yaw (rad) and body rates (rad/s).
    pub euler: Vector3<f64>,
    pub rates: Vector3<f64>,
}

/// White noise (standard deviation) and quantization step per measured signal, 0 = off.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeasurementConfig {
    pub position_noise_std: f64,
    pub velocity_noise_std: f64,
    pub attitude_noise_std: f64,
    pub rate_noise_std: f64,
    pub position_lsb: f64,
    pub velocity_lsb: f64,
    pub attitude_lsb: f64,
    pub rate_lsb: f64,
}

#[derive(Debug, Clone)]
pub struct TruthSampler {
    position: NoisyChannel,
    velocity: NoisyChannel,
    attitude: NoisyChannel,
    rates: NoisyChannel,
}

impl TruthSampler {
    pub fn new(cfg: &MeasurementConfig, seed: u64) -> Self {
        Self {
            position: NoisyChannel::new(seed, 1, cfg.position_noise_std, cfg.position_lsb),
            velocity: NoisyChannel::new(seed, 2, cfg.velocity_noise_std, cfg.velocity_lsb),
            attitude: NoisyChannel::new(seed, 3, cfg.attitude_noise_std, cfg.attitude_lsb),
            rates: NoisyChannel::new(seed, 4, cfg.rate_noise_std, cfg.rate_lsb),
        }
    }

    pub fn sample(&mut self, k: &TrueKinematics) -> Measurement {
        Measurement {
            position: self.position.apply(&k.position),
            velocity: self.velocity.apply(&k.velocity),
            euler: self.attitude.apply(&k.euler),
            rates: self.rates.apply(&k.rates),
            acceleration: k.acceleration,
        }
    }
}
