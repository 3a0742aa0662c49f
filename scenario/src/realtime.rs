//! `[realtime]`: how `quadctl run` and `quadctl soak` run the three processes. Every key is
//! optional (the defaults are the documented real-time set-up); the supervisor applies its
//! command-line overrides, writes the complete section into the run's effective scenario, and
//! each process reads its own keys from there (`PlantSetup`, `SensorsSetup`,
//! `ControllerRealtime`), so the processes' command lines carry only ids and paths.
//!
//! The periods are not here: the controller's is `controller.rate_hz`, the plant's and the
//! sensors' `plant.step_s`, the same in lockstep and in real time.

use control_core::config::ConfigError;
use plant_sim::command::StaleCommand;
use rt_controller::realtime::DEFAULT_IMU_GRACE_US;
use rt_runtime::{ProcessRealtime, TriggerMode};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeSection {
    /// What starts the controller's and the sensors' cycles: the input's arrival (`data`) or
    /// the period boundary plus the process's `phase_us` (`time`).
    pub trigger: TriggerMode,
    /// The controller's wait for a late IMU sample (µs; `rt_controller::realtime`).
    pub imu_grace_us: u64,
    /// Restarts allowed per crashed process (0 = never restart).
    pub max_restarts: u32,
    /// Delay before a crashed process is restarted (ms). None by default: a controller
    /// restart races the vehicle's tilt (motors held, the paper's 0.1 N m moments take it
    /// to 1 rad in 0.38 s), and a crash loop ends at `max_restarts` anyway.
    pub restart_delay_ms: u64,
    /// Time between starting the processes and the shared start instant (s).
    pub startup_margin_s: f64,
    /// The plant's reaction to a stale motor command; unset: [`StaleCommand::default`] (the
    /// soak sets its own default), always set in the effective scenario.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stale_command: Option<StaleCommand>,
    #[serde(deserialize_with = "rt_runtime::realtime::controller_table")]
    pub controller: ProcessRealtime,
    #[serde(deserialize_with = "rt_runtime::realtime::sensors_table")]
    pub sensors: ProcessRealtime,
    #[serde(deserialize_with = "rt_runtime::realtime::plant_table")]
    pub plant: ProcessRealtime,
}

impl Default for RealtimeSection {
    fn default() -> Self {
        Self {
            trigger: TriggerMode::default(),
            imu_grace_us: DEFAULT_IMU_GRACE_US,
            max_restarts: 3,
            restart_delay_ms: 0,
            startup_margin_s: 1.0,
            stale_command: None,
            controller: ProcessRealtime::controller(),
            sensors: ProcessRealtime::sensors(),
            plant: ProcessRealtime::plant(),
        }
    }
}

impl RealtimeSection {
    /// Range checks, the CPUs against `cpus` online (`usize::MAX` where no process will run,
    /// e.g. `quadctl sim`).
    pub fn validate(&self, cpus: usize) -> Result<(), ConfigError> {
        for (name, p) in [
            ("controller", &self.controller),
            ("sensors", &self.sensors),
            ("plant", &self.plant),
        ] {
            p.validate(&format!("realtime.{name}"), cpus)?;
        }
        if self.plant.phase_us != 0 {
            return Err(ConfigError::new(
                "realtime.plant.phase_us",
                self.plant.phase_us,
                "the plant's boundaries are the run's clock; the others' phases are after them",
                "0",
            ));
        }
        if self.imu_grace_us >= 1_000_000 {
            return Err(ConfigError::new(
                "realtime.imu_grace_us",
                self.imu_grace_us,
                "out of range",
                "0..=999999",
            ));
        }
        if self.restart_delay_ms > 60_000 {
            return Err(ConfigError::new(
                "realtime.restart_delay_ms",
                self.restart_delay_ms,
                "out of range",
                "0..=60000",
            ));
        }
        let m = self.startup_margin_s;
        if !(m.is_finite() && (0.05..=60.0).contains(&m)) {
            return Err(ConfigError::new(
                "realtime.startup_margin_s",
                m,
                "out of range",
                "0.05..=60",
            ));
        }
        self.stale_command.unwrap_or_default().validate()
    }

    /// The section with every choice made explicit, as the processes of a run on a machine
    /// with `cpus` CPUs online will apply it: `"last"` becomes the CPU index, the stale-command
    /// policy is set.
    pub fn resolved(&self, cpus: usize) -> Self {
        let mut r = self.clone();
        for p in [&mut r.controller, &mut r.sensors, &mut r.plant] {
            if let Some(c) = p.cpu.resolve(cpus) {
                p.cpu = rt_runtime::CpuPin::Cpu(c);
            }
        }
        r.stale_command.get_or_insert_with(StaleCommand::default);
        r
    }

    /// Every process SCHED_OTHER without memory locking (`--no-rt`).
    pub fn without_rt(&mut self) {
        for p in [&mut self.controller, &mut self.sensors, &mut self.plant] {
            p.priority = 0;
            p.lock_memory = false;
            p.cpu_dma_latency_us = -1;
        }
    }

    /// The controller at `priority`, the sensors 5 and the plant 10 below it (at least 1).
    pub fn with_priority(&mut self, priority: u8) {
        self.controller.priority = priority;
        self.sensors.priority = priority.saturating_sub(5).max(1);
        self.plant.priority = priority.saturating_sub(10).max(1);
    }

    /// The same CPU pin for the three processes.
    pub fn pin_all(&mut self, cpu: rt_runtime::CpuPin) {
        for p in [&mut self.controller, &mut self.sensors, &mut self.plant] {
            p.cpu = cpu;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_runtime::CpuPin;

    #[test]
    fn the_processes_read_back_what_the_section_says() {
        let mut r = RealtimeSection::default();
        r.with_priority(60);
        r.pin_all(CpuPin::Cpu(0));
        r.trigger = TriggerMode::Time;
        r.imu_grace_us = 1000;
        r.stale_command = Some(StaleCommand {
            after_ms: 20.0,
            ..StaleCommand::default()
        });
        r.controller.escalation = rt_runtime::EscalationAction::Warn;
        #[derive(Serialize)]
        struct File<'a> {
            plant: plant_sim::PlantConfig,
            realtime: &'a RealtimeSection,
        }
        let text = toml::to_string(&File {
            plant: plant_sim::PlantConfig { step_s: 0.001 },
            realtime: &r,
        })
        .expect("writes");
        let c = rt_controller::realtime::ControllerRealtime::from_scenario_toml(&text)
            .expect("controller reads");
        assert_eq!((c.trigger, c.imu_grace_us), (TriggerMode::Time, 1000));
        assert_eq!(c.controller, r.controller);
        #[derive(Deserialize)]
        struct PlantView {
            realtime: plant_sim::setup::PlantRealtime,
        }
        let p: PlantView = toml::from_str(&text).expect("plant reads");
        assert_eq!(p.realtime.plant, r.plant);
        assert_eq!(Some(p.realtime.stale_command), r.stale_command);
        #[derive(Deserialize)]
        struct SensorsView {
            realtime: sensors::setup::SensorsRealtime,
        }
        let s: SensorsView = toml::from_str(&text).expect("sensors read");
        assert_eq!(
            (s.realtime.trigger, &s.realtime.sensors),
            (TriggerMode::Time, &r.sensors)
        );
        assert_eq!((r.sensors.priority, r.plant.priority), (55, 50));
    }

    #[test]
    fn a_phase_beyond_one_plant_step_is_refused_and_a_partial_table_keeps_its_defaults() {
        let mut s = crate::Scenario::paper();
        s.realtime.controller.phase_us = 1000;
        let e = s.validate().expect_err("refused");
        assert_eq!(e.field, "realtime.controller.phase_us");
        let text = format!("{}\n[realtime.plant]\ncpu = 0\n", crate::PAPER_TOML);
        let s = crate::Scenario::from_toml_str(&text, "test").expect("a one-key plant table");
        assert_eq!(
            s.realtime.plant,
            ProcessRealtime {
                cpu: CpuPin::Cpu(0),
                ..ProcessRealtime::plant()
            }
        );
        assert_eq!(s.realtime.sensors, ProcessRealtime::sensors());
    }

    #[test]
    fn bad_values_are_refused_by_name() {
        let field = |f: fn(&mut RealtimeSection)| {
            let mut r = RealtimeSection::default();
            f(&mut r);
            r.validate(2).expect_err("refused").field
        };
        assert_eq!(field(|r| r.plant.phase_us = 5), "realtime.plant.phase_us");
        assert_eq!(
            field(|r| r.sensors.cpu = CpuPin::Cpu(7)),
            "realtime.sensors.cpu"
        );
        assert_eq!(
            field(|r| r.controller.deadline_fraction = 0.0),
            "realtime.controller.deadline_fraction"
        );
        assert_eq!(
            field(|r| {
                r.stale_command = Some(StaleCommand {
                    after_ms: -1.0,
                    ..StaleCommand::default()
                })
            }),
            "realtime.stale_command.after_ms"
        );
        assert_eq!(
            field(|r| r.startup_margin_s = 0.0),
            "realtime.startup_margin_s"
        );
        assert_eq!(
            field(|r| r.restart_delay_ms = 70_000),
            "realtime.restart_delay_ms"
        );
        assert_eq!(
            field(|r| r.imu_grace_us = 1_000_000),
            "realtime.imu_grace_us"
        );
        let mut r = RealtimeSection::default();
        r.without_rt();
        assert!(r.validate(2).is_ok());
        assert_eq!(r.controller.rt_config().priority, None);
    }
}
