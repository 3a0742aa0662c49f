//! Pole placement: the closed-loop, observer and differentiator matrices built from the
//! scenario have exactly the requested eigenvalues, and the discretized ESOs are stable.

use control_core::config::Design;
use control_core::differentiator::ld_matrix;
use control_core::eso::{self, LinearEso};
use control_core::poles::{self, char_poly, max_relative_mismatch};
use nalgebra::{Complex, DMatrix};
use scenario::Scenario;

const TOL: f64 = 1e-6;

fn design() -> Design {
    Scenario::paper().design().expect("paper scenario is valid")
}

/// Characteristic polynomial of a matrix by Faddeev–LeVerrier (independent of `char_poly`),
/// lowest power first, without the leading 1.
fn faddeev_leverrier(a: &DMatrix<f64>) -> Vec<f64> {
    let n = a.nrows();
    let mut c = vec![0.0; n + 1];
    c[n] = 1.0;
    let mut m = DMatrix::<f64>::zeros(n, n);
    for k in 1..=n {
        m = a * &m + DMatrix::<f64>::identity(n, n) * c[n - k + 1];
        c[n - k] = -(a * &m).trace() / k as f64;
    }
    c.pop();
    c
}

/// Repeated poles (the paper's (s + 2.5)⁴) make eigenvalue solvers lose digits (error ~ ε^(1/k)),
/// so the check compares the matrix's characteristic polynomial with ∏(s − λ) coefficient by
/// coefficient; distinct poles are also compared as eigenvalues.
fn assert_spectrum(name: &str, m: &DMatrix<f64>, want: &[Complex<f64>]) {
    let got = faddeev_leverrier(m);
    let expect = char_poly(want);
    for (i, (g, e)) in got.iter().zip(&expect).enumerate() {
        assert!(
            (g - e).abs() <= TOL * e.abs().max(1e-12),
            "{name}: coefficient {i}: {g} vs {e}"
        );
    }
    let distinct = want.iter().enumerate().all(|(i, a)| {
        want.iter()
            .skip(i + 1)
            .all(|b| (a - b).norm() > 1e-6 * a.norm())
    });
    if distinct {
        let err = max_relative_mismatch(want, &poles::eigenvalues(m));
        assert!(err < TOL, "{name}: eigenvalues off by {err:e} relative");
    }
}

fn closed_loop(gamma: &[f64]) -> DMatrix<f64> {
    // Integrator chain y^(r) = ν with ν = −Σ γ_j e^(j): the companion matrix of the gains.
    poles::companion(gamma)
}

#[test]
fn controller_closed_loops_have_the_requested_poles() {
    let d = design();
    assert_spectrum(
        "position closed loop",
        &closed_loop(&d.position_gamma),
        &d.position_poles,
    );
    assert_spectrum("yaw closed loop", &closed_loop(&d.yaw_gamma), &d.yaw_poles);
    // A wrong gain must be caught.
    let mut bad = d.position_gamma;
    bad[1] *= 1.001;
    let got = faddeev_leverrier(&closed_loop(&bad));
    assert!((got[1] - 62.5).abs() > 1e-3);
}

#[test]
fn continuous_esos_have_the_requested_poles() {
    let d = design();
    assert_spectrum(
        "position ESO E",
        &eso::continuous_error_matrix(&d.eso_position_poles),
        &d.eso_position_poles,
    );
    assert_spectrum(
        "yaw ESO E",
        &eso::continuous_error_matrix(&d.eso_yaw_poles),
        &d.eso_yaw_poles,
    );
}

#[test]
fn discrete_esos_have_mapped_poles_and_are_stable() {
    let d = design();
    let t = d.period;
    let pos = LinearEso::<5>::new(&d.eso_position_poles, t).expect("placement");
    let want: Vec<_> = d.eso_position_poles.iter().map(|l| (l * t).exp()).collect();
    assert_spectrum("position ESO Φ − L C Φ", &pos.error_matrix(), &want);
    let rho = pos.spectral_radius();
    assert!(rho < 1.0, "position ESO spectral radius {rho}");
    let yaw = LinearEso::<3>::new(&d.eso_yaw_poles, t).expect("placement");
    let want: Vec<_> = d.eso_yaw_poles.iter().map(|l| (l * t).exp()).collect();
    assert_spectrum("yaw ESO Φ − L C Φ", &yaw.error_matrix(), &want);
    assert!(yaw.spectral_radius() < 1.0);
    eprintln!(
        "spectral radius: position ESO {rho:.6}, yaw ESO {:.6}",
        yaw.spectral_radius()
    );
}

#[test]
fn forward_euler_would_be_unstable() {
    // MATH.md §6: Euler at 10 ms has spectral radius 1.828 with the paper's position poles;
    // the reason the ESO is discretized exactly.
    let d = design();
    let e = eso::continuous_error_matrix(&d.eso_position_poles);
    let euler = DMatrix::<f64>::identity(5, 5) + e * d.period;
    let rho = poles::eigenvalues(&euler)
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max);
    assert!((rho - 1.828).abs() < 1e-3, "{rho}");
}

#[test]
fn differentiators_have_the_requested_poles() {
    let d = design();
    let p = char_poly(&d.ld_position_poles);
    assert_eq!(p, vec![18000.0, 25050.0, 7930.0, 923.0, 44.0]);
    assert_spectrum("position LD A", &ld_matrix(&p), &d.ld_position_poles);
    let p = char_poly(&d.nd_yaw_poles);
    assert_spectrum("yaw ND A (α = 1)", &ld_matrix(&p), &d.nd_yaw_poles);
}

#[test]
fn bandwidth_scale_scales_every_eso_pole() {
    let mut s = Scenario::paper();
    s.controller.eso_bandwidth_scale = 0.25;
    let d = s.design().expect("valid");
    let base = design();
    for (a, b) in d.eso_position_poles.iter().zip(&base.eso_position_poles) {
        assert!((a - b * 0.25).norm() < 1e-12);
    }
    let pos = LinearEso::<5>::new(&d.eso_position_poles, d.period).expect("placement");
    assert!(pos.spectral_radius() < 1.0);
}
