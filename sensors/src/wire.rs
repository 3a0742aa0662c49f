//! The sensor stage's samples as the `msgs` messages the sensors process publishes (and
//! lockstep feeds the controller task): one definition of the stamps, so both carry the same
//! bits. IMU, barometer and sampled-truth messages are stamped with the plant instant they sample, a GPS
//! fix with its time of validity on the run's clock.

use control_core::estimator::{BaroReading, GpsReading, ImuReading};
use control_core::Measurement;
use msgs::{
    BaroSample, GpsSample, Header, ImuSample, StateMeasurement, GPS_POS_VALID, GPS_VEL_VALID,
};

/// A magnetometer reading that is not finite is published as zeros, the message's "no
/// heading reference": one lost channel must not cost the controller its gyro and
/// accelerometer (the message refuses NaN anywhere).
pub fn imu(run_id: u64, seq: u64, stamp_ns: u64, publish_ns: u64, r: &ImuReading) -> ImuSample {
    let mag = if r.mag.iter().all(|m| m.is_finite()) {
        r.mag.into()
    } else {
        [0.0; 3]
    };
    ImuSample {
        header: Header::new(run_id, seq, stamp_ns, publish_ns),
        gyro: r.gyro.into(),
        accel: r.accel.into(),
        mag,
    }
}

/// `start_ns` is the run's start instant: the fix's time of validity `r.stamp` (s) is on the
/// scenario clock.
pub fn gps(run_id: u64, seq: u64, start_ns: u64, publish_ns: u64, r: &GpsReading) -> GpsSample {
    let valid_ns = start_ns as f64 + r.stamp * 1e9;
    GpsSample {
        header: Header::new(run_id, seq, valid_ns.round().max(1.0) as u64, publish_ns),
        pos_ned: r.position.into(),
        vel_ned: r.velocity.into(),
        valid: GPS_POS_VALID | GPS_VEL_VALID,
        reserved: [0; 7],
    }
}

/// Stamped, like an IMU sample, with the plant instant it samples.
pub fn baro(run_id: u64, seq: u64, stamp_ns: u64, publish_ns: u64, r: &BaroReading) -> BaroSample {
    BaroSample {
        header: Header::new(run_id, seq, stamp_ns, publish_ns),
        altitude_m: r.altitude,
    }
}

pub fn measured(
    run_id: u64,
    seq: u64,
    stamp_ns: u64,
    publish_ns: u64,
    m: &Measurement,
) -> StateMeasurement {
    StateMeasurement {
        header: Header::new(run_id, seq, stamp_ns, publish_ns),
        position: m.position.into(),
        velocity: m.velocity.into(),
        euler: m.euler.into(),
        rates: m.rates.into(),
        acceleration: m.acceleration.into(),
    }
}
