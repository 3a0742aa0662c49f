//! PX4's `PositionControl`: P on position → velocity set-point (with the reference's velocity
//! as feed-forward, limited), PID on velocity with D on the measured acceleration → an
//! acceleration set-point (the reference's acceleration fed forward), then the thrust vector:
//! its direction from the horizontal acceleration against gravity (tilt-limited), its size
//! from the vertical one. Anti-windup as PX4: the vertical integrator stops while the thrust
//! is at a limit in the direction of the error, the horizontal one tracks the produced
//! acceleration (gain 2/P).

use super::config::CascadeGains;
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::Vector3;

/// What the velocity loop decided at one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustSetpoint {
    /// Acceleration set-point (NED, m/s²).
    pub acceleration: Vector3<f64>,
    /// Desired body z axis (NED unit vector; thrust acts along −z_b).
    pub body_z: Vector3<f64>,
    /// Collective thrust (N), within the limits.
    pub collective: f64,
}

#[derive(Debug, Clone)]
pub struct PositionControl {
    g: CascadeGains,
    mass: f64,
    gravity: f64,
    /// Velocity integrator (m/s² of acceleration).
    vel_int: Vector3<f64>,
}

/// Limits the tilt of `body_z` from the vertical to `max` (rad), keeping its azimuth.
pub fn limit_tilt(body_z: &Vector3<f64>, max: f64) -> Vector3<f64> {
    let up = Vector3::new(0.0, 0.0, 1.0);
    let cos = body_z.dot(&up).clamp(-1.0, 1.0);
    let angle = cos.acos();
    if angle <= max {
        return *body_z;
    }
    let horizontal = Vector3::new(body_z[0], body_z[1], 0.0);
    let n = horizontal.norm();
    if n < 1e-12 {
        return up;
    }
    horizontal / n * max.sin() + up * max.cos()
}

impl PositionControl {
    pub fn new(g: CascadeGains, mass: f64, gravity: f64) -> Self {
        Self {
            g,
            mass,
            gravity,
            vel_int: Vector3::zeros(),
        }
    }

    pub fn reset(&mut self) {
        self.vel_int = Vector3::zeros();
    }

    pub fn integrator(&self) -> Vector3<f64> {
        self.vel_int
    }

    /// One sample: reference position, velocity and acceleration (NED), the measured
    /// position, velocity and acceleration, and the period `dt`.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        pos_ref: &Vector3<f64>,
        vel_ff: &Vector3<f64>,
        acc_ff: &Vector3<f64>,
        pos: &Vector3<f64>,
        vel: &Vector3<f64>,
        acc: &Vector3<f64>,
        dt: f64,
    ) -> ThrustSetpoint {
        let g = &self.g;
        let mut vel_sp = Vector3::zeros();
        for i in 0..3 {
            vel_sp[i] = (pos_ref[i] - pos[i]) * g.pos_p[i] + vel_ff[i];
        }
        // Velocity limits: horizontal by norm, vertical by direction (NED: up is −z).
        let h = (vel_sp[0] * vel_sp[0] + vel_sp[1] * vel_sp[1]).sqrt();
        if h > g.vel_max_xy {
            vel_sp[0] *= g.vel_max_xy / h;
            vel_sp[1] *= g.vel_max_xy / h;
        }
        vel_sp[2] = vel_sp[2].clamp(-g.vel_max_up, g.vel_max_down);
        let mut vel_err = vel_sp - vel;
        let mut acc_sp = Vector3::zeros();
        for i in 0..3 {
            acc_sp[i] = vel_err[i] * g.vel_p[i] + self.vel_int[i] - acc[i] * g.vel_d[i] + acc_ff[i];
        }
        // Thrust direction from the horizontal demand against gravity (PX4's default
        // MPC_ACC_DECOUPLE: the vertical demand sets only the size).
        let dir = Vector3::new(-acc_sp[0], -acc_sp[1], self.gravity);
        let body_z = limit_tilt(&(dir / dir.norm()), g.tilt_max);
        // Vertical thrust for the vertical demand, projected on the body axis.
        let thrust_ned_z = self.mass * (acc_sp[2] - self.gravity);
        let cos = body_z[2].max(1e-3);
        let wanted = -thrust_ned_z / cos;
        let collective = wanted.clamp(g.thrust_min, g.thrust_max);
        // Vertical anti-windup: at a thrust limit, no integration toward it (NED: a positive
        // velocity error asks for less thrust).
        if (collective <= g.thrust_min && vel_err[2] >= 0.0)
            || (collective >= g.thrust_max && vel_err[2] <= 0.0)
        {
            vel_err[2] = 0.0;
        }
        // Horizontal anti-windup: track what the limited thrust vector produces.
        let thrust = -body_z * collective;
        let produced = Vector3::new(thrust[0], thrust[1], 0.0) / self.mass;
        let wanted_xy = Vector3::new(acc_sp[0], acc_sp[1], 0.0);
        let limited = if wanted_xy.norm_squared() > produced.norm_squared() {
            produced
        } else {
            wanted_xy
        };
        let arw = 2.0 / g.vel_p[0].max(1e-6);
        for i in 0..2 {
            vel_err[i] -= arw * (wanted_xy[i] - limited[i]);
        }
        for i in 0..3 {
            self.vel_int[i] += vel_err[i] * g.vel_i[i] * dt;
        }
        self.vel_int[2] = self.vel_int[2].clamp(-self.gravity, self.gravity);
        ThrustSetpoint {
            acceleration: acc_sp,
            body_z,
            collective,
        }
    }
}

impl Snapshotable for PositionControl {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.matrix(&mut self.vel_int);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cascade::CascadeConfig;
    use crate::model::VehicleParams;

    #[test]
    fn tilt_is_limited_keeping_the_azimuth() {
        let z = Vector3::new(1.0, 1.0, 0.2).normalize();
        let l = limit_tilt(&z, 45f64.to_radians());
        assert!((l.norm() - 1.0).abs() < 1e-12);
        assert!((l[2] - 45f64.to_radians().cos()).abs() < 1e-12);
        assert!((l[0] - l[1]).abs() < 1e-12 && l[0] > 0.0);
        let small = Vector3::new(0.1, 0.0, 1.0).normalize();
        assert_eq!(limit_tilt(&small, 0.5), small);
    }

    #[test]
    fn at_hover_on_the_reference_the_thrust_is_the_weight() {
        let p = VehicleParams::PAPER;
        let g = CascadeConfig::default().gains(&p).expect("gains");
        let mut c = PositionControl::new(g, p.mass, p.g);
        let zero = Vector3::zeros();
        let here = Vector3::new(1.0, 2.0, -3.0);
        let t = c.update(&here, &zero, &zero, &here, &zero, &zero, 0.01);
        assert!((t.collective - p.mass * p.g).abs() < 1e-12);
        assert_eq!(t.body_z, Vector3::new(0.0, 0.0, 1.0));
    }
}
