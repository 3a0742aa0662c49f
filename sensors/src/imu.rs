//! IMU emulator: gyro, accelerometer (specific force, body frame) and magnetometer, each with
//! white noise (given as a density), a bias with random walk, a scale-factor error,
//! quantization and range clipping. Defaults are an MPU-6050-class part.

use crate::noise::{quantize3, Stream};
use crate::truth::TrueKinematics;
use control_core::model::rotation;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// One inertial channel (gyro, accelerometer or magnetometer).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelConfig {
    /// White-noise density N (unit/√Hz); per sample σ_d = N·√f_s.
    pub noise_density: f64,
    /// Standard deviation of the turn-on bias (unit), drawn once per run.
    pub bias_initial_std: f64,
    /// Bias random-walk density (unit/s/√Hz): the bias moves by this·√Δt per step.
    pub bias_random_walk: f64,
    /// Scale-factor error (fraction, e.g. 0.01 = 1 %), applied per axis as 1 + this.
    pub scale_factor: f64,
    /// Quantization step (unit), 0 = off.
    pub lsb: f64,
    /// Measurement range ± (unit); samples are clipped to it.
    pub range: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    /// Sample rate (Hz), 100 by default (the controller's), up to 1000.
    pub rate_hz: f64,
    pub gyro: ChannelConfig,
    pub accel: ChannelConfig,
    pub mag: ChannelConfig,
    /// Earth magnetic field in NED, normalized (|m| = 1): the yaw reference.
    pub mag_field_ned: [f64; 3],
}

impl ImuConfig {
    /// MPU-6050-class gyro and accelerometer (±2000 °/s, ±4 g, 16 bit) with a calibrated
    /// turn-on bias, plus a normalized magnetometer (inclination 60°).
    pub fn mpu6050() -> Self {
        let deg = std::f64::consts::PI / 180.0;
        let g = 9.80665;
        let incl = 60.0 * deg;
        Self {
            rate_hz: 100.0,
            gyro: ChannelConfig {
                noise_density: 8.7e-5,
                bias_initial_std: 1e-3,
                bias_random_walk: 1e-5,
                scale_factor: 0.0,
                lsb: 4000.0 * deg / 65536.0,
                range: 2000.0 * deg,
            },
            accel: ChannelConfig {
                noise_density: 3.9e-3,
                bias_initial_std: 0.02,
                bias_random_walk: 1e-4,
                scale_factor: 0.0,
                lsb: 8.0 * g / 65536.0,
                range: 4.0 * g,
            },
            mag: ChannelConfig {
                noise_density: 5e-4,
                bias_initial_std: 0.0,
                bias_random_walk: 0.0,
                scale_factor: 0.0,
                lsb: 1.0 / 4096.0,
                range: 4.0,
            },
            mag_field_ned: [incl.cos(), 0.0, incl.sin()],
        }
    }
}

/// One IMU sample: the estimator's reading type (stamp = time of validity).
pub type ImuSample = control_core::estimator::ImuReading;

#[derive(Debug, Clone)]
struct Channel {
    cfg: ChannelConfig,
    bias: Vector3<f64>,
    white: Stream,
    walk: Stream,
}

impl Channel {
    fn new(cfg: ChannelConfig, seed: u64, base_stream: u64) -> Self {
        let mut init = Stream::new(seed, base_stream);
        let bias = init.normal3() * cfg.bias_initial_std;
        Self {
            cfg,
            bias,
            white: Stream::new(seed, base_stream + 1),
            walk: Stream::new(seed, base_stream + 2),
        }
    }

    fn measure(&mut self, truth: &Vector3<f64>, dt: f64, rate_hz: f64) -> Vector3<f64> {
        self.bias += self.walk.normal3() * (self.cfg.bias_random_walk * dt.sqrt());
        let sigma = self.cfg.noise_density * rate_hz.sqrt();
        let v = truth * (1.0 + self.cfg.scale_factor) + self.bias + self.white.normal3() * sigma;
        let r = self.cfg.range;
        quantize3(&v.map(|x| x.clamp(-r, r)), self.cfg.lsb)
    }
}

#[derive(Debug, Clone)]
pub struct ImuEmulator {
    cfg: ImuConfig,
    gravity: f64,
    gyro: Channel,
    accel: Channel,
    mag: Channel,
    last_stamp: Option<f64>,
}

impl ImuEmulator {
    pub fn new(cfg: ImuConfig, gravity: f64, seed: u64) -> Self {
        Self {
            gyro: Channel::new(cfg.gyro, seed, 100),
            accel: Channel::new(cfg.accel, seed, 110),
            mag: Channel::new(cfg.mag, seed, 120),
            cfg,
            gravity,
            last_stamp: None,
        }
    }

    pub fn config(&self) -> &ImuConfig {
        &self.cfg
    }

    pub fn period(&self) -> f64 {
        1.0 / self.cfg.rate_hz
    }

    /// Current biases (gyro, accelerometer), for estimation-error reports.
    pub fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.gyro.bias, self.accel.bias)
    }

    /// Samples the truth at time `t`.
    pub fn sample(&mut self, t: f64, k: &TrueKinematics) -> ImuSample {
        let dt = self
            .last_stamp
            .map_or(self.period(), |t0| (t - t0).max(0.0));
        self.last_stamp = Some(t);
        let r = rotation(&k.euler);
        let rt = r.transpose();
        let f_b = rt * (k.acceleration - Vector3::new(0.0, 0.0, self.gravity));
        let m_ned = Vector3::from_column_slice(&self.cfg.mag_field_ned);
        let hz = self.cfg.rate_hz;
        ImuSample {
            stamp: t,
            gyro: self.gyro.measure(&k.rates, dt, hz),
            accel: self.accel.measure(&f_b, dt, hz),
            mag: self.mag.measure(&(rt * m_ned), dt, hz),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn still() -> TrueKinematics {
        TrueKinematics {
            acceleration: Vector3::zeros(),
            ..Default::default()
        }
    }

    #[test]
    fn at_rest_measures_minus_gravity_and_zero_rate() {
        let mut cfg = ImuConfig::mpu6050();
        cfg.gyro.bias_initial_std = 0.0;
        cfg.accel.bias_initial_std = 0.0;
        let mut imu = ImuEmulator::new(cfg, 9.81, 1);
        let n = 2000;
        let mut acc = Vector3::zeros();
        let mut gyr = Vector3::zeros();
        for k in 0..n {
            let s = imu.sample(k as f64 * 0.01, &still());
            acc += s.accel;
            gyr += s.gyro;
        }
        acc /= n as f64;
        gyr /= n as f64;
        assert!((acc - Vector3::new(0.0, 0.0, -9.81)).norm() < 0.01, "{acc}");
        assert!(gyr.norm() < 1e-3, "{gyr}");
    }

    #[test]
    fn clips_to_range() {
        let mut imu = ImuEmulator::new(ImuConfig::mpu6050(), 9.81, 1);
        let mut k = still();
        k.rates = Vector3::new(100.0, 0.0, 0.0);
        let s = imu.sample(0.0, &k);
        assert!(s.gyro[0] <= 2000.0f64.to_radians() + 1e-9);
    }
}
