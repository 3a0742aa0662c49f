//! Validation of incoming sensor samples: non-finite values, values outside the sensor's
//! physical range, non-monotonic and duplicate stamps are rejected and counted. The
//! magnetometer is judged on its own: a lost or stuck one costs the heading correction, not
//! the IMU sample.

use super::readings::{BaroReading, GpsReading, ImuReading};
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::Vector3;
use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct RejectCounts {
    pub non_finite: u64,
    pub out_of_range: u64,
    pub non_monotonic: u64,
    pub duplicate: u64,
    /// GPS only: older than the history the latency compensation can reach, or from the future.
    pub stale: u64,
    /// GPS only: innovation beyond the gate.
    pub innovation: u64,
    /// Bit-identical to the previous sample: a stuck sensor (real noise never repeats).
    pub frozen: u64,
    /// IMU only: a channel at the sensor's range limit (clipped, so not a measurement).
    pub saturated: u64,
}

/// Consecutive bit-identical IMU samples after which the repeat is rejected as frozen: the
/// first repeat of the previous sample is already rejected (real noise never repeats).
pub const FROZEN_AFTER_REPEATS: u32 = 1;
/// Consecutive repeats of a barometer's value before it is rejected as stuck: its output is
/// quantized close to its noise (0.084 m against 0.1 m), so a repeat is common (about one
/// pair in three); twenty in a row (0.4 s at 50 Hz) happen by chance about once in 10¹⁰.
pub const BARO_FROZEN_AFTER_REPEATS: u32 = 20;
/// IMU samples at the range limit before they are rejected as saturated: the first one.
pub const SATURATED_AFTER_SAMPLES: u32 = 1;

impl RejectCounts {
    /// Adds another set of counts (e.g. of an estimator that was replaced).
    pub fn add(&mut self, o: &RejectCounts) {
        self.non_finite += o.non_finite;
        self.out_of_range += o.out_of_range;
        self.non_monotonic += o.non_monotonic;
        self.duplicate += o.duplicate;
        self.stale += o.stale;
        self.innovation += o.innovation;
        self.frozen += o.frozen;
        self.saturated += o.saturated;
    }

    pub fn total(&self) -> u64 {
        self.non_finite
            + self.out_of_range
            + self.non_monotonic
            + self.duplicate
            + self.stale
            + self.innovation
            + self.frozen
            + self.saturated
    }
}

/// Physical limits of a sample; beyond them a reading is garbage, not a measurement. The IMU
/// ranges are the sensor's measurement range: a sample at the limit was clipped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub gyro: f64,
    pub accel: f64,
    pub mag: f64,
    /// Below this norm the magnetometer reading is no reference (the message's zeros); the
    /// field is normalized to about 1.
    pub mag_min_norm: f64,
    pub position: f64,
    pub velocity: f64,
    /// Barometric altitude (m): beyond it the sample is garbage.
    pub altitude: f64,
    /// Measurement ranges (±) of the gyro (rad/s) and accelerometer (m/s²), and the margin
    /// below them that still counts as "at the limit" (quantization rounds the clipped value).
    pub gyro_range: f64,
    pub accel_range: f64,
    pub range_margin: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            gyro: 40.0,
            accel: 160.0,
            mag: 100.0,
            mag_min_norm: 0.1,
            position: 1e5,
            velocity: 150.0,
            altitude: 1e4,
            // MPU-6050 at ±2000 °/s and ±4 g.
            gyro_range: 2000f64.to_radians(),
            accel_range: 4.0 * 9.80665,
            range_margin: 0.002,
        }
    }
}

#[derive(Debug, Clone, Default)]
pub struct SampleGate {
    pub limits: Limits,
    last_imu: Option<f64>,
    last_gps: Option<f64>,
    last_imu_values: Option<(Vector3<f64>, Vector3<f64>)>,
    last_mag: Option<Vector3<f64>>,
    last_gps_values: Option<(Vector3<f64>, Vector3<f64>)>,
    last_baro: Option<(f64, f64)>,
    baro_repeats: u32,
    pub imu_rejected: RejectCounts,
    /// Magnetometer readings not used for the heading (the IMU sample itself was accepted).
    pub mag_rejected: RejectCounts,
    pub gps_rejected: RejectCounts,
    pub baro_rejected: RejectCounts,
}

fn finite3(v: &nalgebra::Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn stamp_order(last: Option<f64>, stamp: f64, counts: &mut RejectCounts) -> bool {
    match last {
        Some(l) if stamp == l => {
            counts.duplicate += 1;
            false
        }
        Some(l) if stamp < l => {
            counts.non_monotonic += 1;
            false
        }
        _ => true,
    }
}

impl SampleGate {
    pub fn accept_imu(&mut self, s: &ImuReading) -> bool {
        self.check_imu(s, true)
    }

    /// A sample deliberately held over missing instants (bridging an outage): every check but
    /// the frozen rule, since the held copies repeat the sample on purpose.
    pub fn accept_imu_held(&mut self, s: &ImuReading) -> bool {
        self.check_imu(s, false)
    }

    fn check_imu(&mut self, s: &ImuReading, frozen_rule: bool) -> bool {
        let c = &mut self.imu_rejected;
        if !(s.stamp.is_finite() && finite3(&s.gyro) && finite3(&s.accel)) {
            c.non_finite += 1;
            return false;
        }
        let l = &self.limits;
        if s.gyro.amax() > l.gyro || s.accel.amax() > l.accel {
            c.out_of_range += 1;
            return false;
        }
        let near = |v: &Vector3<f64>, r: f64| v.amax() >= r * (1.0 - l.range_margin);
        if near(&s.gyro, l.gyro_range) || near(&s.accel, l.accel_range) {
            c.saturated += 1;
            return false;
        }
        if !stamp_order(self.last_imu, s.stamp, c) {
            return false;
        }
        let values = (s.gyro, s.accel);
        if self.last_imu_values.replace(values) == Some(values) && frozen_rule {
            // The stamp order stays that of the accepted samples: the copies a bridged
            // outage feeds afterwards carry the stamps of the frozen ones, and advancing it
            // here refused them all (the attitude then took the whole gap at the end rate).
            c.frozen += 1;
            return false;
        }
        self.last_imu = Some(s.stamp);
        true
    }

    /// Whether an accepted IMU sample's magnetometer may correct the heading: finite, in
    /// range, not the "no reference" zeros, and not a bit-identical copy of the previous
    /// reading (its noise never repeats in all three axes: a stuck magnetometer). Counted
    /// in `mag_rejected` when not.
    pub fn accept_mag(&mut self, s: &ImuReading) -> bool {
        let c = &mut self.mag_rejected;
        if !finite3(&s.mag) {
            c.non_finite += 1;
            return false;
        }
        let n = s.mag.norm();
        if s.mag.amax() > self.limits.mag || n < self.limits.mag_min_norm {
            c.out_of_range += 1;
            return false;
        }
        if self.last_mag.replace(s.mag) == Some(s.mag) {
            c.frozen += 1;
            return false;
        }
        true
    }

    /// `now` and `oldest` bound the stamps the estimator can use.
    pub fn accept_gps(&mut self, s: &GpsReading, now: f64, oldest: f64) -> bool {
        let c = &mut self.gps_rejected;
        if !(s.stamp.is_finite() && finite3(&s.position) && finite3(&s.velocity)) {
            c.non_finite += 1;
            return false;
        }
        if s.position.amax() > self.limits.position || s.velocity.amax() > self.limits.velocity {
            c.out_of_range += 1;
            return false;
        }
        if !stamp_order(self.last_gps, s.stamp, c) {
            return false;
        }
        if s.stamp > now + 1e-9 || s.stamp < oldest {
            c.stale += 1;
            return false;
        }
        self.last_gps = Some(s.stamp);
        let values = (s.position, s.velocity);
        if self.last_gps_values.replace(values) == Some(values) {
            c.frozen += 1;
            return false;
        }
        true
    }
}

impl SampleGate {
    /// A barometer sample: finite, in range, in stamp order, and not stuck (its value repeated
    /// more than [`BARO_FROZEN_AFTER_REPEATS`] times in a row).
    pub fn accept_baro(&mut self, s: &BaroReading) -> bool {
        let c = &mut self.baro_rejected;
        if !(s.stamp.is_finite() && s.altitude.is_finite()) {
            c.non_finite += 1;
            return false;
        }
        if s.altitude.abs() > self.limits.altitude {
            c.out_of_range += 1;
            return false;
        }
        if !stamp_order(self.last_baro.map(|b| b.0), s.stamp, c) {
            return false;
        }
        let repeat = self.last_baro.is_some_and(|b| b.1 == s.altitude);
        self.baro_repeats = if repeat { self.baro_repeats + 1 } else { 0 };
        self.last_baro = Some((s.stamp, s.altitude));
        if self.baro_repeats >= BARO_FROZEN_AFTER_REPEATS {
            c.frozen += 1;
            return false;
        }
        true
    }
}

impl Snapshotable for RejectCounts {
    fn snapshot(&mut self, s: &mut Snapshot) {
        for c in [
            &mut self.non_finite,
            &mut self.out_of_range,
            &mut self.non_monotonic,
            &mut self.duplicate,
            &mut self.stale,
            &mut self.innovation,
            &mut self.frozen,
            &mut self.saturated,
        ] {
            s.u64(c);
        }
    }
}

fn pair(s: &mut Snapshot, v: &mut Option<(Vector3<f64>, Vector3<f64>)>) {
    s.option(v, (Vector3::zeros(), Vector3::zeros()), |s, (a, b)| {
        s.matrix(a);
        s.matrix(b);
    });
}

impl Snapshotable for SampleGate {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.opt_f64(&mut self.last_imu);
        s.opt_f64(&mut self.last_gps);
        pair(s, &mut self.last_imu_values);
        pair(s, &mut self.last_gps_values);
        s.option(&mut self.last_mag, Vector3::zeros(), |s, m| s.matrix(m));
        s.option(&mut self.last_baro, (0.0, 0.0), |s, (a, b)| {
            s.f64(a);
            s.f64(b);
        });
        s.u32(&mut self.baro_repeats);
        self.imu_rejected.snapshot(s);
        self.mag_rejected.snapshot(s);
        self.gps_rejected.snapshot(s);
        self.baro_rejected.snapshot(s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(t: f64) -> ImuReading {
        ImuReading {
            stamp: t,
            accel: Vector3::new(t, 0.0, -9.81),
            mag: Vector3::new(0.5, 0.0, 0.86),
            ..Default::default()
        }
    }

    #[test]
    fn rejects_each_class_and_counts_it() {
        let mut g = SampleGate::default();
        assert!(g.accept_imu(&imu(0.01)));
        let mut nan = imu(0.02);
        nan.gyro[1] = f64::NAN;
        assert!(!g.accept_imu(&nan));
        let mut inf = imu(0.02);
        inf.accel[0] = f64::INFINITY;
        assert!(!g.accept_imu(&inf));
        let mut big = imu(0.02);
        big.gyro[2] = 1e9;
        assert!(!g.accept_imu(&big));
        assert!(!g.accept_imu(&imu(0.01)));
        assert!(!g.accept_imu(&imu(0.005)));
        assert!(g.accept_imu(&imu(0.02)));
        let c = g.imu_rejected;
        assert_eq!(
            (c.non_finite, c.out_of_range, c.duplicate, c.non_monotonic),
            (2, 1, 1, 1)
        );
        let gps = |t: f64| GpsReading {
            stamp: t,
            position: Vector3::new(t, 0.0, 0.0),
            ..Default::default()
        };
        assert!(g.accept_gps(&gps(0.1), 0.2, 0.0));
        assert!(!g.accept_gps(&gps(0.1), 0.2, 0.0));
        assert!(!g.accept_gps(&gps(0.05), 0.2, 0.0));
        assert!(!g.accept_gps(&gps(5.0), 0.2, 0.0));
        let mut garbage = gps(0.15);
        garbage.position[0] = 1e9;
        assert!(!g.accept_gps(&garbage, 0.2, 0.0));
        let c = g.gps_rejected;
        assert_eq!(
            (c.duplicate, c.non_monotonic, c.stale, c.out_of_range),
            (1, 1, 1, 1)
        );
    }

    #[test]
    fn a_lost_or_stuck_magnetometer_costs_the_heading_not_the_sample() {
        let mut g = SampleGate::default();
        let mut s = imu(0.01);
        assert!(g.accept_imu(&s) && g.accept_mag(&s));
        // The same reading again (new gyro/accel): stuck.
        s = imu(0.02);
        assert!(g.accept_imu(&s) && !g.accept_mag(&s));
        for (t, m) in [
            (0.03, Vector3::repeat(f64::NAN)),
            (0.04, Vector3::zeros()),
            (0.05, Vector3::new(1e3, 0.0, 0.0)),
        ] {
            let mut s = imu(t);
            s.mag = m;
            assert!(g.accept_imu(&s), "{m}");
            assert!(!g.accept_mag(&s), "{m}");
        }
        s = imu(0.06);
        s.mag[0] += 1e-3;
        assert!(g.accept_imu(&s) && g.accept_mag(&s));
        let c = g.mag_rejected;
        assert_eq!((c.frozen, c.non_finite, c.out_of_range), (1, 1, 2));
        assert_eq!(g.imu_rejected.total(), 0);
    }

    /// A stuck IMU's copies are refused without moving the stamp order on: the samples that
    /// bridge the outage afterwards, at the copies' instants, are still in order.
    #[test]
    fn frozen_copies_leave_the_stamp_order_to_the_bridge() {
        let mut g = SampleGate::default();
        let good = imu(0.01);
        assert!(g.accept_imu(&good));
        for k in 2..=5 {
            let mut stuck = good;
            stuck.stamp = 0.01 * k as f64;
            assert!(!g.accept_imu(&stuck));
        }
        let mut held = imu(0.02);
        held.gyro[0] += 0.1;
        assert!(
            g.accept_imu_held(&held),
            "a bridging sample after frozen copies"
        );
        assert_eq!(g.imu_rejected.frozen, 4);
        assert_eq!(g.imu_rejected.non_monotonic + g.imu_rejected.duplicate, 0);
    }

    #[test]
    fn frozen_and_saturated_samples_are_rejected() {
        let mut g = SampleGate::default();
        assert!(g.accept_imu(&imu(0.01)));
        let mut stuck = imu(0.01);
        stuck.stamp = 0.02;
        assert!(!g.accept_imu(&stuck));
        let mut sat = imu(0.03);
        sat.gyro[0] = g.limits.gyro_range;
        assert!(!g.accept_imu(&sat));
        assert!(g.accept_imu(&imu(0.04)));
        assert_eq!((g.imu_rejected.frozen, g.imu_rejected.saturated), (1, 1));
        let fix = GpsReading {
            stamp: 0.1,
            position: Vector3::new(1.0, 2.0, -3.0),
            velocity: Vector3::zeros(),
        };
        assert!(g.accept_gps(&fix, 0.2, 0.0));
        assert!(!g.accept_gps(&GpsReading { stamp: 0.15, ..fix }, 0.2, 0.0));
        assert_eq!(g.gps_rejected.frozen, 1);
    }

    #[test]
    fn baro_samples_are_screened() {
        let mut g = SampleGate::default();
        let b = |stamp: f64, altitude: f64| BaroReading { stamp, altitude };
        assert!(g.accept_baro(&b(0.02, 1.0)));
        assert!(!g.accept_baro(&b(0.04, f64::NAN)));
        assert!(!g.accept_baro(&b(0.04, 2e4)));
        assert!(!g.accept_baro(&b(0.02, 1.1)));
        assert!(!g.accept_baro(&b(0.01, 1.1)));
        // Repeats are normal (quantization) until too many in a row.
        let mut t = 0.04;
        for _ in 0..BARO_FROZEN_AFTER_REPEATS - 1 {
            assert!(g.accept_baro(&b(t, 1.0)));
            t += 0.02;
        }
        assert!(!g.accept_baro(&b(t, 1.0)));
        assert!(g.accept_baro(&b(t + 0.02, 1.05)));
        let c = g.baro_rejected;
        assert_eq!(
            (
                c.non_finite,
                c.out_of_range,
                c.duplicate,
                c.non_monotonic,
                c.frozen
            ),
            (1, 1, 1, 1, 1)
        );
    }
}
