//! The task-driven lockstep (the controller process's `ControllerTask` fed simulated messages)
//! against the direct composition, and its reactions to IMU faults.

mod common;

use common::blind_tilt;
use control_core::controller::ControllerKind;
use quadctl::lockstep::{run, Lockstep, Sample};
use quadctl::soak::ReactionLimits;
use quadctl::summary::ControllerSummary;
use scenario::Scenario;
use sensors::faults::{Fault, FaultKind, Target};
use sensors::SensorProfile;
use serde_json::Value;

/// Every number of `want` equals the one of `got` at the same place, bit for bit (JSON
/// numbers round-trip f64 exactly), except fields named `wall_time_s`.
fn assert_same_numbers(path: &str, want: &Value, got: &Value) {
    match (want, got) {
        (Value::Object(w), Value::Object(g)) => {
            for (k, wv) in w {
                if k == "wall_time_s" {
                    continue;
                }
                let gv = g.get(k).unwrap_or_else(|| panic!("{path}.{k} is missing"));
                assert_same_numbers(&format!("{path}.{k}"), wv, gv);
            }
        }
        (Value::Array(w), Value::Array(g)) => {
            assert_eq!(w.len(), g.len(), "{path}: length");
            for (i, (wv, gv)) in w.iter().zip(g).enumerate() {
                assert_same_numbers(&format!("{path}[{i}]"), wv, gv);
            }
        }
        (Value::Number(w), Value::Number(g)) => {
            assert_eq!(w.as_f64(), g.as_f64(), "{path}: recorded {w}, now {g}");
        }
        _ => assert_eq!(want, got, "{path}"),
    }
}

/// `quadctl sim` flies the controller task; on the paper scenario it gives, for every sensor
/// profile, the summary the direct composition (estimator + law composed in the runner, no
/// failsafe) gave before lockstep flew the task — recorded in `tests/data/summary-paper-*.json`
/// by that code. A change to any number of the paper reproduction fails here.
#[test]
fn sim_flies_the_task_and_reproduces_the_recorded_paper_summaries() {
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/data");
    // `realistic` with its barometer was recorded when the barometer landed; without it
    // (`realistic-gps-only`) it is the GPS-only estimator recorded before, unchanged.
    for (profile, barometer, name) in [
        (SensorProfile::Truth, None, "truth"),
        (SensorProfile::Paper, None, "paper"),
        (SensorProfile::Realistic, None, "realistic"),
        (SensorProfile::Realistic, Some(false), "realistic-gps-only"),
    ] {
        let path = format!("{data}/summary-paper-{name}.json");
        let text = std::fs::read_to_string(&path).expect("recorded summary");
        let want: Value = serde_json::from_str(&text).expect("recorded summary is JSON");
        let mut s = Scenario::paper();
        s.sensors.profile = profile;
        s.sensors.barometer = barometer;
        for kind in [ControllerKind::Adrc, ControllerKind::Fl] {
            let r = run(&s, kind).expect("paper scenario runs");
            assert_eq!(r.diverged_at, None, "{name} {kind:?}");
            // No failsafe on the clean run.
            assert!(
                r.samples.iter().all(|s| !s.failsafe_trigger),
                "{name} {kind:?}"
            );
            let got = serde_json::to_value(ControllerSummary::from_record(&r)).expect("json");
            assert_same_numbers(&format!("{name}.{}", kind.name()), &want[kind.name()], &got);
        }
    }
}

/// One sensor fault on the looped paper mission (the soak scenario, task mode).
fn fault_run(
    target: Target,
    kind: FaultKind,
    t: f64,
    duration: f64,
) -> (Vec<Sample>, Lockstep, ReactionLimits, Fault) {
    let fault = Fault {
        t,
        target,
        kind,
        duration,
        value: 0.0,
        jitter: 0.0,
    };
    let cfg = common::lockstep_soak(60.0, vec![fault]);
    let scenario = cfg.scenario(&Scenario::paper());
    let mut sim = Lockstep::new(&scenario, ControllerKind::Adrc).expect("task");
    let task = sim.task_config().clone();
    let gps = scenario.sensors.gps_config();
    let limits = ReactionLimits {
        gps_timeout: scenario.estimator.gps_timeout_s,
        gps_max_gap: gps.period_s + gps.jitter_s,
        gps_latency: gps.latency_s,
        control_period: 1.0 / scenario.controller.rate_hz,
        imu_period: 1.0 / scenario.sensors.imu_config().rate_hz,
        stale_periods: task.stale_periods,
    };
    let mut samples = Vec::new();
    while let Some(s) = sim.next_sample() {
        samples.push(s);
    }
    (samples, sim, limits, fault)
}

/// The IMU fault durations of `scenarios/faults-sensors.toml` (2 s) and a short one (0.5 s,
/// bridged by the task instead of re-initializing the estimator).
const IMU_FAULT_S: [f64; 2] = [2.0, 0.5];

/// Rejected and counted, IMU treated as stale, failsafe entered within the bound derived
/// from the task's staleness limit and the gate's detection rule, and never a NaN in a
/// command.
fn check_imu_fault_detection(kind: FaultKind) {
    for duration in IMU_FAULT_S {
        let (samples, sim, limits, fault) = fault_run(Target::Imu, kind, 30.0, duration);
        let period = limits.control_period;
        // No NaN/Inf in what the task commanded or published, whatever happens to the vehicle.
        for s in &samples {
            assert!(
                s.forces.iter().chain(&s.measured).all(|v| v.is_finite()),
                "{kind:?} {duration} s: non-finite command or estimate at {}",
                s.t
            );
        }
        if let Some(cmd) = sim.last_command() {
            assert!(cmd.rotor_forces.iter().all(|f| f.is_finite()));
        }
        let stats = sim.task_stats();
        let (altered, _) = sim.faults_altered();
        let expected = (duration / limits.imu_period).round() as u64;
        assert!(altered.abs_diff(expected) <= 1, "{altered} vs {expected}");
        match kind {
            // The message validation refuses NaN before the gate sees it (as in the process).
            FaultKind::Nan => assert_eq!(stats.imu_inbox_rejected, altered, "{stats:?}"),
            FaultKind::Stuck => assert_eq!(stats.imu_gate.frozen, altered, "{stats:?}"),
            FaultKind::Saturated => assert_eq!(stats.imu_gate.saturated, altered, "{stats:?}"),
            _ => unreachable!(),
        }
        // Nothing before the fault; the first failsafe is for the IMU, in time.
        assert!(samples
            .iter()
            .filter(|s| s.t < fault.t)
            .all(|s| !s.failsafe_trigger));
        let entered = samples
            .iter()
            .find(|s| s.failsafe_trigger)
            .map(|s| s.t)
            .expect("failsafe entered");
        let bound = limits.imu_fault_reaction(kind);
        assert!(bound <= 3.0 * period + 1e-9, "bound {bound}");
        assert!(
            entered >= fault.t && entered - fault.t <= bound,
            "{kind:?}: entered at {entered}, fault at {}, bound {bound}",
            fault.t
        );
        assert!(
            stats.counters.entries_imu_stale >= 1,
            "{:?}",
            stats.counters
        );
        eprintln!(
            "{kind:?} {duration} s: failsafe {:.3} s ({:.0} periods) after the fault start, bound {:.3} s; {:?}",
            entered - fault.t,
            (entered - fault.t) / period,
            bound,
            stats.counters
        );
    }
}

#[test]
fn imu_nan_is_refused_goes_stale_and_enters_the_failsafe_in_time() {
    check_imu_fault_detection(FaultKind::Nan);
}

#[test]
fn imu_stuck_is_rejected_goes_stale_and_enters_the_failsafe_in_time() {
    check_imu_fault_detection(FaultKind::Stuck);
}

#[test]
fn imu_saturated_is_rejected_goes_stale_and_enters_the_failsafe_in_time() {
    check_imu_fault_detection(FaultKind::Saturated);
}

/// Failsafe left after the fault once the data is fresh and valid, and tracking back, for a
/// 0.5 s loss (a 2 s loss is flown blind with equal rotor forces and the paper's aerodynamic
/// moments tumble the vehicle into the ground: physically lost, not a recovery to expect).
/// What it takes (control-core/src/estimator): the outage widens the observer's covariance
/// (position, velocity and bias, also on the buffered states); the held samples only coast the
/// attitude; for 5 s after the outage persistent refusals re-open the gate and the gyro-bias
/// integral is frozen (the large tilt error's corrections would wind it up).
#[test]
fn imu_faults_are_left_and_tracking_comes_back() {
    for kind in [FaultKind::Nan, FaultKind::Stuck, FaultKind::Saturated] {
        for duration in IMU_FAULT_S.into_iter().filter(|d| *d <= 0.5) {
            let (samples, sim, limits, fault) = fault_run(Target::Imu, kind, 30.0, duration);
            let cfg = sim.task_config().clone();
            let end = fault.t + fault.duration;
            assert_eq!(sim.diverged_at, None, "{kind:?} {duration} s: diverged");
            let c = sim.task_stats().counters;
            assert_eq!(
                (c.failsafe_entries, c.failsafe_exits),
                (1, 1),
                "{kind:?}: {c:?}"
            );
            let entered = samples
                .iter()
                .find(|s| s.failsafe_trigger)
                .map_or(f64::NAN, |s| s.t);
            let left = samples
                .iter()
                .filter(|s| s.t > entered)
                .find(|s| !s.failsafe_trigger)
                .map_or(f64::INFINITY, |s| s.t);
            // After a descent the failsafe is left only once the attitude is back within the
            // envelope the law can restart from (|roll|, |pitch| < 0.2 rad, rates < 1 rad/s):
            // the descent law's critically damped attitude PD (ω = √kp) brings the blind
            // phase's tilt (up to ~0.6 rad and 2 rad/s) inside it within 5/ω.
            let levelling = 5.0 / cfg.failsafe.attitude_kp.sqrt();
            let recovery_bound = limits.gps_max_gap
                + limits.gps_latency
                + levelling
                + (cfg.recovery_cycles as f64 + 2.0) * limits.control_period;
            assert!(
                left > end && left - end <= recovery_bound,
                "{kind:?}: left at {left}"
            );
            let worst = samples
                .iter()
                .filter(|s| s.t >= left + 2.0)
                .map(Sample::tracking_error_m)
                .fold(0.0, f64::max);
            assert!(worst < 1.0, "{kind:?}: tracking {worst} m after recovery");
        }
    }
}

/// A stuck receiver (rejected as frozen) loses the position: the law holds it on the estimator's
/// dead reckoning (`position_hold_s`), the wind compensated by the ESOs, and takes the mission
/// up again when the fixes are good. (Before, the failsafe flew its level descent at once and
/// drifted with the scenario's 1 N wind, 15 m in 5 s.)
#[test]
fn a_stuck_gps_holds_the_position_on_dead_reckoning() {
    let (samples, sim, limits, fault) = fault_run(Target::Gps, FaultKind::Stuck, 30.0, 5.0);
    let cfg = sim.task_config().clone();
    let c = sim.task_stats().counters;
    assert_eq!(sim.diverged_at, None);
    assert_eq!((c.entries_gps_invalid, c.failsafe_exits), (1, 1), "{c:?}");
    let end = fault.t + fault.duration;
    let entry = samples
        .iter()
        .find(|x| x.failsafe_trigger)
        .expect("failsafe entered");
    assert!(entry.t - fault.t <= limits.gps_timeout + limits.gps_max_gap + 0.02);
    let held: Vec<&Sample> = samples
        .iter()
        .filter(|x| x.failsafe_trigger && x.t <= end)
        .collect();
    // Held where it was lost: dead reckoning over 5 s, within decimetres (the level
    // descent drifted 15 m), and no descent.
    let drift = held
        .iter()
        .map(|x| {
            (0..3)
                .map(|i| (x.state[i] - entry.state[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max);
    let w_max = held.iter().map(|x| x.state[8].abs()).fold(0.0, f64::max);
    eprintln!(
        "stuck GPS: held {} samples, drift at most {drift:.3} m, |w| at most {w_max:.3} m/s; {c:?}",
        held.len()
    );
    assert!(drift < 0.5, "drifted {drift} m while holding");
    assert!(w_max < 0.3, "vertical speed {w_max} m/s while holding");
    assert_eq!(
        c.position_hold_cycles as usize, c.failsafe_cycles as usize,
        "every failsafe cycle a position hold: {c:?}"
    );
    let left = samples
        .iter()
        .filter(|x| x.t > entry.t)
        .find(|x| !x.failsafe_trigger)
        .map_or(f64::INFINITY, |x| x.t);
    let recovery_bound = limits.gps_max_gap
        + limits.gps_latency
        + (cfg.recovery_cycles as f64 + 2.0) * limits.control_period;
    assert!(left > end && left - end <= recovery_bound, "left at {left}");
    let worst = samples
        .iter()
        .filter(|x| x.t >= left)
        .map(Sample::tracking_error_m)
        .fold(0.0, f64::max);
    assert!(worst < 1.0, "tracking {worst} m after the hold");
}

/// Beyond the hold time the failsafe descends; a stuck receiver repeats a fix that looks
/// fresh and the descent must not fly on it (it did, holding the thrust at its minimum into the
/// ground at ~3 m/s). On the estimator's dead-reckoned vertical state it descends at the
/// commanded rate, offset only by the scenario's vertical aerodynamic force against the
/// velocity loop.
#[test]
fn a_lasting_stuck_gps_failsafe_descends_at_the_commanded_rate() {
    let (samples, sim, _limits, fault) = fault_run(Target::Gps, FaultKind::Stuck, 30.0, 15.0);
    let cfg = sim.task_config().clone();
    let c = sim.task_stats().counters;
    assert!(c.entries_gps_invalid >= 1, "{c:?}");
    let s = Scenario::paper();
    let az_max = s
        .disturbances
        .iter()
        .filter(|d| d.channel == plant_sim::Channel::Az)
        .map(|d| d.value.abs() + d.amplitude.abs())
        .sum::<f64>();
    let fs = cfg.failsafe;
    let bound = fs.descent_rate_mps + az_max / (s.vehicle.mass * fs.velocity_gain);
    let entry = samples
        .iter()
        .find(|x| x.failsafe_trigger)
        .map_or(f64::NAN, |x| x.t);
    let descent_from = entry + cfg.position_hold_s;
    let airborne: Vec<&Sample> = samples
        .iter()
        .filter(|x| {
            x.failsafe_trigger
                && x.t > descent_from + 0.5
                && x.t < fault.t + fault.duration
                && x.state[2] < -0.05
        })
        .collect();
    let airborne_fs: Vec<f64> = airborne.iter().map(|x| x.state[8]).collect();
    // The velocity loop flies the dead-reckoned w (11 s without a fix by now): its error adds.
    let w_error = airborne
        .iter()
        .map(|x| (x.measured[5] - x.state[8]).abs())
        .fold(0.0, f64::max);
    let bound = bound + w_error;
    assert!(!airborne_fs.is_empty());
    let w_max = airborne_fs.iter().copied().fold(f64::MIN, f64::max);
    let w_mean = airborne_fs.iter().sum::<f64>() / airborne_fs.len() as f64;
    eprintln!(
        "stuck GPS beyond the hold: descent at most {w_max:.3} m/s, mean {w_mean:.3} (bound {bound:.3}, of which dead-reckoning error {w_error:.3})"
    );
    assert!(w_max <= bound, "descent {w_max} m/s > {bound}");
    assert!(
        w_mean > 0.5 * fs.descent_rate_mps,
        "not descending: {w_mean} m/s"
    );
}

/// Right side up: the thrust axis within 0.5 rad of vertical (88 % of the thrust holds
/// altitude).
fn upright(s: &Sample) -> bool {
    s.state[3].cos() * s.state[4].cos() > 0.5f64.cos()
}

/// IMU losses of 0.3 and 0.5 s, every kind, at mission times across the disturbance schedule
/// (moments switch on at 10, 20 and 30 s): the vehicle is back within 1 m of the reference
/// 2.5 s after the loss, in every cell the physics allows. A loss that starts at the 20 s step
/// (a 0.091 N·m pitch moment appears while the controller is blind, 12.5 rad/s² on the paper
/// vehicle) tips it past 90° in 0.48 s (`blind_tilt`): after 0.5 s the vehicle is inverted
/// when the IMU returns, and rotating back upright costs the 3 m of altitude it flies at.
/// Those cells must show the best reaction instead: never lost, upright within 1 s of the
/// IMU's return, within 1 m of the reference from 5 s after it on.
#[test]
fn imu_losses_across_the_disturbance_schedule_are_survived() {
    let mut lost = Vec::new();
    let mut grid = String::new();
    let mut cells = 0;
    let mut inverted_cells = 0;
    let scenario = Scenario::paper();
    for kind in [FaultKind::Nan, FaultKind::Stuck, FaultKind::Saturated] {
        for t0 in [12.0, 15.0, 20.0, 25.0, 30.0, 40.0, 45.0, 50.0] {
            for d in [0.3, 0.5] {
                let (samples, sim, _, _) = fault_run(Target::Imu, kind, t0, d);
                let at_t0 = samples
                    .iter()
                    .find(|s| s.t >= t0)
                    .expect("flown to the fault");
                let inverted = blind_tilt(&scenario, at_t0, t0, d) > std::f64::consts::FRAC_PI_2;
                let back = t0 + d;
                let settle = if inverted { 5.0 } else { 2.5 };
                let after: Vec<f64> = samples
                    .iter()
                    .filter(|s| s.t > back + settle)
                    .map(Sample::tracking_error_m)
                    .collect();
                let worst = after.iter().copied().fold(0.0, f64::max);
                let upright_after = samples
                    .iter()
                    .find(|s| s.t >= back && upright(s))
                    .map_or(f64::INFINITY, |s| s.t - back);
                cells += 1;
                inverted_cells += inverted as usize;
                let ok = sim.diverged_at.is_none()
                    && !after.is_empty()
                    && worst < 1.0
                    && (!inverted || upright_after <= 1.0);
                let outcome = match sim.diverged_at {
                    Some(t) => format!("diverged at {t:.2} s"),
                    None => format!(
                        "{worst:.2} m from {settle} s after, upright {upright_after:.2} s after the IMU's return"
                    ),
                };
                grid += &format!(
                    "{kind:?} at {t0} s for {d} s{}: {outcome}{}\n",
                    if inverted {
                        " (inverted at return)"
                    } else {
                        ""
                    },
                    if ok { "" } else { " LOST" }
                );
                if !ok {
                    lost.push(format!("{kind:?}@{t0}/{d}"));
                }
            }
        }
    }
    eprintln!(
        "{grid}{} of {cells} cells lost; {inverted_cells} inverted at the IMU's return",
        lost.len()
    );
    assert!(lost.is_empty(), "lost: {lost:?}");
    // The physics bound must not silently excuse more than the cells it was derived for.
    assert_eq!(inverted_cells, 3, "cells beyond the upright time");
}

/// A kill -9 of the controller process (200 ms until the new instance's first cycle, more
/// than the real-time 80–150 ms of detection, exec and set-up; the plant cutting the rotors
/// after its 50 ms stale limit) at mission phases, flown by a task that
/// resumes the dead one's checkpoint or by a cold start.
fn controller_kill_run(t0: f64, down_s: f64, resume: bool) -> (Vec<Sample>, Lockstep) {
    let cfg = common::lockstep_soak((t0 + 12.0).max(30.0), Vec::new());
    let mut scenario = cfg.scenario(&Scenario::paper());
    scenario.sensors.profile = SensorProfile::Paper;
    let mut sim = Lockstep::new(&scenario, ControllerKind::Adrc).expect("task");
    if down_s > 0.0 {
        sim.set_controller_outages(vec![quadctl::lockstep::ControllerOutage {
            at_s: t0,
            down_s,
            resume,
        }]);
    }
    let mut samples = Vec::new();
    while let Some(s) = sim.next_sample() {
        samples.push(s);
    }
    (samples, sim)
}

fn worst_after(samples: &[Sample], t: f64) -> f64 {
    samples
        .iter()
        .filter(|s| s.t > t)
        .map(Sample::tracking_error_m)
        .fold(0.0, f64::max)
}

/// A kill -9 of the controller in flight at every phase of the looped paper mission (hover,
/// the set-point steps at 5, 15, 40 and 45 s, the disturbance switches at 10, 20 and 30 s,
/// the yaw turns at 25 and 50 s, the end of the disturbances at 60 s), paper sensors, with
/// the new instance's first cycle 200 ms later (the plant cuts the rotors after its 50 ms stale
/// limit, so the vehicle falls and tumbles for 150 ms). The new instance resumes the dead
/// one's checkpoint, integrates the restart gap from the IMU topic's history and is back
/// within 1 m of the reference 3 s after the kill, never lost. A cold start at the same
/// phases (printed beside) is what a user met: the estimator restarted level at the first
/// fix, with the vehicle tilted against the wind, ran off. (A 500 ms restart is not
/// survived where the 0.1 N·m moments act: see docs/soak.md.)
#[test]
fn a_killed_controller_resumes_its_checkpoint_at_every_mission_phase() {
    let mut table = String::new();
    let mut failed = Vec::new();
    for t0 in [
        5.0, 10.0, 12.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 60.0,
    ] {
        let down = 0.2;
        let (samples, sim) = controller_kill_run(t0, down, true);
        let resumed = sim.restarts.iter().all(|r| r.resumed.is_ok()) && sim.restarts.len() == 1;
        let late = worst_after(&samples, t0 + 3.0);
        let (cold, cold_sim) = controller_kill_run(t0, down, false);
        let cold = match cold_sim.diverged_at {
            Some(t) => format!("; cold start lost at {t:.2} s"),
            None => format!(
                "; cold start after 3 s {:.2} m",
                worst_after(&cold, t0 + 3.0)
            ),
        };
        table += &format!(
            "kill at {t0} s, down {down} s: resumed {:?}, worst {:.2} m, after 3 s {late:.2} m{cold}\n",
            sim.restarts.first().map(|r| &r.resumed),
            worst_after(&samples, t0),
        );
        if !resumed || sim.diverged_at.is_some() || late.is_nan() || late >= 1.0 {
            failed.push((t0, down));
        }
    }
    eprintln!("{table}");
    assert!(
        failed.is_empty(),
        "kills (at s, down s) {failed:?} not survived"
    );
}

/// Two kills in one flight, the second after the vehicle recovered from the first (found in
/// a 30 min real-time soak: the descent after the second restart was skipped because the
/// first one had been flown, and the law commanded ±2600 N), the second at the 10 s roll
/// moment switch of the second mission loop.
#[test]
fn a_second_controller_kill_after_a_recovered_one_is_survived() {
    let cfg = common::lockstep_soak(100.0, Vec::new());
    let mut scenario = cfg.scenario(&Scenario::paper());
    scenario.sensors.profile = SensorProfile::Paper;
    let mut sim = Lockstep::new(&scenario, ControllerKind::Adrc).expect("task");
    let kill = |at_s| quadctl::lockstep::ControllerOutage {
        at_s,
        down_s: 0.26,
        resume: true,
    };
    sim.set_controller_outages(vec![kill(85.0), kill(90.0)]);
    let mut samples = Vec::new();
    while let Some(s) = sim.next_sample() {
        samples.push(s);
    }
    assert_eq!(sim.restarts.len(), 2);
    assert!(
        sim.restarts.iter().all(|r| r.resumed.is_ok()),
        "{:?}",
        sim.restarts
    );
    let c = sim.task_stats().counters;
    let late = worst_after(&samples, 93.0);
    eprintln!(
        "two kills: {c:?}; after 3 s {late:.2} m; lost {:?}",
        sim.diverged_at
    );
    assert_eq!(sim.diverged_at, None);
    assert!(late < 1.0, "{late} m 3 s after the second kill");
    // Each restart past the stale limit went through the descent law.
    assert!(c.failsafe_entries >= 1, "{c:?}");
}

/// A restart faster than the stale limit (20 ms, the plant still flying the last command):
/// the resumed law is in step and the flight is the undisturbed one within a centimetre.
#[test]
fn a_fast_restart_resumes_without_a_bump() {
    let (base, _) = controller_kill_run(25.0, 0.0, true);
    let (samples, sim) = controller_kill_run(25.0, 0.02, true);
    assert_eq!(sim.restarts.len(), 1);
    assert_eq!(sim.restarts[0].resumed, Ok(()));
    let c = sim.task_stats().counters;
    assert_eq!((c.resumed, c.failsafe_entries), (1, 0), "{c:?}");
    let diff = base
        .iter()
        .zip(&samples)
        .map(|(a, b)| (a.tracking_error_m() - b.tracking_error_m()).abs())
        .fold(0.0, f64::max);
    eprintln!("fast restart: largest tracking difference {diff:.4} m");
    assert!(diff < 0.01, "{diff} m");
}
