//! `quadctl replay RUN`: the recorded inputs of a real-time run's controller fed through the
//! same `ControllerTask`, in lockstep, and every output compared bit for bit with the motor
//! commands and telemetry the controller published.
//!
//! Each cycle record carries what the task was given (timing, the previous cycle's deadline
//! verdict, the drained samples), so replay needs neither the clock nor the arrival order of
//! the sensor topics. A restarted instance's first record says how it started; replay resumes
//! its own checkpoint of the same cycle at the same instant (bit-identical if everything before
//! was).

pub mod inputs;
pub mod overrides;

use anyhow::{bail, Context, Result};
use inputs::{OutputKey, RecordedCycle, RecordedRun};
use msgs::{ControllerCheckpoint, ControllerTelemetry, CycleStart, Message, MotorCommand};
use rt_controller::task::{ControllerTask, ControllerTaskConfig, CycleInput, TaskCounters};
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The first output that differs.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Divergence {
    pub instance: u32,
    pub cycle: u64,
    /// Scenario time of the cycle (s).
    pub t_s: f64,
    /// `motor` or `telemetry`.
    pub message: &'static str,
    pub field: String,
    pub recorded: String,
    pub replayed: String,
}

/// One controller instance of the run, as replayed.
#[derive(Debug, Clone, Serialize)]
pub struct InstanceReplay {
    pub instance: u32,
    /// `first`, `resumed`, `cold`.
    pub start: &'static str,
    pub cycles: u64,
    /// The replayed task's counters at the instance's last cycle.
    pub counters: TaskCounters,
    /// The failsafe entries the instance's own report gives, when the report is there.
    pub reported_failsafe_entries: Option<u64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    pub run: String,
    /// `identical`, `diverged` or `incomplete` (the record misses inputs or outputs).
    pub verdict: &'static str,
    pub overrides: Vec<String>,
    pub cycles_replayed: u64,
    pub commands_compared: u64,
    pub telemetry_compared: u64,
    /// Cycles whose command (or telemetry) is not in the record.
    pub commands_missing: u64,
    /// Recorded commands no replayed cycle produced (their cycle records are lost).
    pub commands_not_replayed: u64,
    pub telemetry_missing: u64,
    pub cycles_diverged: u64,
    /// Largest |recorded − replayed| rotor force over the run (N).
    pub max_force_difference_n: f64,
    /// Cycles whose flight mode differs.
    pub mode_differences: u64,
    pub first_divergence: Option<Divergence>,
    pub instances: Vec<InstanceReplay>,
    pub record_gaps: Vec<String>,
    pub incomplete_cycles: usize,
    pub record_cut: Option<String>,
    /// Why replay stopped before the record's end.
    pub stopped: Option<String>,
}

/// What replay produced, cycle by cycle (for a new record).
pub struct ReplayOutputs {
    pub commands: Vec<MotorCommand>,
    pub telemetry: Vec<ControllerTelemetry>,
}

/// The configuration the run's controller flew (`controller.json` in the run directory).
pub fn run_config(run: &Path) -> Result<ControllerTaskConfig> {
    let path = run.join("controller.json");
    let bytes = std::fs::read(&path).with_context(|| format!("{}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("{}", path.display()))
}

/// A JSON file of the run directory, when it is there and parses.
fn json_file(path: &Path) -> Option<Value> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

/// Failsafe entries of each controller instance's own report (`proc/rt-controller.N.report.json`).
fn reported_entries(run: &Path, instance: u32) -> Option<u64> {
    let p = run
        .join("proc")
        .join(format!("rt-controller.{instance}.report.json"));
    json_file(&p)?
        .pointer("/extra/task/failsafe_entries")
        .and_then(Value::as_u64)
}

/// The first leaf where two messages' JSON differ, or `bits` when only the raw bytes do (a NaN
/// payload).
fn first_difference<M: Serialize>(a: &M, b: &M) -> (String, String, String) {
    fn walk(path: &str, a: &Value, b: &Value) -> Option<(String, String, String)> {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => x.iter().find_map(|(k, va)| {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                walk(&p, va, y.get(k).unwrap_or(&Value::Null))
            }),
            (Value::Array(x), Value::Array(y)) => x
                .iter()
                .zip(y)
                .enumerate()
                .find_map(|(i, (va, vb))| walk(&format!("{path}[{i}]"), va, vb)),
            _ if a != b => Some((path.to_string(), a.to_string(), b.to_string())),
            _ => None,
        }
    }
    let (va, vb) = (
        serde_json::to_value(a).unwrap_or(Value::Null),
        serde_json::to_value(b).unwrap_or(Value::Null),
    );
    walk("", &va, &vb).unwrap_or(("bits".into(), "?".into(), "?".into()))
}

/// Compares a published message with its replay, the publication instant aside (the clock's,
/// not the task's): `None` when bit-identical, else the first differing field.
fn compare<M: Message + bytemuck::Pod + Serialize>(
    recorded: &M,
    replayed: &M,
) -> Option<(String, String, String)> {
    let (mut a, mut b) = (*recorded, *replayed);
    a.header_mut().publish_ns = 0;
    b.header_mut().publish_ns = 0;
    (bytemuck::bytes_of(&a) != bytemuck::bytes_of(&b)).then(|| first_difference(&a, &b))
}

/// Keeps the replayed task's newest checkpoints, for a restarted instance to resume.
struct Checkpoints {
    ring: Vec<(u64, Box<ControllerCheckpoint>)>,
    next: usize,
}

impl Checkpoints {
    const KEEP: usize = 8;

    fn new() -> Self {
        Self {
            ring: Vec::new(),
            next: 0,
        }
    }

    fn save(&mut self, task: &mut ControllerTask, c: &RecordedCycle) {
        if self.ring.len() < Self::KEEP {
            self.ring
                .push((u64::MAX, Box::new(ControllerCheckpoint::EMPTY)));
            self.next = self.ring.len() - 1;
        }
        let slot = &mut self.ring[self.next];
        // A checkpoint that did not fit leaves the slot unnamed (the real process kept none).
        slot.0 = match task.checkpoint(&mut slot.1, c.head.cycle_index, c.head.scheduled_ns, 0) {
            Ok(()) => c.head.cycle_index,
            Err(_) => u64::MAX,
        };
        self.next = (self.next + 1) % Self::KEEP;
    }

    fn of(&self, cycle: u64) -> Option<&ControllerCheckpoint> {
        self.ring
            .iter()
            .find(|(i, _)| *i == cycle)
            .map(|(_, c)| c.as_ref())
    }
}

/// The run's record: `run.mcap` in the run directory, else where `record.json` says it went
/// (`--record-dir`).
pub fn record_path(run_dir: &Path) -> PathBuf {
    let own = run_dir.join(crate::realtime::flight_log::FILE);
    if own.exists() {
        return own;
    }
    json_file(&run_dir.join("record.json"))
        .and_then(|v| v["path"].as_str().map(PathBuf::from))
        .unwrap_or(own)
}

/// Replays `run` (a run directory with `run.mcap` and `controller.json`) with `sets` applied.
pub fn replay(run_dir: &Path, sets: &[String]) -> Result<(ReplayReport, ReplayOutputs)> {
    let recorded_cfg = run_config(run_dir)?;
    let cfg = overrides::apply(&recorded_cfg, sets)?;
    let path = record_path(run_dir);
    let record = RecordedRun::read(&path)?;
    // The record must be this run's (a --record-dir holds others' too).
    let run_id = json_file(&run_dir.join("run.json")).and_then(|v| {
        let s = v["run_id"].as_str()?.trim_start_matches("0x").to_string();
        u64::from_str_radix(&s, 16).ok()
    });
    if let (Some(want), Some(c)) = (run_id, record.cycles.first()) {
        let got = c.head.header.run_id;
        if want != got {
            bail!(
                "{}: the record is of run {got:#x}, the run directory of run {want:#x}",
                path.display()
            );
        }
    }
    Ok(replay_record(run_dir, &record, cfg, sets))
}

/// Replays an already read record with configuration `cfg`.
pub fn replay_record(
    run_dir: &Path,
    record: &RecordedRun,
    cfg: ControllerTaskConfig,
    sets: &[String],
) -> (ReplayReport, ReplayOutputs) {
    let mut rep = ReplayReport {
        run: run_dir.display().to_string(),
        verdict: "identical",
        overrides: sets.to_vec(),
        cycles_replayed: 0,
        commands_compared: 0,
        telemetry_compared: 0,
        commands_missing: 0,
        commands_not_replayed: 0,
        telemetry_missing: 0,
        cycles_diverged: 0,
        max_force_difference_n: 0.0,
        mode_differences: 0,
        first_divergence: None,
        instances: Vec::new(),
        record_gaps: record.gaps.clone(),
        incomplete_cycles: record.incomplete_cycles.len(),
        record_cut: record.cut.clone(),
        stopped: None,
    };
    let mut outs = ReplayOutputs {
        commands: Vec::new(),
        telemetry: Vec::new(),
    };
    let mut task: Option<ControllerTask> = None;
    let mut ckpts = Checkpoints::new();
    let mut instance: Option<u32> = None;
    let mut visited = 0u64;
    for c in &record.cycles {
        let h = &c.head;
        let run_id = h.header.run_id;
        if c.hole_before && task.is_some() && instance == Some(h.instance) {
            rep.stopped = Some(format!(
                "instance {}: the record lost cycles before cycle {}; replay cannot continue \
                 exactly past them",
                h.instance, h.cycle_index
            ));
            break;
        }
        if instance != Some(h.instance) {
            // A new instance: its first record says how it started.
            if let (Some(i), Some(t)) = (instance, task.as_ref()) {
                close_instance(&mut rep, run_dir, i, t);
            }
            let built = match c.start() {
                CycleStart::First => {
                    ControllerTask::new(cfg.clone(), run_id, h.run_start_ns, false)
                        .map_err(|e| e.to_string())
                }
                CycleStart::Cold => ControllerTask::new(cfg.clone(), run_id, h.run_start_ns, true)
                    .map_err(|e| e.to_string()),
                CycleStart::Resumed => match ckpts.of(h.resume_cycle) {
                    None => Err(format!(
                        "instance {} resumed the checkpoint of cycle {}, which replay never \
                         reached",
                        h.instance, h.resume_cycle
                    )),
                    Some(ckpt) => {
                        let imu = c
                            .imu
                            .iter()
                            .find(|s| s.header.stamp_ns == h.resume_imu_stamp_ns);
                        ControllerTask::resume(
                            cfg.clone(),
                            run_id,
                            h.run_start_ns,
                            ckpt,
                            h.resume_ns,
                            imu,
                        )
                        .map_err(|e| format!("the recorded resume is refused in replay: {e}"))
                    }
                },
                CycleStart::Continuing => Err(format!(
                    "instance {}'s first cycle in the record ({}) is not its first cycle: the \
                     record starts mid-instance",
                    h.instance, h.cycle_index
                )),
            };
            match built {
                Ok(t) => task = Some(t),
                Err(e) => {
                    rep.stopped = Some(e);
                    task = None;
                    break;
                }
            }
            instance = Some(h.instance);
            rep.instances.push(InstanceReplay {
                instance: h.instance,
                start: match c.start() {
                    CycleStart::First => "first",
                    CycleStart::Resumed => "resumed",
                    _ => "cold",
                },
                cycles: 0,
                counters: TaskCounters::default(),
                reported_failsafe_entries: None,
            });
        }
        let Some(t) = task.as_mut() else {
            break;
        };
        if h.prev_verdict == 1 {
            t.note_deadline(h.prev_missed == 1);
            if h.prev_escalated == 1 {
                t.escalate();
            }
        }
        let out = t.cycle(&CycleInput {
            index: h.cycle_index,
            scheduled_ns: h.scheduled_ns,
            woke_ns: h.woke_ns,
            lateness_ns: h.lateness_ns,
            prev_exec_ns: h.prev_exec_ns,
            imu: &c.imu,
            gps: &c.gps,
            measured: &c.measured,
            baro: &c.baro,
        });
        ckpts.save(t, c);
        rep.cycles_replayed += 1;
        if let Some(last) = rep.instances.last_mut() {
            last.cycles += 1;
        }
        let key: OutputKey = (h.command_seq, h.scheduled_ns);
        let t_s = h.cycle_index as f64 * t.period_ns() as f64 * 1e-9;
        let mut diverged = false;
        let mut note = |message: &'static str, field: (String, String, String)| {
            diverged = true;
            if rep.first_divergence.is_none() {
                rep.first_divergence = Some(Divergence {
                    instance: h.instance,
                    cycle: h.cycle_index,
                    t_s,
                    message,
                    field: field.0,
                    recorded: field.1,
                    replayed: field.2,
                });
            }
        };
        match record.commands.get(&key) {
            Some(r) => {
                visited += 1;
                rep.commands_compared += 1;
                if let Some(field) = compare(r, &out.command) {
                    note("motor", field);
                    if r.mode != out.command.mode {
                        rep.mode_differences += 1;
                    }
                    for (a, b) in r.rotor_forces.iter().zip(&out.command.rotor_forces) {
                        let d = (a - b).abs();
                        if d.is_finite() && d > rep.max_force_difference_n {
                            rep.max_force_difference_n = d;
                        }
                    }
                }
            }
            None => rep.commands_missing += 1,
        }
        match record.telemetry.get(&key) {
            Some(r) => {
                rep.telemetry_compared += 1;
                if let Some(field) = compare(r, &out.telemetry) {
                    note("telemetry", field);
                }
            }
            None => rep.telemetry_missing += 1,
        }
        if diverged {
            rep.cycles_diverged += 1;
        }
        outs.commands.push(out.command);
        outs.telemetry.push(out.telemetry);
    }
    if let (Some(i), Some(t)) = (instance, task.as_ref()) {
        close_instance(&mut rep, run_dir, i, t);
    }
    // Commands in the record that no replayed cycle produced: their cycles' records are lost.
    // A killed instance may publish its last command and die before that cycle's record: one
    // per restart is expected.
    rep.commands_not_replayed =
        record.commands.len() as u64 - visited.min(record.commands.len() as u64);
    let restarts = rep.instances.len().saturating_sub(1) as u64;
    // A divergence stands even when a hole stopped replay later: replay stops at the hole.
    rep.verdict = if rep.first_divergence.is_some() {
        "diverged"
    } else if rep.stopped.is_some()
        || rep.commands_not_replayed > restarts
        || rep.record_cut.is_some()
        || rep.commands_missing > 0
        || rep.telemetry_missing > 0
        || !rep.record_gaps.is_empty()
        || rep.incomplete_cycles > 0
    {
        "incomplete"
    } else {
        "identical"
    };
    (rep, outs)
}

fn close_instance(rep: &mut ReplayReport, run_dir: &Path, instance: u32, task: &ControllerTask) {
    if let Some(last) = rep
        .instances
        .iter_mut()
        .rev()
        .find(|i| i.instance == instance)
    {
        last.counters = task.counters;
        last.reported_failsafe_entries = reported_entries(run_dir, instance);
    }
}

impl ReplayReport {
    /// The human summary `quadctl replay` prints.
    pub fn text(&self) -> String {
        let mut s = format!(
            "replay of {}: {}\n  {} cycles replayed, {} motor commands and {} telemetry messages compared bit for bit",
            self.run, self.verdict, self.cycles_replayed, self.commands_compared, self.telemetry_compared
        );
        if !self.overrides.is_empty() {
            s += &format!("\n  with {}", self.overrides.join(", "));
        }
        if let Some(d) = &self.first_divergence {
            s += &format!(
                "\n  first divergence: cycle {} (t = {:.3} s, instance {}), {}.{}: recorded {}, replayed {}\n  {} cycles differ; largest rotor-force difference {:.3e} N; {} cycles in another mode",
                d.cycle, d.t_s, d.instance, d.message, d.field, d.recorded, d.replayed,
                self.cycles_diverged, self.max_force_difference_n, self.mode_differences
            );
        }
        for i in &self.instances {
            s += &format!(
                "\n  instance {} ({}): {} cycles, {} failsafe entries replayed{}",
                i.instance,
                i.start,
                i.cycles,
                i.counters.failsafe_entries,
                i.reported_failsafe_entries
                    .map_or(String::new(), |n| format!(", {n} in its report"))
            );
        }
        if self.commands_missing + self.telemetry_missing > 0 {
            s += &format!(
                "\n  not in the record: {} motor commands, {} telemetry messages",
                self.commands_missing, self.telemetry_missing
            );
        }
        for g in &self.record_gaps {
            s += &format!("\n  record gap: {g}");
        }
        if self.incomplete_cycles > 0 {
            s += &format!(
                "\n  {} cycles incomplete in the record",
                self.incomplete_cycles
            );
        }
        if let Some(c) = &self.record_cut {
            s += &format!("\n  record cut {c}");
        }
        if let Some(w) = &self.stopped {
            s += &format!("\n  replay stopped: {w}");
        }
        s + "\n"
    }
}

/// Writes the replayed commands and telemetry as a record of their own (`--out`).
pub fn write_record(path: &Path, outs: &ReplayOutputs) -> Result<BTreeMap<String, u64>> {
    use crate::realtime::flight_log::spec;
    let specs = vec![spec::<MotorCommand>(), spec::<ControllerTelemetry>()];
    let mut rec = flight_record::FlightRecord::create(path, &specs)?;
    for (c, t) in outs.commands.iter().zip(&outs.telemetry) {
        let json = flight_record::message_json(c)?;
        rec.write(0, c.header.stamp_ns, c.header.stamp_ns, c.header.seq, json);
        let json = flight_record::message_json(t)?;
        rec.write(1, t.header.stamp_ns, t.header.stamp_ns, t.header.seq, json);
    }
    let stats = rec.finish();
    if let Some(e) = &stats.error {
        bail!("{}: {e}", path.display());
    }
    Ok(stats
        .channels
        .iter()
        .map(|(topic, c)| (topic.clone(), c.written))
        .collect())
}

/// The path `--out` names, refused if it would overwrite the run's own record.
pub fn out_path(run_dir: &Path, out: &Path) -> Result<PathBuf> {
    let own = record_path(run_dir);
    if out.canonicalize().ok() == own.canonicalize().ok() && out.exists() {
        bail!(
            "--out {}: that is the run's own record; name another file",
            out.display()
        );
    }
    Ok(out.to_path_buf())
}
