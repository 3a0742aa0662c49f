//! The controller process's I/O around [`ControllerTask`]: the subscribers, their inboxes
//! (validation + sequence accounting), fixed drain buffers and the publishers. Generic over the
//! iceoryx2 service (one whose event listener has a file descriptor to wait on).
//!
//! [`ControllerNode::cycle`] is the body of the RT loop: drain without blocking, run the task,
//! publish. It allocates nothing (drain buffers are fixed arrays sized to the subscriber
//! buffers; iceoryx2's receive and loan/send use pre-allocated shared memory, and over
//! `msgs::Transport` the per-loan handle comes from the pool `msgs::publisher` filled).

use crate::task::{ControllerTask, CycleInput, CycleOutput, MeasurementSource};
use msgs::iceoryx2::node::Node;
use msgs::iceoryx2::port::listener::Listener;
use msgs::iceoryx2::port::notifier::Notifier;
use msgs::iceoryx2::port::publisher::Publisher;
use msgs::iceoryx2::port::subscriber::Subscriber;
use msgs::iceoryx2::prelude::FileDescriptorBased;
use msgs::iceoryx2::service::Service;
use msgs::{
    drain_into, listener, notifier, open_event, open_service, publisher, subscriber, BaroSample,
    ControllerTelemetry, CycleRecord, CycleSamples, CycleStart, Drained, GpsSample, Header,
    ImuSample, Inbox, Message, MotorCommand, ServiceError, ServiceNames, StateMeasurement, Topic,
    MAX_CYCLE_PARTS,
};
use rt_runtime::process::TopicStats;
use rt_runtime::{now_ns, sleep_until_ns, wait_for_arrival, Arrival, ArrivalSource, Wake};

/// Capacity of each drain buffer: the topic's subscriber buffer, so one drain empties it.
const IMU_CAP: usize = 64;
const GPS_CAP: usize = 16;
const MEAS_CAP: usize = 64;
const BARO_CAP: usize = 64;
/// A stamp older than this is refused outright (the failsafe reacts to the age long before).
pub const MAX_INPUT_AGE_NS: u64 = 1_000_000_000;
/// The poll step of a time-triggered cycle's wait for a late sample.
const GRACE_POLL_NS: u64 = 200_000;

fn drain<S: Service, M: Message + Default, const N: usize>(
    sub: &Subscriber<S, M, ()>,
    inbox: &mut Inbox<M>,
    out: &mut Drained<M, N>,
    now: u64,
    receive_errors: &mut u64,
) {
    if !drain_into(sub, inbox, out, now, MAX_INPUT_AGE_NS) {
        *receive_errors += 1;
    }
}

pub struct ControllerNode<S: Service> {
    imu_sub: Subscriber<S, ImuSample, ()>,
    imu_listener: Listener<S>,
    meas_listener: Listener<S>,
    gps_sub: Subscriber<S, GpsSample, ()>,
    meas_sub: Subscriber<S, StateMeasurement, ()>,
    baro_sub: Subscriber<S, BaroSample, ()>,
    motor_pub: Publisher<S, MotorCommand, ()>,
    /// Wakes a split run's bridge as each command is published (it sleeps on the event
    /// instead of polling; on one host nothing listens).
    motor_ready: Notifier<S>,
    telemetry_pub: Publisher<S, ControllerTelemetry, ()>,
    cycle_pub: Publisher<S, CycleRecord, ()>,
    /// The current cycle's record, packed after the task ran (set-up allocates it).
    record_parts: Box<[CycleRecord; MAX_CYCLE_PARTS]>,
    record_used: usize,
    /// What every record of this instance carries, and the next one's start.
    record_template: CycleRecord,
    record_seq: u64,
    /// Cycles whose inputs did not fit the record's parts (never expected: sized to the
    /// drain buffers).
    pub record_overflows: u64,
    pub imu: Inbox<ImuSample>,
    pub gps: Inbox<GpsSample>,
    pub measured: Inbox<StateMeasurement>,
    pub baro: Inbox<BaroSample>,
    imu_buf: Drained<ImuSample, IMU_CAP>,
    gps_buf: Drained<GpsSample, GPS_CAP>,
    meas_buf: Drained<StateMeasurement, MEAS_CAP>,
    baro_buf: Drained<BaroSample, BARO_CAP>,
    /// How long a cycle waits for its sample after its scheduled start.
    pub grace_ns: u64,
    /// Sleeps spent waiting for a late sample.
    pub grace_polls: u64,
    pub send_errors: u64,
    pub receive_errors: u64,
    /// Failed waits on an input event (data-triggered).
    pub wait_errors: u64,
    /// Newest sensor sample's stamp → this cycle's motor command published (ns); `None` before
    /// the first sample (sensor-to-actuator latency, first half).
    pub last_sensor_to_command_ns: Option<u64>,
    /// This cycle's newest sensor sample published → the motor command computed from it
    /// published (ns): the controller's own reaction, wake-up included; `None` when the
    /// command did not come from a sample received in this cycle.
    pub last_publish_to_command_ns: Option<u64>,
    /// Header of the newest sensor sample received in the current cycle.
    cycle_input: Option<msgs::Header>,
    /// The clock the data-triggered wait judges stamps and its deadline by: CLOCK_MONOTONIC;
    /// a test on a simulated timeline replaces it.
    pub clock: fn() -> u64,
}

impl<S: Service> ControllerNode<S>
where
    Listener<S>: FileDescriptorBased,
{
    pub fn new(node: &Node<S>, names: &ServiceNames, run_id: u64) -> Result<Self, ServiceError> {
        let imu_svc = open_service::<S, ImuSample>(node, names)?;
        let gps_svc = open_service::<S, GpsSample>(node, names)?;
        let meas_svc = open_service::<S, StateMeasurement>(node, names)?;
        let baro_svc = open_service::<S, BaroSample>(node, names)?;
        let motor_svc = open_service::<S, MotorCommand>(node, names)?;
        let tel_svc = open_service::<S, ControllerTelemetry>(node, names)?;
        let cycle_svc = open_service::<S, CycleRecord>(node, names)?;
        Ok(Self {
            imu_sub: subscriber(&imu_svc)?,
            imu_listener: listener(&open_event(node, names, Topic::Imu)?)?,
            meas_listener: listener(&open_event(node, names, Topic::Measured)?)?,
            gps_sub: subscriber(&gps_svc)?,
            meas_sub: subscriber(&meas_svc)?,
            baro_sub: subscriber(&baro_svc)?,
            motor_pub: publisher(&motor_svc)?,
            motor_ready: notifier(&open_event(node, names, Topic::Motor)?)?,
            telemetry_pub: publisher(&tel_svc)?,
            cycle_pub: publisher(&cycle_svc)?,
            record_parts: Box::new([CycleRecord::default(); MAX_CYCLE_PARTS]),
            record_used: 0,
            record_template: CycleRecord {
                header: Header::new(run_id, 0, 0, 0),
                start: CycleStart::First as u8,
                ..CycleRecord::default()
            },
            record_seq: 0,
            record_overflows: 0,
            imu: Inbox::new(run_id),
            gps: Inbox::new(run_id),
            measured: Inbox::new(run_id),
            baro: Inbox::new(run_id),
            imu_buf: Drained::default(),
            gps_buf: Drained::default(),
            meas_buf: Drained::default(),
            baro_buf: Drained::default(),
            grace_ns: crate::realtime::DEFAULT_IMU_GRACE_US * 1_000,
            grace_polls: 0,
            send_errors: 0,
            receive_errors: 0,
            wait_errors: 0,
            last_sensor_to_command_ns: None,
            last_publish_to_command_ns: None,
            cycle_input: None,
            clock: now_ns,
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
                drain(
                    &self.baro_sub,
                    &mut self.baro,
                    &mut self.baro_buf,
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
        // Data-triggered, the wait has drained the input already; what arrived since is
        // drained here.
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
        let out = task.cycle(&CycleInput {
            index: wake.index,
            scheduled_ns: wake.scheduled_ns,
            woke_ns: wake.woke_ns,
            lateness_ns: wake.lateness_ns,
            prev_exec_ns,
            imu: self.imu_buf.as_slice(),
            gps: self.gps_buf.as_slice(),
            measured: self.meas_buf.as_slice(),
            baro: self.baro_buf.as_slice(),
        });
        self.pack_record(wake, prev_exec_ns, &out);
        self.cycle_input = match source {
            MeasurementSource::Estimator => self.imu_buf.as_slice().last().map(|m| m.header),
            MeasurementSource::Truth => self.meas_buf.as_slice().last().map(|m| m.header),
        };
        self.imu_buf.clear();
        self.gps_buf.clear();
        self.meas_buf.clear();
        self.baro_buf.clear();
        out
    }

    /// Data-triggered: sleeps on the input topic's event until a sample of `source` (the IMU,
    /// or the sampled truth) has arrived, or until `deadline_ns`. The samples are drained here
    /// and used by the next [`ControllerNode::compute`]. A wake-up without a new sample (a
    /// notification for a sample drained before) sleeps again. Allocation-free.
    pub fn wait_for_input(
        &mut self,
        source: MeasurementSource,
        deadline_ns: u64,
    ) -> Option<Arrival> {
        let mut errors = self.wait_errors;
        let arrival = wait_for_arrival(
            &mut Waiting { node: self, source },
            deadline_ns,
            &mut errors,
        );
        self.wait_errors = errors;
        arrival
    }

    /// Publishes the motor command and the telemetry of a cycle.
    pub fn publish(&mut self, out: &CycleOutput) {
        let mut cmd = out.command;
        cmd.header.publish_ns = now_ns();
        if self.motor_pub.send_copy(cmd).is_err() {
            self.send_errors += 1;
            self.last_sensor_to_command_ns = None;
            self.last_publish_to_command_ns = None;
        } else {
            if self.motor_ready.notify().is_err() {
                self.send_errors += 1;
            }
            self.last_sensor_to_command_ns = (cmd.source_stamp_ns > 0)
                .then(|| cmd.header.publish_ns.saturating_sub(cmd.source_stamp_ns));
            self.last_publish_to_command_ns = self
                .cycle_input
                .filter(|h| h.stamp_ns == cmd.source_stamp_ns)
                .map(|h| cmd.header.publish_ns.saturating_sub(h.publish_ns));
        }
        let mut tel = out.telemetry;
        tel.header.publish_ns = now_ns();
        if self.telemetry_pub.send_copy(tel).is_err() {
            self.send_errors += 1;
        }
        for k in 0..self.record_used {
            let mut part = self.record_parts[k];
            part.header.publish_ns = now_ns();
            if self.cycle_pub.send_copy(part).is_err() {
                self.send_errors += 1;
            }
        }
        self.record_used = 0;
    }

    /// The instance and run start every cycle record names (set-up).
    pub fn set_record_identity(&mut self, instance: u32, run_start_ns: u64) {
        self.record_template.instance = instance;
        self.record_template.run_start_ns = run_start_ns;
    }

    /// How this instance started, for its first cycle's record: `resumed` is the checkpoint's
    /// cycle, the instant the resume was judged at and the IMU sample it was checked against.
    pub fn set_record_start(&mut self, start: CycleStart, resumed: Option<(u64, u64, u64)>) {
        let t = &mut self.record_template;
        t.start = start as u8;
        let (cycle, at, imu) = resumed.unwrap_or_default();
        (t.resume_cycle, t.resume_ns, t.resume_imu_stamp_ns) = (cycle, at, imu);
    }

    /// The monitor's verdict of the cycle just run, for the next cycle's record.
    pub fn note_verdict(&mut self, missed: bool, escalated: bool) {
        let t = &mut self.record_template;
        t.prev_verdict = 1;
        t.prev_missed = missed as u8;
        t.prev_escalated = escalated as u8;
    }

    /// Packs what the task was given this cycle into the record's parts (sent by `publish`).
    fn pack_record(&mut self, wake: &Wake, prev_exec_ns: u64, out: &CycleOutput) {
        let mut t = self.record_template;
        t.header.seq = self.record_seq;
        t.header.stamp_ns = wake.scheduled_ns.max(1);
        t.cycle_index = wake.index;
        t.scheduled_ns = wake.scheduled_ns;
        t.woke_ns = wake.woke_ns;
        t.lateness_ns = wake.lateness_ns;
        t.prev_exec_ns = prev_exec_ns;
        t.command_seq = out.command.header.seq;
        let samples = CycleSamples {
            imu: self.imu_buf.as_slice(),
            gps: self.gps_buf.as_slice(),
            baro: self.baro_buf.as_slice(),
            measured: self.meas_buf.as_slice(),
        };
        match t.pack(&samples, &mut self.record_parts[..]) {
            Some(n) => {
                for (k, p) in self.record_parts[..n].iter_mut().enumerate() {
                    p.header.seq = self.record_seq + k as u64;
                }
                self.record_seq += n as u64;
                self.record_used = n;
            }
            None => {
                // A sequence number skipped: replay sees the hole instead of a silent skip.
                self.record_overflows += 1;
                self.record_seq += 1;
                self.record_used = 0;
            }
        }
        // The start and the verdict belong to this cycle's record only.
        let tpl = &mut self.record_template;
        tpl.start = CycleStart::Continuing as u8;
        (tpl.resume_cycle, tpl.resume_ns, tpl.resume_imu_stamp_ns) = (0, 0, 0);
        (tpl.prev_verdict, tpl.prev_missed, tpl.prev_escalated) = (0, 0, 0);
    }

    /// The first IMU sample drained and not yet used that is stamped after `stamp_ns`, else
    /// the newest: a restarted instance checks the checkpoint it resumes against the sample
    /// right after it (the topic's history holds the restart gap).
    pub fn first_imu_after(&self, stamp_ns: u64) -> Option<ImuSample> {
        msgs::first_stamped_after(self.imu_buf.as_slice(), stamp_ns)
    }

    /// Sequence gaps and refused messages over the sensor topics (health message).
    pub fn input_faults(&self) -> (u64, u64) {
        let gaps =
            self.imu.seq.gaps + self.gps.seq.gaps + self.measured.seq.gaps + self.baro.seq.gaps;
        let rejected =
            self.imu.rejected + self.gps.rejected + self.measured.rejected + self.baro.rejected;
        (gaps, rejected)
    }

    /// Drain-buffer overflows (messages dropped because more arrived than a buffer holds).
    pub fn drain_overflows(&self) -> u64 {
        self.imu_buf.overflow
            + self.gps_buf.overflow
            + self.meas_buf.overflow
            + self.baro_buf.overflow
    }

    pub fn topic_stats(&self) -> [(Topic, TopicStats); 4] {
        [
            (Topic::Imu, TopicStats::of(&self.imu)),
            (Topic::Gps, TopicStats::of(&self.gps)),
            (Topic::Measured, TopicStats::of(&self.measured)),
            (Topic::Baro, TopicStats::of(&self.baro)),
        ]
    }
}

/// The controller's input while it waits: the IMU (with the GPS drained along) or the sampled
/// truth, by the task's measurement source.
struct Waiting<'a, S: Service> {
    node: &'a mut ControllerNode<S>,
    source: MeasurementSource,
}

impl<S: Service> ArrivalSource for Waiting<'_, S>
where
    Listener<S>: FileDescriptorBased,
{
    fn drain_newest(&mut self, now_ns: u64) -> Option<Arrival> {
        self.node.drain_all(self.source, now_ns);
        let newest = match self.source {
            MeasurementSource::Estimator => self.node.imu_buf.as_slice().last().map(|m| m.header),
            MeasurementSource::Truth => self.node.meas_buf.as_slice().last().map(|m| m.header),
        };
        newest.map(|h| Arrival {
            stamp_ns: h.stamp_ns,
            publish_ns: h.publish_ns,
        })
    }

    fn event_fd(&self) -> i32 {
        let listener = match self.source {
            MeasurementSource::Estimator => &self.node.imu_listener,
            MeasurementSource::Truth => &self.node.meas_listener,
        };
        // SAFETY: the listener's own descriptor, alive as long as the listener.
        unsafe { listener.file_descriptor().native_handle() }
    }

    fn consume_events(&mut self) {
        let listener = match self.source {
            MeasurementSource::Estimator => &self.node.imu_listener,
            MeasurementSource::Truth => &self.node.meas_listener,
        };
        let _ = listener.try_wait(|_| {});
    }

    fn clock_ns(&self) -> u64 {
        (self.node.clock)()
    }
}
