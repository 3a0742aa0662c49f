//! The controllers on estimates (sensors + hybrid observer), lockstep: observer accuracy,
//! latency compensation, GPS outage, closed-loop bounds, bad sensor data, determinism.

use control_core::controller::ControllerKind;
use control_core::estimator::config::GpsNoise;
use control_core::estimator::{Estimator, EstimatorConfig, GpsReading, ImuReading};
use nalgebra::Vector3;
use quadctl::lockstep::{self, RunRecord};
use quadctl::report;
use quadctl::summary::{ControllerSummary, EstimationStats};
use scenario::Scenario;
use sensors::SensorProfile;

fn on(profile: SensorProfile) -> Scenario {
    let mut s = Scenario::paper();
    s.sensors.profile = profile;
    s
}

fn run(s: &Scenario, k: ControllerKind) -> RunRecord {
    let r = lockstep::run(s, k).expect("valid scenario");
    assert!(
        r.diverged_at.is_none(),
        "{} diverged at {:?}",
        k.name(),
        r.diverged_at
    );
    r
}

#[test]
fn observer_accuracy_on_the_paper_scenario() {
    // The paper profile's GPS periods are uniform in 80–120 ms (±20 ms jitter).
    let s = on(SensorProfile::Paper);
    let g = s.sensors.gps_config();
    assert_eq!((g.period_s, g.jitter_s), (0.1, 0.02));
    let e = EstimationStats::from_record(&run(&s, ControllerKind::Adrc));
    eprintln!("paper profile estimation: {e:?}");
    assert!(e.position_rmse < 0.03, "{e:?}");
    assert!(e.velocity_rmse < 0.05, "{e:?}");
    assert!(e.max_position_jump < 0.005, "{e:?}");
    assert_eq!(e.position_invalid_fraction, 0.0);
}

#[test]
fn latency_compensation_beats_no_compensation() {
    let mut s = on(SensorProfile::Paper);
    let mut gps = s.sensors.gps_config();
    gps.latency_s = 0.11;
    s.sensors.gps = Some(gps);
    let rmse = |comp: bool| {
        let mut s = s.clone();
        s.estimator.latency_compensation = comp;
        let r = lockstep::run(&s, ControllerKind::Adrc).expect("valid");
        (EstimationStats::from_record(&r), r.diverged_at)
    };
    let (on_, d_on) = rmse(true);
    let (off, _) = rmse(false);
    eprintln!("110 ms latency: compensated {on_:?}\n uncompensated {off:?}");
    assert!(d_on.is_none());
    assert!(on_.position_rmse < off.position_rmse, "{on_:?} vs {off:?}");
    assert!(on_.velocity_rmse < off.velocity_rmse, "{on_:?} vs {off:?}");
    // With compensation the paper-profile bounds still hold.
    assert!(on_.position_rmse < 0.03 && on_.velocity_rmse < 0.05);
}

#[test]
fn gps_outage_during_hover_dead_reckons_flags_and_reconverges() {
    let mut s = on(SensorProfile::Paper);
    s.setpoints.clear();
    s.disturbances.clear();
    s.duration_s = 40.0;
    let mut gps = s.sensors.gps_config();
    gps.outages = vec![[20.0, 25.0]];
    s.sensors.gps = Some(gps);
    let timeout = s.estimator.gps_timeout_s;
    let r = run(&s, ControllerKind::Adrc);
    // Drift during the outage.
    let in_outage = r.samples.iter().filter(|x| x.t >= 20.0 && x.t < 25.0);
    let drift = in_outage
        .map(|x| x.estimation_error()[0].norm())
        .fold(0.0, f64::max);
    assert!(drift < 1.0, "dead-reckoning drift {drift} m");
    // The flag: valid before, invalid from last fix + timeout until GPS returns, valid after.
    let last_fix = r
        .gps
        .iter()
        .filter(|g| g.stamp < 20.0)
        .map(|g| g.stamp)
        .fold(0.0, f64::max);
    for x in &r.samples {
        if x.t > last_fix + timeout + 0.011 && x.t < 25.0 {
            assert!(!x.position_valid, "valid at {} during outage", x.t);
        }
        if x.t < 20.0 || x.t > 25.5 {
            assert!(x.position_valid, "invalid at {}", x.t);
        }
    }
    // Reconvergence without a jump.
    let e = EstimationStats::from_record(&r);
    assert!(e.max_position_jump < 0.005, "{e:?}");
    let end = r
        .samples
        .iter()
        .filter(|x| x.t > 35.0)
        .map(|x| x.estimation_error()[0].norm())
        .fold(0.0, f64::max);
    assert!(end < 0.05, "not reconverged: {end}");
    eprintln!(
        "outage: drift {drift:.4} m, max jump {:.5} m, error after {end:.4} m",
        e.max_position_jump
    );
}

#[test]
fn closed_loop_on_paper_sensors_meets_the_issue_bounds() {
    let s = on(SensorProfile::Paper);
    let adrc = ControllerSummary::from_record(&run(&s, ControllerKind::Adrc));
    let fl = ControllerSummary::from_record(&run(&s, ControllerKind::Fl));
    for i in 0..3 {
        assert!(
            adrc.channel(i).max_abs_error <= 0.25,
            "{i}: {:?}",
            adrc.channel(i)
        );
        assert!(
            adrc.channel(i).rms_error <= 0.06,
            "{i}: {:?}",
            adrc.channel(i)
        );
    }
    assert!(adrc.psi.max_abs_error <= 0.10, "{:?}", adrc.psi);
    assert!(
        adrc.saturated_fraction <= 0.005,
        "{}",
        adrc.saturated_fraction
    );
    let ratio = fl.x.max_abs_error / adrc.x.max_abs_error;
    assert!(ratio >= 10.0, "FL/ADRC on x: {ratio}");
    eprintln!("paper sensors: ADRC {adrc:?}\nFL {fl:?}");
}

#[test]
fn rtk_profile_estimates_and_tracks_at_centimetre_level() {
    // 1 cm + 1 cm Gauss–Markov horizontal, 1.5 + 1.5 cm vertical: ≈ 2 cm per axis.
    let s = on(SensorProfile::Rtk);
    let r = run(&s, ControllerKind::Adrc);
    let e = EstimationStats::from_record(&r);
    eprintln!("rtk profile estimation: {e:?}");
    assert!(e.position_rmse < 0.05, "{e:?}");
    let c = ControllerSummary::from_record(&r);
    assert!(c.z.rms_error < 0.05, "z tracking RMS {}", c.z.rms_error);
}

/// z estimation error (estimate − truth, m) of every control sample.
fn z_errors(r: &RunRecord) -> Vec<(f64, f64)> {
    r.samples
        .iter()
        .map(|s| (s.t, s.measured[2] - s.state[2]))
        .collect()
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut n, mut s) = (0usize, 0.0);
    for x in v {
        n += 1;
        s += x * x;
    }
    (s / n.max(1) as f64).sqrt()
}

#[test]
fn the_barometer_holds_the_realistic_altitude_to_its_own_drift() {
    // The consumer barometer of the realistic profile, zeroed at take-off: its altitude is off
    // by its bias drift since then, b(t) − b(0) (a 0.02 m/√s random walk: 0.13 m RMS over the
    // 80 s flight in expectation). Nothing on board tells that drift from a slow climb (the
    // GPS's vertical error is metres and correlated over minutes), so the estimate can do no
    // better than it: over seeds, its z RMS must be of the drift's size, and far from the
    // M8's metres of vertical GPS drift.
    let cfg = sensors::BaroConfig::consumer();
    let seeds = 1..=8u64;
    let (mut est_sum, mut drift_sum, mut track_sum) = (0.0, 0.0, 0.0);
    for seed in seeds.clone() {
        let mut s = on(SensorProfile::Realistic);
        s.seed = seed;
        let r = run(&s, ControllerKind::Adrc);
        // The emulator's bias along the run: the same stream sampled at the same 50 Hz
        // instants as in the stage (its draws depend on the sampling times only).
        let mut baro = sensors::BaroEmulator::new(cfg, seed);
        let truth = sensors::TrueKinematics::default();
        baro.sample(0.0, &truth);
        let b0 = baro.bias();
        let mut drift = Vec::new();
        for k in 1..=4000u32 {
            let t = f64::from(k) * 0.02;
            baro.sample(t, &truth);
            drift.push(baro.bias() - b0);
        }
        let drift_at = |t: f64| drift[((t / 0.02).round() as usize).clamp(1, 4000) - 1];
        let errors = z_errors(&r);
        let est = rms(errors.iter().map(|e| e.1));
        let own = rms(errors.iter().map(|e| drift_at(e.0)));
        let c = ControllerSummary::from_record(&r);
        eprintln!(
            "seed {seed}: z estimate RMS {est:.3} m, barometer drift RMS {own:.3} m, \
             ADRC z tracking RMS {:.3} m",
            c.z.rms_error
        );
        assert!(est < 0.6, "seed {seed}: z estimate RMS {est}");
        est_sum += est;
        drift_sum += own;
        track_sum += c.z.rms_error;
    }
    let n = seeds.count() as f64;
    let (est, own, track) = (est_sum / n, drift_sum / n, track_sum / n);
    eprintln!(
        "mean over seeds: z estimate RMS {est:.3} m, drift RMS {own:.3} m, tracking {track:.3} m"
    );
    assert!(est < 2.0 * own + 0.03, "{est} against the drift's {own}");
    assert!(
        track < est + 0.03,
        "tracking {track} against the estimate's {est}"
    );
    // Without it, the same vehicle's altitude is the GPS's (metres).
    let mut s = on(SensorProfile::Realistic);
    s.sensors.barometer = Some(false);
    let r = run(&s, ControllerKind::Adrc);
    let est = rms(z_errors(&r).iter().map(|e| e.1));
    eprintln!("no barometer: z estimate RMS {est:.3} m");
    assert!(est > 1.0, "{est}");
}

#[test]
fn a_lost_barometer_hands_the_vertical_back_to_the_gps() {
    // The barometer dies at 20 s for the rest of the flight: the fix weight returns to the
    // unaided one after the timeout, no failsafe, the altitude stays on the GPS's.
    let mut s = on(SensorProfile::Realistic);
    s.faults = toml::from_str::<sensors::faults::FaultSchedule>(
        "[[faults]]\nt = 20.0\ntarget = \"baro\"\nkind = \"intermittent\"\nduration = 100.0\nvalue = 1.0\n",
    )
    .expect("schedule")
    .faults;
    let r = run(&s, ControllerKind::Adrc);
    assert!(r.samples.iter().all(|s| !s.failsafe_trigger));
    let h = r.health.expect("estimator");
    // 20 s at 50 Hz, and nothing after.
    assert!(h.baro_accepted > 990 && h.baro_accepted <= 1001, "{h:?}");
    let late = rms(z_errors(&r).iter().filter(|e| e.0 > 40.0).map(|e| e.1));
    eprintln!("barometer lost at 20 s: z estimate RMS after 40 s {late:.3} m");
    assert!(late < 6.0, "{late}");
}

#[test]
fn realistic_profile_does_not_diverge_or_saturate() {
    let s = on(SensorProfile::Realistic);
    for k in [ControllerKind::Adrc, ControllerKind::Fl] {
        let c = ControllerSummary::from_record(&run(&s, k));
        assert!(
            c.saturated_fraction <= 0.01,
            "{}: {}",
            k.name(),
            c.saturated_fraction
        );
        eprintln!("realistic {}: {c:?}", k.name());
    }
}

#[test]
fn same_seed_same_timeseries_other_seed_differs() {
    let mut s = on(SensorProfile::Realistic);
    s.duration_s = 10.0;
    let csv = |s: &Scenario| {
        let recs = [run(s, ControllerKind::Adrc), run(s, ControllerKind::Fl)];
        report::timeseries_csv(&recs).expect("csv")
    };
    let a = csv(&s);
    assert_eq!(a, csv(&s));
    s.seed += 1;
    assert_ne!(a, csv(&s));
}

fn estimator() -> Estimator {
    let sheet = GpsNoise {
        position_std_h: 0.02,
        position_std_v: 0.02,
        velocity_std: 0.02,
        position_std_v_aided: 0.02,
    };
    Estimator::new(
        &EstimatorConfig::default(),
        &sheet,
        None,
        9.81,
        &Vector3::new(0.5, 0.0, 0.866),
        &Vector3::new(0.0, 0.0, -1.0),
        0.0,
        0.0,
    )
    .expect("valid config")
}

/// A still IMU with a little noise (a real sensor never repeats itself bit for bit; a
/// repeated sample is rejected as frozen).
fn imu(t: f64) -> ImuReading {
    let n = 1e-3 * (t * 1234.5).sin();
    ImuReading {
        stamp: t,
        gyro: Vector3::new(n, -n, 0.5 * n),
        accel: Vector3::new(n, n, -9.81 + n),
        mag: Vector3::new(0.5, 0.0, 0.866),
    }
}

#[test]
fn bad_sensor_data_is_rejected_counted_and_never_reaches_the_output() {
    let mut clean = estimator();
    let mut dirty = estimator();
    let gps = |t: f64| GpsReading {
        stamp: t,
        position: Vector3::new(1e-3 * (t * 77.0).sin(), 0.0, -1.0),
        velocity: Vector3::zeros(),
    };
    let mut injected = 0u64;
    for k in 1..=500 {
        let t = k as f64 * 0.01;
        for e in [&mut clean, &mut dirty] {
            assert!(e.on_imu(&imu(t)));
        }
        // Garbage between the good samples of the dirty one.
        let mut nan = imu(t + 0.001);
        nan.gyro[0] = f64::NAN;
        let mut inf = imu(t + 0.002);
        inf.accel[2] = f64::INFINITY;
        let mut big = imu(t + 0.003);
        big.gyro[1] = 1e9;
        for bad in [nan, inf, big, imu(t), imu(t - 0.005)] {
            assert!(!dirty.on_imu(&bad));
            injected += 1;
        }
        if k % 10 == 0 {
            for e in [&mut clean, &mut dirty] {
                assert!(e.on_gps(&gps(t), t));
            }
            let mut g = gps(t + 0.0005);
            g.position[0] = f64::NAN;
            let mut far = gps(t + 0.0006);
            far.position[1] = 1e9;
            for bad in [g, far, gps(t), gps(t - 0.05), gps(t + 5.0)] {
                assert!(!dirty.on_gps(&bad, t));
                injected += 1;
            }
        }
    }
    let (c, d) = (clean.output(5.0), dirty.output(5.0));
    assert_eq!(
        c.measurement, d.measurement,
        "garbage leaked into the estimate"
    );
    let total = d.health.imu_rejected.total() + d.health.gps_rejected.total();
    assert_eq!(total, injected);
    let i = d.health.imu_rejected;
    assert_eq!(
        (i.non_finite, i.out_of_range, i.duplicate, i.non_monotonic),
        (1000, 500, 500, 500)
    );
    let g = d.health.gps_rejected;
    assert_eq!(
        (
            g.non_finite,
            g.out_of_range,
            g.duplicate,
            g.non_monotonic,
            g.stale
        ),
        (50, 50, 50, 50, 50)
    );
    assert!(d.measurement.position.iter().all(|v| v.is_finite()));
}
