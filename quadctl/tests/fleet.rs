//! Fleets (issue 15): `quadctl run --vehicles N` flies N vehicles at once, each its own plant,
//! sensors and controller, each tracking as a single run does; with `--role`, each vehicle is
//! its own split run, keyed `quad/v<i>/…`, on the endpoints' port + i. Nothing here asserts a
//! timing: counts, identities and tracking (physical tolerances).

mod common;

use common::{json, serial, short_scenario, text};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};

/// Tracking within 10 % (+1 cm) of the single run, axis by axis (the split runs' bound).
fn tracks_as(dir: &Path, single: &Path) {
    common::tracks_as_one_host(single, &[dir]);
}

fn single_run(scen: &Path, out: &Path) {
    let o = Command::new(common::quadctl_bin())
        .args(["run", "--scenario"])
        .arg(scen)
        .arg("--out")
        .arg(out)
        .output()
        .expect("quadctl runs");
    assert!(o.status.success(), "single run: {}", text(&o));
}

#[test]
fn four_vehicles_fly_the_paper_mission_each_as_a_single_run_does() {
    let _g = serial();
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    let duration = 20.0;
    let scen = short_scenario(d, duration);
    let (one, fleet) = (d.join("one"), d.join("fleet"));
    single_run(&scen, &one);
    let o = Command::new(common::quadctl_bin())
        .args(["run", "--vehicles", "4", "--scenario"])
        .arg(&scen)
        .arg("--out")
        .arg(&fleet)
        .output()
        .expect("quadctl runs");
    assert!(o.status.success(), "fleet: {}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("{out}");
    let report = json(&fleet.join("fleet.json"));
    let vehicles = report["vehicles"].as_array().expect("vehicles");
    assert_eq!(vehicles.len(), 4, "{report:#}");
    let seed = json(&one.join("summary.json"))["seed"]
        .as_u64()
        .expect("seed");
    let mut run_ids = Vec::new();
    for (i, v) in vehicles.iter().enumerate() {
        let id = format!("v{i}");
        assert_eq!(v["vehicle"], id.as_str(), "{v:#}");
        assert!(v.get("error").is_none(), "{id}: {v:#}");
        // The table lists each vehicle.
        assert!(
            out.lines().any(|l| l.starts_with(&format!("{id} "))),
            "{id} not in the table:\n{out}"
        );
        let vdir = fleet.join(&id);
        let s = json(&vdir.join("summary.json"));
        assert_eq!(s["seed"].as_u64(), Some(seed + i as u64), "{id}'s seed");
        let t = json(&vdir.join("timing.json"));
        run_ids.push(t["run_id"].as_str().expect("run id").to_string());
        // Each its own three processes, each controller a whole mission of cycles (a host
        // stall skips periods, counted as such).
        for p in ["plant-sim", "sensors", "rt-controller"] {
            assert!(t["processes"][p].is_object(), "{id}: no {p}: {t:#}");
        }
        let c = &t["processes"]["rt-controller"];
        let cycles =
            c["cycles"].as_u64().expect("cycles") + c["skipped_periods"].as_u64().unwrap_or(0);
        let period_s = c["period_ns"].as_f64().expect("period") * 1e-9;
        assert!(
            cycles as f64 >= 0.95 * duration / period_s,
            "{id}: {cycles} controller periods in {duration} s: {c:#}"
        );
        assert_eq!(v["run_id"], t["run_id"], "fleet.json names {id}'s run");
        tracks_as(&vdir, &one);
    }
    run_ids.sort();
    run_ids.dedup();
    assert_eq!(run_ids.len(), 4, "four runs of their own: {run_ids:?}");
}

#[test]
fn a_split_fleet_links_each_vehicle_on_its_own_port_and_key() {
    let _g = serial();
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    let scen = short_scenario(d, 10.0);
    let (one, plant, ctrl) = (d.join("one"), d.join("plant"), d.join("ctrl"));
    single_run(&scen, &one);
    // Two consecutive free ports on loopback.
    let port = (20_000u16..60_000)
        .step_by(7)
        .find(|p| {
            [*p, p + 1]
                .iter()
                .all(|q| std::net::TcpListener::bind(("127.0.0.1", *q)).is_ok())
        })
        .expect("two free ports");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let q = common::quadctl_bin();
    let plant_side = Command::new(&q)
        .args(common::plant_side_args(&scen, &plant, &endpoint))
        .args(["--vehicles", "2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the plant side starts");
    let mut plant_side = common::netns::Side(Some(plant_side));
    let c = Command::new(&q)
        .args(common::controller_side_args(&ctrl, &endpoint))
        .args(["--vehicles", "2", "--same-clock"])
        .output()
        .expect("the controller side runs");
    plant_side.both_succeeded(&c);
    let mut runs = Vec::new();
    for i in 0..2u16 {
        let id = format!("v{i}");
        let (tp, tc) = (
            json(&plant.join(&id).join("timing.json")),
            json(&ctrl.join(&id).join("timing.json")),
        );
        assert_eq!(tp["run_id"], tc["run_id"], "{id}: one run on both sides");
        runs.push(tp["run_id"].clone());
        for (t, role) in [(&tp, "plant"), (&tc, "controller")] {
            assert_eq!(t["split"]["role"], role);
            assert_eq!(t["split"]["vehicle"], id.as_str(), "{t:#}");
            let b = &t["bridge"]["report"];
            assert_eq!(b["vehicle"], id.as_str(), "{b:#}");
            assert_eq!(b["foreign_keys"], 0, "{id} {role}: {b:#}");
        }
        assert_eq!(
            tp["split"]["listen"],
            Value::from(vec![format!("tcp/127.0.0.1:{}", port + i)]),
            "{id}'s port"
        );
        // The plant side flew on this vehicle's controller's commands: one a cycle.
        let period_s = tc["processes"]["rt-controller"]["period_ns"]
            .as_f64()
            .expect("period")
            * 1e-9;
        let motor = tp["bridge"]["report"]["received"]["motor"]["published"]
            .as_u64()
            .unwrap_or(0);
        assert!(
            motor as f64 >= 0.9 * 10.0 / period_s,
            "{id}: {motor} motor commands relayed: {tp:#}"
        );
        tracks_as(&plant.join(&id), &one);
    }
    assert_ne!(runs[0], runs[1], "each vehicle its own run");
    // Two vehicles' halves are no one run: merging them is refused, naming both runs.
    let m = Command::new(&q)
        .args(["merge", "--plant"])
        .arg(plant.join("v0"))
        .arg("--controller")
        .arg(ctrl.join("v1"))
        .arg("--out")
        .arg(d.join("merged"))
        .output()
        .expect("quadctl merge runs");
    let err = String::from_utf8_lossy(&m.stderr);
    assert!(!m.status.success(), "merged two vehicles: {}", text(&m));
    assert!(err.contains("not two sides of one run"), "{err}");
    assert!(!d.join("merged/timing.json").exists(), "nothing written");
}
