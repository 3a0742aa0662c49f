//! The bench's results (`bench.json`), their Markdown tables (`bench.md`, also printed) and
//! the files written to the output directory.

use crate::jitter::LoopParams;
use crate::machine::{MachineInfo, Steal};
use crate::proto::RtGrant;
use crate::sensor_actuator::SensorToActuator;
use crate::stats::{percentile_text, Hist, Ratios, Summary, UsSummary};
use crate::step_cost::StepCostResult;
use crate::throughput::ControllerThroughput;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

pub const SCHEMA_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    pub schema_version: u32,
    pub command: String,
    pub quick: bool,
    pub load: bool,
    pub started_unix_s: u64,
    pub duration_s: f64,
    pub machine: MachineInfo,
    /// Everything a reader must know to trust (or not) the numbers: degraded modes, missing
    /// tools, debug builds.
    pub notes: Vec<String>,
    pub controller_step: ControllerStepSection,
    pub lockstep: LockstepSection,
    pub loop_jitter: Conditions<JitterSection>,
    pub ipc: Conditions<IpcSection>,
    /// Measurement 5, data-triggered (the default of `quadctl run`).
    pub sensor_to_actuator: SensorToActuator,
    /// Measurement 5 again, time-triggered, right after it in the same bench run.
    pub sensor_to_actuator_time: SensorToActuator,
    pub targets: Vec<TargetCheck>,
    /// Percentile files written beside bench.json.
    pub files: Vec<String>,
}

/// A measurement without load, and (with `--load`) again under load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Conditions<T> {
    pub idle: T,
    pub load: Option<LoadRun<T>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoadRun<T> {
    /// e.g. `stress-ng --cpu 1 --vm 1 …` or `built-in (quad-bench load)`.
    pub generator: String,
    /// CPUs the load was pinned to (empty: unpinned, shares the measurement CPU).
    pub load_cpus: Vec<usize>,
    pub result: T,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerStepSection {
    pub result: StepCostResult,
    /// Scheduling of the measuring thread.
    pub thread: String,
    pub steal: Steal,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LockstepSection {
    pub scenario: String,
    pub sensors_profile: String,
    pub controllers: Vec<ControllerThroughput>,
    pub thread: String,
    pub steal: Steal,
    /// Monte Carlo campaign throughput (`quadctl campaign`, every core), if measured.
    #[serde(default)]
    pub campaign: Option<crate::throughput::CampaignThroughput>,
    #[serde(default)]
    pub campaign_steal: Option<Steal>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CyclictestInfo {
    pub available: bool,
    pub path: Option<String>,
    pub version: Option<String>,
    /// `json` (`--json`) or `histogram` (stdout of `-h`).
    pub output: Option<String>,
    pub note: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JitterSection {
    pub cyclictest: CyclictestInfo,
    pub rates: Vec<JitterRate>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JitterRate {
    pub rate_hz: f64,
    pub params: LoopParams,
    pub rounds: Vec<JitterRound>,
    /// All rounds merged.
    pub ours: Summary,
    pub ours_us: UsSummary,
    pub cyclictest_us: Option<UsSummary>,
    /// Ours / cyclictest on the merged rounds.
    pub ratios: Option<Ratios>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JitterRound {
    pub round: usize,
    pub ours: Option<OurRound>,
    pub cyclictest: Option<CyclictestRound>,
    /// Ours / cyclictest of this pair.
    pub ratios: Option<Ratios>,
    pub errors: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OurRound {
    pub summary: Summary,
    pub us: UsSummary,
    pub rt: RtGrant,
    pub skipped_periods: u64,
    pub pm_qos_held: bool,
    pub steal: Steal,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CyclictestRound {
    pub us: UsSummary,
    pub avg_us: f64,
    pub command: String,
    pub steal: Steal,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IpcSection {
    pub rate_hz: f64,
    pub rounds: usize,
    pub count_per_round: u64,
    pub warmup_per_round: u64,
    pub subscriber_cpu: Option<usize>,
    pub publisher_cpu: Option<usize>,
    pub subscriber_priority: u8,
    pub publisher_priority: u8,
    pub payloads: Vec<IpcPayloadResult>,
    pub notes: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IpcPayloadResult {
    pub payload: String,
    pub type_name: String,
    pub bytes: usize,
    pub variants: Vec<IpcVariantResult>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IpcVariantResult {
    pub variant: String,
    /// What `primary` measures.
    pub metric: String,
    /// Scheduling granted (subscriber / publisher), from the last round.
    pub scheduling: String,
    pub primary: Summary,
    /// Publish → payload in hand, next-cycle only.
    pub age: Option<Summary>,
    /// Publisher's stamp → send returned.
    pub send: Summary,
    pub expected: u64,
    pub received: u64,
    pub lost: u64,
    pub out_of_order: u64,
    pub rounds: Vec<IpcRound>,
    pub errors: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IpcRound {
    pub round: usize,
    pub primary: Summary,
    pub lost: u64,
    /// The subscriber gave up before the last message (the missing ones are in `lost`).
    pub timed_out: bool,
    pub empty_cycles: u64,
    pub multi_cycles: u64,
    pub steal: Steal,
}

/// One target of the issue, as measured (never asserted).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetCheck {
    pub name: String,
    pub target: String,
    pub measured: Option<f64>,
    pub unit: String,
    pub met: Option<bool>,
    pub note: String,
}

fn us(ns: u64) -> String {
    let v = ns as f64 / 1000.0;
    if v >= 1000.0 {
        format!("{v:.0}")
    } else if v >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn row_ns(s: &Summary) -> String {
    format!(
        "{} | {} | {} | {} | {} | {}",
        s.count,
        us(s.p50_ns),
        us(s.p90_ns),
        us(s.p99_ns),
        p999_cell(s.count, &us(s.p999_ns)),
        us(s.max_ns)
    )
}

fn row_us(s: &UsSummary) -> String {
    format!(
        "{} | {} | {} | {} | {} | {}",
        s.count,
        s.p50_us,
        s.p90_us,
        s.p99_us,
        p999_cell(s.count, &s.p999_us.to_string()),
        s.max_us
    )
}

/// p99.9 of fewer than 1000 samples is just one of the largest: marked.
fn p999_cell(count: u64, v: &str) -> String {
    if count < 1000 {
        format!("{v}†")
    } else {
        v.to_string()
    }
}

fn ratio_row(r: &Ratios) -> String {
    format!(
        "{:.2} | {:.2} | {:.2} | {:.2} | {:.2}",
        r.p50, r.p90, r.p99, r.p999, r.max
    )
}

fn steal_cell(s: &Steal) -> String {
    if s.available {
        format!("{:.2} % ({:.0} ms)", s.steal_pct, s.steal_ms)
    } else {
        "n/a".into()
    }
}

const PCT_HEAD: &str = "n | p50 | p90 | p99 | p99.9 | max";
const PCT_SEP: &str = "---:|---:|---:|---:|---:|---:|";

impl BenchReport {
    /// The machine description as a table.
    pub fn machine_table(&self) -> String {
        let m = &self.machine;
        let mut s = String::new();
        let _ = writeln!(s, "| item | value |\n|---|---|");
        let rows: Vec<(&str, String)> = vec![
            (
                "CPU",
                if m.emulated.is_some() {
                    format!("{} (the host's, as the emulator shows it)", m.cpu_model)
                } else {
                    m.cpu_model.clone()
                },
            ),
            ("architecture", m.arch.clone()),
            (
                "emulation",
                m.emulated
                    .as_ref()
                    .map_or("none (native)".into(), |e| format!("**yes**: {e}")),
            ),
            (
                "CPUs",
                format!("{} online, allowed {:?}", m.cpus_online, m.cpus_allowed),
            ),
            (
                "kernel",
                format!("{} ({})", m.kernel_release, m.kernel_version),
            ),
            (
                "PREEMPT_RT",
                format!(
                    "{} — {}",
                    if m.preempt_rt { "yes" } else { "no" },
                    m.preempt_rt_evidence
                ),
            ),
            ("RT throttling", m.rt_throttling.clone()),
            ("CPU governor", m.cpu_governor.clone()),
            (
                "isolated CPUs",
                if m.isolated_cpus.is_empty() {
                    "none".into()
                } else {
                    m.isolated_cpus.clone()
                },
            ),
            (
                "nohz_full",
                if m.nohz_full.is_empty() || m.nohz_full == "(null)" {
                    "none".into()
                } else {
                    m.nohz_full.clone()
                },
            ),
            ("clocksource", m.clocksource.clone()),
            (
                "virtualized",
                match m.virtualized {
                    Some(true) => "yes (hypervisor flag)".into(),
                    Some(false) => "no".into(),
                    None => "unknown".into(),
                },
            ),
            (
                "memory",
                m.memory_total_mib
                    .map(|x| format!("{x} MiB"))
                    .unwrap_or_else(|| "unknown".into()),
            ),
            ("root", m.root.to_string()),
            ("build", m.build_profile.clone()),
            (
                "load average at start",
                m.loadavg_at_start
                    .map(|x| format!("{x:.2}"))
                    .unwrap_or_else(|| "unknown".into()),
            ),
        ];
        for (k, v) in rows {
            let _ = writeln!(s, "| {k} | {} |", v.replace('|', "/"));
        }
        s
    }

    fn jitter_tables(s: &mut String, j: &JitterSection) {
        if !j.cyclictest.available {
            let _ = writeln!(s, "**cyclictest not installed**: {}\n", j.cyclictest.note);
        } else {
            let _ = writeln!(
                s,
                "cyclictest {} at {} ({} output). {}\n",
                j.cyclictest.version.as_deref().unwrap_or("?"),
                j.cyclictest.path.as_deref().unwrap_or("?"),
                j.cyclictest.output.as_deref().unwrap_or("?"),
                j.cyclictest.note
            );
        }
        for r in &j.rates {
            let p = &r.params;
            let _ = writeln!(
                s,
                "#### {} Hz — {} cycles per round, priority {}, CPU {}\n",
                r.rate_hz,
                p.cycles,
                p.priority.map_or("SCHED_OTHER".into(), |x| x.to_string()),
                p.cpu.map_or("unpinned".into(), |c| c.to_string())
            );
            let _ = writeln!(s, "| round | loop | {PCT_HEAD} | steal | scheduling |");
            let _ = writeln!(s, "|---|---|{PCT_SEP}---|---|");
            for rd in &r.rounds {
                if let Some(o) = &rd.ours {
                    let _ = writeln!(
                        s,
                        "| {} | ours | {} | {} | {}{} |",
                        rd.round,
                        row_ns(&o.summary),
                        steal_cell(&o.steal),
                        o.rt.describe(),
                        if o.pm_qos_held { ", PM QoS 0" } else { "" }
                    );
                }
                if let Some(c) = &rd.cyclictest {
                    let _ = writeln!(
                        s,
                        "| {} | cyclictest | {} | {} | `{}` |",
                        rd.round,
                        row_us(&c.us),
                        steal_cell(&c.steal),
                        c.command
                    );
                }
                for e in &rd.errors {
                    let _ = writeln!(
                        s,
                        "| {} | error | {} |||||||",
                        rd.round,
                        e.replace('|', "/")
                    );
                }
            }
            let _ = writeln!(s, "| all | ours | {} | | |", row_ns(&r.ours));
            if let Some(c) = &r.cyclictest_us {
                let _ = writeln!(s, "| all | cyclictest | {} | | |", row_us(c));
            }
            let pairs: Vec<&JitterRound> = r.rounds.iter().filter(|x| x.ratios.is_some()).collect();
            if !pairs.is_empty() {
                let _ = writeln!(
                    s,
                    "\nRatio ours / cyclictest (both in cyclictest's whole-µs buckets):\n"
                );
                let _ = writeln!(s, "| pair | p50 | p90 | p99 | p99.9 | max |");
                let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
                for rd in pairs {
                    if let Some(x) = &rd.ratios {
                        let _ = writeln!(s, "| {} | {} |", rd.round, ratio_row(x));
                    }
                }
                if let Some(x) = &r.ratios {
                    let _ = writeln!(s, "| all | {} |", ratio_row(x));
                }
            }
            let _ = writeln!(s);
        }
    }

    fn ipc_tables(s: &mut String, ipc: &IpcSection) {
        let _ = writeln!(
            s,
            "{} Hz publisher, {} rounds × {} messages (after {} warm-up) per variant and payload; \
             subscriber priority {} on CPU {}, publisher priority {} on CPU {}.\n",
            ipc.rate_hz,
            ipc.rounds,
            ipc.count_per_round,
            ipc.warmup_per_round,
            ipc.subscriber_priority,
            ipc.subscriber_cpu.map_or("any".into(), |c| c.to_string()),
            ipc.publisher_priority,
            ipc.publisher_cpu.map_or("any".into(), |c| c.to_string()),
        );
        let _ = writeln!(
            s,
            "| payload | variant | figure | {PCT_HEAD} | lost | send p50 | scheduling (sub / pub) |"
        );
        let _ = writeln!(s, "|---|---|---|{PCT_SEP}---:|---:|---|");
        for p in &ipc.payloads {
            for v in &p.variants {
                let _ = writeln!(
                    s,
                    "| {} ({} B) | {} | {} | {} | {} | {} | {} |",
                    p.payload,
                    p.bytes,
                    v.variant,
                    v.metric,
                    row_ns(&v.primary),
                    v.lost,
                    us(v.send.p50_ns),
                    v.scheduling
                );
                if let Some(a) = &v.age {
                    let _ = writeln!(
                        s,
                        "| {} ({} B) | {} | age (publish → payload) | {} | | | |",
                        p.payload,
                        p.bytes,
                        v.variant,
                        row_ns(a)
                    );
                }
                for e in &v.errors {
                    let _ = writeln!(
                        s,
                        "| {} | {} | error: {} ||||||||||",
                        p.payload,
                        v.variant,
                        e.replace('|', "/")
                    );
                }
            }
        }
        for n in &ipc.notes {
            let _ = writeln!(s, "\n- {n}");
        }
        let _ = writeln!(s);
    }

    /// The tables (printed, and the body of bench.md).
    pub fn tables(&self) -> String {
        let mut s = String::new();
        let step = &self.controller_step.result;
        let _ = writeln!(s, "### 1. Controller step cost (µs)\n");
        let _ = writeln!(
            s,
            "Sensors `{}` (estimator in the loop), {} passes × {} control steps per controller; \
             {}; steal {}.\n",
            step.sensors_profile,
            step.passes_per_controller,
            step.control_steps_per_pass,
            self.controller_step.thread,
            steal_cell(&self.controller_step.steal)
        );
        let _ = writeln!(s, "| step | {PCT_HEAD} |\n|---|{PCT_SEP}");
        for (name, x) in [
            (
                "ADRC (estimator + 4 ESOs + differentiators + FL solve + allocation)",
                &step.adrc,
            ),
            (
                "FL (estimator + differentiators + FL solve + allocation)",
                &step.fl,
            ),
            (
                "PX4-style cascade (estimator + shapers + 3 loops + desaturating mixer)",
                &step.cascade,
            ),
            (
                "INDI (estimator + shapers + filters + increments + desaturating mixer)",
                &step.indi,
            ),
            ("plant RK4 step", &step.plant_rk4),
            (
                "clock read (included once in each row above)",
                &step.clock_read,
            ),
        ] {
            let _ = writeln!(s, "| {name} | {} |", row_ns(x));
        }
        let _ = writeln!(
            s,
            "\n### 2. Lockstep throughput ({} s `{}` scenario, sensors `{}`)\n",
            self.lockstep
                .controllers
                .first()
                .and_then(|c| c.runs.first())
                .map_or(0.0, |r| r.sim_s),
            self.lockstep.scenario,
            self.lockstep.sensors_profile
        );
        let _ = writeln!(
            s,
            "| controller | runs | wall median (s) | wall min–max (s) | × real time (median) | plant steps/s (median) |"
        );
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
        for c in &self.lockstep.controllers {
            let _ = writeln!(
                s,
                "| {} | {} | {:.4} | {:.4}–{:.4} | {:.0} | {:.0} |",
                c.controller,
                c.runs.len(),
                c.median_wall_s,
                c.min_wall_s,
                c.max_wall_s,
                c.median_real_time_factor,
                c.median_plant_steps_per_s
            );
        }
        if let Some(c) = &self.lockstep.campaign {
            let _ = writeln!(
                s,
                "\nCampaign throughput (`quadctl campaign`, the paper mission with truth sensors, {} controllers, {} threads): {} runs in {:.2} s = **{:.1} runs/s**, 1000 runs in {:.1} s at that rate.",
                c.controllers, c.threads, c.runs, c.wall_s, c.runs_per_s, c.projected_1000_runs_s
            );
        }
        let _ = writeln!(
            s,
            "\n{}; steal {}.\n",
            self.lockstep.thread,
            steal_cell(&self.lockstep.steal)
        );

        let _ = writeln!(
            s,
            "### 3. RT loop wake-up lateness against cyclictest (µs)\n"
        );
        Self::jitter_tables(&mut s, &self.loop_jitter.idle);
        let _ = writeln!(s, "### 4. IPC one-way latency across processes (µs)\n");
        Self::ipc_tables(&mut s, &self.ipc.idle);

        let _ = writeln!(s, "### 5. Sensor-to-actuator latency in `quadctl run`\n");
        let runs = [&self.sensor_to_actuator, &self.sensor_to_actuator_time];
        let measured = runs
            .iter()
            .all(|sa| sa.imu_to_command.is_some() && sa.imu_to_plant.is_some());
        if measured {
            let _ = writeln!(s, "| trigger | path | {PCT_HEAD} |\n|---|---|{PCT_SEP}");
            for sa in runs {
                let t = &sa.trigger;
                if let Some(a) = &sa.imu_to_command {
                    let _ = writeln!(s, "| {t} | IMU stamp → command sent | {} |", row_ns(a));
                }
                for (part, h) in [
                    (
                        "of it: boundary → true state published (plant wake-up, step)",
                        &sa.boundary_to_truth,
                    ),
                    (
                        "of it: true state → IMU published (sensors wake-up, stage)",
                        &sa.truth_to_sample,
                    ),
                    (
                        "of it: IMU published → command sent (controller wake-up, cycle)",
                        &sa.publish_to_command,
                    ),
                ] {
                    if let Some(a) = h {
                        let _ = writeln!(s, "| {t} | {part} | {} |", row_ns(a));
                    }
                }
                if let Some(b) = &sa.imu_to_plant {
                    let _ = writeln!(s, "| {t} | IMU stamp → command in plant | {} |", row_ns(b));
                }
            }
            let p50 = |sa: &SensorToActuator| sa.imu_to_command.as_ref().map(|x| x.p50_ns);
            if let (Some(d), Some(t)) = (p50(runs[0]), p50(runs[1])) {
                let _ = writeln!(
                    s,
                    "\nIMU stamp → command sent p50, time-triggered / data-triggered: {:.2}×\n",
                    t as f64 / d.max(1) as f64
                );
            }
        } else {
            for sa in runs {
                let _ = writeln!(s, "**{}** ({}): {}\n", sa.status, sa.trigger, sa.reason);
            }
        }
        for sa in runs {
            if let Some(c) = &sa.command {
                let _ = writeln!(s, "Run: `{c}`.\n");
            }
        }
        let sa = &self.sensor_to_actuator;
        if !sa.proxies.is_empty() {
            let _ = writeln!(
                s,
                "Related figures of the data-triggered run (proxies, **not** the sensor-to-actuator latency):\n"
            );
            let _ = writeln!(s, "| figure | {PCT_HEAD} |\n|---|{PCT_SEP}");
            for (label, x) in &sa.proxies {
                let _ = writeln!(s, "| {label} | {} |", row_ns(x));
            }
            let _ = writeln!(s);
        }

        let _ = writeln!(s, "### 6. Under load\n");
        match (&self.loop_jitter.load, &self.ipc.load) {
            (None, None) => {
                let _ = writeln!(s, "Not run (pass `--load`).\n");
            }
            (j, i) => {
                if let Some(j) = j {
                    let _ = writeln!(
                        s,
                        "Load: {} on CPUs {:?}.\n\n#### Loop lateness under load\n",
                        j.generator, j.load_cpus
                    );
                    Self::jitter_tables(&mut s, &j.result);
                }
                if let Some(i) = i {
                    let _ = writeln!(s, "#### IPC under load ({})\n", i.generator);
                    Self::ipc_tables(&mut s, &i.result);
                }
            }
        }

        let _ = writeln!(s, "### Targets (reported, never asserted)\n");
        let _ = writeln!(s, "| target | goal | measured | met |\n|---|---|---:|---|");
        for t in &self.targets {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} |",
                t.name,
                t.target,
                t.measured
                    .map_or("—".into(), |m| format!("{m:.2} {}", t.unit)),
                match t.met {
                    Some(true) => "yes".to_string(),
                    Some(false) => "**no**".to_string(),
                    None => format!("n/a ({})", t.note),
                }
            );
        }
        let _ = writeln!(
            s,
            "\n† p99.9 from fewer than 1000 samples: one of the few largest values, not a stable \
             percentile.\n"
        );
        s
    }

    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# quadctl bench{}\n",
            if self.quick { " (quick)" } else { "" }
        );
        let _ = writeln!(
            s,
            "Command: `{}` — {:.0} s. All values are distributions without outlier filtering; \
             latencies in µs.\n",
            self.command, self.duration_s
        );
        if self.machine.emulated.is_some() {
            let _ = writeln!(
                s,
                "**Emulated run: the timings below are not representative of {} hardware** \
                 (see Notes).\n",
                self.machine.arch
            );
        }
        let _ = writeln!(s, "## Machine\n\n{}", self.machine_table());
        if !self.notes.is_empty() {
            let _ = writeln!(s, "## Notes\n");
            for n in &self.notes {
                let _ = writeln!(s, "- {n}");
            }
            let _ = writeln!(s);
        }
        let _ = writeln!(s, "## Results\n\n{}", self.tables());
        let _ = writeln!(
            s,
            "HDR percentile files (`*.hgrm`, values in µs, {} files, listed in bench.json): \
             `controller_step_{{adrc,fl,cascade,indi}}`, `plant_rk4_step`, `clock_read`, \
             `jitter_<condition>_<rate>hz_{{ours,cyclictest}}`, \
             `ipc_<condition>_<payload>_<variant>[_age]`.",
            self.files.len()
        );
        s
    }
}

/// Writes bench.json, bench.md and one `.hgrm` per histogram into `out` (created if absent).
pub fn write_all(
    out: &Path,
    report: &BenchReport,
    hists: &[(String, Hist)],
) -> Result<(), std::io::Error> {
    std::fs::create_dir_all(out)?;
    // Percentile files of an earlier run in the same directory would mix with this one's.
    for e in std::fs::read_dir(out)?.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".hgrm") && !hists.iter().any(|(n, _)| *n == name) {
            let _ = std::fs::remove_file(e.path());
        }
    }
    for (name, h) in hists {
        std::fs::write(out.join(name), percentile_text(h))?;
    }
    let json = serde_json::to_string_pretty(report).map_err(std::io::Error::other)?;
    std::fs::write(out.join("bench.json"), json + "\n")?;
    std::fs::write(out.join("bench.md"), report.markdown())?;
    Ok(())
}
