//! `sensors`: the sensor process of real-time mode. Subscribes to the plant's true state and
//! runs the same seeded emulators the lockstep runner does, on every truth sample in order:
//! the GPS emulator ticks at the plant rate (its jitter, latency and dropouts come from the
//! scenario's sensor profile) and the IMU samples at its own rate; with the `truth` profile the
//! sampled true state is published at the control rate instead.
//!
//! The scenario is read directly (only the keys this process needs; the supervisor has
//! validated the whole file). Within one plant step GPS is published before IMU, the lockstep
//! order, so the controller can replay it.

use clap::Parser;
use msgs::{
    open_service, publisher, subscriber, GpsSample, HealthStats, ImuSample, Inbox, ProcessKind,
    RunControl, StateMeasurement, TruthState,
};
use nalgebra::Vector3;
use rt_runtime::now_ns;
use rt_runtime::process::{self, exit, ChildArgs, ProcessReport, StopFlag, TopicStats};
use sensors::faults::FaultSchedule;
use sensors::{wire, MeasurementConfig, SensorEvent, SensorStage, SensorsConfig, TrueKinematics};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

const NAME: &str = "sensors";

#[derive(Parser)]
#[command(
    name = "sensors",
    about = "Real-time sensor process (started by quadctl run)"
)]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
    /// Scenario TOML (the supervisor writes the effective one into the run directory).
    #[arg(long)]
    scenario: PathBuf,
    /// Offset of the cycle boundaries after the plant's (µs).
    #[arg(long, default_value_t = 300)]
    phase_us: u64,
}

/// The part of a scenario this process reads.
#[derive(Debug, Deserialize)]
struct ScenarioPart {
    #[serde(default)]
    seed: u64,
    vehicle: VehiclePart,
    plant: PlantPart,
    controller: ControllerPart,
    #[serde(default)]
    measurement: MeasurementConfig,
    #[serde(default)]
    sensors: SensorsConfig,
    /// GPS and IMU faults are injected here (`sensors::faults`, as in lockstep); process
    /// faults are the supervisor's.
    #[serde(default)]
    faults: Vec<sensors::faults::Fault>,
}
#[derive(Debug, Deserialize)]
struct VehiclePart {
    g: f64,
}
#[derive(Debug, Deserialize)]
struct PlantPart {
    step_s: f64,
}
#[derive(Debug, Deserialize)]
struct ControllerPart {
    rate_hz: f64,
}

#[derive(Debug, Default, Serialize)]
struct SensorsExtra {
    profile: String,
    imu_published: u64,
    gps_published: u64,
    /// Samples a scheduled sensor fault altered or dropped.
    imu_faulted: u64,
    gps_faulted: u64,
    measured_published: u64,
    gps_produced: u64,
    gps_dropped: u64,
    gps_outage_skipped: u64,
    /// GPS samples discarded when a restarted process fast-forwarded its emulator.
    gps_fast_forwarded: u64,
    /// Delayed fixes dropped because the hold-back queue was full.
    gps_delay_overflow: u64,
    send_errors: u64,
}

fn kinematics(m: &TruthState) -> TrueKinematics {
    TrueKinematics {
        position: Vector3::from(m.position()),
        velocity: Vector3::from(m.velocity()),
        acceleration: Vector3::from(m.accel_ned),
        euler: Vector3::from(m.euler()),
        rates: Vector3::from(m.rates()),
    }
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
    let sc: ScenarioPart = match std::fs::read_to_string(&args.scenario)
        .map_err(|e| e.to_string())
        .and_then(|t| toml::from_str(&t).map_err(|e| e.to_string()))
    {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{NAME}: scenario {}: {e}", args.scenario.display());
            return exit::CONFIG;
        }
    };
    let step = sc.plant.step_s;
    if !(step.is_finite() && step > 0.0 && step <= 0.1) {
        eprintln!("{NAME}: plant.step_s = {step}: out of range (allowed: 0 < step_s <= 0.1)");
        return exit::CONFIG;
    }
    let step_ns = (step * 1e9).round() as u64;
    let schedule = FaultSchedule {
        faults: sc.faults.clone(),
    };
    if let Err(e) = schedule.validate() {
        eprintln!("{NAME}: scenario faults: {e}");
        return exit::CONFIG;
    }
    let profile = sc.sensors.profile;
    let mut stage = match SensorStage::new(
        &sc.sensors,
        &sc.measurement,
        &schedule,
        sc.vehicle.g,
        sc.seed,
        step,
        1.0 / sc.controller.rate_hz,
    ) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::CONFIG;
        }
    };
    let c = &args.child;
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
        let imu = open_service::<_, ImuSample>(&node, names)?;
        let gps = open_service::<_, GpsSample>(&node, names)?;
        let meas = open_service::<_, StateMeasurement>(&node, names)?;
        let health = open_service::<_, HealthStats>(&node, names)?;
        let control = open_service::<_, RunControl>(&node, names)?;
        Ok::<_, msgs::ServiceError>((
            subscriber(&truth)?,
            publisher(&imu)?,
            publisher(&gps)?,
            publisher(&meas)?,
            publisher(&health)?,
            subscriber(&control)?,
        ))
    })();
    let (truth_sub, imu_pub, gps_pub, meas_pub, health_pub, control_sub) = match ports {
        Ok(p) => p,
        Err(e) => {
            eprintln!("{NAME}: {e}");
            return exit::IPC;
        }
    };
    let mut rt_loop = match c.rt_loop(step_ns, args.phase_us * 1_000) {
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
    let run_id = c.run_id;
    let start_ns = c.start_ns;
    let mut truth = Inbox::<TruthState>::new(run_id);
    let mut control = Inbox::<RunControl>::new(run_id);
    let mut x = SensorsExtra {
        profile: profile.name().to_string(),
        ..SensorsExtra::default()
    };
    let (mut imu_seq, mut gps_seq, mut meas_seq, mut health_seq) = (0u64, 0u64, 0u64, 0u64);
    let mut first = true;
    let mut stop_requested = false;
    let health_every = (1_000_000_000 / step_ns).max(1);
    let mut injected_flagged = 0u64;
    // ---- the RT loop: no allocation, no I/O, no locks from here to its end ----
    loop {
        if stop.is_set() || stop_requested {
            break;
        }
        let injected_before = rt_loop.injector.injected();
        let (_wake, verdict) = rt_loop.run_cycle(|w| {
            let mut newest = None;
            loop {
                let m = match truth_sub.receive() {
                    Ok(Some(s)) => *s.payload(),
                    _ => break,
                };
                if truth.accept_fresh(&m, w.woke_ns, 1_000_000_000).is_err() {
                    continue;
                }
                newest = Some(m.header.stamp_ns);
                let k = (m.t / step).round() as u64;
                let kin = kinematics(&m);
                if first {
                    // A restarted process: skip the fixes of the time it missed instead of
                    // delivering them all at once.
                    x.gps_fast_forwarded += stage.fast_forward(m.t, &kin);
                }
                let truth_stamp = m.header.stamp_ns;
                stage.step(k, m.t, &kin, |event| {
                    let sent = match event {
                        SensorEvent::Measured(s) => {
                            meas_seq += 1;
                            let msg =
                                wire::measured(run_id, meas_seq - 1, truth_stamp, now_ns(), &s);
                            meas_pub.send_copy(msg).map(|_| x.measured_published += 1)
                        }
                        SensorEvent::Gps(r) => {
                            gps_seq += 1;
                            let msg = wire::gps(run_id, gps_seq - 1, start_ns, now_ns(), &r);
                            gps_pub.send_copy(msg).map(|_| x.gps_published += 1)
                        }
                        SensorEvent::Imu(s) => {
                            imu_seq += 1;
                            let msg = wire::imu(run_id, imu_seq - 1, truth_stamp, now_ns(), &s);
                            imu_pub.send_copy(msg).map(|_| x.imu_published += 1)
                        }
                    };
                    if sent.is_err() {
                        x.send_errors += 1;
                    }
                });
                let c = stage.counters();
                x.imu_faulted = c.imu_faulted;
                x.gps_faulted = c.gps_faulted;
                first = false;
            }
            newest.map(|s| w.woke_ns.saturating_sub(s))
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
                run_id,
                health_seq,
                now_ns(),
                ProcessKind::Sensors,
                c.instance,
                &counters,
                rt_loop.monitor.lateness_p50_p99_max(),
                truth.seq.gaps,
                truth.rejected,
                truth.seq.gaps,
                0,
            );
            health_seq += 1;
            if health_pub.send_copy(h).is_err() {
                x.send_errors += 1;
            }
        }
    }
    // ---- after the loop ----
    let counters = stage.counters();
    x.gps_produced = counters.gps_produced;
    x.gps_dropped = counters.gps_dropped;
    x.gps_outage_skipped = counters.gps_outage_skipped;
    x.gps_delay_overflow = counters.gps_delay_overflow;
    let mut topics = BTreeMap::new();
    topics.insert("truth".to_string(), TopicStats::of(&truth));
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
