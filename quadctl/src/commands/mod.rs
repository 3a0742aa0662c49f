//! One module per `quadctl` subcommand: its clap arguments and its `run`.

pub mod bench;
pub mod compare;
pub mod compare_runs;
pub mod doctor;
pub mod eso_table;
pub mod noise_sweep;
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
