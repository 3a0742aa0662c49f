//! `sensors`: the sensor process of real-time mode, an adapter between the runtime's process
//! shell and [`SensorsNode`]. Each tick it reads the true states the plant published and
//! passes them through the one sensor stage (emulated IMU and GPS with the scenario's faults,
//! or the sampled truth on the `truth` profile), publishing what the stage emits.
//!
//! The scenario is read directly (only the keys this process needs; the supervisor has
//! validated the whole file).

use clap::Parser;
use rt_runtime::process::{exit, ChildArgs};
use rt_runtime::shell::{self, Pacing, Process};
use rt_runtime::TriggerMode;
use sensors::faults::FaultSchedule;
use sensors::node::SensorsNode;
use sensors::{MeasurementConfig, SensorStage, SensorsConfig};
use serde::Deserialize;
use std::path::PathBuf;

const NAME: &str = "sensors";

#[derive(Parser)]
#[command(
    name = "sensors",
    about = "Real-time sensor process (started by quadctl run)"
)]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
    /// Scenario TOML (the supervisor writes the effective one into the run directory).
    #[arg(long)]
    scenario: PathBuf,
    /// What starts a cycle: the true state's arrival (`data`; without one, a cycle runs a plant
    /// step after its boundary) or the plant step boundary plus `--phase-us` (`time`).
    #[arg(long, value_enum, default_value_t = TriggerMode::Data)]
    trigger: TriggerMode,
    /// Time-triggered: offset of the cycle boundaries after the plant's (µs).
    #[arg(long, default_value_t = 300)]
    phase_us: u64,
}

/// The part of a scenario this process reads.
#[derive(Debug, Deserialize)]
struct ScenarioPart {
    #[serde(default)]
    seed: u64,
    vehicle: VehiclePart,
    plant: PlantPart,
    controller: ControllerPart,
    #[serde(default)]
    measurement: MeasurementConfig,
    #[serde(default)]
    sensors: SensorsConfig,
    /// GPS and IMU faults are injected here (`sensors::faults`, as in lockstep); process
    /// faults are the supervisor's.
    #[serde(default)]
    faults: Vec<sensors::faults::Fault>,
}
#[derive(Debug, Deserialize)]
struct VehiclePart {
    g: f64,
}
#[derive(Debug, Deserialize)]
struct PlantPart {
    step_s: f64,
}
#[derive(Debug, Deserialize)]
struct ControllerPart {
    rate_hz: f64,
}

fn main() {
    std::process::exit(run().unwrap_or_else(|code| code));
}

fn run() -> Result<i32, i32> {
    let started = shell::start::<Args>(NAME, |a| &a.child)?;
    let (args, c) = (&started.args, &started.args.child);
    let config_error = shell::fail(NAME, exit::CONFIG);
    let sc: ScenarioPart = std::fs::read_to_string(&args.scenario)
        .map_err(|e| e.to_string())
        .and_then(|t| toml::from_str(&t).map_err(|e| e.to_string()))
        .map_err(|e| config_error(format!("scenario {}: {e}", args.scenario.display())))?;
    let step = sc.plant.step_s;
    if !(step.is_finite() && step > 0.0 && step <= 0.1) {
        return Err(config_error(format!(
            "plant.step_s = {step}: out of range (allowed: 0 < step_s <= 0.1)"
        )));
    }
    let schedule = FaultSchedule { faults: sc.faults };
    schedule
        .validate()
        .map_err(|e| config_error(format!("scenario faults: {e}")))?;
    let stage = SensorStage::new(
        &sc.sensors,
        &sc.measurement,
        &schedule,
        sc.vehicle.g,
        sc.seed,
        step,
        1.0 / sc.controller.rate_hz,
    )
    .map_err(&config_error)?;
    let process = Process::join(NAME, msgs::ProcessKind::Sensors, c, &started.stop)?;
    let profile = sc.sensors.profile.name();
    let names = process.env.names();
    let mut node = SensorsNode::new(
        &process.node,
        names,
        c.run_id,
        c.start_ns,
        step,
        profile,
        stage,
    )
    .map_err(process.fail(exit::IPC))?;
    let period_ns = (step * 1e9).round() as u64;
    let pacing = Pacing {
        period_ns,
        phase_ns: match args.trigger {
            TriggerMode::Time => args.phase_us * 1_000,
            TriggerMode::Data => period_ns,
        },
        trigger: args.trigger,
    };
    Ok(process.run(pacing, &mut node))
}
