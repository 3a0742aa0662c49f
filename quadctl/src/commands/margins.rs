//! `quadctl margins`: each listed controller's delay, phase and gain margins at hover on a
//! scenario's vehicle (the loop broken at the plant input one wrench channel at a time, measured
//! in lockstep), with the lockstep sweeps that cross-check them.

use anyhow::{bail, Result};
use clap::Args;
use quadctl::margins::{controller_margins, table, MarginOptions};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct MarginsArgs {
    /// Scenario TOML whose vehicle, plant and controller are linearized at hover; default: the
    /// paper scenario embedded in the binary.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// The controllers, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_values_t = [
            super::ControllerArg::Adrc,
            super::ControllerArg::Fl,
            super::ControllerArg::Cascade,
            super::ControllerArg::Indi,
        ]
    )]
    pub controllers: Vec<super::ControllerArg>,
    /// Computation delay added to the scenario's `[motors] delay_s` (ms): the real-time stack
    /// applies a command on the plant step after the state it was computed from.
    #[arg(long, default_value_t = 1.0)]
    pub computation_delay_ms: f64,
    /// Frequencies per decade of the measured band (0.3 .. 250 rad/s).
    #[arg(long, default_value_t = 16)]
    pub points_per_decade: usize,
    /// Skip the lockstep sweeps (predictions only).
    #[arg(long)]
    pub no_sweep: bool,
    /// Also write every measured L(jω) here (CSV: controller, channel, omega, re, im, |L| dB,
    /// phase deg).
    #[arg(long)]
    pub responses: Option<PathBuf>,
}

pub fn options(a: &MarginsArgs) -> Result<MarginOptions> {
    let d = a.computation_delay_ms;
    if !(d.is_finite() && (0.0..=100.0).contains(&d)) {
        bail!("--computation-delay-ms = {d}: out of range (allowed: 0..=100)");
    }
    if !(2..=100).contains(&a.points_per_decade) {
        bail!(
            "--points-per-decade = {}: out of range (allowed: 2..=100)",
            a.points_per_decade
        );
    }
    Ok(MarginOptions {
        computation_delay_s: d * 1e-3,
        points_per_decade: a.points_per_decade,
        sweep: !a.no_sweep,
        ..MarginOptions::default()
    })
}

pub fn run(a: MarginsArgs) -> Result<()> {
    let o = options(&a)?;
    let scenario = super::load_scenario(&a.scenario)?;
    let started = Instant::now();
    let mut rows = Vec::new();
    let mut progress = quadctl::progress::Progress::new("margins");
    for (i, c) in a.controllers.iter().enumerate() {
        progress.update(i as f64, a.controllers.len() as f64, " controllers");
        let kind = (*c).into();
        rows.push((
            control_core::controller::ControllerKind::name(kind).to_string(),
            controller_margins(&scenario, kind, &o)?,
        ));
    }
    let mut out = format!(
        "Loop margins at hover, `{}` (computation delay {} ms):\n\n",
        scenario.name, a.computation_delay_ms
    );
    out += &table(&rows, &o);
    let _ = writeln!(out, "\n({:.0} s)", started.elapsed().as_secs_f64());
    if let Some(path) = &a.responses {
        let mut csv = String::from("controller,channel,omega_rad_s,re,im,mag_db,phase_deg\n");
        for (label, m) in &rows {
            for (c, r) in &m.responses {
                for p in r {
                    let _ = writeln!(
                        csv,
                        "{label},{},{},{},{},{:.3},{:.2}",
                        c.name(),
                        p.omega,
                        p.l.re,
                        p.l.im,
                        20.0 * p.l.norm().log10(),
                        p.l.arg().to_degrees()
                    );
                }
            }
        }
        std::fs::write(path, csv)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    }
    super::say(&out);
    Ok(())
}
