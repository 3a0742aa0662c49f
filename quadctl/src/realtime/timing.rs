//! `timing.json`: per process and topic, lateness and execution percentiles, deadline misses,
//! sequence gaps and RT status, from the reports the children write when they stop (or, for a
//! child killed before it could, from its last health message), plus the host steal time.

use serde::Serialize;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::Path;

/// CPU time counters of /proc/stat's first line (jiffies).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct CpuTimes {
    pub total: u64,
    pub steal: u64,
}

impl CpuTimes {
    pub fn read() -> Option<Self> {
        let text = std::fs::read_to_string("/proc/stat").ok()?;
        Self::parse(&text)
    }

    /// `cpu  user nice system idle iowait irq softirq steal guest guest_nice`; guest time is
    /// already counted in user, so it is left out of the total.
    pub fn parse(text: &str) -> Option<Self> {
        let line = text.lines().find(|l| l.starts_with("cpu "))?;
        let v: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .map(|x| x.parse().unwrap_or(0))
            .collect();
        if v.len() < 8 {
            return None;
        }
        Some(Self {
            total: v.iter().take(8).sum(),
            steal: v[7],
        })
    }
}

/// Host steal time between two readings.
pub fn steal(start: Option<CpuTimes>, end: Option<CpuTimes>) -> Value {
    // SAFETY: sysconf has no preconditions.
    let tck = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    match (start, end) {
        (Some(a), Some(b)) => {
            let total = b.total.saturating_sub(a.total);
            let st = b.steal.saturating_sub(a.steal);
            json!({
                "steal_s": st as f64 / tck,
                "cpu_time_s": total as f64 / tck,
                "steal_fraction": if total > 0 { st as f64 / total as f64 } else { 0.0 },
                "source": "/proc/stat",
            })
        }
        _ => json!({ "steal_s": null, "source": "/proc/stat unreadable" }),
    }
}

/// One child's instances as the supervisor saw them.
#[derive(Debug, Clone, Serialize)]
pub struct InstanceInfo {
    pub instance: u64,
    pub pid: u32,
    /// "exit 0", "signal 9", "running" (when the run ended).
    pub exit: String,
    pub wall_start_s: f64,
    pub wall_end_s: Option<f64>,
}

fn read(path: &Path) -> Option<Value> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

fn summary(v: &Value) -> Value {
    let pick = |k: &str| v.get(k).cloned().unwrap_or(Value::Null);
    json!({
        "count": pick("count"),
        "p50_ns": pick("p50_ns"),
        "p90_ns": pick("p90_ns"),
        "p99_ns": pick("p99_ns"),
        "p999_ns": pick("p999_ns"),
        "max_ns": pick("max_ns"),
    })
}

fn u(v: &Value, path: &[&str]) -> u64 {
    let mut x = v;
    for p in path {
        match x.get(p) {
            Some(n) => x = n,
            None => return 0,
        }
    }
    x.as_u64().unwrap_or(0)
}

/// The entry of one process: per-instance reports, and the figures of the instance that ran
/// longest (percentiles cannot be merged without the histograms) plus counters summed over
/// every instance.
pub fn process_entry(
    run_dir: &Path,
    name: &str,
    instances: &[InstanceInfo],
    last_health: Option<Value>,
) -> (Value, BTreeMap<String, Value>) {
    let mut list = Vec::new();
    let mut reports = Vec::new();
    for i in instances {
        let status = read(&run_dir.join(format!("proc/{name}.{}.status.json", i.instance)));
        let report = read(&run_dir.join(format!("proc/{name}.{}.report.json", i.instance)));
        list.push(json!({
            "instance": i.instance,
            "pid": i.pid,
            "exit": i.exit,
            "wall_start_s": i.wall_start_s,
            "wall_end_s": i.wall_end_s,
            "rt_status": status,
            "report_written": report.is_some(),
        }));
        if let Some(r) = report {
            reports.push(r);
        }
    }
    let main = reports
        .iter()
        .max_by_key(|r| u(r, &["monitor", "counters", "cycles"]));
    let sum = |path: &[&str]| reports.iter().map(|r| u(r, path)).sum::<u64>();
    let mut topics: BTreeMap<String, Value> = BTreeMap::new();
    for r in &reports {
        if let Some(Value::Object(t)) = r.get("topics") {
            for (k, v) in t {
                let e = topics.entry(k.clone()).or_insert_with(|| json!({}));
                for f in [
                    "received",
                    "gaps",
                    "lost",
                    "duplicates",
                    "restarts",
                    "rejected",
                    "stale",
                ] {
                    let add = v.get(f).and_then(Value::as_u64).unwrap_or(0);
                    let cur = e.get(f).and_then(Value::as_u64).unwrap_or(0);
                    e[f] = json!(cur + add);
                }
            }
        }
    }
    let entry = json!({
        "restarts": instances.len().saturating_sub(1),
        "instances": list,
        "rt_status": main.and_then(|r| r.get("rt_status").cloned())
            .or_else(|| instances.first().and_then(|i| read(&run_dir.join(format!("proc/{name}.{}.status.json", i.instance))))),
        "period_ns": main.map(|r| r["monitor"]["period_ns"].clone()),
        "deadline_ns": main.map(|r| r["monitor"]["deadline_ns"].clone()),
        "lateness": main.map(|r| summary(&r["monitor"]["lateness"])),
        "execution": main.map(|r| summary(&r["monitor"]["exec"])),
        "input_age": main.map(|r| summary(&r["monitor"]["input_age"])),
        "cycles": sum(&["monitor", "counters", "cycles"]),
        "deadline_misses": sum(&["monitor", "counters", "misses"]),
        "overruns": sum(&["monitor", "counters", "overruns"]),
        "skipped_periods": sum(&["monitor", "counters", "skipped_periods"]),
        "escalations": sum(&["monitor", "counters", "escalations"]),
        "max_consecutive_misses": reports.iter().map(|r| u(r, &["monitor", "counters", "max_consecutive_misses"])).max().unwrap_or(0),
        "injected_overruns": sum(&["injected_overruns"]),
        "injected_flagged": sum(&["injected_flagged"]),
        "extra": reports.iter().map(|r| r.get("extra").cloned().unwrap_or(Value::Null)).collect::<Vec<_>>(),
        "reports_missing": instances.len() - reports.len(),
        "last_health": last_health,
    });
    (entry, topics)
}

/// Sensor-to-actuator latency: newest sensor sample's stamp → motor command published by the
/// controller, and → received by plant-sim; from the longest-running instance of each
/// (summaries, ns).
pub fn sensor_to_actuator(processes: &serde_json::Map<String, Value>) -> Value {
    let pick = |p: &str, k: &str| {
        processes
            .get(p)
            .and_then(|e| e["extra"].as_array())
            .and_then(|a| {
                a.iter()
                    .filter(|x| x[k]["count"].as_u64().unwrap_or(0) > 0)
                    .max_by_key(|x| x[k]["count"].as_u64().unwrap_or(0))
            })
            .map_or(Value::Null, |x| summary(&x[k]))
    };
    json!({
        "imu_to_command": pick("rt-controller", "imu_to_command"),
        "publish_to_command": pick("rt-controller", "publish_to_command"),
        "boundary_to_truth_published": pick("sensors", "boundary_to_truth_published"),
        "truth_to_sample_published": pick("sensors", "truth_to_sample_published"),
        "imu_to_plant": pick("plant-sim", "imu_to_plant"),
        "trigger": processes
            .get("rt-controller")
            .and_then(|e| e["extra"].as_array())
            .and_then(|a| a.iter().find_map(|x| x["trigger"].as_str()))
            .unwrap_or("unknown"),
        "note": "stamp of the newest sensor sample a command was computed from (the plant \
                 state it was sampled at) to the command leaving the controller, and to its \
                 receipt by the plant cycle that reads it; publish_to_command: that sample's \
                 publication by the sensors to the command leaving the controller; the emulated chain \
                 before it: boundary_to_truth_published (the plant's wake-up lateness and step) \
                 and truth_to_sample_published (the truth topic's wake-up and the sensor stage)",
    })
}
