//! `rt-controller`: the controller process of real-time mode, an adapter between the
//! runtime's process shell and [`ControllerProcess`]: it reads the task configuration and its
//! `[realtime]` keys the supervisor wrote, builds the task and its ports, and hands them to
//! the shell's loop.

use clap::Parser;
use msgs::CycleStart;
use rt_controller::checkpoint_store::CheckpointStore;
use rt_controller::node::ControllerNode;
use rt_controller::process::ControllerProcess;
use rt_controller::realtime::ControllerRealtime;
use rt_controller::task::{ControllerTask, ControllerTaskConfig};
use rt_runtime::now_ns;
use rt_runtime::process::{exit, ChildArgs};
use rt_runtime::shell::{self, Process};
use std::path::{Path, PathBuf};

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
    let t0 = now_ns();
    let ms = |from: u64| now_ns().saturating_sub(from) as f64 * 1e-6;
    let started = shell::start::<Args>(NAME, |a| &a.child)?;
    let (args, c) = (&started.args, &started.args.child);
    let config_error = shell::fail(NAME, exit::CONFIG);
    let cfg: ControllerTaskConfig = std::fs::read(&args.config)
        .map_err(|e| e.to_string())
        .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()))
        .map_err(|e| config_error(format!("config {}: {e}", args.config.display())))?;
    let rt = ControllerRealtime::from_scenario_toml(&c.read_scenario(NAME)?)
        .map_err(|e| config_error(format!("scenario {}: {e}", c.scenario.display())))?;
    let task = ControllerTask::new(cfg.clone(), c.run_id, c.start_ns, c.instance > 0)
        .map_err(|e| config_error(e.to_string()))?;
    let t_task = ms(t0);
    let process = Process::join(
        NAME,
        msgs::ProcessKind::Controller,
        c,
        &rt.controller,
        &started.stop,
    )?;
    let mut ports = ControllerNode::new(&process.node, process.env.names(), c.run_id)
        .map_err(process.fail(exit::IPC))?;
    let t_ports = ms(t0);
    let (pacing, grace_ns) = rt.pacing(task.period_ns());
    ports.grace_ns = grace_ns;
    ports.set_record_identity(c.instance.min(u32::MAX as u64) as u32, c.start_ns);
    let path =
        Path::new(msgs::runenv::SHM_DIR).join(format!("{}checkpoint", process.env.file_prefix()));
    let store = CheckpointStore::open(&path)
        .map_err(|e| format!("checkpoint store {}: {e}", path.display()))
        .map_err(process.fail(exit::IPC))?;
    // A restarted instance resumes the dead one's newest checkpoint, checked against a fresh
    // IMU sample (waited for up to three periods; it stays drained for the first cycle).
    // Its first cycle's record says how, so a replay resumes the same checkpoint at the same
    // instant.
    let (task, start) = if c.instance == 0 {
        (task, "first instance".to_string())
    } else {
        ports.set_record_start(CycleStart::Cold, None);
        match store.newest() {
            None => (task, "cold start: no checkpoint".to_string()),
            Some(ckpt) => {
                let period = task.period_ns();
                let _ = ports.wait_for_input(cfg.source, now_ns().saturating_add(3 * period));
                let imu = ports.first_imu_after(ckpt.newest_input_ns);
                let at = now_ns();
                match ControllerTask::resume(cfg, c.run_id, c.start_ns, &ckpt, at, imu.as_ref()) {
                    Ok(resumed) => {
                        let imu_stamp = imu.map_or(0, |s| s.header.stamp_ns);
                        ports.set_record_start(
                            CycleStart::Resumed,
                            Some((ckpt.cycle_index, at, imu_stamp)),
                        );
                        (resumed, "resumed".to_string())
                    }
                    Err(e) => (task, format!("cold start: {e}")),
                }
            }
        }
    };
    if c.instance > 0 {
        // The set-up's phases since exec: a restart is only as good as it is fast.
        eprintln!(
            "{NAME}: instance {}: {start} ({:.1} ms after exec: task {t_task:.1}, ports {t_ports:.1})",
            c.instance,
            ms(t0)
        );
    }
    let mut controller =
        ControllerProcess::new(ports, task, rt.trigger).map_err(process.fail(exit::CONFIG))?;
    controller.store = Some(store);
    controller.start = start;
    Ok(process.run(pacing, &mut controller))
}
