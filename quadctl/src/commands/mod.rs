//! One module per `quadctl` subcommand: its clap arguments and its `run`.

pub mod baselines;
pub mod bench;
pub mod campaign;
pub mod compare;
pub mod compare_runs;
pub mod credentials;
pub mod doctor;
pub mod eso_table;
pub mod margins;
pub mod merge;
pub mod noise_sweep;
pub mod replay;
pub mod report;
pub mod rt_flags;
pub mod run;
pub mod sim;
pub mod soak;

use anyhow::Result;
use scenario::Scenario;
use std::path::PathBuf;

/// Prints to stdout; a reader that went away (`quadctl … | head`) ends the output quietly
/// instead of panicking like `print!` would.
pub fn say(text: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = out.write_all(text.as_bytes()).and_then(|_| out.flush());
}

/// The scenario at `path`, or the paper scenario embedded in the binary.
pub fn load_scenario(path: &Option<PathBuf>) -> Result<Scenario> {
    Ok(match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::paper(),
    })
}

/// `--controller`: the control-core kinds (the core does not link clap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ControllerArg {
    /// The paper's ESO-based feedback linearization.
    Adrc,
    /// Standard feedback linearization.
    Fl,
    /// PX4-style cascade (position P → velocity PID → attitude P → rate PID).
    Cascade,
    /// Incremental nonlinear dynamic inversion.
    Indi,
}

impl From<ControllerArg> for control_core::controller::ControllerKind {
    fn from(a: ControllerArg) -> Self {
        match a {
            ControllerArg::Adrc => Self::Adrc,
            ControllerArg::Fl => Self::Fl,
            ControllerArg::Cascade => Self::Cascade,
            ControllerArg::Indi => Self::Indi,
        }
    }
}

/// `--eso`: the control-core ESO input designs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EsoArg {
    Auto,
    Paper,
    Accel,
}

impl From<EsoArg> for control_core::config::EsoDesign {
    fn from(a: EsoArg) -> Self {
        match a {
            EsoArg::Auto => Self::Auto,
            EsoArg::Paper => Self::Paper,
            EsoArg::Accel => Self::Accel,
        }
    }
}
