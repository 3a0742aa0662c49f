//! A split run (issue 15) across two Linux network namespaces joined by a veth pair, over
//! UDP, the link lost for 1 s mid-flight, two ways: an nftables rule drops everything at the
//! plant host, or the controller host's interface goes down (a cable pulled from the Pi). The
//! controller side enters its IMU-stale failsafe a few periods after the cut, the plant side its
//! stale-command action, both leave them when the link returns, the vehicle does not diverge,
//! and the bridges count what the outage cost (frames the link dropped, and the backlog that
//! came late and was expired). Root only (namespaces); addresses only inside the namespaces the
//! test creates and removes. Tolerances are in the run's own time (scenario seconds),
//! bracketed by clock readings around the cut, so a stalled VM widens the bracket instead of
//! failing the test.

mod common;

use common::netns::{events, wait_for_plant_side, NetnsPair, ADDR_A};
use common::{json, serial, short_scenario, text};
use std::time::{Duration, Instant};

/// How the link is lost for the second.
#[derive(Clone, Copy, Debug)]
enum Cut {
    /// Every packet dropped at the plant host's firewall (nftables, both ways). Its sends fail
    /// (EPERM), so its bridge closes the UDP link, and the controller side opens a new one
    /// once the plant answers again.
    Firewall,
    /// The controller host's own interface down (`ip link set down`: a cable pulled from the
    /// Pi): its sends fail (ENETUNREACH) and its bridge closes the link; the plant side's
    /// sends vanish without an error, so it keeps its end until the lease runs out.
    Interface,
}

impl Cut {
    /// Loses the link this way (`up` false) or gives it back.
    fn set(self, net: &NetnsPair, up: bool) {
        match self {
            Cut::Firewall => net.link(up),
            Cut::Interface => net.interface(up),
        }
    }
}

#[test]
fn a_one_second_link_cut_is_a_fault_both_sides_ride_out() {
    fly_a_one_second_cut(Cut::Firewall);
}

#[test]
fn a_one_second_interface_down_on_the_controller_host_is_ridden_out_too() {
    fly_a_one_second_cut(Cut::Interface);
}

fn fly_a_one_second_cut(how: Cut) {
    eprintln!("cut: {how:?}");
    let _g = serial();
    let Some(net) = NetnsPair::for_link_test() else {
        return;
    };
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    let base = short_scenario(d, 20.0);
    // The plant hovers on a stale command (the default cuts the rotors: a 1 s cut would be a
    // 5 m fall, not a test of the link).
    let mut text_s = std::fs::read_to_string(&base).expect("scenario");
    text_s += "\n[realtime.stale_command]\naction = \"hover\"\n";
    let scen = d.join("cut.toml");
    std::fs::write(&scen, text_s).expect("write");
    let q = common::quadctl_bin();
    let (plant, ctrl) = (d.join("plant"), d.join("ctrl"));

    // UDP: a datagram lost is a gap, nothing waits to be retransmitted.
    let endpoint = format!("udp/{ADDR_A}:7447");
    let mut p = net.side(
        &net.a,
        &q,
        common::plant_side_args(&scen, &plant, &endpoint),
    );
    wait_for_plant_side(&plant);
    let mut c = net.side(&net.b, &q, common::controller_side_args(&ctrl, &endpoint));
    let joined = plant.join("proc/session.joined.json");
    let t = Instant::now();
    while !joined.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(90),
            "no controller joined"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let t0 = json(&joined)["start_ns_local"].as_u64().expect("t0");
    let at = |ns: u64| (ns as f64 - t0 as f64) * 1e-9;
    // Down at scenario time 7 s for 1 s (the same clock: no time namespace here), while the
    // vehicle is still flying the x step of 5 s: the plant hovers it blind for that second.
    let cut_at = t0 + 7_000_000_000;
    while rt_runtime::now_ns() < cut_at {
        std::thread::sleep(Duration::from_millis(5));
    }
    let down_before = rt_runtime::now_ns();
    how.set(&net, false);
    let down_after = rt_runtime::now_ns();
    std::thread::sleep(Duration::from_secs(1));
    let up_before = rt_runtime::now_ns();
    how.set(&net, true);
    let up_after = rt_runtime::now_ns();
    let co =
        c.0.take()
            .expect("child")
            .wait_with_output()
            .expect("controller side ends");
    let po =
        p.0.take()
            .expect("child")
            .wait_with_output()
            .expect("plant side ends");
    assert!(co.status.success(), "controller side: {}", text(&co));
    assert!(po.status.success(), "plant side: {}", text(&po));
    let (cut0, cut1) = (at(down_before), at(down_after));
    let (up0, up1) = (at(up_before), at(up_after));
    eprintln!("link down {cut0:.3}..{cut1:.3} s, up {up0:.3}..{up1:.3} s (scenario time)");

    // The controller: the IMU-stale failsafe (its input: sampled truth at 100 Hz, stale after
    // 3 periods) a few periods after the cut, left once fresh samples come back.
    let tc = json(&ctrl.join("timing.json"));
    let ev = events(&tc);
    let period = 0.01;
    let entry = ev
        .iter()
        .find(|(_, w)| w.contains("imu_stale"))
        .unwrap_or_else(|| panic!("no IMU-stale failsafe: {ev:?}"));
    eprintln!("controller: {entry:?}");
    assert!(
        entry.0 >= cut0 - 2.0 * period && entry.0 <= cut1 + 5.0 * period,
        "failsafe at {} s, cut at {cut0:.3}..{cut1:.3} s: {ev:?}",
        entry.0
    );
    // The link back: fresh samples reach the controller again (its input age back under
    // the 3-period limit), whether or not it could take the vehicle back.
    let csv = std::fs::read_to_string(ctrl.join("timeseries.csv")).expect("timeseries");
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).expect(n);
    let (ct, ca) = (col("t"), col("input_age_ms"));
    let fresh_again = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter_map(|r| Some((r[ct].parse::<f64>().ok()?, r[ca].parse::<f64>().ok()?)))
        .find(|&(t, age)| t > up1 && age < 3.0 * period * 1e3)
        .unwrap_or_else(|| panic!("no fresh input after the link returned at {up1:.3} s"));
    eprintln!(
        "controller: fresh input again at {:.3} s (age {:.3} ms)",
        fresh_again.0, fresh_again.1
    );
    // How soon: over the firewall cut the plant side closed its link at once and the
    // controller side opens a new one as soon as the plant answers again, so within 0.5 s of
    // the link's return. With the controller's interface down the plant side still holds the
    // old link and refuses a new one until its lease runs out (the bridge's `link_timing`),
    // and the next attempt is at most a retry period later.
    let lt = &json(&plant.join("proc/bridge.0.report.json"))["link_timing"];
    let ms = |k: &str| {
        lt[k]
            .as_f64()
            .unwrap_or_else(|| panic!("link_timing.{k}: {lt}"))
            * 1e-3
    };
    let back_by = match how {
        Cut::Firewall => up1 + 0.5,
        Cut::Interface => up1.max(cut1 + ms("lease_ms")) + ms("reconnect_max_ms") + 0.5,
    };
    assert!(
        fresh_again.0 <= back_by,
        "fresh input only at {:.3} s after the link returned at {up1:.3} s (by {back_by:.3} s; {lt})",
        fresh_again.0
    );
    // The vehicle back in the envelope the law can take it from: the failsafe is left.
    let exit = ev
        .iter()
        .find(|(t, w)| *t > entry.0 && w.contains("failsafe 0"))
        .unwrap_or_else(|| panic!("the failsafe was never left: {ev:?}"));
    assert!(
        exit.0 >= up0,
        "left at {} s before the link returned: {ev:?}",
        exit.0
    );
    eprintln!("controller: {exit:?}");
    let rc = json(&ctrl.join("proc/rt-controller.0.report.json"));
    assert_eq!(rc["extra"]["failsafe_active_at_end"], false, "{rc:#}");
    assert_eq!(rc["extra"]["task"]["entries_imu_stale"], 1, "{rc:#}");

    // The plant: one stale-command event, 50 ms after the cut, none after.
    let rp = json(&plant.join("proc/plant-sim.0.report.json"));
    let x = &rp["extra"];
    eprintln!(
        "plant: stale events {}, first at {} s, {} stale steps",
        x["stale_events"], x["first_stale_at_s"], x["stale_cycles"]
    );
    assert_eq!(x["stale_events"], 1, "{x:#}");
    let first = x["first_stale_at_s"].as_f64().expect("a stale time");
    let after = x["stale_command_ms"].as_f64().expect("limit") * 1e-3;
    assert!(
        first >= cut0 && first <= cut1 + after + 5.0 * period,
        "stale at {first} s, cut at {cut0:.3}..{cut1:.3} s"
    );
    let stale_s = x["stale_cycles"].as_f64().expect("steps") * 1e-3;
    assert!(
        stale_s <= back_by - cut0,
        "stale for {stale_s} s after a 1 s cut (back by {back_by:.3} s)"
    );

    // No divergence: both records within 1 m of the reference throughout (the soak's bound).
    for side in [&plant, &ctrl] {
        let s = json(&side.join("summary.json"));
        for axis in ["x", "y", "z"] {
            let m = s["adrc"][axis]["max_abs_error"].as_f64().expect("max");
            eprintln!("{}: {axis} max error {m:.3} m", side.display());
            assert!(m < 1.0, "{axis}: max error {m} m on {}", side.display());
        }
    }

    // What the outage cost, counted: every truth frame sent during the cut was either dropped
    // by the link (a gap) or came late and was expired.
    let rb = json(&ctrl.join("proc/bridge.0.report.json"));
    let truth = &rb["received"]["truth"];
    let (gaps, expired) = (
        truth["gaps"].as_u64().unwrap_or(0),
        truth["expired"].as_u64().unwrap_or(0),
    );
    eprintln!(
        "controller side, truth: {gaps} gaps, {expired} expired, longest accepted transit {} ns, longest seen {} ns",
        truth["max_transit_ns"], truth["max_transit_seen_ns"]
    );
    assert!(
        gaps + expired >= 500,
        "a 1 s cut at 1 kHz cost only {gaps} + {expired}: {rb:#}"
    );
}
