//! Lockstep simulation: one thread, simulated time, deterministic. The plant integrates at its
//! own step with the controller's rotor forces held between control samples. With a sensor
//! profile other than `truth`, the controller reads only the estimator's output, which reads
//! only the emulated IMU and GPS.
//!
//! Two ways to run the controller ([`LockstepMode`]):
//! - **direct** (`quadctl sim`, plots, sweeps): the estimator and the control law composed
//!   here, no failsafe;
//! - **task** (`quadctl soak --lockstep`): the controller process's own cycle,
//!   [`ControllerTask`], configured exactly as `quadctl run` configures the process
//!   ([`controller_task_config`]), fed the `msgs` messages the plant-sim and sensors processes
//!   would publish, stamped on a simulated CLOCK_MONOTONIC timeline (plant state k at
//!   `start + k·step`, GPS at its time of validity, cycles at the process's phase after the
//!   boundary) and validated by the same inboxes; the plant applies the task's motor command,
//!   including `Disarmed` (rotors off). Input freshness, the failsafe (hold, controlled
//!   descent, motors off), recovery and estimator re-initialization are therefore real.

use crate::realtime::setup::controller_task_config;
use control_core::config::ConfigError;
use control_core::controller::{wrap_angle, ControllerKind};
use control_core::estimator::GpsReading;
use control_core::estimator::{Estimator, EstimatorHealth};
use control_core::model::FlState;
use control_core::{AdrcController, ControlInput, Controller, FlController, Measurement};
use msgs::{
    GpsSample, Header, ImuSample, Inbox, MotorCommand, MotorMode, StateMeasurement, GPS_POS_VALID,
    GPS_VEL_VALID,
};
use nalgebra::{Vector3, Vector4};
use plant_sim::dynamics;
use plant_sim::Plant;
use rt_controller::node::{DEFAULT_PHASE_US, MAX_INPUT_AGE_NS};
use rt_controller::task::{ControllerTask, CycleInput, CycleOutput};
use scenario::Scenario;
use sensors::faults::SensorFaultInjector;
use sensors::{GpsEmulator, ImuEmulator, SensorProfile, TrueKinematics, TruthSampler};
use std::time::Instant;

/// How the lockstep runner drives the controller (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LockstepMode {
    /// Estimator and control law composed directly (no failsafe).
    #[default]
    Direct,
    /// The controller process's [`ControllerTask`] in simulated time.
    Task,
}

/// Simulated CLOCK_MONOTONIC instant of scenario time 0 (any non-zero value: an unstamped
/// message is refused).
pub const SIM_START_NS: u64 = 1_000_000_000;
/// Run id of the simulated messages.
const SIM_RUN_ID: u64 = 1;

/// One control sample of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: f64,
    /// Raw set-point (x, y, z, ψ).
    pub setpoint: [f64; 4],
    /// Differentiator-shaped reference χ1 (x, y, z, ψ).
    pub reference: [f64; 4],
    /// True plant state `[x y z φ θ ψ u v w p q r]` at the sample.
    pub state: [f64; 12],
    /// What the controller was given: position, velocity, Euler angles (estimate or sampled
    /// truth).
    pub measured: [f64; 9],
    /// Estimator health (always valid on truth).
    pub position_valid: bool,
    /// The failsafe trigger of real-time mode held: IMU older than 3 control periods, or no
    /// valid position (GPS lost beyond the estimator's timeout).
    pub failsafe_trigger: bool,
    /// Disturbance vector the law used (ESO estimate for ADRC, nominal b for FL).
    pub b_used: [f64; 4],
    /// True b(x) with the actual aerodynamic terms.
    pub b_true: [f64; 4],
    pub zeta: f64,
    /// Commanded rotor forces (before the plant clips them).
    pub forces: [f64; 4],
    pub saturated: bool,
}

impl Sample {
    /// Output (x, y, z, ψ) of the true state.
    pub fn output(&self) -> [f64; 4] {
        [self.state[0], self.state[1], self.state[2], self.state[5]]
    }

    /// Tracking error reference − true output (the paper's e_x = x_d − x), against χ1.
    pub fn error(&self) -> [f64; 4] {
        diff(&self.reference, &self.output())
    }

    /// |position − χ1| (m): the soak's tracking error.
    pub fn tracking_error_m(&self) -> f64 {
        let e = self.error();
        (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
    }

    /// Tracking error against the raw step set-point.
    pub fn error_raw(&self) -> [f64; 4] {
        diff(&self.setpoint, &self.output())
    }

    /// Estimation errors (estimate − truth): position, velocity, attitude (wrapped).
    pub fn estimation_error(&self) -> [Vector3<f64>; 3] {
        let s = &self.state;
        let m = &self.measured;
        [
            Vector3::new(m[0] - s[0], m[1] - s[1], m[2] - s[2]),
            Vector3::new(m[3] - s[6], m[4] - s[7], m[5] - s[8]),
            Vector3::new(
                wrap_angle(m[6] - s[3]),
                wrap_angle(m[7] - s[4]),
                wrap_angle(m[8] - s[5]),
            ),
        ]
    }
}

fn diff(r: &[f64; 4], y: &[f64; 4]) -> [f64; 4] {
    [
        r[0] - y[0],
        r[1] - y[1],
        r[2] - y[2],
        wrap_angle(r[3] - y[3]),
    ]
}

/// A GPS sample as the estimator received it (for plots).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsMark {
    pub stamp: f64,
    pub position: [f64; 3],
    pub accepted: bool,
}

#[derive(Debug, Clone)]
pub struct RunRecord {
    pub kind: ControllerKind,
    pub sensors: SensorProfile,
    pub samples: Vec<Sample>,
    pub gps: Vec<GpsMark>,
    pub wall_time_s: f64,
    /// Time at which the run was stopped because the state left any sane range.
    pub diverged_at: Option<f64>,
    pub ground_contacts: u64,
    /// Final estimator health (None on truth).
    pub health: Option<EstimatorHealth>,
}

/// A run is called diverged when the state is not finite or the output is this far (m, rad)
/// from its reference: the controller has lost the vehicle.
const DIVERGENCE_LIMIT: f64 = 50.0;

/// A commanded rotor force beyond this many f_max means the control law has diverged.
const FORCE_DIVERGENCE_FACTOR: f64 = 100.0;

pub fn build_controller(
    scenario: &Scenario,
    kind: ControllerKind,
) -> Result<Box<dyn Controller>, ConfigError> {
    let on_estimates = scenario.sensors.profile != SensorProfile::Truth;
    let design = scenario.design()?.resolve_eso(on_estimates);
    Ok(match kind {
        ControllerKind::Adrc => Box::new(AdrcController::new(&design)?),
        ControllerKind::Fl => Box::new(FlController::new(&design)?),
    })
}

fn kinematics(plant: &Plant) -> TrueKinematics {
    let s = plant.state();
    TrueKinematics {
        position: dynamics::position(s),
        velocity: dynamics::velocity(s),
        acceleration: plant.acceleration(),
        euler: dynamics::euler(s),
        rates: dynamics::rates(s),
    }
}

/// Where the controller's measurement comes from (one per run, so its size is irrelevant).
#[allow(clippy::large_enum_variant)]
enum Source {
    Truth(TruthSampler),
    Sensors {
        imu: ImuEmulator,
        gps: GpsEmulator,
        estimator: Box<Estimator>,
        imu_steps: usize,
    },
    /// The controller process's task, fed messages.
    Task(Box<TaskDrive>),
}

/// What the emulated sensors process publishes in task mode.
#[allow(clippy::large_enum_variant)]
enum TaskSensors {
    Truth(TruthSampler),
    Emulated {
        imu: ImuEmulator,
        gps: GpsEmulator,
        imu_steps: usize,
    },
}

/// The controller process in simulated time: its task, its inboxes (validation and staleness
/// as in `rt_controller::node`), the messages published since its last cycle, and the plant
/// process's view of the motor command.
struct TaskDrive {
    task: ControllerTask,
    sensors: TaskSensors,
    step_ns: u64,
    period_ns: u64,
    phase_ns: u64,
    imu_in: Inbox<ImuSample>,
    gps_in: Inbox<GpsSample>,
    meas_in: Inbox<StateMeasurement>,
    /// The plant's inbox for motor commands.
    motor_in: Inbox<MotorCommand>,
    imu_q: Vec<ImuSample>,
    gps_q: Vec<GpsSample>,
    meas_q: Vec<StateMeasurement>,
    imu_buf: Vec<ImuSample>,
    gps_buf: Vec<GpsSample>,
    meas_buf: Vec<StateMeasurement>,
    seq: [u64; 3],
    last: Option<CycleOutput>,
}

impl TaskDrive {
    fn stamp_ns(&self, j: usize) -> u64 {
        SIM_START_NS + j as u64 * self.step_ns
    }
}

/// Counters of a task-driven run: what the inboxes refused and what the task did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskStats {
    pub counters: rt_controller::task::TaskCounters,
    /// IMU / GPS samples the estimator's gate rejected, by class.
    pub imu_gate: control_core::estimator::RejectCounts,
    pub gps_gate: control_core::estimator::RejectCounts,
    /// IMU / GPS messages the controller's inboxes refused (invalid content or stale stamp).
    pub imu_inbox_rejected: u64,
    pub gps_inbox_rejected: u64,
    /// Motor commands the plant refused.
    pub motor_rejected: u64,
}

fn steps_of(period: f64, step: f64, field: &str) -> Result<usize, ConfigError> {
    let n = period / step;
    if (n - n.round()).abs() > 1e-6 || n.round() < 1.0 {
        return Err(ConfigError::new(
            field,
            period,
            format!("must be a whole number of plant steps ({step} s)"),
            "period = n * plant.step_s",
        ));
    }
    Ok(n.round() as usize)
}

/// A lockstep run advanced one control sample at a time, so long runs (soaks) can stream
/// their samples instead of keeping them.
pub struct Lockstep {
    scenario: Scenario,
    kind: ControllerKind,
    ctrl: Box<dyn Controller>,
    params: control_core::VehicleParams,
    schedule: plant_sim::DisturbanceSchedule,
    plant: Plant,
    source: Source,
    faults: SensorFaultInjector,
    /// GPS samples a `delayed` fault holds back: (delivery time, reading).
    late_gps: std::collections::VecDeque<(f64, GpsReading, [f64; 3])>,
    ctrl_steps: usize,
    /// Plant step (ns) of the simulated timeline.
    step_ns: u64,
    /// The controller process's staleness limit (control periods), for the direct
    /// composition's failsafe trigger.
    stale_periods: f64,
    n_plant: usize,
    j: usize,
    forces: [f64; 4],
    /// GPS samples the estimator was offered since the last call to `take_gps`.
    gps_marks: Vec<GpsMark>,
    done: bool,
    pub diverged_at: Option<f64>,
}

impl Lockstep {
    /// The direct composition (no failsafe).
    pub fn new(scenario: &Scenario, kind: ControllerKind) -> Result<Self, ConfigError> {
        Self::with_mode(scenario, kind, LockstepMode::Direct)
    }

    pub fn with_mode(
        scenario: &Scenario,
        kind: ControllerKind,
        mode: LockstepMode,
    ) -> Result<Self, ConfigError> {
        let design = scenario.design()?;
        let ctrl = build_controller(scenario, kind)?;
        let params = scenario.vehicle;
        let schedule = scenario.disturbance_schedule();
        let step = scenario.plant.step_s;
        let plant = scenario.plant();
        let ctrl_steps = steps_of(design.period, step, "controller.rate_hz")?;
        let source = match (mode, scenario.sensors.profile) {
            (LockstepMode::Task, profile) => {
                let cfg = controller_task_config(scenario, kind);
                let task = ControllerTask::new(cfg, SIM_RUN_ID, SIM_START_NS, false)?;
                let sensors = if profile == SensorProfile::Truth {
                    TaskSensors::Truth(TruthSampler::new(&scenario.measurement, scenario.seed))
                } else {
                    let imu_cfg = scenario.sensors.imu_config();
                    TaskSensors::Emulated {
                        imu_steps: steps_of(1.0 / imu_cfg.rate_hz, step, "sensors.imu.rate_hz")?,
                        imu: ImuEmulator::new(imu_cfg, params.g, scenario.seed),
                        gps: GpsEmulator::new(scenario.sensors.gps_config(), scenario.seed),
                    }
                };
                let step_ns = (step * 1e9).round() as u64;
                Source::Task(Box::new(TaskDrive {
                    period_ns: task.period_ns(),
                    task,
                    sensors,
                    step_ns,
                    phase_ns: DEFAULT_PHASE_US * 1_000,
                    imu_in: Inbox::new(SIM_RUN_ID),
                    gps_in: Inbox::new(SIM_RUN_ID),
                    meas_in: Inbox::new(SIM_RUN_ID),
                    motor_in: Inbox::new(SIM_RUN_ID),
                    imu_q: Vec::with_capacity(16),
                    gps_q: Vec::with_capacity(16),
                    meas_q: Vec::with_capacity(16),
                    imu_buf: Vec::with_capacity(16),
                    gps_buf: Vec::with_capacity(16),
                    meas_buf: Vec::with_capacity(16),
                    seq: [0; 3],
                    last: None,
                }))
            }
            (LockstepMode::Direct, SensorProfile::Truth) => {
                Source::Truth(TruthSampler::new(&scenario.measurement, scenario.seed))
            }
            (LockstepMode::Direct, _) => {
                let imu_cfg = scenario.sensors.imu_config();
                let imu_steps = steps_of(1.0 / imu_cfg.rate_hz, step, "sensors.imu.rate_hz")?;
                let mag = Vector3::from_column_slice(&imu_cfg.mag_field_ned);
                let p0 = Vector3::from_column_slice(&scenario.initial.position);
                let gps_cfg = scenario.sensors.gps_config();
                let mut estimator = Estimator::new(
                    &scenario.estimator,
                    &gps_cfg.noise_sheet(),
                    params.g,
                    &mag,
                    &p0,
                    scenario.initial.yaw,
                    0.0,
                )?;
                estimator.set_imu_ranges(imu_cfg.gyro.range, imu_cfg.accel.range);
                Source::Sensors {
                    imu: ImuEmulator::new(imu_cfg, params.g, scenario.seed),
                    estimator: Box::new(estimator),
                    gps: GpsEmulator::new(gps_cfg, scenario.seed),
                    imu_steps,
                }
            }
        };
        let n_ctrl = (scenario.duration_s / design.period).round() as usize;
        let schedule_faults = sensors::faults::FaultSchedule {
            faults: scenario.faults.clone(),
        };
        Ok(Self {
            kind,
            ctrl,
            params,
            schedule,
            plant,
            source,
            faults: SensorFaultInjector::new(&schedule_faults, scenario.seed),
            late_gps: Default::default(),
            ctrl_steps,
            step_ns: (step * 1e9).round() as u64,
            stale_periods: controller_task_config(scenario, kind).stale_periods,
            n_plant: n_ctrl * ctrl_steps,
            j: 0,
            forces: [params.hover_thrust() / 4.0; 4],
            gps_marks: Vec::new(),
            done: false,
            diverged_at: None,
            scenario: scenario.clone(),
        })
    }

    pub fn kind(&self) -> ControllerKind {
        self.kind
    }

    /// Scenario time (s) of plant step `j` on the simulated CLOCK_MONOTONIC timeline: the
    /// integer nanosecond stamp of the step, in seconds, exactly as the controller task reads
    /// a stamp. Both modes use it, so they see bit-identical sample times.
    fn time_of(&self, j: usize) -> f64 {
        (j as u64 * self.step_ns) as f64 * 1e-9
    }

    pub fn ground_contacts(&self) -> u64 {
        self.plant.ground_contacts
    }

    /// Estimator health now (None on truth).
    pub fn health(&self) -> Option<EstimatorHealth> {
        let t = self.j as f64 * self.plant.step_s();
        match &self.source {
            Source::Truth(_) => None,
            Source::Sensors { estimator, .. } => Some(estimator.output(t).health),
            Source::Task(d) => d.task.estimator().map(|e| e.output(t).health),
        }
    }

    pub fn mode(&self) -> LockstepMode {
        match self.source {
            Source::Task(_) => LockstepMode::Task,
            _ => LockstepMode::Direct,
        }
    }

    /// The task's counters and what was refused on the way (task mode only).
    pub fn task_stats(&self) -> Option<TaskStats> {
        match &self.source {
            Source::Task(d) => Some(TaskStats {
                counters: d.task.counters,
                imu_gate: d.task.imu_rejected(),
                gps_gate: d.task.gps_rejected(),
                imu_inbox_rejected: d.imu_in.rejected,
                gps_inbox_rejected: d.gps_in.rejected,
                motor_rejected: d.motor_in.rejected,
            }),
            _ => None,
        }
    }

    /// Samples the fault schedule altered or dropped so far: (IMU, GPS).
    pub fn faults_altered(&self) -> (u64, u64) {
        (self.faults.imu_altered, self.faults.gps_altered)
    }

    /// The controller task's configuration (task mode only).
    pub fn task_config(&self) -> Option<&rt_controller::task::ControllerTaskConfig> {
        match &self.source {
            Source::Task(d) => Some(d.task.config()),
            _ => None,
        }
    }

    /// The last motor command the task published (task mode only).
    pub fn last_command(&self) -> Option<MotorCommand> {
        match &self.source {
            Source::Task(d) => d.last.map(|o| o.command),
            _ => None,
        }
    }

    /// GPS samples offered to the estimator since the last call.
    pub fn take_gps(&mut self) -> Vec<GpsMark> {
        std::mem::take(&mut self.gps_marks)
    }

    /// Advances to the next control sample and returns it; None at the end of the run or after
    /// the run was found diverged.
    pub fn next_sample(&mut self) -> Option<Sample> {
        if self.done {
            return None;
        }
        if matches!(self.source, Source::Task(_)) {
            return self.next_sample_task();
        }
        loop {
            let j = self.j;
            let t = self.time_of(j);
            let truth = kinematics(&self.plant);
            let (measurement, valid, trigger) = self.measure(j, t, &truth);
            let mut produced = None;
            if let Some(measurement) = measurement {
                if j == 0 {
                    self.ctrl
                        .reset(&measurement, &self.scenario.initial_setpoint());
                }
                let setpoint = self.scenario.setpoint_at(t);
                let out = self.ctrl.step(&ControlInput {
                    measurement,
                    setpoint,
                });
                self.forces = out.rotor_forces;
                let s = *self.plant.state();
                let mut sample = record(
                    &self.params,
                    &self.schedule,
                    t,
                    &s,
                    &measurement,
                    valid,
                    &setpoint,
                    &out,
                );
                sample.failsafe_trigger = trigger;
                // Lost: a non-finite state, an output far from its reference, or a commanded
                // force no rotor could ever produce (the law has blown up, even if the ground
                // plane keeps the vehicle itself in range).
                let lost =
                    vehicle_lost(s.as_slice(), &sample, &out.rotor_forces, self.params.f_max);
                if lost {
                    self.diverged_at = Some(t);
                    self.done = true;
                }
                produced = Some(sample);
            }
            if j >= self.n_plant {
                self.done = true;
            }
            if !self.done {
                self.plant.step(&self.forces);
                self.j += 1;
            }
            if produced.is_some() || self.done {
                return produced;
            }
        }
    }

    /// Task mode: publish the sensors' messages of each plant step, run a controller cycle at
    /// each control boundary and apply its command, until the next control sample.
    fn next_sample_task(&mut self) -> Option<Sample> {
        loop {
            let j = self.j;
            let t = self.time_of(j);
            let truth = kinematics(&self.plant);
            let Source::Task(d) = &mut self.source else {
                return None;
            };
            let stamp = d.stamp_ns(j);
            let control = j.is_multiple_of(self.ctrl_steps);
            // The sensors process: GPS before IMU within one plant step.
            match &mut d.sensors {
                TaskSensors::Truth(sampler) => {
                    if control {
                        let m = sampler.sample(&truth);
                        d.meas_q.push(StateMeasurement {
                            header: Header::new(SIM_RUN_ID, d.seq[2], stamp, stamp),
                            position: m.position.into(),
                            velocity: m.velocity.into(),
                            euler: m.euler.into(),
                            rates: m.rates.into(),
                            acceleration: m.acceleration.into(),
                        });
                        d.seq[2] += 1;
                    }
                }
                TaskSensors::Emulated {
                    imu,
                    gps,
                    imu_steps,
                } => {
                    gps.tick(t, &truth);
                    while let Some(g) = gps.poll(t) {
                        if let Some((reading, delay)) = self.faults.gps(g.reading()) {
                            self.late_gps
                                .push_back((t + delay, reading, g.position.into()));
                        }
                    }
                    while self
                        .late_gps
                        .front()
                        .is_some_and(|(due, _, _)| *due <= t + 1e-12)
                    {
                        let Some((_, r, _)) = self.late_gps.pop_front() else {
                            break;
                        };
                        // Stamped with the time of validity, as the sensors process does.
                        let valid_ns = SIM_START_NS as f64 + r.stamp * 1e9;
                        d.gps_q.push(GpsSample {
                            header: Header::new(
                                SIM_RUN_ID,
                                d.seq[1],
                                valid_ns.round().max(1.0) as u64,
                                stamp,
                            ),
                            pos_ned: r.position.into(),
                            vel_ned: r.velocity.into(),
                            valid: GPS_POS_VALID | GPS_VEL_VALID,
                            reserved: [0; 7],
                        });
                        d.seq[1] += 1;
                    }
                    if j.is_multiple_of(*imu_steps) {
                        let ranges = (imu.config().gyro.range, imu.config().accel.range);
                        let r = self.faults.imu(imu.sample(t, &truth), ranges);
                        d.imu_q.push(ImuSample {
                            header: Header::new(SIM_RUN_ID, d.seq[0], stamp, stamp),
                            gyro: r.gyro.into(),
                            accel: r.accel.into(),
                            mag: r.mag.into(),
                        });
                        d.seq[0] += 1;
                    }
                }
            }
            let mut produced = None;
            if control {
                let index = (j / self.ctrl_steps) as u64;
                let scheduled = SIM_START_NS + index * d.period_ns + d.phase_ns;
                // The controller's drain: every message published by its wake-up, validated.
                d.imu_buf.clear();
                d.gps_buf.clear();
                d.meas_buf.clear();
                for m in d.imu_q.drain(..) {
                    if d.imu_in
                        .accept_fresh(&m, scheduled, MAX_INPUT_AGE_NS)
                        .is_ok()
                    {
                        d.imu_buf.push(m);
                    }
                }
                for m in d.gps_q.drain(..) {
                    if d.gps_in
                        .accept_fresh(&m, scheduled, MAX_INPUT_AGE_NS)
                        .is_ok()
                    {
                        d.gps_buf.push(m);
                    }
                }
                for m in d.meas_q.drain(..) {
                    if d.meas_in
                        .accept_fresh(&m, scheduled, MAX_INPUT_AGE_NS)
                        .is_ok()
                    {
                        d.meas_buf.push(m);
                    }
                }
                let gps_used = d.task.counters.gps_used;
                let out = d.task.cycle(&CycleInput {
                    index,
                    scheduled_ns: scheduled,
                    woke_ns: scheduled,
                    lateness_ns: 0,
                    prev_exec_ns: 0,
                    imu: &d.imu_buf,
                    gps: &d.gps_buf,
                    measured: &d.meas_buf,
                });
                // Simulated time never misses a deadline.
                d.task.note_deadline(false);
                d.last = Some(out);
                if d.task.counters.gps_used > gps_used {
                    // The newest fix the estimator accepted (for the soak's outage deadlines).
                    if let Some(e) = d.task.estimator() {
                        let h = e.output(t).health;
                        self.gps_marks.push(GpsMark {
                            stamp: t - h.time_since_gps,
                            position: e.output(t).measurement.position.into(),
                            accepted: true,
                        });
                    }
                }
                // The plant process: a valid command is applied (rotors off when disarmed);
                // an invalid one is refused and the previous forces stay.
                let mut cmd = out.command;
                cmd.header.publish_ns = scheduled;
                if d.motor_in.accept(&cmd).is_ok() {
                    self.forces = if cmd.mode() == Some(MotorMode::Disarmed) {
                        [0.0; 4]
                    } else {
                        cmd.rotor_forces
                    };
                }
                let s = *self.plant.state();
                let sample = task_sample(&self.params, &self.schedule, t, &s, &out);
                let lost = vehicle_lost(
                    s.as_slice(),
                    &sample,
                    &out.command.rotor_forces,
                    self.params.f_max,
                );
                if lost {
                    self.diverged_at = Some(t);
                    self.done = true;
                }
                produced = Some(sample);
            }
            if j >= self.n_plant {
                self.done = true;
            }
            if !self.done {
                self.plant.step(&self.forces);
                self.j += 1;
            }
            if produced.is_some() || self.done {
                return produced;
            }
        }
    }

    /// Sensors and estimator at plant step j; the measurement when j is a control instant.
    fn measure(
        &mut self,
        j: usize,
        t: f64,
        truth: &TrueKinematics,
    ) -> (Option<Measurement>, bool, bool) {
        let control = j.is_multiple_of(self.ctrl_steps);
        let stale_after = self.stale_periods * self.ctrl_steps as f64 * self.plant.step_s() + 1e-9;
        match &mut self.source {
            Source::Task(_) => (None, false, false),
            Source::Truth(sampler) => (control.then(|| sampler.sample(truth)), true, false),
            Source::Sensors {
                imu,
                gps,
                estimator,
                imu_steps,
            } => {
                gps.tick(t, truth);
                while let Some(g) = gps.poll(t) {
                    if let Some((reading, delay)) = self.faults.gps(g.reading()) {
                        self.late_gps
                            .push_back((t + delay, reading, g.position.into()));
                    }
                }
                while self
                    .late_gps
                    .front()
                    .is_some_and(|(due, _, _)| *due <= t + 1e-12)
                {
                    let Some((_, reading, _)) = self.late_gps.pop_front() else {
                        break;
                    };
                    let accepted = estimator.on_gps(&reading, t);
                    self.gps_marks.push(GpsMark {
                        stamp: reading.stamp,
                        position: reading.position.into(),
                        accepted,
                    });
                }
                if j.is_multiple_of(*imu_steps) {
                    let ranges = (imu.config().gyro.range, imu.config().accel.range);
                    let sample = self.faults.imu(imu.sample(t, truth), ranges);
                    estimator.on_imu(&sample);
                }
                let out = estimator.output(t);
                let h = out.health;
                (
                    control.then_some(out.measurement),
                    h.position_valid,
                    !h.position_valid || h.time_since_imu > stale_after,
                )
            }
        }
    }
}

/// Runs the scenario with one controller (direct composition) and keeps every sample.
pub fn run(scenario: &Scenario, kind: ControllerKind) -> Result<RunRecord, ConfigError> {
    run_with(scenario, kind, LockstepMode::Direct)
}

/// Runs the scenario with one controller in the given mode and keeps every sample.
pub fn run_with(
    scenario: &Scenario,
    kind: ControllerKind,
    mode: LockstepMode,
) -> Result<RunRecord, ConfigError> {
    let mut sim = Lockstep::with_mode(scenario, kind, mode)?;
    let n = (scenario.duration_s * sim.scenario.controller.rate_hz).round() as usize;
    let mut samples = Vec::with_capacity(n + 1);
    let mut gps = Vec::new();
    let started = Instant::now();
    while let Some(s) = sim.next_sample() {
        samples.push(s);
        gps.append(&mut sim.gps_marks);
    }
    Ok(RunRecord {
        kind,
        sensors: scenario.sensors.profile,
        samples,
        gps,
        wall_time_s: started.elapsed().as_secs_f64(),
        diverged_at: sim.diverged_at,
        ground_contacts: sim.plant.ground_contacts,
        health: sim.health(),
    })
}

#[allow(clippy::too_many_arguments)]
fn record(
    params: &control_core::VehicleParams,
    schedule: &plant_sim::DisturbanceSchedule,
    t: f64,
    s: &plant_sim::PlantState,
    m: &Measurement,
    position_valid: bool,
    setpoint: &Vector4<f64>,
    out: &control_core::ControlOutput,
) -> Sample {
    let fl_state = FlState {
        euler: dynamics::euler(s),
        rates: dynamics::rates(s),
        zeta: out.zeta,
        xi: out.xi,
    };
    let b_true = crate::truth::true_b(params, &fl_state, &schedule.aero(t));
    let mut measured = [0.0; 9];
    measured[0..3].copy_from_slice(m.position.as_slice());
    measured[3..6].copy_from_slice(m.velocity.as_slice());
    measured[6..9].copy_from_slice(m.euler.as_slice());
    Sample {
        t,
        setpoint: (*setpoint).into(),
        reference: out.reference.chi1().into(),
        state: (*s).into(),
        measured,
        position_valid,
        failsafe_trigger: false,
        b_used: out.b_used.into(),
        b_true: b_true.into(),
        zeta: out.zeta,
        forces: out.rotor_forces,
        saturated: out.saturated,
    }
}

/// A control sample of task mode, from the task's telemetry and command.
fn task_sample(
    params: &control_core::VehicleParams,
    schedule: &plant_sim::DisturbanceSchedule,
    t: f64,
    s: &plant_sim::PlantState,
    out: &CycleOutput,
) -> Sample {
    let tel = &out.telemetry;
    let fl_state = FlState {
        euler: dynamics::euler(s),
        rates: dynamics::rates(s),
        zeta: tel.zeta,
        xi: tel.xi,
    };
    let b_true = crate::truth::true_b(params, &fl_state, &schedule.aero(t));
    let mut measured = [0.0; 9];
    measured[0..3].copy_from_slice(&tel.position);
    measured[3..6].copy_from_slice(&tel.velocity);
    measured[6..9].copy_from_slice(&tel.euler);
    Sample {
        t,
        setpoint: tel.setpoint,
        reference: tel.chi1,
        state: (*s).into(),
        measured,
        position_valid: tel.position_valid != 0,
        failsafe_trigger: tel.failsafe != 0,
        b_used: tel.b_hat,
        b_true: b_true.into(),
        zeta: tel.zeta,
        forces: out.command.rotor_forces,
        saturated: tel.saturated != 0,
    }
}

/// The vehicle is lost (the run stops): a non-finite state, a tracking error beyond
/// `DIVERGENCE_LIMIT`, or a commanded force no rotor could produce. One rule for both modes.
fn vehicle_lost(state: &[f64], sample: &Sample, forces: &[f64; 4], f_max: f64) -> bool {
    !state.iter().all(|v| v.is_finite())
        || sample
            .error()
            .iter()
            .any(|e| e.is_nan() || e.abs() >= DIVERGENCE_LIMIT)
        || forces
            .iter()
            .any(|f| f.is_nan() || f.abs() > FORCE_DIVERGENCE_FACTOR * f_max)
}
