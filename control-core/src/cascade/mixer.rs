//! Motor allocation with PX4's desaturation priorities (sequential desaturation, airmode
//! off): collective thrust and roll/pitch first, yaw with what is left. Thrust may be reduced
//! to make room for roll and pitch at the top but is never raised for them at the bottom
//! (there roll/pitch are scaled down instead), and yaw gets the largest share of its demand
//! that fits.

use super::rate::AxisSaturation;
use crate::model::{self, VehicleParams};
use nalgebra::{Vector3, Vector4};

/// What the mixer commanded and which torque demands it could not meet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mixed {
    pub rotor_forces: [f64; 4],
    /// (ζ, u2, u3, u4) actually commanded (thrust, roll and pitch force differences, yaw moment).
    pub u: Vector4<f64>,
    pub saturation: [AxisSaturation; 3],
}

/// Allocates collective thrust `zeta` (N) and body torques `torque` (N·m).
pub fn mix(p: &VehicleParams, zeta: f64, torque: &Vector3<f64>) -> Mixed {
    let f_max = p.f_max;
    let rp = model::allocate(p, &Vector4::new(0.0, torque[0] / p.d, torque[1] / p.d, 0.0));
    let yaw = model::allocate(p, &Vector4::new(0.0, 0.0, 0.0, torque[2]));
    let (rp_min, rp_max) = rp
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &f| {
            (lo.min(f), hi.max(f))
        });
    // Roll/pitch scale: the spread must fit the rotor range …
    let mut s: f64 = 1.0;
    if rp_max - rp_min > f_max {
        s = f_max / (rp_max - rp_min);
    }
    // … the thrust is lowered to make room at the top …
    let mut t = (zeta / 4.0).clamp(0.0, f_max);
    if t + s * rp_max > f_max {
        t = f_max - s * rp_max;
    }
    // … and never raised at the bottom: roll/pitch give way there.
    if t + s * rp_min < 0.0 && rp_min < 0.0 {
        s = s.min(t / -rp_min).max(0.0);
    }
    let base: [f64; 4] = std::array::from_fn(|i| t + s * rp[i]);
    // Yaw: the largest share λ ∈ [0, 1] that keeps every rotor in range.
    let mut lambda: f64 = 1.0;
    for i in 0..4 {
        if yaw[i] > 0.0 && base[i] + yaw[i] > f_max {
            lambda = lambda.min((f_max - base[i]).max(0.0) / yaw[i]);
        } else if yaw[i] < 0.0 && base[i] + yaw[i] < 0.0 {
            lambda = lambda.min(base[i].max(0.0) / -yaw[i]);
        }
    }
    let rotor_forces: [f64; 4] = std::array::from_fn(|i| base[i] + lambda * yaw[i]);
    let u = model::mix(p, &rotor_forces);
    let sat = |scaled: bool, demand: f64| AxisSaturation {
        positive: scaled && demand > 0.0,
        negative: scaled && demand < 0.0,
    };
    Mixed {
        rotor_forces,
        u,
        saturation: [
            sat(s < 1.0, torque[0]),
            sat(s < 1.0, torque[1]),
            sat(lambda < 1.0, torque[2]),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn within_range_it_is_the_plain_allocation() {
        let p = VehicleParams::PAPER;
        let m = mix(&p, 6.0, &Vector3::new(0.02, -0.01, 0.005));
        let want = model::allocate(&p, &Vector4::new(6.0, 0.02 / p.d, -0.01 / p.d, 0.005));
        for (got, want) in m.rotor_forces.iter().zip(want) {
            assert!((got - want).abs() < 1e-12);
        }
        assert_eq!(m.saturation, [AxisSaturation::default(); 3]);
    }

    #[test]
    fn yaw_yields_before_roll_and_pitch_and_nothing_leaves_the_range() {
        let p = VehicleParams::PAPER;
        // Near full thrust with a roll demand and a large yaw demand.
        let m = mix(&p, 18.0, &Vector3::new(0.3, 0.0, 0.5));
        for f in m.rotor_forces {
            assert!((0.0..=p.f_max + 1e-12).contains(&f), "{:?}", m.rotor_forces);
        }
        // Roll kept in full (thrust lowered for it), yaw cut.
        assert!((m.u[1] * p.d - 0.3).abs() < 1e-9, "{:?}", m.u);
        assert!(m.u[3] < 0.5 && m.saturation[2].positive);
        assert!(!m.saturation[0].positive);
        // At low thrust roll/pitch give way instead of raising the thrust.
        let m = mix(&p, 1.0, &Vector3::new(0.5, 0.0, 0.0));
        assert!((m.u[0] - 1.0).abs() < 1e-9, "{:?}", m.u);
        assert!(m.saturation[0].positive);
        for f in m.rotor_forces {
            assert!(f >= -1e-12);
        }
    }
}
