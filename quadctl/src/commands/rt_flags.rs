//! The real-time flags `quadctl run` and `quadctl soak` share. Each overrides one key of the
//! scenario's `[realtime]` section (unset: the scenario's value, or its default); the effective
//! section is written into the run directory, where the processes read it.

use anyhow::{bail, Result};
use clap::Args;
use plant_sim::command::StaleAction;
use rt_runtime::{CpuPin, EscalationAction, TriggerMode};
use scenario::RealtimeSection;

#[derive(Args, Debug, Clone, Default)]
pub struct RtFlags {
    /// SCHED_FIFO priority of the controller (sensors 5 and the plant 10 below it)
    /// [scenario: realtime.<process>.priority; default 80].
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub priority: Option<u8>,
    /// Run every process SCHED_OTHER without memory locking.
    #[arg(long)]
    pub no_rt: bool,
    /// Pin the three processes to this CPU [default: the last CPU online].
    #[arg(long, conflicts_with = "no_pin")]
    pub cpu: Option<usize>,
    /// Leave the processes unpinned.
    #[arg(long)]
    pub no_pin: bool,
    /// Fail (exit 2) when a process is not granted SCHED_FIFO / mlockall / pinning.
    #[arg(long)]
    pub require_rt: bool,
    /// Every N-th controller cycle overruns on purpose (0 = never).
    #[arg(long)]
    pub inject_overrun_every: Option<u64>,
    /// Consecutive controller deadline misses that escalate [default 3].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub escalate_after: Option<u32>,
    /// What a controller escalation does [default: failsafe].
    #[arg(long, value_enum)]
    pub escalation: Option<EscalationAction>,
    /// The controller's deadline as a share of its period [default 0.5].
    #[arg(long)]
    pub deadline_fraction: Option<f64>,
    /// Restarts allowed per crashed process (0 = never restart) [default 3].
    #[arg(long)]
    pub max_restarts: Option<u32>,
    /// Delay before a crashed process is restarted (ms) [default 0].
    #[arg(long)]
    pub restart_delay_ms: Option<u64>,
    /// The plant treats a motor command older than this as stale (ms) [default 50].
    #[arg(long)]
    pub stale_command_ms: Option<f64>,
    /// What the plant does with a stale command [run: cut; soak: hover].
    #[arg(long, value_enum)]
    pub stale_action: Option<StaleAction>,
    /// What starts the controller's and the sensors' cycles: the input's arrival (`data`: the
    /// controller runs on the IMU sample, the sensors on the true state) or the period boundary
    /// plus a fixed phase (`time`) [default: data].
    #[arg(long, value_enum)]
    pub trigger: Option<TriggerMode>,
    /// How long after its boundary the controller waits for an IMU sample before it runs
    /// without it (µs) [scenario: realtime.imu_grace_us; default 2500]. On the controller side
    /// of a split run, add the link's one-way delay to it yourself (docs/hil.md); the join
    /// warns when the link looks slower than the grace allows.
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..1_000_000))]
    pub imu_grace_us: Option<u64>,
    /// Time between starting the processes and the shared start instant (s) [default 1].
    #[arg(long)]
    pub startup_margin: Option<f64>,
    /// Directory of the flight record `run.mcap` [default: the run directory]: a disk of its
    /// own, so a record that fills it never costs the run's reports.
    #[arg(long, value_name = "DIR")]
    pub record_dir: Option<std::path::PathBuf>,
}

impl RtFlags {
    /// Applies the given flags to `rt`, refusing bad values by flag name.
    pub fn apply(&self, rt: &mut RealtimeSection) -> Result<()> {
        if self.require_rt && self.no_rt {
            bail!("--require-rt and --no-rt contradict each other");
        }
        if let Some(p) = self.priority {
            rt.with_priority(p);
        }
        if self.no_rt {
            rt.without_rt();
        }
        if self.require_rt {
            for p in [&mut rt.controller, &mut rt.sensors, &mut rt.plant] {
                p.require_rt = true;
            }
        }
        if self.no_pin {
            rt.pin_all(CpuPin::NONE);
        } else if let Some(c) = self.cpu {
            rt.pin_all(CpuPin::Cpu(c));
        }
        let c = &mut rt.controller;
        set(&mut c.inject_overrun_every, self.inject_overrun_every);
        set(&mut c.escalate_after, self.escalate_after);
        set(&mut c.escalation, self.escalation);
        if let Some(f) = self.deadline_fraction {
            if !(f.is_finite() && f > 0.0 && f <= 1.0) {
                bail!("--deadline-fraction = {f}: out of range (allowed: 0 < value <= 1)");
            }
            c.deadline_fraction = f;
        }
        set(&mut rt.max_restarts, self.max_restarts);
        if let Some(ms) = self.restart_delay_ms {
            if ms > 60_000 {
                bail!("--restart-delay-ms = {ms}: out of range (allowed: 0..=60000)");
            }
            rt.restart_delay_ms = ms;
        }
        let mut stale = rt.stale_command.unwrap_or_default();
        if let Some(s) = self.stale_command_ms {
            if !(s.is_finite() && s > 0.0 && s <= 10_000.0) {
                bail!("--stale-command-ms = {s}: out of range (allowed: 0 < value <= 10000)");
            }
            stale.after_ms = s;
        }
        set(&mut stale.action, self.stale_action);
        if rt.stale_command.is_some()
            || self.stale_command_ms.is_some()
            || self.stale_action.is_some()
        {
            rt.stale_command = Some(stale);
        }
        set(&mut rt.trigger, self.trigger);
        set(&mut rt.imu_grace_us, self.imu_grace_us);
        if let Some(m) = self.startup_margin {
            if !(m.is_finite() && (0.05..=60.0).contains(&m)) {
                bail!("--startup-margin = {m}: out of range (allowed: 0.05..=60 s)");
            }
            rt.startup_margin_s = m;
        }
        Ok(())
    }
}

fn set<T>(key: &mut T, flag: Option<T>) {
    if let Some(v) = flag {
        *key = v;
    }
}
