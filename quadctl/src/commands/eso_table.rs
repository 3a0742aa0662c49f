//! `quadctl eso-table`: compares the ESO input designs on estimates (docs/estimation.md).

use anyhow::Result;
use clap::Args;
use quadctl::report;
use quadctl::sweep;
use std::path::PathBuf;

/// Compare the ESO designs (paper's order-5 ESO at several bandwidths, acceleration ESO at
/// several poles) on the emulated sensors; prints a Markdown table.
#[derive(Args)]
pub struct EsoTableArgs {
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Sensor profile the designs fly on.
    #[arg(long, value_enum, default_value_t = sensors::SensorProfile::Paper)]
    pub sensors: sensors::SensorProfile,
    #[arg(long, default_value = "runs/eso-table")]
    pub out: PathBuf,
}

pub fn run(a: EsoTableArgs) -> Result<()> {
    let base = super::load_scenario(&a.scenario)?;
    let profile = a.sensors;
    if profile == sensors::SensorProfile::Truth {
        anyhow::bail!(
            "--sensors = truth: the designs are compared on emulated sensors (allowed: paper, realistic)"
        );
    }
    report::prepare_out_dir(&a.out)?;
    let rows = sweep::eso_designs(&base, profile)?;
    let table = sweep::design_table(&rows);
    report::write_atomic(
        &a.out,
        "eso_designs.json",
        &serde_json::to_vec_pretty(&rows)?,
    )?;
    report::write_atomic(&a.out, "eso_designs.md", table.as_bytes())?;
    super::say(&table);
    Ok(())
}
