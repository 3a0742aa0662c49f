//! PX4's `AttitudeControl` and `ControlMath::bodyzToAttitude`: the attitude set-point from the
//! thrust direction and the yaw set-point, and the quaternion P law with the reduced-attitude
//! / yaw-weighting structure: the thrust direction (roll, pitch) is corrected first and in
//! full, the heading only by the yaw weight's share of the remaining rotation, so a large yaw
//! error never tilts the thrust away from where the position loop wants it.
//!
//! Frames: NED world, body x forward, z down; R = Rz(ψ)·Ry(θ)·Rx(φ) maps body to world, as
//! nalgebra's `UnitQuaternion::from_euler_angles(φ, θ, ψ)`.

use super::config::CascadeGains;
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// The attitude whose body z axis is `body_z` (NED unit vector) and whose heading is `yaw`.
pub fn body_z_to_attitude(body_z: &Vector3<f64>, yaw: f64) -> UnitQuaternion<f64> {
    let mut z = *body_z;
    if z.norm_squared() < 1e-12 {
        z = Vector3::new(0.0, 0.0, 1.0);
    }
    let z = z.normalize();
    let y_c = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    let mut x = y_c.cross(&z);
    if z[2] < 0.0 {
        x = -x;
    }
    if z[2].abs() < 1e-6 || x.norm_squared() < 1e-12 {
        x = Vector3::new(0.0, 0.0, 1.0);
    }
    let x = x.normalize();
    let y = z.cross(&x);
    let m = Matrix3::from_columns(&[x, y, z]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// Canonical form (w ≥ 0) of a quaternion.
fn canonical(q: Quaternion<f64>) -> Quaternion<f64> {
    if q.w < 0.0 {
        -q
    } else {
        q
    }
}

#[derive(Debug, Clone)]
pub struct AttitudeControl {
    p: Vector3<f64>,
    yaw_weight: f64,
    rate_max: Vector3<f64>,
}

impl AttitudeControl {
    pub fn new(g: &CascadeGains) -> Self {
        Self {
            p: Vector3::from(g.att_p),
            yaw_weight: g.yaw_weight,
            rate_max: Vector3::from(g.rate_max),
        }
    }

    /// Body-rate set-point (rad/s) for the attitude `q`, set-point `qd` and the yaw-rate
    /// feed-forward `yaw_rate_ff` (rad/s about the world's z axis).
    pub fn update(
        &self,
        q: &UnitQuaternion<f64>,
        qd: &UnitQuaternion<f64>,
        yaw_rate_ff: f64,
    ) -> Vector3<f64> {
        let e_z = q * Vector3::z();
        let e_z_d = qd * Vector3::z();
        // The shortest world-frame rotation from the current thrust axis to the desired one,
        // applied to the current attitude: the reduced desired attitude.
        let qd_red = match UnitQuaternion::rotation_between(&e_z, &e_z_d) {
            Some(r)
                if r.quaternion().i.abs() < 1.0 - 1e-5 && r.quaternion().j.abs() < 1.0 - 1e-5 =>
            {
                r * q
            }
            // Opposite axes: full attitude control generates no yaw input anyway.
            _ => *qd,
        };
        // The rest is a rotation about the body z axis: take the yaw weight's share of it.
        let mix = canonical((qd_red.inverse() * qd).into_inner());
        let w = mix.w.clamp(-1.0, 1.0);
        let k = mix.k.clamp(-1.0, 1.0);
        let part = Quaternion::new(
            (self.yaw_weight * w.acos()).cos(),
            0.0,
            0.0,
            (self.yaw_weight * k.asin()).sin(),
        );
        let qd_mixed = qd_red * UnitQuaternion::from_quaternion(part);
        let qe = canonical((q.inverse() * qd_mixed).into_inner());
        let eq = Vector3::new(qe.i, qe.j, qe.k) * 2.0;
        let mut rates = eq.component_mul(&self.p);
        // Yaw-rate feed-forward about the world z axis, in body axes.
        rates += (q.inverse() * Vector3::z()) * yaw_rate_ff;
        for i in 0..3 {
            rates[i] = rates[i].clamp(-self.rate_max[i], self.rate_max[i]);
        }
        rates
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cascade::CascadeConfig;
    use crate::model::VehicleParams;

    fn control() -> AttitudeControl {
        let g = CascadeConfig::default()
            .gains(&VehicleParams::PAPER)
            .expect("gains");
        AttitudeControl::new(&g)
    }

    #[test]
    fn the_set_point_has_the_thrust_axis_and_the_heading() {
        let z = Vector3::new(0.2, -0.1, 1.0).normalize();
        let q = body_z_to_attitude(&z, 0.7);
        assert!(((q * Vector3::z()) - z).norm() < 1e-12);
        let (_, _, yaw) = q.euler_angles();
        assert!((yaw - 0.7).abs() < 0.05, "{yaw}");
        let level = body_z_to_attitude(&Vector3::z(), -1.2);
        let (r, p, y) = level.euler_angles();
        assert!(r.abs() < 1e-12 && p.abs() < 1e-12 && (y + 1.2).abs() < 1e-12);
    }

    #[test]
    fn small_errors_give_p_times_the_angle_and_yaw_is_weighted_not_lost() {
        let c = control();
        let q = UnitQuaternion::identity();
        let roll = UnitQuaternion::from_euler_angles(0.01, 0.0, 0.0);
        let r = c.update(&q, &roll, 0.0);
        assert!((r[0] - 6.5 * 0.01).abs() < 1e-4, "{r}");
        assert!(r[1].abs() < 1e-9 && r[2].abs() < 1e-9);
        // Yaw: P_yaw/w applied to w's share of the error: P_yaw·error for small errors.
        let yaw = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01);
        let r = c.update(&q, &yaw, 0.0);
        assert!((r[2] - 2.8 * 0.01).abs() < 1e-4, "{r}");
        // A large yaw error does not tilt: roll and pitch rates stay zero.
        let big = UnitQuaternion::from_euler_angles(0.0, 0.0, 2.5);
        let r = c.update(&q, &big, 0.0);
        assert!(r[0].abs() < 1e-9 && r[1].abs() < 1e-9 && r[2] > 0.0, "{r}");
    }
}
