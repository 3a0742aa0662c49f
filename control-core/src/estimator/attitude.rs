//! Attitude filter: gyro integration (unit quaternion) corrected Mahony-style by two vector
//! references, with an integral gyro-bias estimate.
//! - Tilt: the measured specific force rotated to NED, R̂ f_b, is pulled towards the specific
//!   force the position observer believes in, R̂ f_b − b̂_n (b̂_n: its NED acceleration bias).
//!   A quadrotor's accelerometer alone cannot show tilt (it mostly measures thrust along −z_b),
//!   so the reference comes from the GPS-corrected observer. Only the horizontal part of the
//!   correction is used: the accelerometer must not steer the heading.
//! - Heading: the tilt-compensated magnetometer against the known NED field direction.

use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::{UnitQuaternion, Vector3};

#[derive(Debug, Clone)]
pub struct AttitudeFilter {
    q: UnitQuaternion<f64>,
    gyro_bias: Vector3<f64>,
    mag_ref: Vector3<f64>,
    tilt_gain: f64,
    yaw_gain: f64,
    bias_gain: f64,
    /// Rotation rate the last correction applied (body frame, rad/s), for the observer's
    /// bias transfer.
    last_correction: Vector3<f64>,
    learn_bias: bool,
}

/// Largest gyro-bias estimate the integral may reach (rad/s): a safety bound, far above any
/// calibrated MEMS gyro.
const MAX_GYRO_BIAS: f64 = 0.1;

impl AttitudeFilter {
    pub fn new(
        euler0: &Vector3<f64>,
        mag_ref_ned: &Vector3<f64>,
        tilt_gain: f64,
        yaw_gain: f64,
        bias_gain: f64,
    ) -> Self {
        Self {
            q: UnitQuaternion::from_euler_angles(euler0[0], euler0[1], euler0[2]),
            gyro_bias: Vector3::zeros(),
            mag_ref: *mag_ref_ned,
            tilt_gain,
            yaw_gain,
            bias_gain,
            last_correction: Vector3::zeros(),
            learn_bias: true,
        }
    }

    /// Turns the gyro-bias integral on or off: after an outage the tilt error is large and
    /// its corrections are not a bias; integrating them winds the bias up, and the tilt error
    /// it then holds (bias / tilt gain) outlasts the outage by many seconds.
    pub fn set_bias_learning(&mut self, on: bool) {
        self.learn_bias = on;
    }

    /// Restarts at `euler`, keeping the learned gyro bias (a property of the sensor).
    pub fn restart(&mut self, euler: &Vector3<f64>) {
        self.q = UnitQuaternion::from_euler_angles(euler[0], euler[1], euler[2]);
        self.last_correction = Vector3::zeros();
    }

    pub fn quaternion(&self) -> &UnitQuaternion<f64> {
        &self.q
    }

    /// Roll, pitch, yaw (ZYX).
    pub fn euler(&self) -> Vector3<f64> {
        let (r, p, y) = self.q.euler_angles();
        Vector3::new(r, p, y)
    }

    pub fn gyro_bias(&self) -> &Vector3<f64> {
        &self.gyro_bias
    }

    pub fn last_correction(&self) -> &Vector3<f64> {
        &self.last_correction
    }

    /// Bias-corrected body rates.
    pub fn rates(&self, gyro: &Vector3<f64>) -> Vector3<f64> {
        gyro - self.gyro_bias
    }

    /// Integrates the bias-corrected gyro only (no correction, no bias learning).
    pub fn coast(&mut self, dt: f64, gyro: &Vector3<f64>) {
        self.last_correction = Vector3::zeros();
        self.q *= UnitQuaternion::from_scaled_axis((gyro - self.gyro_bias) * dt);
    }

    /// One update over `dt` with the gyro, the measured specific force, the NED bias the
    /// position observer currently attributes to the accelerometer, and the magnetometer
    /// (`None`: lost, so the heading runs on the gyro alone).
    pub fn update(
        &mut self,
        dt: f64,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
        accel_bias_ned: &Vector3<f64>,
        mag: Option<&Vector3<f64>>,
    ) {
        let r = self.q.to_rotation_matrix();
        let s_meas = r * accel;
        let s_ref = s_meas - accel_bias_ned;
        let mut e_ned = Vector3::zeros();
        let den = s_meas.norm() * s_ref.norm();
        if den > 1.0 {
            let c = s_meas.cross(&s_ref) / den;
            e_ned[0] = self.tilt_gain * c[0];
            e_ned[1] = self.tilt_gain * c[1];
        }
        if let Some(mag) = mag {
            let m = r * mag;
            let (mh, rh) = (
                Vector3::new(m[0], m[1], 0.0),
                Vector3::new(self.mag_ref[0], self.mag_ref[1], 0.0),
            );
            let den = mh.norm() * rh.norm();
            if den > 1e-6 {
                e_ned[2] = self.yaw_gain * mh.cross(&rh)[2] / den;
            }
        }
        let e_body = r.inverse() * e_ned;
        if self.learn_bias {
            self.gyro_bias -= e_body * (self.bias_gain * dt);
        }
        self.gyro_bias = self
            .gyro_bias
            .map(|b| b.clamp(-MAX_GYRO_BIAS, MAX_GYRO_BIAS));
        self.last_correction = e_body;
        let omega = gyro - self.gyro_bias + e_body;
        self.q *= UnitQuaternion::from_scaled_axis(omega * dt);
    }
}

impl Snapshotable for AttitudeFilter {
    fn snapshot(&mut self, s: &mut Snapshot) {
        let c = self.q.as_ref().coords;
        let mut q = [c[0], c[1], c[2], c[3]];
        s.f64s(&mut q);
        if s.is_loading() && !s.faulted() {
            let raw = nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]);
            if (raw.norm() - 1.0).abs() > 1e-6 {
                s.refuse("attitude quaternion (not of unit norm)");
            } else {
                // As saved, not renormalized: a resumed filter continues bit for bit.
                self.q = UnitQuaternion::new_unchecked(raw);
            }
        }
        s.matrix(&mut self.gyro_bias);
        if self.gyro_bias.iter().any(|b| b.abs() > MAX_GYRO_BIAS) {
            s.refuse("gyro bias (beyond its bound)");
        }
        s.matrix(&mut self.last_correction);
        s.bool(&mut self.learn_bias);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::rotation;

    #[test]
    fn euler_convention_matches_model() {
        let e = Vector3::new(0.3, -0.2, 1.1);
        let f = AttitudeFilter::new(&e, &Vector3::x(), 1.0, 1.0, 0.0);
        let r = f.quaternion().to_rotation_matrix();
        assert!((r.matrix() - rotation(&e)).norm() < 1e-12);
        assert!((f.euler() - e).norm() < 1e-12);
    }

    #[test]
    fn heading_error_converges_from_magnetometer() {
        let mag_ref = Vector3::new(0.5, 0.0, 0.866);
        let mut f = AttitudeFilter::new(&Vector3::new(0.0, 0.0, 0.3), &mag_ref, 0.5, 1.0, 0.0);
        // Truly level and heading 0: body-frame field equals the NED field.
        for _ in 0..2000 {
            f.update(
                0.01,
                &Vector3::zeros(),
                &Vector3::new(0.0, 0.0, -9.81),
                &Vector3::zeros(),
                Some(&mag_ref),
            );
        }
        assert!(f.euler()[2].abs() < 1e-3, "{}", f.euler()[2]);
    }

    #[test]
    fn without_the_magnetometer_the_heading_runs_on_the_gyro() {
        let mag_ref = Vector3::new(0.5, 0.0, 0.866);
        let mut f = AttitudeFilter::new(&Vector3::new(0.0, 0.0, 0.3), &mag_ref, 0.5, 1.0, 0.1);
        let r = Vector3::new(0.0, 0.0, 0.2);
        for _ in 0..100 {
            f.update(
                0.01,
                &r,
                &Vector3::new(0.0, 0.0, -9.81),
                &Vector3::zeros(),
                None,
            );
        }
        // 0.3 rad plus 1 s at 0.2 rad/s; the level tilt is untouched.
        assert!((f.euler()[2] - 0.5).abs() < 1e-9, "{}", f.euler());
        assert!(f.euler().xy().norm() < 1e-9, "{}", f.euler());
        assert_eq!(f.gyro_bias()[2], 0.0);
    }

    #[test]
    fn learns_a_constant_gyro_bias() {
        let mag_ref = Vector3::new(0.5, 0.0, 0.866);
        let bias = Vector3::new(2e-3, -1e-3, 1.5e-3);
        let mut f = AttitudeFilter::new(&Vector3::zeros(), &mag_ref, 1.0, 1.0, 0.3);
        let f_b = Vector3::new(0.0, 0.0, -9.81);
        for _ in 0..6000 {
            // A perfect position observer: it attributes to "bias" exactly what the attitude
            // error makes R̂ f_b differ from the true NED specific force.
            let b_n = f.quaternion().to_rotation_matrix() * f_b - f_b;
            f.update(0.01, &bias, &f_b, &b_n, Some(&mag_ref));
        }
        assert!((f.gyro_bias() - bias).norm() < 1e-5, "{}", f.gyro_bias());
        assert!(f.euler().norm() < 1e-4, "{}", f.euler());
    }

    #[test]
    fn tilt_moves_to_explain_a_horizontal_bias() {
        // The observer says the NED specific force has an extra +x component it cannot explain:
        // the filter pitches so that R f_b moves towards the reference.
        let mut f = AttitudeFilter::new(&Vector3::zeros(), &Vector3::x(), 0.5, 0.0, 0.0);
        let bias = Vector3::new(0.1, 0.0, 0.0);
        for _ in 0..10 {
            f.update(
                0.01,
                &Vector3::zeros(),
                &Vector3::new(0.0, 0.0, -9.81),
                &bias,
                Some(&Vector3::x()),
            );
        }
        let s = f.quaternion().to_rotation_matrix() * Vector3::new(0.0, 0.0, -9.81);
        assert!(s[0] < 0.0, "R f_b should move towards −bias: {s}");
    }
}
