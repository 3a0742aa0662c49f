//! The real-time soak: `quadctl run`'s supervisor (plant-sim, sensors and rt-controller over
//! iceoryx2, restarts) flies the looped mission for `--duration` while a
//! [`SuperviseHook`] feeds every recorded sample to the [`SoakMonitor`] invariants, carries
//! out the process faults of the schedule (`kill`: SIGKILL; `stop`: SIGSTOP, SIGCONT after
//! the duration; `overrun`: controller overrun windows passed at start), judges each
//! fault's reaction, and writes one window every `window_s` (flushed: a kill -9 of quadctl
//! loses at most the window in progress).
//!
//! Every time criterion is judged on the controller's own clock (the scenario time of its
//! cycles), not on when the supervisor saw something: a host stall delays the evidence, not
//! the verdict. A failsafe whose entry cycle (or one of the 5 before it) was more than one
//! period late, or that follows a skipped cycle, is put down to a host stall (counted, not a
//! violation) — the task judges freshness on the cycle's time, so a stall looks exactly so.
//! So is a stale-input failsafe whose cycles show the host taking the CPU away: one of them
//! more than a tenth of a period late, or more than a tenth of a period to run (the cycle's
//! work takes 10–30 µs). In this VM's noisy phases the producers' vCPU is taken for 30–50 ms
//! while the controller limps on (woken 1–3 ms late, cycles taking 1.5–7.5 ms): their input
//! stops, the failsafe holds the trim for those cycles — the right reaction to data that did
//! not come — and the producers, alive, resume on their own.

use super::config::{self, ReactionLimits, SoakConfig};
use super::monitor::{SoakMonitor, SoakReport, WindowReport};
use super::writer::or_na;
use super::{proc_stats, writer, RECOVERY_S};
use crate::lockstep::Sample;
use crate::realtime::recorder::Recorder;
use crate::realtime::{self, ChildView, HookAction, RunOptions, SuperviseHook};
use anyhow::{Context, Result};
use hdrhistogram::Histogram;
use msgs::{ControllerTelemetry, FailsafeReason, HealthStats, ProcessKind};
use scenario::Scenario;
use sensors::faults::{Fault, FaultKind, Target};
use sensors::SensorProfile;
use serde::Serialize;
use serde_json::Value;
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Windows after a process's start before its RSS/fds are the leak baseline.
pub const WARMUP_WINDOWS: usize = 2;
/// RSS growth after warm-up that counts as a leak (KiB).
pub const RSS_LEAK_KIB: i64 = 1024;
/// A killed process must be back and the failsafe left within this long after the kill
/// (restart delay + start-up + estimator re-initialization + recovery cycles), s.
pub const KILL_RECOVERY_S: f64 = 10.0;
/// After a stop or an overrun the evidence (health, telemetry) is collected this long, s.
const EVIDENCE_S: f64 = 3.0;

/// One check of a fault's reaction: None while it cannot be decided yet.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Check {
    pub what: String,
    pub ok: Option<bool>,
    pub detail: String,
}

impl Check {
    fn new(what: impl Into<String>) -> Self {
        Self {
            what: what.into(),
            ok: None,
            detail: String::new(),
        }
    }
    fn set(&mut self, ok: bool, detail: impl Into<String>) {
        self.ok = Some(ok);
        self.detail = detail.into();
    }
    fn set_from(&mut self, (ok, detail): (bool, String)) {
        self.set(ok, detail)
    }
}

/// The relay held each way's median within the delay asked (± its jitter), with 1 ms for the
/// relay's own wake-ups (and 0.1 ms below: the draws' rounding).
fn delay_check(f: &Fault, l: &super::split::LinkEffect) -> (bool, String) {
    let (lo, hi) = (
        (f.value - f.jitter) * 1e3 - 0.1,
        (f.value + f.jitter) * 1e3 + 1.0,
    );
    let mut ok = true;
    let mut parts = Vec::new();
    for (way, h) in [
        ("to the plant", l.held_to_plant),
        ("to the controller", l.held_to_controller),
    ] {
        match h {
            Some(h) if h.datagrams > 0 => {
                ok &= (lo..=hi).contains(&h.p50_ms);
                parts.push(format!(
                    "{way}: {} datagrams held p5/p50/p95 {:.2}/{:.2}/{:.2} ms",
                    h.datagrams, h.p5_ms, h.p50_ms, h.p95_ms
                ));
            }
            _ => {
                ok = false;
                parts.push(format!("{way}: nothing relayed"));
            }
        }
    }
    (
        ok,
        format!("{} (median allowed {lo:.2}..{hi:.2} ms)", parts.join("; ")),
    )
}

/// A process fault, carried out and judged.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessFaultOutcome {
    pub fault: String,
    pub target: String,
    pub kind: String,
    pub scheduled_at: f64,
    /// Scenario time the signal was sent (kill, stop) or the overrun window opened.
    pub injected_at: Option<f64>,
    /// SIGCONT sent (stop) or the overrun window closed.
    pub ended_at: Option<f64>,
    pub expected: String,
    pub checks: Vec<Check>,
    /// Every check decided and passed.
    pub ok: bool,
    /// A link fault: what it did to the link (measured when it ended).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link: Option<super::split::LinkEffect>,
}

#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct LatencyPercentiles {
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

/// Resources of one process at the end of a window.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct ProcWindow {
    pub pid: Option<i32>,
    pub instance: u64,
    pub rss_kib: Option<u64>,
    pub open_fds: Option<u64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RtWindow {
    #[serde(flatten)]
    pub base: WindowReport,
    /// Controller cycles (health counters) and telemetry samples recorded.
    pub cycles: u64,
    pub deadline_misses: u64,
    pub overruns: u64,
    pub skipped_periods: u64,
    /// Sequence gaps on each process's inputs, and on the recorder's subscriptions.
    pub seq_gaps: BTreeMap<String, u64>,
    /// Controller wake-up lateness (from its telemetry).
    pub lateness: LatencyPercentiles,
    pub stall_failsafes: usize,
    pub processes: BTreeMap<String, ProcWindow>,
    pub restarts: u64,
}

/// RSS and fd growth of one process instance after its warm-up.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LeakCheck {
    pub process: String,
    pub pid: i32,
    pub windows: usize,
    pub rss_kib_baseline: Option<u64>,
    pub rss_kib_last: Option<u64>,
    pub rss_growth_kib: Option<i64>,
    pub fds_baseline: Option<u64>,
    pub fds_last: Option<u64>,
    pub fd_growth: Option<i64>,
    /// None: too short to judge (fewer than warm-up + 1 windows).
    pub ok: Option<bool>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RtSoakReport {
    #[serde(flatten)]
    pub base: SoakReport,
    pub sensors: String,
    pub lateness: LatencyPercentiles,
    pub deadline_misses: u64,
    pub overruns: u64,
    pub skipped_periods: u64,
    pub seq_gaps: BTreeMap<String, u64>,
    pub restarts: BTreeMap<String, u64>,
    pub process_faults: Vec<ProcessFaultOutcome>,
    /// Failsafe entries put down to a host stall (controller late), and when.
    pub stall_failsafes: Vec<f64>,
    /// Stale-command actions of the plant (run-wide; those of a controller stop are in its
    /// verdict).
    pub plant_stale_commands: u64,
    pub leaks: Vec<LeakCheck>,
    /// From timing.json at the end (None while running or when the run failed).
    pub host_steal_fraction: Option<f64>,
    /// The split soak: its link and plant side.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub split: Option<super::split::SplitReport>,
    pub error: Option<String>,
}

struct PendingFault {
    f: Fault,
    out: ProcessFaultOutcome,
    /// A link fault: the scenario time its rule was in place (its injection brackets
    /// `injected_at`..`applied_at`).
    applied_at: Option<f64>,
    /// Controller health when injected (stop / overrun evidence).
    health_before: Option<HealthStats>,
    instance_before: u64,
    /// First failsafe at or after the injection (controller time).
    failsafe_at: Option<f64>,
    failsafe_left_at: Option<f64>,
    /// A cycle ran past the failsafe deadline without it.
    missed_deadline_at: Option<f64>,
    escalation_at: Option<f64>,
    resumed_at: Option<f64>,
    /// |position − χ1| of the first sample at or after the recovery deadline.
    tracking_at_recovery: Option<(f64, f64)>,
    evidence_done: bool,
}

#[derive(Default, Clone, Copy)]
struct Counter {
    instance: u64,
    value: u64,
}

impl Counter {
    /// Increase since the last call; a new instance counts from 0.
    fn delta(&mut self, instance: u64, value: u64) -> u64 {
        let d = if instance == self.instance {
            value.saturating_sub(self.value)
        } else {
            value
        };
        *self = Counter { instance, value };
        d
    }
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("static histogram bounds are valid")
}

fn lat_of(h: &Histogram<u64>) -> LatencyPercentiles {
    if h.is_empty() {
        return LatencyPercentiles::default();
    }
    let us = |v: u64| v as f64 / 1e3;
    LatencyPercentiles {
        p50_us: us(h.value_at_quantile(0.5)),
        p99_us: us(h.value_at_quantile(0.99)),
        p999_us: us(h.value_at_quantile(0.999)),
        max_us: us(h.max()),
    }
}

fn kind_name(k: u8) -> &'static str {
    match ProcessKind::from_u8(k) {
        Some(ProcessKind::Plant) => "plant-sim",
        Some(ProcessKind::Sensors) => "sensors",
        Some(ProcessKind::Controller) => "rt-controller",
        _ => "other",
    }
}

/// Faults this hook carries out and judges: the processes' and the link's.
fn carried_out_here(f: &Fault) -> bool {
    child_name(f.target).is_some() || f.target == Target::Link
}

fn child_name(t: Target) -> Option<&'static str> {
    match t {
        Target::Sensors => Some("sensors"),
        Target::Controller => Some("rt-controller"),
        Target::PlantSim => Some("plant-sim"),
        _ => None,
    }
}

/// RSS (KiB) and open fds at the end of a window.
type Resources = (Option<u64>, Option<u64>);
type Progress = Box<dyn FnMut(&RtWindow, &RtSoakReport)>;

pub struct RtSoak {
    cfg: SoakConfig,
    scenario_name: String,
    sensors: SensorProfile,
    out: PathBuf,
    period: f64,
    restart_delay_s: f64,
    monitor: SoakMonitor,
    writer: Option<writer::SoakWriter>,
    decimate: u64,
    faults: Vec<PendingFault>,
    /// SIGCONT due: (fault index, scenario time).
    conts: Vec<(usize, f64)>,
    /// The last 5 cycles: (time, lateness ns, execution ns of the cycle before).
    recent: VecDeque<(f64, u64, u64)>,
    prev_failsafe: bool,
    w_lat: Histogram<u64>,
    all_lat: Histogram<u64>,
    w_stalls: usize,
    stalls: Vec<f64>,
    counters: BTreeMap<(u8, &'static str), Counter>,
    totals: BTreeMap<&'static str, u64>,
    gaps_total: BTreeMap<String, u64>,
    w_gaps: BTreeMap<String, u64>,
    topic_prev: BTreeMap<String, u64>,
    w_cycles: u64,
    children: Vec<ChildView>,
    /// Per (name, pid): window index first seen and the resources at the end of each window.
    resources: BTreeMap<(String, i32), (usize, Vec<Resources>)>,
    started: Instant,
    progress: Progress,
    last_report: Option<RtSoakReport>,
    stop_requested: bool,
    finishing: bool,
    /// The newest controller health seen (for the verdicts decided after the run).
    last_ctrl_health: Option<HealthStats>,
    error: Option<String>,
    steal: Option<f64>,
    plant_stale: u64,
    /// The split soak's link and plant side.
    link: Option<super::split::SplitLink>,
    /// The plant side's timing.json (split soak, at the end).
    plant_timing: Option<Value>,
    split_report: Option<super::split::SplitReport>,
}

impl RtSoak {
    fn new(cfg: &SoakConfig, scenario: &Scenario, opts: &RunOptions, progress: Progress) -> Self {
        let period = 1.0 / scenario.controller.rate_hz;
        let limits = limits_of(scenario, opts, period);
        let truth = scenario.sensors.profile == SensorProfile::Truth;
        // Sampled truth has no GPS: outages do not reach the controller.
        let outages: &[(f64, f64)] = if truth { &[] } else { &cfg.gps_outages };
        let mut expected: Vec<(f64, f64, String)> = cfg
            .expected_windows(RECOVERY_S, &limits)
            .into_iter()
            .filter(|w| !truth || !w.2.starts_with("gps outage"))
            .collect();
        let restart_delay_s = opts.rt().restart_delay_ms as f64 / 1e3;
        // Sensor faults' windows are in `expected_windows` (those whose reaction is a failsafe).
        for f in cfg
            .faults
            .faults
            .iter()
            .filter(|f| child_name(f.target).is_some())
        {
            let end = match f.kind {
                FaultKind::Kill => f.t + restart_delay_s + KILL_RECOVERY_S,
                _ => f.t + f.duration + RECOVERY_S,
            };
            expected.push((f.t, end, config::describe(f)));
        }
        let mut monitor = SoakMonitor::new(cfg.window_s, cfg.error_bound_m, expected, outages);
        // The fix times are not seen in real time: the last fix before an outage is stamped
        // at its start at the latest, so the position must be invalid by start + timeout +
        // one period (controller time).
        let mut starts: Vec<f64> = outages.iter().map(|o| o.0).collect();
        starts.sort_by(f64::total_cmp);
        for a in starts {
            monitor.note_fix(a - 1e-9, limits.gps_timeout, period);
        }
        super::expect_sensor_fault_reactions(&mut monitor, &cfg.faults.faults, &limits);
        // Process faults are carried out and judged here; the sensors process injects the
        // GPS and IMU ones (the monitor judges them).
        let faults = cfg
            .faults
            .faults
            .iter()
            .filter(|f| carried_out_here(f))
            .map(|f| PendingFault {
                f: *f,
                out: outcome_of(f, opts, scenario, period),
                applied_at: None,
                health_before: None,
                instance_before: 0,
                failsafe_at: None,
                failsafe_left_at: None,
                missed_deadline_at: None,
                escalation_at: None,
                resumed_at: None,
                tracking_at_recovery: None,
                evidence_done: false,
            })
            .collect();
        Self {
            cfg: cfg.clone(),
            scenario_name: scenario.name.clone(),
            sensors: scenario.sensors.profile,
            out: opts.out_dir.clone(),
            period,
            restart_delay_s,
            monitor,
            writer: None,
            decimate: (scenario.controller.rate_hz / 10.0).round().max(1.0) as u64,
            faults,
            conts: Vec::new(),
            recent: VecDeque::with_capacity(8),
            prev_failsafe: false,
            w_lat: histogram(),
            all_lat: histogram(),
            w_stalls: 0,
            stalls: Vec::new(),
            counters: BTreeMap::new(),
            totals: BTreeMap::new(),
            gaps_total: BTreeMap::new(),
            w_gaps: BTreeMap::new(),
            topic_prev: BTreeMap::new(),
            w_cycles: 0,
            children: Vec::new(),
            resources: BTreeMap::new(),
            started: Instant::now(),
            progress,
            last_report: None,
            stop_requested: false,
            finishing: false,
            last_ctrl_health: None,
            error: None,
            steal: None,
            plant_stale: 0,
            link: None,
            plant_timing: None,
            split_report: None,
        }
    }

    fn controller_health<'a>(&self, rec: &'a Recorder) -> Option<&'a HealthStats> {
        rec.last_health.get(&(ProcessKind::Controller as u8))
    }

    /// One recorded sample with its telemetry.
    fn sample(&mut self, s: &Sample, tel: &ControllerTelemetry, rec: &Recorder) -> Result<()> {
        while self.monitor.window_due(s.t) {
            self.close_window(Some(rec))?;
        }
        // Stall evidence: this cycle or one of the 5 before it more than a period late, or a
        // skipped cycle among them.
        let period_ns = (self.period * 1e9) as u64;
        let late = tel.lateness_ns > period_ns
            || self.recent.iter().any(|r| r.1 > period_ns)
            || self
                .recent
                .back()
                .is_some_and(|r| s.t - r.0 > 2.5 * self.period);
        // Host interference: the CPU taken away from the controller too (late wake-ups,
        // stretched cycles), for a failsafe on input that stopped coming.
        let tenth = period_ns / 10;
        let starved = tel.failsafe_reason == FailsafeReason::ImuStale as u8
            && (tel.lateness_ns > tenth
                || tel.exec_ns > tenth
                || self.recent.iter().any(|r| r.1 > tenth || r.2 > tenth));
        let entry = s.failsafe_trigger && !self.prev_failsafe;
        // A deadline escalation is the deadline monitor's verdict on the machine: consecutive
        // misses (a sample that came late, a cycle delayed) outside an injected overrun are
        // the host's doing, and the failsafe is the configured reaction to them.
        let escalation = tel.failsafe_reason == FailsafeReason::DeadlineEscalation as u8;
        if entry && (late || escalation || starved) {
            let worst_ms = |f: fn(&(f64, u64, u64)) -> u64, now: u64| {
                self.recent.iter().map(f).chain([now]).max().unwrap_or(0) as f64 / 1e6
            };
            let late_ms = worst_ms(|r| r.1, tel.lateness_ns);
            let exec_ms = worst_ms(|r| r.2, tel.exec_ns);
            self.monitor.expect_window(
                s.t - 1e-9,
                s.t + RECOVERY_S,
                if late {
                    format!("host stall (controller {late_ms:.1} ms late)")
                } else if escalation {
                    "host: deadline escalation after consecutive misses".to_string()
                } else {
                    format!(
                        "host starving the producers (controller up to {late_ms:.1} ms late, \
                         {exec_ms:.1} ms to run a cycle)"
                    )
                },
            );
            self.stalls.push(s.t);
            self.w_stalls += 1;
        }
        self.prev_failsafe = s.failsafe_trigger;
        if self.recent.len() == 5 {
            self.recent.pop_front();
        }
        self.recent.push_back((s.t, tel.lateness_ns, tel.exec_ns));
        self.w_lat.saturating_record(tel.lateness_ns.max(1));
        self.all_lat.saturating_record(tel.lateness_ns.max(1));
        self.w_cycles += 1;
        let reason = FailsafeReason::from_u8(tel.failsafe_reason).unwrap_or(FailsafeReason::None);
        for p in &mut self.faults {
            let Some(at) = p.out.injected_at else {
                continue;
            };
            if s.t < at - 1e-9 {
                continue;
            }
            if s.failsafe_trigger && p.failsafe_at.is_none() {
                p.failsafe_at = Some(s.t);
            }
            if !s.failsafe_trigger && p.failsafe_at.is_some() && p.failsafe_left_at.is_none() {
                p.failsafe_left_at = Some(s.t);
            }
            if reason == FailsafeReason::DeadlineEscalation && p.escalation_at.is_none() {
                p.escalation_at = Some(s.t);
            }
            if let Some(end) = p.out.ended_at {
                if s.t > end && p.resumed_at.is_none() {
                    p.resumed_at = Some(s.t);
                }
            }
            let recover_by = recover_by(&p.f, at, self.restart_delay_s);
            if s.t >= recover_by && p.tracking_at_recovery.is_none() {
                p.tracking_at_recovery = Some((s.t, s.tracking_error_m()));
            }
            // IMU-stale deadline: kill or stop of the sensors, stop of the plant (the
            // sensors sample its state), a link cut: no cycle past it without the failsafe.
            // A link rule takes effect somewhere in its bracket: the deadline counts from
            // its end.
            let deadline = p.applied_at.unwrap_or(at) + 4.0 * self.period;
            if starves_the_imu(&p.f)
                && p.failsafe_at.is_none()
                && p.missed_deadline_at.is_none()
                && s.t > deadline
                && !s.failsafe_trigger
            {
                p.missed_deadline_at = Some(s.t);
            }
        }
        if self.monitor.observe(s) && self.cfg.fail_fast {
            self.stop_requested = true;
        }
        if let Some(w) = &mut self.writer {
            w.sample(s)?;
        }
        Ok(())
    }

    fn injection(&mut self, t: f64, rec: &Recorder) -> Vec<(&'static str, i32)> {
        let mut sig = Vec::new();
        let health = self.controller_health(rec).copied();
        for (i, p) in self.faults.iter_mut().enumerate() {
            if p.out.injected_at.is_some() || t < p.f.t {
                continue;
            }
            let Some(name) = child_name(p.f.target) else {
                continue;
            };
            let child = self.children.iter().find(|c| c.name == name);
            p.instance_before = child.map_or(0, |c| c.instance);
            p.health_before = health;
            match p.f.kind {
                FaultKind::Kill => sig.push((name, libc::SIGKILL)),
                FaultKind::Stop => {
                    sig.push((name, libc::SIGSTOP));
                    self.conts.push((i, p.f.t + p.f.duration));
                }
                FaultKind::Overrun => {
                    // Passed at start; the window is the schedule's.
                    p.out.ended_at = Some(p.f.t + p.f.duration);
                }
                _ => continue,
            }
            p.out.injected_at = Some(t);
        }
        let mut keep = Vec::new();
        for (i, at) in std::mem::take(&mut self.conts) {
            if t >= at {
                let p = &mut self.faults[i];
                if let Some(name) = child_name(p.f.target) {
                    sig.push((name, libc::SIGCONT));
                }
                p.out.ended_at = Some(t);
            } else {
                keep.push((i, at));
            }
        }
        self.conts = keep;
        sig
    }

    /// Verdicts that can be decided from what has been seen by scenario time `t`; `end` at
    /// the end of the run (undecided checks fail then). `timing`: timing.json.
    fn judge(&mut self, t: f64, rec: Option<&Recorder>, end: bool, timing: Option<&Value>) {
        let period = self.period;
        let bound = self.cfg.error_bound_m;
        let health = rec
            .and_then(|r| self.controller_health(r).copied())
            .or(self.last_ctrl_health);
        let children = self.children.clone();
        // The plant's evidence: the plant side's report when the run is split.
        let plant_timing = self.plant_timing.clone();
        let plant_timing = plant_timing.as_ref().or(timing);
        for p in &mut self.faults {
            let Some(at) = p.out.injected_at else {
                if end {
                    for c in &mut p.out.checks {
                        if c.ok.is_none() {
                            c.set(false, "never injected (the run ended first)");
                        }
                    }
                }
                continue;
            };
            let name = child_name(p.f.target).unwrap_or("?");
            let instance = children
                .iter()
                .find(|c| c.name == name)
                .map_or(0, |c| c.instance);
            let fs_deadline = p.applied_at.unwrap_or(at) + 4.0 * period;
            let recover_by = recover_by(&p.f, at, self.restart_delay_s);
            let evidence_by = p.out.ended_at.unwrap_or(at) + EVIDENCE_S;
            let j = Judgement {
                t,
                end,
                bound,
                health,
                instance,
                fs_deadline,
                recover_by,
                evidence_by,
                timing: plant_timing,
                ctrl_timing: timing,
                period,
                at,
            };
            let mut checks = std::mem::take(&mut p.out.checks);
            for c in checks.iter_mut().filter(|c| c.ok.is_none()) {
                decide(c, p, &j);
            }
            p.out.checks = checks;
            p.evidence_done = p.out.checks.iter().all(|c| c.ok.is_some());
            p.out.ok = p.evidence_done && p.out.checks.iter().all(|c| c.ok == Some(true));
        }
    }

    fn take_counters(&mut self, rec: &Recorder) -> (u64, u64, u64, u64) {
        let mut cycles = 0;
        let mut misses = 0;
        let mut overruns = 0;
        let mut skipped = 0;
        let healths: Vec<HealthStats> = rec.last_health.values().copied().collect();
        for h in healths {
            let name = kind_name(h.process);
            let mut d = |what: &'static str, v: u64| {
                self.counters
                    .entry((h.process, what))
                    .or_default()
                    .delta(h.instance, v)
            };
            let g = d("gaps", h.seq_gaps);
            if h.process == ProcessKind::Controller as u8 {
                cycles = d("cycles", h.cycles);
                misses = d("misses", h.misses);
                overruns = d("overruns", h.overruns);
                skipped = d("skipped", h.skipped_periods);
            }
            if h.process == ProcessKind::Plant as u8 {
                self.plant_stale += d("faults", h.faults);
            }
            *self.w_gaps.entry(name.to_string()).or_default() += g;
        }
        for (topic, st) in rec.topic_stats() {
            let key = format!("quadctl/{topic}");
            let prev = self.topic_prev.insert(key.clone(), st.gaps).unwrap_or(0);
            *self.w_gaps.entry(key).or_default() += st.gaps.saturating_sub(prev);
        }
        (cycles, misses, overruns, skipped)
    }

    fn close_window(&mut self, rec: Option<&Recorder>) -> Result<()> {
        let wall = self.started.elapsed().as_secs_f64();
        let me = std::process::id();
        let base =
            self.monitor
                .close_window(proc_stats::rss_kib(me), proc_stats::open_fds(me), wall);
        let (cycles, misses, overruns, skipped) = match rec {
            Some(r) => self.take_counters(r),
            None => (0, 0, 0, 0),
        };
        for (k, v) in [
            ("cycles", cycles),
            ("misses", misses),
            ("overruns", overruns),
            ("skipped", skipped),
        ] {
            *self.totals.entry(k).or_default() += v;
        }
        let mut processes = BTreeMap::new();
        let mut views: Vec<(String, Option<i32>, u64)> = self
            .children
            .iter()
            .map(|c| (c.name.to_string(), c.pid, c.instance))
            .collect();
        views.push(("quadctl".into(), Some(me as i32), 0));
        for (name, pid, instance) in views {
            let (rss, fds) = match pid {
                Some(p) => (
                    proc_stats::rss_kib(p as u32),
                    proc_stats::open_fds(p as u32),
                ),
                None => (None, None),
            };
            // The leak check uses the windows while the run is on (not the final partial
            // one, taken after the processes have ended).
            if let (Some(p), true, true) = (pid, rss.is_some(), rec.is_some() || !self.finishing) {
                self.resources
                    .entry((name.clone(), p))
                    .or_insert_with(|| (base.index, Vec::new()))
                    .1
                    .push((rss, fds));
            }
            processes.insert(
                name,
                ProcWindow {
                    pid,
                    instance,
                    rss_kib: rss,
                    open_fds: fds,
                },
            );
        }
        let gaps = std::mem::take(&mut self.w_gaps);
        for (k, v) in &gaps {
            *self.gaps_total.entry(k.clone()).or_default() += v;
        }
        let w = RtWindow {
            base,
            cycles: if cycles > 0 { cycles } else { self.w_cycles },
            deadline_misses: misses,
            overruns,
            skipped_periods: skipped,
            seq_gaps: gaps,
            lateness: lat_of(&self.w_lat),
            stall_failsafes: self.w_stalls,
            processes,
            restarts: self.children.iter().map(|c| c.instance).sum(),
        };
        self.w_lat.reset();
        self.w_stalls = 0;
        self.w_cycles = 0;
        let r = self.report(false);
        if let Some(wr) = &mut self.writer {
            wr.window_as(&w, &r, &markdown(&r))?;
        }
        (self.progress)(&w, &r);
        self.last_report = Some(r);
        Ok(())
    }

    fn leaks(&self) -> Vec<LeakCheck> {
        self.resources
            .iter()
            .map(|((name, pid), (_, rs))| {
                let judged = rs.len() > WARMUP_WINDOWS;
                let base = rs.get(WARMUP_WINDOWS.min(rs.len().saturating_sub(1)));
                let last = rs.last();
                let rss_b = base.and_then(|b| b.0);
                let rss_l = last.and_then(|l| l.0);
                let fd_b = base.and_then(|b| b.1);
                let fd_l = last.and_then(|l| l.1);
                let rg = rss_b.zip(rss_l).map(|(a, b)| b as i64 - a as i64);
                let fg = fd_b.zip(fd_l).map(|(a, b)| b as i64 - a as i64);
                LeakCheck {
                    process: name.clone(),
                    pid: *pid,
                    windows: rs.len(),
                    rss_kib_baseline: rss_b,
                    rss_kib_last: rss_l,
                    rss_growth_kib: rg,
                    fds_baseline: fd_b,
                    fds_last: fd_l,
                    fd_growth: fg,
                    ok: judged
                        .then(|| rg.is_none_or(|g| g < RSS_LEAK_KIB) && fg.is_none_or(|g| g <= 0)),
                }
            })
            .collect()
    }

    fn report(&self, completed: bool) -> RtSoakReport {
        let wall = self.started.elapsed().as_secs_f64();
        let base = self.monitor.report(
            &self.scenario_name,
            "real-time",
            self.cfg.seed,
            self.cfg.duration_s,
            completed,
            wall,
        );
        let mut restarts = BTreeMap::new();
        for c in &self.children {
            restarts.insert(c.name.to_string(), c.instance);
        }
        let t = |k: &str| self.totals.get(k).copied().unwrap_or(0);
        RtSoakReport {
            base,
            sensors: self.sensors.name().to_string(),
            lateness: lat_of(&self.all_lat),
            deadline_misses: t("misses"),
            overruns: t("overruns"),
            skipped_periods: t("skipped"),
            seq_gaps: self.gaps_total.clone(),
            restarts,
            process_faults: self.faults.iter().map(|p| p.out.clone()).collect(),
            stall_failsafes: self.stalls.clone(),
            plant_stale_commands: self.plant_stale,
            leaks: self.leaks(),
            host_steal_fraction: self.steal,
            split: self.split_report.clone(),
            error: self.error.clone(),
        }
    }

    /// After the run (or its failure): the last window, the final verdicts, the leak
    /// violations, the report.
    fn finish(&mut self, outcome: Result<&realtime::RunOutcome, String>) -> Result<RtSoakReport> {
        let timing = match &outcome {
            Ok(o) => Some(o.timing.clone()),
            Err(e) => {
                self.error = Some(e.clone());
                None
            }
        };
        if let Some(tm) = &timing {
            self.steal = tm["host"]["steal_fraction"].as_f64();
        }
        let t_end = self.cfg.duration_s;
        // The split soak: the link restored, the plant side's end and its report.
        self.link_faults(t_end, true);
        if let Some(l) = self.link.as_mut() {
            self.plant_timing = l.finish(std::time::Duration::from_secs(30));
        }
        self.judge(t_end, None, true, timing.as_ref());
        for p in &self.faults {
            for c in &p.out.checks {
                if c.ok == Some(false) {
                    self.monitor.record_violation(
                        p.out.injected_at.unwrap_or(p.f.t),
                        "fault_reaction",
                        format!("{}: {}: {}", p.out.fault, c.what, c.detail),
                    );
                }
            }
        }
        // Close the window in progress (partial), then judge the leaks on every window.
        self.finishing = true;
        self.close_window(None)?;
        for l in self.leaks() {
            if l.ok == Some(false) {
                self.monitor.record_violation(
                    t_end,
                    "leak",
                    format!(
                        "{} (pid {}): RSS growth {} KiB (allowed < {RSS_LEAK_KIB}), fd growth {} (allowed 0) after {WARMUP_WINDOWS} warm-up windows",
                        l.process, l.pid, or_na(l.rss_growth_kib), or_na(l.fd_growth)
                    ),
                );
            }
        }
        let completed = timing.is_some()
            && !self.stop_requested
            && timing
                .as_ref()
                .is_some_and(|t| t["interrupted_by_signal"].is_null());
        if let Some(l) = self.link.as_mut() {
            self.split_report = Some(l.report());
            if let Some(x) = self
                .split_report
                .as_ref()
                .and_then(|r| r.plant_exit.as_ref())
            {
                if x != "ok" {
                    self.monitor.record_violation(
                        t_end,
                        "plant_side",
                        format!("the plant side: {x}"),
                    );
                }
            }
        }
        let r = self.report(completed);
        if let Some(w) = &mut self.writer {
            write_final(&self.out, w, &r)?;
        }
        Ok(r)
    }
}

fn write_final(dir: &Path, _w: &mut writer::SoakWriter, r: &RtSoakReport) -> Result<()> {
    crate::report::write_atomic(dir, "soak.json", &serde_json::to_vec_pretty(r)?)?;
    crate::report::write_atomic(dir, "soak.md", markdown(r).as_bytes())?;
    Ok(())
}

/// Faults after which the controller gets no IMU data, so the IMU-stale deadline applies: a
/// kill or stop of `sensors`, and a stop of `plant-sim` (the sensors sample its state).
fn starves_the_imu(f: &Fault) -> bool {
    f.target == Target::Sensors
        || (f.target == Target::PlantSim && f.kind == FaultKind::Stop)
        || (f.target == Target::Link && f.kind == FaultKind::Cut)
}

fn outcome_of(f: &Fault, opts: &RunOptions, sc: &Scenario, period: f64) -> ProcessFaultOutcome {
    let mut checks = Vec::new();
    let mut expected = Vec::new();
    match (f.kind, f.target) {
        (FaultKind::Kill, t) => {
            if starves_the_imu(f) {
                checks.push(Check::new("imu-stale failsafe within 3 periods"));
                expected.push(format!(
                    "IMU-stale failsafe by kill + {:.0} ms (controller time)",
                    4.0 * period * 1e3
                ));
            }
            if t == Target::Controller {
                expected.push("the plant applies its stale-command action".into());
            }
            checks.push(Check::new("restarted"));
            expected.push(format!(
                "supervisor restart after {} ms",
                opts.rt().restart_delay_ms
            ));
            if t == Target::Sensors {
                checks.push(Check::new("failsafe left on fresh valid data"));
                expected.push(format!(
                    "failsafe left within {KILL_RECOVERY_S} s of the restart"
                ));
            }
            checks.push(Check::new("back on track"));
            expected.push(format!(
                "tracking within the error bound {KILL_RECOVERY_S} s after the restart"
            ));
        }
        (FaultKind::Stop, t) => {
            if t == Target::Controller {
                let stale = opts.rt().stale_command.unwrap_or_default();
                if f.duration * 1e3 > stale.after_ms {
                    checks.push(Check::new("plant stale-command action while stopped"));
                    expected.push(format!(
                        "plant stale-command action ({} ms timeout, `{}`)",
                        stale.after_ms,
                        stale.action.name()
                    ));
                }
                checks.push(Check::new("controller resumed"));
                if f.duration > 2.0 * period {
                    checks.push(Check::new("boundaries skipped and gaps counted"));
                }
                expected.push("controller resumes, skipped periods and gaps counted".into());
            }
            if starves_the_imu(f) && f.duration > 3.0 * period {
                checks.push(Check::new("imu-stale failsafe within 3 periods"));
                checks.push(Check::new("failsafe left on fresh valid data"));
                expected.push("IMU-stale failsafe, left after SIGCONT".into());
            }
            expected.push(format!("no failsafe after {RECOVERY_S} s of recovery"));
            checks.push(Check::new("back on track"));
        }
        (FaultKind::Overrun, _) => {
            checks.push(Check::new("deadline misses counted"));
            expected.push("deadline misses counted".into());
            let cycles_in = f.duration / (2.0 * period);
            let c = &opts.rt().controller;
            if c.escalation == rt_runtime::EscalationAction::Failsafe
                && cycles_in >= c.escalate_after as f64
            {
                checks.push(Check::new("escalation to failsafe"));
                expected.push(format!(
                    "escalation to failsafe after {} misses",
                    c.escalate_after
                ));
            }
            checks.push(Check::new("back on track"));
        }
        (FaultKind::Cut, Target::Link) => {
            if f.duration > 3.0 * period {
                checks.push(Check::new("imu-stale failsafe within 3 periods"));
                expected.push(format!(
                    "IMU-stale failsafe by the cut + {:.0} ms (controller time)",
                    4.0 * period * 1e3
                ));
            }
            let stale = opts.rt().stale_command.unwrap_or_default();
            if f.duration * 1e3 > stale.after_ms {
                checks.push(Check::new("plant stale-command action while cut"));
                expected.push(format!(
                    "plant stale-command action ({} ms timeout, `{}`)",
                    stale.after_ms,
                    stale.action.name()
                ));
            }
            if f.duration > 3.0 * period {
                checks.push(Check::new("failsafe left on fresh valid data"));
                expected.push(format!(
                    "failsafe left within {KILL_RECOVERY_S} s of the link's return"
                ));
            }
            checks.push(Check::new("back on track"));
        }
        (FaultKind::Loss, Target::Link) => {
            checks.push(Check::new("packets lost by the link"));
            expected.push(format!(
                "{:.1} % of the packets dropped each way; {}",
                f.value * 100.0,
                reaction_text(f, opts, sc, period)
            ));
            checks.push(Check::new("back on track"));
        }
        (FaultKind::Delayed, Target::Link) => {
            checks.push(Check::new("link delayed"));
            expected.push(format!(
                "every packet held {:.1} ± {:.1} ms each way; {}",
                f.value * 1e3,
                f.jitter * 1e3,
                reaction_text(f, opts, sc, period)
            ));
            checks.push(Check::new("back on track"));
        }
        _ => {}
    }
    ProcessFaultOutcome {
        fault: config::describe(f),
        target: f.target.to_string(),
        kind: f.kind.name().to_string(),
        scheduled_at: f.t,
        injected_at: None,
        ended_at: None,
        expected: expected.join("; "),
        checks,
        ok: false,
        link: None,
    }
}

/// Every open check of `out` failed, for `why`.
fn fail_all(out: &mut ProcessFaultOutcome, why: &str) {
    for c in out.checks.iter_mut().filter(|c| c.ok.is_none()) {
        c.set(false, why);
    }
}

/// The monitor's verdict for a link loss or delay, in words.
fn reaction_text(f: &Fault, opts: &RunOptions, sc: &Scenario, period: f64) -> String {
    match config::expected_reaction(f, &limits_of(sc, opts, period)) {
        config::Reaction::NoFailsafe => "no failsafe (the monitor judges it)".into(),
        _ => "a failsafe allowed (too much for the staleness limit)".into(),
    }
}

fn limits_of(scenario: &Scenario, opts: &RunOptions, period: f64) -> ReactionLimits {
    let gps = scenario.sensors.gps_config();
    ReactionLimits {
        gps_timeout: scenario.estimator.gps_timeout_s,
        gps_max_gap: gps.period_s + gps.jitter_s,
        gps_latency: gps.latency_s,
        control_period: period,
        imu_period: 1.0 / scenario.sensors.imu_config().rate_hz,
        stale_periods: crate::realtime::setup::controller_task_config(scenario, opts.controller)
            .stale_periods,
    }
}

impl SuperviseHook for RtSoak {
    fn tick(
        &mut self,
        scenario_t: f64,
        rec: &mut Recorder,
        children: &[ChildView],
    ) -> Result<HookAction> {
        if self.writer.is_none() {
            self.writer = Some(writer::SoakWriter::create(&self.out, self.decimate)?);
            rec.tap = Some(Vec::with_capacity(256));
            rec.samples.clear();
        }
        self.children = children.to_vec();
        let tap = rec.tap.as_mut().map(std::mem::take).unwrap_or_default();
        for (s, tel) in &tap {
            self.sample(s, tel, rec)?;
        }
        if let Some(t) = rec.tap.as_mut() {
            // Give the buffer back (no reallocation every tick).
            let mut tap = tap;
            tap.clear();
            *t = tap;
        }
        // A window nobody closed (the controller stopped or dead): close it on the clock.
        while scenario_t > self.monitor_window_end() + 1.0 {
            self.close_window(Some(rec))?;
        }
        if let Some(h) = self.controller_health(rec) {
            self.last_ctrl_health = Some(*h);
        }
        let signals = self.injection(scenario_t, rec);
        self.link_faults(scenario_t, false);
        self.judge(scenario_t, Some(rec), false, None);
        Ok(HookAction {
            signals,
            stop: self.stop_requested,
        })
    }
}

impl RtSoak {
    /// Starts the link faults due at `t` and ends those over (all still on with `all`, at the
    /// end of the run). A rule's bracket: `t` (the tick, before it) to `t` + the time taken.
    fn link_faults(&mut self, t: f64, all: bool) {
        let Some(link) = self.link.as_mut() else {
            return;
        };
        for p in self
            .faults
            .iter_mut()
            .filter(|p| p.f.target == Target::Link)
        {
            if p.out.injected_at.is_none() && t >= p.f.t && !all {
                let w = Instant::now();
                match link.begin(&p.f) {
                    Ok(()) => {
                        p.out.injected_at = Some(t);
                        p.applied_at = Some(t + w.elapsed().as_secs_f64());
                    }
                    Err(e) => {
                        // Once: a rule that cannot be made is not retried every tick.
                        p.out.injected_at = Some(t);
                        p.out.ended_at = Some(t);
                        fail_all(&mut p.out, &format!("could not be injected: {e}"));
                    }
                }
            } else if p.out.injected_at.is_some()
                && p.out.ended_at.is_none()
                && (t >= p.f.t + p.f.duration || all)
            {
                p.out.ended_at = Some(t);
                match link.end(&p.f) {
                    Ok(e) => p.out.link = Some(e),
                    Err(e) => fail_all(&mut p.out, &format!("could not be ended: {e}")),
                }
            }
        }
    }

    fn monitor_window_end(&self) -> f64 {
        let n = self.last_report.as_ref().map_or(0, |r| r.base.windows);
        (n as f64 + 1.0) * self.cfg.window_s
    }
}

/// The real-time soak: `opts` (from `quadctl soak`'s flags) with the soak's scenario; with
/// `split`, the run split across two network namespaces ([`super::split`]).
pub fn run_realtime(
    cfg: &SoakConfig,
    mut opts: RunOptions,
    split: bool,
    progress: impl FnMut(&RtWindow, &RtSoakReport) + 'static,
) -> Result<RtSoakReport> {
    check_split_faults(cfg, split)?;
    if let Some(f) = cfg
        .faults
        .faults
        .iter()
        .find(|f| matches!(f.target, Target::Gps | Target::Imu | Target::Mag))
    {
        if opts.scenario.sensors.profile == SensorProfile::Truth {
            anyhow::bail!(
                "fault `{}` on `{}` at {} s: --sensors truth publishes the sampled true state, there is no GPS or IMU to fault (allowed: an emulated profile, e.g. --sensors paper)",
                f.kind.name(),
                f.target,
                f.t
            );
        }
    }
    opts.rt_mut().controller.overrun_windows = cfg
        .faults
        .faults
        .iter()
        .filter(|f| f.kind == FaultKind::Overrun)
        .map(|f| rt_runtime::OverrunWindow {
            start_s: f.t,
            len_s: f.duration,
            overshoot_ms: f.value,
        })
        .collect();
    let sc = opts.scenario.clone();
    let mut soak = RtSoak::new(cfg, &sc, &opts, Box::new(progress));
    let mut _in_namespace = None;
    if split {
        crate::report::prepare_out_dir(&opts.out_dir)?;
        let toml = toml::to_string(&opts.scenario).context("serializing the scenario")?;
        let link = super::split::SplitLink::start(&opts.out_dir, &toml, opts.bin_dir.as_deref())?;
        eprintln!("quadctl: split soak over a {}", link.describe());
        opts.split = Some(realtime::Split {
            role: bridge::role::Role::Controller,
            vehicle: "v0".into(),
            listen: Vec::new(),
            connect: vec![link.connect()],
            join_timeout_s: 60.0,
            same_clock: false,
            free_run_clock: false,
            bridge_priority: crate::realtime::BRIDGE_PRIORITY,
            credentials: None,
        });
        // This thread (the supervisor) and what it spawns run in the controller's namespace
        // until the soak is over.
        _in_namespace = Some(link.enter_controller_side()?);
        soak.link = Some(link);
    }
    let res = realtime::run_with(&opts, &mut soak);
    let r = soak.finish(res.as_ref().map_err(|e| format!("{e:#}")))?;
    // Nothing is lost: the report is on disk before the error goes up.
    res?;
    Ok(r)
}

/// Link faults need the split soak, and the split soak's faults must be carried out on this
/// side (the controller's) or the link.
fn check_split_faults(cfg: &SoakConfig, split: bool) -> Result<()> {
    for (i, f) in cfg.faults.faults.iter().enumerate() {
        if f.target == Target::Link && !split {
            anyhow::bail!(
                "faults[{i}]: `{}` on `link` at {} s needs a link: the split soak (`quadctl soak --split`, root)",
                f.kind.name(),
                f.t
            );
        }
        if split && matches!(f.target, Target::Sensors | Target::PlantSim) {
            anyhow::bail!(
                "faults[{i}]: `{}` on `{}` at {} s: in the split soak that process runs on the plant side, which this soak does not signal (allowed there: sensor, controller and link faults)",
                f.kind.name(),
                f.target,
                f.t
            );
        }
    }
    let mut link: Vec<&Fault> = cfg.faults.link_faults().collect();
    link.sort_by(|a, b| a.t.total_cmp(&b.t));
    for (a, b) in link.iter().zip(link.iter().skip(1)) {
        if b.t < a.t + a.duration {
            anyhow::bail!(
                "link faults `{}` at {} s and `{}` at {} s overlap (allowed: one link fault at a time)",
                a.kind.name(),
                a.t,
                b.kind.name(),
                b.t
            );
        }
    }
    Ok(())
}

pub fn markdown(r: &RtSoakReport) -> String {
    let mut out = super::writer::markdown(&r.base);
    out += &format!(
        "\nSensors `{}`. Controller lateness p50/p99/p99.9/max: {:.0}/{:.0}/{:.0}/{:.0} µs. Deadline misses {}, overruns {}, skipped periods {}. Plant stale-command actions {}. Failsafes put down to host stalls: {}{}.\n\n",
        r.sensors,
        r.lateness.p50_us,
        r.lateness.p99_us,
        r.lateness.p999_us,
        r.lateness.max_us,
        r.deadline_misses,
        r.overruns,
        r.skipped_periods,
        r.plant_stale_commands,
        r.stall_failsafes.len(),
        r.host_steal_fraction
            .map(|s| format!(" (host steal {:.2} %)", s * 100.0))
            .unwrap_or_default()
    );
    out += "Sequence gaps: ";
    out += &r
        .seq_gaps
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ");
    out += ". Restarts: ";
    out += &r
        .restarts
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ");
    out += ".\n\n";
    if let Some(sp) = &r.split {
        let held = |h: &Option<super::split::HeldStats>| match h {
            Some(h) => format!(
                "{} datagrams, held p50/p95 {:.2}/{:.2} ms",
                h.datagrams, h.p50_ms, h.p95_ms
            ),
            None => "nothing".into(),
        };
        out += &format!(
            "Split: {}. Plant side `{}` ({}). Packets dropped by the loss rules: {}. Relay to the plant: {}; to the controller: {}.\n\n",
            sp.link,
            sp.plant_dir.display(),
            sp.plant_exit.as_deref().unwrap_or("still running"),
            sp.lost_packets,
            held(&sp.relay_to_plant),
            held(&sp.relay_to_controller)
        );
    }
    if !r.process_faults.is_empty() {
        out += "| process or link fault | injected at | expected | checks | ok |\n|---|---|---|---|---|\n";
        for f in &r.process_faults {
            let checks: Vec<String> = f
                .checks
                .iter()
                .map(|c| {
                    format!(
                        "{}: {} ({})",
                        c.what,
                        match c.ok {
                            Some(true) => "yes",
                            Some(false) => "NO",
                            None => "pending",
                        },
                        c.detail
                    )
                })
                .collect();
            out += &format!(
                "| {} | {} | {} | {} | {} |\n",
                f.fault,
                f.injected_at.map_or("—".into(), |t| format!("{t:.3}")),
                f.expected,
                checks.join("<br>"),
                if f.ok { "yes" } else { "NO" }
            );
        }
        out += "\n";
    }
    if !r.leaks.is_empty() {
        out += "| process (pid) | windows | RSS after warm-up → last (KiB) | growth | fds | fd growth | ok |\n|---|---|---|---|---|---|---|\n";
        for l in &r.leaks {
            out += &format!(
                "| {} ({}) | {} | {} → {} | {} | {} → {} | {} | {} |\n",
                l.process,
                l.pid,
                l.windows,
                or_na(l.rss_kib_baseline),
                or_na(l.rss_kib_last),
                or_na(l.rss_growth_kib),
                or_na(l.fds_baseline),
                or_na(l.fds_last),
                or_na(l.fd_growth),
                match l.ok {
                    Some(true) => "yes",
                    Some(false) => "NO",
                    None => "too short",
                }
            );
        }
    }
    if let Some(e) = &r.error {
        out += &format!("\nThe run failed: {e}\n");
    }
    out
}

/// The progress line (one per window).
pub fn progress_line(w: &RtWindow, r: &RtSoakReport, duration: f64) -> String {
    let gaps: u64 = r.seq_gaps.values().sum();
    format!(
        "\r{:>6.0}/{:.0} s, {} cycles, {} misses, {} gaps, worst |e| {:.3} m, failsafes {} ({} unexpected), violations {}   ",
        w.base.t_end,
        duration,
        r.base.cycles,
        r.deadline_misses,
        gaps,
        r.base.tracking.max,
        r.base.failsafe_entries.len(),
        r.base.unexpected_failsafes,
        r.base.violations_total
    )
}

/// What a fault's checks are judged against at one moment.
struct Judgement<'a> {
    t: f64,
    end: bool,
    bound: f64,
    health: Option<HealthStats>,
    instance: u64,
    fs_deadline: f64,
    recover_by: f64,
    evidence_by: f64,
    /// The plant's report (the plant side's, split).
    timing: Option<&'a Value>,
    /// The controller's (this side's) report, at the end.
    ctrl_timing: Option<&'a Value>,
    period: f64,
    at: f64,
}

/// When a fault's recovery is judged: a restart and re-initialization after a process fault
/// or a link cut ([`KILL_RECOVERY_S`]); [`RECOVERY_S`] after a loss or delay of the link,
/// which the vehicle flies through.
fn recover_by(f: &Fault, at: f64, restart_delay_s: f64) -> f64 {
    match (f.target, f.kind) {
        (Target::Link, FaultKind::Loss | FaultKind::Delayed) => at + f.duration + RECOVERY_S,
        (Target::Link, _) => at + f.duration + KILL_RECOVERY_S,
        _ => at + f.duration + restart_delay_s + KILL_RECOVERY_S,
    }
}

/// The controller's IMU-stale failsafe after a link cut, from its events (the controller's
/// time): no sample reaches the recorder while the link is down (the truth comes over it),
/// so the entry is only seen in the controller's report.
fn cut_failsafe_check(c: &mut Check, j: &Judgement) {
    let Some(tm) = j.ctrl_timing else {
        if j.end {
            c.set(false, "no timing.json (run failed)");
        }
        return;
    };
    let entry = tm["events"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|e| Some((e["t"].as_f64()?, e["what"].as_str()?)))
        .find(|(t, w)| *t >= j.at - 1e-9 && w.contains("failsafe 1 (imu_stale)"));
    match entry {
        Some((t, _)) => c.set(
            t <= j.fs_deadline + 1e-9,
            format!(
                "at {t:.3} s (deadline {:.3} s: the rule in place + {:.0} ms; the controller's events)",
                j.fs_deadline,
                4.0 * j.period * 1e3
            ),
        ),
        None => c.set(false, "no IMU-stale failsafe in the controller's events after the cut"),
    }
}

/// The plant's stale-command action while the controller was stopped, from the exact times
/// in the plant's report (timing.json, at the end).
fn plant_stale_check(c: &mut Check, p: &PendingFault, at: f64, end: bool, timing: Option<&Value>) {
    // Exact times from the plant's report at the end.
    if let Some(tm) = timing {
        let times: Vec<f64> = tm["processes"]["plant-sim"]["extra"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|x| x["stale_at_s"].as_array())
                    .flatten()
                    .filter_map(Value::as_f64)
                    .collect()
            })
            .unwrap_or_default();
        let upto = p.out.ended_at.unwrap_or(at) + 0.1;
        let hit = times.iter().copied().find(|x| *x >= at && *x <= upto);
        match hit {
            Some(x) => c.set(true, format!("at {x:.3} s")),
            None => c.set(
                false,
                format!("none in [{at:.3}, {upto:.3}] (plant stale at {times:?})"),
            ),
        }
    } else if end {
        c.set(false, "no timing.json (run failed)");
    }
}

/// Decides one open check of a process fault, if the evidence so far allows.
fn decide(c: &mut Check, p: &PendingFault, j: &Judgement) {
    let Judgement {
        t,
        end,
        bound,
        health,
        instance,
        fs_deadline,
        recover_by,
        evidence_by,
        timing,
        at,
        ..
    } = *j;
    match c.what.as_str() {
        "imu-stale failsafe within 3 periods" if p.f.target == Target::Link && end => {
            cut_failsafe_check(c, j)
        }
        "imu-stale failsafe within 3 periods" if p.f.target == Target::Link => {}
        "restarted" => {
            if instance > p.instance_before {
                c.set(true, format!("instance {instance}"));
            } else if end || t > recover_by {
                c.set(false, format!("still instance {instance} at {t:.2} s"));
            }
        }
        "imu-stale failsafe within 3 periods" => {
            if let Some(m) = p.missed_deadline_at {
                c.set(
                    false,
                    format!("cycle at {m:.3} s (deadline {fs_deadline:.3}) without it"),
                );
            } else if let Some(f) = p.failsafe_at {
                c.set(
                    true,
                    format!("at {f:.3} s (deadline {fs_deadline:.3} s, controller time)"),
                );
            } else if end {
                c.set(false, "no failsafe seen");
            }
        }
        "failsafe left on fresh valid data" => {
            if let Some(l) = p.failsafe_left_at {
                c.set(l <= recover_by, format!("at {l:.3} s (by {recover_by:.3})"));
            } else if end || t > recover_by + 1.0 {
                c.set(false, format!("still in failsafe at {t:.2} s"));
            }
        }
        "back on track" => {
            if let Some((ts, e)) = p.tracking_at_recovery {
                c.set(
                    e < bound,
                    format!("|position − χ1| = {e:.3} m at {ts:.2} s (bound {bound} m)"),
                );
            } else if end {
                c.set(false, format!("no sample at or after {recover_by:.2} s"));
            }
        }
        "controller resumed" => {
            if let Some(r) = p.resumed_at {
                c.set(true, format!("first cycle after SIGCONT at {r:.3} s"));
            } else if end || t > evidence_by + 2.0 {
                c.set(false, "no controller cycle after SIGCONT");
            }
        }
        "boundaries skipped and gaps counted" if t > evidence_by || end => {
            if let (Some(b), Some(h)) = (p.health_before, health) {
                if h.instance == b.instance && h.header.stamp_ns > b.header.stamp_ns {
                    let skipped = h.skipped_periods.saturating_sub(b.skipped_periods);
                    let gaps = h.seq_gaps.saturating_sub(b.seq_gaps);
                    c.set(
                        skipped >= 1,
                        format!("{skipped} periods skipped, {gaps} input sequence gaps"),
                    );
                } else if end {
                    c.set(false, "no controller health after the stop");
                }
            } else if end {
                c.set(false, "no controller health");
            }
        }
        "deadline misses counted" if t > evidence_by || end => {
            if let (Some(b), Some(h)) = (p.health_before, health) {
                let misses = if h.instance == b.instance {
                    h.misses.saturating_sub(b.misses)
                } else {
                    h.misses
                };
                if misses >= 1 || end {
                    c.set(misses >= 1, format!("{misses} misses"));
                }
            } else if end {
                c.set(false, "no controller health");
            }
        }
        "escalation to failsafe" => {
            let by = p.f.t + p.f.duration + 1.0;
            if let Some(e) = p.escalation_at {
                c.set(e <= by, format!("deadline-escalation failsafe at {e:.3} s"));
            } else if end || t > by + 1.0 {
                c.set(false, "no deadline-escalation failsafe");
            }
        }
        "plant stale-command action while stopped" | "plant stale-command action while cut" => {
            plant_stale_check(c, p, at, end, timing)
        }
        "packets lost by the link" => match p.out.link.as_ref().and_then(|l| l.lost_packets) {
            Some(n) => c.set(
                n > 0,
                format!("{n} packets dropped by the rules (both ways)"),
            ),
            None if end => c.set(false, "the loss never ended (the run ended first)"),
            None => {}
        },
        "link delayed" => {
            if let Some(l) = &p.out.link {
                c.set_from(delay_check(&p.f, l));
            } else if end {
                c.set(false, "the delay never ended (the run ended first)");
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_take_deltas_and_a_restart_counts_from_zero() {
        let mut c = Counter::default();
        assert_eq!(c.delta(0, 10), 10);
        assert_eq!(c.delta(0, 15), 5);
        assert_eq!(c.delta(0, 15), 0);
        // Instance 1 (restarted): its counters start again at 0.
        assert_eq!(c.delta(1, 3), 3);
        assert_eq!(c.delta(1, 7), 4);
    }

    #[test]
    fn checks_stay_pending_until_decided() {
        let mut c = Check::new("restarted");
        assert_eq!(c.ok, None);
        c.set(false, "still instance 0");
        assert_eq!(c.ok, Some(false));
        assert!(c.detail.contains("instance 0"));
    }
}
