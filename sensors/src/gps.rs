//! GPS emulator: NED position and velocity at a nominal rate with random inter-arrival times
//! (uniform ±jitter around the period), a measurement latency (the stamp is the time of
//! validity; the sample is delivered later), white noise plus a slowly varying Gauss–Markov
//! position error, quantization, random dropouts and scheduled outages.

use crate::noise::{quantize3, Stream};
use crate::truth::TrueKinematics;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpsConfig {
    /// Nominal sample period (s).
    pub period_s: f64,
    /// Inter-arrival times are period ± U(−jitter, jitter) (s).
    pub jitter_s: f64,
    /// Time from validity to delivery (s).
    pub latency_s: f64,
    /// White position noise, horizontal and vertical (m, 1σ).
    pub position_std_h: f64,
    pub position_std_v: f64,
    /// Stationary 1σ of the first-order Gauss–Markov position error (m) and its time constant.
    pub gauss_markov_std_h: f64,
    pub gauss_markov_std_v: f64,
    pub gauss_markov_tau_s: f64,
    /// White velocity noise (m/s, 1σ).
    pub velocity_std: f64,
    /// Quantization of position (m) and velocity (m/s), 0 = off.
    pub position_lsb: f64,
    pub velocity_lsb: f64,
    /// Probability that a sample is lost.
    pub dropout_probability: f64,
    /// Scheduled outages `[start, end)` (s): no samples are valid inside them.
    #[serde(default)]
    pub outages: Vec<[f64; 2]>,
}

impl GpsConfig {
    /// Ideal-ish receiver of the paper's HIL set-up: 2 cm / 2 cm/s white, no latency, ±20 ms.
    pub fn paper() -> Self {
        Self {
            period_s: 0.1,
            jitter_s: 0.02,
            latency_s: 0.0,
            position_std_h: 0.02,
            position_std_v: 0.02,
            gauss_markov_std_h: 0.0,
            gauss_markov_std_v: 0.0,
            gauss_markov_tau_s: 200.0,
            velocity_std: 0.02,
            position_lsb: 1e-3,
            velocity_lsb: 1e-3,
            dropout_probability: 0.0,
            outages: Vec::new(),
        }
    }

    /// u-blox M8-class receiver: 0.3 m white + 1.5 m Gauss–Markov horizontal, 2.5 m vertical,
    /// τ 200 s, 0.05 m/s velocity, 110 ms latency, ±20 ms jitter, 1 % dropouts.
    pub fn realistic() -> Self {
        Self {
            period_s: 0.1,
            jitter_s: 0.02,
            latency_s: 0.11,
            position_std_h: 0.3,
            position_std_v: 0.3,
            gauss_markov_std_h: 1.5,
            gauss_markov_std_v: 2.5,
            gauss_markov_tau_s: 200.0,
            velocity_std: 0.05,
            position_lsb: 1e-3,
            velocity_lsb: 1e-3,
            dropout_probability: 0.01,
            outages: Vec::new(),
        }
    }

    /// RTK-fixed dual-band receiver (u-blox ZED-F9P class, data sheet: 0.01 m + 1 ppm
    /// horizontal CEP, velocity 0.05 m/s): 1 cm white + 1 cm Gauss–Markov horizontal, 1.5 +
    /// 1.5 cm vertical, τ 200 s, 0.03 m/s velocity, 10 Hz, 50 ms latency, ±20 ms jitter, 0.5 %
    /// dropouts.
    pub fn rtk() -> Self {
        Self {
            period_s: 0.1,
            jitter_s: 0.02,
            latency_s: 0.05,
            position_std_h: 0.01,
            position_std_v: 0.015,
            gauss_markov_std_h: 0.01,
            gauss_markov_std_v: 0.015,
            gauss_markov_tau_s: 200.0,
            velocity_std: 0.03,
            position_lsb: 1e-3,
            velocity_lsb: 1e-3,
            dropout_probability: 0.005,
            outages: Vec::new(),
        }
    }

    /// The receiver's total 1σ errors as a data sheet states them (white and slow parts
    /// together), floored at 1 cm and 1 cm/s: what an estimator should assume.
    ///
    /// With another altitude reference (a barometer) the vertical fix is weighted as what its
    /// slow error is worth over time: N fixes of a Gauss–Markov error of correlation time τ
    /// carry the information of N·T/(2τ) independent ones (T the period), so its variance per
    /// fix is σ_gm²·2τ/T (plus the white part). As white noise of its total σ, the M8's
    /// 2.5 m vertical drift would pull the barometer's relative altitude along with it.
    pub fn noise_sheet(&self) -> control_core::estimator::config::GpsNoise {
        let total = |w: f64, gm: f64| (w * w + gm * gm).sqrt().max(0.01);
        let correlated = (2.0 * self.gauss_markov_tau_s / self.period_s).max(1.0);
        let aided = (self.position_std_v.powi(2) + self.gauss_markov_std_v.powi(2) * correlated)
            .sqrt()
            .max(0.01);
        control_core::estimator::config::GpsNoise {
            position_std_h: total(self.position_std_h, self.gauss_markov_std_h),
            position_std_v: total(self.position_std_v, self.gauss_markov_std_v),
            velocity_std: self.velocity_std.max(0.01),
            position_std_v_aided: aided,
        }
    }

    pub fn in_outage(&self, t: f64) -> bool {
        self.outages.iter().any(|[a, b]| t >= *a && t < *b)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GpsSample {
    /// Time of validity (s).
    pub stamp: f64,
    /// Time the receiver delivers it (s).
    pub delivered: f64,
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
}

impl GpsSample {
    /// What the receiver tells the estimator (the delivery time is the emulator's business).
    pub fn reading(&self) -> control_core::estimator::GpsReading {
        control_core::estimator::GpsReading {
            stamp: self.stamp,
            position: self.position,
            velocity: self.velocity,
        }
    }
}

/// Samples in flight between validity and delivery; latency / period + 1 is enough, and the
/// emulator never holds more.
const QUEUE: usize = 32;

#[derive(Debug, Clone)]
pub struct GpsEmulator {
    cfg: GpsConfig,
    next_validity: f64,
    gm: Vector3<f64>,
    gm_time: f64,
    queue: [GpsSample; QUEUE],
    head: usize,
    len: usize,
    jitter: Stream,
    white: Stream,
    gm_noise: Stream,
    vel: Stream,
    drop: Stream,
    /// Samples lost to dropouts, outages (not produced) and a full queue.
    pub dropped: u64,
    pub outage_skipped: u64,
    pub produced: u64,
}

impl GpsEmulator {
    pub fn new(cfg: GpsConfig, seed: u64) -> Self {
        let mut gm_noise = Stream::new(seed, 200);
        let gm = Vector3::new(
            gm_noise.normal() * cfg.gauss_markov_std_h,
            gm_noise.normal() * cfg.gauss_markov_std_h,
            gm_noise.normal() * cfg.gauss_markov_std_v,
        );
        let mut jitter = Stream::new(seed, 201);
        let first = cfg.period_s + jitter.uniform(-cfg.jitter_s, cfg.jitter_s);
        Self {
            next_validity: first.max(0.0),
            gm,
            gm_time: 0.0,
            queue: [GpsSample::default(); QUEUE],
            head: 0,
            len: 0,
            jitter,
            white: Stream::new(seed, 202),
            gm_noise,
            vel: Stream::new(seed, 203),
            drop: Stream::new(seed, 204),
            dropped: 0,
            outage_skipped: 0,
            produced: 0,
            cfg,
        }
    }

    pub fn config(&self) -> &GpsConfig {
        &self.cfg
    }

    /// Current Gauss–Markov error (m), for estimation reports.
    pub fn slow_error(&self) -> Vector3<f64> {
        self.gm
    }

    /// Called at every plant step with the true kinematics at `t`: takes a sample when its
    /// (random) validity instant has come.
    pub fn tick(&mut self, t: f64, k: &TrueKinematics) {
        while t >= self.next_validity {
            let due = self.next_validity;
            let step =
                self.cfg.period_s + self.jitter.uniform(-self.cfg.jitter_s, self.cfg.jitter_s);
            self.next_validity = due + step.max(1e-3);
            if self.cfg.in_outage(t) {
                self.outage_skipped += 1;
                continue;
            }
            self.advance_gauss_markov(t);
            let lost = self.drop.uniform(0.0, 1.0) < self.cfg.dropout_probability;
            // Draw the noise even for lost samples so dropouts do not shift later samples.
            let white = self.white.normal3();
            let vel_noise = self.vel.normal3();
            if lost {
                self.dropped += 1;
                continue;
            }
            let c = &self.cfg;
            let pos_noise = Vector3::new(
                white[0] * c.position_std_h,
                white[1] * c.position_std_h,
                white[2] * c.position_std_v,
            );
            let s = GpsSample {
                stamp: t,
                delivered: t + c.latency_s,
                position: quantize3(&(k.position + self.gm + pos_noise), c.position_lsb),
                velocity: quantize3(&(k.velocity + vel_noise * c.velocity_std), c.velocity_lsb),
            };
            self.push(s);
        }
    }

    fn advance_gauss_markov(&mut self, t: f64) {
        let dt = (t - self.gm_time).max(0.0);
        self.gm_time = t;
        let tau = self.cfg.gauss_markov_tau_s;
        if tau <= 0.0 {
            return;
        }
        let phi = (-dt / tau).exp();
        let q = (1.0 - phi * phi).sqrt();
        let n = self.gm_noise.normal3();
        let sd = [
            self.cfg.gauss_markov_std_h,
            self.cfg.gauss_markov_std_h,
            self.cfg.gauss_markov_std_v,
        ];
        for i in 0..3 {
            self.gm[i] = phi * self.gm[i] + q * sd[i] * n[i];
        }
    }

    fn push(&mut self, s: GpsSample) {
        if self.len == QUEUE {
            self.dropped += 1;
            return;
        }
        self.queue[(self.head + self.len) % QUEUE] = s;
        self.len += 1;
        self.produced += 1;
    }

    /// The next sample delivered by time `t`, if any (oldest first).
    pub fn poll(&mut self, t: f64) -> Option<GpsSample> {
        if self.len == 0 {
            return None;
        }
        let s = self.queue[self.head];
        if s.delivered > t + 1e-12 {
            return None;
        }
        self.head = (self.head + 1) % QUEUE;
        self.len -= 1;
        Some(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_delays_delivery() {
        let mut cfg = GpsConfig::paper();
        cfg.latency_s = 0.11;
        cfg.jitter_s = 0.0;
        let mut g = GpsEmulator::new(cfg, 1);
        let k = TrueKinematics::default();
        let mut got = Vec::new();
        for i in 0..=1000 {
            let t = i as f64 * 1e-3;
            g.tick(t, &k);
            while let Some(s) = g.poll(t) {
                got.push((t, s));
            }
        }
        assert!(!got.is_empty());
        for (t, s) in &got {
            assert!((t - s.stamp - 0.11).abs() < 1.5e-3, "{t} {}", s.stamp);
        }
    }

    #[test]
    fn outage_produces_nothing() {
        let mut cfg = GpsConfig::paper();
        cfg.outages = vec![[0.0, 10.0]];
        let mut g = GpsEmulator::new(cfg, 1);
        let k = TrueKinematics::default();
        for i in 0..5000 {
            let t = i as f64 * 1e-3;
            g.tick(t, &k);
            assert!(g.poll(t).is_none());
        }
        assert!(g.outage_skipped > 40);
    }
}
