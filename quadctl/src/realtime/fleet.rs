//! `quadctl run --vehicles N` (issue 15): N vehicles, each its own plant, sensors and
//! controller, each a run of its own (id, prefix, private iceoryx2 root, supervisor thread),
//! started together. Vehicle `i` is `v<i>`, flies the scenario with seed `seed + i` (vehicles
//! with one noise draw would be one vehicle N times) and writes `<out>/v<i>/`; `fleet.json`
//! and the table list each. On a split fleet vehicle `i`'s link is the given endpoints with
//! port + `i`, keyed `quad/v<i>/…`.

use super::{RunOptions, RunOutcome};
use crate::report;
use anyhow::{anyhow, bail, Result};
use serde_json::{json, Value};
use std::path::PathBuf;

/// Most vehicles one `quadctl run` starts (each is three processes and a recorder).
pub const MAX_VEHICLES: usize = 64;

/// How a fleet ended: each vehicle's outcome (or why it failed), in vehicle order.
pub struct FleetOutcome {
    pub out_dir: PathBuf,
    pub vehicles: Vec<(String, Result<RunOutcome>)>,
    pub table: String,
    /// The first signal that stopped a vehicle early.
    pub interrupted_by: Option<i32>,
}

impl FleetOutcome {
    pub fn failed(&self) -> usize {
        self.vehicles.iter().filter(|(_, r)| r.is_err()).count()
    }
}

/// The id of vehicle `i` of a fleet.
pub fn vehicle_id(i: usize) -> String {
    format!("v{i}")
}

/// Vehicle `i`'s options: its directory, seed, id and link.
fn vehicle_options(opts: &RunOptions, i: usize) -> Result<RunOptions> {
    let mut o = opts.clone();
    let id = vehicle_id(i);
    o.out_dir = opts.out_dir.join(&id);
    o.scenario.seed = opts.scenario.seed.wrapping_add(i as u64);
    o.progress = false;
    if let Some(sp) = &mut o.split {
        sp.vehicle = id;
        let shift = |flag: &str, list: &mut Vec<String>| -> Result<()> {
            for v in list.iter_mut() {
                let mut e = bridge::endpoint::Endpoint::parse(flag, v)?;
                e.port = u16::try_from(e.port as usize + i)
                    .ok()
                    .filter(|p| *p > 0)
                    .ok_or_else(|| {
                        anyhow!(
                            "{flag} {v:?}: vehicle {i} would use port {} (allowed: port + vehicles - 1 <= 65535)",
                            e.port as usize + i
                        )
                    })?;
                *v = e.to_string();
            }
            Ok(())
        };
        shift("--listen", &mut sp.listen)?;
        shift("--connect", &mut sp.connect)?;
    }
    Ok(o)
}

/// Flies `n` vehicles at once; every vehicle's options are checked before any starts.
pub fn run_fleet(opts: &RunOptions, n: usize) -> Result<FleetOutcome> {
    if !(1..=MAX_VEHICLES).contains(&n) {
        bail!("--vehicles = {n}: out of range (allowed: 1 to {MAX_VEHICLES})");
    }
    let per: Vec<RunOptions> = (0..n)
        .map(|i| vehicle_options(opts, i))
        .collect::<Result<_>>()?;
    for o in &per {
        o.validate()?;
    }
    report::prepare_out_dir(&opts.out_dir)?;
    let results: Vec<Result<RunOutcome>> = std::thread::scope(|s| {
        let handles: Vec<_> = per.iter().map(|o| s.spawn(move || super::run(o))).collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow!("the vehicle's supervisor panicked")))
            })
            .collect()
    });
    let vehicles: Vec<(String, Result<RunOutcome>)> = (0..n).map(vehicle_id).zip(results).collect();
    let interrupted_by = vehicles
        .iter()
        .filter_map(|(_, r)| r.as_ref().ok().and_then(|o| o.interrupted_by))
        .next();
    let report = fleet_json(opts, &vehicles);
    report::write_atomic(
        &opts.out_dir,
        "fleet.json",
        &serde_json::to_vec_pretty(&report)?,
    )?;
    Ok(FleetOutcome {
        out_dir: opts.out_dir.clone(),
        table: table(&report),
        vehicles,
        interrupted_by,
    })
}

/// One vehicle's line of `fleet.json`: tracking, the controller's timing, restarts.
fn vehicle_entry(id: &str, opts: &RunOptions, r: &Result<RunOutcome>) -> Value {
    let dir = opts.out_dir.join(id);
    match r {
        Err(e) => json!({ "vehicle": id, "dir": dir, "error": format!("{e:#}") }),
        Ok(o) => {
            let ctrl = &o.timing["processes"]["rt-controller"];
            let tracking: serde_json::Map<String, Value> = o
                .summary
                .controllers
                .iter()
                .next()
                .map(|(_, c)| {
                    crate::summary::CHANNELS
                        .iter()
                        .enumerate()
                        .map(|(k, ch)| {
                            let s = c.channel(k);
                            (
                                ch.to_string(),
                                json!({ "rms_error": s.rms_error, "max_abs_error": s.max_abs_error }),
                            )
                        })
                        .collect()
                })
                .unwrap_or_default();
            let restarts: u64 = o.timing["processes"]
                .as_object()
                .map(|m| m.values().filter_map(|p| p["restarts"].as_u64()).sum())
                .unwrap_or(0);
            json!({
                "vehicle": id,
                "dir": dir,
                "run_id": o.timing["run_id"],
                "seed": o.summary.seed,
                "controller": o.timing["controller"],
                "tracking": tracking,
                "controller_lateness": ctrl["lateness"],
                "deadline_misses": ctrl["deadline_misses"],
                "cycles": ctrl["cycles"],
                "restarts": restarts,
                "interrupted_by_signal": o.interrupted_by,
            })
        }
    }
}

fn fleet_json(opts: &RunOptions, vehicles: &[(String, Result<RunOutcome>)]) -> Value {
    json!({
        "scenario": opts.scenario.name,
        "duration_s": opts.scenario.duration_s,
        "vehicles": vehicles.iter().map(|(id, r)| vehicle_entry(id, opts, r)).collect::<Vec<_>>(),
        "split": opts.split.as_ref().map(|sp| sp.role.name()),
    })
}

/// The terminal table: a line per vehicle.
pub fn table(report: &Value) -> String {
    let mut s = format!(
        "fleet of {} ({} s each)\n{:<8} {:>6} {:>8} {:>8} {:>8} {:>9} {:>22} {:>7} {:>8}\n",
        report["vehicles"].as_array().map_or(0, Vec::len),
        report["duration_s"],
        "vehicle",
        "seed",
        "rms x",
        "rms y",
        "rms z",
        "max |e|",
        "ctrl late p50/p99 µs",
        "misses",
        "restarts"
    );
    let f = |v: &Value| v.as_f64().map_or("-".into(), |x| format!("{x:.4}"));
    let us = |v: &Value| {
        v.as_f64()
            .map_or("-".into(), |x| format!("{:.0}", x * 1e-3))
    };
    for v in report["vehicles"].as_array().into_iter().flatten() {
        let id = v["vehicle"].as_str().unwrap_or("?");
        if let Some(e) = v["error"].as_str() {
            s += &format!("{id:<8} failed: {e}\n");
            continue;
        }
        let t = &v["tracking"];
        let max = ["x", "y", "z"]
            .iter()
            .filter_map(|c| t[c]["max_abs_error"].as_f64())
            .fold(f64::NAN, f64::max);
        let l = &v["controller_lateness"];
        s += &format!(
            "{:<8} {:>6} {:>8} {:>8} {:>8} {:>9} {:>22} {:>7} {:>8}\n",
            id,
            v["seed"].to_string(),
            f(&t["x"]["rms_error"]),
            f(&t["y"]["rms_error"]),
            f(&t["z"]["rms_error"]),
            f(&json!(max)),
            format!("{}/{}", us(&l["p50_ns"]), us(&l["p99_ns"])),
            v["deadline_misses"].to_string(),
            v["restarts"].to_string()
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use scenario::Scenario;

    #[test]
    fn each_vehicle_has_its_directory_seed_id_and_port() {
        let mut o = RunOptions::new(Scenario::paper());
        o.out_dir = PathBuf::from("/tmp/fleet");
        o.split = Some(super::super::Split {
            role: bridge::role::Role::Plant,
            vehicle: "v0".into(),
            listen: vec!["udp/10.0.0.1:7447".into()],
            connect: vec!["tcp/[::1]:8000".into()],
            join_timeout_s: 10.0,
            same_clock: false,
            free_run_clock: false,
            bridge_priority: crate::realtime::BRIDGE_PRIORITY,
            credentials: None,
        });
        let v2 = vehicle_options(&o, 2).expect("vehicle 2");
        assert_eq!(v2.out_dir, PathBuf::from("/tmp/fleet/v2"));
        assert_eq!(v2.scenario.seed, o.scenario.seed + 2);
        let sp = v2.split.expect("split");
        assert_eq!(sp.vehicle, "v2");
        assert_eq!(sp.listen, ["udp/10.0.0.1:7449"]);
        assert_eq!(sp.connect, ["tcp/[::1]:8002"]);
    }

    #[test]
    fn a_port_past_65535_and_a_bad_count_are_refused() {
        let mut o = RunOptions::new(Scenario::paper());
        o.split = Some(super::super::Split {
            role: bridge::role::Role::Controller,
            vehicle: "v0".into(),
            listen: vec![],
            connect: vec!["tcp/h:65535".into()],
            join_timeout_s: 10.0,
            same_clock: false,
            free_run_clock: false,
            bridge_priority: crate::realtime::BRIDGE_PRIORITY,
            credentials: None,
        });
        assert!(vehicle_options(&o, 0).is_ok());
        let e = vehicle_options(&o, 1).expect_err("refused").to_string();
        assert!(e.contains("--connect") && e.contains("65536"), "{e}");
        for n in [0, MAX_VEHICLES + 1] {
            let Err(e) = run_fleet(&o, n) else {
                panic!("{n} vehicles accepted")
            };
            let e = e.to_string();
            assert!(e.contains("--vehicles") && e.contains("allowed"), "{e}");
        }
    }
}
