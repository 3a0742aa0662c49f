//! `quadctl merge` (issue 15): the two halves of a split run, each host's run directory, made
//! one run directory that `quadctl report` reads as it reads a one-host run: the plant side's
//! flight (scenario, time series, record, summary; both sides record the whole vehicle), every
//! process's timing and percentile files, both bridges' reports. With a one-host run of the
//! same scenario as the baseline, its controller's lateness histogram goes in beside the split
//! one's (`rt-controller-one-host`), and `merge.json` compares the two.

use crate::report;
use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// The baseline controller's name in the merged `proc/` (its `.hgrm` curves).
pub const BASELINE: &str = "rt-controller-one-host";

pub struct MergeOutcome {
    pub out_dir: PathBuf,
    pub report: Value,
    pub table: String,
}

fn timing(dir: &Path) -> Result<Value> {
    let p = dir.join("timing.json");
    let bytes = std::fs::read(&p).with_context(|| {
        format!(
            "{}: no timing.json (not a run directory, or the run did not end)",
            dir.display()
        )
    })?;
    serde_json::from_slice(&bytes).with_context(|| format!("{}", p.display()))
}

/// The side a run directory is, checked against what was asked.
fn side(dir: &Path, want: &str) -> Result<Value> {
    let t = timing(dir)?;
    let role = t["split"]["role"]
        .as_str()
        .unwrap_or("none (a one-host run)");
    if role != want {
        bail!(
            "{}: the {role} side's run directory, not the {want} side's",
            dir.display()
        );
    }
    Ok(t)
}

/// Copies `from/name` to `to/as_name` when it exists (a hard link where it can).
fn carry(from: &Path, to: &Path, name: &str, as_name: &str) -> Result<bool> {
    let src = from.join(name);
    if !src.is_file() {
        return Ok(false);
    }
    let dst = to.join(as_name);
    let _ = std::fs::remove_file(&dst);
    if std::fs::hard_link(&src, &dst).is_err() {
        std::fs::copy(&src, &dst)
            .with_context(|| format!("cannot copy {} to {}", src.display(), dst.display()))?;
    }
    Ok(true)
}

/// `proc/` files of `processes` from `from`, renamed by `rename`.
fn carry_proc(from: &Path, to: &Path, keep: impl Fn(&str) -> Option<String>) -> Result<usize> {
    let mut n = 0;
    let Ok(rd) = std::fs::read_dir(from.join("proc")) else {
        return Ok(0);
    };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(as_name) = keep(&name) {
            n += carry(&from.join("proc"), &to.join("proc"), &name, &as_name)? as usize;
        }
    }
    Ok(n)
}

fn lateness(t: &Value) -> Value {
    t["processes"]["rt-controller"]["lateness"].clone()
}

/// Merges `plant` and `controller` (the two sides of one run) into `out`, with `baseline`
/// (a one-host run) for the controller's lateness.
pub fn merge(
    plant: &Path,
    controller: &Path,
    baseline: Option<&Path>,
    out: &Path,
) -> Result<MergeOutcome> {
    let (tp, tc) = (side(plant, "plant")?, side(controller, "controller")?);
    if tp["run_id"] != tc["run_id"] {
        bail!(
            "{} is run {} and {} is run {}: not two sides of one run",
            plant.display(),
            tp["run_id"],
            controller.display(),
            tc["run_id"]
        );
    }
    let tb = match baseline {
        Some(b) => {
            let t = timing(b)?;
            if !t["split"].is_null() {
                bail!(
                    "--baseline {}: a split run's side, not a one-host run",
                    b.display()
                );
            }
            if t["scenario"] != tp["scenario"] || t["duration_s"] != tp["duration_s"] {
                bail!(
                    "--baseline {}: scenario {} for {} s, the split run flew {} for {} s",
                    b.display(),
                    t["scenario"],
                    t["duration_s"],
                    tp["scenario"],
                    tp["duration_s"]
                );
            }
            Some(t)
        }
        None => None,
    };
    for d in [plant, controller].into_iter().chain(baseline) {
        if std::fs::canonicalize(d).ok() == std::fs::canonicalize(out).ok() {
            bail!("--out {}: one of the merged directories", out.display());
        }
    }
    report::prepare_out_dir(out)?;
    std::fs::create_dir_all(out.join("proc"))?;
    // The flight: the plant side's (its truth is the vehicle's).
    for f in [
        "scenario.toml",
        "timeseries.csv",
        "truth.csv",
        "summary.json",
        "run.json",
        "record.json",
        "controller.json",
        crate::realtime::flight_log::FILE,
    ] {
        carry(plant, out, f, f)?;
    }
    let from_side = |name: &str, procs: &[&str], bridge_as: &str| -> Option<String> {
        if let Some(rest) = name.strip_prefix("bridge.") {
            return Some(format!("{bridge_as}.{rest}"));
        }
        procs
            .iter()
            .any(|p| name.starts_with(&format!("{p}.")))
            .then(|| name.to_string())
    };
    carry_proc(plant, out, |n| {
        from_side(n, &["plant-sim", "sensors"], "bridge-plant")
    })?;
    carry_proc(controller, out, |n| {
        from_side(n, &["rt-controller"], "bridge-controller")
    })?;
    if let Some(b) = baseline {
        carry_proc(b, out, |n| {
            let rest = n.strip_prefix("rt-controller.")?;
            rest.ends_with(".hgrm")
                .then(|| format!("{BASELINE}.{rest}"))
        })?;
    }
    // timing.json: every process, both bridges, both sides' events.
    let mut merged = tp.clone();
    merged["processes"]["rt-controller"] = tc["processes"]["rt-controller"].clone();
    merged["bridge"] = json!({ "plant": tp["bridge"], "controller": tc["bridge"] });
    merged["split"] = json!({ "merged": true, "plant": tp["split"], "controller": tc["split"], "plant_dir": plant, "controller_dir": controller });
    let mut events: Vec<Value> = Vec::new();
    for (t, who) in [(&tp, "plant"), (&tc, "controller")] {
        for e in t["events"].as_array().into_iter().flatten() {
            let mut e = e.clone();
            e["side"] = json!(who);
            events.push(e);
        }
    }
    events.sort_by(|a, b| {
        a["t"]
            .as_f64()
            .unwrap_or(f64::MAX)
            .total_cmp(&b["t"].as_f64().unwrap_or(f64::MAX))
    });
    merged["events"] = json!(events);
    if let Some(tb) = &tb {
        merged["processes"][BASELINE] = tb["processes"]["rt-controller"].clone();
    }
    report::write_atomic(out, "timing.json", &serde_json::to_vec_pretty(&merged)?)?;

    let ratio = |a: &Value, b: &Value, k: &str| match (a[k].as_f64(), b[k].as_f64()) {
        (Some(x), Some(y)) if y > 0.0 => json!(x / y),
        _ => Value::Null,
    };
    let (ls, lb) = (lateness(&tc), tb.as_ref().map(lateness));
    let keys = ["p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"];
    let summary_of = |dir: &Path| -> Value {
        std::fs::read(dir.join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or(Value::Null)
    };
    let tracking = |dir: &Path| -> Value {
        let s = summary_of(dir);
        let c = tp["controller"].as_str().unwrap_or("adrc");
        json!(["x", "y", "z"].map(|a| s[c][a]["rms_error"].clone()))
    };
    let report = json!({
        "run_id": tp["run_id"],
        "scenario": tp["scenario"],
        "controller_lateness": {
            "split": ls,
            "one_host": lb,
            "ratio_split_over_one_host": lb.as_ref().map(|b| keys.iter().map(|k| (k.to_string(), ratio(&ls, b, k))).collect::<serde_json::Map<_, _>>()),
        },
        "tracking_rms_xyz_m": {
            "plant_side": tracking(plant),
            "controller_side": tracking(controller),
            "one_host": baseline.map(tracking),
        },
        "clock": { "plant": tp["bridge"]["report"]["clock"]["estimate"], "controller": tc["bridge"]["report"]["clock"]["estimate"] },
        "link_transit": { "to_plant": tp["bridge"]["report"]["received_transit"], "to_controller": tc["bridge"]["report"]["received_transit"] },
    });
    report::write_atomic(out, "merge.json", &serde_json::to_vec_pretty(&report)?)?;
    let table = table(&report);
    Ok(MergeOutcome {
        out_dir: out.to_path_buf(),
        report,
        table,
    })
}

fn table(r: &Value) -> String {
    let us = |v: &Value| {
        v.as_f64()
            .map_or("-".to_string(), |x| format!("{:.1}", x * 1e-3))
    };
    let mut s = format!("merged split run {} ({})\ncontroller lateness (µs)   {:>8} {:>8} {:>8} {:>8} {:>9} {:>8}\n", r["run_id"].as_str().unwrap_or("?"), r["scenario"].as_str().unwrap_or("?"), "p50", "p90", "p99", "p99.9", "max", "cycles");
    let keys = ["p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"];
    let l = &r["controller_lateness"];
    for (name, v) in [
        ("split, with the bridge", &l["split"]),
        ("one host", &l["one_host"]),
    ] {
        if v.is_null() {
            continue;
        }
        let [a, b, c, d, e] = keys.map(|k| us(&v[k]));
        s += &format!(
            "{name:<26} {a:>8} {b:>8} {c:>8} {d:>8} {e:>9} {:>8}\n",
            v["count"].to_string()
        );
    }
    if let Some(q) = l["ratio_split_over_one_host"].as_object() {
        let f = |k: &str| {
            q.get(k)
                .and_then(Value::as_f64)
                .map_or("-".into(), |x| format!("{x:.2}"))
        };
        let [a, b, c, d, e] = keys.map(f);
        s += &format!(
            "{:<26} {a:>8} {b:>8} {c:>8} {d:>8} {e:>9}\n",
            "ratio split/one host"
        );
    }
    let t = &r["tracking_rms_xyz_m"];
    for (name, k) in [
        ("plant side", "plant_side"),
        ("controller side", "controller_side"),
        ("one host", "one_host"),
    ] {
        if let Some(a) = t[k].as_array() {
            let v: Vec<String> = a
                .iter()
                .map(|x| x.as_f64().map_or("-".into(), |x| format!("{x:.4}")))
                .collect();
            s += &format!("tracking rms x/y/z, {name}: {} m\n", v.join(" / "));
        }
    }
    for (name, k) in [("plant", "plant"), ("controller", "controller")] {
        let e = &r["clock"][k];
        if let Some(o) = e["offset_ns"].as_f64() {
            s += &format!(
                "clock offset seen by the {name} side: {:.1} µs ± {:.1} µs\n",
                o * 1e-3,
                e["uncertainty_ns"].as_f64().unwrap_or(f64::NAN) * 1e-3
            );
        }
    }
    s
}
