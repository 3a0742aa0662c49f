//! `sensors`: the sensor process of real-time mode, an adapter between the runtime's process
//! shell and [`SensorsNode`]. Each tick it reads the true states the plant published and
//! passes them through the one sensor stage (emulated IMU and GPS with the scenario's faults,
//! or the sampled truth on the `truth` profile), publishing what the stage emits. Everything
//! but ids and paths comes from the effective scenario ([`SensorsSetup`]).

use rt_runtime::process::exit;
use rt_runtime::shell::{self, Pacing, Process};
use sensors::node::SensorsNode;
use sensors::SensorsSetup;

const NAME: &str = "sensors";

fn main() {
    std::process::exit(run().unwrap_or_else(|code| code));
}

fn run() -> Result<i32, i32> {
    let started = shell::start_child(NAME, "Real-time sensor process (started by quadctl run)")?;
    let c = &started.args;
    let config_error = shell::fail(NAME, exit::CONFIG);
    let setup = SensorsSetup::from_toml_str(&c.read_scenario(NAME)?)
        .map_err(|e| config_error(format!("scenario {}: {e}", c.scenario.display())))?;
    let stage = setup.stage().map_err(&config_error)?;
    let rt = &setup.realtime;
    let process = Process::join(
        NAME,
        msgs::ProcessKind::Sensors,
        c,
        &rt.sensors,
        &started.stop,
    )?;
    let step = setup.step_s();
    let mut node = SensorsNode::new(
        &process.node,
        process.env.names(),
        c.run_id,
        c.start_ns,
        step,
        setup.sensors.profile.name(),
        stage,
    )
    .map_err(process.fail(exit::IPC))?;
    let period_ns = (step * 1e9).round() as u64;
    // Data-triggered, a cycle without its true state runs a whole plant step late.
    let pacing = Pacing::new(
        rt.trigger,
        period_ns,
        rt.sensors.phase_us * 1_000,
        period_ns,
    );
    Ok(process.run(pacing, &mut node))
}
