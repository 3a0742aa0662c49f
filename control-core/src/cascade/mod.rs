//! A PX4-style cascade, the controller most multicopters fly, as a baseline beside the paper's
//! laws: P position → PID velocity (acceleration set-point with feed-forward, anti-windup, D
//! on the measurement) → thrust vector and attitude set-point (tilt limit) → quaternion
//! attitude P with reduced attitude and yaw weight → PID rate → torques and collective thrust
//! → the vehicle's allocation with PX4's desaturation priorities. It tracks the same shaped
//! reference as the paper's laws (χ1 position, χ2 and χ3 as velocity and acceleration
//! feed-forward, ψ and ψ' for yaw), so the errors against χ1 compare like for like.
//!
//! One concept per file: [`config`] (PX4's parameters and their mapping to this vehicle),
//! [`position`], [`attitude`], [`rate`], [`mixer`].

pub mod attitude;
pub mod config;
pub mod mixer;
pub mod position;
pub mod rate;

pub use config::{CascadeConfig, CascadeGains};

use crate::config::{ConfigError, Design};
use crate::controller::{ControlInput, ControlOutput, Controller, ControllerKind, Measurement};
use crate::reference::ReferenceShaper;
use crate::snapshot::{Snapshot, Snapshotable};
use attitude::{body_z_to_attitude, AttitudeControl};
use nalgebra::{UnitQuaternion, Vector3, Vector4};
use position::PositionControl;
use rate::{AxisSaturation, RateControl};

#[derive(Debug, Clone)]
pub struct CascadeController {
    design: Design,
    shaper: ReferenceShaper,
    position: PositionControl,
    attitude: AttitudeControl,
    rate: RateControl,
    saturation: [AxisSaturation; 3],
}

impl CascadeController {
    pub fn new(design: &Design) -> Result<Self, ConfigError> {
        let g = design.cascade;
        let p = design.params;
        Ok(Self {
            shaper: ReferenceShaper::new(design)?,
            position: PositionControl::new(g, p.mass, p.g),
            attitude: AttitudeControl::new(&g),
            rate: RateControl::new(&g, design.period),
            saturation: [AxisSaturation::default(); 3],
            design: design.clone(),
        })
    }

    /// The velocity loop's integrator (m/s²): what it learned of a constant disturbance.
    pub fn velocity_integrator(&self) -> Vector3<f64> {
        self.position.integrator()
    }

    fn reset_loops(&mut self) {
        self.position.reset();
        self.rate.reset();
        self.saturation = [AxisSaturation::default(); 3];
    }
}

impl Controller for CascadeController {
    fn kind(&self) -> ControllerKind {
        ControllerKind::Cascade
    }

    fn reset(&mut self, _m: &Measurement, setpoint: &Vector4<f64>) {
        self.shaper.reset(setpoint);
        self.reset_loops();
    }

    fn snapshot(&mut self, s: &mut Snapshot) {
        self.shaper.snapshot(s);
        self.position.snapshot(s);
        self.rate.snapshot(s);
        for a in &mut self.saturation {
            a.snapshot(s);
        }
    }

    fn restart_in_flight(&mut self, m: &Measurement) {
        self.shaper.reset_on(m);
        self.reset_loops();
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let m = &input.measurement;
        let dt = self.design.period;
        let params = self.design.params;
        let r = self.shaper.output();
        let chi = |k: usize| Vector3::new(r.position[0][k], r.position[1][k], r.position[2][k]);
        let thrust = self.position.update(
            &chi(0),
            &chi(1),
            &chi(2),
            &m.position,
            &m.velocity,
            &m.acceleration,
            dt,
        );
        let qd = body_z_to_attitude(&thrust.body_z, r.yaw[0]);
        let q = UnitQuaternion::from_euler_angles(m.euler[0], m.euler[1], m.euler[2]);
        let rate_sp = self.attitude.update(&q, &qd, r.yaw[1]);
        let torque = self.rate.update(&rate_sp, &m.rates, &self.saturation, dt);
        let mixed = mixer::mix(&params, thrust.collective, &torque);
        self.saturation = mixed.saturation;
        self.shaper.step(&input.setpoint);
        let cut = mixed.saturation.iter().any(|s| s.positive || s.negative)
            || (mixed.u[0] - thrust.collective).abs() > 1e-9;
        ControlOutput {
            rotor_forces: mixed.rotor_forces,
            u: mixed.u,
            tau: Vector4::new(thrust.collective, torque[0], torque[1], torque[2]),
            nu: Vector4::new(
                thrust.acceleration[0],
                thrust.acceleration[1],
                thrust.acceleration[2],
                0.0,
            ),
            b_used: Vector4::zeros(),
            reference: r,
            zeta: mixed.u[0],
            xi: 0.0,
            saturated: cut,
        }
    }
}
