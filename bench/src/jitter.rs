//! Measurement 3: wake-up lateness of the product's periodic RT loop against `cyclictest`.
//!
//! Our side is `rt_runtime::RtLoop` (absolute `clock_nanosleep` to each boundary,
//! deadline monitor) with an empty body, in a `quad-bench loop` child set up by
//! `rt_runtime::apply` exactly as a product process is. cyclictest runs with the same interval,
//! priority, CPU, memory lock and number of loops. Lateness is `woke − scheduled`, the
//! cyclictest definition, in both.
//!
//! cyclictest holds `/dev/cpu_dma_latency` at 0 µs while it runs (it says so on stdout): the
//! CPU may not enter deep idle states. Our loop holds the same request for the same reason, so
//! the pair differs only in the loop itself.
//!
//! cyclictest counts in whole microseconds (truncated); our loop keeps the same µs buckets
//! beside its ns histogram, and the ratios compare the two bucket sets.

use crate::proto::RtGrant;
use crate::stats::{Buckets, SparseUs, UsBuckets};
use rt_runtime::{MonitorConfig, OverrunInjector, PeriodicTimer, RtConfig, RtError, RtLoop};
use serde::{Deserialize, Serialize};
use std::io::Write as _;

/// cyclictest's `-h`: the histogram tracks 0..MAX_TRACKED_US-1 µs (100 ms); beyond is an
/// overflow, counted at the max.
pub const MAX_TRACKED_US: usize = 100_000;

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoopParams {
    pub period_ns: u64,
    pub cycles: u64,
    /// SCHED_FIFO priority (None = SCHED_OTHER).
    pub priority: Option<u8>,
    pub cpu: Option<usize>,
    /// Hold `/dev/cpu_dma_latency` at 0 like cyclictest.
    pub pm_qos: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopOutcome {
    pub rt: RtGrant,
    /// Lateness, ns HDR buckets.
    pub lateness: Buckets,
    /// Lateness, whole-µs buckets (cyclictest's counting).
    pub lateness_us: SparseUs,
    pub cycles: u64,
    pub skipped_periods: u64,
    pub pm_qos_held: bool,
    pub notes: Vec<String>,
}

/// Holds a PM QoS CPU latency request while alive (the kernel drops it on close).
pub struct PmQos(#[allow(dead_code)] std::fs::File);

impl PmQos {
    /// Requests 0 µs wake-up latency from idle states; `Err` says why not (no root, no file).
    pub fn hold_zero() -> Result<Self, String> {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
        f.write_all(&0i32.to_ne_bytes())
            .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
        Ok(Self(f))
    }
}

/// Runs the loop in the calling thread (the child's main thread). Never busy-waits: every
/// cycle sleeps to an absolute boundary.
pub fn run_loop(p: &LoopParams) -> Result<LoopOutcome, RtError> {
    let mut notes = Vec::new();
    let pm = if p.pm_qos {
        match PmQos::hold_zero() {
            Ok(h) => Some(h),
            Err(e) => {
                notes.push(format!("PM QoS not held: {e}"));
                None
            }
        }
    } else {
        None
    };
    let cfg = match p.priority {
        Some(prio) => RtConfig::realtime(prio, p.cpu),
        None => RtConfig {
            cpu: p.cpu,
            ..RtConfig::default()
        },
    };
    let status = rt_runtime::apply(&cfg)?;
    let mut us = UsBuckets::new(MAX_TRACKED_US);
    let mut lp = RtLoop::new(
        PeriodicTimer::new(p.period_ns)?,
        MonitorConfig {
            escalation: rt_runtime::EscalationAction::Warn,
            ..MonitorConfig::new(p.period_ns)
        },
        OverrunInjector::disabled(),
    )?;
    for _ in 0..p.cycles {
        lp.run_cycle(|w| {
            us.record_ns(w.lateness_ns);
            None
        });
    }
    let counters = lp.monitor.counters();
    let outcome = LoopOutcome {
        rt: RtGrant::from(&status),
        lateness: Buckets::of(lp.monitor.lateness_histogram()),
        lateness_us: us.sparse(),
        cycles: counters.cycles,
        skipped_periods: counters.skipped_periods,
        pm_qos_held: pm.is_some(),
        notes,
    };
    drop(pm);
    Ok(outcome)
}

/// cyclictest's arguments for the same measurement; `json` is the `--json` file, if the
/// installed version has the option.
pub fn cyclictest_args(p: &LoopParams, json: Option<&str>) -> Vec<String> {
    let mut a = vec![
        "-m".to_string(),
        "-q".to_string(),
        "-t".to_string(),
        "1".to_string(),
        format!("-i{}", (p.period_ns / 1000).max(1)),
        format!("-l{}", p.cycles),
        format!("-h{MAX_TRACKED_US}"),
    ];
    match p.priority {
        Some(prio) => a.push(format!("-p{prio}")),
        None => a.push("--policy=other".to_string()),
    }
    if let Some(c) = p.cpu {
        a.push(format!("-a{c}"));
    }
    if let Some(j) = json {
        // The histogram goes to the JSON file; keep its 100 000 stdout lines out of the pipe.
        a.push("--histfile=/dev/null".to_string());
        a.push(format!("--json={j}"));
    }
    a
}

/// What cyclictest measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CyclictestRun {
    pub lateness_us: SparseUs,
    pub cycles: u64,
    pub min_us: u64,
    pub avg_us: f64,
    pub max_us: u64,
}

/// Parses the `--json` file (rt-tests ≥ 2.0): thread 0's histogram (non-empty buckets only),
/// cycles, min, avg and max. Samples beyond the tracked range are `cycles − Σ buckets`.
pub fn parse_cyclictest_json(text: &str) -> Result<CyclictestRun, String> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("cyclictest JSON: {e}"))?;
    let t = v
        .get("thread")
        .and_then(|t| t.get("0"))
        .ok_or("cyclictest JSON has no thread 0")?;
    let hist = t
        .get("histogram")
        .and_then(|h| h.as_object())
        .ok_or("cyclictest JSON thread 0 has no histogram")?;
    let mut buckets = Vec::with_capacity(hist.len());
    for (k, c) in hist {
        let us: u64 = k
            .parse()
            .map_err(|_| format!("cyclictest JSON histogram key {k:?}"))?;
        let n = c
            .as_u64()
            .ok_or_else(|| format!("cyclictest JSON histogram count at {k}"))?;
        buckets.push((us, n));
    }
    buckets.sort_unstable();
    let num = |key: &str| t.get(key).and_then(|x| x.as_f64());
    let cycles = num("cycles").ok_or("cyclictest JSON has no cycles")? as u64;
    let max_us = num("max").ok_or("cyclictest JSON has no max")? as u64;
    let in_range: u64 = buckets.iter().map(|b| b.1).sum();
    Ok(CyclictestRun {
        lateness_us: SparseUs {
            buckets,
            tracked_us: MAX_TRACKED_US as u64,
            overflows: cycles.saturating_sub(in_range),
            max_us,
        },
        cycles,
        min_us: num("min").unwrap_or(0.0) as u64,
        avg_us: num("avg").unwrap_or(0.0),
        max_us,
    })
}

/// Parses the stdout of `cyclictest -q -h N` (older rt-tests without `--json`): bucket lines
/// `NNNNNN CCCCCC`, and the `# Total`, `# Min/Avg/Max Latencies`, `# Histogram Overflows`
/// summary lines.
pub fn parse_cyclictest_histogram(stdout: &str) -> Result<CyclictestRun, String> {
    let mut buckets = Vec::new();
    let (mut min, mut avg, mut max, mut overflows) = (None, None, None, 0u64);
    let tail = |l: &str| -> Option<String> {
        l.split_once(':')
            .map(|(_, v)| v.split_whitespace().next().unwrap_or("").to_string())
    };
    for l in stdout.lines() {
        let l = l.trim();
        if let Some(rest) = l.strip_prefix('#') {
            let rest = rest.trim();
            if rest.starts_with("Min Latencies") {
                min = tail(rest).and_then(|v| v.parse::<u64>().ok());
            } else if rest.starts_with("Avg Latencies") {
                avg = tail(rest).and_then(|v| v.parse::<f64>().ok());
            } else if rest.starts_with("Max Latencies") {
                max = tail(rest).and_then(|v| v.parse::<u64>().ok());
            } else if rest.starts_with("Histogram Overflows") {
                overflows = tail(rest).and_then(|v| v.parse().ok()).unwrap_or(0);
            }
            continue;
        }
        let mut it = l.split_whitespace();
        if let (Some(a), Some(b)) = (it.next(), it.next()) {
            if let (Ok(us), Ok(n)) = (a.parse::<u64>(), b.parse::<u64>()) {
                if n > 0 {
                    buckets.push((us, n));
                }
            }
        }
    }
    let max_us = max.ok_or("cyclictest output has no '# Max Latencies' line")?;
    let in_range: u64 = buckets.iter().map(|b| b.1).sum();
    Ok(CyclictestRun {
        lateness_us: SparseUs {
            buckets,
            tracked_us: MAX_TRACKED_US as u64,
            overflows,
            max_us,
        },
        cycles: in_range + overflows,
        min_us: min.unwrap_or(0),
        avg_us: avg.unwrap_or(0.0),
        max_us,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const JSON: &str = r#"{
      "file_version": 1, "rt_test_version:": "2.40",
      "thread": { "0": { "histogram": { "19": 1, "25": 3, "60": 5 },
                          "cycles": 10, "min": 19, "max": 2210, "avg": 69.12, "cpu": 1 } }
    }"#;

    const STDOUT: &str = "# /dev/cpu_dma_latency set to 0us\n# Histogram\n000000 000000\n\
        000019 000001\n000025 000003\n000060 000005\n# Total: 000000009\n\
        # Min Latencies: 00019\n# Avg Latencies: 00069\n# Max Latencies: 02210\n\
        # Histogram Overflows: 00001\n# Histogram Overflow at cycle number:\n# Thread 0: 00398\n";

    #[test]
    fn json_and_histogram_outputs_agree() {
        let a = parse_cyclictest_json(JSON).expect("json");
        let b = parse_cyclictest_histogram(STDOUT).expect("stdout");
        for r in [&a, &b] {
            assert_eq!(r.cycles, 10);
            assert_eq!(r.max_us, 2210);
            assert_eq!(r.min_us, 19);
            assert_eq!(r.lateness_us.overflows, 1);
            assert_eq!(r.lateness_us.buckets, vec![(19, 1), (25, 3), (60, 5)]);
            let s = r.lateness_us.summary();
            assert_eq!(s.count, 10);
            assert_eq!(s.p50_us, 60);
            assert_eq!(s.p999_us, 2210, "the overflow is counted at the max");
        }
        assert!(parse_cyclictest_json("{}").is_err());
        assert!(parse_cyclictest_histogram("garbage").is_err());
    }

    #[test]
    fn cyclictest_gets_the_same_parameters() {
        let p = LoopParams {
            period_ns: 1_000_000,
            cycles: 5000,
            priority: Some(80),
            cpu: Some(1),
            pm_qos: true,
        };
        let a = cyclictest_args(&p, Some("/tmp/x.json")).join(" ");
        assert_eq!(
            a,
            "-m -q -t 1 -i1000 -l5000 -h100000 -p80 -a1 --histfile=/dev/null --json=/tmp/x.json"
        );
        let p = LoopParams {
            priority: None,
            cpu: None,
            ..p
        };
        assert!(cyclictest_args(&p, None)
            .join(" ")
            .ends_with("--policy=other"));
    }

    #[test]
    fn an_unprivileged_loop_runs_and_counts_every_cycle() {
        let p = LoopParams {
            period_ns: 1_000_000,
            cycles: 20,
            priority: None,
            cpu: None,
            pm_qos: false,
        };
        let o = run_loop(&p).expect("loop");
        assert_eq!(o.cycles, 20);
        assert_eq!(o.lateness_us.total(), 20);
        assert_eq!(o.lateness.to_hist().len(), 20);
    }
}
