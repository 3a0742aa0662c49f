//! PX4's `RateControl`: PID on the body rates with D on the measured angular acceleration
//! (the gyro's derivative, low-passed as `IMU_DGYRO_CUTOFF`), the integrator limited, slowed
//! at large errors (PX4's i-factor: none beyond 400 °/s) and stopped in the direction the
//! mixer saturated on the previous sample.

use super::config::CascadeGains;
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::Vector3;

/// Saturation the mixer reported for one axis: the torque demand could not be met upward or
/// downward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AxisSaturation {
    pub positive: bool,
    pub negative: bool,
}

#[derive(Debug, Clone)]
pub struct RateControl {
    p: Vector3<f64>,
    i: Vector3<f64>,
    d: Vector3<f64>,
    int_lim: Vector3<f64>,
    /// First-order low-pass coefficient of the angular-acceleration estimate per sample.
    alpha: f64,
    integral: Vector3<f64>,
    last_rates: Option<Vector3<f64>>,
    accel: Vector3<f64>,
}

impl RateControl {
    pub fn new(g: &CascadeGains, dt: f64) -> Self {
        let wc = std::f64::consts::TAU * g.dgyro_cutoff_hz;
        Self {
            p: Vector3::from(g.rate_p),
            i: Vector3::from(g.rate_i),
            d: Vector3::from(g.rate_d),
            int_lim: Vector3::from(g.rate_int_lim),
            alpha: 1.0 - (-wc * dt).exp(),
            integral: Vector3::zeros(),
            last_rates: None,
            accel: Vector3::zeros(),
        }
    }

    pub fn reset(&mut self) {
        self.integral = Vector3::zeros();
        self.last_rates = None;
        self.accel = Vector3::zeros();
    }

    pub fn integral(&self) -> Vector3<f64> {
        self.integral
    }

    /// Torque (N·m) for the rate set-point and the measured rates; `saturation` is what the
    /// mixer reported last sample.
    pub fn update(
        &mut self,
        rate_sp: &Vector3<f64>,
        rates: &Vector3<f64>,
        saturation: &[AxisSaturation; 3],
        dt: f64,
    ) -> Vector3<f64> {
        if let Some(prev) = self.last_rates {
            let raw = (rates - prev) / dt;
            self.accel += (raw - self.accel) * self.alpha;
        }
        self.last_rates = Some(*rates);
        let err = rate_sp - rates;
        let torque = self.p.component_mul(&err) + self.integral - self.d.component_mul(&self.accel);
        let limit_rad = 400f64.to_radians();
        for k in 0..3 {
            let mut e = err[k];
            if (saturation[k].positive && e > 0.0) || (saturation[k].negative && e < 0.0) {
                e = 0.0;
            }
            let i_factor = (1.0 - (e / limit_rad).powi(2)).clamp(0.0, 1.0);
            let next = self.integral[k] + i_factor * self.i[k] * e * dt;
            if next.is_finite() {
                self.integral[k] = next.clamp(-self.int_lim[k], self.int_lim[k]);
            }
        }
        torque
    }
}

impl Snapshotable for RateControl {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.matrix(&mut self.integral);
        s.option(&mut self.last_rates, Vector3::zeros(), |s, v| s.matrix(v));
        s.matrix(&mut self.accel);
    }
}

impl Snapshotable for AxisSaturation {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.bool(&mut self.positive);
        s.bool(&mut self.negative);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cascade::CascadeConfig;
    use crate::model::VehicleParams;

    #[test]
    fn p_acts_at_once_the_integrator_is_limited_and_stops_at_saturation() {
        let p = VehicleParams::PAPER;
        let g = CascadeConfig::default().gains(&p).expect("gains");
        let mut r = RateControl::new(&g, 0.01);
        let none = [AxisSaturation::default(); 3];
        let t = r.update(&Vector3::new(1.0, 0.0, 0.0), &Vector3::zeros(), &none, 0.01);
        // 0.15 normalized per rad/s × d·f_max.
        assert!((t[0] - 0.15 * p.d * p.f_max).abs() < 1e-12, "{t}");
        for _ in 0..10_000 {
            r.update(&Vector3::new(1.0, 0.0, 0.0), &Vector3::zeros(), &none, 0.01);
        }
        assert!((r.integral()[0] - 0.3 * p.d * p.f_max).abs() < 1e-12);
        let mut r = RateControl::new(&g, 0.01);
        let sat = [
            AxisSaturation {
                positive: true,
                negative: false,
            },
            AxisSaturation::default(),
            AxisSaturation::default(),
        ];
        for _ in 0..100 {
            r.update(&Vector3::new(1.0, 0.0, 0.0), &Vector3::zeros(), &sat, 0.01);
        }
        assert_eq!(r.integral()[0], 0.0);
    }
}
