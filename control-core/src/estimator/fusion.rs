//! The estimator the controllers fly on: attitude filter + hybrid observer + sample gate.
//! Pure: the caller feeds readings with their stamps and asks for the output.

use super::attitude::AttitudeFilter;
use super::config::{BaroNoise, EstimatorConfig, GpsNoise};
use super::gate::{RejectCounts, SampleGate};
use super::hybrid_observer::{BaroTuning, BaroVerdict, GpsVerdict, HybridObserver, ObserverTuning};
use super::readings::{BaroReading, GpsReading, ImuReading};
use crate::config::ConfigError;
use crate::controller::Measurement;
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::Vector3;
use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EstimatorHealth {
    /// Time since the validity stamp of the last accepted GPS sample (s).
    pub time_since_gps: f64,
    /// |position innovation| of the last accepted GPS sample (m).
    pub last_innovation: f64,
    /// False when no GPS sample was accepted within the timeout (dead reckoning).
    pub position_valid: bool,
    /// Time since the stamp of the last accepted IMU sample (s).
    pub time_since_imu: f64,
    pub gps_accepted: u64,
    pub imu_rejected: RejectCounts,
    /// Magnetometer readings the heading did without (lost, out of range or stuck).
    pub mag_rejected: RejectCounts,
    pub gps_rejected: RejectCounts,
    /// Barometer samples fused and refused (zero without a barometer).
    pub baro_accepted: u64,
    pub baro_rejected: RejectCounts,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorOutput {
    pub measurement: Measurement,
    pub health: EstimatorHealth,
    pub gyro_bias: Vector3<f64>,
    pub accel_bias_ned: Vector3<f64>,
}

#[derive(Debug, Clone)]
pub struct Estimator {
    cfg: EstimatorConfig,
    gravity: f64,
    attitude: AttitudeFilter,
    observer: HybridObserver,
    gate: SampleGate,
    last_imu: Option<ImuReading>,
    t0: f64,
    /// Until this time the dead-reckoned state is suspect (an IMU outage was bridged on held
    /// samples: the attitude integrated across it may be off).
    suspect_until: f64,
    /// Fixes refused by the innovation gate in a row.
    gated_in_row: u32,
}

/// After an outage the estimate is suspect this long (s): persistent refusals then mean the
/// estimate is wrong, not the receiver.
const SUSPECT_AFTER_OUTAGE_S: f64 = 5.0;
/// Refusals in a row that re-open the gate while the estimate is suspect.
const REOPEN_AFTER_REFUSALS: u32 = 2;

impl Estimator {
    /// Starts level at rest at `position` with heading `yaw` (pre-flight alignment). `gps_sheet`
    /// is the receiver's data-sheet noise, used where the config gives none; `baro` the
    /// barometer's, when the vehicle has one (zeroed by its first samples against the
    /// altitude estimate: the take-off point `position`).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: &EstimatorConfig,
        gps_sheet: &GpsNoise,
        baro: Option<&BaroNoise>,
        gravity: f64,
        mag_ref_ned: &Vector3<f64>,
        position: &Vector3<f64>,
        yaw: f64,
        t0: f64,
    ) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let gps = cfg.gps_noise(gps_sheet);
        let tune = ObserverTuning {
            accel_noise_density: cfg.accel_noise_density,
            accel_bias_walk: cfg.accel_bias_walk,
            gps_position_std: [gps.position_std_h, gps.position_std_h, gps.position_std_v],
            gps_velocity_std: gps.velocity_std,
            gate_sigma: cfg.innovation_gate_sigma,
            spread_tau: cfg.spread_time_constant_s,
            max_position_rate: cfg.spread_max_position_rate,
            max_velocity_rate: cfg.spread_max_velocity_rate,
            latency_compensation: cfg.latency_compensation,
            baro: baro.map(|b| BaroTuning {
                noise_std: b.noise_std,
                bias_walk: b.bias_walk,
                zeroing_samples: cfg.baro_zeroing_samples,
                gps_position_std_aided: gps.position_std_v_aided.max(gps.position_std_v),
            }),
        };
        Ok(Self {
            attitude: AttitudeFilter::new(
                &Vector3::new(0.0, 0.0, yaw),
                mag_ref_ned,
                cfg.tilt_gain,
                cfg.yaw_gain,
                cfg.gyro_bias_gain,
            ),
            observer: HybridObserver::new(tune, t0, position),
            gate: SampleGate::default(),
            last_imu: None,
            suspect_until: f64::NEG_INFINITY,
            gated_in_row: 0,
            cfg: *cfg,
            gravity,
            t0,
        })
    }

    pub fn gate(&self) -> &SampleGate {
        &self.gate
    }

    /// The IMU's measurement ranges (rad/s, m/s²): samples at them were clipped and are
    /// rejected as saturated. Default: MPU-6050 at ±2000 °/s, ±4 g.
    pub fn set_imu_ranges(&mut self, gyro: f64, accel: f64) {
        self.gate.limits.gyro_range = gyro;
        self.gate.limits.accel_range = accel;
    }

    /// Whether the gate would accept this IMU sample now (changes and counts nothing).
    pub fn imu_acceptable(&self, s: &ImuReading) -> bool {
        self.gate.clone().accept_imu(s)
    }

    /// Runs the gate on an IMU sample without integrating it (counts a rejection, advances
    /// the gate's stamp and frozen-value memory): a sample the estimator may not use now.
    pub fn screen_imu(&mut self, s: &ImuReading) -> bool {
        self.gate.accept_imu(s)
    }

    /// Feeds one IMU sample; false when it was rejected (and counted).
    pub fn on_imu(&mut self, s: &ImuReading) -> bool {
        if !self.gate.accept_imu(s) {
            return false;
        }
        self.integrate(s, false);
        true
    }

    /// Feeds a sample held over a missing instant (bridging a short outage): the frozen rule
    /// does not apply to the deliberate copies; every other check does. The attitude only
    /// coasts on it (no tilt/heading correction, no gyro-bias learning): corrections from
    /// copies would teach the gyro-bias integral the outage's motion, and the tilt error it
    /// leaves outlasts the outage.
    pub fn on_imu_held(&mut self, s: &ImuReading) -> bool {
        if !self.gate.accept_imu_held(s) {
            return false;
        }
        self.integrate(s, true);
        true
    }

    fn integrate(&mut self, s: &ImuReading, held: bool) {
        let dt = match self.last_imu {
            Some(prev) => s.stamp - prev.stamp,
            None => (s.stamp - self.observer.time()).max(0.0),
        };
        self.last_imu = Some(*s);
        let b = self.observer.bias();
        let r_old = self.attitude.quaternion().to_rotation_matrix();
        self.attitude
            .set_bias_learning(s.stamp > self.suspect_until);
        if held {
            self.attitude.coast(dt, &s.gyro);
        } else {
            let mag = self.gate.accept_mag(s).then_some(&s.mag);
            self.attitude
                .update(dt, &s.gyro, &s.accel, &Vector3::new(b[0], b[1], 0.0), mag);
        }
        // The tilt correction just explained part of the horizontal bias: move it over, so the
        // modelled acceleration R̂ f_b + g e3 − b is unchanged by it.
        let moved = r_old * self.attitude.last_correction().cross(&s.accel) * dt;
        self.observer
            .shift_bias(&Vector3::new(moved[0], moved[1], 0.0));
        let r = self.attitude.quaternion().to_rotation_matrix();
        let a_ned = r * s.accel + Vector3::new(0.0, 0.0, self.gravity);
        self.observer.propagate(s.stamp, &a_ned);
    }

    /// Offers one GPS sample at time `now`; false when rejected (and counted).
    pub fn on_gps(&mut self, s: &GpsReading, now: f64) -> bool {
        if !self
            .gate
            .accept_gps(s, now.max(self.observer.time()), self.observer.oldest())
        {
            return false;
        }
        let aided = self
            .observer
            .last_baro
            .is_some_and(|b| s.stamp - b <= self.cfg.baro_timeout_s);
        self.observer.set_baro_aiding(aided);
        let mut verdict = self.observer.correct(s.stamp, &s.position, &s.velocity);
        if let GpsVerdict::Gated(_) = verdict {
            self.gated_in_row = self.gated_in_row.saturating_add(1);
            // Right after a bridged IMU outage the dead-reckoned state (its attitude above
            // all) is what is wrong when the receiver keeps disagreeing: widen the state once
            // more and take the fix. Outside that window the gate stands (a receiver that
            // jumps, e.g. by 20 m, is refused and position_valid drops).
            if s.stamp <= self.suspect_until && self.gated_in_row >= REOPEN_AFTER_REFUSALS {
                self.observer.widen(0.5, self.cfg.outage_accel_std);
                verdict = self.observer.correct(s.stamp, &s.position, &s.velocity);
            }
        }
        if verdict == GpsVerdict::Accepted {
            self.gated_in_row = 0;
        }
        match verdict {
            GpsVerdict::Accepted => true,
            GpsVerdict::Gated(_) => {
                self.gate.gps_rejected.innovation += 1;
                false
            }
            GpsVerdict::TooOld => {
                self.gate.gps_rejected.stale += 1;
                false
            }
        }
    }

    /// Offers one barometer sample; false when rejected (and counted) or without a barometer.
    pub fn on_baro(&mut self, s: &BaroReading) -> bool {
        if !self.gate.accept_baro(s) {
            return false;
        }
        match self.observer.correct_baro(s.stamp, s.altitude) {
            BaroVerdict::Accepted => true,
            BaroVerdict::Gated(_) => {
                self.gate.baro_rejected.innovation += 1;
                false
            }
            BaroVerdict::NotConfigured => false,
        }
    }

    /// The barometer's estimated bias (m, down axis), for reports.
    pub fn baro_offset(&self) -> f64 {
        self.observer.baro_offset()
    }

    /// Carries the estimate across an IMU outage of `gap` seconds that the caller bridged
    /// (with held samples): widens the uncertainty by what the vehicle may have done unseen.
    pub fn bridge_outage(&mut self, gap: f64) {
        self.observer.widen(gap, self.cfg.outage_accel_std);
        self.suspect_until = self.observer.time() + SUSPECT_AFTER_OUTAGE_S;
        self.gated_in_row = 0;
    }

    /// Starts over after a long outage at a GPS fix (`fix.stamp`), heading `yaw`, level (the
    /// failsafe levels the vehicle): what a new estimator would do, without allocating, and
    /// keeping the learned sensor biases. The fix counts as accepted.
    pub fn restart_at(&mut self, fix: &GpsReading, yaw: f64) {
        self.observer
            .restart(fix.stamp, &fix.position, &fix.velocity);
        self.attitude.restart(&Vector3::new(0.0, 0.0, yaw));
        self.last_imu = None;
        self.t0 = fix.stamp;
    }

    pub fn output(&self, now: f64) -> EstimatorOutput {
        let gyro = self.last_imu.map_or(Vector3::zeros(), |s| s.gyro);
        let since = now - self.observer.last_fix.unwrap_or(self.t0);
        EstimatorOutput {
            measurement: Measurement {
                position: self.observer.position(),
                velocity: self.observer.velocity(),
                euler: self.attitude.euler(),
                rates: self.attitude.rates(&gyro),
                acceleration: self.observer.acceleration(),
            },
            health: EstimatorHealth {
                time_since_gps: since,
                last_innovation: self.observer.last_innovation.norm(),
                position_valid: since <= self.cfg.gps_timeout_s,
                time_since_imu: now - self.last_imu.map_or(self.t0, |s| s.stamp),
                gps_accepted: self.observer.accepted,
                imu_rejected: self.gate.imu_rejected,
                mag_rejected: self.gate.mag_rejected,
                gps_rejected: self.gate.gps_rejected,
                baro_accepted: self.observer.baro_accepted,
                baro_rejected: self.gate.baro_rejected,
            },
            gyro_bias: *self.attitude.gyro_bias(),
            accel_bias_ned: self.observer.bias(),
        }
    }
}

fn reading(s: &mut Snapshot, r: &mut ImuReading) {
    s.f64(&mut r.stamp);
    s.matrix(&mut r.gyro);
    s.matrix(&mut r.accel);
    s.matrix(&mut r.mag);
}

impl Snapshotable for Estimator {
    fn snapshot(&mut self, s: &mut Snapshot) {
        self.attitude.snapshot(s);
        self.observer.snapshot(s);
        self.gate.snapshot(s);
        s.option(&mut self.last_imu, ImuReading::default(), reading);
        s.f64(&mut self.t0);
        s.f64_or_infinite(&mut self.suspect_until);
        s.u32(&mut self.gated_in_row);
    }
}
