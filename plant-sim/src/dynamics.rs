//! The corrected model (MATH.md §1): state x y z φ θ ψ u v w p q r (NED position, ZYX Euler
//! angles, NED velocity, body rates), inputs u1..u4 of eq. (3).

use crate::airframe::{self, Aero, Airframe};
use nalgebra::{SVector, Vector3, Vector4};

/// 12-state plant vector: `[x, y, z, roll, pitch, yaw, u, v, w, p, q, r]`.
pub type PlantState = SVector<f64, 12>;

pub const POS: usize = 0;
pub const EULER: usize = 3;
pub const VEL: usize = 6;
pub const RATES: usize = 9;

pub fn position(s: &PlantState) -> Vector3<f64> {
    s.fixed_rows::<3>(POS).into_owned()
}
pub fn euler(s: &PlantState) -> Vector3<f64> {
    s.fixed_rows::<3>(EULER).into_owned()
}
pub fn velocity(s: &PlantState) -> Vector3<f64> {
    s.fixed_rows::<3>(VEL).into_owned()
}
pub fn rates(s: &PlantState) -> Vector3<f64> {
    s.fixed_rows::<3>(RATES).into_owned()
}

/// Rest state at `position` with heading `yaw`.
pub fn at_rest(position: [f64; 3], yaw: f64) -> PlantState {
    let mut s = PlantState::zeros();
    s[0] = position[0];
    s[1] = position[1];
    s[2] = position[2];
    s[5] = yaw;
    s
}

/// Time derivative of the plant state for generalized inputs u = (u1, u2, u3, u4).
pub fn derivative(p: &Airframe, s: &PlantState, u: &Vector4<f64>, aero: &Aero) -> PlantState {
    let e = euler(s);
    let w = rates(s);
    let (pr, qr, rr) = (w[0], w[1], w[2]);
    let n = airframe::rotation(&e).column(2).into_owned();
    let acc = (aero.force - n * u[0]) / p.mass + Vector3::new(0.0, 0.0, p.g);
    let er = airframe::euler_rates(&e, &w);
    let pd = ((p.iy - p.iz) * qr * rr + aero.moment[0] + p.d * u[1]) / p.ix;
    let qd = ((p.iz - p.ix) * pr * rr + aero.moment[1] + p.d * u[2]) / p.iy;
    let rd = ((p.ix - p.iy) * pr * qr + aero.moment[2] + u[3]) / p.iz;
    let mut d = PlantState::zeros();
    d.fixed_rows_mut::<3>(POS).copy_from(&velocity(s));
    d.fixed_rows_mut::<3>(EULER).copy_from(&er);
    d.fixed_rows_mut::<3>(VEL).copy_from(&acc);
    d[9] = pd;
    d[10] = qd;
    d[11] = rd;
    d
}

/// Rotor forces clipped to what the rotors can produce, [0, f_max].
pub fn clip_forces(p: &Airframe, f: &[f64; 4]) -> [f64; 4] {
    f.map(|fi| {
        if fi.is_finite() {
            fi.clamp(0.0, p.f_max)
        } else {
            0.0
        }
    })
}

/// The 14-state dynamically extended model (MATH.md §2, order x y z φ θ ψ u v w ζ ξ p q r) built
/// from this plant: u1 = ζ, ζ' = ξ, ξ' = τ1, u2..u4 = τ2..τ4. Used to check b(x) + Δ(x)τ against
/// the plant itself.
pub fn extended_derivative(
    p: &Airframe,
    x: &SVector<f64, 14>,
    tau: &Vector4<f64>,
    aero: &Aero,
) -> SVector<f64, 14> {
    let (s, zeta, xi) = split_extended(x);
    let d = derivative(p, &s, &Vector4::new(zeta, tau[1], tau[2], tau[3]), aero);
    let mut out = SVector::<f64, 14>::zeros();
    out.fixed_rows_mut::<9>(0).copy_from(&d.fixed_rows::<9>(0));
    out[9] = xi;
    out[10] = tau[0];
    out.fixed_rows_mut::<3>(11).copy_from(&d.fixed_rows::<3>(9));
    out
}

/// Splits a 14-state extended vector into (plant state, ζ, ξ).
pub fn split_extended(x: &SVector<f64, 14>) -> (PlantState, f64, f64) {
    let mut s = PlantState::zeros();
    s.fixed_rows_mut::<9>(0).copy_from(&x.fixed_rows::<9>(0));
    s.fixed_rows_mut::<3>(9).copy_from(&x.fixed_rows::<3>(11));
    (s, x[9], x[10])
}
