//! Measurement 5: sensor-to-actuator latency inside `quadctl run` — from an IMU sample's stamp
//! to the motor command leaving the controller, and to its arrival in plant-sim.
//!
//! The bench runs `quadctl run` for a few seconds (same priority and CPU as the other
//! measurements) and reads its `timing.json`: `sensor_to_actuator.imu_to_command` (recorded by
//! rt-controller per cycle: publish − `MotorCommand::source_stamp_ns`) and
//! `sensor_to_actuator.imu_to_plant` (recorded by plant-sim per command received: its receipt
//! − `source_stamp_ns`). Should a run fail or an older
//! `quadctl` lack them, the slot stays `pending` with the reason and, labelled as proxies,
//! related figures that are *not* the requested latencies.

use crate::stats::Summary;
use serde::{Deserialize, Serialize};
use serde_json::Value;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorToActuator {
    /// `pending` or `measured`.
    pub status: String,
    pub reason: String,
    /// What started the controller's and the sensors' cycles in that run: `data` (the input's
    /// arrival) or `time` (the period boundary plus a phase).
    #[serde(default)]
    pub trigger: String,
    /// IMU stamp → motor command published by the controller.
    pub imu_to_command: Option<Summary>,
    /// Of it: the IMU sample published by the sensors → the command published (the
    /// controller's own part: its wake-up and cycle).
    #[serde(default)]
    pub publish_to_command: Option<Summary>,
    /// The emulated chain before the IMU publication: the sample's boundary → the plant's
    /// publication of that state (its wake-up lateness and step) …
    #[serde(default)]
    pub boundary_to_truth: Option<Summary>,
    /// … → the IMU sample published by the sensors (the truth topic's wake-up, the stage).
    #[serde(default)]
    pub truth_to_sample: Option<Summary>,
    /// IMU stamp → motor command received by plant-sim.
    pub imu_to_plant: Option<Summary>,
    /// Related figures of `quadctl run` that are not the requested ones, by label.
    pub proxies: Vec<(String, Summary)>,
    /// The `quadctl run` command that was run, if any.
    pub command: Option<String>,
}

impl SensorToActuator {
    pub fn pending(reason: &str) -> Self {
        Self {
            status: "pending".into(),
            reason: reason.into(),
            trigger: String::new(),
            imu_to_command: None,
            publish_to_command: None,
            boundary_to_truth: None,
            truth_to_sample: None,
            imu_to_plant: None,
            proxies: Vec::new(),
            command: None,
        }
    }

    /// Reads `quadctl run`'s timing.json.
    pub fn from_timing(timing: &Value, command: &str) -> Self {
        let summary = |ptr: &str| {
            timing
                .pointer(ptr)
                .and_then(|v| serde_json::from_value::<Summary>(v.clone()).ok())
                .filter(|s| s.count > 0)
        };
        let a = summary("/sensor_to_actuator/imu_to_command");
        let publish_to_command = summary("/sensor_to_actuator/publish_to_command");
        let boundary_to_truth = summary("/sensor_to_actuator/boundary_to_truth_published");
        let truth_to_sample = summary("/sensor_to_actuator/truth_to_sample_published");
        let trigger = timing
            .pointer("/sensor_to_actuator/trigger")
            .and_then(|v| v.as_str())
            .unwrap_or("")
            .to_string();
        let b = summary("/sensor_to_actuator/imu_to_plant");
        let mut proxies = Vec::new();
        for (label, ptr) in [
            (
                "controller input age at wake-up (newest sensor stamp → controller cycle start)",
                "/processes/rt-controller/input_age",
            ),
            (
                "controller execution (cycle start → end of cycle, command published)",
                "/processes/rt-controller/execution",
            ),
            (
                "plant command age at every plant cycle (command stamp = controller cycle \
                 start → plant wake; a command is held for a whole control period)",
                "/processes/plant-sim/input_age",
            ),
        ] {
            if let Some(s) = summary(ptr) {
                proxies.push((label.to_string(), s));
            }
        }
        match (a, b) {
            (Some(a), Some(b)) => Self {
                status: "measured".into(),
                reason: String::new(),
                trigger,
                imu_to_command: Some(a),
                publish_to_command,
                boundary_to_truth,
                truth_to_sample,
                imu_to_plant: Some(b),
                proxies,
                command: Some(command.into()),
            },
            _ => Self {
                status: "pending".into(),
                reason: "`quadctl run` ran, but its timing.json has no \
                         sensor_to_actuator.imu_to_command / imu_to_plant yet (the controller must \
                         record publish − MotorCommand::source_stamp_ns, plant-sim receive − \
                         source_stamp_ns); the proxies below are related figures, not these latencies"
                    .into(),
                trigger,
                imu_to_command: None,
                publish_to_command,
                boundary_to_truth,
                truth_to_sample,
                imu_to_plant: None,
                proxies,
                command: Some(command.into()),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_figures_or_stays_pending_with_proxies() {
        let s = |p50: u64| {
            serde_json::json!({"count": 10, "p50_ns": p50, "p90_ns": p50,
            "p99_ns": p50, "p999_ns": p50, "max_ns": p50})
        };
        let t = serde_json::json!({"processes": {"rt-controller": {"input_age": s(600_000),
            "execution": s(9_000)}, "plant-sim": {"input_age": s(5_000_000)}}});
        let r = SensorToActuator::from_timing(&t, "quadctl run");
        assert_eq!(r.status, "pending");
        assert_eq!(r.proxies.len(), 3);
        assert_eq!(r.proxies[0].1.p50_ns, 600_000);
        let t = serde_json::json!({"sensor_to_actuator": {"imu_to_command": s(700_000),
            "imu_to_plant": s(1_200_000)}});
        let r = SensorToActuator::from_timing(&t, "quadctl run");
        assert_eq!(r.status, "measured");
        assert_eq!(r.imu_to_plant.map(|x| x.p50_ns), Some(1_200_000));
    }
}
