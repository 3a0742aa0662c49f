//! The simulated vehicle's rigid body, owned by the simulator: its true parameters, the
//! aerodynamic load acting on it, the rotation and Euler kinematics, and the rotor mixing of
//! eq. (3). Deliberately separate from the controller's model (`control-core`), which is the
//! controller's *belief* about the vehicle: tests hold the two against each other
//! (`tests/tests/finite_differences.rs`), and the plant may be richer than that belief.

use nalgebra::{Matrix3, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// The true vehicle (paper eq. (31) plus gravity and the rotor force limit); the scenario's
/// `[vehicle]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Airframe {
    /// Mass m (kg).
    pub mass: f64,
    /// Inertia about body x (N·m·s²).
    pub ix: f64,
    /// Inertia about body y (N·m·s²).
    pub iy: f64,
    /// Inertia about body z (N·m·s²).
    pub iz: f64,
    /// Arm length d from the centre of mass to a rotor (m).
    pub d: f64,
    /// Force-to-moment ratio μ (m).
    pub mu: f64,
    /// Gravity g (m/s²), acting along +z (NED, down).
    pub g: f64,
    /// Largest force one rotor can produce (N): physics clips to [0, f_max].
    pub f_max: f64,
}

impl Airframe {
    /// Total thrust that balances gravity.
    pub fn hover_thrust(&self) -> f64 {
        self.mass * self.g
    }
}

/// Aerodynamic load: forces in NED (N), moments about the body axes (N·m), and the second time
/// derivative of the forces (what of them enters the controller's b(x), reported beside it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Aero {
    pub force: Vector3<f64>,
    pub moment: Vector3<f64>,
    pub force_dd: Vector3<f64>,
}

impl Aero {
    pub const ZERO: Aero = Aero {
        force: Vector3::new(0.0, 0.0, 0.0),
        moment: Vector3::new(0.0, 0.0, 0.0),
        force_dd: Vector3::new(0.0, 0.0, 0.0),
    };
}
/// Body-to-NED rotation R = Rz(ψ) Ry(θ) Rx(φ).
pub fn rotation(euler: &Vector3<f64>) -> Matrix3<f64> {
    let (sf, cf) = euler[0].sin_cos();
    let (st, ct) = euler[1].sin_cos();
    let (sp, cp) = euler[2].sin_cos();
    Matrix3::new(
        cp * ct,
        cp * st * sf - sp * cf,
        cp * st * cf + sp * sf,
        sp * ct,
        sp * st * sf + cp * cf,
        sp * st * cf - cp * sf,
        -st,
        ct * sf,
        ct * cf,
    )
}

/// Euler-angle rates from body rates (corrected eq. (1): tanθ in the roll line).
pub fn euler_rates(euler: &Vector3<f64>, rates: &Vector3<f64>) -> Vector3<f64> {
    let (sf, cf) = euler[0].sin_cos();
    let (st, ct) = euler[1].sin_cos();
    let (p, q, r) = (rates[0], rates[1], rates[2]);
    let a = q * sf + r * cf;
    Vector3::new(p + st / ct * a, q * cf - r * sf, a / ct)
}

/// (u1, u2, u3, u4) from rotor forces (eq. (3)): thrust, roll and pitch force differences, yaw
/// moment. The roll and pitch moments are d·u2 and d·u3.
pub fn mix(p: &Airframe, f: &[f64; 4]) -> Vector4<f64> {
    Vector4::new(
        f[0] + f[1] + f[2] + f[3],
        f[1] - f[3],
        f[0] - f[2],
        p.mu * (-f[0] + f[1] - f[2] + f[3]),
    )
}
