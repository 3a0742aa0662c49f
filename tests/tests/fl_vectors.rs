//! The model against the independently derived test vectors of `data/fl_vectors.json`
//! (sympy, MATH.md §9): b, Δ, Δ⁻¹, det, the plant derivative, the solve and the rotor forces.

use nalgebra::{SVector, Vector3, Vector4};
mod common;

use common::{airframe_of, load_of};
use control_core::model::{self, Aero, FlState, VehicleParams};
use plant_sim::dynamics;
use serde_json::Value;

const TOL: f64 = 1e-9;

fn load() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/data/fl_vectors.json");
    let text = std::fs::read_to_string(path).expect("test data present");
    serde_json::from_str(&text).expect("valid json")
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn arr(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(f).collect()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1.0)
}

fn check(name: &str, got: &[f64], want: &[f64], worst: &mut f64) {
    assert_eq!(got.len(), want.len(), "{name}");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let e = rel(*g, *w);
        *worst = worst.max(e);
        assert!(e < TOL, "{name}[{i}]: got {g}, want {w} (rel {e:e})");
    }
}

fn params(v: &Value) -> VehicleParams {
    let p = &v["params"];
    VehicleParams {
        mass: f(&p["m"]),
        ix: f(&p["Ix"]),
        iy: f(&p["Iy"]),
        iz: f(&p["Iz"]),
        d: f(&p["d"]),
        mu: f(&p["mu"]),
        g: f(&p["g"]),
        f_max: 5.0,
    }
}

fn state14(s: &Value) -> SVector<f64, 14> {
    let names = [
        "x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "zeta", "xi", "p", "q", "r",
    ];
    SVector::<f64, 14>::from_iterator(names.iter().map(|n| f(&s[*n])))
}

fn aero(e: &Value) -> Aero {
    match e.get("aero") {
        None => Aero::ZERO,
        Some(a) => Aero {
            force: Vector3::new(f(&a["ax"]), f(&a["ay"]), f(&a["az"])),
            moment: Vector3::new(f(&a["ap"]), f(&a["aq"]), f(&a["ar"])),
            force_dd: Vector3::new(f(&a["ax_dd"]), f(&a["ay_dd"]), f(&a["az_dd"])),
        },
    }
}

fn row_major(m: &nalgebra::Matrix4<f64>) -> Vec<f64> {
    (0..4)
        .flat_map(|i| (0..4).map(move |j| m[(i, j)]))
        .collect()
}

#[test]
fn model_matches_reference_vectors() {
    let data = load();
    // The paper's parameters are what the file was generated with.
    assert_eq!(params(&data), VehicleParams::PAPER);
    let p = params(&data);
    let mut worst = 0.0f64;
    let mut count = 0;
    for key in ["vectors", "vectors_aero"] {
        for e in data[key].as_array().expect("vectors") {
            let x = state14(&e["state"]);
            let a = aero(e);
            let euler = Vector3::new(x[3], x[4], x[5]);
            let s = FlState {
                euler,
                rates: Vector3::new(x[11], x[12], x[13]),
                zeta: x[9],
                xi: x[10],
            };
            let tau = Vector4::from_column_slice(&arr(&e["tau"]));
            let b = model::b_vector(&p, &s, &a);
            check("b", b.as_slice(), &arr(&e["b"]), &mut worst);
            let d = model::delta_matrix(&p, &euler, x[9]);
            check("Delta", &row_major(&d), &arr(&e["Delta"]), &mut worst);
            let di = model::delta_inverse(&p, &euler, x[9]);
            check(
                "Delta_inv",
                &row_major(&di),
                &arr(&e["Delta_inv"]),
                &mut worst,
            );
            check(
                "det",
                &[model::delta_det(&p, &euler, x[9])],
                &[f(&e["det"])],
                &mut worst,
            );
            // det relative to its own size (|det| ~ 1e6, so the max(|ref|, 1) floor is moot).
            let xdot = dynamics::extended_derivative(&airframe_of(&p), &x, &tau, &load_of(&a));
            check("xdot", xdot.as_slice(), &arr(&e["xdot"]), &mut worst);
            let hd = b + d * tau;
            check(
                "outputs_highest_derivs",
                hd.as_slice(),
                &arr(&e["outputs_highest_derivs"]),
                &mut worst,
            );
            let v = Vector4::from_column_slice(&arr(&e["solve_v"]));
            let t = model::solve_delta(&p, &euler, x[9], &v);
            check("solve_tau", t.as_slice(), &arr(&e["solve_tau"]), &mut worst);
            let u = Vector4::new(x[9], tau[1], tau[2], tau[3]);
            let forces = model::allocate(&p, &u);
            check(
                "rotor_forces",
                &forces,
                &arr(&e["rotor_forces_u1zeta_u2tau2_u3tau3_u4tau4"]),
                &mut worst,
            );
            count += 1;
        }
    }
    assert_eq!(count, 24);
    eprintln!("fl_vectors: {count} states, worst relative error {worst:e}");
}

#[test]
fn paper_determinant_formula_is_wrong() {
    // Eq. (8) prints d³; the vectors carry it for reference. Ours must differ from it by d.
    let data = load();
    let p = params(&data);
    let e = &data["vectors"][0];
    let x = state14(&e["state"]);
    let det = model::delta_det(&p, &Vector3::new(x[3], x[4], x[5]), x[9]);
    let paper = f(&e["det_paper_eq8"]);
    assert!(rel(paper / det, p.d) < 1e-12);
}
