//! Two hosts whose crystals disagree (issue 15): the plant side's host clock runs 100 ppm fast,
//! or 100 ppm slow (`QUAD_CLOCK_SKEW_PPM`: a time namespace can shift a clock but not skew it;
//! 100 ppm is two ±50 ppm crystals at their worst). The controller's boundaries are on its own
//! clock, so a plant pacing on its own crystal would slide its samples off them by 100 µs a
//! second: ahead (run free, `--free-run-clock`, the samples came from the controller's future
//! after ~10 s, were refused, and the controller went into its IMU-stale failsafe; docs/hil.md
//! has the run) or behind, towards the controller's deadline. The plant side steers its run
//! clock onto the controller's rate, and the split run flies as the one-host run does. Both
//! sides on loopback TCP: no namespaces needed. Nothing here asserts a timing.

mod common;

use common::netns::{wait_for_plant_side, Side};
use common::{json, serial, short_scenario};
use std::process::{Command, Stdio};

#[test]
fn a_plant_host_100_ppm_fast_is_steered_onto_the_controllers_clock_and_flies_as_one_host() {
    fly_with_the_plant_host_skewed(100.0);
}

#[test]
fn a_plant_host_100_ppm_slow_is_steered_too() {
    fly_with_the_plant_host_skewed(-100.0);
}

fn fly_with_the_plant_host_skewed(skew_ppm: f64) {
    eprintln!("plant host clock skewed {skew_ppm:+} ppm");
    let _g = serial();
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    // 30 s: 3 ms of drift, past the 1 ms a stamp may lead the clock and the 2.5 ms of slack.
    let scen = short_scenario(d, 30.0);
    let q = common::quadctl_bin();
    let (one, plant, ctrl) = (d.join("one"), d.join("plant"), d.join("ctrl"));
    common::one_host_run(&q, &scen, &one);

    let endpoint = format!("tcp/127.0.0.1:{}", common::free_port());
    let plant_side = Command::new(&q)
        .args(common::plant_side_args(&scen, &plant, &endpoint))
        .env("QUAD_CLOCK_SKEW_PPM", format!("{skew_ppm}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the plant side starts");
    let mut plant_side = Side(Some(plant_side));
    wait_for_plant_side(&plant);
    let o = Command::new(&q)
        .args(common::controller_side_args(&ctrl, &endpoint))
        .output()
        .expect("the controller side runs");
    plant_side.both_succeeded(&o);

    // The skew is real: the controller side measures the plant host's clock that much fast
    // or slow (the drift fit over the run; a few ppm of fit error).
    let cc = &json(&ctrl.join("timing.json"))["bridge"]["report"]["clock"];
    let drift = cc["estimate"]["drift_ppm"]
        .as_f64()
        .unwrap_or_else(|| panic!("no drift measured: {cc:#}"));
    eprintln!("controller side: plant host drift {drift:.2} ppm (injected {skew_ppm})");
    assert!((drift - skew_ppm).abs() < 10.0, "{cc:#}");

    // The plant side steered: its run clock's rate against its host clock is the skew, and
    // after the first 20 s the held offset stayed within the 250 µs a stamp may be off its
    // instant (rt_controller::task::INSTANT_TOLERANCE_NS).
    let pc = &json(&plant.join("timing.json"))["bridge"]["report"]["clock"];
    let disc = &pc["discipline"];
    let rate = disc["settled_rate_ppm"]
        .as_f64()
        .unwrap_or_else(|| panic!("the plant side did not steer: {pc:#}"));
    let err = disc["max_error_after_settle_ns"].as_f64().expect("error");
    eprintln!(
        "plant side: run clock rate after 20 s {rate:.2} ppm (mean {:.2}), correction {:.1} µs, max error after 20 s {:.1} µs, {} updates",
        disc["mean_rate_ppm"].as_f64().unwrap_or(f64::NAN),
        disc["correction_ns"].as_f64().unwrap_or(f64::NAN) * 1e-3,
        err * 1e-3,
        disc["updates"]
    );
    assert!((rate - skew_ppm).abs() < 10.0, "{pc:#}");
    assert!(err < 250_000.0, "{pc:#}");
    // It held the offset the controller side maps its stamps with (the join's, from the
    // controller's pongs), not the one it measured when it began steering a few seconds
    // before: at 100 ppm that put the plant's samples ±0.3 ms off the controller's
    // boundaries (input age p50 0 µs fast, 490 µs slow; one host 112 µs).
    let join = json(&ctrl.join("proc/session.joined.json"))["offset_ns"]
        .as_f64()
        .expect("the controller's join offset");
    let held = disc["reference_offset_ns"].as_f64().expect("reference");
    assert!(
        (held + join).abs() <= 1.0,
        "held {held} ns, the join mapped with {join} ns"
    );
    // Its processes followed the line the bridge published.
    for p in ["plant-sim", "sensors"] {
        let r = json(&plant.join(format!("proc/{p}.0.report.json")));
        let rc = &r["topics"]["run_clock"];
        assert!(
            rc["received"].as_u64().unwrap_or(0) > 100 && rc["rejected"] == 0,
            "{p} did not follow the run clock: {:#}",
            r["topics"]
        );
    }

    // The controller's samples stayed on its boundaries: every one was accepted (run free,
    // for 40 s, 3493 of them were refused once the plant's clock had run 1 ms ahead). Held
    // instants and failsafes are printed, not asserted: they also come from CPU contention,
    // which delays the relayed samples whatever the clocks do (docs/hil.md, "The bridge's priority").
    let t = &json(&ctrl.join("timing.json"))["processes"]["rt-controller"];
    let task = &t["extra"][0]["task"];
    let n = |k: &str| task[k].as_u64().unwrap_or(0);
    eprintln!(
        "controller: {} law steps, {} held, {} instants skipped, {} failsafe entries; input age p50/p99 {:.1}/{:.1} µs",
        n("law_steps"),
        n("held_measurements"),
        n("instants_skipped"),
        n("failsafe_entries"),
        t["input_age"]["p50_ns"].as_f64().unwrap_or(f64::NAN) * 1e-3,
        t["input_age"]["p99_ns"].as_f64().unwrap_or(f64::NAN) * 1e-3,
    );
    assert!(n("law_steps") >= 2900, "{task:#}");
    let topics = &json(&ctrl.join("proc/rt-controller.0.report.json"))["topics"];
    for topic in ["measured", "imu"] {
        let c = &topics[topic];
        assert_eq!(c["rejected"], 0, "{topic}: {c:#}");
    }
    assert!(
        topics["measured"]["received"].as_u64().unwrap_or(0) >= 2900,
        "{topics:#}"
    );
    common::tracks_as_one_host(&one, &[&plant, &ctrl]);
}
