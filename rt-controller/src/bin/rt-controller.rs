//! `rt-controller`: the controller process of real-time mode. A SCHED_FIFO time-triggered
//! loop at the scenario's control rate (via `rt_runtime::RtLoop`): each cycle drains the IMU/GPS (or
//! sampled-truth) inbox without blocking, runs the estimator, the control law or the failsafe
//! (`task::ControllerTask`), and publishes the motor command and the telemetry.
//!
//! Started by `quadctl run`, which passes the run's identity and a self-contained controller
//! configuration (`--config controller.json`). Exit codes: `rt_runtime::process::exit`.

use clap::Parser;
use rt_controller::node::ControllerNode;
use rt_controller::task::{ControllerTask, ControllerTaskConfig};
use rt_runtime::process::{self, exit, ChildArgs, ProcessReport, StopFlag};
use rt_runtime::EscalationAction;
use std::collections::BTreeMap;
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
    /// Offset of the cycle boundaries after the plant's (µs): the sensors have published by then.
    #[arg(long, default_value_t = rt_controller::node::DEFAULT_PHASE_US)]
    phase_us: u64,
    /// A cycle whose sample is late waits for it up to this long after its start (µs).
    #[arg(long, default_value_t = 2500)]
    grace_us: u64,
}

fn main() {
    std::process::exit(run());
}

fn run() -> i32 {
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                exit::CONFIG
            } else {
                exit::OK
            };
        }
    };
    if let Err(code) = process::prepare_process(&args.child) {
        return code;
    }
    msgs::iceoryx2::prelude::set_log_level(msgs::iceoryx2::prelude::LogLevel::Error);
    let stop = match StopFlag::install() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{NAME}: cannot install signal handlers: {e}");
            return exit::CONFIG;
        }
    };
    let cfg: ControllerTaskConfig = match std::fs::read(&args.config)
        .map_err(|e| e.to_string())
        .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()))
    {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{NAME}: config {}: {e}", args.config.display());
            return exit::CONFIG;
        }
    };
    let c = &args.child;
    let mut task = match ControllerTask::new(cfg, c.run_id, c.start_ns, c.instance > 0) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::CONFIG;
        }
    };
    let env = match c.run_env() {
        Ok(e) => e,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::CONFIG;
        }
    };
    let node = match env.node(NAME, msgs::Role::Child) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::IPC;
        }
    };
    let mut ports = match ControllerNode::new(&node, env.names(), c.run_id, c.instance) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::IPC;
        }
    };
    ports.grace_ns = args.grace_us * 1_000;
    let period_ns = task.period_ns();
    let mut rt_loop = match c.rt_loop(period_ns, args.phase_us * 1_000) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::CONFIG;
        }
    };
    let status = match process::apply_rt(c, NAME) {
        Ok(s) => s,
        Err(code) => return code,
    };
    let mut imu_to_command = match rt_runtime::monitor::latency_histogram() {
        Ok(h) => h,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::CONFIG;
        }
    };
    let health_every = (1_000_000_000 / period_ns).max(1);
    let mut prev_exec = 0u64;
    let mut injected_flagged = 0u64;
    // ---- the RT loop: no allocation, no I/O, no locks from here to its end ----
    loop {
        if stop.is_set() || ports.stop_requested {
            break;
        }
        let injected_before = rt_loop.injector.injected();
        let (wake, verdict) = rt_loop.run_cycle(|w| ports.cycle(&mut task, w, prev_exec));
        prev_exec = verdict.response_ns.saturating_sub(wake.lateness_ns);
        if let Some(l) = ports.last_sensor_to_command_ns {
            imu_to_command.saturating_record(l);
        }
        if rt_loop.injector.injected() > injected_before && verdict.overrun {
            injected_flagged += 1;
        }
        task.note_deadline(verdict.missed);
        if verdict.escalation == Some(EscalationAction::Failsafe) {
            task.escalate();
        }
        ports.poll_control();
        let counters = rt_loop.monitor.counters();
        if counters.cycles % health_every == 1 {
            let mode = if task.failsafe_active() { 4 } else { 1 };
            ports.publish_health(
                &counters,
                rt_loop.monitor.lateness_p50_p99_max(),
                task.counters.failsafe_entries,
                mode,
            );
        }
    }
    // ---- after the loop: reports may allocate ----
    let mut topics = BTreeMap::new();
    for (t, s) in ports.topic_stats() {
        topics.insert(t.suffix().to_string(), s);
    }
    let report = ProcessReport {
        process: NAME.to_string(),
        instance: c.instance,
        pid: std::process::id(),
        rt_status: status,
        monitor: rt_loop.monitor.snapshot(),
        injected_overruns: rt_loop.injector.injected(),
        injected_flagged,
        topics,
        extra: serde_json::json!({
            "controller": task.kind().name(),
            "sensors": task.config().sensors_profile,
            "task": task.counters,
            "failsafe_active_at_end": task.failsafe_active(),
            "estimator_health": task.estimator().map(|e| e.output(0.0).health),
            "send_errors": ports.send_errors,
            "receive_errors": ports.receive_errors,
            "drain_overflows": ports.drain_overflows(),
            "grace_polls": ports.grace_polls,
            // Newest sensor sample's stamp (IMU, or the sampled truth) → motor command sent.
            "imu_to_command": rt_runtime::monitor::HistogramSummary::of(&imu_to_command),
        }),
    };
    if let Err(e) = process::write_json(&c.report_path(NAME, "report"), &report) {
        eprintln!("{NAME}: cannot write report: {e}");
    }
    drop(ports);
    drop(node);
    exit::OK
}
