//! The controller process's cycle, pure: the same estimator and control law the lockstep runner
//! composes, plus input freshness, the failsafe and the mode logic of real-time mode.
//!
//! One call of [`ControllerTask::cycle`] per period. It gets the messages drained at the start
//! of the cycle (IMU and GPS from the emulated sensors, or the sampled-truth measurement) and
//! returns the motor command and the telemetry to publish. No clock, no I/O, no allocation in
//! steady state (the one exception: re-initializing the estimator after a long sensor outage
//! builds a new one, see [`ControllerTask::cycle`]).
//!
//! Order of inputs. The lockstep runner offers, at each plant step, the GPS samples delivered by
//! then and then the IMU sample of that step. The sensors process publishes in exactly that
//! order, so merging the drained IMU and GPS samples by their publication stamp replays it.

use control_core::config::{ConfigError, ControllerConfig};
use control_core::controller::{
    ControlInput, ControlOutput, Controller, ControllerKind, Measurement,
};
use control_core::estimator::config::{BaroNoise, GpsNoise};
use control_core::estimator::{
    BaroReading, Estimator, EstimatorConfig, GpsReading, ImuReading, RejectCounts,
};
use control_core::failsafe::{Failsafe, FailsafeConfig, FailsafePhase, FailsafeSensing};
use control_core::flight_mode::{Action, FailsafeCause, FlightMode, Inputs, Means};
use control_core::model::VehicleParams;
pub use control_core::setpoint::SetpointChange;
use control_core::snapshot::{Snapshot, SnapshotError, Snapshotable};
use control_core::stall::StallLedger;
use msgs::{
    BaroSample, ControllerCheckpoint, ControllerMode, ControllerTelemetry, FailsafeReason,
    GpsSample, Header, ImuSample, InvalidReason, Message, MotorCommand, MotorMode,
    StateMeasurement,
};
use nalgebra::{Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// Where the controller's measurement comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MeasurementSource {
    /// Sampled true state (`sensors = truth`), on the `measured` topic.
    Truth,
    /// The estimator on emulated IMU + GPS.
    Estimator,
}

/// The GPS receiver's data-sheet noise (the estimator's assumption where its config is silent).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpsSheet {
    pub position_std_h: f64,
    pub position_std_v: f64,
    pub velocity_std: f64,
    /// The vertical noise to assume while a barometer aids the vertical (absent: unaided).
    #[serde(default)]
    pub position_std_v_aided: Option<f64>,
}

/// Most control instants caught up in one cycle.
pub const MAX_CATCH_UP_STEPS: u64 = 25;

fn three() -> f64 {
    3.0
}
fn five() -> u32 {
    5
}
fn one_s() -> f64 {
    1.0
}
fn tenth() -> f64 {
    0.1
}
/// Time constant of the trim torque's low-pass (s): long against the law's torque noise (its
/// residue after 1 s is ~0.007 N·m on the paper sensors), short against the disturbances'
/// changes (the paper's moments vary at 0.1 rad/s).
const TRIM_TAU_S: f64 = 1.0;

/// How far off its instant an input may be stamped and still be that instant's (ns): stamped
/// up to this much before, it completes the instant; up to this much after, it does not close
/// the instant (step it with the sample before). On one host the inputs are stamped on the
/// instants exactly; across hosts (issue 15) their stamps are mapped through a measured clock
/// offset that wanders by tens of µs, and exact comparisons then, with the offset moved one
/// way since the run's t0 was mapped, left every instant incomplete (the last command held in
/// 763 of 2018 cycles), and with it moved the other way, stepped every instant on the sample
/// before (a period of extra delay; the vehicle oscillated at 6 rad/s and crashed). Less than
/// half the finest spacing of the inputs' stamps (0.5 ms: the 1 kHz IMU, and the GPS half a
/// step early), so a run on one host, lockstep included, steps exactly as before.
const INSTANT_TOLERANCE_NS: u64 = 250_000;

/// Attitude envelope for leaving a failsafe whose descent law flew the vehicle: roll and pitch
/// (rad) and body-rate norm (rad/s).
const RECOVERY_TILT_RAD: f64 = 0.2;
const RECOVERY_RATE_RADPS: f64 = 1.0;

fn ten_s() -> f64 {
    10.0
}

/// Everything the controller process needs, self-contained (the supervisor derives it from
/// the scenario; the controller never reads simulator types).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerTaskConfig {
    /// A `ControllerKind` name: `adrc`, `fl` or `cascade`.
    pub controller_kind: String,
    pub vehicle: VehicleParams,
    pub controller: ControllerConfig,
    pub estimator: EstimatorConfig,
    pub source: MeasurementSource,
    /// Sensor profile name, for reports.
    pub sensors_profile: String,
    pub gps_noise: GpsSheet,
    /// The barometer's data sheet, when the vehicle has one.
    #[serde(default)]
    pub baro: Option<BaroNoise>,
    pub gps_latency_s: f64,
    pub gps_period_s: f64,
    pub mag_field_ned: [f64; 3],
    /// Measurement ranges (±) of the gyro (rad/s) and accelerometer (m/s²): a sample at them
    /// was clipped and the estimator's gate rejects it as saturated. None: the gate's default.
    #[serde(default)]
    pub imu_ranges: Option<[f64; 2]>,
    pub initial_position: [f64; 3],
    pub initial_yaw: f64,
    pub setpoints: Vec<SetpointChange>,
    /// The set-points repeat with this period (s) when given (a looped mission).
    #[serde(default)]
    pub mission_period_s: Option<f64>,
    #[serde(default)]
    pub failsafe: FailsafeConfig,
    /// The newest input older than this many control periods is lost (failsafe).
    #[serde(default = "three")]
    pub stale_periods: f64,
    /// A failsafe for stale input first holds the last command this long (s), then flies the
    /// descent law: a stall of the producers shorter than this leaves the law in step.
    #[serde(default = "tenth")]
    pub failsafe_hold_s: f64,
    /// Consecutive cycles of fresh, valid data before the failsafe is left.
    #[serde(default = "five")]
    pub recovery_cycles: u32,
    /// An IMU outage up to this long (s) is bridged by holding the next sample over the
    /// missing instants; a longer one re-initializes the estimator from the next GPS fix.
    #[serde(default = "one_s")]
    pub reinit_after_s: f64,
    /// Position lost (GPS invalid) with the IMU fresh: the law holds the position where it was
    /// lost, on the estimator's dead reckoning, this long (s) after the GPS timeout before the
    /// descent law takes over. The level descent drifts with any wind (15 m in 5 s with the
    /// paper's 1 N); dead reckoning stays within decimetres for seconds and the ESOs keep
    /// compensating the wind. 0: descend at once.
    #[serde(default = "ten_s")]
    pub position_hold_s: f64,
}

impl ControllerTaskConfig {
    pub fn kind(&self) -> Result<ControllerKind, ConfigError> {
        ControllerKind::parse(&self.controller_kind).ok_or_else(|| {
            let allowed: Vec<&str> = ControllerKind::ALL.iter().map(|k| k.name()).collect();
            ConfigError::new(
                "controller_kind",
                &self.controller_kind,
                "unknown controller",
                allowed.join(", "),
            )
        })
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.kind()?;
        self.failsafe.validate()?;
        self.estimator.validate()?;
        let pos = |f: &str, v: f64, hi: f64| {
            if v.is_finite() && v > 0.0 && v <= hi {
                Ok(())
            } else {
                Err(ConfigError::new(
                    f,
                    v,
                    "out of range",
                    format!("0 < {f} <= {hi}"),
                ))
            }
        };
        pos("stale_periods", self.stale_periods, 1000.0)?;
        pos("reinit_after_s", self.reinit_after_s, 60.0)?;
        if !(self.position_hold_s.is_finite() && (0.0..=600.0).contains(&self.position_hold_s)) {
            return Err(ConfigError::new(
                "position_hold_s",
                self.position_hold_s,
                "out of range",
                "0 <= position_hold_s <= 600",
            ));
        }
        if !(self.failsafe_hold_s.is_finite() && (0.0..=10.0).contains(&self.failsafe_hold_s)) {
            return Err(ConfigError::new(
                "failsafe_hold_s",
                self.failsafe_hold_s,
                "out of range",
                "0 <= failsafe_hold_s <= 10",
            ));
        }
        pos("gps_period_s", self.gps_period_s, 10.0)?;
        if let Some([gyro, accel]) = self.imu_ranges {
            pos("imu_ranges[0]", gyro, 1e3)?;
            pos("imu_ranges[1]", accel, 1e4)?;
        }
        if !(self.gps_latency_s.is_finite() && (0.0..=1.0).contains(&self.gps_latency_s)) {
            return Err(ConfigError::new(
                "gps_latency_s",
                self.gps_latency_s,
                "out of range",
                "0 <= gps_latency_s <= 1",
            ));
        }
        if self.recovery_cycles == 0 {
            return Err(ConfigError::new(
                "recovery_cycles",
                0,
                "out of range",
                "1..=4294967295",
            ));
        }
        Ok(())
    }

    /// Raw set-point at scenario time `t` (the scenario's rule: every change up to `t` applied,
    /// within the mission period when the mission repeats).
    pub fn setpoint_at(&self, t: f64) -> Vector4<f64> {
        let p = self.initial_position;
        control_core::setpoint::setpoint_at(
            Vector4::new(p[0], p[1], p[2], self.initial_yaw),
            &self.setpoints,
            self.mission_period_s,
            t,
        )
    }
}

/// What one cycle got: its boundary and the messages drained at its start, in arrival order.
#[derive(Debug, Clone, Copy)]
pub struct CycleInput<'a> {
    /// Boundary index since the start instant: scenario time is `index · period`.
    pub index: u64,
    pub scheduled_ns: u64,
    pub woke_ns: u64,
    pub lateness_ns: u64,
    /// Execution time of the previous cycle (ns).
    pub prev_exec_ns: u64,
    pub imu: &'a [ImuSample],
    pub gps: &'a [GpsSample],
    pub measured: &'a [StateMeasurement],
    pub baro: &'a [BaroSample],
}

#[derive(Debug, Clone, Copy)]
pub struct CycleOutput {
    pub command: MotorCommand,
    pub telemetry: ControllerTelemetry,
    /// Age of the newest input at the wake-up (ns), if any input ever arrived.
    pub input_age_ns: Option<u64>,
}

/// Running counters of the task, for the process report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct TaskCounters {
    pub cycles: u64,
    pub normal_cycles: u64,
    /// Cycles whose own sample was late (held the last command).
    pub hold_cycles: u64,
    pub failsafe_cycles: u64,
    pub motors_off_cycles: u64,
    pub failsafe_entries: u64,
    pub failsafe_exits: u64,
    /// Failsafe cycles the law held the dead-reckoned position (GPS lost).
    pub position_hold_cycles: u64,
    pub entries_imu_stale: u64,
    pub entries_gps_invalid: u64,
    pub entries_deadline: u64,
    pub escalations: u64,
    pub estimator_reinits: u64,
    pub law_resets: u64,
    /// Law steps (one per control instant with data; more than one in a cycle after a late
    /// sample).
    pub law_steps: u64,
    /// Control instants the law skipped (backlog beyond the catch-up limit, failsafe).
    pub instants_skipped: u64,
    pub imu_used: u64,
    /// Samples held over a short IMU outage.
    pub imu_held: u64,
    pub imu_refused: u64,
    pub gps_used: u64,
    pub gps_refused: u64,
    pub baro_used: u64,
    pub baro_refused: u64,
    pub measurements_used: u64,
    /// Law steps with no measurement of their instant (the last one held; the observers
    /// predicted without correcting): samples lost or later than the instant's wait.
    pub held_measurements: u64,
    /// 1 when this instance resumed a crashed one's checkpoint.
    pub resumed: u64,
}

/// Why a restarted controller did not resume a checkpoint (it then cold-starts: the estimator
/// from the next GPS fix, the law on the moving vehicle).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResumeError {
    #[error("controller configuration: {0}")]
    Config(#[from] ConfigError),
    #[error("checkpoint refused: {0}")]
    Invalid(InvalidReason),
    #[error(
        "checkpoint is of another configuration (digest {got:#x}, this controller's {expected:#x})"
    )]
    OtherConfig { got: u64, expected: u64 },
    #[error("checkpoint is {age_s:.3} s old (allowed: <= reinit_after_s = {max_s} s)")]
    TooOld { age_s: f64, max_s: f64 },
    #[error("checkpoint state: {0}")]
    State(#[from] SnapshotError),
    #[error("checkpoint attitude disagrees with the fresh IMU's magnetometer by {angle_rad:.2} rad (allowed: <= {max_rad} rad)")]
    Inconsistent { angle_rad: f64, max_rad: f64 },
}

/// Largest angle between the resumed attitude's prediction of the magnetic field and what the
/// fresh IMU's magnetometer reads (rad): the vehicle turns during the restart (200 ms at up to
/// ~1.5 rad/s under the paper's moments) and the magnetometer is noisy; a checkpoint of another
/// vehicle or a corrupted one is off by far more.
pub const RESUME_MAG_TOLERANCE_RAD: f64 = 0.5;

/// FNV-1a of the configuration's JSON: what a checkpoint must have been made with.
pub fn config_digest(cfg: &ControllerTaskConfig) -> u64 {
    let text = serde_json::to_vec(cfg).unwrap_or_default();
    text.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn header_words(s: &mut Snapshot, h: &mut Header) {
    s.u64(&mut h.seq);
    s.u64(&mut h.stamp_ns);
    s.u64(&mut h.publish_ns);
}

fn imu_words(s: &mut Snapshot, m: &mut ImuSample) {
    header_words(s, &mut m.header);
    s.f64s(&mut m.gyro);
    s.f64s(&mut m.accel);
    s.f64s(&mut m.mag);
}

fn gps_words(s: &mut Snapshot, m: &mut GpsSample) {
    header_words(s, &mut m.header);
    s.f64s(&mut m.pos_ned);
    s.f64s(&mut m.vel_ned);
    let mut v = m.valid as u64;
    s.bounded(&mut v, 4);
    m.valid = v as u8;
}

fn measured_words(s: &mut Snapshot, m: &mut StateMeasurement) {
    header_words(s, &mut m.header);
    s.f64s(&mut m.position);
    s.f64s(&mut m.velocity);
    s.f64s(&mut m.euler);
    s.f64s(&mut m.rates);
    s.f64s(&mut m.acceleration);
}

fn measurement_words(s: &mut Snapshot, m: &mut Measurement) {
    s.matrix(&mut m.position);
    s.matrix(&mut m.velocity);
    s.matrix(&mut m.euler);
    s.matrix(&mut m.rates);
    s.matrix(&mut m.acceleration);
}

fn output_words(s: &mut Snapshot, o: &mut ControlOutput) {
    s.f64s(&mut o.rotor_forces);
    s.matrix(&mut o.u);
    s.matrix(&mut o.tau);
    s.matrix(&mut o.nu);
    s.matrix(&mut o.b_used);
    for p in &mut o.reference.position {
        s.matrix(p);
    }
    s.matrix(&mut o.reference.yaw);
    s.f64(&mut o.zeta);
    s.f64(&mut o.xi);
    s.bool(&mut o.saturated);
}

/// How fresh the cycle's inputs are.
#[derive(Debug, Clone, Copy)]
struct Freshness {
    /// Newest input's stamp → the cycle's wake-up.
    input_age_ns: Option<u64>,
    /// Newest input's stamp → the cycle's scheduled instant, less the controller's own stalls.
    sched_age_ns: Option<u64>,
    fresh: bool,
    /// The newest fix the estimator accepted is within the GPS timeout.
    fresh_good_gps: bool,
}

/// What one cycle knows once its inputs are merged.
#[derive(Debug, Clone, Copy)]
struct CycleState {
    index: u64,
    t: f64,
    /// The law was stepped in this cycle.
    stepped: bool,
    measurement: Option<Measurement>,
    position_valid: bool,
    time_since_gps: f64,
    fresh: Freshness,
}

/// The wire form of a failsafe cause (telemetry).
fn failsafe_reason(cause: Option<FailsafeCause>) -> FailsafeReason {
    match cause {
        None => FailsafeReason::None,
        Some(FailsafeCause::ImuStale) => FailsafeReason::ImuStale,
        Some(FailsafeCause::GpsInvalid) => FailsafeReason::GpsInvalid,
        Some(FailsafeCause::DeadlineEscalation) => FailsafeReason::DeadlineEscalation,
    }
}

pub struct ControllerTask {
    cfg: ControllerTaskConfig,
    kind: ControllerKind,
    run_id: u64,
    start_ns: u64,
    period_s: f64,
    period_ns: u64,
    stale_ns: u64,
    ctrl: Box<dyn Controller>,
    estimator: Option<Estimator>,
    failsafe: Failsafe,
    /// The law has been reset on a first measurement.
    started: bool,
    restarted: bool,
    needs_reinit: bool,
    /// Stamp of the first IMU sample after a gap: a re-initialization needs a newer fix.
    resume_ns: u64,
    newest_input_ns: Option<u64>,
    newest_imu: Option<ImuSample>,
    newest_gps: Option<GpsSample>,
    /// The newest fix the estimator accepted (a frozen, garbage or wrong one is not).
    newest_good_gps: Option<GpsSample>,
    newest_measured: Option<StateMeasurement>,
    last_good: Option<Measurement>,
    /// Normal flight or a failsafe, its cause, and whether its descent law has flown.
    mode: FlightMode,
    escalated: bool,
    clean_cycles: u32,
    last_out: Option<ControlOutput>,
    /// The set-point the law holds while the position is lost (the estimate where it was lost,
    /// the mission's heading then).
    position_hold: Option<Vector4<f64>>,
    /// Low-passed torque inputs (u2, u3, u4) of the law's applied commands: the failsafe's
    /// feed-forward (`FailsafeSensing::trim_torque`).
    trim_torque: Vector3<f64>,
    /// Next control instant the law has not been stepped for, and the last one it was.
    next_instant: u64,
    last_step: Option<u64>,
    cycles_without_input: u64,
    /// Host stalls of the controller: their time is not held against the inputs' age.
    stalls: StallLedger,
    seq: u64,
    /// Digest of `cfg`, stamped on every checkpoint.
    digest: u64,
    /// Resumed from a checkpoint whose newest input is this (ns): the instants without data
    /// are skipped at the first new input.
    resumed_from_ns: Option<u64>,
    /// Gate rejections (IMU, GPS) of estimators a re-initialization replaced.
    pub counters: TaskCounters,
}

impl ControllerTask {
    /// `restarted`: this process replaces a crashed one mid-run, so the vehicle is not at the
    /// scenario's initial condition; the estimator then starts from the first GPS fix.
    pub fn new(
        cfg: ControllerTaskConfig,
        run_id: u64,
        start_ns: u64,
        restarted: bool,
    ) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let kind = cfg.kind()?;
        let on_estimates = cfg.source == MeasurementSource::Estimator;
        let design = cfg
            .controller
            .design(&cfg.vehicle, "controller")?
            .resolve_eso(on_estimates);
        let ctrl = kind.build(&design)?;
        let period_s = design.period;
        let period_ns = (period_s * 1e9).round() as u64;
        let estimator = if on_estimates {
            Some(Self::build_estimator(
                &cfg,
                &Vector3::from(cfg.initial_position),
                cfg.initial_yaw,
                0.0,
            )?)
        } else {
            None
        };
        Ok(Self {
            failsafe: Failsafe::new(cfg.failsafe, cfg.vehicle, period_s)?,
            stale_ns: (cfg.stale_periods * period_ns as f64) as u64,
            kind,
            run_id,
            start_ns,
            period_s,
            period_ns,
            ctrl,
            estimator,
            started: false,
            restarted,
            needs_reinit: restarted && on_estimates,
            resume_ns: 0,
            newest_input_ns: None,
            newest_imu: None,
            newest_gps: None,
            newest_good_gps: None,
            newest_measured: None,
            last_good: None,
            mode: FlightMode::new(
                cfg.recovery_cycles,
                (cfg.failsafe_hold_s / period_s).round() as u64,
            ),
            escalated: false,
            clean_cycles: 0,
            last_out: None,
            position_hold: None,
            trim_torque: Vector3::zeros(),
            next_instant: 0,
            last_step: None,
            cycles_without_input: 0,
            stalls: StallLedger::new(period_ns),
            seq: 0,
            digest: config_digest(&cfg),
            resumed_from_ns: None,
            counters: TaskCounters::default(),
            cfg,
        })
    }

    /// Writes the task's whole dynamic state after the cycle of `index` (scheduled at
    /// `scheduled_ns`) into `out`. Allocation-free: a cycle's cost, on the real-time path.
    pub fn checkpoint(
        &mut self,
        out: &mut ControllerCheckpoint,
        index: u64,
        scheduled_ns: u64,
        publish_ns: u64,
    ) -> Result<(), SnapshotError> {
        out.header = Header::new(
            self.run_id,
            self.seq.saturating_sub(1),
            scheduled_ns.max(1),
            publish_ns,
        );
        out.version = msgs::CHECKPOINT_VERSION;
        out.config_digest = self.digest;
        out.cycle_index = index;
        out.newest_input_ns = self.newest_input_ns.unwrap_or(0);
        let mut s = Snapshot::save(&mut out.words);
        self.snapshot_state(&mut s);
        let len = s.finish();
        out.len = len.as_ref().map_or(0, |n| *n as u32);
        len.map(|_| ())
    }

    /// A controller started in place of a crashed one, resuming its checkpoint `ckpt` at
    /// `now_ns`: validated (run id, version, configuration digest, age within `reinit_after_s`,
    /// every number finite, the attitude consistent with the fresh IMU sample `imu`) and
    /// loaded. Not on the real-time path (it builds the task); on an error the caller
    /// cold-starts with `ControllerTask::new(.., restarted = true)`.
    pub fn resume(
        cfg: ControllerTaskConfig,
        run_id: u64,
        start_ns: u64,
        ckpt: &ControllerCheckpoint,
        now_ns: u64,
        imu: Option<&ImuSample>,
    ) -> Result<Self, ResumeError> {
        let mut task = Self::new(cfg, run_id, start_ns, true)?;
        ckpt.validate(run_id).map_err(ResumeError::Invalid)?;
        if ckpt.config_digest != task.digest {
            return Err(ResumeError::OtherConfig {
                got: ckpt.config_digest,
                expected: task.digest,
            });
        }
        let age_s = now_ns.saturating_sub(ckpt.newest_input_ns) as f64 * 1e-9;
        let max_s = task.cfg.reinit_after_s;
        if ckpt.newest_input_ns == 0 || age_s > max_s {
            return Err(ResumeError::TooOld { age_s, max_s });
        }
        let mut s = Snapshot::load(ckpt.state());
        task.snapshot_state(&mut s);
        s.finish()?;
        if let (Some(e), Some(imu)) = (task.estimator.as_ref(), imu) {
            let m = Vector3::from(imu.mag);
            let f = Vector3::from(task.cfg.mag_field_ned);
            if m.norm() > 1e-3 && f.norm() > 1e-3 {
                let euler = e
                    .output(task.seconds(imu.header.stamp_ns))
                    .measurement
                    .euler;
                let r = nalgebra::Rotation3::from_euler_angles(euler[0], euler[1], euler[2]);
                let angle = (r * m).angle(&f);
                if angle.is_nan() || angle > RESUME_MAG_TOLERANCE_RAD {
                    return Err(ResumeError::Inconsistent {
                        angle_rad: angle,
                        max_rad: RESUME_MAG_TOLERANCE_RAD,
                    });
                }
            }
        }
        task.restarted = true;
        task.resumed_from_ns = task.newest_input_ns;
        task.judge_restart_gap(now_ns, ckpt.header.stamp_ns);
        task.counters.resumed = 1;
        Ok(task)
    }

    /// Every field of the dynamic state, in a fixed order (`CHECKPOINT_VERSION` names it).
    fn snapshot_state(&mut self, s: &mut Snapshot) {
        self.ctrl.snapshot(s);
        if let Some(e) = self.estimator.as_mut() {
            e.snapshot(s);
        }
        self.failsafe.snapshot(s);
        self.mode.snapshot(s);
        s.bool(&mut self.started);
        s.bool(&mut self.needs_reinit);
        s.u64(&mut self.resume_ns);
        s.opt_u64(&mut self.newest_input_ns);
        s.option(&mut self.newest_imu, ImuSample::default(), imu_words);
        s.option(&mut self.newest_gps, GpsSample::default(), gps_words);
        s.option(&mut self.newest_good_gps, GpsSample::default(), gps_words);
        s.option(
            &mut self.newest_measured,
            StateMeasurement::default(),
            measured_words,
        );
        s.option(
            &mut self.last_good,
            Measurement::default(),
            measurement_words,
        );
        s.bool(&mut self.escalated);
        s.u32(&mut self.clean_cycles);
        let blank = self.blank_output();
        s.option(&mut self.last_out, blank, output_words);
        s.option(&mut self.position_hold, Vector4::zeros(), |s, v| {
            s.matrix(v)
        });
        s.matrix(&mut self.trim_torque);
        s.u64(&mut self.next_instant);
        s.opt_u64(&mut self.last_step);
        s.u64(&mut self.cycles_without_input);
        s.u64(&mut self.seq);
        if s.is_loading() {
            let run = self.run_id;
            for h in [
                self.newest_imu.as_mut().map(|m| &mut m.header),
                self.newest_gps.as_mut().map(|m| &mut m.header),
                self.newest_good_gps.as_mut().map(|m| &mut m.header),
                self.newest_measured.as_mut().map(|m| &mut m.header),
            ]
            .into_iter()
            .flatten()
            {
                h.run_id = run;
            }
        }
    }

    fn blank_output(&self) -> ControlOutput {
        ControlOutput {
            rotor_forces: [0.0; 4],
            u: Vector4::zeros(),
            tau: Vector4::zeros(),
            nu: Vector4::zeros(),
            b_used: Vector4::zeros(),
            reference: control_core::reference::ShapedReference {
                position: [nalgebra::SVector::zeros(); 3],
                yaw: nalgebra::SVector::zeros(),
            },
            zeta: 0.0,
            xi: 0.0,
            saturated: false,
        }
    }

    fn build_estimator(
        cfg: &ControllerTaskConfig,
        position: &Vector3<f64>,
        yaw: f64,
        t0: f64,
    ) -> Result<Estimator, ConfigError> {
        let sheet = GpsNoise {
            position_std_h: cfg.gps_noise.position_std_h,
            position_std_v: cfg.gps_noise.position_std_v,
            velocity_std: cfg.gps_noise.velocity_std,
            position_std_v_aided: cfg
                .gps_noise
                .position_std_v_aided
                .unwrap_or(cfg.gps_noise.position_std_v),
        };
        let mut e = Estimator::new(
            &cfg.estimator,
            &sheet,
            cfg.baro.as_ref(),
            cfg.vehicle.g,
            &Vector3::from(cfg.mag_field_ned),
            position,
            yaw,
            t0,
        )?;
        if let Some([gyro, accel]) = cfg.imu_ranges {
            e.set_imu_ranges(gyro, accel);
        }
        Ok(e)
    }

    /// IMU samples the estimator's gate rejected, by class, over the whole run (a
    /// re-initialization restarts the estimator in place and keeps its gate).
    pub fn imu_rejected(&self) -> RejectCounts {
        self.estimator
            .as_ref()
            .map_or_else(RejectCounts::default, |e| e.gate().imu_rejected)
    }

    /// GPS samples the estimator's gate rejected, by class, over the whole run.
    pub fn gps_rejected(&self) -> RejectCounts {
        self.estimator
            .as_ref()
            .map_or_else(RejectCounts::default, |e| e.gate().gps_rejected)
    }

    pub fn config(&self) -> &ControllerTaskConfig {
        &self.cfg
    }

    pub fn kind(&self) -> ControllerKind {
        self.kind
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Stamp of the sample a cycle is computed from when the pipeline is on time: the plant
    /// state at the cycle's boundary.
    pub fn expected_stamp_ns(&self, index: u64) -> u64 {
        self.start_ns
            .saturating_add(index.saturating_mul(self.period_ns))
    }

    pub fn failsafe_active(&self) -> bool {
        self.failsafe.is_active()
    }

    pub fn estimator(&self) -> Option<&Estimator> {
        self.estimator.as_ref()
    }

    /// The deadline monitor escalated with action `failsafe`: enter the failsafe; it is left
    /// after `recovery_cycles` cycles without a miss (and with fresh, valid data).
    pub fn escalate(&mut self) {
        self.escalated = true;
        self.clean_cycles = 0;
        self.counters.escalations += 1;
    }

    /// The monitor's verdict of the previous cycle.
    pub fn note_deadline(&mut self, missed: bool) {
        if missed {
            self.clean_cycles = 0;
        } else {
            self.clean_cycles = self.clean_cycles.saturating_add(1);
            if self.escalated && self.clean_cycles >= self.cfg.recovery_cycles {
                self.escalated = false;
            }
        }
    }

    fn seconds(&self, stamp_ns: u64) -> f64 {
        (stamp_ns as i128 - self.start_ns as i128) as f64 * 1e-9
    }

    fn imu_reading(&self, s: &ImuSample) -> ImuReading {
        ImuReading {
            stamp: self.seconds(s.header.stamp_ns),
            gyro: Vector3::from(s.gyro),
            accel: Vector3::from(s.accel),
            mag: Vector3::from(s.mag),
        }
    }

    fn feed_gps(&mut self, g: &GpsSample) {
        if !g.position_valid() {
            return;
        }
        self.newest_gps = Some(*g);
        if self.needs_reinit {
            return;
        }
        let stamp = self.seconds(g.header.stamp_ns);
        let reading = GpsReading {
            stamp,
            position: Vector3::from(g.pos_ned),
            velocity: if g.velocity_valid() {
                Vector3::from(g.vel_ned)
            } else {
                Vector3::zeros()
            },
        };
        let now = stamp + self.cfg.gps_latency_s;
        if let Some(e) = self.estimator.as_mut() {
            if e.on_gps(&reading, now) {
                self.newest_good_gps = Some(*g);
                self.counters.gps_used += 1;
            } else {
                self.counters.gps_refused += 1;
            }
        }
    }

    fn feed_baro(&mut self, b: &BaroSample) {
        if self.needs_reinit {
            return;
        }
        let reading = BaroReading {
            stamp: self.seconds(b.header.stamp_ns),
            altitude: b.altitude_m,
        };
        if let Some(e) = self.estimator.as_mut() {
            if e.on_baro(&reading) {
                self.counters.baro_used += 1;
            } else {
                self.counters.baro_refused += 1;
            }
        }
    }

    fn feed_imu(&mut self, s: &ImuSample) {
        let reading = self.imu_reading(s);
        // Only a sample the estimator's gate accepts is data: a non-finite, frozen (stuck) or
        // saturated one is refused here and does not count as fresh input, so a faulty IMU
        // goes stale and the failsafe takes over within `stale_periods`.
        if let Some(e) = self.estimator.as_mut() {
            if !e.imu_acceptable(&reading) {
                e.screen_imu(&reading);
                self.counters.imu_refused += 1;
                return;
            }
        }
        let mut bridged = false;
        if let Some(prev) = self.newest_imu {
            // The gap since the newest valid sample.
            let gap = s.header.stamp_ns.saturating_sub(prev.header.stamp_ns);
            // Stalls do not open gaps (the plant publishes every state, late samples are
            // caught up): a gap of more than the stale limit is lost data (sensors died or
            // delivered garbage).
            if gap > self.stale_ns
                && gap as f64 * 1e-9 <= self.cfg.reinit_after_s
                && !self.needs_reinit
            {
                // A short outage: carry the estimator across it on samples interpolated
                // between the last good one and this one at the missing instants (its
                // covariance grows as it should), so the next fixes pass the innovation gate.
                // Linear in the rates is exact for a constant angular acceleration, which is
                // what a disturbance moment that steps while the controller is blind gives
                // (the failsafe holds the rotor forces): holding the new sample back over
                // the gap instead integrated its end rate over all of it, and the attitude
                // came out of a 0.3 s loss 0.2 rad off. The gate's frozen rule does not
                // apply to these samples.
                let mut t = prev.header.stamp_ns + self.period_ns;
                while t + self.period_ns / 2 < s.header.stamp_ns {
                    let held = interpolate_imu(&prev, s, t);
                    let r = self.imu_reading(&held);
                    if let Some(e) = self.estimator.as_mut() {
                        e.on_imu_held(&r);
                    }
                    self.counters.imu_held += 1;
                    t += self.period_ns;
                }
                if let (Some(e), false) = (self.estimator.as_mut(), self.needs_reinit) {
                    e.bridge_outage(gap as f64 * 1e-9);
                }
                bridged = true;
            } else if gap > self.stale_ns && self.estimator.is_some() && !self.needs_reinit {
                self.resume_ns = s.header.stamp_ns;
                // Integrating across the gap would put the estimate far off and let the
                // innovation gate refuse every later fix: start over from the next fix.
                self.needs_reinit = true;
            }
        }
        self.newest_imu = Some(*s);
        self.bump_newest(s.header.stamp_ns);
        if let Some(e) = self.estimator.as_mut() {
            let used = if self.needs_reinit {
                // Not integrated (the estimator starts over); the gate still follows the
                // samples so a stuck sensor is recognised across the re-initialization.
                e.screen_imu(&reading);
                false
            } else if bridged {
                e.on_imu_held(&reading)
            } else {
                e.on_imu(&reading)
            };
            if used {
                self.counters.imu_used += 1;
            } else if !self.needs_reinit {
                self.counters.imu_refused += 1;
            }
        }
    }

    fn bump_newest(&mut self, stamp_ns: u64) {
        if self.newest_input_ns.is_none_or(|n| stamp_ns > n) {
            self.newest_input_ns = Some(stamp_ns);
        }
    }

    /// Re-initializes the estimator at the newest GPS fix once a fresh IMU sample is there.
    /// Restarts the existing estimator in place: allocation-free, like the rest of the cycle.
    fn try_reinit(&mut self, fresh_gps: bool) {
        let (Some(imu), Some(gps)) = (self.newest_imu, self.newest_gps) else {
            return;
        };
        // A fix from after the gap: the one from before it is where the vehicle was.
        if !fresh_gps
            || gps.header.stamp_ns > imu.header.stamp_ns
            || gps.header.stamp_ns < self.resume_ns
        {
            return;
        }
        // Heading from the magnetometer, the vehicle taken as level (failsafe levels it);
        // with the magnetometer lost, the old estimate's heading (the gyro kept it).
        let m = Vector3::from(imu.mag);
        let f = Vector3::from(self.cfg.mag_field_ned);
        let usable = m.xy().norm() > 1e-3 && f.xy().norm() > 1e-3;
        let yaw = match (&self.estimator, usable) {
            (_, true) => (-m[1]).atan2(m[0]) - (f[1]).atan2(f[0]),
            (Some(e), false) => {
                e.output(self.seconds(imu.header.stamp_ns))
                    .measurement
                    .euler[2]
            }
            (None, false) => 0.0,
        };
        let fix = GpsReading {
            stamp: self.seconds(gps.header.stamp_ns),
            position: Vector3::from(gps.pos_ned),
            velocity: if gps.velocity_valid() {
                Vector3::from(gps.vel_ned)
            } else {
                Vector3::zeros()
            },
        };
        let reading = self.imu_reading(&imu);
        if let Some(e) = self.estimator.as_mut() {
            e.restart_at(&fix, yaw);
            e.on_imu(&reading);
            self.needs_reinit = false;
            self.counters.estimator_reinits += 1;
        }
    }

    /// The measurement at control instant time `t` from what has been fed so far, with the
    /// estimator's `position_valid` and time since the last fix.
    fn measure(&self, t: f64) -> (Option<Measurement>, bool, f64) {
        match self.cfg.source {
            MeasurementSource::Estimator => match (&self.estimator, self.needs_reinit) {
                (Some(e), false) => {
                    let out = e.output(t);
                    (
                        Some(out.measurement),
                        out.health.position_valid,
                        out.health.time_since_gps,
                    )
                }
                _ => (None, false, f64::INFINITY),
            },
            MeasurementSource::Truth => match self.newest_measured {
                Some(m) => (
                    Some(Measurement {
                        position: Vector3::from(m.position),
                        velocity: Vector3::from(m.velocity),
                        euler: Vector3::from(m.euler),
                        rates: Vector3::from(m.rates),
                        acceleration: Vector3::from(m.acceleration),
                    }),
                    true,
                    0.0,
                ),
                None => (None, false, f64::INFINITY),
            },
        }
    }

    /// Steps the control law for control instant `j` with the data fed up to it. The law is
    /// a discrete-time system of the control period: it advances once per instant, in order,
    /// on that instant's sample, whenever the sample arrives (late samples are caught up
    /// within a cycle; only the newest command is published).
    fn step_law(&mut self, j: u64) {
        let t = j as f64 * self.period_s;
        let (measurement, valid, time_since_gps) = self.measure(t);
        let Some(m) = measurement else {
            return;
        };
        let setpoint = if valid && !self.mode.holds_position() {
            self.position_hold = None;
            self.cfg.setpoint_at(t)
        } else if self.started && self.may_hold_position(time_since_gps) {
            *self.position_hold.get_or_insert_with(|| {
                Vector4::new(
                    m.position[0],
                    m.position[1],
                    m.position[2],
                    self.cfg.setpoint_at(t)[3],
                )
            })
        } else {
            return;
        };
        if !self.started {
            if self.restarted {
                // Replacing a crashed controller mid-flight: start on the moving vehicle.
                self.restart_law(&m);
            } else {
                self.reset_law(&m, &self.cfg.setpoint_at(0.0));
            }
            self.counters.law_resets = self.counters.law_resets.saturating_sub(1);
        }
        // A measurement of this instant (stamped within the tolerance of it, either side), or
        // one of another held for it: an older one (none came for this instant) or a newer one
        // (instants caught up on the first sample, at the start or after a backlog).
        let sampled = match self.cfg.source {
            MeasurementSource::Estimator => true,
            MeasurementSource::Truth => self.newest_measured.is_some_and(|n| {
                let instant = self
                    .start_ns
                    .saturating_add(j.saturating_mul(self.period_ns));
                n.header.stamp_ns.abs_diff(instant) <= INSTANT_TOLERANCE_NS
            }),
        };
        if !sampled {
            self.counters.held_measurements += 1;
        }
        let out = self.ctrl.step(&ControlInput {
            measurement: m,
            setpoint,
            sampled,
        });
        self.last_out = Some(out);
        self.last_good = Some(m);
        self.last_step = Some(j);
        self.counters.law_steps += 1;
    }

    /// The law may hold the position (on dead reckoning when the GPS is lost): within the hold
    /// time after the GPS timeout, and not after the descent law has flown the vehicle.
    fn may_hold_position(&self, time_since_gps: f64) -> bool {
        !self.mode.descended() && self.position_hold_time_left(time_since_gps)
    }

    /// A position hold is configured and the GPS has been lost for less than its timeout plus
    /// the hold time.
    fn position_hold_time_left(&self, time_since_gps: f64) -> bool {
        self.cfg.position_hold_s > 0.0
            && time_since_gps <= self.cfg.estimator.gps_timeout_s + self.cfg.position_hold_s
    }

    /// Low-passes the torque part of a command the law flew (time constant `TRIM_TAU_S`).
    fn note_trim(&mut self, forces: &[f64; 4]) {
        let u = control_core::model::mix(&self.cfg.vehicle, forces);
        let torque = Vector3::new(u[1], u[2], u[3]);
        if torque.iter().all(|v| v.is_finite()) {
            let a = (self.period_s / TRIM_TAU_S).min(1.0);
            self.trim_torque += (torque - self.trim_torque) * a;
        }
    }

    /// One control cycle: merge the inputs (stepping the law for every complete instant),
    /// judge their freshness, decide the flight mode, fly it, and report.
    pub fn cycle(&mut self, inp: &CycleInput) -> CycleOutput {
        self.counters.cycles += 1;
        self.stalls.note_wake(inp.woke_ns, inp.scheduled_ns);
        let index = inp.index;
        let t = index as f64 * self.period_s;
        let steps_before = self.counters.law_steps;
        self.bridge_resume(inp);
        // The law follows the data also during a failsafe (its output is not applied then):
        // after a short outage it is still in step with the vehicle, and the samples of the
        // outage, when they arrive late, are caught up in order.
        self.merge_inputs(inp);
        let fresh = self.judge_freshness(inp);
        self.step_complete_instants(index);
        let (measurement, position_valid, time_since_gps) = self.measure(t);
        let c = CycleState {
            index,
            t,
            stepped: self.counters.law_steps > steps_before,
            measurement,
            position_valid: position_valid && measurement.is_some(),
            time_since_gps,
            fresh,
        };
        let action = self.decide_mode(&c);
        let (forces, mode, motor_mode) = self.fly(action, &c);
        self.report_cycle(inp, &c, forces, mode, motor_mode)
    }

    /// The first inputs after a resume. The sensor topics keep a history (`msgs` QoS) that a
    /// new subscriber receives, so the samples of the restart gap normally arrive and the
    /// estimator integrates them as usual; the control instants before the first sample that
    /// did arrive had no data and are skipped (the estimator bridges what is missing).
    /// If no command went out for longer than the stale limit (`judge_restart_gap`), the
    /// plant flew its stale-command action, not the law's commands: the law's observers no
    /// longer match the vehicle (restarting it at once on a vehicle the rotor cut had set
    /// tumbling commanded ±250 N). That is a stale-IMU failsafe past its hold: the descent
    /// law levels the vehicle on the resumed estimate, and the law restarts on it in the
    /// recovery envelope, keeping what the estimator knows (what a cold start loses). A short
    /// gap leaves the law in step.
    fn bridge_resume(&mut self, inp: &CycleInput) {
        let Some(from) = self.resumed_from_ns else {
            return;
        };
        // The first sample from after the checkpoint (the history's older ones come first).
        let first = match self.cfg.source {
            MeasurementSource::Estimator => inp
                .imu
                .iter()
                .map(|m| m.header.stamp_ns)
                .find(|s| *s > from),
            MeasurementSource::Truth => inp
                .measured
                .iter()
                .map(|m| m.header.stamp_ns)
                .find(|s| *s > from),
        };
        let Some(first) = first else {
            return;
        };
        self.resumed_from_ns = None;
        let first_instant = first
            .saturating_sub(self.start_ns)
            .div_ceil(self.period_ns.max(1));
        if first_instant > self.next_instant {
            self.counters.instants_skipped += first_instant - self.next_instant;
            self.next_instant = first_instant;
        }
    }

    /// Resumed `now_ns`, with no command out since the checkpoint's cycle: past the stale
    /// limit the plant flew its stale-command action, and the descent law takes over before
    /// the first cycle (which would otherwise fly the law caught up across the gap, and feed
    /// its command to the descent's trim: ±2600 N in a real-time soak). Unless the descent
    /// law is flying already (`descended` alone stays set after a descent was left).
    fn judge_restart_gap(&mut self, now_ns: u64, ckpt_cycle_ns: u64) {
        let commands_missing_ns = now_ns.saturating_sub(ckpt_cycle_ns);
        let descending = self.mode.cause().is_some() && self.mode.descended();
        if commands_missing_ns > self.stale_ns && !descending {
            self.mode.after_restart_gap();
            self.engage_failsafe(FailsafeCause::ImuStale);
        }
    }

    /// Engages the descent law from the last trusted vertical state and counts the entry.
    fn engage_failsafe(&mut self, cause: FailsafeCause) {
        let (z, w) = self
            .last_good
            .map_or((self.cfg.initial_position[2], 0.0), |m| {
                (m.position[2], m.velocity[2])
            });
        self.failsafe.engage(z, w);
        self.counters.failsafe_entries += 1;
        match cause {
            FailsafeCause::ImuStale => self.counters.entries_imu_stale += 1,
            FailsafeCause::GpsInvalid => self.counters.entries_gps_invalid += 1,
            FailsafeCause::DeadlineEscalation => self.counters.entries_deadline += 1,
        }
    }

    /// Feeds the cycle's inputs in the sensors process's order (GPS before IMU, by publication)
    /// and steps the law for every control instant whose data is complete before each input.
    /// A backlog beyond `MAX_CATCH_UP_STEPS` instants is skipped.
    fn merge_inputs(&mut self, inp: &CycleInput) {
        let index = inp.index;
        let (start_ns, period_ns) = (self.start_ns, self.period_ns);
        let instant_ns = move |j: u64| start_ns.saturating_add(j.saturating_mul(period_ns));
        // Control instants not yet computed; a backlog beyond the limit is skipped.
        let mut j = self
            .next_instant
            .max(index.saturating_sub(MAX_CATCH_UP_STEPS));
        if self.next_instant < j {
            self.counters.instants_skipped += j - self.next_instant;
        }
        let latency_ns = (self.cfg.gps_latency_s * 1e9) as u64;
        match self.cfg.source {
            MeasurementSource::Estimator => {
                // Merge by publication stamp: the sensors process's order (GPS, IMU,
                // barometer within a step; ties in that order).
                let (mut i, mut g, mut b) = (0, 0, 0);
                loop {
                    let heads = [
                        inp.gps.get(g).map(|m| m.header.publish_ns),
                        inp.imu.get(i).map(|m| m.header.publish_ns),
                        inp.baro.get(b).map(|m| m.header.publish_ns),
                    ];
                    let mut next: Option<(usize, u64)> = None;
                    for (k, h) in heads.iter().enumerate() {
                        if let Some(p) = *h {
                            if next.is_none_or(|(_, q)| p < q) {
                                next = Some((k, p));
                            }
                        }
                    }
                    let Some((which, _)) = next else {
                        break;
                    };
                    let stamp = match which {
                        // Delivered at the plant step its latency ends on (half a step early
                        // against rounding): before that instant's law step, as in lockstep.
                        0 => (inp.gps[g].header.stamp_ns + latency_ns).saturating_sub(500_000),
                        1 => inp.imu[i].header.stamp_ns,
                        _ => inp.baro[b].header.stamp_ns,
                    };
                    // Every instant before this input is complete: step the law for it.
                    while j <= index
                        && stamp > instant_ns(j).saturating_add(INSTANT_TOLERANCE_NS)
                        && self.newest_input_ns.is_some()
                    {
                        self.step_law(j);
                        j += 1;
                    }
                    match which {
                        0 => {
                            let s = inp.gps[g];
                            self.feed_gps(&s);
                            g += 1;
                        }
                        1 => {
                            let s = inp.imu[i];
                            self.feed_imu(&s);
                            i += 1;
                        }
                        _ => {
                            let s = inp.baro[b];
                            self.feed_baro(&s);
                            b += 1;
                        }
                    }
                }
            }
            MeasurementSource::Truth => {
                for m in inp.measured {
                    while j <= index
                        && m.header.stamp_ns > instant_ns(j).saturating_add(INSTANT_TOLERANCE_NS)
                        && self.newest_measured.is_some()
                    {
                        self.step_law(j);
                        j += 1;
                    }
                    if self
                        .newest_measured
                        .is_none_or(|n| m.header.stamp_ns > n.header.stamp_ns)
                    {
                        self.newest_measured = Some(*m);
                        self.bump_newest(m.header.stamp_ns);
                    }
                    self.counters.measurements_used += 1;
                }
            }
        }
        self.next_instant = j;
    }

    /// Judges the newest input's freshness and re-initializes a restarted estimator once the
    /// data is fresh.
    fn judge_freshness(&mut self, inp: &CycleInput) -> Freshness {
        let now = inp.woke_ns;
        let input_age_ns = self.newest_input_ns.map(|s| now.saturating_sub(s));
        // Freshness is judged at the cycle's scheduled instant, not at its wake-up, and
        // without the time the controller itself was stalled since the input's stamp: after a
        // host stall the controller (highest priority) runs before the producers have caught
        // up, and that is the machine's stall (the monitor counts it), not lost data.
        let sched_age_ns = self.newest_input_ns.map(|s| {
            inp.scheduled_ns
                .saturating_sub(s)
                .saturating_sub(self.stalls.absent_since(s))
        });
        let fresh = sched_age_ns.is_some_and(|a| a <= self.stale_ns);
        if self.newest_input_ns.is_none() {
            self.cycles_without_input += 1;
        }
        let fresh_gps = self.newest_gps.is_some_and(|g| {
            now.saturating_sub(g.header.stamp_ns) as f64 * 1e-9 <= self.cfg.estimator.gps_timeout_s
        });
        let fresh_good_gps = self.newest_good_gps.is_some_and(|g| {
            now.saturating_sub(g.header.stamp_ns) as f64 * 1e-9 <= self.cfg.estimator.gps_timeout_s
        });
        if self.needs_reinit && fresh {
            self.try_reinit(fresh_gps);
        }
        Freshness {
            input_age_ns,
            sched_age_ns,
            fresh,
            fresh_good_gps,
        }
    }

    /// Steps the law for the instants up to `index` whose data is complete.
    fn step_complete_instants(&mut self, index: u64) {
        let (start_ns, period_ns) = (self.start_ns, self.period_ns);
        let instant_ns = move |j: u64| start_ns.saturating_add(j.saturating_mul(period_ns));
        let mut j = self.next_instant;
        while j <= index
            && self
                .newest_input_ns
                .is_some_and(|s| s.saturating_add(INSTANT_TOLERANCE_NS) >= instant_ns(j))
        {
            self.step_law(j);
            j += 1;
        }
        self.next_instant = j;
    }

    /// The flight mode's decision and its side effects (the descent law engaged or left, the
    /// law restarted after a descent); returns what flies the vehicle this cycle.
    fn decide_mode(&mut self, c: &CycleState) -> Action {
        let (index, measurement, fresh) = (c.index, c.measurement, c.fresh.fresh);
        let (position_valid, time_since_gps) = (c.position_valid, c.time_since_gps);
        let startup = !self.started
            && self.newest_input_ns.is_none()
            && (self.cycles_without_input as f64) <= self.cfg.stale_periods;
        // After a descent the law starts over from the measured state: only within an
        // envelope it can take over from (a restart on a tumbling vehicle commanded ±30 N);
        // meanwhile the descent law levels it.
        let recoverable_attitude = measurement.is_some_and(|m| {
            m.euler[0].abs() < RECOVERY_TILT_RAD
                && m.euler[1].abs() < RECOVERY_TILT_RAD
                && m.rates.norm() < RECOVERY_RATE_RADPS
        });
        let transition = self.mode.transition(&Inputs {
            starting: startup,
            fresh,
            position_valid,
            escalated: self.escalated,
            recoverable_attitude,
        });
        if let Some(cause) = transition.engaged {
            self.engage_failsafe(cause);
        }
        if let Some(after_descent) = transition.left {
            self.failsafe.disengage();
            self.counters.failsafe_exits += 1;
            // If the descent law flew the vehicle, the ESOs were fed the law's commands while
            // other forces acted: their disturbance and derivative estimates are off (carrying
            // on from them diverged within seconds on the VM's stalls). The law then starts
            // over from where the vehicle is; the differentiators lead it back to the
            // set-point. After a hold only, the law is still in step.
            if after_descent {
                if let Some(m) = measurement {
                    self.restart_law(&m);
                    self.step_law(index);
                    self.next_instant = index + 1;
                }
            }
        }
        // Position lost, attitude and dead reckoning still good: the law flies on, holding.
        // A cycle whose sample is late holds the newest command, as in normal flight (falling
        // through to the descent law for one late sample gave the position hold up for good:
        // the vehicle was then flown by the level descent and drifted with the wind).
        self.mode.action(&Means {
            law_started: self.started,
            have_command: self.last_out.is_some(),
            fresh,
            position_hold_time_left: self.position_hold_time_left(time_since_gps),
        })
    }

    /// The forces of `action`, the mode it is reported as, and what the plant is told.
    fn fly(&mut self, action: Action, c: &CycleState) -> ([f64; 4], ControllerMode, MotorMode) {
        let (index, stepped, measurement) = (c.index, c.stepped, c.measurement);
        let (fresh, fresh_good_gps) = (c.fresh.fresh, c.fresh.fresh_good_gps);
        let (position_valid, time_since_gps) = (c.position_valid, c.time_since_gps);
        let mut forces;
        let mut mode;
        let motor_mode;
        if action == Action::HoldCommand {
            // The last command's thrust with the trim's torques: the law's instantaneous
            // torques carry its noise (0.4 N·m peaks on the paper sensors, against a steady
            // 0.06 N·m), and held for 0.1 s such a peak alone tips the vehicle 0.3 rad.
            forces = self.last_out.map_or([0.0; 4], |o| {
                let u1 = control_core::model::mix(&self.cfg.vehicle, &o.rotor_forces)[0];
                let t = self.trim_torque;
                control_core::model::allocate(
                    &self.cfg.vehicle,
                    &Vector4::new(u1, t[0], t[1], t[2]),
                )
                .map(|f| f.clamp(0.0, self.cfg.vehicle.f_max))
            });
            mode = ControllerMode::Hold;
            motor_mode = MotorMode::Failsafe;
            self.counters.failsafe_cycles += 1;
        } else if let (Action::HoldPosition, Some(out)) = (action, self.last_out) {
            forces = out.rotor_forces;
            mode = if stepped && self.last_step == Some(index) {
                self.note_trim(&forces);
                ControllerMode::PositionHold
            } else {
                ControllerMode::Hold
            };
            motor_mode = MotorMode::Failsafe;
            self.counters.failsafe_cycles += 1;
            self.counters.position_hold_cycles += 1;
        } else if action == Action::Descend {
            let sensing = FailsafeSensing {
                attitude: if fresh {
                    measurement.map(|m| (m.euler, m.rates))
                } else {
                    None
                },
                // A raw fix only if the estimator accepted it (a stuck receiver repeats a
                // fix that looks fresh); with the IMU fresh, the estimator's dead-reckoned
                // vertical state is good for the seconds a descent takes.
                vertical: if fresh && position_valid {
                    measurement.map(|m| (m.position[2], m.velocity[2]))
                } else if fresh_good_gps {
                    self.newest_good_gps.map(|g| (g.pos_ned[2], g.vel_ned[2]))
                } else if fresh {
                    measurement.map(|m| (m.position[2], m.velocity[2]))
                } else {
                    None
                },
                trim_torque: self.trim_torque,
            };
            let out = self.failsafe.step(&sensing);
            forces = out.forces;
            if out.phase == FailsafePhase::MotorsOff {
                mode = ControllerMode::MotorsOff;
                motor_mode = MotorMode::Disarmed;
                self.counters.motors_off_cycles += 1;
            } else {
                mode = ControllerMode::FailsafeDescent;
                motor_mode = MotorMode::Failsafe;
            }
            self.counters.failsafe_cycles += 1;
        } else if let (Action::Fly, Some(out)) = (action, self.last_out) {
            forces = out.rotor_forces;
            motor_mode = MotorMode::Normal;
            self.note_trim(&forces);
            if stepped && self.last_step == Some(index) {
                mode = if time_since_gps > 3.0 * self.cfg.gps_period_s {
                    ControllerMode::DeadReckon
                } else {
                    ControllerMode::Normal
                };
                self.counters.normal_cycles += 1;
            } else {
                // This cycle's sample has not arrived: the newest command stands.
                mode = ControllerMode::Hold;
                self.counters.hold_cycles += 1;
            }
        } else {
            // Start-up: nothing measured yet; hold hover, as the plant does before the first
            // command.
            forces = [self.cfg.vehicle.hover_thrust() / 4.0; 4];
            mode = ControllerMode::Startup;
            motor_mode = MotorMode::Normal;
        }
        for f in forces.iter_mut() {
            if !f.is_finite() {
                *f = 0.0;
                mode = ControllerMode::FailsafeDescent;
            }
        }

        (forces, mode, motor_mode)
    }

    /// The motor command and the telemetry of the cycle.
    fn report_cycle(
        &mut self,
        inp: &CycleInput,
        c: &CycleState,
        forces: [f64; 4],
        mode: ControllerMode,
        motor_mode: MotorMode,
    ) -> CycleOutput {
        let (t, measurement, position_valid) = (c.t, c.measurement, c.position_valid);
        let (input_age_ns, sched_age_ns) = (c.fresh.input_age_ns, c.fresh.sched_age_ns);
        let setpoint = self.cfg.setpoint_at(t);
        let header = Header::new(self.run_id, self.seq, inp.scheduled_ns, inp.woke_ns);
        self.seq += 1;
        let source_stamp_ns = self.newest_input_ns.unwrap_or(0);
        let command = MotorCommand {
            header,
            rotor_forces: forces,
            source_stamp_ns,
            mode: motor_mode as u8,
            reserved: [0; 7],
        };
        let m = measurement.unwrap_or_default();
        let (b_hat, chi1, zeta, xi) = match &self.last_out {
            Some(o) => (o.b_used, o.reference.chi1(), o.zeta, o.xi),
            None => (
                Vector4::zeros(),
                setpoint,
                self.cfg.vehicle.hover_thrust(),
                0.0,
            ),
        };
        let f_max = self.cfg.vehicle.f_max;
        let telemetry = ControllerTelemetry {
            header,
            t,
            position: m.position.into(),
            velocity: m.velocity.into(),
            euler: m.euler.into(),
            b_hat: sanitize4(b_hat),
            chi1: sanitize4(chi1),
            setpoint: setpoint.into(),
            zeta: finite_or(zeta, 0.0),
            xi: finite_or(xi, 0.0),
            forces,
            lateness_ns: inp.lateness_ns,
            exec_ns: inp.prev_exec_ns,
            input_age_ns: sched_age_ns.unwrap_or(u64::MAX),
            mode: mode as u8,
            failsafe: self.failsafe.is_active() as u8,
            failsafe_reason: failsafe_reason(self.mode.cause()) as u8,
            position_valid: position_valid as u8,
            saturated: forces.iter().any(|f| !(0.0..=f_max).contains(f)) as u8,
            reserved: [0; 3],
        };
        CycleOutput {
            command,
            telemetry,
            input_age_ns,
        }
    }

    /// Bumpless restart on the moving vehicle (see `Controller::restart_in_flight`).
    fn restart_law(&mut self, m: &Measurement) {
        self.ctrl.restart_in_flight(m);
        self.last_out = None;
        self.started = true;
        self.counters.law_resets = self.counters.law_resets.wrapping_add(1);
    }

    fn reset_law(&mut self, m: &Measurement, setpoint: &Vector4<f64>) {
        self.ctrl.reset(m, setpoint);
        self.last_out = None;
        self.started = true;
        self.counters.law_resets = self.counters.law_resets.wrapping_add(1);
    }
}

/// The IMU sample at `stamp_ns` between `a` and `b` (stamps in order), linear in every
/// channel.
fn interpolate_imu(a: &ImuSample, b: &ImuSample, stamp_ns: u64) -> ImuSample {
    let (ta, tb) = (a.header.stamp_ns, b.header.stamp_ns);
    let w = if tb > ta {
        (stamp_ns.saturating_sub(ta) as f64 / (tb - ta) as f64).clamp(0.0, 1.0)
    } else {
        1.0
    };
    let lerp = |x: [f64; 3], y: [f64; 3]| std::array::from_fn(|i| x[i] + (y[i] - x[i]) * w);
    let mut s = *b;
    s.header.stamp_ns = stamp_ns;
    s.gyro = lerp(a.gyro, b.gyro);
    s.accel = lerp(a.accel, b.accel);
    s.mag = lerp(a.mag, b.mag);
    s
}

fn finite_or(v: f64, d: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        d
    }
}

fn sanitize4(v: Vector4<f64>) -> [f64; 4] {
    [
        finite_or(v[0], 0.0),
        finite_or(v[1], 0.0),
        finite_or(v[2], 0.0),
        finite_or(v[3], 0.0),
    ]
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn config(source: MeasurementSource) -> ControllerTaskConfig {
        ControllerTaskConfig {
            controller_kind: "adrc".into(),
            vehicle: VehicleParams::PAPER,
            controller: ControllerConfig::paper(),
            estimator: EstimatorConfig::default(),
            source,
            sensors_profile: "paper".into(),
            gps_noise: GpsSheet {
                position_std_h: 0.02,
                position_std_v: 0.02,
                velocity_std: 0.02,
                position_std_v_aided: None,
            },
            baro: None,
            gps_latency_s: 0.0,
            gps_period_s: 0.1,
            mag_field_ned: [0.5, 0.0, 0.866],
            imu_ranges: None,
            initial_position: [0.0, 0.0, -1.0],
            initial_yaw: 0.0,
            setpoints: vec![SetpointChange {
                t: 2.0,
                x: None,
                y: None,
                z: Some(-3.0),
                psi: None,
            }],
            mission_period_s: None,
            failsafe: FailsafeConfig::default(),
            stale_periods: 3.0,
            failsafe_hold_s: 0.1,
            recovery_cycles: 5,
            reinit_after_s: 1.0,
            position_hold_s: 10.0,
        }
    }

    pub(crate) const T0: u64 = 1_000_000_000;
    pub(crate) const P: u64 = 10_000_000;

    fn hover_measurement(k: u64) -> StateMeasurement {
        StateMeasurement {
            header: Header::new(1, k, T0 + k * P, T0 + k * P + 300_000),
            position: [0.0, 0.0, -1.0],
            ..StateMeasurement::default()
        }
    }

    pub(crate) fn input(k: u64, measured: &[StateMeasurement]) -> CycleInput<'_> {
        CycleInput {
            index: k,
            scheduled_ns: T0 + k * P + 600_000,
            woke_ns: T0 + k * P + 650_000,
            lateness_ns: 50_000,
            prev_exec_ns: 10_000,
            imu: &[],
            gps: &[],
            measured,
            baro: &[],
        }
    }

    #[test]
    fn setpoints_follow_the_scenario_rule() {
        let c = config(MeasurementSource::Truth);
        assert_eq!(c.setpoint_at(0.0), Vector4::new(0.0, 0.0, -1.0, 0.0));
        assert_eq!(c.setpoint_at(2.0), Vector4::new(0.0, 0.0, -3.0, 0.0));
        // A looped mission (soak): the set-points start over every period.
        let mut looped = c.clone();
        looped.mission_period_s = Some(10.0);
        for k in 0..4 {
            let base = 10.0 * k as f64;
            assert_eq!(
                looped.setpoint_at(base + 1.0),
                Vector4::new(0.0, 0.0, -1.0, 0.0),
                "loop {k}"
            );
            assert_eq!(
                looped.setpoint_at(base + 2.5),
                Vector4::new(0.0, 0.0, -3.0, 0.0),
                "loop {k}"
            );
        }
        assert_eq!(c.setpoint_at(12.0), Vector4::new(0.0, 0.0, -3.0, 0.0));
        let mut bad = c.clone();
        bad.controller_kind = "pid".into();
        assert_eq!(bad.validate().expect_err("pid").field, "controller_kind");
        bad = c;
        bad.recovery_cycles = 0;
        assert_eq!(bad.validate().expect_err("0").field, "recovery_cycles");
    }

    /// Stamps mapped from another host's clock land a few tens of µs off the instants, either
    /// side: the law flies exactly as on exact stamps (no hold, no period of extra delay),
    /// while a sample a whole IMU period early or late is not that instant's.
    #[test]
    fn inputs_stamped_just_off_their_instant_are_that_instants() {
        let fly = |shift_ns: i64| {
            let mut task =
                ControllerTask::new(config(MeasurementSource::Truth), 1, T0, false).expect("task");
            (0..50u64)
                .map(|k| {
                    let mut m = hover_measurement(k);
                    m.position[0] = 0.01 * (k as f64 * 0.3).sin();
                    m.header.stamp_ns = m.header.stamp_ns.saturating_add_signed(shift_ns).max(1);
                    let out = task.cycle(&input(k, &[m]));
                    (out.telemetry.mode, out.command.rotor_forces)
                })
                .collect::<Vec<_>>()
        };
        let exact = fly(0);
        assert!(exact[10..]
            .iter()
            .all(|(m, _)| *m == ControllerMode::Normal as u8));
        let tol = INSTANT_TOLERANCE_NS as i64;
        for shift in [-tol, -40_000, 40_000, tol] {
            assert_eq!(fly(shift), exact, "stamps {shift} ns off");
        }
        let early = fly(-1_000_000);
        let held = early[10..]
            .iter()
            .filter(|(m, _)| *m == ControllerMode::Hold as u8);
        assert_eq!(held.count(), 40, "1 ms early completes no instant");
        assert_ne!(
            fly(1_000_000),
            exact,
            "1 ms late closes its instant: a period later"
        );
    }

    #[test]
    fn stale_input_enters_failsafe_and_fresh_input_leaves_it() {
        let mut task =
            ControllerTask::new(config(MeasurementSource::Truth), 1, T0, false).expect("task");
        let mut modes = Vec::new();
        for k in 0..100u64 {
            // Measurements stop after k = 20 and come back at k = 60.
            let m = [hover_measurement(k)];
            let given: &[StateMeasurement] = if (21..60).contains(&k) { &[] } else { &m };
            let out = task.cycle(&input(k, given));
            modes.push((out.telemetry.mode, out.telemetry.failsafe, out.command.mode));
        }
        // Ages at the scheduled start: 0.6 ms fresh; k = 23 is 3 periods + 0.6 ms after the last one.
        // Back at k = 60: the 5th fresh cycle (k = 64) leaves the failsafe.
        for (k, (mode, fs, _)) in modes.iter().enumerate() {
            let k = k as u64;
            if k <= 20 {
                assert_eq!(*fs, 0, "cycle {k}");
                assert_eq!(*mode, ControllerMode::Normal as u8, "cycle {k}");
            } else if k <= 22 {
                // One and two samples missing: hold the last command.
                assert_eq!(*fs, 0, "cycle {k}");
                assert_eq!(*mode, ControllerMode::Hold as u8, "cycle {k}");
            } else if k < 60 + 4 {
                assert_eq!(*fs, 1, "cycle {k} must be in failsafe");
            } else {
                assert_eq!(*fs, 0, "cycle {k} must have left the failsafe");
            }
        }
        assert_eq!(task.counters.failsafe_entries, 1);
        assert_eq!(task.counters.entries_imu_stale, 1);
        assert_eq!(task.counters.failsafe_exits, 1);
        assert_eq!(modes[30].2, MotorMode::Failsafe as u8);
    }

    #[test]
    fn escalation_enters_failsafe_until_the_misses_stop() {
        let mut task =
            ControllerTask::new(config(MeasurementSource::Truth), 1, T0, false).expect("task");
        for k in 0..10u64 {
            task.cycle(&input(k, &[hover_measurement(k)]));
            task.note_deadline(false);
        }
        task.escalate();
        let out = task.cycle(&input(10, &[hover_measurement(10)]));
        assert_eq!(out.telemetry.failsafe, 1);
        assert_eq!(
            out.telemetry.failsafe_reason,
            FailsafeReason::DeadlineEscalation as u8
        );
        let mut left = None;
        for k in 11..40u64 {
            task.note_deadline(false);
            let out = task.cycle(&input(k, &[hover_measurement(k)]));
            if out.telemetry.failsafe == 0 && left.is_none() {
                left = Some(k);
            }
        }
        // 5 clean cycles clear the escalation, 5 more fresh ones leave the failsafe.
        assert!(left.is_some_and(|k| k >= 15), "{left:?}");
        assert_eq!(task.counters.entries_deadline, 1);
    }

    #[test]
    fn an_escalation_holds_the_position_with_the_law() {
        // The machine is late, the state is good: the mission is suspended, the law holds.
        let mut task = ControllerTask::new(hover_config(), 1, T0, false).expect("task");
        let _ = fly_hover_late(&mut task, 0..300, |_| false, |_| false);
        task.escalate();
        let mut modes = Vec::new();
        for k in 300..340 {
            let tel = fly_hover_late(&mut task, k..k + 1, |_| false, |_| false);
            task.note_deadline(false);
            modes.push((tel[0].failsafe, tel[0].mode, tel[0].failsafe_reason));
        }
        assert_eq!(
            modes[0],
            (
                1,
                ControllerMode::PositionHold as u8,
                FailsafeReason::DeadlineEscalation as u8
            )
        );
        let left = modes.iter().position(|m| m.0 == 0).expect("left");
        assert!(left >= 5, "left after {left} cycles");
        assert!(modes[..left]
            .iter()
            .all(|m| m.1 == ControllerMode::PositionHold as u8));
        assert_eq!(task.counters.position_hold_cycles, left as u64);
        assert_eq!(task.counters.failsafe_exits, 1);
    }

    #[test]
    fn estimator_mode_without_gps_goes_to_failsafe_after_the_timeout() {
        let mut task =
            ControllerTask::new(config(MeasurementSource::Estimator), 1, T0, false).expect("task");
        let tel = fly_hover(&mut task, 100, |_| true);
        let entered = tel.iter().position(|t| t.failsafe == 1);
        // gps_timeout_s = 0.5: position_valid drops after 50 cycles.
        assert!(
            entered.is_some_and(|k| (45..=55).contains(&k)),
            "{entered:?}"
        );
        let k = entered.unwrap_or(0);
        assert_eq!(tel[k].failsafe_reason, FailsafeReason::GpsInvalid as u8);
    }

    /// Hovering at (0, 0, −1): IMU every cycle, a fix every 10th unless `gps_lost(k)`.
    fn fly_hover(
        task: &mut ControllerTask,
        cycles: u64,
        gps_lost: impl Fn(u64) -> bool,
    ) -> Vec<ControllerTelemetry> {
        fly_hover_late(task, 0..cycles, gps_lost, |_| false)
    }

    /// As `fly_hover`; the IMU sample of a cycle with `late(k)` arrives with the next one.
    fn fly_hover_late(
        task: &mut ControllerTask,
        cycles: std::ops::Range<u64>,
        gps_lost: impl Fn(u64) -> bool,
        late: impl Fn(u64) -> bool,
    ) -> Vec<ControllerTelemetry> {
        let mut out = Vec::new();
        let mut pending: Vec<ImuSample> = Vec::new();
        for k in cycles {
            // Real samples never repeat bit for bit (the gate rejects a repeat as frozen).
            let w = (k as f64 * 0.37).sin() * 1e-3;
            pending.push(ImuSample {
                header: Header::new(1, k, T0 + k * P, T0 + k * P + 300_000),
                accel: [w, -w, -9.81 + w],
                mag: [0.5, 0.0, 0.866],
                ..ImuSample::default()
            });
            let gps = [GpsSample {
                header: Header::new(1, k, T0 + k * P, T0 + k * P + 200_000),
                pos_ned: [w, -w, -1.0 + w],
                vel_ned: [0.0; 3],
                valid: msgs::GPS_POS_VALID | msgs::GPS_VEL_VALID,
                reserved: [0; 7],
            }];
            let imu: Vec<ImuSample> = if late(k) {
                Vec::new()
            } else {
                std::mem::take(&mut pending)
            };
            let mut inp = input(k, &[]);
            inp.imu = &imu;
            if k % 10 == 0 && !gps_lost(k) {
                inp.gps = &gps;
            }
            out.push(task.cycle(&inp).telemetry);
        }
        out
    }

    fn hover_config() -> ControllerTaskConfig {
        let mut cfg = config(MeasurementSource::Estimator);
        cfg.setpoints.clear();
        cfg
    }

    #[test]
    fn a_gps_outage_holds_the_position_on_dead_reckoning_and_is_left_after() {
        let mut task = ControllerTask::new(hover_config(), 1, T0, false).expect("task");
        // Fixes stop for 5 s from t = 3 s.
        let tel = fly_hover(&mut task, 1200, |k| (300..800).contains(&k));
        let entered = tel
            .iter()
            .position(|t| t.failsafe == 1)
            .expect("failsafe entered");
        // The last fix at 2.9 s, gps_timeout_s = 0.5: position invalid from 3.4 s.
        assert!((335..=345).contains(&entered), "entered at cycle {entered}");
        assert_eq!(
            tel[entered].failsafe_reason,
            FailsafeReason::GpsInvalid as u8
        );
        let left = entered
            + tel[entered..]
                .iter()
                .position(|t| t.failsafe == 0)
                .expect("left");
        // Fixes again from 8.0 s; 5 fresh valid cycles to leave.
        assert!((800..=820).contains(&left), "left at cycle {left}");
        for (k, t) in tel.iter().enumerate().take(left).skip(entered) {
            assert_eq!(
                ControllerMode::from_u8(t.mode),
                Some(ControllerMode::PositionHold),
                "cycle {k}"
            );
            // The law's hover: total thrust near m·g, no descent law.
            let thrust: f64 = t.forces.iter().sum();
            let mg = VehicleParams::PAPER.hover_thrust();
            assert!(
                (thrust - mg).abs() < 0.2 * mg,
                "cycle {k}: thrust {thrust} vs {mg}"
            );
            assert!(
                (t.position[2] + 1.0).abs() < 0.2,
                "cycle {k}: z {}",
                t.position[2]
            );
        }
        assert!(tel[left..]
            .iter()
            .all(|t| t.mode == ControllerMode::Normal as u8
                || t.mode == ControllerMode::DeadReckon as u8));
        assert_eq!(task.counters.failsafe_entries, 1);
        assert_eq!(task.counters.failsafe_exits, 1);
        assert_eq!(task.counters.position_hold_cycles, (left - entered) as u64);
    }

    #[test]
    fn a_late_sample_during_the_position_hold_holds_the_command_and_keeps_the_hold() {
        let mut task = ControllerTask::new(hover_config(), 1, T0, false).expect("task");
        // Fixes stop from 3 s; around the entry (3.4 s) and later, samples arrive a cycle late.
        let late = |k: u64| (338..346).contains(&k) || k.is_multiple_of(37);
        let tel = fly_hover_late(&mut task, 0..1200, |k| (300..800).contains(&k), late);
        let entered = tel.iter().position(|t| t.failsafe == 1).expect("entered");
        let left = entered
            + tel[entered..]
                .iter()
                .position(|t| t.failsafe == 0)
                .expect("left");
        assert!((800..=820).contains(&left), "left at cycle {left}");
        let modes: Vec<u8> = tel[entered..left].iter().map(|t| t.mode).collect();
        assert!(
            modes
                .iter()
                .all(|m| *m == ControllerMode::PositionHold as u8
                    || *m == ControllerMode::Hold as u8),
            "{modes:?}"
        );
        assert!(
            modes.contains(&(ControllerMode::Hold as u8)),
            "no late cycle in the hold"
        );
        assert_eq!(task.counters.failsafe_exits, 1);
    }

    #[test]
    fn a_lasting_gps_loss_descends_after_the_position_hold() {
        let mut cfg = hover_config();
        cfg.position_hold_s = 2.0;
        let mut task = ControllerTask::new(cfg, 1, T0, false).expect("task");
        let tel = fly_hover(&mut task, 800, |k| k >= 300);
        let first = |m: ControllerMode| tel.iter().position(|t| t.mode == m as u8);
        let hold = first(ControllerMode::PositionHold).expect("position hold");
        let descent = first(ControllerMode::FailsafeDescent).expect("descent");
        // Invalid from 3.4 s, held 2 s after the 0.5 s timeout: descent from 5.4 s.
        assert!((335..=345).contains(&hold), "hold from {hold}");
        assert!((535..=545).contains(&descent), "descent from {descent}");
        assert!(tel[hold..descent]
            .iter()
            .all(|t| t.mode == ControllerMode::PositionHold as u8));
        assert!(tel[descent..].iter().all(|t| t.failsafe == 1));
    }

    #[test]
    fn without_a_position_hold_a_gps_loss_descends_at_once() {
        let mut cfg = hover_config();
        cfg.position_hold_s = 0.0;
        let mut task = ControllerTask::new(cfg, 1, T0, false).expect("task");
        let tel = fly_hover(&mut task, 500, |k| k >= 300);
        assert!(tel
            .iter()
            .all(|t| t.mode != ControllerMode::PositionHold as u8));
        let entered = tel.iter().position(|t| t.failsafe == 1).expect("failsafe");
        assert_eq!(tel[entered].mode, ControllerMode::FailsafeDescent as u8);
    }
}

#[cfg(test)]
mod catch_up_tests {
    use super::tests::{config, input, P, T0};
    use super::*;

    /// IMU (every cycle) and GPS (every 10th) of a vehicle hovering with a small wobble.
    pub(crate) fn inputs(k: u64) -> (ImuSample, Option<GpsSample>) {
        let w = (k as f64 * 0.37).sin() * 0.05;
        let imu = ImuSample {
            header: Header::new(1, k, T0 + k * P, T0 + k * P + 300_000),
            gyro: [w * 0.1, -w * 0.1, 0.0],
            accel: [w, -w, -9.81 + w],
            mag: [0.5, 0.0, 0.866],
        };
        let gps = k.is_multiple_of(10).then(|| GpsSample {
            header: Header::new(1, k / 10, T0 + k * P, T0 + k * P + 200_000),
            pos_ned: [0.001 * w, 0.0, -1.0 + 0.001 * w],
            vel_ned: [0.0; 3],
            valid: msgs::GPS_POS_VALID | msgs::GPS_VEL_VALID,
            reserved: [0; 7],
        });
        (imu, gps)
    }

    fn run(late: &[u64]) -> Vec<[f64; 4]> {
        let mut task =
            ControllerTask::new(config(MeasurementSource::Estimator), 1, T0, false).expect("task");
        let mut imu_q = Vec::new();
        let mut gps_q = Vec::new();
        let mut forces = Vec::new();
        for k in 0..60u64 {
            let (imu, gps) = inputs(k);
            imu_q.push(imu);
            gps_q.extend(gps);
            if late.contains(&k) {
                // Nothing arrives this cycle; it all comes with the next one.
                let out = task.cycle(&input(k, &[]));
                assert_eq!(out.telemetry.mode, ControllerMode::Hold as u8, "cycle {k}");
                continue;
            }
            let mut inp = input(k, &[]);
            inp.imu = &imu_q;
            inp.gps = &gps_q;
            let out = task.cycle(&inp);
            imu_q.clear();
            gps_q.clear();
            forces.push((k, out.command.rotor_forces));
        }
        forces
            .into_iter()
            .filter(|(k, _)| *k > 30)
            .map(|(_, f)| f)
            .collect()
    }

    #[test]
    fn late_samples_are_caught_up_in_order_and_the_law_stays_in_step() {
        let on_time = run(&[]);
        let late = run(&[12, 13, 20, 27]);
        assert_eq!(on_time.len(), late.len());
        for (a, b) in on_time.iter().zip(&late) {
            for i in 0..4 {
                assert!((a[i] - b[i]).abs() < 1e-9, "{a:?} vs {b:?}");
            }
        }
    }
}

#[cfg(test)]
mod checkpoint_tests {
    use super::catch_up_tests::inputs;
    use super::tests::{config, input, T0};
    use super::*;

    /// Flies `n` cycles on the test inputs from cycle `from`.
    fn fly(task: &mut ControllerTask, from: u64, n: u64) -> Vec<CycleOutput> {
        (from..from + n)
            .map(|k| {
                let (imu, gps) = inputs(k);
                let imu = [imu];
                let gps: Vec<GpsSample> = gps.into_iter().collect();
                let mut inp = input(k, &[]);
                inp.imu = &imu;
                inp.gps = &gps;
                task.cycle(&inp)
            })
            .collect()
    }

    fn flown() -> (ControllerTask, Box<ControllerCheckpoint>) {
        let mut task =
            ControllerTask::new(config(MeasurementSource::Estimator), 1, T0, false).expect("task");
        fly(&mut task, 0, 40);
        let mut c = Box::new(ControllerCheckpoint::EMPTY);
        task.checkpoint(
            &mut c,
            39,
            T0 + 39 * task.period_ns(),
            T0 + 39 * task.period_ns(),
        )
        .expect("fits");
        (task, c)
    }

    /// A controller resumed from the checkpoint of the cycle before flies the next cycles
    /// exactly as the one that made it: every command bit for bit. Any state the checkpoint
    /// missed would show here.
    #[test]
    fn a_resumed_controller_flies_on_bit_for_bit() {
        let (mut task, c) = flown();
        assert!(
            c.len > 100 && (c.len as usize) < msgs::CHECKPOINT_WORDS,
            "{}",
            c.len
        );
        let now = T0 + 40 * task.period_ns();
        let (imu, _) = inputs(40);
        let mut resumed = ControllerTask::resume(
            config(MeasurementSource::Estimator),
            1,
            T0,
            &c,
            now,
            Some(&imu),
        )
        .expect("resumes");
        assert_eq!(resumed.counters.resumed, 1);
        let a = fly(&mut task, 40, 30);
        let b = fly(&mut resumed, 40, 30);
        for (k, (x, y)) in a.iter().zip(&b).enumerate() {
            assert_eq!(x.command.rotor_forces, y.command.rotor_forces, "cycle {k}");
            assert_eq!(x.command.header.seq, y.command.header.seq, "cycle {k}");
            assert_eq!(x.telemetry.mode, y.telemetry.mode, "cycle {k}");
        }
    }

    #[test]
    fn a_checkpoint_that_does_not_fit_is_refused_with_the_reason() {
        let (_, c) = flown();
        let (imu, _) = inputs(40);
        let now = T0 + 40 * 10_000_000;
        let resume = |c: &ControllerCheckpoint, now: u64, imu: Option<&ImuSample>| {
            ControllerTask::resume(config(MeasurementSource::Estimator), 1, T0, c, now, imu)
                .map(|_| ())
        };
        assert_eq!(resume(&c, now, Some(&imu)), Ok(()));
        // Another run.
        let mut other = c.clone();
        other.header.run_id = 2;
        assert!(matches!(
            resume(&other, now, Some(&imu)),
            Err(ResumeError::Invalid(InvalidReason::WrongRunId { .. }))
        ));
        // Another configuration.
        let mut cfg = config(MeasurementSource::Estimator);
        cfg.failsafe.descent_rate_mps = 0.7;
        let e = ControllerTask::resume(cfg, 1, T0, &c, now, Some(&imu)).map(|_| ());
        assert!(matches!(e, Err(ResumeError::OtherConfig { .. })), "{e:?}");
        // Too old: beyond reinit_after_s (1 s).
        let e = resume(&c, now + 2_000_000_000, Some(&imu));
        assert!(matches!(e, Err(ResumeError::TooOld { .. })), "{e:?}");
        // A NaN anywhere in the state, a word missing.
        // (The last f64 is the trim torque's yaw, before five words of integers.)
        for at in [0usize, 5, c.len as usize / 2, c.len as usize - 6] {
            let mut bad = c.clone();
            bad.words[at] = f64::NAN.to_bits();
            let e = resume(&bad, now, Some(&imu));
            assert!(matches!(e, Err(ResumeError::State(_))), "word {at}: {e:?}");
        }
        let mut short = c.clone();
        short.len -= 1;
        let e = resume(&short, now, Some(&imu));
        assert!(matches!(e, Err(ResumeError::State(_))), "{e:?}");
        // The fresh IMU's magnetometer says the vehicle is turned half around.
        let mut turned = imu;
        turned.mag = [-0.5, 0.0, 0.866];
        let e = resume(&c, now, Some(&turned));
        assert!(matches!(e, Err(ResumeError::Inconsistent { .. })), "{e:?}");
        // The messages' own check: version and length.
        let mut v = c.clone();
        v.version += 1;
        assert!(matches!(
            resume(&v, now, Some(&imu)),
            Err(ResumeError::Invalid(_))
        ));
        let mut l = c.clone();
        l.len = 0;
        assert!(matches!(
            resume(&l, now, Some(&imu)),
            Err(ResumeError::Invalid(_))
        ));
    }
}
