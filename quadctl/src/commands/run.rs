//! `quadctl run`: real-time mode. Spawns `plant-sim`, `sensors` and `rt-controller` as
//! processes over iceoryx2, supervises them, records the telemetry and writes summary.json
//! (as `quadctl sim`), timing.json and timeseries.csv.

use anyhow::{bail, Result};
use clap::Args;
use control_core::controller::ControllerKind;
use quadctl::realtime::{self, RunOptions};
use std::path::PathBuf;

/// Real-time run (wall-clock time, three processes, SCHED_FIFO controller): writes
/// summary.json, timing.json and timeseries.csv to runs/<scenario name>.
#[derive(Args)]
pub struct RunArgs {
    /// Scenario TOML; default: the paper scenario embedded in the binary.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Output directory; default runs/<scenario name>.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Scenario duration override (s).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Sensor profile: `truth`, `paper` or `realistic`; default: the scenario's.
    #[arg(long, value_parser = ["truth", "paper", "realistic"])]
    pub sensors: Option<String>,
    /// Control law.
    #[arg(long, default_value = "adrc", value_parser = ["adrc", "fl"])]
    pub controller: String,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// SCHED_FIFO priority of the controller (sensors 5 and the plant 10 below it).
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub priority: u8,
    /// Run every process SCHED_OTHER without memory locking.
    #[arg(long)]
    pub no_rt: bool,
    /// Pin the three processes to this CPU; default: the last CPU online.
    #[arg(long, conflicts_with = "no_pin")]
    pub cpu: Option<usize>,
    /// Leave the processes unpinned.
    #[arg(long)]
    pub no_pin: bool,
    /// Fail (exit 2) when a process is not granted SCHED_FIFO / mlockall / pinning.
    #[arg(long)]
    pub require_rt: bool,
    /// Every N-th controller cycle overruns on purpose (0 = never).
    #[arg(long, default_value_t = 0)]
    pub inject_overrun_every: u64,
    /// Consecutive deadline misses that escalate.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    pub escalate_after: u32,
    /// What an escalation does.
    #[arg(long, default_value = "failsafe", value_parser = ["warn", "failsafe"])]
    pub escalation: String,
    /// Deadline as a share of the control period.
    #[arg(long, default_value_t = 0.5)]
    pub deadline_fraction: f64,
    /// Restarts allowed per crashed child (0 = never restart).
    #[arg(long, default_value_t = 3)]
    pub max_restarts: u32,
    /// Delay before a crashed child is restarted (ms).
    #[arg(long, default_value_t = 200)]
    pub restart_delay_ms: u64,
    /// The plant treats a motor command older than this as stale (ms).
    #[arg(long, default_value_t = 50.0)]
    pub stale_command_ms: f64,
    /// What the plant does with a stale command.
    #[arg(long, default_value = "cut", value_parser = ["cut", "hold", "hover"])]
    pub stale_action: String,
    /// What starts the controller's and the sensors' cycles: the input's arrival (`data`: the
    /// controller runs on the IMU sample, the sensors on the true state) or the period boundary
    /// plus a fixed phase (`time`).
    #[arg(long, value_enum, default_value_t = rt_runtime::TriggerMode::Data)]
    pub trigger: rt_runtime::TriggerMode,
    /// Show a progress bar.
    #[arg(long)]
    pub progress: bool,
    /// Directory of plant-sim, sensors and rt-controller; default: next to quadctl.
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Parent of the run's private iceoryx2 root.
    #[arg(long, default_value = realtime::setup::DEFAULT_IPC_BASE)]
    pub ipc_base: PathBuf,
    /// Time between starting the processes and the shared start instant (s).
    #[arg(long, default_value_t = 1.0)]
    pub startup_margin: f64,
}

pub fn run(a: RunArgs) -> Result<()> {
    let mut scenario = super::load_scenario(&a.scenario)?;
    if let Some(p) = &a.sensors {
        scenario.sensors.profile = sensors::SensorProfile::parse(p)
            .ok_or_else(|| anyhow::anyhow!("--sensors = {p}: allowed: truth, paper, realistic"))?;
    }
    if let Some(seed) = a.seed {
        scenario.seed = seed;
    }
    if let Some(d) = a.duration {
        scenario.duration_s = d;
    }
    let mut o = RunOptions::new(scenario);
    if let Some(out) = a.out {
        o.out_dir = out;
    }
    o.controller = match a.controller.as_str() {
        "fl" => ControllerKind::Fl,
        "adrc" => ControllerKind::Adrc,
        other => bail!("--controller = {other}: allowed: adrc, fl"),
    };
    o.priority = (!a.no_rt).then_some(a.priority);
    if a.no_pin {
        o.cpu = None;
    } else if let Some(c) = a.cpu {
        o.cpu = Some(c);
    }
    o.require_rt = a.require_rt;
    if a.require_rt && a.no_rt {
        bail!("--require-rt and --no-rt contradict each other");
    }
    o.inject_overrun_every = a.inject_overrun_every;
    o.escalate_after = a.escalate_after;
    o.escalation = a.escalation;
    o.deadline_fraction = a.deadline_fraction;
    o.max_restarts = a.max_restarts;
    o.restart_delay_ms = a.restart_delay_ms;
    o.stale_command_ms = a.stale_command_ms;
    o.stale_action = a.stale_action;
    o.trigger = a.trigger;
    o.progress = a.progress;
    o.bin_dir = a.bin_dir;
    o.ipc_base = a.ipc_base;
    o.startup_margin_s = a.startup_margin;
    let outcome = realtime::run(&o)?;
    print!("{}", outcome.table);
    println!("wrote {}", outcome.out_dir.display());
    if let Some(sig) = outcome.interrupted_by {
        eprintln!("stopped by signal {sig}; the data recorded up to then is on disk");
        std::process::exit(128 + sig);
    }
    Ok(())
}
