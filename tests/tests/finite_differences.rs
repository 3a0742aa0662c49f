//! Independent check of b(x) and Δ(x) against the plant (MATH.md §8 recipe): along RK4
//! trajectories of the plant-sim model, dynamically extended, with smooth random τ(t),
//! b(x) + Δ(x) τ must equal finite-difference 4th derivatives of x, y, z and the 2nd of ψ.

use nalgebra::{SVector, Vector3, Vector4};
mod common;

use common::{airframe_of, load_of};
use control_core::model::{self, Aero, FlState, VehicleParams};
use plant_sim::dynamics;
use plant_sim::rk4::rk4_step;

/// splitmix64: a tiny seeded generator, enough for test inputs.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    fn sym(&mut self, a: f64) -> f64 {
        a * (2.0 * self.next() - 1.0)
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

/// Σ_k A_k sin(ω_k t + φ_k) per τ component; `mask` switches components on.
struct SmoothInput {
    terms: Vec<[(f64, f64, f64); 3]>,
}
impl SmoothInput {
    fn new(rng: &mut Rng, mask: [bool; 4]) -> Self {
        // MATH.md §8 amplitudes: larger moments tumble the open-loop vehicle towards θ = ±π/2
        // within 0.8 s, where the finite differences (not the model) lose their accuracy.
        let scale = [4.0, 0.05, 0.05, 0.01];
        let terms = (0..4)
            .map(|j| {
                let a = if mask[j] { scale[j] } else { 0.0 };
                [0; 3].map(|_| (rng.sym(a), rng.range(1.0, 8.0), rng.sym(3.0)))
            })
            .collect();
        Self { terms }
    }
    fn at(&self, t: f64) -> Vector4<f64> {
        Vector4::from_iterator(
            self.terms
                .iter()
                .map(|ts| ts.iter().map(|(a, w, p)| a * (w * t + p).sin()).sum()),
        )
    }
}

#[derive(Clone, Copy, Debug)]
enum AeroCase {
    Zero,
    Constant,
    Sine,
}

fn aero(case: AeroCase, t: f64) -> Aero {
    match case {
        AeroCase::Zero => Aero::ZERO,
        AeroCase::Constant => Aero {
            force: Vector3::new(0.7, -0.3, 0.4),
            moment: Vector3::new(0.005, -0.008, 0.01),
            force_dd: Vector3::zeros(),
        },
        AeroCase::Sine => {
            let w = [1.3, 2.1, 0.7];
            let a = [0.8, 0.5, -0.6];
            let f = Vector3::from_fn(|i, _| a[i] * (w[i] * t).sin());
            let fdd = Vector3::from_fn(|i, _| -a[i] * w[i] * w[i] * (w[i] * t).sin());
            Aero {
                force: f,
                moment: Vector3::new(
                    0.01 * (0.9 * t).sin(),
                    0.007 * (1.7 * t).cos(),
                    -0.005 * (0.4 * t).sin(),
                ),
                force_dd: fdd,
            }
        }
    }
}

fn random_state(rng: &mut Rng) -> SVector<f64, 14> {
    let mut x = SVector::<f64, 14>::zeros();
    for i in 0..3 {
        x[i] = rng.sym(5.0);
        x[6 + i] = rng.sym(2.0);
        x[11 + i] = rng.sym(0.8);
    }
    x[3] = rng.sym(0.5);
    x[4] = rng.sym(0.5);
    x[5] = rng.sym(3.1);
    x[9] = rng.range(4.0, 9.0);
    x[10] = rng.sym(2.0);
    x
}

#[test]
fn b_plus_delta_tau_equals_finite_differences_of_the_plant() {
    let p = VehicleParams::PAPER;
    let frame = airframe_of(&p);
    let dt = 1e-4;
    let steps = 8000;
    let lag = 20; // h = 2e-3
    let h = lag as f64 * dt;
    let mut rng = Rng(2024);
    let patterns: Vec<[bool; 4]> = vec![
        [false; 4],
        [true, false, false, false],
        [false, true, false, false],
        [false, false, true, false],
        [false, false, false, true],
        [true; 4],
    ];
    let mut worst = 0.0f64;
    let mut comparisons = 0;
    for case in [AeroCase::Zero, AeroCase::Constant, AeroCase::Sine] {
        for mask in &patterns {
            let input = SmoothInput::new(&mut rng, *mask);
            let mut x = random_state(&mut rng);
            let mut traj = Vec::with_capacity(steps + 1);
            traj.push(x);
            for k in 0..steps {
                let t = k as f64 * dt;
                // τ evaluated at every stage time, never held over a step.
                x = rk4_step(t, &x, dt, |tt, xx| {
                    dynamics::extended_derivative(
                        &frame,
                        xx,
                        &input.at(tt),
                        &load_of(&aero(case, tt)),
                    )
                });
                traj.push(x);
            }
            for k in [2000usize, 4000, 6000] {
                let _dbg = format!("{case:?} {mask:?}");
                let deriv = |i: usize| {
                    let t = i as f64 * dt;
                    dynamics::extended_derivative(
                        &frame,
                        &traj[i],
                        &input.at(t),
                        &load_of(&aero(case, t)),
                    )
                };
                let d: Vec<SVector<f64, 14>> = (-2i64..=2)
                    .map(|j| deriv((k as i64 + j * lag as i64) as usize))
                    .collect();
                let mut fd = [0.0; 4];
                for (c, idx) in [6usize, 7, 8].iter().enumerate() {
                    fd[c] = (-d[0][*idx] + 16.0 * d[1][*idx] - 30.0 * d[2][*idx]
                        + 16.0 * d[3][*idx]
                        - d[4][*idx])
                        / (12.0 * h * h);
                }
                fd[3] = (d[0][5] - 8.0 * d[1][5] + 8.0 * d[3][5] - d[4][5]) / (12.0 * h);
                let xk = traj[k];
                let t = k as f64 * dt;
                let euler = Vector3::new(xk[3], xk[4], xk[5]);
                let s = FlState {
                    euler,
                    rates: Vector3::new(xk[11], xk[12], xk[13]),
                    zeta: xk[9],
                    xi: xk[10],
                };
                let reference = model::b_vector(&p, &s, &aero(case, t))
                    + model::delta_matrix(&p, &euler, xk[9]) * input.at(t);
                for c in 0..4 {
                    let e = (fd[c] - reference[c]).abs() / reference[c].abs().max(1.0);
                    worst = worst.max(e);
                    assert!(
                        e < 1e-6,
                        "{_dbg} channel {c} at step {k}: fd {} vs b+Δτ {} (rel {e:e}) euler {euler:?} rates {:?}",
                        fd[c],
                        reference[c],
                        s.rates
                    );
                    comparisons += 1;
                }
            }
        }
    }
    assert_eq!(comparisons, 3 * 6 * 3 * 4);
    eprintln!("finite differences: {comparisons} comparisons, worst relative error {worst:e}");
}

#[test]
fn printed_appendix_sign_would_fail_this_check() {
    // The check must be able to fail: flip the sign of Δ's (2,2) entry (the paper's printed
    // δ21 typo is of this kind) and the y channel must disagree with the plant.
    let p = VehicleParams::PAPER;
    let mut rng = Rng(7);
    let x = random_state(&mut rng);
    let euler = Vector3::new(x[3], x[4], x[5]);
    let mut d = model::delta_matrix(&p, &euler, x[9]);
    let tau = Vector4::new(1.0, 0.1, 0.1, 0.01);
    let good = d * tau;
    d[(1, 0)] = -d[(1, 0)];
    let bad = d * tau;
    assert!((good[1] - bad[1]).abs() > 1e-3);
}
