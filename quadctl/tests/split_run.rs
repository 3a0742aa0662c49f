//! A run split in two over Zenoh (issue 15): `--role plant` hosts the run (plant-sim, sensors,
//! the scenario), `--role controller` joins it from a Linux time namespace whose
//! CLOCK_MONOTONIC is 7 s ahead. As root the two sides are in two network namespaces joined by
//! a veth pair, over UDP (else on loopback TCP, one network). The split run flies the
//! mission as a one-host run does, and each side measures the other's clock offset to within
//! 100 µs of the 7 s injected. Nothing here asserts a timing.

mod common;

use common::netns::{wait_for_plant_side, NetnsPair, Side, ADDR_A};
use common::{json, serial, short_scenario, text};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The controller side's CLOCK_MONOTONIC ahead of the plant side's (s).
const SHIFT_S: i64 = 7;

/// Until something accepts on `port` (bounded: a stalled VM pauses everything alike).
fn wait_listening(port: u16) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "nothing listens on {port}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Whether this host can give a process a shifted CLOCK_MONOTONIC (root, time namespaces).
fn time_namespaces() -> bool {
    Command::new("unshare")
        .args(["--time", "--monotonic", "1", "true"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn clock_of(dir: &Path) -> Value {
    json(&dir.join("timing.json"))["bridge"]["report"]["clock"].clone()
}

#[test]
fn a_split_run_across_shifted_clocks_flies_as_one_host_and_measures_the_offset() {
    let _g = serial();
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    let scen = short_scenario(d, 20.0);
    let q = common::quadctl_bin();
    let (one, plant, ctrl) = (d.join("one"), d.join("plant"), d.join("ctrl"));
    common::one_host_run(&q, &scen, &one);

    // Root: the two sides in two network namespaces joined by a veth pair, over UDP (the
    // transport docs/hil.md gives a Pi); else both on loopback TCP.
    let net = if common::netns::is_root() {
        Some(NetnsPair::new().expect("root, yet no namespaces and veth pair (iproute2?)"))
    } else {
        eprintln!("not root: no network namespaces; both sides on loopback TCP");
        None
    };
    let (endpoint, port) = match &net {
        Some(_) => (format!("udp/{ADDR_A}:7447"), None),
        None => {
            let port = common::free_port();
            (format!("tcp/127.0.0.1:{port}"), Some(port))
        }
    };
    // In namespace a or b of the pair, or here.
    let in_ns = |side: fn(&NetnsPair) -> &str| match &net {
        Some(n) => n.exec(side(n), &q),
        None => Command::new(&q),
    };
    let plant_side = in_ns(|n| &n.a)
        .args(common::plant_side_args(&scen, &plant, &endpoint))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the plant side starts");
    let mut plant_side = Side(Some(plant_side));
    match port {
        Some(port) => wait_listening(port),
        None => wait_for_plant_side(&plant),
    }
    let shifted = time_namespaces();
    let mut c = if shifted {
        let mut c = Command::new("ip");
        match &net {
            Some(n) => {
                c.args(["netns", "exec", &n.b, "unshare"]);
            }
            None => c = Command::new("unshare"),
        }
        c.args(["--time", "--monotonic", &SHIFT_S.to_string()])
            .arg(&q);
        c
    } else {
        eprintln!("no time namespaces here (not root?): both sides share one clock; the offset is checked against 0");
        in_ns(|n| &n.b)
    };
    let o = c
        .args(common::controller_side_args(&ctrl, &endpoint))
        .output()
        .expect("the controller side runs");
    plant_side.both_succeeded(&o);

    // One run: both sides carry the same id, and each recorded the whole vehicle.
    let (tp, tc) = (
        json(&plant.join("timing.json")),
        json(&ctrl.join("timing.json")),
    );
    assert_eq!(tp["run_id"], tc["run_id"], "one run id on both sides");
    assert_eq!(tp["split"]["role"], "plant");
    assert_eq!(tc["split"]["role"], "controller");
    let names = |t: &Value| -> Vec<String> {
        t["processes"]
            .as_object()
            .map(|m| m.keys().cloned().collect())
            .unwrap_or_default()
    };
    assert_eq!(names(&tp), ["plant-sim", "sensors"], "{tp:#}");
    assert_eq!(names(&tc), ["rt-controller"], "{tc:#}");

    // The controller's loop lateness with the bridge and without it, side by side (printed,
    // not asserted: a timing claim is a bench's; docs/hil.md has the figures). Over the bridge
    // a data-triggered cycle's lateness runs from the bridge's local publication.
    for (what, dir) in [("one host", &one), ("split, with the bridge", &ctrl)] {
        let l = &json(&dir.join("timing.json"))["processes"]["rt-controller"]["lateness"];
        let us = |k: &str| l[k].as_f64().unwrap_or(f64::NAN) * 1e-3;
        eprintln!(
            "controller lateness, {what}: p50 {:.1} µs, p90 {:.1}, p99 {:.1}, p99.9 {:.1}, max {:.1} ({} cycles)",
            us("p50_ns"),
            us("p90_ns"),
            us("p99_ns"),
            us("p999_ns"),
            us("max_ns"),
            l["count"]
        );
    }

    // Tracking within 10 % (+1 cm) of the one-host run, on both sides' records.
    common::tracks_as_one_host(&one, &[&plant, &ctrl]);

    // The offset each side measured, against the shift injected: within its own bound (half
    // the round trip: a physical certainty) and within 100 µs (the acceptance).
    let truth = if shifted { SHIFT_S as f64 * 1e9 } else { 0.0 };
    for (dir, want) in [(&plant, truth), (&ctrl, -truth)] {
        let c = clock_of(dir);
        let e = &c["estimate"];
        let (off, unc) = (
            e["offset_ns"]
                .as_f64()
                .unwrap_or_else(|| panic!("no estimate: {c:#}")),
            e["uncertainty_ns"].as_f64().expect("bound"),
        );
        let err = off - want;
        eprintln!(
            "{}: offset {off:.0} ns, error {err:.0} ns, bound {unc:.0} ns, drift {} ppm, {} pings",
            dir.display(),
            e["drift_ppm"],
            c["pings"]
        );
        assert!(
            err.abs() <= unc,
            "error {err} ns beyond the bound {unc} ns: {c:#}"
        );
        assert!(err.abs() <= 100_000.0, "error {err} ns over 100 µs: {c:#}");
    }
    let joined = json(&ctrl.join("proc/session.joined.json"));
    let err = joined["offset_ns"].as_f64().expect("offset") + truth;
    eprintln!("t0 mapped with an offset {err:.0} ns off");
    assert!(
        err.abs() <= joined["uncertainty_ns"].as_f64().expect("bound"),
        "{joined:#}"
    );

    // One report of both sides, with the one-host controller's lateness beside the split
    // one's: `quadctl report` reads the merged directory as a one-host run's.
    let merged = d.join("merged");
    let m = Command::new(&q)
        .args(["merge", "--plant"])
        .arg(&plant)
        .arg("--controller")
        .arg(&ctrl)
        .arg("--baseline")
        .arg(&one)
        .arg("--out")
        .arg(&merged)
        .output()
        .expect("quadctl merge runs");
    assert!(m.status.success(), "merge: {}", text(&m));
    eprintln!("{}", String::from_utf8_lossy(&m.stdout));
    let t = json(&merged.join("timing.json"));
    assert_eq!(t["run_id"], tp["run_id"]);
    let mut procs = names(&t);
    procs.sort();
    assert_eq!(
        procs,
        [
            "plant-sim",
            "rt-controller",
            "rt-controller-one-host",
            "sensors"
        ],
        "{t:#}"
    );
    let mj = json(&merged.join("merge.json"));
    for k in ["split", "one_host"] {
        let l = &mj["controller_lateness"][k];
        assert!(l["count"].as_u64().unwrap_or(0) > 0, "{k}: {mj:#}");
    }
    let r = Command::new(&q)
        .args(["report", "--no-plots"])
        .arg(&merged)
        .output()
        .expect("quadctl report runs");
    assert!(r.status.success(), "report: {}", text(&r));
    let rep = json(&merged.join("report/report.json"));
    let curves = rep.to_string();
    for p in [
        "\"rt-controller\"",
        "\"rt-controller-one-host\"",
        "\"plant-sim\"",
    ] {
        assert!(
            curves.contains(p),
            "no {p} curve in the merged report: {rep:#}"
        );
    }
}
