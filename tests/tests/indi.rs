//! INDI on the real plant, lockstep, truth sensors: a 20 % torque-effectiveness error (true
//! inertia 1.25× the nominal one) and a constant 0.1 N·m moment keep its attitude within the
//! design bound, and it recovers from a 1 N gust.

use control_core::controller::ControllerKind;
use quadctl::lockstep;
use scenario::Scenario;

fn hover(extra: &str, duration: f64) -> Scenario {
    let base = scenario::PAPER_TOML;
    let head = &base[..base.find("[[setpoints]]").expect("paper setpoints")];
    let mut s =
        Scenario::from_toml_str(&format!("{head}\n{extra}"), "indi test").expect("valid scenario");
    s.duration_s = duration;
    s
}

/// The design bound of the roll error under a moment step `d` (N·m): the peak of INDI's roll
/// loop linearized at hover, simulated sample by sample as the controller runs it (the
/// command held over the period, the Butterworth on the gyro and on the actuator torque, the
/// backward-difference derivative and the half-sample synchronization), with the nominal
/// inertia in the law and the true one (`j_true`) in the plant. The outer loop is left out
/// (it adds the small tilt the position loop asks for): the full plant may exceed this peak
/// by at most 20 %.
fn roll_bound(d: f64, j_nom: f64, j_true: f64, s: &Scenario) -> f64 {
    use control_core::indi::filter::Butterworth2;
    let c = s.controller.indi;
    let t = 1.0 / s.controller.rate_hz;
    let mut gyro = Butterworth2::new(c.filter_cutoff_hz, t);
    let mut torque = Butterworth2::new(c.filter_cutoff_hz, t);
    let (mut phi, mut w, mut tau_cmd) = (0.0f64, 0.0f64, 0.0f64);
    let (mut last_wf, mut last_tf) = (0.0, 0.0);
    let mut peak = 0.0f64;
    for _ in 0..(2.0 / t) as usize {
        // The controller at this sample (the rotors produce the last command: ideal motors).
        let tau_act = tau_cmd;
        let wf = gyro.step(w);
        let w_dot_f = (wf - last_wf) / t;
        last_wf = wf;
        let tf_now = torque.step(tau_act);
        let tf = (tf_now + last_tf) / 2.0;
        last_tf = tf_now;
        let nu = c.rate_gain * (c.attitude_gain * (0.0 - phi) - w);
        tau_cmd = tf + j_nom * (nu - w_dot_f);
        // The plant over the period, exactly, with the command held.
        let a = (tau_cmd + d) / j_true;
        phi += w * t + 0.5 * a * t * t;
        w += a * t;
        peak = peak.max(phi.abs());
    }
    peak
}

#[test]
fn effectiveness_error_and_a_constant_moment_stay_within_the_bound_and_a_gust_is_recovered() {
    let ix = 1.25 * 0.0073;
    let s = hover(
        &format!(
            "[truth]\nix = {ix}\niy = {ix}\niz = {}\n\n\
             [[disturbances]]\nchannel = \"ap\"\nstart = 5.0\nkind = \"constant\"\nvalue = 0.1\n\n\
             [[disturbances]]\nchannel = \"ax\"\nstart = 20.0\nstop = 21.0\nkind = \"constant\"\nvalue = 1.0\n",
            1.25 * 0.013
        ),
        40.0,
    );
    let r = lockstep::run(&s, ControllerKind::Indi).expect("runs");
    assert_eq!(r.diverged_at, None);
    let linear = roll_bound(0.1, 0.0073, ix, &s);
    let bound = 1.2 * linear;
    let roll_max = r
        .samples
        .iter()
        .filter(|x| x.t >= 5.0 && x.t < 20.0)
        .map(|x| x.state[3].abs())
        .fold(0.0, f64::max);
    let late_roll = r
        .samples
        .iter()
        .filter(|x| x.t >= 15.0 && x.t < 20.0)
        .map(|x| x.state[3].abs())
        .fold(0.0, f64::max);
    eprintln!(
        "0.1 N·m on 1.25 J: roll max {roll_max:.4} rad (linearized loop {linear:.4}, bound \
         {bound:.4}), after 10 s {late_roll:.2e} rad"
    );
    assert!(
        roll_max <= bound,
        "roll {roll_max} beyond the design bound {bound}"
    );
    assert!(
        late_roll < 1e-3,
        "a constant moment is cancelled: {late_roll}"
    );
    // The gust: the position comes back within 1 cm of the set-point within 5 s of its end.
    let peak = r
        .samples
        .iter()
        .filter(|x| x.t >= 20.0 && x.t < 26.0)
        .map(|x| x.state[0].abs())
        .fold(0.0, f64::max);
    let after = r
        .samples
        .iter()
        .filter(|x| x.t >= 26.0)
        .map(|x| x.state[0].abs().max((x.state[2] + 1.0).abs()))
        .fold(0.0, f64::max);
    eprintln!("1 N gust for 1 s: x peak {peak:.3} m, after 5 s within {after:.4} m");
    assert!(peak > 0.005, "the gust acted: {peak}");
    assert!(after < 0.01, "not recovered: {after}");
}

#[test]
fn indi_flies_the_paper_mission() {
    let s = Scenario::paper();
    let r = lockstep::run(&s, ControllerKind::Indi).expect("runs");
    assert_eq!(r.diverged_at, None);
    let c = quadctl::summary::ControllerSummary::from_record(&r);
    eprintln!("indi on the paper scenario (truth): {c:?}");
    for (axis, ch) in [("x", c.x), ("y", c.y), ("z", c.z)] {
        assert!(ch.max_abs_error < 0.25, "{axis}: {ch:?}");
    }
    assert!(c.psi.max_abs_error < 0.1, "{:?}", c.psi);
}
