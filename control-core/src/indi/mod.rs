//! Incremental nonlinear dynamic inversion, the structure of Smeur, de Croon & Chu (2016) for
//! the attitude and of Tal & Karaman (2018) for the position: rather than a model of the
//! forces and moments acting on the vehicle, each loop measures what the vehicle's
//! acceleration is now and commands the *increment* of force or torque that changes it into
//! the wanted one. Whatever the model misses (drag, wind, a payload, a weak motor) is in the
//! measured acceleration and is cancelled within the filter's delay, without integrators.
//!
//! * Outer loop: a_ref = χ3 + K_v(χ2 − v) + K_p(χ1 − p); thrust vector
//!   T_cmd = T_f + m·(a_ref − a_f), with a_f the filtered measured NED acceleration and T_f the
//!   filtered thrust vector of the actuator state. Its direction (tilt-limited) and the
//!   heading give the attitude set-point, its projection on the current thrust axis the
//!   collective thrust.
//! * Inner loop: Ω_ref = K_η·e_q (quaternion error) + yaw-rate feed-forward;
//!   ν = K_ω(Ω_ref − Ω); torque τ_cmd = τ_f + J·(ν − Ω̇_f), with Ω̇_f the derivative of the
//!   filtered gyro and τ_f the filtered torque of the actuator state.
//! * Synchronized filtering: the gyro, the accelerometer and the actuator state pass the same
//!   Butterworth low-pass, and the actuator torque the same half-sample delay the backward
//!   difference gives Ω̇_f, so measured and commanded increments line up in time.
//! * Actuator state: the mixer's (desaturated) rotor forces through a first-order model of
//!   the motors (`actuator_tau_s`; 0 = instantaneous), as the papers do without rpm sensing.

pub mod config;
pub mod filter;

pub use config::IndiConfig;

use crate::cascade::attitude::body_z_to_attitude;
use crate::cascade::mixer;
use crate::cascade::position::limit_tilt;
use crate::config::{ConfigError, Design};
use crate::controller::{ControlInput, ControlOutput, Controller, ControllerKind, Measurement};
use crate::model;
use crate::reference::ReferenceShaper;
use crate::snapshot::{Snapshot, Snapshotable};
use filter::Butterworth2;
use nalgebra::{UnitQuaternion, Vector3, Vector4};

/// Three channels of the low-pass.
#[derive(Debug, Clone, Copy)]
struct Filter3([Butterworth2; 3]);

impl Filter3 {
    fn new(fc: f64, dt: f64) -> Self {
        Self([Butterworth2::new(fc, dt); 3])
    }
    fn reset(&mut self, v: &Vector3<f64>) {
        for i in 0..3 {
            self.0[i].reset(v[i]);
        }
    }
    fn step(&mut self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            self.0[0].step(v[0]),
            self.0[1].step(v[1]),
            self.0[2].step(v[2]),
        )
    }
}

#[derive(Debug, Clone)]
pub struct IndiController {
    design: Design,
    cfg: IndiConfig,
    shaper: ReferenceShaper,
    gyro: Filter3,
    accel: Filter3,
    thrust: Filter3,
    torque: Filter3,
    last_rates_f: Vector3<f64>,
    last_torque_f: Vector3<f64>,
    /// Modelled rotor forces now, and the forces last commanded.
    actuator: [f64; 4],
    commanded: [f64; 4],
    /// Actuator model step: 1 − exp(−T/τ).
    actuator_alpha: f64,
}

impl IndiController {
    pub fn new(design: &Design) -> Result<Self, ConfigError> {
        let cfg = design.indi;
        let dt = design.period;
        let fc = cfg.filter_cutoff_hz;
        let hover = design.params.hover_thrust() / 4.0;
        let mut s = Self {
            shaper: ReferenceShaper::new(design)?,
            gyro: Filter3::new(fc, dt),
            accel: Filter3::new(fc, dt),
            thrust: Filter3::new(fc, dt),
            torque: Filter3::new(fc, dt),
            last_rates_f: Vector3::zeros(),
            last_torque_f: Vector3::zeros(),
            actuator: [hover; 4],
            commanded: [hover; 4],
            actuator_alpha: if cfg.actuator_tau_s > 0.0 {
                1.0 - (-dt / cfg.actuator_tau_s).exp()
            } else {
                1.0
            },
            cfg,
            design: design.clone(),
        };
        s.settle(&Vector3::zeros(), &Vector3::zeros());
        Ok(s)
    }

    /// Filters and actuator state settled at hover with these rates and acceleration.
    fn settle(&mut self, rates: &Vector3<f64>, accel: &Vector3<f64>) {
        let p = self.design.params;
        let hover = p.hover_thrust() / 4.0;
        self.actuator = [hover; 4];
        self.commanded = [hover; 4];
        self.gyro.reset(rates);
        self.accel.reset(accel);
        self.thrust
            .reset(&Vector3::new(0.0, 0.0, -p.hover_thrust()));
        self.torque.reset(&Vector3::zeros());
        self.last_rates_f = *rates;
        self.last_torque_f = Vector3::zeros();
    }

    /// Torques (N·m) and collective thrust (N) of rotor forces.
    fn wrench(&self, f: &[f64; 4]) -> (f64, Vector3<f64>) {
        let p = &self.design.params;
        let u = model::mix(p, f);
        (u[0], Vector3::new(p.d * u[1], p.d * u[2], u[3]))
    }
}

impl Controller for IndiController {
    fn kind(&self) -> ControllerKind {
        ControllerKind::Indi
    }

    fn reset(&mut self, m: &Measurement, setpoint: &Vector4<f64>) {
        self.shaper.reset(setpoint);
        self.settle(&m.rates, &m.acceleration);
    }

    fn snapshot(&mut self, s: &mut Snapshot) {
        self.shaper.snapshot(s);
        for f in [
            &mut self.gyro,
            &mut self.accel,
            &mut self.thrust,
            &mut self.torque,
        ] {
            for b in &mut f.0 {
                b.snapshot(s);
            }
        }
        s.matrix(&mut self.last_rates_f);
        s.matrix(&mut self.last_torque_f);
        s.f64s(&mut self.actuator);
        s.f64s(&mut self.commanded);
    }

    fn restart_in_flight(&mut self, m: &Measurement) {
        self.shaper.reset_on(m);
        self.settle(&m.rates, &m.acceleration);
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let m = &input.measurement;
        let p = self.design.params;
        let dt = self.design.period;
        let c = self.cfg;
        let r = self.shaper.output();
        let q = UnitQuaternion::from_euler_angles(m.euler[0], m.euler[1], m.euler[2]);
        let thrust_axis = q * Vector3::z();
        // The actuator state: what the rotors produce now.
        for i in 0..4 {
            self.actuator[i] += self.actuator_alpha * (self.commanded[i] - self.actuator[i]);
        }
        let (zeta_act, torque_act) = self.wrench(&self.actuator);
        // Synchronized filtering.
        let rates_f = self.gyro.step(&m.rates);
        let omega_dot_f = (rates_f - self.last_rates_f) / dt;
        self.last_rates_f = rates_f;
        let accel_f = self.accel.step(&m.acceleration);
        let thrust_f = self.thrust.step(&(-thrust_axis * zeta_act));
        let torque_f_now = self.torque.step(&torque_act);
        // The backward difference delays Ω̇_f by half a sample: delay the torque alike.
        let torque_f = (torque_f_now + self.last_torque_f) * 0.5;
        self.last_torque_f = torque_f_now;
        // Outer loop: the reference acceleration and the thrust-vector increment.
        let chi = |k: usize| Vector3::new(r.position[0][k], r.position[1][k], r.position[2][k]);
        let kp = c.position_omega * c.position_omega;
        let kv = 2.0 * c.position_zeta * c.position_omega;
        let a_ref = chi(2) + (chi(1) - m.velocity) * kv + (chi(0) - m.position) * kp;
        let thrust_cmd = thrust_f + (a_ref - accel_f) * p.mass;
        let n = thrust_cmd.norm();
        let body_z = if n > 1e-9 {
            limit_tilt(&(-thrust_cmd / n), c.tilt_max_deg.to_radians())
        } else {
            Vector3::z()
        };
        let zeta_cmd = (-thrust_cmd.dot(&thrust_axis)).clamp(0.0, 4.0 * p.f_max);
        // Inner loop: attitude → rate reference → angular acceleration → torque increment.
        let qd = body_z_to_attitude(&body_z, r.yaw[0]);
        let qe = (q.inverse() * qd).into_inner();
        let qe = if qe.w < 0.0 { -qe } else { qe };
        let e = Vector3::new(qe.i, qe.j, qe.k) * 2.0;
        let rate_ref = e * c.attitude_gain + (q.inverse() * Vector3::z()) * r.yaw[1];
        let nu = (rate_ref - m.rates) * c.rate_gain;
        let inertia = Vector3::new(p.ix, p.iy, p.iz);
        let torque_cmd = torque_f + (nu - omega_dot_f).component_mul(&inertia);
        let mixed = mixer::mix(&p, zeta_cmd, &torque_cmd);
        self.commanded = mixed.rotor_forces;
        self.shaper.step(&input.setpoint);
        let cut = mixed.saturation.iter().any(|s| s.positive || s.negative)
            || (mixed.u[0] - zeta_cmd).abs() > 1e-9;
        ControlOutput {
            rotor_forces: mixed.rotor_forces,
            u: mixed.u,
            tau: Vector4::new(zeta_cmd, torque_cmd[0], torque_cmd[1], torque_cmd[2]),
            nu: Vector4::new(a_ref[0], a_ref[1], a_ref[2], 0.0),
            b_used: Vector4::zeros(),
            reference: r,
            zeta: mixed.u[0],
            xi: 0.0,
            saturated: cut,
        }
    }
}
