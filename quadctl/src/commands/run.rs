//! `quadctl run`: real-time mode. Spawns `plant-sim`, `sensors` and `rt-controller` as
//! processes over iceoryx2, supervises them, records the telemetry and writes summary.json
//! (as `quadctl sim`), timing.json and timeseries.csv.

use anyhow::Result;
use clap::Args;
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
    /// Sensor profile; default: the scenario's.
    #[arg(long, value_enum)]
    pub sensors: Option<sensors::SensorProfile>,
    /// Control law.
    #[arg(long, value_enum, default_value_t = super::ControllerArg::Adrc)]
    pub controller: super::ControllerArg,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    #[command(flatten)]
    pub rt: super::rt_flags::RtFlags,
    /// Show a progress bar.
    #[arg(long)]
    pub progress: bool,
    /// Directory of plant-sim, sensors and rt-controller; default: next to quadctl.
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Parent of the run's private iceoryx2 root; default per user:
    /// /tmp/quadctl-<uid>.
    #[arg(long)]
    pub ipc_base: Option<PathBuf>,
}

pub fn run(a: RunArgs) -> Result<()> {
    let mut scenario = super::load_scenario(&a.scenario)?;
    if let Some(p) = a.sensors {
        scenario.sensors.profile = p;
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
    o.controller = a.controller.into();
    a.rt.apply(o.rt_mut())?;
    o.record_dir = a.rt.record_dir.clone();
    o.progress = a.progress;
    o.bin_dir = a.bin_dir;
    if let Some(b) = a.ipc_base {
        o.ipc_base = b;
    }
    let outcome = realtime::run(&o)?;
    print!("{}", outcome.table);
    println!("wrote {}", outcome.out_dir.display());
    if let Some(sig) = outcome.interrupted_by {
        eprintln!("stopped by signal {sig}; the data recorded up to then is on disk");
        std::process::exit(128 + sig);
    }
    Ok(())
}
