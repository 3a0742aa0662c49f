//! `quadctl compare-runs`: a real-time run against the lockstep run of the same scenario,
//! over every row and outside host-stall windows (see `realtime::versus`).

use super::say;
use anyhow::Result;
use clap::Args;
use quadctl::realtime::versus;
use std::path::PathBuf;

/// Compare a `quadctl run` directory with a `quadctl sim` directory (tracking errors).
#[derive(Args)]
pub struct CompareRunsArgs {
    /// Output directory of `quadctl run`.
    pub realtime: PathBuf,
    /// Output directory of `quadctl sim` (same scenario, sensor profile and seed).
    pub lockstep: PathBuf,
    /// Control law whose columns are compared.
    #[arg(long, value_enum, default_value_t = super::ControllerArg::Adrc)]
    pub controller: super::ControllerArg,
    /// Seconds after a stall set apart as its settling time.
    #[arg(long, default_value_t = versus::DEFAULT_SETTLE_S)]
    pub settle: f64,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: CompareRunsArgs) -> Result<()> {
    let v = versus::compare(
        &a.realtime,
        &a.lockstep,
        control_core::controller::ControllerKind::from(a.controller).name(),
        a.settle,
    )?;
    if a.json {
        say(&format!("{}\n", serde_json::to_string_pretty(&v)?));
    } else {
        say(&v.table());
    }
    Ok(())
}
