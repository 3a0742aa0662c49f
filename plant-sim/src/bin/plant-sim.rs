//! `plant-sim`: the plant process of real-time mode. RK4 at the scenario's plant step (1 kHz)
//! in real time on boundaries shared with the other processes; each tick applies the newest
//! valid motor command, integrates up to the tick's scenario time and publishes the true state.
//!
//! Physics time follows wall time: after a stall the missed steps are integrated (with the
//! command held, as the real vehicle would fly on) and only the newest state is published, so
//! a stall shows as a gap in `seq`, never as a burst. A command older than
//! `--stale-command-ms` (the controller died or stalled) triggers `--stale-action`.

use clap::Parser;
use msgs::{
    open_service, publisher, subscriber, Header, HealthStats, Inbox, MotorCommand, MotorMode,
    ProcessKind, RunControl, TruthState,
};
use plant_sim::{Plant, PlantSetup};
use rt_runtime::monitor::HistogramSummary;
use rt_runtime::now_ns;
use rt_runtime::process::{self, exit, ChildArgs, ProcessReport, StopFlag, TopicStats};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

const NAME: &str = "plant-sim";
/// Most steps integrated in one tick after a stall (2 s at 1 kHz); the rest follow next ticks.
const MAX_CATCH_UP: u64 = 2_000;
/// Before the first command the plant holds hover thrust for this long (s), then a missing
/// command counts as stale.
const STARTUP_GRACE_S: f64 = 1.0;
/// After a stall, at most this many of the integrated states are published (the subscribers
/// buffer 256); the older ones show as a sequence gap.
const PUBLISH_BACKLOG: u64 = 200;

#[derive(Parser)]
#[command(
    name = "plant-sim",
    about = "Real-time plant process (started by quadctl run)"
)]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
    /// Scenario TOML (the supervisor writes the effective one into the run directory).
    #[arg(long)]
    scenario: PathBuf,
    /// A command older than this is stale (ms).
    #[arg(long, default_value_t = 50.0)]
    stale_command_ms: f64,
    /// What a stale command leads to: cut (rotors off), hold (last forces), hover.
    #[arg(long, default_value = "cut", value_parser = ["cut", "hold", "hover"])]
    stale_action: String,
}

#[derive(Debug, Default, Serialize)]
struct PlantExtra {
    stale_action: String,
    stale_command_ms: f64,
    /// Times the newest command became stale (each counted once until a fresh one arrives).
    stale_events: u64,
    stale_cycles: u64,
    /// Scenario time of the first stale event (s).
    first_stale_at_s: Option<f64>,
    /// Scenario times of the newest `STALE_TIMES` stale events (s), oldest first (a soak on a
    /// noisy host has over a hundred; keeping only the first 16 hid the one a fault check
    /// looked for).
    stale_at_s: Vec<f64>,
    ground_contacts: u64,
    steps: u64,
    max_catch_up_steps: u64,
    startup_hover_cycles: u64,
    disarmed_cycles: u64,
    send_errors: u64,
    final_state: Vec<f64>,
    /// Sensor sample's stamp → the command computed from it received by the plant (read by
    /// the plant cycle after its wake-up), per command received (ns).
    imu_to_plant: HistogramSummary,
}

/// Stale-event times kept (a ring: the newest).
const STALE_TIMES: usize = 256;

/// The ring's entries oldest first, after `count` writes.
fn newest_in_order(ring: &[f64], count: u64) -> Vec<f64> {
    let n = ring.len();
    if (count as usize) <= n {
        return ring[..count as usize].to_vec();
    }
    let start = (count % n as u64) as usize;
    ring[start..]
        .iter()
        .chain(&ring[..start])
        .copied()
        .collect()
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
    if !(args.stale_command_ms.is_finite() && args.stale_command_ms > 0.0) {
        eprintln!(
            "{NAME}: --stale-command-ms = {}: out of range (allowed: > 0)",
            args.stale_command_ms
        );
        return exit::CONFIG;
    }
    let stop = match StopFlag::install() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{NAME}: cannot install signal handlers: {e}");
            return exit::CONFIG;
        }
    };
    let setup = match std::fs::read_to_string(&args.scenario)
        .map_err(|e| e.to_string())
        .and_then(|t| PlantSetup::from_toml_str(&t))
    {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{NAME}: scenario {}: {e}", args.scenario.display());
            return exit::CONFIG;
        }
    };
    let c = &args.child;
    let step_s = setup.plant.step_s;
    let step_ns = (step_s * 1e9).round() as u64;
    let hover = [setup.vehicle.hover_thrust() / 4.0; 4];
    let mut plant = setup.plant();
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
    let ports = (|| {
        let names = env.names();
        let truth = open_service::<_, TruthState>(&node, names)?;
        let motor = open_service::<_, MotorCommand>(&node, names)?;
        let health = open_service::<_, HealthStats>(&node, names)?;
        let control = open_service::<_, RunControl>(&node, names)?;
        Ok::<_, msgs::ServiceError>((
            publisher(&truth)?,
            subscriber(&motor)?,
            publisher(&health)?,
            subscriber(&control)?,
        ))
    })();
    let (truth_pub, motor_sub, health_pub, control_sub) = match ports {
        Ok(p) => p,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::IPC;
        }
    };
    let mut rt_loop = match c.rt_loop(step_ns, 0) {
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
    let stale_ns = (args.stale_command_ms * 1e6) as u64;
    let action = args.stale_action.clone();
    let mut motor = Inbox::<MotorCommand>::new(c.run_id);
    let mut control = Inbox::<RunControl>::new(c.run_id);
    let mut x = PlantExtra {
        stale_action: action.clone(),
        stale_command_ms: args.stale_command_ms,
        ..PlantExtra::default()
    };
    let mut steps: u64 = 0;
    let mut forces = hover;
    let mut stale = false;
    let mut truth_seq = 0u64;
    let mut published_initial = false;
    let mut stale_at = [0.0f64; STALE_TIMES];
    let mut health_seq = 0u64;
    let mut stop_requested = false;
    let health_every = (1_000_000_000 / step_ns).max(1);
    let mut injected_flagged = 0u64;
    let mut imu_to_plant = match rt_runtime::monitor::latency_histogram() {
        Ok(h) => h,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::CONFIG;
        }
    };
    // ---- the RT loop: no allocation, no I/O, no locks from here to its end ----
    loop {
        if stop.is_set() || stop_requested {
            break;
        }
        let injected_before = rt_loop.injector.injected();
        let (_wake, verdict) = rt_loop.run_cycle(|w| {
            let now = w.woke_ns;
            while let Ok(Some(s)) = motor_sub.receive() {
                let m = s.payload();
                // Judged against the clock at receipt, not the wake-up: the controller (higher
                // priority, same CPU) can preempt this cycle and publish a command stamped
                // after our wake-up, which the wake-up time would call "from the future".
                let rx = now_ns();
                if motor.accept_fresh(m, rx, 1_000_000_000).is_ok() && m.source_stamp_ns > 0 {
                    imu_to_plant.saturating_record(rx.saturating_sub(m.source_stamp_ns));
                }
            }
            let t_now = steps as f64 * step_s;
            let newest = motor.latest().copied();
            let age = newest.map(|m| now.saturating_sub(m.header.stamp_ns));
            let is_stale = match age {
                Some(a) => a > stale_ns,
                None => t_now > STARTUP_GRACE_S,
            };
            if is_stale {
                if !stale {
                    stale_at[(x.stale_events % STALE_TIMES as u64) as usize] = t_now;
                    x.stale_events += 1;
                    x.first_stale_at_s.get_or_insert(t_now);
                }
                x.stale_cycles += 1;
                forces = match action.as_str() {
                    "hold" => forces,
                    "hover" => hover,
                    _ => [0.0; 4],
                };
            } else if let Some(m) = newest {
                if m.mode() == Some(MotorMode::Disarmed) {
                    forces = [0.0; 4];
                    x.disarmed_cycles += 1;
                } else {
                    forces = m.rotor_forces;
                }
            } else {
                forces = hover;
                x.startup_hover_cycles += 1;
            }
            stale = is_stale;
            // Every state up to the tick is published (the sensors sample each one, as in
            // lockstep); after a long stall only the last PUBLISH_BACKLOG of them.
            let mut n = 0;
            let target = w.index.min(steps + MAX_CATCH_UP);
            let mut publish = |steps: u64, plant: &Plant| {
                let s = plant.state();
                let mut state = [0.0; 12];
                state.copy_from_slice(s.as_slice());
                let a = plant.acceleration();
                let msg = TruthState {
                    header: Header::new(
                        c.run_id,
                        truth_seq,
                        c.start_ns + steps * step_ns,
                        now_ns(),
                    ),
                    t: steps as f64 * step_s,
                    state,
                    accel_ned: [a[0], a[1], a[2]],
                };
                truth_seq += 1;
                if truth_pub.send_copy(msg).is_err() {
                    x.send_errors += 1;
                }
            };
            if steps == 0 && !published_initial {
                publish(0, &plant);
                published_initial = true;
            }
            while steps < target {
                plant.step(&forces);
                steps += 1;
                n += 1;
                if target - steps < PUBLISH_BACKLOG {
                    publish(steps, &plant);
                }
            }
            x.max_catch_up_steps = x.max_catch_up_steps.max(n);
            age
        });
        if rt_loop.injector.injected() > injected_before && verdict.overrun {
            injected_flagged += 1;
        }
        while let Ok(Some(s)) = control_sub.receive() {
            let m = *s.payload();
            if control.accept(&m).is_ok() && m.stop_requested() {
                stop_requested = true;
            }
        }
        let counters = rt_loop.monitor.counters();
        if counters.cycles % health_every == 1 {
            let h = process::health(
                c.run_id,
                health_seq,
                now_ns(),
                ProcessKind::Plant,
                c.instance,
                &counters,
                rt_loop.monitor.lateness_p50_p99_max(),
                motor.seq.gaps,
                motor.rejected,
                x.stale_events,
                stale as u8,
            );
            health_seq += 1;
            if health_pub.send_copy(h).is_err() {
                x.send_errors += 1;
            }
        }
    }
    // ---- after the loop ----
    x.ground_contacts = plant.ground_contacts;
    x.stale_at_s = newest_in_order(&stale_at, x.stale_events);
    x.steps = steps;
    x.final_state = plant.state().as_slice().to_vec();
    x.imu_to_plant = HistogramSummary::of(&imu_to_plant);
    let mut topics = BTreeMap::new();
    topics.insert("motor".to_string(), TopicStats::of(&motor));
    topics.insert("control".to_string(), TopicStats::of(&control));
    let report = ProcessReport {
        process: NAME.to_string(),
        instance: c.instance,
        pid: std::process::id(),
        rt_status: status,
        monitor: rt_loop.monitor.snapshot(),
        injected_overruns: rt_loop.injector.injected(),
        injected_flagged,
        topics,
        extra: x,
    };
    if let Err(e) = process::write_json(&c.report_path(NAME, "report"), &report) {
        eprintln!("{NAME}: cannot write report: {e}");
    }
    exit::OK
}

#[cfg(test)]
mod tests {
    use super::newest_in_order;

    #[test]
    fn the_ring_keeps_the_newest_times_oldest_first() {
        let mut ring = [0.0; 4];
        for k in 0..6u64 {
            ring[(k % 4) as usize] = k as f64;
        }
        assert_eq!(newest_in_order(&ring, 6), vec![2.0, 3.0, 4.0, 5.0]);
        assert_eq!(newest_in_order(&[7.0, 8.0, 0.0, 0.0], 2), vec![7.0, 8.0]);
    }
}
