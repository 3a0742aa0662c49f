//! A split run flown over the secure UDP link (issue 15): `quic/` endpoints (Zenoh's QUIC
//! datagrams, TLS 1.3 with the run's credentials, mutual authentication and the access
//! control of `tls/`) across two network namespaces joined by a veth pair. The plant side
//! makes the credentials on first use and the controller side shares the directory. The run
//! tracks as a one-host run does (10 % + 1 cm), and the transit each side measured is
//! printed (a bench's matter, not asserted). Root only; addresses only inside the test's
//! namespaces.

mod common;

use common::netns::{wait_for_plant_side, NetnsPair, ADDR_A};
use common::{json, serial, short_scenario};

#[test]
fn a_split_run_over_quic_datagrams_flies_as_one_host() {
    let _g = serial();
    let Some(net) = NetnsPair::for_link_test() else {
        return;
    };
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    let scen = short_scenario(d, 20.0);
    let q = common::quadctl_bin();
    let (one, plant, ctrl, creds) = (
        d.join("one"),
        d.join("plant"),
        d.join("ctrl"),
        d.join("creds"),
    );
    common::one_host_run(&q, &scen, &one);

    let creds_s = creds.to_str().expect("utf8");
    let mut p = net.side(
        &net.a,
        &q,
        common::plant_side_args(&scen, &plant, "quic/0.0.0.0:7447")
            .into_iter()
            .chain(["--credentials", creds_s].map(Into::into)),
    );
    wait_for_plant_side(&plant);
    let c = net
        .exec(&net.b, &q)
        .args(common::controller_side_args(
            &ctrl,
            &format!("quic/{ADDR_A}:7447"),
        ))
        .args(["--credentials", creds_s])
        .output()
        .expect("the controller side runs");
    p.both_succeeded(&c);

    let (tp, tc) = (
        json(&plant.join("timing.json")),
        json(&ctrl.join("timing.json")),
    );
    assert_eq!(tp["run_id"], tc["run_id"], "one run id on both sides");
    for (side, t) in [("plant", &tp), ("controller", &tc)] {
        let r = &t["bridge"]["report"];
        for (topic, tr) in r["received_transit"].as_object().into_iter().flatten() {
            eprintln!(
                "{side} side over QUIC, {topic}: transit p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs ({} frames)",
                tr["p50_ns"].as_f64().unwrap_or(f64::NAN) * 1e-3,
                tr["p99_ns"].as_f64().unwrap_or(f64::NAN) * 1e-3,
                tr["max_ns"].as_f64().unwrap_or(f64::NAN) * 1e-3,
                tr["count"]
            );
        }
        // The link carried the vehicle: every topic the side receives arrived.
        let frames: u64 = r["received"]
            .as_object()
            .into_iter()
            .flat_map(|o| o.values())
            .map(|c| c["frames"].as_u64().unwrap_or(0))
            .sum();
        assert!(frames > 1000, "{side}: {frames} frames over QUIC: {r:#}");
    }
    common::tracks_as_one_host(&one, &[&plant, &ctrl]);
}
