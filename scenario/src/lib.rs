//! Scenario files (TOML), the one configuration of a run: every crate owns the section it reads
//! (the controller design, the plant, the sensors, the estimator) and this crate composes them.
//!
//! Scenario files (TOML): vehicle, plant step, initial condition, controller design, set-point
//! changes, disturbances and measurement knobs. Loading refuses unknown keys and missing fields
//! (serde), and `validate` refuses values outside their physical range, naming the field, the
//! value and the allowed range.

use control_core::config::{ConfigError, Design};
use control_core::estimator::EstimatorConfig;
use control_core::{ControllerConfig, VehicleParams};
use nalgebra::Vector4;
use plant_sim::dynamics::{self, PlantState};
use plant_sim::{Airframe, Disturbance, DisturbanceSchedule, Plant};
pub use plant_sim::{InitialConfig, PlantConfig};
use sensors::{MeasurementConfig, SensorsConfig};
use serde::{Deserialize, Serialize};
use std::path::Path;

pub mod realtime;
pub use realtime::RealtimeSection;
use thiserror::Error;

/// The paper scenario, embedded so every command works from any directory.
pub const PAPER_TOML: &str = include_str!("../../scenarios/paper.toml");

#[derive(Debug, Error)]
pub enum ScenarioError {
    // The causes are part of the message, not a `source`: a chain printer (anyhow's `{:#}`)
    // would print them twice.
    #[error("cannot read scenario {path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("scenario {origin} is not valid: {message}(every field of scenarios/paper.toml is required unless marked optional; unknown keys are refused)")]
    Parse { origin: String, message: String },
    #[error("scenario {origin}: {problem}")]
    Invalid {
        origin: String,
        problem: ConfigError,
    },
}

/// A raw set-point change (one definition, shared with the controller process).
pub use control_core::setpoint::SetpointChange;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub duration_s: f64,
    #[serde(default)]
    pub seed: u64,
    pub vehicle: VehicleParams,
    pub plant: PlantConfig,
    pub initial: InitialConfig,
    pub controller: ControllerConfig,
    #[serde(default)]
    pub setpoints: Vec<SetpointChange>,
    #[serde(default)]
    pub disturbances: Vec<Disturbance>,
    /// Repeat the set-points and disturbances with this period (s), e.g. the 80 s paper
    /// mission looped for a soak; omitted = play them once.
    #[serde(default)]
    pub mission_period_s: Option<f64>,
    /// Faults to inject (see `sensors::faults`); `quadctl soak --faults FILE` adds more.
    #[serde(default)]
    pub faults: Vec<sensors::faults::Fault>,
    /// Noise knobs of the sampled-truth measurement (`sensors.profile = "truth"`).
    #[serde(default)]
    pub measurement: MeasurementConfig,
    /// Emulated sensors; the default profile `truth` bypasses them.
    #[serde(default)]
    pub sensors: SensorsConfig,
    #[serde(default)]
    pub estimator: EstimatorConfig,
    /// How `quadctl run` runs the processes (ignored by lockstep but for the controller's
    /// phase, which lockstep models).
    #[serde(default)]
    pub realtime: RealtimeSection,
    /// Rotor dynamics (`plant_sim::rotors`); absent: ideal rotors, the paper's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motors: Option<plant_sim::MotorsConfig>,
    /// The true vehicle where it differs from `[vehicle]` (`plant_sim::true_vehicle`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<plant_sim::TruthConfig>,
    /// Drag, wind, gusts and Dryden turbulence (`plant_sim::wind`); absent: still air.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aero: Option<plant_sim::AeroConfig>,
}

fn range(field: &str, v: f64, lo: f64, hi: f64, lo_open: bool) -> Result<(), ConfigError> {
    quad_config::check_range(field, v, lo, hi, lo_open)
}

impl Scenario {
    pub fn paper() -> Self {
        // The embedded file is part of the build and covered by tests.
        Self::from_toml_str(PAPER_TOML, "<embedded paper>").expect("embedded paper scenario")
    }

    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        s.validate().map_err(|problem| ScenarioError::Invalid {
            origin: origin.to_string(),
            problem,
        })?;
        Ok(s)
    }

    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|cause| ScenarioError::Io {
            path: path.display().to_string(),
            cause,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Physical and numerical range checks; returns the first problem found.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.design().map(|_| ())
    }

    /// Validates everything and returns the controller design.
    pub fn design(&self) -> Result<Design, ConfigError> {
        range("duration_s", self.duration_s, 0.0, 1e7, true)?;
        let v = &self.vehicle;
        range("vehicle.mass", v.mass, 0.0, 1000.0, true)?;
        range("vehicle.ix", v.ix, 0.0, 1000.0, true)?;
        range("vehicle.iy", v.iy, 0.0, 1000.0, true)?;
        range("vehicle.iz", v.iz, 0.0, 1000.0, true)?;
        range("vehicle.d", v.d, 0.0, 100.0, true)?;
        range("vehicle.mu", v.mu, 0.0, 100.0, true)?;
        range("vehicle.g", v.g, 0.0, 100.0, true)?;
        let hover_per_rotor = v.mass * v.g / 4.0;
        if !(v.f_max.is_finite() && v.f_max > hover_per_rotor && v.f_max <= 1e5) {
            return Err(ConfigError::new(
                "vehicle.f_max",
                v.f_max,
                "a rotor must be able to carry more than its share of the weight",
                format!(
                    "vehicle.mass * vehicle.g / 4 = {} * {} / 4 = {hover_per_rotor:.4} N < f_max <= 100000 N",
                    v.mass, v.g
                ),
            ));
        }
        quad_config::check_plant_step(self.plant.step_s)?;
        let design = self.controller.design(v, "controller")?;
        let ratio = design.period / self.plant.step_s;
        if (ratio - ratio.round()).abs() > 1e-9 || ratio.round() < 1.0 {
            return Err(ConfigError::new(
                "plant.step_s",
                self.plant.step_s,
                format!(
                    "the control period {} s (1 / controller.rate_hz = 1 / {} Hz) must be a \
                     whole number of plant steps",
                    design.period, self.controller.rate_hz
                ),
                "step_s = period / n for an integer n >= 1",
            ));
        }
        for (i, x) in self.initial.position.iter().enumerate() {
            range(&format!("initial.position[{i}]"), *x, -1e6, 1e6, false)?;
        }
        if self.initial.position[2] > 0.0 {
            return Err(ConfigError::new(
                "initial.position[2]",
                self.initial.position[2],
                "below the ground plane (NED: z > 0 is underground)",
                "z <= 0",
            ));
        }
        range("initial.yaw", self.initial.yaw, -10.0, 10.0, false)?;
        let mut last = 0.0;
        for (i, s) in self.setpoints.iter().enumerate() {
            let f = format!("setpoints[{i}].t");
            range(&f, s.t, 0.0, 1e7, false)?;
            if s.t < last {
                return Err(ConfigError::new(
                    f,
                    s.t,
                    "set-point changes must be in time order",
                    format!("t >= {last}"),
                ));
            }
            last = s.t;
            for (name, val) in [("x", s.x), ("y", s.y), ("z", s.z), ("psi", s.psi)] {
                if let Some(val) = val {
                    range(&format!("setpoints[{i}].{name}"), val, -1e6, 1e6, false)?;
                }
            }
        }
        for (i, d) in self.disturbances.iter().enumerate() {
            range(
                &format!("disturbances[{i}].start"),
                d.start,
                0.0,
                1e7,
                false,
            )?;
            if d.stop.is_nan() || d.stop <= d.start {
                return Err(ConfigError::new(
                    format!("disturbances[{i}].stop"),
                    d.stop,
                    "must end after it starts",
                    format!("stop > start = {}", d.start),
                ));
            }
            let check = |name: &str, x: f64| {
                range(&format!("disturbances[{i}].{name}"), x, -1e4, 1e4, false)
            };
            check("value", d.value)?;
            check("amplitude", d.amplitude)?;
            check("omega", d.omega)?;
            check("phase", d.phase)?;
        }
        let m = &self.measurement;
        for (name, x) in [
            ("position_noise_std", m.position_noise_std),
            ("velocity_noise_std", m.velocity_noise_std),
            ("attitude_noise_std", m.attitude_noise_std),
            ("rate_noise_std", m.rate_noise_std),
            ("position_lsb", m.position_lsb),
            ("velocity_lsb", m.velocity_lsb),
            ("attitude_lsb", m.attitude_lsb),
            ("rate_lsb", m.rate_lsb),
        ] {
            range(&format!("measurement.{name}"), x, 0.0, 100.0, false)?;
        }
        if let Some(p) = self.mission_period_s {
            range("mission_period_s", p, 0.0, 1e7, true)?;
        }
        let faults = sensors::faults::FaultSchedule {
            faults: self.faults.clone(),
        };
        faults
            .validate()
            .map_err(|e| ConfigError::new("faults", "schedule", e, "see sensors::faults"))?;
        self.validate_sensors()?;
        self.estimator.validate()?;
        self.realtime.validate(usize::MAX)?;
        let step_us = self.plant.step_s * 1e6;
        for (name, p) in [
            ("controller", &self.realtime.controller),
            ("sensors", &self.realtime.sensors),
        ] {
            if p.phase_us as f64 >= step_us {
                return Err(ConfigError::new(
                    format!("realtime.{name}.phase_us"),
                    p.phase_us,
                    "not within one plant step (the samples of the next step do not exist yet; lockstep models the phase inside the step)",
                    format!("0 <= phase_us < {step_us} (plant.step_s)"),
                ));
            }
        }
        self.validate_realism()?;
        Ok(design)
    }

    /// The optional sections that make the plant richer than the controller's model.
    fn validate_realism(&self) -> Result<(), ConfigError> {
        if let Some(m) = &self.motors {
            m.validate()?;
            let steps = (m.delay_s / self.plant.step_s).round();
            if (steps * self.plant.step_s - m.delay_s).abs() > 1e-9 {
                return Err(ConfigError::new(
                    "motors.delay_s",
                    m.delay_s,
                    "not a whole number of plant steps",
                    format!("a multiple of plant.step_s = {} s", self.plant.step_s),
                ));
            }
        }
        if let Some(t) = &self.truth {
            t.validate(&self.nominal_airframe())?;
        }
        if let Some(a) = &self.aero {
            a.validate()?;
        }
        Ok(())
    }

    fn validate_sensors(&self) -> Result<(), ConfigError> {
        let imu = self.sensors.imu_config();
        range("sensors.imu.rate_hz", imu.rate_hz, 1.0, 1000.0, false)?;
        for (name, c) in [("gyro", imu.gyro), ("accel", imu.accel), ("mag", imu.mag)] {
            let f = |k: &str| format!("sensors.imu.{name}.{k}");
            range(&f("noise_density"), c.noise_density, 0.0, 1e3, false)?;
            range(&f("bias_initial_std"), c.bias_initial_std, 0.0, 1e3, false)?;
            range(&f("bias_random_walk"), c.bias_random_walk, 0.0, 1e3, false)?;
            range(&f("scale_factor"), c.scale_factor, -0.5, 0.5, false)?;
            range(&f("lsb"), c.lsb, 0.0, 1e3, false)?;
            range(&f("range"), c.range, 0.0, 1e6, true)?;
        }
        if let Some(b) = self.sensors.baro_config() {
            range("sensors.baro.rate_hz", b.rate_hz, 0.0, 1000.0, true)?;
            range("sensors.baro.noise_std_m", b.noise_std_m, 0.0, 100.0, false)?;
            range(
                "sensors.baro.initial_bias_std_m",
                b.initial_bias_std_m,
                0.0,
                1000.0,
                false,
            )?;
            range(
                "sensors.baro.bias_walk_m_per_sqrt_s",
                b.bias_walk_m_per_sqrt_s,
                0.0,
                10.0,
                false,
            )?;
            range("sensors.baro.lsb_m", b.lsb_m, 0.0, 10.0, false)?;
        }
        let gps = self.sensors.gps_config();
        range("sensors.gps.period_s", gps.period_s, 0.001, 10.0, false)?;
        range(
            "sensors.gps.jitter_s",
            gps.jitter_s,
            0.0,
            gps.period_s * 0.9,
            false,
        )?;
        range("sensors.gps.latency_s", gps.latency_s, 0.0, 0.25, false)?;
        for (name, x) in [
            ("position_std_h", gps.position_std_h),
            ("position_std_v", gps.position_std_v),
            ("gauss_markov_std_h", gps.gauss_markov_std_h),
            ("gauss_markov_std_v", gps.gauss_markov_std_v),
            ("velocity_std", gps.velocity_std),
            ("position_lsb", gps.position_lsb),
            ("velocity_lsb", gps.velocity_lsb),
        ] {
            range(&format!("sensors.gps.{name}"), x, 0.0, 1e3, false)?;
        }
        range(
            "sensors.gps.gauss_markov_tau_s",
            gps.gauss_markov_tau_s,
            0.0,
            1e6,
            false,
        )?;
        range(
            "sensors.gps.dropout_probability",
            gps.dropout_probability,
            0.0,
            1.0,
            false,
        )?;
        for (i, [a, b]) in gps.outages.iter().enumerate() {
            range(&format!("sensors.gps.outages[{i}][0]"), *a, 0.0, 1e7, false)?;
            if b.is_nan() || b <= a {
                return Err(ConfigError::new(
                    format!("sensors.gps.outages[{i}][1]"),
                    b,
                    "an outage must end after it starts",
                    format!("end > start = {a}"),
                ));
            }
        }
        Ok(())
    }

    pub fn disturbance_schedule(&self) -> DisturbanceSchedule {
        DisturbanceSchedule::new(self.disturbances.clone()).repeating(self.mission_period_s)
    }

    /// The true vehicle the plant flies: `[vehicle]` (the controller's nominal model) with
    /// `[truth]`'s values (before any payload change).
    pub fn airframe(&self) -> Airframe {
        let nominal = self.nominal_airframe();
        self.truth
            .as_ref()
            .map_or(nominal, |t| t.airframe(&nominal))
    }

    /// `[vehicle]` as an airframe.
    fn nominal_airframe(&self) -> Airframe {
        let v = &self.vehicle;
        Airframe {
            mass: v.mass,
            ix: v.ix,
            iy: v.iy,
            iz: v.iz,
            d: v.d,
            mu: v.mu,
            g: v.g,
            f_max: v.f_max,
        }
    }

    /// The plant at the initial condition, time 0.
    pub fn plant(&self) -> Plant {
        Plant::new(
            self.nominal_airframe(),
            self.disturbance_schedule(),
            self.initial_state(),
            self.plant.step_s,
        )
        .with_realism(plant_sim::Realism {
            motors: self.motors.as_ref(),
            truth: self.truth.as_ref(),
            aero: self.aero.as_ref(),
            seed: self.seed,
        })
    }

    pub fn initial_state(&self) -> PlantState {
        dynamics::at_rest(self.initial.position, self.initial.yaw)
    }

    pub fn initial_setpoint(&self) -> Vector4<f64> {
        let p = self.initial.position;
        Vector4::new(p[0], p[1], p[2], self.initial.yaw)
    }

    /// Raw set-point at time t: the initial one with every change up to t applied (within
    /// the mission period when the mission repeats).
    pub fn setpoint_at(&self, t: f64) -> Vector4<f64> {
        control_core::setpoint::setpoint_at(
            self.initial_setpoint(),
            &self.setpoints,
            self.mission_period_s,
            t,
        )
    }
}

/// What the sensors see of the plant now: its true kinematics (the one hand-over from the
/// simulator's state to the sensor emulators).
pub fn true_kinematics(plant: &Plant) -> sensors::TrueKinematics {
    let s = plant.state();
    sensors::TrueKinematics {
        position: dynamics::position(s),
        velocity: dynamics::velocity(s),
        acceleration: plant.acceleration(),
        euler: dynamics::euler(s),
        rates: dynamics::rates(s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plant process builds its plant from its own view of the file: with every realism
    /// section present it must fly exactly the plant lockstep flies.
    #[test]
    fn the_plant_process_flies_the_same_real_vehicle_as_lockstep() {
        let text = format!(
            "{PAPER_TOML}\n[motors]\ntau_up_s = 0.0125\ntau_down_s = 0.025\nefficiency = [1, 1, 1, 0.9]\ndelay_s = 0.003\n\
             [truth]\nmass = 0.7\nthrust_coefficient_scale = 0.95\npayload = {{ t_s = 0.2, mass_kg = 0.05 }}\n\
             [aero]\ndrag = [0.1, 0.1, 0.1]\nwind_mps = [2, 1, 0]\nturbulence = {{ severity = \"moderate\" }}\n"
        );
        let s = Scenario::from_toml_str(&text, "test").expect("valid");
        let mut lockstep = s.plant();
        let mut process =
            plant_sim::PlantSetup::from_toml_str(&toml::to_string(&s).expect("writes"))
                .expect("the plant's view")
                .plant();
        let f = [1.8, 1.5, 1.8, 1.5];
        for _ in 0..500 {
            lockstep.step(&f);
            process.step(&f);
        }
        assert_eq!(lockstep.state(), process.state());
        assert_eq!(lockstep.rotor_states(), process.rotor_states());
        assert!(lockstep.rotor_states().is_some());
        // … and the realism acts: not the paper's plant.
        let mut paper = Scenario::paper().plant();
        for _ in 0..500 {
            paper.step(&f);
        }
        assert_ne!(paper.state(), lockstep.state());
    }

    #[test]
    fn a_motor_delay_off_the_plant_step_grid_is_refused_by_name() {
        let text = |d: &str| {
            format!("{PAPER_TOML}\n[motors]\ntau_up_s = 0.01\ntau_down_s = 0.02\ndelay_s = {d}\n")
        };
        assert!(Scenario::from_toml_str(&text("0.004"), "test").is_ok());
        let e = Scenario::from_toml_str(&text("0.0045"), "test")
            .expect_err("refused")
            .to_string();
        assert!(
            e.contains("motors.delay_s") && e.contains("0.0045") && e.contains("plant.step_s"),
            "{e}"
        );
    }

    #[test]
    fn a_bad_barometer_is_refused_by_name() {
        let bad = |field: &str| {
            let baro = "rate_hz = 50\nnoise_std_m = 0.1\ninitial_bias_std_m = 10\n\
                        bias_walk_m_per_sqrt_s = 0.02\nlsb_m = 0.08\n"
                .replace(&format!("\n{field} = "), &format!("\n{field} = -1 #"))
                .replacen(&format!("{field} = 50"), &format!("{field} = -1"), 1);
            let text =
                format!("{PAPER_TOML}\n[sensors]\nprofile = \"realistic\"\n[sensors.baro]\n{baro}");
            Scenario::from_toml_str(&text, "test")
                .expect_err("refused")
                .to_string()
        };
        for field in ["rate_hz", "noise_std_m", "bias_walk_m_per_sqrt_s", "lsb_m"] {
            let e = bad(field);
            assert!(
                e.contains(&format!("sensors.baro.{field}")) && e.contains("-1"),
                "{field}: {e}"
            );
        }
    }

    #[test]
    fn embedded_paper_scenario_loads() {
        let s = Scenario::paper();
        assert_eq!(s.vehicle, VehicleParams::PAPER);
        assert_eq!(s.controller, ControllerConfig::paper());
        assert_eq!(s.setpoint_at(30.0), Vector4::new(2.0, 2.0, -3.0, 0.785));
        assert_eq!(s.setpoint_at(1.0), Vector4::new(0.0, 0.0, -1.0, 0.0));
        let a = s.disturbance_schedule().aero(35.0);
        assert_eq!(a.force, nalgebra::Vector3::new(1.0, 0.4, 0.4));
        assert_eq!(s.disturbance_schedule().aero(60.0).force.norm(), 0.0);
    }
}
