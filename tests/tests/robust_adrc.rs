//! The project's ADRC on real motors (issue 14, item 4): fed what first-order motors make of
//! its command (`controller.eso_motor_tau_s`), it flies the paper mission on a 50 ms symmetric
//! motor lag, truth-fed, within 0.25 m; the paper's design (fed the command) loses the vehicle
//! there, as the independent implementation found.

use control_core::controller::ControllerKind;
use quadctl::lockstep;
use quadctl::summary::ControllerSummary;
use scenario::Scenario;

fn lagged(eso_motor_tau_s: f64) -> Scenario {
    let text = format!(
        "{}\n[motors]\ntau_up_s = 0.05\ntau_down_s = 0.05\n",
        scenario::PAPER_TOML
    );
    let mut s = Scenario::from_toml_str(&text, "50 ms motors").expect("valid scenario");
    s.controller.eso_motor_tau_s = eso_motor_tau_s;
    s
}

#[test]
fn with_its_motor_model_adrc_survives_a_50_ms_lag_and_the_paper_design_does_not() {
    let r = lockstep::run(&lagged(0.05), ControllerKind::Adrc).expect("runs");
    assert_eq!(r.diverged_at, None, "lost with the motor model");
    let c = ControllerSummary::from_record(&r);
    eprintln!(
        "50 ms motors, ESOs fed the modelled input: max error x {:.3} y {:.3} z {:.3} m, psi {:.3} rad",
        c.x.max_abs_error, c.y.max_abs_error, c.z.max_abs_error, c.psi.max_abs_error
    );
    for (axis, ch) in [("x", c.x), ("y", c.y), ("z", c.z)] {
        assert!(ch.max_abs_error <= 0.25, "{axis}: {ch:?}");
    }
    let paper = lockstep::run(&lagged(0.0), ControllerKind::Adrc).expect("runs");
    eprintln!("the paper's design: lost at {:?} s", paper.diverged_at);
    assert!(
        paper.diverged_at.is_some(),
        "the paper's design survived 50 ms motors"
    );
}

#[test]
fn without_motors_the_motor_model_is_inert() {
    // eso_motor_tau_s = 0 is the paper's design bit for bit (the recorded summaries hold it);
    // a model on instantaneous rotors costs little.
    let mut s = Scenario::paper();
    s.controller.eso_motor_tau_s = 0.02;
    let r = lockstep::run(&s, ControllerKind::Adrc).expect("runs");
    assert_eq!(r.diverged_at, None);
    let c = ControllerSummary::from_record(&r);
    assert!(c.x.max_abs_error < 0.25, "{:?}", c.x);
}
