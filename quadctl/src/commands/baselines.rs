//! `quadctl baselines`: the tables of `docs/baselines.md` regenerated — every controller kind in
//! lockstep on the paper scenario (truth and `paper` sensors) and on `scenarios/real-vehicle.toml`
//! (with the paper's ADRC design beside the recommended one), and the default campaign with the
//! variants the page discusses (INDI with an actuator model, the ADRC with its motor model and
//! reduced ESO bandwidth). The tables replace what stands between the page's markers; the prose
//! around them is not touched.

use anyhow::{bail, Context, Result};
use clap::Args;
use control_core::controller::ControllerKind;
use quadctl::campaign::report::{self, ControllerStats};
use quadctl::campaign::spec::{Campaign, Distribution, Parameter};
use quadctl::campaign::Shard;
use quadctl::lockstep;
use quadctl::margins::{self, controller_margins, MarginOptions};
use quadctl::summary::ControllerSummary;
use scenario::Scenario;
use sensors::SensorProfile;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

pub const BEGIN: &str = "<!-- quadctl baselines: begin -->";
pub const END: &str = "<!-- quadctl baselines: end -->";

#[derive(Args)]
pub struct BaselinesArgs {
    /// The page whose tables are replaced (between its `quadctl baselines` markers).
    #[arg(long, default_value = "docs/baselines.md")]
    pub doc: PathBuf,
    /// The real-vehicle scenario.
    #[arg(long, default_value = "scenarios/real-vehicle.toml")]
    pub real_vehicle: PathBuf,
    /// The paper scenario with the cascade tuned for this vehicle (rows beside PX4's defaults).
    #[arg(long, default_value = "scenarios/paper-cascade-tuned.toml")]
    pub tuned_cascade: PathBuf,
    /// The campaign spec whose draws every campaign row flies.
    #[arg(long, default_value = "campaigns/default.toml")]
    pub campaign: PathBuf,
    /// Campaign runs (default: the spec's).
    #[arg(long)]
    pub runs: Option<u64>,
    /// Worker threads (0 = one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print the tables instead of writing the page.
    #[arg(long)]
    pub print: bool,
}

fn sim_table(title: &str, rows: &[(String, ControllerSummary)]) -> String {
    let mut t = format!(
        "{title}\n\n| controller | RMS x / y / z / ψ | max x / y / z / ψ | saturated | force std (N) |\n\
         |---|---|---|---:|---:|\n"
    );
    for (name, c) in rows {
        let ch = [c.x, c.y, c.z, c.psi];
        let rms: Vec<String> = ch.iter().map(|c| format!("{:.4}", c.rms_error)).collect();
        let max: Vec<String> = ch
            .iter()
            .map(|c| format!("{:.3}", c.max_abs_error))
            .collect();
        let lost = c
            .diverged_at_s
            .map_or(String::new(), |t| format!(" (lost at {t:.2} s)"));
        let _ = writeln!(
            t,
            "| {name}{lost} | {} | {} | {:.2} % | {:.3} |",
            rms.join(" / "),
            max.join(" / "),
            100.0 * c.saturated_fraction,
            c.force_std
        );
    }
    t
}

fn fly_all(s: &Scenario) -> Result<Vec<(String, ControllerSummary)>> {
    ControllerKind::ALL
        .iter()
        .map(|&k| {
            let r = lockstep::run(s, k)?;
            Ok((k.name().to_string(), ControllerSummary::from_record(&r)))
        })
        .collect()
}

fn fixed(key: &str, value: f64) -> Parameter {
    Parameter {
        key: key.to_string(),
        dist: Distribution::Fixed {
            value: toml::Value::Float(value),
        },
        relative_to: None,
    }
}

fn pct(p: Option<f64>) -> String {
    p.map_or("∞".to_string(), |v| format!("{v:.3}"))
}

fn campaign_row(label: &str, s: &ControllerStats) -> String {
    let m = &s.max_error_m;
    format!(
        "| {label} | {:.1} % | {} | {} / {} / {} / {} | {} / {} | {:.2} % | {:.3} |\n",
        100.0 * s.success_rate,
        s.lost,
        pct(m.p50),
        pct(m.p95),
        pct(m.p99),
        pct(m.max),
        pct(s.rms_error_m.p50),
        pct(s.rms_error_m.p95),
        100.0 * s.saturated_share,
        s.force_std_mean
    )
}

/// Flies `base`'s draws with only `kind` and the extra fixed parameters; its stats.
fn variant(
    base: &Campaign,
    kinds: &[ControllerKind],
    extra: &[Parameter],
    runs: u64,
    threads: usize,
) -> Result<std::collections::BTreeMap<String, ControllerStats>> {
    variant_on(base, base.base.clone(), kinds, extra, runs, threads)
}

/// [`variant`] on another base scenario (the same draws).
fn variant_on(
    base: &Campaign,
    scenario: Scenario,
    kinds: &[ControllerKind],
    extra: &[Parameter],
    runs: u64,
    threads: usize,
) -> Result<std::collections::BTreeMap<String, ControllerStats>> {
    let mut spec = base.spec.clone();
    spec.controllers = kinds.iter().map(|k| k.name().to_string()).collect();
    spec.parameters.extend(extra.iter().cloned());
    let c = Campaign::new(spec, scenario)?;
    let all = Shard::parse("1/1").map_err(anyhow::Error::msg)?;
    let rows = c.run(runs, all, threads, &|_| {})?;
    Ok(report::stats(&c, &rows))
}

/// The loop margins at hover: every kind on the paper vehicle, and on the real vehicle with the
/// ADRC's paper design and motor-model-only variant beside the recommended one.
fn margin_tables(rv: &Scenario, tuned: &Scenario) -> Result<String> {
    let o = MarginOptions::default();
    let paper = Scenario::paper();
    let mut rows = Vec::new();
    for k in ControllerKind::ALL {
        rows.push((k.name().to_string(), controller_margins(&paper, k, &o)?));
        if k == ControllerKind::Cascade {
            rows.push((
                TUNED.to_string(),
                controller_margins(tuned, ControllerKind::Cascade, &o)?,
            ));
        }
    }
    let mut out = format!(
        "Loop margins at hover (`quadctl margins`: the loop broken at the plant input one wrench \
         channel at a time, computation delay {:.0} ms, ZOH of the {:.0} Hz command, the \
         scenario's motors; the lockstep sweep's first failing added delay and symmetric lag \
         beside the prediction). Paper vehicle:\n\n",
        1e3 * o.computation_delay_s,
        paper.controller.rate_hz
    );
    out += &margins::table(&rows, &o);
    let mut rows = Vec::new();
    let mut paper_design = rv.clone();
    paper_design.controller.eso_motor_tau_s = 0.0;
    paper_design.controller.eso_bandwidth_scale = 1.0;
    let mut motor_model_only = rv.clone();
    motor_model_only.controller.eso_bandwidth_scale = 1.0;
    for k in ControllerKind::ALL {
        rows.push((k.name().to_string(), controller_margins(rv, k, &o)?));
        if k == ControllerKind::Adrc {
            rows.push((
                "adrc, paper design".to_string(),
                controller_margins(&paper_design, k, &o)?,
            ));
            rows.push((
                format!(
                    "adrc, motor model {:.0} ms, ESO bandwidth × 1",
                    1e3 * rv.controller.eso_motor_tau_s
                ),
                controller_margins(&motor_model_only, k, &o)?,
            ));
        }
    }
    // The corner of the default campaign where the recommended ADRC's losses are: slow motors,
    // a light vehicle, the campaign's 30 ms motor model.
    let mut corner = rv.clone();
    if let Some(m) = &mut corner.motors {
        m.tau_up_s = 0.03;
        m.tau_down_s = 0.06;
    }
    corner.truth = Some(plant_sim::TruthConfig {
        mass: Some(0.8 * rv.vehicle.mass),
        ..Default::default()
    });
    corner.controller.eso_motor_tau_s = 0.03;
    for bw in [0.5, 1.0] {
        corner.controller.eso_bandwidth_scale = bw;
        rows.push((
            format!(
                "adrc at the campaign's corner (motors 30 / 60 ms, mass 0.8×, motor model 30 ms), \
                 ESO bandwidth × {bw}"
            ),
            controller_margins(&corner, ControllerKind::Adrc, &o)?,
        ));
    }
    let _ = write!(
        out,
        "\n`{}` (motors τ_up {} / τ_down {} ms, its drag; its ADRC the recommended one):\n\n",
        rv.name,
        rv.motors.map_or(0.0, |m| 1e3 * m.tau_up_s),
        rv.motors.map_or(0.0, |m| 1e3 * m.tau_down_s),
    );
    out += &margins::table(&rows, &o);
    Ok(out)
}

/// The label of the tuned cascade's rows.
const TUNED: &str = "cascade, tuned for this vehicle";

/// `rows` with the tuned cascade's row flown on `tuned` inserted after the cascade's.
fn with_tuned(
    mut rows: Vec<(String, ControllerSummary)>,
    tuned: &Scenario,
) -> Result<Vec<(String, ControllerSummary)>> {
    let r = lockstep::run(tuned, ControllerKind::Cascade)?;
    let at = rows
        .iter()
        .position(|(n, _)| n == ControllerKind::Cascade.name())
        .map_or(rows.len(), |i| i + 1);
    rows.insert(at, (TUNED.to_string(), ControllerSummary::from_record(&r)));
    Ok(rows)
}

/// The parts [`tables`] reports progress by.
const STAGES: usize = 10;

pub fn tables(a: &BaselinesArgs) -> Result<String> {
    let started = Instant::now();
    // Minutes of work: say which part is under way (stderr; the tables go to the page).
    let mut part = 0;
    let mut stage = |what: &str| {
        part += 1;
        eprintln!(
            "baselines {part}/{STAGES} ({:.0} s in): {what}",
            started.elapsed().as_secs_f64()
        );
    };
    let mut out = String::new();
    let mut paper = Scenario::paper();
    // The margins and the campaign fly the tuned file as it is (its sensors: the paper's);
    // the sim tables fly it with each table's sensors.
    let tuned_file = Scenario::load(&a.tuned_cascade)?;
    let mut tuned = tuned_file.clone();
    paper.sensors.profile = SensorProfile::Truth;
    tuned.sensors.profile = SensorProfile::Truth;
    stage("the paper scenario, truth sensors");
    out += &sim_table(
        &format!(
            "Paper scenario, truth sensors (`quadctl sim --controllers adrc,fl,cascade,indi --sensors truth`; \
             the tuned cascade: `{}`):",
            a.tuned_cascade.display()
        ),
        &with_tuned(fly_all(&paper)?, &tuned)?,
    );
    paper.sensors.profile = SensorProfile::Paper;
    tuned.sensors.profile = SensorProfile::Paper;
    stage("the paper scenario, paper sensors");
    out += "\n";
    out += &sim_table(
        "Paper scenario, `paper` sensors (estimator):",
        &with_tuned(fly_all(&paper)?, &tuned)?,
    );
    let tuned = tuned_file;
    let rv = Scenario::load(&a.real_vehicle)?;
    stage("the real vehicle");
    let mut rows = fly_all(&rv)?;
    let mut paper_design = rv.clone();
    paper_design.controller.eso_motor_tau_s = 0.0;
    paper_design.controller.eso_bandwidth_scale = 1.0;
    let r = lockstep::run(&paper_design, ControllerKind::Adrc)?;
    rows.insert(
        1,
        (
            "adrc, paper design".to_string(),
            ControllerSummary::from_record(&r),
        ),
    );
    out += "\n";
    out += &sim_table(
        &format!(
            "`{}` (ADRC: the recommended configuration of the file; beside it the paper's design):",
            a.real_vehicle.display()
        ),
        &rows,
    );
    out += "\n";
    stage("loop margins at hover and their sweeps");
    out += &margin_tables(&rv, &tuned)?;
    let base = Campaign::load(&a.campaign)?;
    let runs = a.runs.unwrap_or(base.spec.runs);
    let header = "| controller | success | lost | max error p50 / p95 / p99 / max (m) | RMS p50 / p95 (m) | saturated | force std (N) |\n|---|---:|---:|---|---|---:|---:|\n";
    let _ = write!(
        out,
        "\nDefault campaign (`{}`, {runs} runs, seed {}; every kind on the same draws):\n\n{header}",
        a.campaign.display(),
        base.spec.seed
    );
    stage(&format!("the campaign, {runs} runs × every kind"));
    let all = variant(&base, &ControllerKind::ALL, &[], runs, a.threads)?;
    for k in ControllerKind::ALL {
        if let Some(s) = all.get(k.name()) {
            out += &campaign_row(k.name(), s);
        }
        if k == ControllerKind::Cascade {
            stage("the campaign, the tuned cascade");
            let t = variant_on(
                &base,
                tuned.clone(),
                &[ControllerKind::Cascade],
                &[],
                runs,
                a.threads,
            )?;
            if let Some(s) = t.get(ControllerKind::Cascade.name()) {
                out += &campaign_row(TUNED, s);
            }
        }
    }
    stage("the campaign, INDI with its actuator model");
    let indi = variant(
        &base,
        &[ControllerKind::Indi],
        &[fixed("controller.indi.actuator_tau_s", 0.03)],
        runs,
        a.threads,
    )?;
    if let Some(s) = indi.get("indi") {
        out += &campaign_row("indi, actuator model 30 ms", s);
    }
    let _ = write!(out, "\nThe ADRC of item 4 on the same draws:\n\n{header}");
    for (label, extra) in [
        (
            "adrc, motor model 30 ms",
            vec![fixed("controller.eso_motor_tau_s", 0.03)],
        ),
        (
            "adrc, motor model 30 ms, ESO bandwidth × 0.7",
            vec![
                fixed("controller.eso_motor_tau_s", 0.03),
                fixed("controller.eso_bandwidth_scale", 0.7),
            ],
        ),
        (
            "adrc, motor model 30 ms, ESO bandwidth × 0.5 (recommended)",
            vec![
                fixed("controller.eso_motor_tau_s", 0.03),
                fixed("controller.eso_bandwidth_scale", 0.5),
            ],
        ),
    ] {
        stage(&format!("the campaign, {label}"));
        let s = variant(&base, &[ControllerKind::Adrc], &extra, runs, a.threads)?;
        if let Some(s) = s.get("adrc") {
            out += &campaign_row(label, s);
        }
    }
    let _ = writeln!(
        out,
        "\n(Regenerated by `quadctl baselines` in {:.0} s.)",
        started.elapsed().as_secs_f64()
    );
    Ok(out)
}

/// `text` with what stands between the markers replaced by `tables`.
pub fn splice(text: &str, tables: &str) -> Result<String> {
    let (Some(b), Some(e)) = (text.find(BEGIN), text.find(END)) else {
        bail!("the page has no `{BEGIN}` … `{END}` markers: nothing to replace");
    };
    if e < b {
        bail!("the page's `{END}` marker comes before `{BEGIN}`");
    }
    Ok(format!("{}{BEGIN}\n{tables}{}", &text[..b], &text[e..]))
}

pub fn run(a: BaselinesArgs) -> Result<()> {
    // Read (and check the markers) before the minutes of flying.
    let page = if a.print {
        None
    } else {
        let text = std::fs::read_to_string(&a.doc)
            .with_context(|| format!("cannot read {}", a.doc.display()))?;
        splice(&text, "")?;
        Some(text)
    };
    let t = tables(&a)?;
    match page {
        None => super::say(&t),
        Some(text) => {
            let new = splice(&text, &t)?;
            let tmp = a.doc.with_extension("md.tmp");
            std::fs::write(&tmp, new).with_context(|| format!("cannot write {}", tmp.display()))?;
            std::fs::rename(&tmp, &a.doc)
                .with_context(|| format!("cannot replace {}", a.doc.display()))?;
            super::say(&format!("wrote the tables of {}\n", a.doc.display()));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splice_replaces_only_between_the_markers() {
        let page = format!("intro\n{BEGIN}\nold\n{END}\noutro\n");
        let new = splice(&page, "new\n").expect("markers");
        assert_eq!(new, format!("intro\n{BEGIN}\nnew\n{END}\noutro\n"));
        assert!(splice("no markers", "x").is_err());
        assert!(splice(&format!("{END}{BEGIN}"), "x").is_err());
    }
}
