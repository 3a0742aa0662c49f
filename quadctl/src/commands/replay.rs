//! `quadctl replay RUN`: a real-time run's controller inputs through the same task in lockstep,
//! every motor command and telemetry message compared bit for bit with the record.

use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct ReplayArgs {
    /// The run directory (`quadctl run` / `soak --out`): its `run.mcap` and `controller.json`.
    pub run: PathBuf,
    /// Change one field of the controller's configuration for the replay, `path=value`
    /// (repeatable), e.g. `controller.eso_bandwidth_scale=0.5`: what another tuning would have
    /// done on the same inputs.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub set: Vec<String>,
    /// Write the replayed motor commands and telemetry as a record of their own (MCAP).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Write the replay's report as JSON here (default: `replay.json` in the run directory).
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
}

/// Exit code 0 when identical (or when `--set` asked for another tuning), 1 when a replay of
/// the recorded configuration diverged or the record misses inputs, 2 on an error.
pub fn run(a: ReplayArgs) -> Result<()> {
    if !a.run.is_dir() {
        bail!("{}: not a run directory", a.run.display());
    }
    let (report, outputs) = quadctl::replay::replay(&a.run, &a.set)?;
    super::say(&report.text());
    let report_path = a.report.unwrap_or_else(|| a.run.join("replay.json"));
    std::fs::write(&report_path, serde_json::to_vec_pretty(&report)?)
        .map_err(|e| anyhow::anyhow!("{}: {e}", report_path.display()))?;
    if let Some(out) = &a.out {
        let out = quadctl::replay::out_path(&a.run, out)?;
        let counts = quadctl::replay::write_record(&out, &outputs)?;
        let total: u64 = counts.values().sum();
        super::say(&format!(
            "  replayed record: {} ({total} messages)\n",
            out.display()
        ));
    }
    if report.verdict != "identical" && a.set.is_empty() {
        std::process::exit(1);
    }
    Ok(())
}
