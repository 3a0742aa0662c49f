//! `quadctl run`: real-time mode. Spawns `plant-sim`, `sensors` and `rt-controller` as
//! processes over iceoryx2, supervises them, records the telemetry and writes summary.json
//! (as `quadctl sim`), timing.json and timeseries.csv.

use anyhow::{bail, Result};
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
    /// Control law; default adrc.
    #[arg(long, value_enum)]
    pub controller: Option<super::ControllerArg>,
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
    /// Run one side of a run split across two hosts over Zenoh (docs/hil.md): `plant`
    /// (plant-sim + sensors; it hosts the run: scenario, controller, seed) or `controller`
    /// (rt-controller; it joins the plant side's run). Default: every process on this host.
    #[arg(long, value_enum)]
    pub role: Option<RoleArg>,
    /// Zenoh endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(long, requires = "role")]
    pub listen: Vec<String>,
    /// Zenoh endpoint of the other side (repeatable), e.g. tcp/192.168.1.20:7447.
    #[arg(long, requires = "role")]
    pub connect: Vec<String>,
    /// The vehicle's id on the network: quad/<vehicle>/<topic>.
    #[arg(long, default_value = "v0", requires = "role")]
    pub vehicle: String,
    /// Fly a fleet: N vehicles, each its own plant, sensors and controller; vehicle i is v<i>
    /// with seed + i in <out>/v<i>/, and fleet.json lists each. With --role, vehicle i's link
    /// is the endpoints' port + i (both sides give the same --vehicles).
    #[arg(long, conflicts_with = "vehicle")]
    pub vehicles: Option<usize>,
    /// How long one side waits for the other before the run starts (s).
    #[arg(long, default_value_t = 120.0, requires = "role")]
    pub join_timeout: f64,
    /// Both sides run on this host (one clock): stamps cross unmapped.
    #[arg(long, requires = "role")]
    pub same_clock: bool,
    /// Plant side: run this host's clock free instead of steering it onto the controller's
    /// rate (a diagnostic; over a long run the samples then slide off the controller's
    /// boundaries by the two crystals' rate difference, docs/hil.md).
    #[arg(long, requires = "role")]
    pub free_run_clock: bool,
    /// SCHED_FIFO priority of the bridge and of every thread it starts, below the run's
    /// loops (controller 80, sensors 75, plant 70) and above ordinary load; 0 runs it at
    /// normal priority (a comparison: docs/hil.md).
    #[arg(long, requires = "role", default_value_t = realtime::BRIDGE_PRIORITY,
          value_parser = clap::value_parser!(u8).range(0..=99))]
    pub bridge_priority: u8,
    /// The run's TLS credentials, for tls/ and quic/ endpoints: mutual TLS and access control. The plant
    /// side creates them on first use; the controller host needs ca.pem, controller.pem and
    /// controller.key from there (docs/hil.md) [default: ~/.config/quadctl/hil].
    #[arg(long, requires = "role", value_name = "DIR")]
    pub credentials: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RoleArg {
    Plant,
    Controller,
}

pub fn run(a: RunArgs) -> Result<()> {
    if a.free_run_clock && a.role != Some(RoleArg::Plant) {
        bail!("--free-run-clock: only the plant side steers its clock (`--role plant`)");
    }
    if a.role == Some(RoleArg::Controller) {
        // The plant side hosts the run: what it flies is decided there.
        for (flag, given) in [
            ("--scenario", a.scenario.is_some()),
            ("--duration", a.duration.is_some()),
            ("--sensors", a.sensors.is_some()),
            ("--controller", a.controller.is_some()),
            ("--seed", a.seed.is_some()),
        ] {
            if given {
                bail!("{flag}: set on the plant side (`--role plant`); the controller side runs the plant side's run");
            }
        }
    }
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
    o.controller = a.controller.unwrap_or(super::ControllerArg::Adrc).into();
    o.split = a.role.map(|r| realtime::Split {
        role: match r {
            RoleArg::Plant => bridge::role::Role::Plant,
            RoleArg::Controller => bridge::role::Role::Controller,
        },
        vehicle: a.vehicle.clone(),
        listen: a.listen.clone(),
        connect: a.connect.clone(),
        join_timeout_s: a.join_timeout,
        same_clock: a.same_clock,
        free_run_clock: a.free_run_clock,
        bridge_priority: a.bridge_priority,
        credentials: a.credentials.clone(),
    });
    a.rt.apply(o.rt_mut())?;
    o.record_dir = a.rt.record_dir.clone();
    o.progress = a.progress;
    o.bin_dir = a.bin_dir;
    if let Some(b) = a.ipc_base {
        o.ipc_base = b;
    }
    if let Some(n) = a.vehicles {
        return fleet(&o, n);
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

/// `--vehicles N`: the fleet's table, each failed vehicle's error, and a failure if any.
fn fleet(o: &RunOptions, n: usize) -> Result<()> {
    let f = realtime::fleet::run_fleet(o, n)?;
    print!("{}", f.table);
    println!("wrote {}", f.out_dir.display());
    if let Some(sig) = f.interrupted_by {
        eprintln!("stopped by signal {sig}; the data recorded up to then is on disk");
        std::process::exit(128 + sig);
    }
    if f.failed() > 0 {
        bail!("{} of {n} vehicles failed (fleet.json has why)", f.failed());
    }
    Ok(())
}
