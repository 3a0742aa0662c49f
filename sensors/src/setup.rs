//! The part of a run's scenario file the sensors process reads: the seed, gravity, the plant
//! step, the control rate, the sensor and measurement sections, the sensor faults and its
//! `[realtime]` keys. Read from the effective scenario the supervisor wrote (validated as a
//! whole by the `scenario` crate); other sections are ignored here.

use crate::faults::{Fault, FaultSchedule};
use crate::{MeasurementConfig, SensorStage, SensorsConfig};
use rt_runtime::{ProcessRealtime, TriggerMode};
use serde::Deserialize;

/// The sensors' sections of a scenario.
#[derive(Debug, Clone, Deserialize)]
pub struct SensorsSetup {
    #[serde(default)]
    pub seed: u64,
    vehicle: Gravity,
    plant: PlantStep,
    controller: ControlRate,
    #[serde(default)]
    pub measurement: MeasurementConfig,
    #[serde(default)]
    pub sensors: SensorsConfig,
    /// GPS and IMU faults are injected here (as in lockstep); process faults are the
    /// supervisor's.
    #[serde(default)]
    pub faults: Vec<Fault>,
    #[serde(default)]
    pub realtime: SensorsRealtime,
}

#[derive(Debug, Clone, Deserialize)]
struct Gravity {
    g: f64,
}
#[derive(Debug, Clone, Deserialize)]
struct PlantStep {
    step_s: f64,
}
#[derive(Debug, Clone, Deserialize)]
struct ControlRate {
    rate_hz: f64,
}

/// The sensors' part of `[realtime]`.
#[derive(Debug, Clone, Deserialize)]
pub struct SensorsRealtime {
    /// `data`: a cycle runs on the true state's arrival (without one, a plant step after its
    /// boundary); `time`: on the plant step boundary plus `phase_us`.
    #[serde(default)]
    pub trigger: TriggerMode,
    #[serde(
        default = "ProcessRealtime::sensors",
        deserialize_with = "rt_runtime::realtime::sensors_table"
    )]
    pub sensors: ProcessRealtime,
}

impl Default for SensorsRealtime {
    fn default() -> Self {
        Self {
            trigger: TriggerMode::default(),
            sensors: ProcessRealtime::sensors(),
        }
    }
}

impl SensorsSetup {
    /// Reads the sensors' sections of a scenario file's text.
    pub fn from_toml_str(text: &str) -> Result<Self, String> {
        let s: Self = toml::from_str(text).map_err(|e| e.to_string())?;
        quad_config::check_plant_step(s.plant.step_s).map_err(|e| e.to_string())?;
        Ok(s)
    }

    /// The plant step (s): the sensors' period.
    pub fn step_s(&self) -> f64 {
        self.plant.step_s
    }

    /// The one sensor stage these sections describe.
    pub fn stage(&self) -> Result<SensorStage, String> {
        let schedule = FaultSchedule {
            faults: self.faults.clone(),
        };
        schedule
            .validate()
            .map_err(|e| format!("scenario faults: {e}"))?;
        SensorStage::new(
            &self.sensors,
            &self.measurement,
            &schedule,
            self.vehicle.g,
            self.seed,
            self.plant.step_s,
            1.0 / self.controller.rate_hz,
        )
    }
}
