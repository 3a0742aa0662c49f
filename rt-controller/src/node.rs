//! The controller process's I/O around [`ControllerTask`]: the subscribers, their inboxes
//! (validation + sequence accounting), fixed drain buffers and the publishers. Generic over the
//! iceoryx2 service so tests can run the real cycle on `local::Service`.
//!
//! [`ControllerNode::cycle`] is the body of the RT loop: drain without blocking, run the task,
//! publish. It allocates nothing (drain buffers are fixed arrays sized to the subscriber
//! buffers; iceoryx2's receive and loan/send use pre-allocated shared memory, and over
//! `msgs::Transport` the per-loan handle comes from the pool `msgs::publisher` filled).

use crate::task::{ControllerTask, CycleInput, CycleOutput, MeasurementSource};
use msgs::iceoryx2::node::Node;
use msgs::iceoryx2::port::publisher::Publisher;
use msgs::iceoryx2::port::subscriber::Subscriber;
use msgs::iceoryx2::service::Service;
use msgs::{
    open_service, publisher, subscriber, ControllerTelemetry, GpsSample, HealthStats, ImuSample,
    Inbox, Message, MotorCommand, ProcessKind, RunControl, ServiceError, ServiceNames,
    StateMeasurement, Topic,
};
use rt_runtime::process::{health, TopicStats};
use rt_runtime::{now_ns, sleep_until_ns, MonitorCounters, Wake};

/// Capacity of each drain buffer: the topic's subscriber buffer, so one drain empties it.
const IMU_CAP: usize = 64;
const GPS_CAP: usize = 16;
const MEAS_CAP: usize = 64;
/// A stamp older than this is refused outright (the failsafe reacts to the age long before).
pub const MAX_INPUT_AGE_NS: u64 = 1_000_000_000;
/// Default offset of the controller's cycle boundaries after the plant's (µs): the sensors have
/// published the boundary's samples by then. The lockstep runner's task-driven mode schedules
/// its cycles with the same offset.
pub const DEFAULT_PHASE_US: u64 = 600;
/// Default wait for a late sample after the scheduled start, and the poll step of that wait.
pub const DEFAULT_GRACE_NS: u64 = 2_500_000;
const GRACE_POLL_NS: u64 = 200_000;

/// Fixed-size buffer the drained messages of one topic land in.
struct Drained<M: Copy + Default, const N: usize> {
    buf: [M; N],
    len: usize,
    /// Messages that did not fit (a drain always empties the subscriber).
    overflow: u64,
}

impl<M: Copy + Default, const N: usize> Drained<M, N> {
    fn new() -> Self {
        Self {
            buf: [M::default(); N],
            len: 0,
            overflow: 0,
        }
    }
    fn push(&mut self, m: M) {
        if self.len < N {
            self.buf[self.len] = m;
            self.len += 1;
        } else {
            // Keep the newest: shift is O(N) but happens only after a long stall.
            self.buf.copy_within(1.., 0);
            self.buf[N - 1] = m;
            self.overflow += 1;
        }
    }
    fn as_slice(&self) -> &[M] {
        &self.buf[..self.len]
    }
}

fn drain<S: Service, M: Message + Default, const N: usize>(
    sub: &Subscriber<S, M, ()>,
    inbox: &mut Inbox<M>,
    out: &mut Drained<M, N>,
    now: u64,
    receive_errors: &mut u64,
) {
    loop {
        match sub.receive() {
            Ok(Some(sample)) => {
                let m = *sample.payload();
                if inbox.accept_fresh(&m, now, MAX_INPUT_AGE_NS).is_ok() {
                    out.push(m);
                }
            }
            Ok(None) => break,
            Err(_) => {
                *receive_errors += 1;
                break;
            }
        }
    }
}

pub struct ControllerNode<S: Service> {
    run_id: u64,
    instance: u64,
    imu_sub: Subscriber<S, ImuSample, ()>,
    gps_sub: Subscriber<S, GpsSample, ()>,
    meas_sub: Subscriber<S, StateMeasurement, ()>,
    control_sub: Subscriber<S, RunControl, ()>,
    motor_pub: Publisher<S, MotorCommand, ()>,
    telemetry_pub: Publisher<S, ControllerTelemetry, ()>,
    health_pub: Publisher<S, HealthStats, ()>,
    pub imu: Inbox<ImuSample>,
    pub gps: Inbox<GpsSample>,
    pub measured: Inbox<StateMeasurement>,
    pub control: Inbox<RunControl>,
    imu_buf: Drained<ImuSample, IMU_CAP>,
    gps_buf: Drained<GpsSample, GPS_CAP>,
    meas_buf: Drained<StateMeasurement, MEAS_CAP>,
    health_seq: u64,
    /// How long a cycle waits for its sample after its scheduled start.
    pub grace_ns: u64,
    /// Sleeps spent waiting for a late sample.
    pub grace_polls: u64,
    pub send_errors: u64,
    pub receive_errors: u64,
    pub stop_requested: bool,
    /// Newest sensor sample's stamp → this cycle's motor command published (ns); `None` before
    /// the first sample (sensor-to-actuator latency, first half).
    pub last_sensor_to_command_ns: Option<u64>,
}

impl<S: Service> ControllerNode<S> {
    pub fn new(
        node: &Node<S>,
        names: &ServiceNames,
        run_id: u64,
        instance: u64,
    ) -> Result<Self, ServiceError> {
        let imu_svc = open_service::<S, ImuSample>(node, names)?;
        let gps_svc = open_service::<S, GpsSample>(node, names)?;
        let meas_svc = open_service::<S, StateMeasurement>(node, names)?;
        let control_svc = open_service::<S, RunControl>(node, names)?;
        let motor_svc = open_service::<S, MotorCommand>(node, names)?;
        let tel_svc = open_service::<S, ControllerTelemetry>(node, names)?;
        let health_svc = open_service::<S, HealthStats>(node, names)?;
        Ok(Self {
            run_id,
            instance,
            imu_sub: subscriber(&imu_svc)?,
            gps_sub: subscriber(&gps_svc)?,
            meas_sub: subscriber(&meas_svc)?,
            control_sub: subscriber(&control_svc)?,
            motor_pub: publisher(&motor_svc)?,
            telemetry_pub: publisher(&tel_svc)?,
            health_pub: publisher(&health_svc)?,
            imu: Inbox::new(run_id),
            gps: Inbox::new(run_id),
            measured: Inbox::new(run_id),
            control: Inbox::new(run_id),
            imu_buf: Drained::new(),
            gps_buf: Drained::new(),
            meas_buf: Drained::new(),
            health_seq: 0,
            grace_ns: DEFAULT_GRACE_NS,
            grace_polls: 0,
            send_errors: 0,
            receive_errors: 0,
            stop_requested: false,
            last_sensor_to_command_ns: None,
        })
    }

    fn drain_all(&mut self, source: MeasurementSource, now: u64) -> Option<u64> {
        match source {
            MeasurementSource::Estimator => {
                drain(
                    &self.imu_sub,
                    &mut self.imu,
                    &mut self.imu_buf,
                    now,
                    &mut self.receive_errors,
                );
                drain(
                    &self.gps_sub,
                    &mut self.gps,
                    &mut self.gps_buf,
                    now,
                    &mut self.receive_errors,
                );
                self.imu_buf.as_slice().last().map(|m| m.header.stamp_ns)
            }
            MeasurementSource::Truth => {
                drain(
                    &self.meas_sub,
                    &mut self.measured,
                    &mut self.meas_buf,
                    now,
                    &mut self.receive_errors,
                );
                self.meas_buf.as_slice().last().map(|m| m.header.stamp_ns)
            }
        }
    }

    /// One cycle: drain, run the task, publish. Returns the input age for the monitor.
    ///
    /// When the sample of this cycle's instant has not arrived yet, the cycle waits for it in
    /// short absolute sleeps (never a spin) up to `grace_ns` after its scheduled start: the
    /// producers run at lower priority and, after a host stall, resume after the controller.
    pub fn cycle(
        &mut self,
        task: &mut ControllerTask,
        wake: &Wake,
        prev_exec_ns: u64,
    ) -> Option<u64> {
        let out = self.compute(task, wake, prev_exec_ns);
        self.publish(&out);
        out.input_age_ns
    }

    /// Drain (with the grace wait) and the task: everything but the publication.
    pub fn compute(
        &mut self,
        task: &mut ControllerTask,
        wake: &Wake,
        prev_exec_ns: u64,
    ) -> CycleOutput {
        let source = task.config().source;
        self.imu_buf.len = 0;
        self.gps_buf.len = 0;
        self.meas_buf.len = 0;
        let expected = task.expected_stamp_ns(wake.index);
        let mut newest = self.drain_all(source, wake.woke_ns);
        let give_up = wake.scheduled_ns.saturating_add(self.grace_ns);
        while newest.is_none_or(|s| s < expected) && now_ns() < give_up {
            sleep_until_ns((now_ns() + GRACE_POLL_NS).min(give_up));
            if let Some(s) = self.drain_all(source, now_ns()) {
                newest = Some(s);
            }
            self.grace_polls += 1;
        }
        task.cycle(&CycleInput {
            index: wake.index,
            scheduled_ns: wake.scheduled_ns,
            woke_ns: wake.woke_ns,
            lateness_ns: wake.lateness_ns,
            prev_exec_ns,
            imu: self.imu_buf.as_slice(),
            gps: self.gps_buf.as_slice(),
            measured: self.meas_buf.as_slice(),
        })
    }

    /// Publishes the motor command and the telemetry of a cycle.
    pub fn publish(&mut self, out: &CycleOutput) {
        let mut cmd = out.command;
        cmd.header.publish_ns = now_ns();
        if self.motor_pub.send_copy(cmd).is_err() {
            self.send_errors += 1;
            self.last_sensor_to_command_ns = None;
        } else {
            self.last_sensor_to_command_ns = (cmd.source_stamp_ns > 0)
                .then(|| cmd.header.publish_ns.saturating_sub(cmd.source_stamp_ns));
        }
        let mut tel = out.telemetry;
        tel.header.publish_ns = now_ns();
        if self.telemetry_pub.send_copy(tel).is_err() {
            self.send_errors += 1;
        }
    }

    /// Reads run control (stop requests). Allocation-free.
    pub fn poll_control(&mut self) {
        while let Ok(Some(s)) = self.control_sub.receive() {
            let m = *s.payload();
            if self.control.accept(&m).is_ok() && m.stop_requested() {
                self.stop_requested = true;
            }
        }
    }

    /// Publishes the health message (about once per second). Allocation-free.
    pub fn publish_health(
        &mut self,
        counters: &MonitorCounters,
        lateness: (u64, u64, u64),
        faults: u64,
        mode: u8,
    ) {
        let gaps = self.imu.seq.gaps + self.gps.seq.gaps + self.measured.seq.gaps;
        let rejected = self.imu.rejected + self.gps.rejected + self.measured.rejected;
        let h = health(
            self.run_id,
            self.health_seq,
            now_ns(),
            ProcessKind::Controller,
            self.instance,
            counters,
            lateness,
            gaps,
            rejected,
            faults,
            mode,
        );
        self.health_seq += 1;
        if self.health_pub.send_copy(h).is_err() {
            self.send_errors += 1;
        }
    }

    /// Drain-buffer overflows (messages dropped because more arrived than a buffer holds).
    pub fn drain_overflows(&self) -> u64 {
        self.imu_buf.overflow + self.gps_buf.overflow + self.meas_buf.overflow
    }

    pub fn topic_stats(&self) -> [(Topic, TopicStats); 4] {
        [
            (Topic::Imu, TopicStats::of(&self.imu)),
            (Topic::Gps, TopicStats::of(&self.gps)),
            (Topic::Measured, TopicStats::of(&self.measured)),
            (Topic::Control, TopicStats::of(&self.control)),
        ]
    }
}
