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
use control_core::estimator::GpsReading;
use msgs::{
    open_service, publisher, subscriber, GpsSample, Header, HealthStats, ImuSample, Inbox,
    ProcessKind, RunControl, StateMeasurement, TruthState, GPS_POS_VALID, GPS_VEL_VALID,
};
use nalgebra::Vector3;
use rt_runtime::now_ns;
use rt_runtime::process::{self, exit, ChildArgs, ProcessReport, StopFlag, TopicStats};
use sensors::faults::{FaultSchedule, SensorFaultInjector};
use sensors::{
    GpsEmulator, ImuEmulator, MeasurementConfig, SensorProfile, SensorsConfig, TrueKinematics,
    TruthSampler,
};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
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

fn steps_of(period: f64, step: f64, field: &str) -> Result<u64, String> {
    let n = period / step;
    if !(n.is_finite() && (n - n.round()).abs() <= 1e-6 && n.round() >= 1.0) {
        return Err(format!(
            "{field}: period {period} s must be a whole number of plant steps ({step} s)"
        ));
    }
    Ok(n.round() as u64)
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

// One per process: the size difference is irrelevant.
#[allow(clippy::large_enum_variant)]
enum Emulation {
    Truth {
        sampler: TruthSampler,
        every: u64,
    },
    Sensors {
        imu: ImuEmulator,
        gps: GpsEmulator,
        imu_every: u64,
        gps_period: f64,
        faults: SensorFaultInjector,
        /// Fixes a `delayed` fault holds back: (delivery time, reading), in order.
        late_gps: VecDeque<(f64, GpsReading)>,
    },
}

/// Fixes a `delayed` fault can hold back at once (10 Hz × the longest delay the schedule
/// allows, 10 s, with margin); beyond it the oldest is dropped rather than allocating.
const LATE_GPS_CAPACITY: usize = 128;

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
    let emulation = match profile {
        SensorProfile::Truth => steps_of(1.0 / sc.controller.rate_hz, step, "controller.rate_hz")
            .map(|every| Emulation::Truth {
                sampler: TruthSampler::new(&sc.measurement, sc.seed),
                every,
            }),
        _ => {
            let imu_cfg = sc.sensors.imu_config();
            let gps_cfg = sc.sensors.gps_config();
            steps_of(1.0 / imu_cfg.rate_hz, step, "sensors.imu.rate_hz").map(|imu_every| {
                Emulation::Sensors {
                    imu: ImuEmulator::new(imu_cfg, sc.vehicle.g, sc.seed),
                    gps_period: gps_cfg.period_s,
                    gps: GpsEmulator::new(gps_cfg, sc.seed),
                    imu_every,
                    faults: SensorFaultInjector::new(&schedule, sc.seed),
                    late_gps: VecDeque::with_capacity(LATE_GPS_CAPACITY),
                }
            })
        }
    };
    let mut emulation = match emulation {
        Ok(e) => e,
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
    let mut next_k: u64 = 0;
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
                match &mut emulation {
                    Emulation::Truth { sampler, every } => {
                        if k >= next_k {
                            next_k = (k / *every + 1) * *every;
                            let s = sampler.sample(&kin);
                            let msg = StateMeasurement {
                                header: Header::new(run_id, meas_seq, m.header.stamp_ns, now_ns()),
                                position: s.position.into(),
                                velocity: s.velocity.into(),
                                euler: s.euler.into(),
                                rates: s.rates.into(),
                                acceleration: s.acceleration.into(),
                            };
                            meas_seq += 1;
                            match meas_pub.send_copy(msg) {
                                Ok(_) => x.measured_published += 1,
                                Err(_) => x.send_errors += 1,
                            }
                        }
                    }
                    Emulation::Sensors {
                        imu,
                        gps,
                        imu_every,
                        gps_period,
                        faults,
                        late_gps,
                    } => {
                        if first && m.t > *gps_period {
                            // A restarted process: skip the samples of the time it missed
                            // instead of delivering them all at once.
                            gps.tick(m.t, &kin);
                            while gps.poll(f64::INFINITY).is_some() {
                                x.gps_fast_forwarded += 1;
                            }
                        }
                        gps.tick(m.t, &kin);
                        while let Some(g) = gps.poll(m.t) {
                            if let Some((reading, delay)) = faults.gps(g.reading()) {
                                if late_gps.len() == LATE_GPS_CAPACITY {
                                    late_gps.pop_front();
                                    x.gps_delay_overflow += 1;
                                }
                                late_gps.push_back((m.t + delay, reading));
                            }
                        }
                        while late_gps.front().is_some_and(|(due, _)| *due <= m.t + 1e-12) {
                            let Some((_, r)) = late_gps.pop_front() else {
                                break;
                            };
                            let valid_ns = start_ns as f64 + r.stamp * 1e9;
                            let msg = GpsSample {
                                header: Header::new(
                                    run_id,
                                    gps_seq,
                                    valid_ns.round().max(1.0) as u64,
                                    now_ns(),
                                ),
                                pos_ned: r.position.into(),
                                vel_ned: r.velocity.into(),
                                valid: GPS_POS_VALID | GPS_VEL_VALID,
                                reserved: [0; 7],
                            };
                            gps_seq += 1;
                            match gps_pub.send_copy(msg) {
                                Ok(_) => x.gps_published += 1,
                                Err(_) => x.send_errors += 1,
                            }
                        }
                        x.gps_faulted = faults.gps_altered;
                        if k >= next_k {
                            next_k = (k / *imu_every + 1) * *imu_every;
                            let ranges = (imu.config().gyro.range, imu.config().accel.range);
                            let s = faults.imu(imu.sample(m.t, &kin), ranges);
                            x.imu_faulted = faults.imu_altered;
                            let msg = ImuSample {
                                header: Header::new(run_id, imu_seq, m.header.stamp_ns, now_ns()),
                                gyro: s.gyro.into(),
                                accel: s.accel.into(),
                                mag: s.mag.into(),
                            };
                            imu_seq += 1;
                            match imu_pub.send_copy(msg) {
                                Ok(_) => x.imu_published += 1,
                                Err(_) => x.send_errors += 1,
                            }
                        }
                    }
                }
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
    if let Emulation::Sensors { gps, .. } = &emulation {
        x.gps_produced = gps.produced;
        x.gps_dropped = gps.dropped;
        x.gps_outage_skipped = gps.outage_skipped;
    }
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
