//! The plant process as an [`RtTask`] of the runtime's process shell: each tick it reads the
//! motor commands, lets the [`CommandPolicy`] decide the forces, integrates up to the tick's
//! scenario time and publishes every true state on the way.

use crate::command::{Command, CommandPolicy, StaleAction};
use crate::plant::Plant;
use hdrhistogram::Histogram;
use msgs::iceoryx2::node::Node;
use msgs::iceoryx2::port::notifier::Notifier;
use msgs::iceoryx2::port::publisher::Publisher;
use msgs::iceoryx2::port::subscriber::Subscriber;
use msgs::{
    notifier, open_event, open_service, publisher, subscriber, Header, Inbox, MotorCommand,
    MotorMode, ServiceNames, Topic, Transport, TruthState,
};
use rt_runtime::process::TopicStats;
use rt_runtime::shell::NodeSetupError;
use rt_runtime::shell::{HealthFields, RtTask};
use rt_runtime::{now_ns, HistogramSummary, Wake};
use serde::Serialize;
use std::collections::BTreeMap;

/// Most steps integrated in one tick after a stall (2 s at 1 kHz); the rest follow next ticks.
const MAX_CATCH_UP: u64 = 2_000;
/// After a stall, at most this many of the integrated states are published (the subscribers
/// buffer 256); the older ones show as a sequence gap.
const PUBLISH_BACKLOG: u64 = 200;

pub struct PlantNode {
    plant: Plant,
    policy: CommandPolicy,
    truth_pub: Publisher<Transport, TruthState, ()>,
    /// Wakes the data-triggered sensors after each tick's states are published.
    truth_ready: Notifier<Transport>,
    motor_sub: Subscriber<Transport, MotorCommand, ()>,
    motor: Inbox<MotorCommand>,
    run_id: u64,
    start_ns: u64,
    steps: u64,
    truth_seq: u64,
    published_initial: bool,
    send_errors: u64,
    max_catch_up_steps: u64,
    /// Sensor sample's stamp → the command computed from it received here (ns).
    imu_to_plant: Histogram<u64>,
    stale_command_ms: f64,
    action: StaleAction,
}

/// The plant's part of its report.
#[derive(Debug, Serialize)]
pub struct PlantExtra {
    pub stale_action: StaleAction,
    pub stale_command_ms: f64,
    /// Times the newest command became stale (each counted once until a fresh one arrives).
    pub stale_events: u64,
    pub stale_cycles: u64,
    /// Scenario time of the first stale event (s).
    pub first_stale_at_s: Option<f64>,
    /// Scenario times of the newest stale events (s), oldest first.
    pub stale_at_s: Vec<f64>,
    pub ground_contacts: u64,
    pub steps: u64,
    pub max_catch_up_steps: u64,
    pub startup_hover_cycles: u64,
    pub disarmed_cycles: u64,
    pub send_errors: u64,
    pub final_state: Vec<f64>,
    /// Sensor sample's stamp → the command computed from it received by the plant (read by
    /// the plant cycle after its wake-up), per command received (ns).
    pub imu_to_plant: HistogramSummary,
}

impl PlantNode {
    pub fn new(
        node: &Node<Transport>,
        names: &ServiceNames,
        run_id: u64,
        start_ns: u64,
        plant: Plant,
        stale_command_ms: f64,
        action: StaleAction,
    ) -> Result<Self, NodeSetupError> {
        // The nominal hover: the plant-side fallback knows the design, not the true vehicle.
        let hover = [plant.nominal().hover_thrust() / 4.0; 4];
        Ok(Self {
            policy: CommandPolicy::new((stale_command_ms * 1e6) as u64, action, hover),
            plant,
            truth_pub: publisher(&open_service::<_, TruthState>(node, names)?)?,
            truth_ready: notifier(&open_event(node, names, Topic::Truth)?)?,
            motor_sub: subscriber(&open_service::<_, MotorCommand>(node, names)?)?,
            motor: Inbox::new(run_id),
            run_id,
            start_ns,
            steps: 0,
            truth_seq: 0,
            published_initial: false,
            send_errors: 0,
            max_catch_up_steps: 0,
            imu_to_plant: rt_runtime::monitor::latency_histogram()?,
            stale_command_ms,
            action,
        })
    }

    fn step_ns(&self) -> u64 {
        (self.plant.step_s() * 1e9).round() as u64
    }

    /// Publishes the plant state after `steps` steps.
    fn publish(&mut self) {
        let s = self.plant.state();
        let mut state = [0.0; 12];
        state.copy_from_slice(s.as_slice());
        let a = self.plant.acceleration();
        let stamp = self.start_ns + self.steps * self.step_ns();
        let msg = TruthState {
            header: Header::new(self.run_id, self.truth_seq, stamp, now_ns()),
            t: self.steps as f64 * self.plant.step_s(),
            state,
            accel_ned: [a[0], a[1], a[2]],
        };
        self.truth_seq += 1;
        if self.truth_pub.send_copy(msg).is_err() {
            self.send_errors += 1;
        }
    }
}

impl RtTask for PlantNode {
    type Extra = PlantExtra;

    fn cycle(&mut self, w: &Wake, _prev_exec_ns: u64) -> Option<u64> {
        while let Ok(Some(s)) = self.motor_sub.receive() {
            let m = s.payload();
            // Judged against the clock at receipt, not the wake-up: the controller (higher
            // priority, same CPU) can preempt this cycle and publish a command stamped after
            // our wake-up, which the wake-up time would call "from the future".
            let rx = now_ns();
            if self.motor.accept_fresh(m, rx, 1_000_000_000).is_ok() && m.source_stamp_ns > 0 {
                self.imu_to_plant
                    .saturating_record(rx.saturating_sub(m.source_stamp_ns));
            }
        }
        let t_now = self.steps as f64 * self.plant.step_s();
        let newest = self.motor.latest().map(|m| Command {
            stamp_ns: m.header.stamp_ns,
            forces: m.rotor_forces,
            disarmed: m.mode() == Some(MotorMode::Disarmed),
        });
        let (forces, age) = self.policy.forces(newest, w.woke_ns, t_now);
        // Every state up to the tick is published (the sensors sample each one, as in
        // lockstep); after a long stall only the last PUBLISH_BACKLOG of them.
        if self.steps == 0 && !self.published_initial {
            self.publish();
            self.published_initial = true;
        }
        let target = w.index.min(self.steps + MAX_CATCH_UP);
        let mut n = 0;
        while self.steps < target {
            self.plant.step(&forces);
            self.steps += 1;
            n += 1;
            if target - self.steps < PUBLISH_BACKLOG {
                self.publish();
            }
        }
        if (n > 0 || self.steps == 0) && self.truth_ready.notify().is_err() {
            self.send_errors += 1;
        }
        self.max_catch_up_steps = self.max_catch_up_steps.max(n);
        age
    }

    fn health(&self) -> HealthFields {
        HealthFields {
            seq_gaps: self.motor.seq.gaps,
            rejected: self.motor.rejected,
            faults: self.policy.stale_events,
            mode: self.policy.is_stale() as u8,
        }
    }

    fn report(&mut self) -> (BTreeMap<String, TopicStats>, PlantExtra) {
        let mut topics = BTreeMap::new();
        topics.insert("motor".to_string(), TopicStats::of(&self.motor));
        let p = &self.policy;
        let extra = PlantExtra {
            stale_action: self.action,
            stale_command_ms: self.stale_command_ms,
            stale_events: p.stale_events,
            stale_cycles: p.stale_cycles,
            first_stale_at_s: p.first_stale_at_s,
            stale_at_s: p.stale_times(),
            ground_contacts: self.plant.ground_contacts,
            steps: self.steps,
            max_catch_up_steps: self.max_catch_up_steps,
            startup_hover_cycles: p.startup_hover_cycles,
            disarmed_cycles: p.disarmed_cycles,
            send_errors: self.send_errors,
            final_state: self.plant.state().as_slice().to_vec(),
            imu_to_plant: HistogramSummary::of(&self.imu_to_plant),
        };
        (topics, extra)
    }
}
