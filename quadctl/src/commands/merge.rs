//! `quadctl merge`: the two sides of a split run made one run directory (issue 15).

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct MergeArgs {
    /// The plant side's run directory (`quadctl run --role plant --out`).
    #[arg(long)]
    pub plant: PathBuf,
    /// The controller side's run directory (copied from the other host).
    #[arg(long)]
    pub controller: PathBuf,
    /// A one-host run of the same scenario: its controller's lateness goes in beside the
    /// split one's.
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// The merged run directory (`quadctl report` reads it).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(a: MergeArgs) -> Result<()> {
    let m =
        quadctl::realtime::merge::merge(&a.plant, &a.controller, a.baseline.as_deref(), &a.out)?;
    super::say(&format!(
        "{}wrote {} (merge.json; `quadctl report {}` for the figures)\n",
        m.table,
        m.out_dir.display(),
        m.out_dir.display()
    ));
    Ok(())
}
