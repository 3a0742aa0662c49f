//! `rt-controller`: the controller process of real-time mode, an adapter between the
//! runtime's process shell and [`ControllerProcess`]: it reads the task configuration and its
//! `[realtime]` keys the supervisor wrote, builds the task and its ports, and hands them to
//! the shell's loop.

use clap::Parser;
use rt_controller::node::ControllerNode;
use rt_controller::process::ControllerProcess;
use rt_controller::realtime::ControllerRealtime;
use rt_controller::task::{ControllerTask, ControllerTaskConfig};
use rt_runtime::process::{exit, ChildArgs};
use rt_runtime::shell::{self, Process};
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
    /// Controller task configuration written by the supervisor (JSON).
    #[arg(long)]
    config: PathBuf,
}

fn main() {
    std::process::exit(run().unwrap_or_else(|code| code));
}

fn run() -> Result<i32, i32> {
    let started = shell::start::<Args>(NAME, |a| &a.child)?;
    let (args, c) = (&started.args, &started.args.child);
    let config_error = shell::fail(NAME, exit::CONFIG);
    let cfg: ControllerTaskConfig = std::fs::read(&args.config)
        .map_err(|e| e.to_string())
        .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()))
        .map_err(|e| config_error(format!("config {}: {e}", args.config.display())))?;
    let rt = ControllerRealtime::from_scenario_toml(&c.read_scenario(NAME)?)
        .map_err(|e| config_error(format!("scenario {}: {e}", c.scenario.display())))?;
    let task = ControllerTask::new(cfg, c.run_id, c.start_ns, c.instance > 0)
        .map_err(|e| config_error(e.to_string()))?;
    let process = Process::join(
        NAME,
        msgs::ProcessKind::Controller,
        c,
        &rt.controller,
        &started.stop,
    )?;
    let mut ports = ControllerNode::new(&process.node, process.env.names(), c.run_id)
        .map_err(process.fail(exit::IPC))?;
    let (pacing, grace_ns) = rt.pacing(task.period_ns());
    ports.grace_ns = grace_ns;
    let mut controller =
        ControllerProcess::new(ports, task, rt.trigger).map_err(process.fail(exit::CONFIG))?;
    Ok(process.run(pacing, &mut controller))
}
