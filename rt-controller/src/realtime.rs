//! The controller's part of a run's `[realtime]` section, read from the effective scenario the
//! supervisor wrote: its own table, the trigger and how long it waits for a late IMU sample.

use rt_runtime::shell::Pacing;
use rt_runtime::{ProcessRealtime, TriggerMode};
use serde::Deserialize;

/// How long a cycle waits for a late IMU sample (µs): see [`ControllerRealtime::imu_grace_us`].
pub const DEFAULT_IMU_GRACE_US: u64 = 2_500;

/// `trigger`, `imu_grace_us` and `[realtime.controller]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ControllerRealtime {
    #[serde(default)]
    pub trigger: TriggerMode,
    /// Time-triggered: a cycle whose sample is late waits for it up to this long after its
    /// start. Data-triggered: a cycle runs without its sample `phase_us + imu_grace_us` after
    /// the sample's boundary, the instant a time-triggered cycle gives up on it, so a missing
    /// sample trips the stale reaction at the same moment in both modes.
    #[serde(default = "default_grace")]
    pub imu_grace_us: u64,
    #[serde(
        default = "ProcessRealtime::controller",
        deserialize_with = "rt_runtime::realtime::controller_table"
    )]
    pub controller: ProcessRealtime,
}

fn default_grace() -> u64 {
    DEFAULT_IMU_GRACE_US
}

impl Default for ControllerRealtime {
    fn default() -> Self {
        Self {
            trigger: TriggerMode::default(),
            imu_grace_us: DEFAULT_IMU_GRACE_US,
            controller: ProcessRealtime::controller(),
        }
    }
}

impl ControllerRealtime {
    /// The `[realtime]` keys of a scenario file's text (other sections are ignored here).
    pub fn from_scenario_toml(text: &str) -> Result<Self, String> {
        #[derive(Deserialize)]
        struct View {
            #[serde(default)]
            realtime: ControllerRealtime,
        }
        let v: View = toml::from_str(text).map_err(|e| e.to_string())?;
        if v.realtime.imu_grace_us >= 1_000_000 {
            return Err(format!(
                "realtime.imu_grace_us = {}: out of range (allowed: 0..=999999)",
                v.realtime.imu_grace_us
            ));
        }
        Ok(v.realtime)
    }

    /// The loop's pacing at `period_ns`, and the wait for a late sample inside a cycle (ns).
    pub fn pacing(&self, period_ns: u64) -> (Pacing, u64) {
        let (phase, grace) = (self.controller.phase_us * 1_000, self.imu_grace_us * 1_000);
        let pacing = Pacing::new(self.trigger, period_ns, phase, phase + grace);
        let wait = match self.trigger {
            TriggerMode::Time => grace,
            // The cycle starts on the sample: nothing left to wait for.
            TriggerMode::Data => 0,
        };
        (pacing, wait)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_triggers_give_up_on_a_missing_sample_at_the_same_instant() {
        let time = ControllerRealtime {
            trigger: TriggerMode::Time,
            ..ControllerRealtime::default()
        };
        let data = ControllerRealtime::default();
        let (Pacing::Time { phase_ns, .. }, wait) = time.pacing(10_000_000) else {
            panic!("time-triggered");
        };
        let (Pacing::Data { margin_ns, .. }, 0) = data.pacing(10_000_000) else {
            panic!("data-triggered");
        };
        assert_eq!(phase_ns + wait, margin_ns);
        assert_eq!(margin_ns, 3_100_000);
    }

    #[test]
    fn reads_its_keys_and_ignores_the_other_sections() {
        let r = ControllerRealtime::from_scenario_toml(
            "name = \"x\"\n[realtime]\ntrigger = \"time\"\nmax_restarts = 1\n[realtime.controller]\npriority = 60\n[realtime.plant]\npriority = 50\n",
        )
        .expect("parses");
        assert_eq!(r.trigger, TriggerMode::Time);
        assert_eq!(r.controller.priority, 60);
        assert_eq!(r.controller.phase_us, 600);
        assert_eq!(
            ControllerRealtime::from_scenario_toml("").expect("defaults"),
            ControllerRealtime::default()
        );
        let e = ControllerRealtime::from_scenario_toml("[realtime]\nimu_grace_us = 2000000\n")
            .expect_err("refused");
        assert!(e.contains("realtime.imu_grace_us"), "{e}");
        assert!(
            ControllerRealtime::from_scenario_toml("[realtime.controller]\nprio = 1\n").is_err()
        );
    }
}
