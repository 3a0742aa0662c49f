//! Loop margins at hover (issue 14, item 5): the prediction from the measured loop against the
//! lockstep sweeps, and the measurement against theory.

use control_core::controller::ControllerKind;
use nalgebra::Complex;
use quadctl::margins::response::{hover, loop_at, Channel};
use quadctl::margins::{controller_margins, MarginOptions};
use scenario::Scenario;

/// Every kind on the paper vehicle: the first added delay and the first symmetric motor lag at
/// which a kicked hover flight stops settling lie within 20 % of what the measured loop predicts
/// (the bound; the sweep's grid is 1 ms, so it can only land at or above a margin it
/// confirms).
#[test]
fn the_sweeps_first_failing_delay_and_lag_are_within_20_percent_of_the_prediction() {
    let paper = Scenario::paper();
    let o = MarginOptions::default();
    for kind in ControllerKind::ALL {
        let m = controller_margins(&paper, kind, &o).expect("measured");
        for (what, predicted, failing) in [
            ("delay", m.predicted_delay_s, m.failing_delay_s),
            ("lag", m.predicted_lag_s, m.failing_lag_s),
        ] {
            let p = predicted.unwrap_or_else(|| panic!("{}: no {what} margin", kind.name()));
            let f = failing.unwrap_or_else(|| panic!("{}: no failing {what}", kind.name()));
            let ratio = f / p;
            assert!(
                (0.8..=1.2).contains(&ratio),
                "{}: {what} predicted {:.1} ms, first failing {:.1} ms ({ratio:.2}×)",
                kind.name(),
                1e3 * p,
                1e3 * f
            );
        }
    }
}

/// The measurement sees an added pure delay D as theory says: L_D(jω) = L(jω)·e^{−jωD} below the
/// command's Nyquist frequency (up to the sampled-data loop's aliasing of the held command, which
/// the plant's double integrators attenuate). The frequencies span these loops' crossovers (23 and
/// 25 rad/s), where the delay margin is read; ignoring the delay would be off by 0.05 to 0.2
/// there, against a tolerance of 0.02. (Far above them the aliasing shows: at 80 rad/s the
/// cascade's ratio is 5 % off in magnitude.)
#[test]
fn a_measured_loop_carries_an_added_delay_as_e_to_the_minus_j_omega_d() {
    let paper = Scenario::paper();
    let d = 0.005;
    let base = hover(&paper, 0.001);
    let delayed = hover(&paper, 0.001 + d);
    for kind in [ControllerKind::Adrc, ControllerKind::Cascade] {
        for omega in [10.0, 25.0, 40.0] {
            let l0 = loop_at(&base, kind, Channel::Roll, omega).expect("stable");
            let ld = loop_at(&delayed, kind, Channel::Roll, omega).expect("stable");
            let ratio = ld / l0;
            let want = Complex::new(0.0, -omega * d).exp();
            let err = (ratio - want).norm();
            assert!(
                err < 0.02,
                "{} at {omega} rad/s: L_D/L = {ratio:.4}, e^(-jwD) = {want:.4} (|err| {err:.4})",
                kind.name()
            );
        }
    }
}
