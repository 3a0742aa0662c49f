//! The topics' payloads. Units SI, NED inertial frame, ZYX Euler angles, f64.
//!
//! Layout rules: `#[repr(C)]`, the [`Header`] first, `u8` fields last followed by explicit
//! `reserved` bytes so there is no hidden padding and the size (part of iceoryx2's type
//! identity) is visible (`bytemuck::Pod` checks it at compile time). Flags and enums are `u8`, never `bool` or Rust enums: a foreign or
//! corrupt writer could put any byte in shared memory, and only a `u8` can hold it safely.
//!
//! Range limits are sanity bounds against absurd data (a sign error, an uninitialized
//! sample), not flight envelopes.

use crate::header::Header;
use crate::invalid::{check, check_flag, InvalidReason};
use crate::names::Topic;
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::*;
use serde::Serialize;

pub const POSITION_LIMIT_M: f64 = 1.0e5;
pub const VELOCITY_LIMIT_MPS: f64 = 1.0e3;
/// Euler angles are not wrapped by the plant, so the bound is loose.
pub const ANGLE_LIMIT_RAD: f64 = 1.0e3;
pub const RATE_LIMIT_RADPS: f64 = 1.0e3;
pub const ACCEL_LIMIT_MPS2: f64 = 1.0e4;
/// Magnetometer / heading reference, normalized (unit vector, some noise).
pub const HEADING_REF_LIMIT: f64 = 10.0;
pub const FORCE_LIMIT_N: f64 = 1.0e4;
/// Disturbance estimates b̂ (m/s⁴ for position chains, rad/s² for yaw): ESO transients are big.
pub const B_HAT_LIMIT: f64 = 1.0e9;
pub const SCENARIO_TIME_LIMIT_S: f64 = 1.0e7;

macro_rules! impl_message {
    ($t:ty, $topic:expr) => {
        impl $crate::header::Message for $t {
            const TOPIC: $crate::names::Topic = $topic;
            fn header(&self) -> &$crate::header::Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut $crate::header::Header {
                &mut self.header
            }
            fn validate_payload(&self) -> Result<(), $crate::invalid::InvalidReason> {
                self.check_payload()
            }
        }
    };
}
pub(crate) use impl_message;

/// Index of each state component in [`TruthState::state`] (the plant's vector order).
pub mod state_index {
    pub const POSITION: usize = 0;
    pub const EULER: usize = 3;
    pub const VELOCITY: usize = 6;
    pub const RATES: usize = 9;
}

/// The plant's true state (plant → sensors, recorder), at the plant rate.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::TruthState")]
pub struct TruthState {
    pub header: Header,
    /// Scenario time (s) of the sample.
    pub t: f64,
    /// `[x, y, z, roll, pitch, yaw, u, v, w, p, q, r]`: NED position (m), ZYX Euler angles
    /// (rad), NED velocity (m/s), body rates (rad/s), as `plant_sim::dynamics::PlantState`.
    pub state: [f64; 12],
    /// NED kinematic acceleration d²p/dt² (m/s²); the IMU emulator forms the specific force
    /// from it as Rᵀ(a − g).
    pub accel_ned: [f64; 3],
}

impl TruthState {
    fn part(&self, at: usize) -> [f64; 3] {
        [self.state[at], self.state[at + 1], self.state[at + 2]]
    }
    pub fn position(&self) -> [f64; 3] {
        self.part(state_index::POSITION)
    }
    pub fn euler(&self) -> [f64; 3] {
        self.part(state_index::EULER)
    }
    pub fn velocity(&self) -> [f64; 3] {
        self.part(state_index::VELOCITY)
    }
    pub fn rates(&self) -> [f64; 3] {
        self.part(state_index::RATES)
    }

    fn check_payload(&self) -> Result<(), InvalidReason> {
        check("t", &[self.t], SCENARIO_TIME_LIMIT_S, "|t| <= 1e7 s")?;
        check(
            "state.position",
            &self.position(),
            POSITION_LIMIT_M,
            "|x| <= 1e5 m",
        )?;
        check(
            "state.euler",
            &self.euler(),
            ANGLE_LIMIT_RAD,
            "|angle| <= 1e3 rad",
        )?;
        check(
            "state.velocity",
            &self.velocity(),
            VELOCITY_LIMIT_MPS,
            "|v| <= 1e3 m/s",
        )?;
        check(
            "state.rates",
            &self.rates(),
            RATE_LIMIT_RADPS,
            "|w| <= 1e3 rad/s",
        )?;
        check(
            "accel_ned",
            &self.accel_ned,
            ACCEL_LIMIT_MPS2,
            "|a| <= 1e4 m/s²",
        )
    }
}
impl_message!(TruthState, Topic::Truth);

/// One IMU sample (sensors → controller), body frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::ImuSample")]
pub struct ImuSample {
    pub header: Header,
    /// Angular rate p, q, r (rad/s).
    pub gyro: [f64; 3],
    /// Specific force (m/s²): acceleration minus gravity, in the body frame (hover: ≈ -g on z).
    pub accel: [f64; 3],
    /// Heading reference: magnetic-north unit vector in the body frame (yaw observability).
    /// All zeros: no heading reference in this sample (magnetometer lost); a field vector is
    /// never zero, and the gyro and accelerometer stay usable.
    pub mag: [f64; 3],
}

impl ImuSample {
    fn check_payload(&self) -> Result<(), InvalidReason> {
        check("gyro", &self.gyro, RATE_LIMIT_RADPS, "|w| <= 1e3 rad/s")?;
        check("accel", &self.accel, ACCEL_LIMIT_MPS2, "|f| <= 1e4 m/s²")?;
        check(
            "mag",
            &self.mag,
            HEADING_REF_LIMIT,
            "|m| <= 10 (normalized)",
        )
    }
}
impl_message!(ImuSample, Topic::Imu);

/// `GpsSample::valid` bit: `pos_ned` is a fix.
pub const GPS_POS_VALID: u8 = 1;
/// `GpsSample::valid` bit: `vel_ned` is valid.
pub const GPS_VEL_VALID: u8 = 2;

/// One GPS fix (sensors → controller), NED.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::GpsSample")]
pub struct GpsSample {
    pub header: Header,
    pub pos_ned: [f64; 3],
    pub vel_ned: [f64; 3],
    /// Bit set of [`GPS_POS_VALID`], [`GPS_VEL_VALID`]. Invalid parts must still be finite
    /// (write 0), so no NaN can leak through a consumer that forgets the flag.
    pub valid: u8,
    pub reserved: [u8; 7],
}

impl GpsSample {
    pub fn position_valid(&self) -> bool {
        self.valid & GPS_POS_VALID != 0
    }
    pub fn velocity_valid(&self) -> bool {
        self.valid & GPS_VEL_VALID != 0
    }

    fn check_payload(&self) -> Result<(), InvalidReason> {
        if self.valid & !(GPS_POS_VALID | GPS_VEL_VALID) != 0 {
            return Err(InvalidReason::BadEnum {
                field: "valid",
                value: self.valid,
            });
        }
        check("pos_ned", &self.pos_ned, POSITION_LIMIT_M, "|x| <= 1e5 m")?;
        check(
            "vel_ned",
            &self.vel_ned,
            VELOCITY_LIMIT_MPS,
            "|v| <= 1e3 m/s",
        )
    }
}
impl_message!(GpsSample, Topic::Gps);

/// Barometric altitude limit (m): beyond it the sample is garbage.
pub const ALTITUDE_LIMIT_M: f64 = 1.0e5;

/// One barometer sample (sensors → controller): pressure altitude, up, with the sensor's bias.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::BaroSample")]
pub struct BaroSample {
    pub header: Header,
    pub altitude_m: f64,
}

impl BaroSample {
    fn check_payload(&self) -> Result<(), InvalidReason> {
        check(
            "altitude_m",
            &[self.altitude_m],
            ALTITUDE_LIMIT_M,
            "|h| <= 1e5 m",
        )
    }
}
impl_message!(BaroSample, Topic::Baro);

/// The sampled true state as the controller's measurement (sensors → controller), for the
/// `truth` sensor profile: what the lockstep run hands the controller without emulated sensors.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::StateMeasurement")]
pub struct StateMeasurement {
    pub header: Header,
    /// NED position (m), velocity (m/s), ZYX Euler angles (rad), body rates (rad/s) and NED
    /// acceleration (m/s²).
    pub position: [f64; 3],
    pub velocity: [f64; 3],
    pub euler: [f64; 3],
    pub rates: [f64; 3],
    pub acceleration: [f64; 3],
}

impl StateMeasurement {
    fn check_payload(&self) -> Result<(), InvalidReason> {
        check("position", &self.position, POSITION_LIMIT_M, "|x| <= 1e5 m")?;
        check(
            "velocity",
            &self.velocity,
            VELOCITY_LIMIT_MPS,
            "|v| <= 1e3 m/s",
        )?;
        check("euler", &self.euler, ANGLE_LIMIT_RAD, "|angle| <= 1e3 rad")?;
        check("rates", &self.rates, RATE_LIMIT_RADPS, "|w| <= 1e3 rad/s")?;
        check(
            "acceleration",
            &self.acceleration,
            ACCEL_LIMIT_MPS2,
            "|a| <= 1e4 m/s²",
        )
    }
}
impl_message!(StateMeasurement, Topic::Measured);

/// A `#[repr(u8)]` enum a message carries as its byte, and its one decoder from that byte
/// (`None` for a byte that names no variant: the validators refuse it).
macro_rules! wire_enum {
    ($(#[$m:meta])* pub enum $name:ident { $($(#[$vm:meta])* $var:ident = $val:literal,)+ }) => {
        $(#[$m])*
        #[repr(u8)]
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum $name {
            $($(#[$vm])* $var = $val,)+
        }

        impl $name {
            pub fn from_u8(v: u8) -> Option<Self> {
                match v {
                    $($val => Some(Self::$var),)+
                    _ => None,
                }
            }
        }
    };
}

wire_enum! {
    /// What the rotors are told to do.
    pub enum MotorMode {
        /// Rotors off (before start, after stop).
        Disarmed = 0,
        /// Normal control.
        Normal = 1,
        /// The controller is in a failsafe (descent); forces are still applied.
        Failsafe = 2,
    }
}

/// Rotor force command (controller → plant).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::MotorCommand")]
pub struct MotorCommand {
    pub header: Header,
    /// f1..f4 (N), unclipped: the plant clips to [0, f_max] as physics does.
    pub rotor_forces: [f64; 4],
    /// `stamp_ns` of the newest sensor sample the command was computed from (0 if none), so
    /// the plant can measure sensor-to-actuator latency.
    pub source_stamp_ns: u64,
    /// A [`MotorMode`].
    pub mode: u8,
    pub reserved: [u8; 7],
}

impl MotorCommand {
    pub fn mode(&self) -> Option<MotorMode> {
        MotorMode::from_u8(self.mode)
    }

    fn check_payload(&self) -> Result<(), InvalidReason> {
        if self.mode().is_none() {
            return Err(InvalidReason::BadEnum {
                field: "mode",
                value: self.mode,
            });
        }
        check(
            "rotor_forces",
            &self.rotor_forces,
            FORCE_LIMIT_N,
            "|f| <= 1e4 N",
        )
    }
}
impl_message!(MotorCommand, Topic::Motor);

wire_enum! {
    /// The controller's operating mode (reaction to failures, DESIGN.md "Failure is a feature").
    pub enum ControllerMode {
        /// Waiting for the first samples or the start instant.
        Startup = 0,
        Normal = 1,
        /// Stale IMU: hold the last command.
        Hold = 2,
        /// Stale or absurd GPS: IMU dead reckoning.
        DeadReckon = 3,
        FailsafeDescent = 4,
        /// Failsafe on the ground: rotors off.
        MotorsOff = 5,
        /// Position lost (GPS invalid), IMU fresh: the law holds the position where it was lost,
        /// on the dead-reckoned estimate, for a limited time.
        PositionHold = 6,
    }
}

wire_enum! {
    /// Why the controller is in a failsafe ([`ControllerTelemetry::failsafe_reason`]).
    pub enum FailsafeReason {
        None = 0,
        /// The newest IMU sample (or sampled-truth measurement) is older than the limit.
        ImuStale = 1,
        /// The estimator's `position_valid` dropped (GPS lost beyond its timeout).
        GpsInvalid = 2,
        /// The deadline monitor escalated (consecutive misses, action `failsafe`).
        DeadlineEscalation = 3,
    }
}

impl FailsafeReason {
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::ImuStale => "imu_stale",
            Self::GpsInvalid => "gps_invalid",
            Self::DeadlineEscalation => "deadline_escalation",
        }
    }
}

/// One control cycle as the controller saw it (controller → recorder).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::ControllerTelemetry")]
pub struct ControllerTelemetry {
    pub header: Header,
    /// Scenario time of the cycle (s): its boundary index times the control period.
    pub t: f64,
    /// Estimated NED position (m).
    pub position: [f64; 3],
    /// Estimated NED velocity (m/s).
    pub velocity: [f64; 3],
    /// Estimated roll, pitch, yaw (rad).
    pub euler: [f64; 3],
    /// Disturbance estimates b̂ used by the law (x, y, z, ψ chains).
    pub b_hat: [f64; 4],
    /// Shaped reference χ1 (x, y, z, ψ).
    pub chi1: [f64; 4],
    /// Raw set-point (x, y, z, ψ).
    pub setpoint: [f64; 4],
    /// Thrust state ζ (N) and its derivative ξ (N/s).
    pub zeta: f64,
    pub xi: f64,
    /// Commanded rotor forces f1..f4 (N).
    pub forces: [f64; 4],
    /// Wake-up lateness of this cycle and execution time of the previous one (ns).
    pub lateness_ns: u64,
    pub exec_ns: u64,
    /// Age of the newest IMU sample (or measurement) at the cycle's scheduled start (ns): the
    /// age the failsafe decision uses (older than 3 periods = lost). `u64::MAX` before any.
    pub input_age_ns: u64,
    /// A [`ControllerMode`].
    pub mode: u8,
    /// 1 while a failsafe is active.
    pub failsafe: u8,
    /// A [`FailsafeReason`].
    pub failsafe_reason: u8,
    /// 1 while the estimator's position is valid (always 1 on sampled truth).
    pub position_valid: u8,
    /// 1 when a commanded rotor force is outside [0, f_max].
    pub saturated: u8,
    pub reserved: [u8; 3],
}

impl ControllerTelemetry {
    pub fn mode(&self) -> Option<ControllerMode> {
        ControllerMode::from_u8(self.mode)
    }

    pub fn reason(&self) -> Option<FailsafeReason> {
        FailsafeReason::from_u8(self.failsafe_reason)
    }

    fn check_payload(&self) -> Result<(), InvalidReason> {
        if self.mode().is_none() {
            return Err(InvalidReason::BadEnum {
                field: "mode",
                value: self.mode,
            });
        }
        if self.reason().is_none() {
            return Err(InvalidReason::BadEnum {
                field: "failsafe_reason",
                value: self.failsafe_reason,
            });
        }
        check_flag("failsafe", self.failsafe)?;
        check_flag("position_valid", self.position_valid)?;
        check_flag("saturated", self.saturated)?;
        check("t", &[self.t], SCENARIO_TIME_LIMIT_S, "|t| <= 1e7 s")?;
        check("position", &self.position, POSITION_LIMIT_M, "|x| <= 1e5 m")?;
        check(
            "velocity",
            &self.velocity,
            VELOCITY_LIMIT_MPS,
            "|v| <= 1e3 m/s",
        )?;
        check("euler", &self.euler, ANGLE_LIMIT_RAD, "|angle| <= 1e3 rad")?;
        check("b_hat", &self.b_hat, B_HAT_LIMIT, "|b| <= 1e9")?;
        check("chi1", &self.chi1, POSITION_LIMIT_M, "|chi| <= 1e5")?;
        check("setpoint", &self.setpoint, POSITION_LIMIT_M, "|sp| <= 1e5")?;
        check("zeta", &[self.zeta], FORCE_LIMIT_N, "|zeta| <= 1e4 N")?;
        check("xi", &[self.xi], B_HAT_LIMIT, "|xi| <= 1e9 N/s")?;
        check("forces", &self.forces, FORCE_LIMIT_N, "|f| <= 1e4 N")
    }
}
impl_message!(ControllerTelemetry, Topic::Telemetry);

wire_enum! {
    /// Which process a [`HealthStats`] comes from.
    pub enum ProcessKind {
        Supervisor = 0,
        Plant = 1,
        Sensors = 2,
        Controller = 3,
    }
}

/// Running counters of one process (every process → supervisor), at about 1 Hz.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::HealthStats")]
pub struct HealthStats {
    pub header: Header,
    pub cycles: u64,
    pub misses: u64,
    pub overruns: u64,
    pub skipped_periods: u64,
    /// Sequence gaps seen on the process's inputs.
    pub seq_gaps: u64,
    /// Input messages refused by `validate`.
    pub rejected: u64,
    /// Wake-up lateness so far (ns).
    pub lateness_p50_ns: u64,
    pub lateness_p99_ns: u64,
    pub lateness_max_ns: u64,
    /// Process-specific fault events so far: stale-command timeouts (plant), failsafe entries
    /// (controller), truth gaps (sensors).
    pub faults: u64,
    /// Which start of the process this is (0 = first, n = n-th restart by the supervisor).
    pub instance: u64,
    /// A [`ProcessKind`].
    pub process: u8,
    /// Process-specific state: 1 = stale command applied (plant), a [`ControllerMode`]
    /// (controller), 0 otherwise.
    pub mode: u8,
    pub reserved: [u8; 6],
}

impl HealthStats {
    pub fn process(&self) -> Option<ProcessKind> {
        ProcessKind::from_u8(self.process)
    }

    fn check_payload(&self) -> Result<(), InvalidReason> {
        if self.process().is_none() {
            return Err(InvalidReason::BadEnum {
                field: "process",
                value: self.process,
            });
        }
        if !(self.lateness_p50_ns <= self.lateness_p99_ns
            && self.lateness_p99_ns <= self.lateness_max_ns)
        {
            return Err(InvalidReason::OutOfRange {
                field: "lateness",
                allowed: "p50 <= p99 <= max",
            });
        }
        if self.misses > self.cycles || self.overruns > self.cycles {
            return Err(InvalidReason::OutOfRange {
                field: "misses/overruns",
                allowed: "<= cycles",
            });
        }
        Ok(())
    }
}
impl_message!(HealthStats, Topic::Health);

/// Run control (supervisor → every process).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::RunControl")]
pub struct RunControl {
    pub header: Header,
    /// The shared start instant t0 (CLOCK_MONOTONIC ns): scenario time is `now - t0`, and
    /// every periodic loop aligns its boundaries to it.
    pub start_ns: u64,
    /// The supervisor's scenario time at publish (ns since `start_ns`, 0 before the start).
    pub scenario_time_ns: u64,
    /// 1 = stop now (clean shutdown).
    pub stop: u8,
    pub reserved: [u8; 7],
}

impl RunControl {
    pub fn stop_requested(&self) -> bool {
        self.stop == 1
    }

    fn check_payload(&self) -> Result<(), InvalidReason> {
        check_flag("stop", self.stop)?;
        if self.start_ns == 0 {
            return Err(InvalidReason::OutOfRange {
                field: "start_ns",
                allowed: "> 0 (a CLOCK_MONOTONIC instant)",
            });
        }
        Ok(())
    }
}
impl_message!(RunControl, Topic::Control);

/// The run clock's offset from the host clock (the plant side's bridge → that host's
/// processes, issue 15): D(h) = `offset_ns` + `rate_ppb`·(h − `anchor_host_ns`)/1e9, and each
/// process's run clock is h − D(h) (`rt_runtime::clock`). The bridge steers D so that the run
/// clock keeps the controller's rate. Never relayed.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::RunClockOffset")]
pub struct RunClockOffset {
    /// `stamp_ns`: when it was published, on the run clock; `seq`: the update's number.
    pub header: Header,
    pub line: crate::RunOffset,
}

/// Largest |rate| of a run-clock offset (ppb): 1000 ppm.
pub const RUN_CLOCK_MAX_RATE_PPB: i64 = 1_000_000;

impl RunClockOffset {
    fn check_payload(&self) -> Result<(), InvalidReason> {
        if self.line.rate_ppb.abs() > RUN_CLOCK_MAX_RATE_PPB {
            return Err(InvalidReason::OutOfRange {
                field: "run_clock.rate_ppb",
                allowed: "-1000000..=1000000 ppb (1000 ppm)",
            });
        }
        if self.line.anchor_host_ns == 0 {
            return Err(InvalidReason::OutOfRange {
                field: "run_clock.anchor_host_ns",
                allowed: "> 0 (a host clock instant)",
            });
        }
        Ok(())
    }
}
impl_message!(RunClockOffset, Topic::RunClock);

/// Version of the checkpoint's word layout: bumped whenever the state visited changes, so a
/// controller of another build refuses the checkpoint instead of misreading it.
pub const CHECKPOINT_VERSION: u32 = 2;
/// Capacity of a checkpoint (64-bit words): 32 KiB.
pub const CHECKPOINT_WORDS: usize = 4096;

/// The controller task's whole dynamic state after a cycle (controller → a restarted
/// controller): estimator, observers, shapers, dynamic extension, failsafe and flight mode, as
/// `control_core::snapshot` words. A controller started in place of a crashed one resumes from
/// the newest one it validates.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("quad::ControllerCheckpoint")]
pub struct ControllerCheckpoint {
    /// `stamp_ns`: the cycle's scheduled instant.
    pub header: Header,
    pub version: u32,
    /// Words of `words` in use.
    pub len: u32,
    /// Digest of the controller's configuration: a checkpoint is resumed only by a controller
    /// configured the same way.
    pub config_digest: u64,
    /// The cycle's boundary index.
    pub cycle_index: u64,
    /// Stamp of the newest input the state includes (ns).
    pub newest_input_ns: u64,
    pub words: [u64; CHECKPOINT_WORDS],
}

impl ControllerCheckpoint {
    pub const EMPTY: Self = Self {
        header: Header {
            run_id: 0,
            seq: 0,
            stamp_ns: 0,
            publish_ns: 0,
        },
        version: CHECKPOINT_VERSION,
        len: 0,
        config_digest: 0,
        cycle_index: 0,
        newest_input_ns: 0,
        words: [0; CHECKPOINT_WORDS],
    };

    /// The words in use.
    pub fn state(&self) -> &[u64] {
        &self.words[..(self.len as usize).min(CHECKPOINT_WORDS)]
    }

    fn check_payload(&self) -> Result<(), InvalidReason> {
        if self.version != CHECKPOINT_VERSION {
            return Err(InvalidReason::OutOfRange {
                field: "checkpoint.version",
                allowed: "this build's CHECKPOINT_VERSION",
            });
        }
        if self.len as usize > CHECKPOINT_WORDS || self.len == 0 {
            return Err(InvalidReason::OutOfRange {
                field: "checkpoint.len",
                allowed: "1..=4096 words",
            });
        }
        Ok(())
    }
}
impl_message!(ControllerCheckpoint, Topic::Checkpoint);

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, size_of};

    #[test]
    fn layouts_have_no_hidden_padding() {
        // Sum of field sizes == struct size: the reserved bytes fill every gap.
        assert_eq!(size_of::<Header>(), 32);
        assert_eq!(size_of::<TruthState>(), 32 + 8 + 12 * 8 + 3 * 8);
        assert_eq!(size_of::<ImuSample>(), 32 + 9 * 8);
        assert_eq!(size_of::<GpsSample>(), 32 + 6 * 8 + 8);
        assert_eq!(size_of::<MotorCommand>(), 32 + 4 * 8 + 8 + 8);
        assert_eq!(size_of::<ControllerTelemetry>(), 32 + 28 * 8 + 3 * 8 + 8);
        assert_eq!(size_of::<StateMeasurement>(), 32 + 15 * 8);
        assert_eq!(size_of::<HealthStats>(), 32 + 11 * 8 + 8);
        assert_eq!(size_of::<RunControl>(), 32 + 2 * 8 + 8);
        assert_eq!(align_of::<ControllerTelemetry>(), 8);
    }

    #[test]
    fn type_names_are_pinned() {
        // SAFETY: type_name only returns the pinned string.
        unsafe {
            assert_eq!(TruthState::type_name(), "quad::TruthState");
            assert_eq!(ImuSample::type_name(), "quad::ImuSample");
            assert_eq!(GpsSample::type_name(), "quad::GpsSample");
            assert_eq!(MotorCommand::type_name(), "quad::MotorCommand");
            assert_eq!(
                ControllerTelemetry::type_name(),
                "quad::ControllerTelemetry"
            );
            assert_eq!(HealthStats::type_name(), "quad::HealthStats");
            assert_eq!(RunControl::type_name(), "quad::RunControl");
            assert_eq!(StateMeasurement::type_name(), "quad::StateMeasurement");
        }
    }

    #[test]
    fn enums_round_trip_through_u8() {
        for m in [MotorMode::Disarmed, MotorMode::Normal, MotorMode::Failsafe] {
            assert_eq!(MotorMode::from_u8(m as u8), Some(m));
        }
        assert_eq!(MotorMode::from_u8(3), None);
        for m in 0..7 {
            assert_eq!(ControllerMode::from_u8(m).map(|x| x as u8), Some(m));
        }
        assert_eq!(ControllerMode::from_u8(7), None);
        for r in 0..4 {
            assert_eq!(FailsafeReason::from_u8(r).map(|x| x as u8), Some(r));
        }
        assert_eq!(FailsafeReason::from_u8(4), None);
        for p in 0..4 {
            assert_eq!(ProcessKind::from_u8(p).map(|x| x as u8), Some(p));
        }
        assert_eq!(ProcessKind::from_u8(4), None);
    }
}
