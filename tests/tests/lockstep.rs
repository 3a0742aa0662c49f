//! Closed-loop acceptance in lockstep: physics oracles at hover and the paper scenario.

use control_core::controller::ControllerKind;
use plant_sim::disturbance::{Channel, Disturbance, Profile};
use quadctl::lockstep::{self, RunRecord};
use quadctl::summary::ControllerSummary;
use scenario::Scenario;

fn hover_with(channel: Channel, value: f64) -> Scenario {
    let mut s = Scenario::paper();
    s.name = "oracle".into();
    s.duration_s = 40.0;
    s.setpoints.clear();
    s.disturbances = vec![Disturbance {
        channel,
        start: 1.0,
        stop: f64::INFINITY,
        kind: Profile::Constant,
        value,
        amplitude: 0.0,
        omega: 0.0,
        phase: 0.0,
    }];
    s
}

/// Mean of output `i` over the last second: the steady state.
fn steady(rec: &RunRecord, i: usize) -> f64 {
    let tail: Vec<f64> = rec
        .samples
        .iter()
        .rev()
        .take(100)
        .map(|s| s.output()[i])
        .collect();
    tail.iter().sum::<f64>() / tail.len() as f64
}

fn run(s: &Scenario, k: ControllerKind) -> RunRecord {
    let r = lockstep::run(s, k).expect("valid scenario");
    assert!(r.diverged_at.is_none(), "{} diverged", k.name());
    r
}

#[test]
fn constant_force_fl_offset_matches_theory_adrc_rejects_it() {
    let s = hover_with(Channel::Ax, 1.0);
    let p = s.vehicle;
    let d = s.design().expect("valid");
    // FL neglects a_x in y'': at steady state γ0 e = γ2 a_x / m.
    let expected = d.position_gamma[2] / d.position_gamma[0] * 1.0 / p.mass;
    assert!((expected - 1.477).abs() < 1e-3);
    let fl = steady(&run(&s, ControllerKind::Fl), 0);
    assert!(
        ((fl - expected) / expected).abs() < 0.01,
        "FL x offset {fl} vs {expected}"
    );
    let adrc = steady(&run(&s, ControllerKind::Adrc), 0);
    assert!(adrc.abs() < 1e-3, "ADRC x offset {adrc}");
    eprintln!("a_x = 1 N: FL offset {fl:.5} m (theory {expected:.5}), ADRC {adrc:.2e} m");
}

#[test]
fn constant_yaw_moment_fl_offset_matches_theory_adrc_rejects_it() {
    let s = hover_with(Channel::Ar, 0.1);
    let p = s.vehicle;
    let d = s.design().expect("valid");
    let expected = 0.1 / (p.iz * d.yaw_gamma[0]);
    assert!((expected - 1.923).abs() < 1e-3);
    let fl = steady(&run(&s, ControllerKind::Fl), 3);
    assert!(
        ((fl - expected) / expected).abs() < 0.01,
        "FL yaw offset {fl} vs {expected}"
    );
    let adrc = steady(&run(&s, ControllerKind::Adrc), 3);
    assert!(adrc.abs() < 1e-3, "ADRC yaw offset {adrc}");
    eprintln!("a_r = 0.1 N m: FL offset {fl:.5} rad (theory {expected:.5}), ADRC {adrc:.2e} rad");
}

#[test]
fn without_disturbances_both_laws_hold_hover_exactly() {
    let mut s = hover_with(Channel::Ax, 0.0);
    s.disturbances.clear();
    s.duration_s = 5.0;
    for k in [ControllerKind::Adrc, ControllerKind::Fl] {
        let r = run(&s, k);
        let sum = ControllerSummary::from_record(&r);
        for i in 0..4 {
            assert!(sum.channel(i).max_abs_error < 1e-9, "{} {i}", k.name());
        }
    }
}

#[test]
fn paper_scenario_meets_the_issue_bounds() {
    let s = Scenario::paper();
    let adrc = ControllerSummary::from_record(&run(&s, ControllerKind::Adrc));
    let fl = ControllerSummary::from_record(&run(&s, ControllerKind::Fl));
    let max_bounds = [0.15, 0.15, 0.06, 0.08];
    let rms_bounds = [0.03, 0.03, 0.01, 0.02];
    for i in 0..4 {
        let c = adrc.channel(i);
        assert!(c.max_abs_error <= max_bounds[i], "ADRC max {i}: {c:?}");
        assert!(c.rms_error <= rms_bounds[i], "ADRC rms {i}: {c:?}");
    }
    for i in [0, 3] {
        let ratio = fl.channel(i).max_abs_error / adrc.channel(i).max_abs_error;
        assert!(ratio >= 20.0, "FL/ADRC max ratio on channel {i}: {ratio}");
    }
    assert!(
        adrc.saturated_fraction <= 0.001,
        "{}",
        adrc.saturated_fraction
    );
    assert_eq!(adrc.samples, 8001);
    eprintln!("paper: ADRC {adrc:?}\nFL {fl:?}");
}

#[test]
fn lockstep_runs_are_deterministic() {
    let mut s = Scenario::paper();
    s.duration_s = 5.0;
    s.measurement.position_noise_std = 1e-6;
    let a = run(&s, ControllerKind::Adrc);
    let b = run(&s, ControllerKind::Adrc);
    assert_eq!(a.samples, b.samples);
    s.seed += 1;
    let c = run(&s, ControllerKind::Adrc);
    assert_ne!(a.samples, c.samples);
}
