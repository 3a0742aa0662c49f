//! `rt-controller`: the controller process of real-time mode, an adapter between the
//! runtime's process shell and [`ControllerProcess`]: it reads the configuration the
//! supervisor wrote, builds the task and its ports, and hands them to the shell's loop.

use clap::Parser;
use rt_controller::node::ControllerNode;
use rt_controller::process::ControllerProcess;
use rt_controller::task::{ControllerTask, ControllerTaskConfig};
use rt_runtime::process::{exit, ChildArgs};
use rt_runtime::shell::{self, Pacing, Process};
use rt_runtime::TriggerMode;
use std::path::PathBuf;

const NAME: &str = "rt-controller";

#[derive(Parser)]
#[command(
    name = "rt-controller",
    about = "Real-time controller process (started by quadctl run)"
)]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
    /// Controller configuration written by the supervisor (JSON).
    #[arg(long)]
    config: PathBuf,
    /// What starts a cycle: the IMU sample's arrival (`data`) or the period boundary (`time`).
    #[arg(long, value_enum, default_value_t = TriggerMode::Data)]
    trigger: TriggerMode,
    /// Time-triggered: offset of the cycle boundaries after the plant's (µs); the sensors
    /// have published by then.
    #[arg(long, default_value_t = rt_controller::node::DEFAULT_PHASE_US)]
    phase_us: u64,
    /// Time-triggered: a cycle whose sample is late waits for it up to this long after its
    /// start (µs). Data-triggered, a cycle runs without its sample `phase + grace` after the
    /// sample's boundary: the instant a time-triggered cycle gives up on it, so a missing
    /// sample trips the stale reaction at the same moment in both modes.
    #[arg(long, default_value_t = 2500)]
    grace_us: u64,
}

fn main() {
    std::process::exit(run().unwrap_or_else(|code| code));
}

fn run() -> Result<i32, i32> {
    let started = shell::start::<Args>(NAME, |a| &a.child)?;
    let (args, c) = (&started.args, &started.args.child);
    let cfg: ControllerTaskConfig = std::fs::read(&args.config)
        .map_err(|e| e.to_string())
        .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()))
        .map_err(|e| {
            shell::fail(NAME, exit::CONFIG)(format!("config {}: {e}", args.config.display()))
        })?;
    let task = ControllerTask::new(cfg, c.run_id, c.start_ns, c.instance > 0)
        .map_err(shell::fail(NAME, exit::CONFIG))?;
    let process = Process::join(NAME, msgs::ProcessKind::Controller, c, &started.stop)?;
    let mut ports = ControllerNode::new(&process.node, process.env.names(), c.run_id)
        .map_err(process.fail(exit::IPC))?;
    let (phase_us, grace_us) = match args.trigger {
        TriggerMode::Time => (args.phase_us, args.grace_us),
        TriggerMode::Data => (args.phase_us + args.grace_us, 0),
    };
    ports.grace_ns = grace_us * 1_000;
    let pacing = Pacing {
        period_ns: task.period_ns(),
        phase_ns: phase_us * 1_000,
        trigger: args.trigger,
    };
    let mut controller =
        ControllerProcess::new(ports, task, args.trigger).map_err(process.fail(exit::CONFIG))?;
    Ok(process.run(pacing, &mut controller))
}
