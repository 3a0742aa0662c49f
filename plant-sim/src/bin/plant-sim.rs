//! `plant-sim`: the plant process of real-time mode, an adapter between the runtime's process
//! shell and [`PlantNode`]: RK4 at the scenario's plant step (1 kHz) on the shared start
//! instant; each tick applies the newest valid motor command (or the stale action), integrates
//! up to the tick's scenario time and publishes the true state. Everything but ids and paths
//! comes from the effective scenario (`[realtime.plant]`, `[realtime.stale_command]`).

use plant_sim::node::PlantNode;
use plant_sim::PlantSetup;
use rt_runtime::process::exit;
use rt_runtime::shell::{self, Pacing, Process};

const NAME: &str = "plant-sim";

fn main() {
    std::process::exit(run().unwrap_or_else(|code| code));
}

fn run() -> Result<i32, i32> {
    let started = shell::start_child(NAME, "Real-time plant process (started by quadctl run)")?;
    let c = &started.args;
    let setup = PlantSetup::from_toml_str(&c.read_scenario(NAME)?).map_err(|e| {
        shell::fail(NAME, exit::CONFIG)(format!("scenario {}: {e}", c.scenario.display()))
    })?;
    let rt = &setup.realtime;
    let process = Process::join(NAME, msgs::ProcessKind::Plant, c, &rt.plant, &started.stop)?;
    let plant = setup.plant();
    // The physics clock: the plant is the one process that runs on time, on the boundaries.
    let pacing = Pacing::Time {
        period_ns: (plant.step_s() * 1e9).round() as u64,
        phase_ns: 0,
    };
    let mut node = PlantNode::new(
        &process.node,
        process.env.names(),
        c.run_id,
        c.start_ns,
        plant,
        rt.stale_command.after_ms,
        rt.stale_command.action,
    )
    .map_err(process.fail(exit::IPC))?;
    Ok(process.run(pacing, &mut node))
}
