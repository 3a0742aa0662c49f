//! The controller process as an [`RtTask`] of the runtime's one process shell: its cycle is
//! [`ControllerNode::cycle`] around [`ControllerTask`], its verdict handling feeds deadline
//! misses and escalations to the task, and its report carries the task's counters and the
//! sensor-to-actuator latency.

use crate::checkpoint_store::CheckpointStore;
use crate::node::ControllerNode;
use crate::task::ControllerTask;
use hdrhistogram::Histogram;
use msgs::{ControllerMode, Transport};
use rt_runtime::process::TopicStats;
use rt_runtime::shell::{HealthFields, RtTask};
use rt_runtime::{
    Arrival, CycleVerdict, EscalationAction, HistogramSummary, RtError, TriggerMode, Wake,
};
use serde::Serialize;
use std::collections::BTreeMap;

pub struct ControllerProcess {
    pub ports: ControllerNode<Transport>,
    pub task: ControllerTask,
    /// Where every cycle's checkpoint goes (None: not kept).
    pub store: Option<CheckpointStore>,
    /// How this instance started: first, resumed, or why it cold-started.
    pub start: String,
    /// Newest sensor sample's stamp (IMU, or the sampled truth) → motor command sent (ns).
    imu_to_command: Histogram<u64>,
    /// That sample published → the command published (ns): the controller's own part.
    publish_to_command: Histogram<u64>,
    trigger: TriggerMode,
}

impl ControllerProcess {
    pub fn new(
        ports: ControllerNode<Transport>,
        task: ControllerTask,
        trigger: TriggerMode,
    ) -> Result<Self, RtError> {
        Ok(Self {
            ports,
            task,
            store: None,
            start: "first instance".to_string(),
            trigger,
            imu_to_command: rt_runtime::monitor::latency_histogram()?,
            publish_to_command: rt_runtime::monitor::latency_histogram()?,
        })
    }
}

/// The controller's part of its report.
#[derive(Debug, Serialize)]
pub struct ControllerExtra {
    pub controller: &'static str,
    /// What started the cycles: `data` (the input's arrival) or `time` (the period boundary).
    pub trigger: &'static str,
    pub sensors: String,
    pub task: crate::task::TaskCounters,
    /// `first instance`, `resumed`, or `cold start: <why the checkpoint was not resumed>`.
    pub start: String,
    /// Checkpoints written to the store, and those that did not fit.
    pub checkpoints_written: u64,
    pub checkpoints_failed: u64,
    pub failsafe_active_at_end: bool,
    pub estimator_health: Option<control_core::estimator::EstimatorHealth>,
    pub send_errors: u64,
    pub receive_errors: u64,
    /// Failed waits on the input event (data-triggered).
    pub wait_errors: u64,
    pub drain_overflows: u64,
    /// Cycles whose inputs did not fit their record (replay cannot reproduce them).
    pub record_overflows: u64,
    pub grace_polls: u64,
    /// Newest sensor sample's stamp (IMU, or the sampled truth) → motor command sent.
    pub imu_to_command: HistogramSummary,
    /// Of that: the sample published by the sensors → the command sent (cycles whose command
    /// came from a sample received in the cycle).
    pub publish_to_command: HistogramSummary,
}

impl RtTask for ControllerProcess {
    type Extra = ControllerExtra;

    fn cycle(&mut self, wake: &Wake, prev_exec_ns: u64) -> Option<u64> {
        let age = self.ports.cycle(&mut self.task, wake, prev_exec_ns);
        // After the command is out: the state a restarted instance resumes.
        if let Some(store) = self.store.as_mut() {
            let task = &mut self.task;
            store.write(|c| {
                task.checkpoint(c, wake.index, wake.scheduled_ns, rt_runtime::now_ns())
                    .is_ok()
            });
        }
        if let Some(l) = self.ports.last_sensor_to_command_ns {
            self.imu_to_command.saturating_record(l);
        }
        if let Some(l) = self.ports.last_publish_to_command_ns {
            self.publish_to_command.saturating_record(l);
        }
        age
    }

    fn wait_for_input(&mut self, deadline_ns: u64) -> Option<Arrival> {
        self.ports
            .wait_for_input(self.task.config().source, deadline_ns)
    }

    fn after_cycle(&mut self, _wake: &Wake, verdict: &CycleVerdict) {
        self.task.note_deadline(verdict.missed);
        let escalated = verdict.escalation == Some(EscalationAction::Failsafe);
        if escalated {
            self.task.escalate();
        }
        self.ports.note_verdict(verdict.missed, escalated);
    }

    fn health(&self) -> HealthFields {
        let (seq_gaps, rejected) = self.ports.input_faults();
        let mode = if self.task.failsafe_active() {
            ControllerMode::FailsafeDescent
        } else {
            ControllerMode::Normal
        };
        HealthFields {
            seq_gaps,
            rejected,
            faults: self.task.counters.failsafe_entries,
            mode: mode as u8,
        }
    }

    fn report(&mut self) -> (BTreeMap<String, TopicStats>, ControllerExtra) {
        let topics = self
            .ports
            .topic_stats()
            .into_iter()
            .map(|(t, s)| (t.suffix().to_string(), s))
            .collect();
        let task = &self.task;
        let extra = ControllerExtra {
            controller: task.kind().name(),
            trigger: self.trigger.name(),
            sensors: task.config().sensors_profile.clone(),
            task: task.counters,
            start: self.start.clone(),
            checkpoints_written: self.store.as_ref().map_or(0, |s| s.written),
            checkpoints_failed: self.store.as_ref().map_or(0, |s| s.failed),
            failsafe_active_at_end: task.failsafe_active(),
            estimator_health: task.estimator().map(|e| e.output(0.0).health),
            send_errors: self.ports.send_errors,
            receive_errors: self.ports.receive_errors,
            wait_errors: self.ports.wait_errors,
            drain_overflows: self.ports.drain_overflows(),
            record_overflows: self.ports.record_overflows,
            grace_polls: self.ports.grace_polls,
            imu_to_command: HistogramSummary::of(&self.imu_to_command),
            publish_to_command: HistogramSummary::of(&self.publish_to_command),
        };
        (topics, extra)
    }
}
