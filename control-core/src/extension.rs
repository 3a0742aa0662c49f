//! The dynamic extension u1 = ζ, ζ' = ξ, ξ' = τ1: two integrator states owned by the
//! controller. τ1 is held over a sample, so the update is exact.
use crate::snapshot::{Snapshot, Snapshotable};

#[derive(Debug, Clone, Copy)]
pub struct ThrustExtension {
    pub zeta: f64,
    pub xi: f64,
    zeta_min: f64,
    zeta_max: f64,
    period: f64,
}

impl ThrustExtension {
    /// ζ is kept in [zeta_min, zeta_max]: Δ is singular at ζ = 0, and thrust beyond four rotors
    /// at f_max cannot be produced. At a bound ξ is zeroed (anti-windup).
    pub fn new(zeta0: f64, zeta_min: f64, zeta_max: f64, period: f64) -> Self {
        Self {
            zeta: zeta0.clamp(zeta_min, zeta_max),
            xi: 0.0,
            zeta_min,
            zeta_max,
            period,
        }
    }

    pub fn reset(&mut self, zeta0: f64) {
        self.zeta = zeta0.clamp(self.zeta_min, self.zeta_max);
        self.xi = 0.0;
    }

    pub fn step(&mut self, tau1: f64) {
        let t = self.period;
        self.zeta += self.xi * t + 0.5 * tau1 * t * t;
        self.xi += tau1 * t;
        if self.zeta <= self.zeta_min {
            self.zeta = self.zeta_min;
            self.xi = self.xi.max(0.0);
        } else if self.zeta >= self.zeta_max {
            self.zeta = self.zeta_max;
            self.xi = self.xi.min(0.0);
        }
    }
}
impl Snapshotable for ThrustExtension {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.f64(&mut self.zeta);
        s.f64(&mut self.xi);
    }
}
