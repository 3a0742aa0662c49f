//! Barometer emulator: pressure altitude at its own rate, with a bias (an unknown offset at
//! power-up, the day's pressure against the standard atmosphere, plus a random walk: weather
//! and temperature drift), white noise (the sensor's conversion noise and the rotor wash) and
//! the quantization of its pressure output.
//!
//! Altitude is up (m): `−z` of the NED position plus the bias. The emulator never knows the
//! estimator's conventions beyond that.

use crate::noise::{quantize, Stream};
use crate::truth::TrueKinematics;
use control_core::estimator::config::BaroNoise;
use control_core::estimator::BaroReading;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaroConfig {
    /// Output rate (Hz).
    pub rate_hz: f64,
    /// White altitude noise (m, 1σ).
    pub noise_std_m: f64,
    /// 1σ of the bias at power-up (m).
    pub initial_bias_std_m: f64,
    /// Random walk of the bias (m/√s).
    pub bias_walk_m_per_sqrt_s: f64,
    /// Quantization of the altitude (m), 0 = off.
    pub lsb_m: f64,
}

impl BaroConfig {
    /// MS5611 / BMP388 class on a multicopter: 50 Hz (the MS5611's two 9 ms conversions at
    /// OSR 4096), 0.10 m white (its 0.012 mbar RMS at that OSR; rotor wash adds as much at
    /// hover), 1 Pa output resolution (0.084 m at sea level), a power-up offset of 10 m 1σ
    /// (the day's sea-level pressure) and a drift of 0.02 m/√s (0.18 m over the 80 s
    /// mission, 1.2 m over an hour: a weather front's 1 hPa/h is 8 m/h).
    pub fn consumer() -> Self {
        Self {
            rate_hz: 50.0,
            noise_std_m: 0.10,
            initial_bias_std_m: 10.0,
            bias_walk_m_per_sqrt_s: 0.02,
            lsb_m: 0.084,
        }
    }

    /// What the estimator should assume (its data sheet): the white noise with the
    /// quantization's share (lsb/√12) added, floored at 1 cm.
    pub fn noise_sheet(&self) -> BaroNoise {
        let q = self.lsb_m / 12f64.sqrt();
        BaroNoise {
            noise_std: (self.noise_std_m.powi(2) + q * q).sqrt().max(0.01),
            bias_walk: self.bias_walk_m_per_sqrt_s.max(1e-4),
        }
    }
}

#[derive(Debug, Clone)]
pub struct BaroEmulator {
    cfg: BaroConfig,
    bias: f64,
    bias_time: f64,
    white: Stream,
    walk: Stream,
    pub produced: u64,
}

impl BaroEmulator {
    pub fn new(cfg: BaroConfig, seed: u64) -> Self {
        let mut init = Stream::new(seed, 400);
        Self {
            bias: init.normal() * cfg.initial_bias_std_m,
            bias_time: 0.0,
            white: Stream::new(seed, 401),
            walk: Stream::new(seed, 402),
            produced: 0,
            cfg,
        }
    }

    pub fn config(&self) -> &BaroConfig {
        &self.cfg
    }

    /// The bias now (m, up), for estimation reports.
    pub fn bias(&self) -> f64 {
        self.bias
    }

    /// A sample at `t` of the true kinematics.
    pub fn sample(&mut self, t: f64, k: &TrueKinematics) -> BaroReading {
        let dt = (t - self.bias_time).max(0.0);
        self.bias_time = t;
        self.bias += self.walk.normal() * self.cfg.bias_walk_m_per_sqrt_s * dt.sqrt();
        let white = self.white.normal() * self.cfg.noise_std_m;
        self.produced += 1;
        BaroReading {
            stamp: t,
            altitude: quantize(-k.position[2] + self.bias + white, self.cfg.lsb_m),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn at(z: f64) -> TrueKinematics {
        TrueKinematics {
            position: Vector3::new(0.0, 0.0, z),
            ..TrueKinematics::default()
        }
    }

    #[test]
    fn noise_drift_and_quantization_are_as_configured() {
        let cfg = BaroConfig {
            lsb_m: 0.0,
            ..BaroConfig::consumer()
        };
        // White noise: the spread of the step-to-step differences is √2 σ (plus the walk's
        // tiny share, 0.02·√0.02 m).
        let mut b = BaroEmulator::new(cfg, 5);
        let n = 50_000;
        let mut prev = b.sample(0.0, &at(-10.0)).altitude;
        let mut s2 = 0.0;
        for k in 1..=n {
            let a = b.sample(k as f64 * 0.02, &at(-10.0)).altitude;
            s2 += (a - prev).powi(2);
            prev = a;
        }
        let sigma = (s2 / n as f64 / 2.0).sqrt();
        assert!((sigma - 0.10).abs() < 0.003, "white σ {sigma}");
        // Drift: over many seeds the bias change over 100 s has σ = 0.02·√100 = 0.2 m.
        let seeds = 400;
        let mut d2 = 0.0;
        for seed in 0..seeds {
            let mut b = BaroEmulator::new(cfg, seed);
            let b0 = b.bias();
            for k in 1..=100 {
                b.sample(k as f64, &at(0.0));
            }
            d2 += (b.bias() - b0).powi(2);
        }
        let walk = (d2 / seeds as f64).sqrt();
        assert!((walk - 0.2).abs() < 0.02, "drift σ over 100 s {walk}");
        // Quantization: every output is a multiple of the LSB.
        let mut q = BaroEmulator::new(BaroConfig::consumer(), 1);
        for k in 0..100 {
            let a = q.sample(k as f64 * 0.02, &at(-3.3)).altitude;
            let m = a / 0.084;
            assert!((m - m.round()).abs() < 1e-9, "{a}");
        }
    }

    #[test]
    fn altitude_is_up_and_offset_by_the_bias() {
        let cfg = BaroConfig {
            noise_std_m: 0.0,
            bias_walk_m_per_sqrt_s: 0.0,
            lsb_m: 0.0,
            ..BaroConfig::consumer()
        };
        let mut b = BaroEmulator::new(cfg, 9);
        let r = b.sample(1.0, &at(-25.0));
        assert_eq!(r.altitude, 25.0 + b.bias());
        assert!(b.bias() != 0.0);
    }
}
