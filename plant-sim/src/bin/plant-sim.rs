//! `plant-sim`: the plant process of real-time mode, an adapter between the runtime's process
//! shell and [`PlantNode`]: RK4 at the scenario's plant step (1 kHz) on the shared start
//! instant; each tick applies the newest valid motor command (or the stale action), integrates
//! up to the tick's scenario time and publishes the true state.

use clap::Parser;
use plant_sim::command::StaleAction;
use plant_sim::node::PlantNode;
use plant_sim::PlantSetup;
use rt_runtime::process::{exit, ChildArgs};
use rt_runtime::shell::{self, Pacing, Process};
use rt_runtime::TriggerMode;
use std::path::PathBuf;

const NAME: &str = "plant-sim";

#[derive(Parser)]
#[command(
    name = "plant-sim",
    about = "Real-time plant process (started by quadctl run)"
)]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
    /// Scenario TOML (the supervisor writes the effective one into the run directory).
    #[arg(long)]
    scenario: PathBuf,
    /// A command older than this is stale (ms).
    #[arg(long, default_value_t = 50.0)]
    stale_command_ms: f64,
    /// What a stale command leads to: rotors off, the last forces, or hover.
    #[arg(long, value_enum, default_value_t = StaleAction::Cut)]
    stale_action: StaleAction,
}

fn main() {
    std::process::exit(run().unwrap_or_else(|code| code));
}

fn run() -> Result<i32, i32> {
    let started = shell::start::<Args>(NAME, |a| &a.child)?;
    let (args, c) = (&started.args, &started.args.child);
    if !(args.stale_command_ms.is_finite() && args.stale_command_ms > 0.0) {
        return Err(shell::fail(NAME, exit::CONFIG)(format!(
            "--stale-command-ms = {}: out of range (allowed: > 0)",
            args.stale_command_ms
        )));
    }
    let setup = std::fs::read_to_string(&args.scenario)
        .map_err(|e| e.to_string())
        .and_then(|t| PlantSetup::from_toml_str(&t))
        .map_err(|e| {
            shell::fail(NAME, exit::CONFIG)(format!("scenario {}: {e}", args.scenario.display()))
        })?;
    let process = Process::join(NAME, msgs::ProcessKind::Plant, c, &started.stop)?;
    let plant = setup.plant();
    let pacing = Pacing {
        period_ns: (plant.step_s() * 1e9).round() as u64,
        phase_ns: 0,
        // The physics clock: the plant is the one process that runs on time.
        trigger: TriggerMode::Time,
    };
    let mut node = PlantNode::new(
        &process.node,
        process.env.names(),
        c.run_id,
        c.start_ns,
        plant,
        args.stale_command_ms,
        args.stale_action,
    )
    .map_err(process.fail(exit::IPC))?;
    Ok(process.run(pacing, &mut node))
}
