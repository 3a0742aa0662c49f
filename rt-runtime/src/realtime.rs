//! One process's real-time treatment as the scenario file states it (`[realtime.controller]`,
//! `[realtime.sensors]`, `[realtime.plant]`): scheduling, pinning, memory, deadline and
//! escalation, the time-triggered phase and deliberate overruns. The supervisor writes every
//! value into the run's effective scenario; each process reads its own table from there, so
//! a process's command line carries only ids and paths.

use crate::{EscalationAction, MonitorConfig, OverrunInjector, RtConfig};
use quad_config::ConfigError;
use serde::{Deserialize, Serialize};

/// Where a process's loop thread runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CpuPin {
    /// This CPU.
    Cpu(usize),
    /// `"last"` (the last CPU online, the default) or `"none"` (unpinned).
    Named(CpuName),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CpuName {
    Last,
    None,
}

impl CpuPin {
    pub const LAST: Self = CpuPin::Named(CpuName::Last);
    pub const NONE: Self = CpuPin::Named(CpuName::None);

    /// The CPU index with `cpus` CPUs online (`None` = unpinned).
    pub fn resolve(self, cpus: usize) -> Option<usize> {
        match self {
            CpuPin::Cpu(c) => Some(c),
            CpuPin::Named(CpuName::Last) => Some(cpus.max(1) - 1),
            CpuPin::Named(CpuName::None) => None,
        }
    }
}

/// Overruns injected while the scenario time is in `[start_s, start_s + len_s)`, each cycle
/// ending `overshoot_ms` past the next boundary (0 = a tenth of the period).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OverrunWindow {
    pub start_s: f64,
    pub len_s: f64,
    #[serde(default)]
    pub overshoot_ms: f64,
}

impl OverrunWindow {
    /// `START+LEN+MS` (s, s, ms), the command-line form.
    pub fn parse(s: &str) -> Result<Self, String> {
        let err = || {
            format!("overrun window `{s}`: expected START+LEN+MS with START >= 0 s, 0 < LEN <= 60 s and 0 <= MS <= 1000 ms")
        };
        let v: Vec<f64> = s
            .split('+')
            .map(|x| x.trim().parse::<f64>().map_err(|_| err()))
            .collect::<Result<_, _>>()?;
        let [start_s, len_s, overshoot_ms] = v[..] else {
            return Err(err());
        };
        let w = Self {
            start_s,
            len_s,
            overshoot_ms,
        };
        w.validate("").map(|_| w).map_err(|_| err())
    }

    fn validate(&self, field: &str) -> Result<(), ConfigError> {
        let bad = |name: &str, v: f64, allowed: &str| {
            ConfigError::new(format!("{field}.{name}"), v, "out of range", allowed)
        };
        if !(self.start_s.is_finite() && self.start_s >= 0.0) {
            return Err(bad("start_s", self.start_s, "start_s >= 0"));
        }
        if !(self.len_s.is_finite() && self.len_s > 0.0 && self.len_s <= 60.0) {
            return Err(bad("len_s", self.len_s, "0 < len_s <= 60"));
        }
        if !(self.overshoot_ms.is_finite() && (0.0..=1000.0).contains(&self.overshoot_ms)) {
            return Err(bad(
                "overshoot_ms",
                self.overshoot_ms,
                "0 <= overshoot_ms <= 1000",
            ));
        }
        Ok(())
    }
}

/// A process's real-time treatment. Every field has a default (the controller's, see
/// [`ProcessRealtime::controller`]); unknown keys are refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessRealtime {
    /// SCHED_FIFO priority 1..=99 of the loop thread; 0 = SCHED_OTHER (its static priority).
    pub priority: u8,
    pub cpu: CpuPin,
    /// mlockall: no page fault stalls the loop later.
    pub lock_memory: bool,
    /// Exit (code 3) instead of warning when the OS does not grant the above.
    pub require_rt: bool,
    /// CPU wake-up latency held on `/dev/cpu_dma_latency` while the process runs (µs; 0 keeps
    /// every CPU out of idle states slower to leave, as cyclictest does); negative: not
    /// requested.
    pub cpu_dma_latency_us: i64,
    /// Deadline as a share of the period (time-triggered: after the boundary; data-triggered:
    /// after the input's arrival).
    pub deadline_fraction: f64,
    /// Consecutive misses that escalate.
    pub escalate_after: u32,
    pub escalation: EscalationAction,
    /// Time-triggered: offset of the cycle boundaries after the plant's (µs).
    pub phase_us: u64,
    /// Every N-th cycle overruns on purpose (0 = never; with windows: inside them).
    pub inject_overrun_every: u64,
    pub overrun_windows: Vec<OverrunWindow>,
}

impl Default for ProcessRealtime {
    fn default() -> Self {
        Self::controller()
    }
}

impl ProcessRealtime {
    /// The controller: highest priority, samples published 600 µs after the plant's boundary.
    pub fn controller() -> Self {
        Self {
            priority: 80,
            cpu: CpuPin::LAST,
            lock_memory: true,
            require_rt: false,
            cpu_dma_latency_us: 0,
            deadline_fraction: 0.5,
            escalate_after: 3,
            escalation: EscalationAction::Failsafe,
            phase_us: 600,
            inject_overrun_every: 0,
            overrun_windows: Vec::new(),
        }
    }

    /// The sensors: 5 below the controller, 300 µs after the plant's boundary.
    pub fn sensors() -> Self {
        Self {
            priority: 75,
            phase_us: 300,
            ..Self::controller()
        }
    }

    /// The plant: 10 below the controller, on the boundaries.
    pub fn plant() -> Self {
        Self {
            priority: 70,
            phase_us: 0,
            ..Self::controller()
        }
    }

    /// Range checks against `cpus` CPUs online; fields are named `<section>.<key>`.
    pub fn validate(&self, section: &str, cpus: usize) -> Result<(), ConfigError> {
        let field = |k: &str| format!("{section}.{k}");
        if self.priority > 99 {
            return Err(ConfigError::new(
                field("priority"),
                self.priority,
                "out of range",
                "1..=99 (SCHED_FIFO) or 0 (SCHED_OTHER)",
            ));
        }
        if self.require_rt && self.priority == 0 {
            return Err(ConfigError::new(
                field("require_rt"),
                true,
                "real time required of a SCHED_OTHER process",
                format!("false, or {} in 1..=99", field("priority")),
            ));
        }
        if let CpuPin::Cpu(c) = self.cpu {
            if c >= cpus.max(1) {
                return Err(ConfigError::new(
                    field("cpu"),
                    c,
                    "no such CPU online",
                    format!("0..={}, \"last\" or \"none\"", cpus.max(1) - 1),
                ));
            }
        }
        if self.cpu_dma_latency_us > 1_000_000_000 {
            return Err(ConfigError::new(
                field("cpu_dma_latency_us"),
                self.cpu_dma_latency_us,
                "out of range",
                "0..=1000000000 µs, or negative for no request",
            ));
        }
        let f = self.deadline_fraction;
        if !(f.is_finite() && f > 0.0 && f <= 1.0) {
            return Err(ConfigError::new(
                field("deadline_fraction"),
                f,
                "out of range",
                "0 < deadline_fraction <= 1",
            ));
        }
        if self.escalate_after == 0 {
            return Err(ConfigError::new(
                field("escalate_after"),
                0,
                "out of range",
                ">= 1",
            ));
        }
        if self.phase_us >= 1_000_000 {
            return Err(ConfigError::new(
                field("phase_us"),
                self.phase_us,
                "out of range",
                "0..=999999",
            ));
        }
        if self.overrun_windows.len() > crate::overrun::MAX_WINDOWS {
            return Err(ConfigError::new(
                field("overrun_windows"),
                format!("{} windows", self.overrun_windows.len()),
                "too many",
                format!("at most {}", crate::overrun::MAX_WINDOWS),
            ));
        }
        for (i, w) in self.overrun_windows.iter().enumerate() {
            w.validate(&field(&format!("overrun_windows[{i}]")))?;
        }
        Ok(())
    }

    /// What the thread asks of the OS.
    pub fn rt_config(&self) -> RtConfig {
        RtConfig {
            priority: (self.priority > 0).then_some(self.priority),
            cpu: self.cpu.resolve(crate::config::online_cpus()),
            lock_memory: self.lock_memory,
            require_rt: self.require_rt,
            cpu_dma_latency_us: u32::try_from(self.cpu_dma_latency_us).ok(),
            ..RtConfig::default()
        }
    }

    pub fn monitor_config(&self, period_ns: u64) -> MonitorConfig {
        MonitorConfig {
            deadline_fraction: self.deadline_fraction,
            escalate_after: self.escalate_after,
            escalation: self.escalation,
            ..MonitorConfig::new(period_ns)
        }
    }

    /// `inject_overrun_every` alone: every N-th cycle; with windows: every N-th (at least
    /// every) cycle inside them, all windows sharing the largest overshoot asked for.
    pub fn overrun_injector(&self, start_ns: u64, period_ns: u64) -> Option<OverrunInjector> {
        if self.overrun_windows.is_empty() {
            return Some(OverrunInjector::every(self.inject_overrun_every, period_ns));
        }
        let ms = self
            .overrun_windows
            .iter()
            .map(|w| w.overshoot_ms)
            .fold(0.0, f64::max);
        let overshoot = if ms > 0.0 {
            (ms * 1e6) as u64
        } else {
            period_ns / 10
        };
        let windows: Vec<(u64, u64)> = self
            .overrun_windows
            .iter()
            .map(|w| {
                let a = start_ns.saturating_add((w.start_s * 1e9) as u64);
                (a, a.saturating_add((w.len_s * 1e9) as u64))
            })
            .collect();
        OverrunInjector::windowed(self.inject_overrun_every, overshoot, &windows)
    }
}

/// A `[realtime.<process>]` table as written: the keys given; the rest come from that
/// process's defaults ([`controller_table`], [`sensors_table`], [`plant_table`]), not from
/// another process's.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProcessRealtimeKeys {
    priority: Option<u8>,
    cpu: Option<CpuPin>,
    lock_memory: Option<bool>,
    require_rt: Option<bool>,
    cpu_dma_latency_us: Option<i64>,
    deadline_fraction: Option<f64>,
    escalate_after: Option<u32>,
    escalation: Option<EscalationAction>,
    phase_us: Option<u64>,
    inject_overrun_every: Option<u64>,
    overrun_windows: Option<Vec<OverrunWindow>>,
}

impl ProcessRealtimeKeys {
    fn over(self, base: ProcessRealtime) -> ProcessRealtime {
        ProcessRealtime {
            priority: self.priority.unwrap_or(base.priority),
            cpu: self.cpu.unwrap_or(base.cpu),
            lock_memory: self.lock_memory.unwrap_or(base.lock_memory),
            require_rt: self.require_rt.unwrap_or(base.require_rt),
            cpu_dma_latency_us: self.cpu_dma_latency_us.unwrap_or(base.cpu_dma_latency_us),
            deadline_fraction: self.deadline_fraction.unwrap_or(base.deadline_fraction),
            escalate_after: self.escalate_after.unwrap_or(base.escalate_after),
            escalation: self.escalation.unwrap_or(base.escalation),
            phase_us: self.phase_us.unwrap_or(base.phase_us),
            inject_overrun_every: self
                .inject_overrun_every
                .unwrap_or(base.inject_overrun_every),
            overrun_windows: self.overrun_windows.unwrap_or(base.overrun_windows),
        }
    }
}

/// `#[serde(deserialize_with)]` for a `[realtime.controller]` table.
pub fn controller_table<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<ProcessRealtime, D::Error> {
    ProcessRealtimeKeys::deserialize(d).map(|k| k.over(ProcessRealtime::controller()))
}

/// `#[serde(deserialize_with)]` for a `[realtime.sensors]` table.
pub fn sensors_table<'de, D: serde::Deserializer<'de>>(d: D) -> Result<ProcessRealtime, D::Error> {
    ProcessRealtimeKeys::deserialize(d).map(|k| k.over(ProcessRealtime::sensors()))
}

/// `#[serde(deserialize_with)]` for a `[realtime.plant]` table.
pub fn plant_table<'de, D: serde::Deserializer<'de>>(d: D) -> Result<ProcessRealtime, D::Error> {
    ProcessRealtimeKeys::deserialize(d).map(|k| k.over(ProcessRealtime::plant()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_todays_run_and_valid() {
        for (p, prio, phase) in [
            (ProcessRealtime::controller(), 80, 600),
            (ProcessRealtime::sensors(), 75, 300),
            (ProcessRealtime::plant(), 70, 0),
        ] {
            assert_eq!((p.priority, p.phase_us), (prio, phase));
            assert!(p.validate("realtime.x", 2).is_ok());
            assert_eq!(p.rt_config().priority, Some(prio));
        }
        assert_eq!(CpuPin::LAST.resolve(2), Some(1));
        assert_eq!(CpuPin::NONE.resolve(2), None);
        assert_eq!(CpuPin::Cpu(0).resolve(2), Some(0));
    }

    #[test]
    fn toml_form_round_trips_and_refuses_unknown_keys() {
        #[derive(Deserialize, Serialize)]
        struct T {
            p: ProcessRealtime,
        }
        let t: T = toml::from_str(
            "[p]\npriority = 0\ncpu = \"none\"\noverrun_windows = [{ start_s = 1, len_s = 2 }]\n",
        )
        .expect("parses");
        assert_eq!(t.p.priority, 0);
        assert_eq!(t.p.cpu, CpuPin::NONE);
        assert_eq!(t.p.rt_config().priority, None);
        assert_eq!(t.p.overrun_windows[0].overshoot_ms, 0.0);
        let back: T = toml::from_str(&toml::to_string(&t).expect("writes")).expect("reads");
        assert_eq!(back.p, t.p);
        let t: T = toml::from_str("[p]\ncpu = 1\n").expect("parses");
        assert_eq!(t.p.cpu, CpuPin::Cpu(1));
        assert!(toml::from_str::<T>("[p]\nprio = 1\n").is_err());
        assert!(toml::from_str::<T>("[p]\ncpu = \"first\"\n").is_err());
    }

    #[test]
    fn a_partial_table_keeps_its_own_process_defaults() {
        #[derive(Deserialize)]
        struct T {
            #[serde(deserialize_with = "plant_table")]
            plant: ProcessRealtime,
            #[serde(deserialize_with = "sensors_table")]
            sensors: ProcessRealtime,
        }
        let t: T = toml::from_str("[plant]\ncpu = 0\n[sensors]\npriority = 60\n").expect("parses");
        assert_eq!(
            t.plant,
            ProcessRealtime {
                cpu: CpuPin::Cpu(0),
                ..ProcessRealtime::plant()
            }
        );
        assert_eq!((t.sensors.priority, t.sensors.phase_us), (60, 300));
        assert!(toml::from_str::<T>("[plant]\nprio = 1\n[sensors]\n").is_err());
    }

    #[test]
    fn bad_values_name_section_key_value_and_range() {
        let bad = |p: ProcessRealtime| p.validate("realtime.plant", 2).expect_err("refused");
        let e = bad(ProcessRealtime {
            priority: 120,
            ..ProcessRealtime::plant()
        });
        assert_eq!(
            (e.field.as_str(), e.value.as_str()),
            ("realtime.plant.priority", "120")
        );
        let e = bad(ProcessRealtime {
            cpu: CpuPin::Cpu(2),
            ..ProcessRealtime::plant()
        });
        assert!(e.allowed.contains("0..=1"), "{}", e.allowed);
        let e = bad(ProcessRealtime {
            deadline_fraction: 2.0,
            ..ProcessRealtime::plant()
        });
        assert_eq!(e.field, "realtime.plant.deadline_fraction");
        let e = bad(ProcessRealtime {
            escalate_after: 0,
            ..ProcessRealtime::plant()
        });
        assert_eq!(e.field, "realtime.plant.escalate_after");
        let e = bad(ProcessRealtime {
            priority: 0,
            require_rt: true,
            ..ProcessRealtime::plant()
        });
        assert_eq!(e.field, "realtime.plant.require_rt");
        let e = bad(ProcessRealtime {
            overrun_windows: vec![OverrunWindow {
                start_s: 1.0,
                len_s: 0.0,
                overshoot_ms: 0.0,
            }],
            ..ProcessRealtime::plant()
        });
        assert_eq!(e.field, "realtime.plant.overrun_windows[0].len_s");
        let e = bad(ProcessRealtime {
            overrun_windows: vec![
                OverrunWindow {
                    start_s: 1.0,
                    len_s: 1.0,
                    overshoot_ms: 0.0,
                };
                9
            ],
            ..ProcessRealtime::plant()
        });
        assert_eq!(e.field, "realtime.plant.overrun_windows");
    }

    #[test]
    fn the_command_line_window_form_parses_and_refuses() {
        let w = OverrunWindow::parse("10+2+5").expect("parses");
        assert_eq!((w.start_s, w.len_s, w.overshoot_ms), (10.0, 2.0, 5.0));
        for bad in ["10+2", "a+1+1", "1+0+1", "1+61+1", "-1+1+1", "1+1+1001"] {
            assert!(OverrunWindow::parse(bad).is_err(), "{bad}");
        }
    }
}
