//! The part of a run's scenario file the plant reads: the vehicle, the plant step, the initial
//! condition and the disturbances. The plant process reads it from the effective scenario the
//! supervisor wrote (already validated as a whole by the `scenario` crate); other sections are
//! not the plant's business and are ignored here.

use crate::airframe::Airframe;
use crate::command::StaleCommand;
use crate::disturbance::{Disturbance, DisturbanceSchedule};
use crate::dynamics;
use crate::plant::{Plant, Realism};
use crate::rotors::MotorsConfig;
use crate::true_vehicle::TruthConfig;
use crate::wind::AeroConfig;
use rt_runtime::ProcessRealtime;
use serde::{Deserialize, Serialize};

/// `[plant]`: the integrator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// RK4 step (s).
    pub step_s: f64,
}

/// `[initial]`: where the vehicle starts, at rest and hovering (ζ = m g).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialConfig {
    /// NED position (m).
    pub position: [f64; 3],
    pub yaw: f64,
}

/// The plant's sections of a scenario.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PlantSetup {
    pub vehicle: Airframe,
    pub plant: PlantConfig,
    pub initial: InitialConfig,
    #[serde(default)]
    pub disturbances: Vec<Disturbance>,
    #[serde(default)]
    pub mission_period_s: Option<f64>,
    #[serde(default)]
    pub motors: Option<MotorsConfig>,
    #[serde(default)]
    pub truth: Option<TruthConfig>,
    #[serde(default)]
    pub aero: Option<AeroConfig>,
    /// Seeds the turbulence.
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub realtime: PlantRealtime,
}

/// The plant's part of `[realtime]`: its own table and the stale-command policy (other keys are
/// the other processes').
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PlantRealtime {
    #[serde(
        default = "ProcessRealtime::plant",
        deserialize_with = "rt_runtime::realtime::plant_table"
    )]
    pub plant: ProcessRealtime,
    #[serde(default)]
    pub stale_command: StaleCommand,
}

impl Default for PlantRealtime {
    fn default() -> Self {
        Self {
            plant: ProcessRealtime::plant(),
            stale_command: StaleCommand::default(),
        }
    }
}

impl PlantSetup {
    /// Reads the plant's sections of a scenario file's text.
    pub fn from_toml_str(text: &str) -> Result<Self, String> {
        let s: Self = toml::from_str(text).map_err(|e| e.to_string())?;
        quad_config::check_plant_step(s.plant.step_s).map_err(|e| e.to_string())?;
        s.realtime
            .stale_command
            .validate()
            .map_err(|e| e.to_string())?;
        if let Some(m) = &s.motors {
            m.validate().map_err(|e| e.to_string())?;
        }
        if let Some(t) = &s.truth {
            t.validate(&s.vehicle).map_err(|e| e.to_string())?;
        }
        if let Some(a) = &s.aero {
            a.validate().map_err(|e| e.to_string())?;
        }
        Ok(s)
    }

    /// The plant at the initial condition, time 0.
    pub fn plant(&self) -> Plant {
        Plant::new(
            self.vehicle,
            DisturbanceSchedule::new(self.disturbances.clone()).repeating(self.mission_period_s),
            dynamics::at_rest(self.initial.position, self.initial.yaw),
            self.plant.step_s,
        )
        .with_realism(Realism {
            motors: self.motors.as_ref(),
            truth: self.truth.as_ref(),
            aero: self.aero.as_ref(),
            seed: self.seed,
        })
    }
}
