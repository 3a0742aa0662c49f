//! The corrected quadcopter model of MATH.md: rotation, b(x), Δ(x), det Δ, Δ⁻¹, the cheap
//! Δ-solve and the motor allocation. All formulas are the verified vector forms, not the
//! paper's appendix (whose rows 2–4 carry typos).

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// Vehicle parameters (paper eq. (31) plus gravity and the rotor force limit).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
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
    /// Largest force one rotor can produce (N); the admissible range is [0, f_max].
    pub f_max: f64,
}

impl VehicleParams {
    /// The paper's quadcopter, eq. (31), with g = 9.81 and f_max = 5 N.
    pub const PAPER: VehicleParams = VehicleParams {
        mass: 0.65,
        ix: 0.0073,
        iy: 0.0073,
        iz: 0.013,
        d: 0.23,
        mu: 0.05,
        g: 9.81,
        f_max: 5.0,
    };

    /// Total thrust that balances gravity.
    pub fn hover_thrust(&self) -> f64 {
        self.mass * self.g
    }
}

/// Aerodynamic terms: forces in NED (N), moments about the body axes (N·m) and the second time
/// derivatives of the forces, which is all of the force that enters b(x) (MATH.md §3).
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

/// Euler angles (ZYX) in the order roll φ, pitch θ, yaw ψ.
pub type Euler = Vector3<f64>;

/// Body-to-NED rotation R = Rz(ψ) Ry(θ) Rx(φ).
pub fn rotation(euler: &Euler) -> Matrix3<f64> {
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
pub fn euler_rates(euler: &Euler, rates: &Vector3<f64>) -> Vector3<f64> {
    let (sf, cf) = euler[0].sin_cos();
    let (st, ct) = euler[1].sin_cos();
    let (p, q, r) = (rates[0], rates[1], rates[2]);
    let a = q * sf + r * cf;
    Vector3::new(p + st / ct * a, q * cf - r * sf, a / ct)
}

/// The part of the extended state that b(x) and Δ(x) depend on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlState {
    pub euler: Euler,
    /// Body rates p, q, r (rad/s).
    pub rates: Vector3<f64>,
    /// Thrust ζ = u1 (N) and its derivative ξ (N/s), the dynamic-extension states.
    pub zeta: f64,
    pub xi: f64,
}

/// b(x) of `[x'''', y'''', z'''', ψ''] = b(x) + Δ(x) τ` (MATH.md §3, vector form).
pub fn b_vector(p: &VehicleParams, s: &FlState, aero: &Aero) -> Vector4<f64> {
    let (ix, iy, iz, m) = (p.ix, p.iy, p.iz, p.mass);
    let (pr, qr, rr) = (s.rates[0], s.rates[1], s.rates[2]);
    let (zeta, xi) = (s.zeta, s.xi);
    let (ap, aq, ar) = (aero.moment[0], aero.moment[1], aero.moment[2]);
    let r = rotation(&s.euler);
    let w = Vector3::new(
        zeta * ((iy + iz - ix) * pr * rr + aq) / iy + 2.0 * xi * qr,
        zeta * ((ix - iy + iz) * qr * rr - ap) / ix - 2.0 * xi * pr,
        -zeta * (pr * pr + qr * qr),
    );
    let lin = (aero.force_dd - r * w) / m;
    let (sf, cf) = s.euler[0].sin_cos();
    let (st, ct) = s.euler[1].sin_cos();
    let tt = st / ct;
    let qd0 = ((iz - ix) * pr * rr + aq) / iy;
    let rd0 = ((ix - iy) * pr * qr + ar) / iz;
    let phi2 = 2.0 * s.euler[0];
    let b4 = (sf * qd0 + cf * rd0 + pr * (qr * cf - rr * sf)) / ct
        + tt / ct * (phi2.sin() * (qr * qr - rr * rr) + 2.0 * phi2.cos() * qr * rr);
    Vector4::new(lin[0], lin[1], lin[2], b4)
}

/// Δ(x) (MATH.md §3). Contains no aero terms.
pub fn delta_matrix(p: &VehicleParams, euler: &Euler, zeta: f64) -> Matrix4<f64> {
    let r = rotation(euler);
    let (m, d) = (p.mass, p.d);
    let (sf, cf) = euler[0].sin_cos();
    let ct = euler[1].cos();
    let mut out = Matrix4::zeros();
    for i in 0..3 {
        out[(i, 0)] = -r[(i, 2)] / m;
        out[(i, 1)] = d * zeta * r[(i, 1)] / (m * p.ix);
        out[(i, 2)] = -d * zeta * r[(i, 0)] / (m * p.iy);
    }
    out[(3, 2)] = d * sf / (p.iy * ct);
    out[(3, 3)] = cf / (p.iz * ct);
    out
}

/// det Δ = −d² ζ² cφ / (m³ Ix Iy Iz cθ) (the paper's eq. (8) prints d³).
pub fn delta_det(p: &VehicleParams, euler: &Euler, zeta: f64) -> f64 {
    -p.d * p.d * zeta * zeta * euler[0].cos()
        / (p.mass.powi(3) * p.ix * p.iy * p.iz * euler[1].cos())
}

/// Closed-form Δ⁻¹ (MATH.md §4).
pub fn delta_inverse(p: &VehicleParams, euler: &Euler, zeta: f64) -> Matrix4<f64> {
    let r = rotation(euler);
    let (m, d) = (p.mass, p.d);
    let tf = euler[0].tan();
    let mut out = Matrix4::zeros();
    for j in 0..3 {
        out[(0, j)] = -m * r[(j, 2)];
        out[(1, j)] = m * p.ix / (d * zeta) * r[(j, 1)];
        out[(2, j)] = -m * p.iy / (d * zeta) * r[(j, 0)];
        out[(3, j)] = m * p.iz * tf / zeta * r[(j, 0)];
    }
    out[(3, 3)] = p.iz * euler[1].cos() / euler[0].cos();
    out
}

/// Solves Δ(x) τ = v without forming an inverse: Δ is block lower-triangular and its top block
/// is a rotation times a diagonal (MATH.md §4).
pub fn solve_delta(p: &VehicleParams, euler: &Euler, zeta: f64, v: &Vector4<f64>) -> Vector4<f64> {
    let r = rotation(euler);
    let c = r.transpose() * Vector3::new(v[0], v[1], v[2]);
    let (m, d) = (p.mass, p.d);
    let tau1 = -m * c[2];
    let tau2 = m * p.ix * c[1] / (d * zeta);
    let tau3 = -m * p.iy * c[0] / (d * zeta);
    let tau4 = p.iz * (euler[1].cos() * v[3] - d * euler[0].sin() * tau3 / p.iy) / euler[0].cos();
    Vector4::new(tau1, tau2, tau3, tau4)
}

/// Rotor forces f1..f4 from (u1, u2, u3, u4) (inverse of eq. (3), MATH.md §7).
pub fn allocate(p: &VehicleParams, u: &Vector4<f64>) -> [f64; 4] {
    let (u1, u2, u3, u4) = (u[0], u[1], u[2], u[3]);
    let k = u4 / (4.0 * p.mu);
    [
        u1 / 4.0 + u3 / 2.0 - k,
        u1 / 4.0 + u2 / 2.0 + k,
        u1 / 4.0 - u3 / 2.0 - k,
        u1 / 4.0 - u2 / 2.0 + k,
    ]
}

/// (u1, u2, u3, u4) from rotor forces (eq. (3)): thrust, roll and pitch force differences, yaw
/// moment. The roll and pitch moments are d·u2 and d·u3.
pub fn mix(p: &VehicleParams, f: &[f64; 4]) -> Vector4<f64> {
    Vector4::new(
        f[0] + f[1] + f[2] + f[3],
        f[1] - f[3],
        f[0] - f[2],
        p.mu * (-f[0] + f[1] - f[2] + f[3]),
    )
}

/// Derivatives of the position output computed from the state with the nominal model and
/// without aerodynamic forces, as the standard FL law has to: (y'', y''').
pub fn nominal_position_derivatives(
    p: &VehicleParams,
    s: &FlState,
) -> (Vector3<f64>, Vector3<f64>) {
    let r = rotation(&s.euler);
    let n = r.column(2).into_owned();
    let n_dot = r * Vector3::new(s.rates[1], -s.rates[0], 0.0);
    let acc = Vector3::new(0.0, 0.0, p.g) - n * (s.zeta / p.mass);
    let jerk = -(n * s.xi + n_dot * s.zeta) / p.mass;
    (acc, jerk)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn allocation_inverts_mixing() {
        let p = VehicleParams::PAPER;
        let u = Vector4::new(6.3, 0.2, -0.1, 0.01);
        let back = mix(&p, &allocate(&p, &u));
        assert!((back - u).norm() < 1e-12);
    }

    #[test]
    fn hover_forces_are_a_quarter_of_weight() {
        let p = VehicleParams::PAPER;
        let f = allocate(&p, &Vector4::new(p.hover_thrust(), 0.0, 0.0, 0.0));
        for fi in f {
            assert!((fi - 1.594125).abs() < 1e-9);
        }
    }

    #[test]
    fn solve_matches_inverse_and_delta() {
        let p = VehicleParams::PAPER;
        let e = Vector3::new(0.3, -0.2, 1.1);
        let zeta = 5.5;
        let v = Vector4::new(1.0, -2.0, 0.5, 0.3);
        let tau = solve_delta(&p, &e, zeta, &v);
        assert!((delta_matrix(&p, &e, zeta) * tau - v).norm() < 1e-9);
        assert!((delta_inverse(&p, &e, zeta) * v - tau).norm() < 1e-12);
        let det = delta_matrix(&p, &e, zeta).determinant();
        assert!((det - delta_det(&p, &e, zeta)).abs() < 1e-9 * det.abs());
    }
}
