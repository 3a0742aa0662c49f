//! The one sensor pipeline, pure, shared by lockstep and the `sensors` process: per plant step,
//! the GPS emulator ticks, its fixes pass the fault injector and the hold-back (delay) line,
//! at the IMU's (or, on sampled truth, the controller's) rate a sample is taken and passed
//! through the faults, and so is a barometer sample at the barometer's rate. Written once so the simulated and the real-time vehicle see the same
//! samples, including what the capped delay line drops under long delays.
//!
//! Allocation-free after `new` (the delay line is reserved to its cap): the `sensors` process
//! runs [`SensorStage::step`] inside its real-time loop.

use crate::baro::BaroEmulator;
use crate::faults::{FaultSchedule, SensorFaultInjector};
use crate::gps::GpsEmulator;
use crate::imu::ImuEmulator;
use crate::profile::{SensorProfile, SensorsConfig};
use crate::truth::{MeasurementConfig, TrueKinematics, TruthSampler};
use control_core::estimator::{BaroReading, GpsReading, ImuReading};
use control_core::Measurement;
use quad_config::steps_per;
use std::collections::VecDeque;

/// Fixes a `delayed` fault can hold back at once (10 Hz × the longest delay the fault schedule
/// allows, 10 s, with margin); beyond it the oldest is dropped rather than allocating.
pub const LATE_GPS_CAPACITY: usize = 128;

/// What one plant step produced, in the order a receiver must see it (GPS, IMU, barometer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorEvent {
    /// A GPS fix delivered now (stamped with its time of validity).
    Gps(GpsReading),
    /// An IMU sample taken now.
    Imu(ImuReading),
    /// A barometer sample taken now.
    Baro(BaroReading),
    /// A sampled-truth measurement taken now (`truth` profile).
    Measured(Measurement),
}

/// Counters of the stage, for reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StageCounters {
    /// Fixes the GPS produced, dropped at random, and skipped inside a scheduled outage.
    pub gps_produced: u64,
    pub gps_dropped: u64,
    pub gps_outage_skipped: u64,
    /// Delayed fixes dropped because the hold-back line was full.
    pub gps_delay_overflow: u64,
    /// Samples a scheduled fault altered or dropped.
    pub imu_faulted: u64,
    pub gps_faulted: u64,
    /// IMU samples whose magnetometer reading a fault altered or dropped.
    pub mag_faulted: u64,
    /// Barometer samples taken, and altered or dropped by a fault.
    pub baro_produced: u64,
    pub baro_faulted: u64,
}

// One per process or run: the size difference of the variants does not matter.
#[allow(clippy::large_enum_variant)]
enum Source {
    Truth {
        sampler: TruthSampler,
    },
    Emulated {
        imu: ImuEmulator,
        gps: GpsEmulator,
        faults: SensorFaultInjector,
        /// Fixes a `delayed` fault holds back: (delivery time, reading), in order.
        late_gps: VecDeque<(f64, GpsReading)>,
        delay_overflow: u64,
        baro: Option<BaroClock>,
    },
}

/// The barometer and its sampling instants (plant steps).
struct BaroClock {
    emulator: BaroEmulator,
    every: u64,
    next_k: u64,
}

/// The sensors of one vehicle.
pub struct SensorStage {
    source: Source,
    /// Plant steps per sample (IMU, or measurement on truth).
    every: u64,
    /// First plant step at which the next sample is due.
    next_k: u64,
}

impl SensorStage {
    /// The stage a scenario's sensor sections describe: sampled truth once per control period
    /// (`control_period` s), or the emulated IMU and GPS with the fault schedule.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        sensors: &SensorsConfig,
        measurement: &MeasurementConfig,
        faults: &FaultSchedule,
        gravity: f64,
        seed: u64,
        plant_step: f64,
        control_period: f64,
    ) -> Result<Self, String> {
        let (source, every) = match sensors.profile {
            SensorProfile::Truth => (
                Source::Truth {
                    sampler: TruthSampler::new(measurement, seed),
                },
                steps_per(control_period, plant_step, "controller.rate_hz")
                    .map_err(|e| e.to_string())?,
            ),
            _ => {
                let imu_cfg = sensors.imu_config();
                let every = steps_per(1.0 / imu_cfg.rate_hz, plant_step, "sensors.imu.rate_hz")
                    .map_err(|e| e.to_string())?;
                let baro = match sensors.baro_config() {
                    Some(cfg) => Some(BaroClock {
                        every: steps_per(1.0 / cfg.rate_hz, plant_step, "sensors.baro.rate_hz")
                            .map_err(|e| e.to_string())?,
                        emulator: BaroEmulator::new(cfg, seed),
                        next_k: 0,
                    }),
                    None => None,
                };
                (
                    Source::Emulated {
                        imu: ImuEmulator::new(imu_cfg, gravity, seed),
                        gps: GpsEmulator::new(sensors.gps_config(), seed),
                        faults: SensorFaultInjector::new(faults, seed),
                        late_gps: VecDeque::with_capacity(LATE_GPS_CAPACITY),
                        delay_overflow: 0,
                        baro,
                    },
                    every,
                )
            }
        };
        Ok(Self {
            source,
            every,
            next_k: 0,
        })
    }

    /// Plant step `k` at scenario time `t` with the true kinematics: emits what the sensors
    /// deliver at this step, GPS fixes first. A step index that jumps (a stalled process
    /// skipped truth messages) takes the next sample at the first step at or past its due one.
    pub fn step(
        &mut self,
        k: u64,
        t: f64,
        truth: &TrueKinematics,
        mut emit: impl FnMut(SensorEvent),
    ) {
        let sample_now = k >= self.next_k;
        if sample_now {
            self.next_k = (k / self.every + 1) * self.every;
        }
        match &mut self.source {
            Source::Truth { sampler } => {
                if sample_now {
                    emit(SensorEvent::Measured(sampler.sample(truth)));
                }
            }
            Source::Emulated {
                imu,
                gps,
                faults,
                late_gps,
                delay_overflow,
                baro,
            } => {
                gps.tick(t, truth);
                while let Some(g) = gps.poll(t) {
                    if let Some((reading, delay)) = faults.gps(g.reading()) {
                        if late_gps.len() == LATE_GPS_CAPACITY {
                            late_gps.pop_front();
                            *delay_overflow += 1;
                        }
                        late_gps.push_back((t + delay, reading));
                    }
                }
                while late_gps.front().is_some_and(|(due, _)| *due <= t + 1e-12) {
                    let Some((_, reading)) = late_gps.pop_front() else {
                        break;
                    };
                    emit(SensorEvent::Gps(reading));
                }
                if sample_now {
                    let ranges = (imu.config().gyro.range, imu.config().accel.range);
                    emit(SensorEvent::Imu(faults.imu(imu.sample(t, truth), ranges)));
                }
                if let Some(b) = baro.as_mut().filter(|b| k >= b.next_k) {
                    b.next_k = (k / b.every + 1) * b.every;
                    if let Some(r) = faults.baro(b.emulator.sample(t, truth)) {
                        emit(SensorEvent::Baro(r));
                    }
                }
            }
        }
    }

    /// A restarted `sensors` process joins a flight at time `t`: the GPS fixes of the time it
    /// missed are discarded instead of delivered all at once. Returns how many.
    pub fn fast_forward(&mut self, t: f64, truth: &TrueKinematics) -> u64 {
        let mut skipped = 0;
        if let Source::Emulated { gps, .. } = &mut self.source {
            if t > gps.config().period_s {
                gps.tick(t, truth);
                while gps.poll(f64::INFINITY).is_some() {
                    skipped += 1;
                }
            }
        }
        skipped
    }

    /// The IMU's full-scale ranges (gyro rad/s, accelerometer m/s²), if the IMU is emulated.
    pub fn imu_ranges(&self) -> Option<(f64, f64)> {
        match &self.source {
            Source::Emulated { imu, .. } => {
                Some((imu.config().gyro.range, imu.config().accel.range))
            }
            Source::Truth { .. } => None,
        }
    }

    pub fn counters(&self) -> StageCounters {
        match &self.source {
            Source::Truth { .. } => StageCounters::default(),
            Source::Emulated {
                gps,
                faults,
                delay_overflow,
                baro,
                ..
            } => StageCounters {
                baro_produced: baro.as_ref().map_or(0, |b| b.emulator.produced),
                baro_faulted: faults.baro_altered,
                gps_produced: gps.produced,
                gps_dropped: gps.dropped,
                gps_outage_skipped: gps.outage_skipped,
                gps_delay_overflow: *delay_overflow,
                imu_faulted: faults.imu_altered,
                gps_faulted: faults.gps_altered,
                mag_faulted: faults.mag_altered,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faults::{Fault, FaultKind, Target};
    use nalgebra::Vector3;

    fn hover() -> TrueKinematics {
        TrueKinematics {
            position: Vector3::new(0.0, 0.0, -1.0),
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            euler: Vector3::zeros(),
            rates: Vector3::zeros(),
        }
    }

    fn paper_stage(faults: Vec<Fault>) -> SensorStage {
        let sensors: SensorsConfig = toml::from_str("profile = \"paper\"").expect("paper sensors");
        stage_of(&sensors, faults)
    }

    fn stage_of(sensors: &SensorsConfig, faults: Vec<Fault>) -> SensorStage {
        SensorStage::new(
            sensors,
            &MeasurementConfig::default(),
            &FaultSchedule { faults },
            9.81,
            1,
            0.001,
            0.01,
        )
        .expect("stage")
    }

    /// (IMU samples, GPS fixes) over `seconds` of 1 kHz plant steps, in event order checked.
    fn run(stage: &mut SensorStage, seconds: f64, stride: u64) -> (u64, u64) {
        let (mut imu, mut gps) = (0, 0);
        let n = (seconds * 1000.0).round() as u64;
        let mut k = 0;
        while k < n {
            let mut imu_this_step = false;
            stage.step(k, k as f64 * 1e-3, &hover(), |e| match e {
                SensorEvent::Imu(_) => {
                    imu += 1;
                    imu_this_step = true;
                }
                SensorEvent::Gps(_) => {
                    assert!(!imu_this_step, "a GPS fix after the IMU sample of its step");
                    gps += 1;
                }
                SensorEvent::Measured(_) => panic!("no truth on the paper profile"),
                SensorEvent::Baro(_) => panic!("no barometer on the paper profile"),
            });
            k += stride;
        }
        (imu, gps)
    }

    #[test]
    fn imu_at_its_rate_gps_at_its_rate() {
        let mut s = paper_stage(vec![]);
        let (imu, gps) = run(&mut s, 10.0, 1);
        assert_eq!(imu, 1000, "100 Hz IMU over 10 s");
        assert!((95..=101).contains(&gps), "10 Hz GPS over 10 s: {gps}");
    }

    #[test]
    fn skipped_steps_take_the_next_sample_at_the_first_step_past_due() {
        // A process that sees every third truth message still samples once per IMU period
        // at most, never twice for one period.
        let mut s = paper_stage(vec![]);
        let (imu, _) = run(&mut s, 3.0, 3);
        assert_eq!(imu, 300);
    }

    #[test]
    fn the_delay_line_is_capped() {
        // A 50 Hz receiver with every fix held back 10 s (the longest delay a schedule allows):
        // 500 fixes in flight, more than the line holds; it keeps LATE_GPS_CAPACITY and drops
        // the oldest. (A 10 Hz one never fills it: 100 fixes.)
        let f: Fault = toml::from_str(
            "t = 0.0\ntarget = \"gps\"\nkind = \"delayed\"\nduration = 100.0\nvalue = 10.0",
        )
        .expect("fault");
        assert_eq!((f.target, f.kind), (Target::Gps, FaultKind::Delayed));
        let mut gps = crate::GpsConfig::paper();
        gps.period_s = 0.02;
        gps.jitter_s = 0.0;
        gps.dropout_probability = 0.0;
        let sensors = SensorsConfig {
            profile: SensorProfile::Paper,
            gps: Some(gps),
            ..SensorsConfig::default()
        };
        let mut s = stage_of(&sensors, vec![f]);
        let (_, delivered) = run(&mut s, 20.0, 1);
        let c = s.counters();
        assert!(c.gps_produced > LATE_GPS_CAPACITY as u64 + 20, "{c:?}");
        assert_eq!(
            c.gps_produced - c.gps_delay_overflow - delivered,
            LATE_GPS_CAPACITY as u64,
            "what is neither delivered nor dropped is still in the line: {c:?}"
        );
        assert!(c.gps_delay_overflow > 0);
    }

    #[test]
    fn the_barometer_samples_at_its_rate_after_the_imu() {
        let sensors: SensorsConfig =
            toml::from_str("profile = \"realistic\"").expect("realistic sensors");
        let mut s = stage_of(&sensors, vec![]);
        let (mut baro, mut imu) = (0, 0);
        for k in 0..10_000 {
            let mut imu_now = false;
            s.step(k, k as f64 * 1e-3, &hover(), |e| match e {
                SensorEvent::Imu(_) => {
                    imu += 1;
                    imu_now = true;
                }
                SensorEvent::Baro(b) => {
                    assert!(
                        k % 20 != 0 || imu_now,
                        "the barometer before the IMU at {k}"
                    );
                    assert!((b.altitude - 1.0).abs() < 50.0, "{b:?}");
                    baro += 1;
                }
                _ => {}
            });
        }
        assert_eq!(
            (imu, baro),
            (1000, 500),
            "100 Hz IMU, 50 Hz barometer over 10 s"
        );
        assert_eq!(s.counters().baro_produced, 500);
        let off: SensorsConfig =
            toml::from_str("profile = \"realistic\"\nbarometer = false").expect("no baro");
        assert!(off.baro_config().is_none());
        let paper: SensorsConfig = toml::from_str("profile = \"paper\"").expect("paper");
        assert!(paper.baro_config().is_none());
    }

    #[test]
    fn truth_profile_samples_once_per_control_period() {
        let sensors = SensorsConfig::default();
        assert_eq!(sensors.profile, SensorProfile::Truth);
        let mut s = stage_of(&sensors, vec![]);
        let mut n = 0;
        for k in 0..1000 {
            s.step(k, k as f64 * 1e-3, &hover(), |e| {
                assert!(matches!(e, SensorEvent::Measured(_)));
                n += 1;
            });
        }
        assert_eq!(n, 100);
    }
}
