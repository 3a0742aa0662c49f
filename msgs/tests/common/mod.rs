//! Valid sample messages for the tests.
#![allow(dead_code)]

use msgs::*;

pub const RUN: u64 = 0x5eed_0001;

pub fn hdr(seq: u64) -> Header {
    Header::new(RUN, seq, 1_000_000 + seq, 1_000_500 + seq)
}

pub fn truth(seq: u64) -> TruthState {
    let mut state = [0.0; 12];
    state[2] = -1.0;
    state[5] = 0.3;
    TruthState {
        header: hdr(seq),
        t: seq as f64 * 1e-3,
        state,
        accel_ned: [0.0, 0.0, 0.1],
    }
}

pub fn imu(seq: u64) -> ImuSample {
    ImuSample {
        header: hdr(seq),
        gyro: [0.01, -0.02, 0.0],
        accel: [0.0, 0.0, -9.81],
        mag: [1.0, 0.0, 0.0],
    }
}

pub fn gps(seq: u64) -> GpsSample {
    GpsSample {
        header: hdr(seq),
        pos_ned: [1.0, 2.0, -3.0],
        vel_ned: [0.1, 0.0, 0.0],
        valid: GPS_POS_VALID | GPS_VEL_VALID,
        reserved: [0; 7],
    }
}

pub fn baro(seq: u64) -> BaroSample {
    BaroSample {
        header: hdr(seq),
        altitude_m: 12.5,
    }
}

pub fn motor(seq: u64) -> MotorCommand {
    MotorCommand {
        header: hdr(seq),
        rotor_forces: [5.0, 5.1, 4.9, 5.0],
        source_stamp_ns: 999_000,
        mode: MotorMode::Normal as u8,
        reserved: [0; 7],
    }
}

pub fn telemetry(seq: u64) -> ControllerTelemetry {
    ControllerTelemetry {
        header: hdr(seq),
        t: 1.5,
        position: [0.0, 0.0, -1.0],
        velocity: [0.0; 3],
        euler: [0.0, 0.0, 0.3],
        b_hat: [0.1, -0.1, 9.0, 0.0],
        chi1: [0.0, 0.0, -1.0, 0.3],
        setpoint: [0.0, 0.0, -1.0, 0.3],
        zeta: 20.0,
        xi: 0.0,
        forces: [5.0; 4],
        lateness_ns: 40_000,
        exec_ns: 12_000,
        input_age_ns: 600_000,
        mode: ControllerMode::Normal as u8,
        failsafe: 0,
        failsafe_reason: 0,
        position_valid: 1,
        saturated: 0,
        reserved: [0; 3],
    }
}

pub fn health(seq: u64) -> HealthStats {
    HealthStats {
        header: hdr(seq),
        cycles: 1000,
        misses: 3,
        overruns: 1,
        skipped_periods: 2,
        seq_gaps: 4,
        rejected: 5,
        lateness_p50_ns: 30_000,
        lateness_p99_ns: 200_000,
        lateness_max_ns: 9_000_000,
        faults: 1,
        instance: 0,
        process: ProcessKind::Controller as u8,
        mode: ControllerMode::Normal as u8,
        reserved: [0; 6],
    }
}

pub fn control(seq: u64) -> RunControl {
    RunControl {
        header: hdr(seq),
        start_ns: 5_000_000_000,
        scenario_time_ns: 1_000_000,
        stop: 0,
        reserved: [0; 7],
    }
}

pub fn measured(seq: u64) -> StateMeasurement {
    StateMeasurement {
        header: hdr(seq),
        position: [0.0, 0.0, -1.0],
        velocity: [0.1, 0.0, 0.0],
        euler: [0.0, 0.0, 0.3],
        rates: [0.0; 3],
        acceleration: [0.0, 0.0, 0.1],
    }
}
