//! Real-time mode (`quadctl run`): the supervisor that spawns `plant-sim`, `sensors` and
//! `rt-controller` with one shared CLOCK_MONOTONIC start instant and a run of their own
//! (id, prefix, private iceoryx2 root), supervises and restarts them, records their
//! telemetry, and writes `summary.json` (as `quadctl sim`) and `timing.json` at the end, also
//! when stopped by SIGINT/SIGTERM.
//!
//! The supervisor runs SCHED_OTHER. It is the only process that cleans up dead iceoryx2 nodes
//! (a file-system scan: never in an RT loop).

pub mod recorder;
pub mod setup;
pub mod supervisor;
pub mod timing;
pub mod versus;

pub use supervisor::{run, run_with, ChildView, HookAction, RunOutcome, SuperviseHook};

use anyhow::{bail, Result};
use control_core::controller::ControllerKind;
use scenario::Scenario;
use std::path::PathBuf;

/// What `quadctl run` was asked to do. `validate` refuses bad values naming the option.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The effective scenario (overrides applied).
    pub scenario: Scenario,
    pub out_dir: PathBuf,
    pub controller: ControllerKind,
    /// SCHED_FIFO priority of the controller (sensors get 5 less, the plant 10 less, at least
    /// 1); None = SCHED_OTHER and no memory lock for every process.
    pub priority: Option<u8>,
    /// CPU the three processes are pinned to (one CPU: a host stall then delays producers
    /// and consumer alike instead of starving the controller of data); None = unpinned.
    pub cpu: Option<usize>,
    pub require_rt: bool,
    pub inject_overrun_every: u64,
    /// Controller overruns while the scenario time is in START+LEN (s), each cycle ending MS
    /// ms past the next boundary (0 = a tenth of the period): (START, LEN, MS), at most 8.
    pub overrun_windows: Vec<(f64, f64, f64)>,
    pub escalate_after: u32,
    /// `warn` or `failsafe`.
    pub escalation: String,
    pub deadline_fraction: f64,
    /// Restarts allowed per child (0 = never restart).
    pub max_restarts: u32,
    /// Delay before a crashed child is restarted (ms).
    pub restart_delay_ms: u64,
    pub stale_command_ms: f64,
    /// `cut`, `hold` or `hover`.
    pub stale_action: String,
    /// What starts the controller's and the sensors' cycles.
    pub trigger: rt_runtime::TriggerMode,
    pub progress: bool,
    /// Where the three binaries are; default: next to `quadctl`.
    pub bin_dir: Option<PathBuf>,
    pub ipc_base: PathBuf,
    /// Time from spawning the children to the start instant (s).
    pub startup_margin_s: f64,
}

impl RunOptions {
    pub fn new(scenario: Scenario) -> Self {
        let out_dir = PathBuf::from("runs").join(&scenario.name);
        Self {
            scenario,
            out_dir,
            controller: ControllerKind::Adrc,
            priority: Some(80),
            cpu: Some(rt_runtime::config::online_cpus().saturating_sub(1)),
            require_rt: false,
            inject_overrun_every: 0,
            overrun_windows: Vec::new(),
            escalate_after: 3,
            escalation: "failsafe".into(),
            deadline_fraction: 0.5,
            max_restarts: 3,
            restart_delay_ms: 200,
            stale_command_ms: 50.0,
            stale_action: "cut".into(),
            trigger: rt_runtime::TriggerMode::Data,
            progress: false,
            bin_dir: None,
            ipc_base: PathBuf::from(setup::DEFAULT_IPC_BASE),
            startup_margin_s: 1.0,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let d = self.scenario.duration_s;
        if !(d.is_finite() && d > 0.0 && d <= 1e6) {
            bail!("--duration = {d}: out of range (allowed: 0 < duration <= 1000000 s)");
        }
        if let Some(p) = self.priority {
            if !(1..=99).contains(&p) {
                bail!("--priority = {p}: out of range (allowed: 1..=99)");
            }
        }
        if let Some(c) = self.cpu {
            let n = rt_runtime::config::online_cpus();
            if c >= n {
                bail!("--cpu = {c}: no such CPU online (allowed: 0..={})", n - 1);
            }
        }
        if self.overrun_windows.len() > rt_runtime::overrun::MAX_WINDOWS {
            bail!(
                "overrun windows: {} given (allowed: at most {})",
                self.overrun_windows.len(),
                rt_runtime::overrun::MAX_WINDOWS
            );
        }
        for (a, l, ms) in &self.overrun_windows {
            rt_runtime::process::parse_overrun_window(&format!("{a}+{l}+{ms}"))
                .map_err(anyhow::Error::msg)?;
        }
        if self.escalate_after == 0 {
            bail!("--escalate-after = 0: out of range (allowed: >= 1)");
        }
        if !matches!(self.escalation.as_str(), "warn" | "failsafe") {
            bail!(
                "--escalation = {}: unknown (allowed: warn, failsafe)",
                self.escalation
            );
        }
        let f = self.deadline_fraction;
        if !(f.is_finite() && f > 0.0 && f <= 1.0) {
            bail!("--deadline-fraction = {f}: out of range (allowed: 0 < value <= 1)");
        }
        let s = self.stale_command_ms;
        if !(s.is_finite() && s > 0.0 && s <= 10_000.0) {
            bail!("--stale-command-ms = {s}: out of range (allowed: 0 < value <= 10000)");
        }
        if !matches!(self.stale_action.as_str(), "cut" | "hold" | "hover") {
            bail!(
                "--stale-action = {}: unknown (allowed: cut, hold, hover)",
                self.stale_action
            );
        }
        if self.restart_delay_ms > 60_000 {
            bail!(
                "--restart-delay-ms = {}: out of range (allowed: 0..=60000)",
                self.restart_delay_ms
            );
        }
        let m = self.startup_margin_s;
        if !(m.is_finite() && (0.05..=60.0).contains(&m)) {
            bail!("--startup-margin = {m}: out of range (allowed: 0.05..=60 s)");
        }
        if !self.ipc_base.is_absolute() {
            bail!(
                "--ipc-base = {}: must be an absolute path",
                self.ipc_base.display()
            );
        }
        self.scenario.validate()?;
        Ok(())
    }
}
