//! The sensors process as an [`RtTask`] of the runtime's process shell: every true state the
//! plant published passes the one [`SensorStage`], and what it emits is published as the
//! `msgs` messages of [`crate::wire`].

use crate::stage::{SensorEvent, SensorStage};
use crate::truth::TrueKinematics;
use crate::wire;
use hdrhistogram::Histogram;
use msgs::iceoryx2::node::Node;
use msgs::iceoryx2::port::listener::Listener;
use msgs::iceoryx2::port::notifier::Notifier;
use msgs::iceoryx2::port::publisher::Publisher;
use msgs::iceoryx2::port::subscriber::Subscriber;
use msgs::iceoryx2::prelude::FileDescriptorBased;
use msgs::{
    drain_into, listener, notifier, open_event, open_service, publisher, subscriber, BaroSample,
    Drained, GpsSample, ImuSample, Inbox, ServiceNames, StateMeasurement, Topic, Transport,
    TruthState,
};
use nalgebra::Vector3;
use rt_runtime::process::TopicStats;
use rt_runtime::shell::NodeSetupError;
use rt_runtime::shell::{HealthFields, RtTask};
use rt_runtime::{now_ns, wait_for_arrival, Arrival, ArrivalSource, HistogramSummary, Wake};
use serde::Serialize;
use std::collections::BTreeMap;

/// The sensors' part of the process report.
#[derive(Debug, Default, Serialize)]
pub struct SensorsExtra {
    pub profile: String,
    pub imu_published: u64,
    pub gps_published: u64,
    /// Samples a scheduled sensor fault altered or dropped.
    pub imu_faulted: u64,
    pub gps_faulted: u64,
    pub mag_faulted: u64,
    pub measured_published: u64,
    pub baro_published: u64,
    pub baro_faulted: u64,
    pub gps_produced: u64,
    pub gps_dropped: u64,
    pub gps_outage_skipped: u64,
    /// GPS samples discarded when a restarted process fast-forwarded its emulator.
    pub gps_fast_forwarded: u64,
    /// Delayed fixes dropped because the hold-back queue was full.
    pub gps_delay_overflow: u64,
    pub send_errors: u64,
    pub receive_errors: u64,
    /// Failed waits on the truth event (data-triggered).
    pub wait_errors: u64,
    /// The emulated chain before the controller, per IMU (or sampled-truth) sample: the plant
    /// state's boundary (the sample's stamp) → its publication by the plant (the plant's
    /// wake-up lateness and step) …
    pub boundary_to_truth_published: HistogramSummary,
    /// … → the sample's publication here (the truth topic's wake-up and the sensor stage).
    pub truth_to_sample_published: HistogramSummary,
}

/// True states one cycle can take (the truth topic's subscriber buffer).
const TRUTH_CAP: usize = 256;

pub struct SensorsNode {
    stage: SensorStage,
    truth_sub: Subscriber<Transport, TruthState, ()>,
    truth_listener: Listener<Transport>,
    /// The true states received and not yet sampled.
    pending: Drained<TruthState, TRUTH_CAP>,
    /// Wake the data-triggered controller: after an IMU sample, after a sampled-truth one.
    imu_ready: Notifier<Transport>,
    measured_ready: Notifier<Transport>,
    imu_pub: Publisher<Transport, ImuSample, ()>,
    gps_pub: Publisher<Transport, GpsSample, ()>,
    meas_pub: Publisher<Transport, StateMeasurement, ()>,
    baro_pub: Publisher<Transport, BaroSample, ()>,
    truth: Inbox<TruthState>,
    run_id: u64,
    start_ns: u64,
    plant_step_s: f64,
    seq: [u64; 4],
    first: bool,
    boundary_to_truth: Histogram<u64>,
    truth_to_sample: Histogram<u64>,
    x: SensorsExtra,
}

fn kinematics(m: &TruthState) -> TrueKinematics {
    TrueKinematics {
        position: Vector3::from(m.position()),
        velocity: Vector3::from(m.velocity()),
        acceleration: Vector3::from(m.accel_ned),
        euler: Vector3::from(m.euler()),
        rates: Vector3::from(m.rates()),
    }
}

impl SensorsNode {
    pub fn new(
        node: &Node<Transport>,
        names: &ServiceNames,
        run_id: u64,
        start_ns: u64,
        plant_step_s: f64,
        profile: &str,
        stage: SensorStage,
    ) -> Result<Self, NodeSetupError> {
        Ok(Self {
            boundary_to_truth: rt_runtime::monitor::latency_histogram()?,
            truth_to_sample: rt_runtime::monitor::latency_histogram()?,
            stage,
            truth_sub: subscriber(&open_service::<_, TruthState>(node, names)?)?,
            truth_listener: listener(&open_event(node, names, Topic::Truth)?)?,
            pending: Drained::default(),
            imu_ready: notifier(&open_event(node, names, Topic::Imu)?)?,
            measured_ready: notifier(&open_event(node, names, Topic::Measured)?)?,
            imu_pub: publisher(&open_service::<_, ImuSample>(node, names)?)?,
            gps_pub: publisher(&open_service::<_, GpsSample>(node, names)?)?,
            meas_pub: publisher(&open_service::<_, StateMeasurement>(node, names)?)?,
            baro_pub: publisher(&open_service::<_, BaroSample>(node, names)?)?,
            truth: Inbox::new(run_id),
            run_id,
            start_ns,
            plant_step_s,
            seq: [0; 4],
            first: true,
            x: SensorsExtra {
                profile: profile.to_string(),
                ..SensorsExtra::default()
            },
        })
    }

    /// One true state through the stage, its samples published and their readers woken.
    fn sample(&mut self, m: &TruthState) {
        let k = (m.t / self.plant_step_s).round() as u64;
        let kin = kinematics(m);
        if self.first {
            // A restarted process: skip the fixes of the time it missed instead of delivering
            // them all at once.
            self.x.gps_fast_forwarded += self.stage.fast_forward(m.t, &kin);
            self.first = false;
        }
        let (run_id, start_ns, stamp) = (self.run_id, self.start_ns, m.header.stamp_ns);
        let truth_published = m.header.publish_ns;
        let Self {
            stage,
            imu_pub,
            gps_pub,
            meas_pub,
            baro_pub,
            imu_ready,
            measured_ready,
            seq,
            x,
            boundary_to_truth,
            truth_to_sample,
            ..
        } = self;
        let mut chain = |published: u64| {
            boundary_to_truth.saturating_record(truth_published.saturating_sub(stamp));
            truth_to_sample.saturating_record(published.saturating_sub(truth_published));
        };
        stage.step(k, m.t, &kin, |event| {
            let sent = match event {
                SensorEvent::Measured(s) => {
                    let msg = wire::measured(run_id, seq[2], stamp, now_ns(), &s);
                    chain(msg.header.publish_ns);
                    seq[2] += 1;
                    let sent = meas_pub.send_copy(msg).map(|_| x.measured_published += 1);
                    sent.is_ok() && measured_ready.notify().is_ok()
                }
                SensorEvent::Gps(r) => {
                    let msg = wire::gps(run_id, seq[1], start_ns, now_ns(), &r);
                    seq[1] += 1;
                    gps_pub.send_copy(msg).map(|_| x.gps_published += 1).is_ok()
                }
                SensorEvent::Imu(s) => {
                    let msg = wire::imu(run_id, seq[0], stamp, now_ns(), &s);
                    chain(msg.header.publish_ns);
                    seq[0] += 1;
                    let sent = imu_pub.send_copy(msg).map(|_| x.imu_published += 1);
                    sent.is_ok() && imu_ready.notify().is_ok()
                }
                SensorEvent::Baro(r) => {
                    // Drained with the next IMU sample's wake-up (it follows the IMU sample
                    // of its step): no event of its own.
                    let msg = wire::baro(run_id, seq[3], stamp, now_ns(), &r);
                    seq[3] += 1;
                    baro_pub
                        .send_copy(msg)
                        .map(|_| x.baro_published += 1)
                        .is_ok()
                }
            };
            if !sent {
                x.send_errors += 1;
            }
        });
        let c = self.stage.counters();
        self.x.imu_faulted = c.imu_faulted;
        self.x.gps_faulted = c.gps_faulted;
        self.x.mag_faulted = c.mag_faulted;
        self.x.baro_faulted = c.baro_faulted;
    }
}

impl SensorsNode {
    /// Drains the truth topic into `pending` (validated; stale states refused).
    fn receive(&mut self, now_ns: u64) {
        if !drain_into(
            &self.truth_sub,
            &mut self.truth,
            &mut self.pending,
            now_ns,
            1_000_000_000,
        ) {
            self.x.receive_errors += 1;
        }
    }
}

impl RtTask for SensorsNode {
    type Extra = SensorsExtra;

    fn wait_for_input(&mut self, deadline_ns: u64) -> Option<Arrival> {
        let mut errors = self.x.wait_errors;
        let arrival = wait_for_arrival(self, deadline_ns, &mut errors);
        self.x.wait_errors = errors;
        arrival
    }

    fn cycle(&mut self, w: &Wake, _prev_exec_ns: u64) -> Option<u64> {
        self.receive(w.woke_ns);
        let newest = self.pending.as_slice().last().map(|m| m.header.stamp_ns);
        for i in 0..self.pending.as_slice().len() {
            let m = self.pending.as_slice()[i];
            self.sample(&m);
        }
        self.pending.clear();
        newest.map(|s| w.woke_ns.saturating_sub(s))
    }

    fn health(&self) -> HealthFields {
        HealthFields {
            seq_gaps: self.truth.seq.gaps,
            rejected: self.truth.rejected,
            faults: self.truth.seq.gaps,
            mode: 0,
        }
    }

    fn report(&mut self) -> (BTreeMap<String, TopicStats>, SensorsExtra) {
        let c = self.stage.counters();
        let mut x = std::mem::take(&mut self.x);
        x.gps_produced = c.gps_produced;
        x.gps_dropped = c.gps_dropped;
        x.gps_outage_skipped = c.gps_outage_skipped;
        x.gps_delay_overflow = c.gps_delay_overflow;
        x.boundary_to_truth_published = HistogramSummary::of(&self.boundary_to_truth);
        x.truth_to_sample_published = HistogramSummary::of(&self.truth_to_sample);
        let mut topics = BTreeMap::new();
        topics.insert("truth".to_string(), TopicStats::of(&self.truth));
        (topics, x)
    }
}

/// The truth topic the sensors wait on.
impl ArrivalSource for SensorsNode {
    fn drain_newest(&mut self, now_ns: u64) -> Option<Arrival> {
        self.receive(now_ns);
        self.pending.as_slice().last().map(|m| Arrival {
            stamp_ns: m.header.stamp_ns,
            publish_ns: m.header.publish_ns,
        })
    }

    fn event_fd(&self) -> i32 {
        // SAFETY: the listener's own descriptor, alive as long as the listener.
        unsafe { self.truth_listener.file_descriptor().native_handle() }
    }

    fn consume_events(&mut self) {
        let _ = self.truth_listener.try_wait(|_| {});
    }
}
