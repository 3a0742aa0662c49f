//! The four reference shapers of the paper: an LD of order 5 per position axis and an ND of
//! order 3 for yaw. They turn raw set-points into χ = (y_d, y_d', …) up to the r-th derivative.

use crate::config::{ConfigError, Design};
use crate::differentiator::Differentiator;
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::{SVector, Vector4};

#[derive(Debug, Clone)]
pub struct ReferenceShaper {
    position: [Differentiator<5>; 3],
    yaw: Differentiator<3>,
}

/// Shaped reference at one sample: position χ (y_d..y_d'''') per axis and yaw χ (ψ_d..ψ_d'').
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapedReference {
    pub position: [SVector<f64, 5>; 3],
    pub yaw: SVector<f64, 3>,
}

impl ShapedReference {
    /// χ1 of every channel: the reference the tracking errors are measured against.
    pub fn chi1(&self) -> Vector4<f64> {
        Vector4::new(
            self.position[0][0],
            self.position[1][0],
            self.position[2][0],
            self.yaw[0],
        )
    }
}

impl ReferenceShaper {
    pub fn new(d: &Design) -> Result<Self, ConfigError> {
        let wrap = |e: crate::differentiator::DifferentiatorError| {
            ConfigError::new("controller", "differentiator", e.to_string(), "see message")
        };
        let ld = Differentiator::<5>::linear(&d.ld_position_poles, d.period).map_err(wrap)?;
        let yaw = if d.nd_alpha == 1.0 {
            Differentiator::<3>::linear(&d.nd_yaw_poles, d.period)
        } else {
            Differentiator::<3>::nonlinear(&d.nd_yaw_poles, d.period, d.nd_alpha, d.nd_delta)
        }
        .map_err(wrap)?;
        Ok(Self {
            position: [ld.clone(), ld.clone(), ld],
            yaw,
        })
    }

    pub fn reset(&mut self, y0: &Vector4<f64>) {
        for i in 0..3 {
            self.position[i].reset(y0[i]);
        }
        self.yaw.reset(y0[3]);
    }

    /// Starts on the measured output and its rates (a bumpless restart in flight).
    pub fn reset_on(&mut self, m: &crate::controller::Measurement) {
        let p = [m.position[0], m.position[1], m.position[2]];
        let v = [m.velocity[0], m.velocity[1], m.velocity[2]];
        self.reset_moving(
            &p,
            &v,
            m.euler[2],
            crate::controller::yaw_rate(&m.euler, &m.rates),
        );
    }

    /// Starts on a moving output: position and velocity per axis, yaw and yaw rate.
    pub fn reset_moving(&mut self, p: &[f64; 3], v: &[f64; 3], psi: f64, psi_rate: f64) {
        for i in 0..3 {
            self.position[i].reset_with(&[p[i], v[i]]);
        }
        self.yaw.reset_with(&[psi, psi_rate]);
    }

    pub fn output(&self) -> ShapedReference {
        ShapedReference {
            position: [
                *self.position[0].output(),
                *self.position[1].output(),
                *self.position[2].output(),
            ],
            yaw: *self.yaw.output(),
        }
    }

    /// Advances every shaper with the raw set-point held over the coming sample.
    pub fn step(&mut self, raw: &Vector4<f64>) {
        for i in 0..3 {
            self.position[i].step(raw[i]);
        }
        self.yaw.step(raw[3]);
    }
}
impl Snapshotable for ReferenceShaper {
    fn snapshot(&mut self, s: &mut Snapshot) {
        for d in &mut self.position {
            d.snapshot(s);
        }
        self.yaw.snapshot(s);
    }
}
