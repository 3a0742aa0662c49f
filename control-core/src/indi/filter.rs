//! The second-order Butterworth low-pass of INDI's synchronized filtering, discretized by the
//! bilinear transform with pre-warping (so the cut-off is exact at the sample rate).
use crate::snapshot::{Snapshot, Snapshotable};

/// One channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Butterworth2 {
    b: [f64; 3],
    a: [f64; 2],
    x: [f64; 2],
    y: [f64; 2],
}

impl Butterworth2 {
    /// Cut-off `fc` (Hz) at sample period `dt` (s); `fc` below the Nyquist frequency.
    pub fn new(fc: f64, dt: f64) -> Self {
        let k = (std::f64::consts::PI * fc * dt).tan();
        let q = std::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + q * k + k * k);
        let b0 = k * k * norm;
        Self {
            b: [b0, 2.0 * b0, b0],
            a: [2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm],
            x: [0.0; 2],
            y: [0.0; 2],
        }
    }

    /// Starts settled at `v`.
    pub fn reset(&mut self, v: f64) {
        self.x = [v; 2];
        self.y = [v; 2];
    }

    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.b[1] * self.x[0] + self.b[2] * self.x[1]
            - self.a[0] * self.y[0]
            - self.a[1] * self.y[1];
        self.x = [x, self.x[0]];
        self.y = [y, self.y[0]];
        y
    }

    pub fn output(&self) -> f64 {
        self.y[0]
    }
}

impl Snapshotable for Butterworth2 {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.f64s(&mut self.x);
        s.f64s(&mut self.y);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_dc_gain_and_minus_3_db_at_the_cut_off() {
        let dt = 0.01;
        let mut f = Butterworth2::new(15.0, dt);
        let mut y = 0.0;
        for _ in 0..200 {
            y = f.step(1.0);
        }
        assert!((y - 1.0).abs() < 1e-9);
        let mut f = Butterworth2::new(15.0, dt);
        let w = std::f64::consts::TAU * 15.0;
        let (mut peak, n) = (0.0f64, 4000);
        for k in 0..n {
            let y = f.step((w * k as f64 * dt).sin());
            if k > n / 2 {
                peak = peak.max(y.abs());
            }
        }
        assert!((peak - 0.5f64.sqrt()).abs() < 0.01, "{peak}");
    }
}
