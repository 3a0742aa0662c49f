//! What a campaign writes: `runs.csv` (one row per run and controller), `campaign.json` (the
//! spec, the base scenario, the per-controller statistics, the worst runs) and `campaign.md`;
//! and [`merge`], which joins shard directories into exactly the files one run writes. The
//! statistics are computed from the rows as `runs.csv` holds them (floats print as the
//! shortest text that reads back to the same value), so a merge reproduces them exactly.

use super::spec::{Campaign, Spec};
use super::{Row, Shard};
use crate::report::write_atomic;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// A drawn value as `runs.csv` writes it.
pub fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Float(x) => format!("{x}"),
        toml::Value::Integer(i) => format!("{i}"),
        toml::Value::Boolean(b) => format!("{b}"),
        other => other.to_string(),
    }
}

const METRICS: [&str; 8] = [
    "lost",
    "lost_at_s",
    "ground_contacts",
    "max_error_m",
    "rms_error_m",
    "saturated_fraction",
    "force_std",
    "success",
];

fn csv_header(spec: &Spec) -> Vec<String> {
    let mut h = vec!["index".to_string(), "controller".into(), "seed".into()];
    h.extend(spec.parameters.iter().map(|p| p.key.clone()));
    h.extend(METRICS.iter().map(|m| m.to_string()));
    h
}

fn csv_record(r: &Row) -> Vec<String> {
    let mut f = vec![
        r.index.to_string(),
        r.controller.clone(),
        r.seed.to_string(),
    ];
    f.extend(r.values.iter().cloned());
    f.extend([
        r.lost.to_string(),
        r.lost_at_s.map_or(String::new(), |t| format!("{t}")),
        r.ground_contacts.to_string(),
        format!("{}", r.max_error_m),
        format!("{}", r.rms_error_m),
        format!("{}", r.saturated_fraction),
        format!("{}", r.force_std),
        r.success.to_string(),
    ]);
    f
}

fn parse_record(f: &csv::StringRecord, n_params: usize) -> Result<Row> {
    if f.len() != 3 + n_params + METRICS.len() {
        bail!("runs.csv: {} fields in {f:?}", f.len());
    }
    let m: Vec<&str> = f.iter().skip(3 + n_params).collect();
    let num = |s: &str| -> Result<f64> { s.parse().with_context(|| format!("runs.csv: `{s}`")) };
    Ok(Row {
        index: f[0].parse().context("runs.csv: index")?,
        controller: f[1].to_string(),
        seed: f[2].parse().context("runs.csv: seed")?,
        values: f
            .iter()
            .skip(3)
            .take(n_params)
            .map(str::to_string)
            .collect(),
        lost: m[0] == "true",
        lost_at_s: if m[1].is_empty() {
            None
        } else {
            Some(num(m[1])?)
        },
        ground_contacts: m[2].parse().context("runs.csv: ground_contacts")?,
        max_error_m: num(m[3])?,
        rms_error_m: num(m[4])?,
        saturated_fraction: num(m[5])?,
        force_std: num(m[6])?,
        success: m[7] == "true",
    })
}

/// `runs.csv`: a header, then one record per row (values with commas are quoted).
pub fn runs_csv(spec: &Spec, rows: &[Row]) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(csv_header(spec))?;
    for r in rows {
        w.write_record(csv_record(r))?;
    }
    w.into_inner().context("writing runs.csv")
}

/// p50 / p95 / p99 / max (nearest rank) of the finite values; None when there are none.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    pub p50: Option<f64>,
    pub p95: Option<f64>,
    pub p99: Option<f64>,
    pub max: Option<f64>,
    /// Values left out as infinite (lost runs whose state went non-finite).
    pub infinite: u64,
}

impl Percentiles {
    fn of(v: Vec<f64>) -> Self {
        let infinite = v.iter().filter(|x| !x.is_finite()).count() as u64;
        let mut v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| {
            (!v.is_empty()).then(|| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1])
        };
        Self {
            p50: at(0.50),
            p95: at(0.95),
            p99: at(0.99),
            max: at(1.0),
            infinite,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerStats {
    pub runs: u64,
    pub successes: u64,
    pub success_rate: f64,
    pub lost: u64,
    pub max_error_m: Percentiles,
    pub rms_error_m: Percentiles,
    /// Mean over the runs of the share of samples with a commanded force outside [0, f_max].
    pub saturated_share: f64,
    pub force_std_mean: f64,
    /// The five worst runs (lost first, then by max error): index, values, max error, lost at.
    pub worst: Vec<WorstRun>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorstRun {
    pub index: u64,
    pub parameters: BTreeMap<String, String>,
    /// None: infinite (the state went non-finite).
    pub max_error_m: Option<f64>,
    pub lost_at_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CampaignReport {
    pub spec: Spec,
    /// The base scenario as TOML: a campaign directory is enough to redo any run.
    pub base_scenario: String,
    pub runs: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    pub controllers: BTreeMap<String, ControllerStats>,
}

pub fn stats(c: &Campaign, rows: &[Row]) -> BTreeMap<String, ControllerStats> {
    let mut out = BTreeMap::new();
    for k in &c.kinds {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.controller == k.name()).collect();
        let n = mine.len() as u64;
        let successes = mine.iter().filter(|r| r.success).count() as u64;
        let mean = |f: fn(&Row) -> f64| {
            let v: Vec<f64> = mine
                .iter()
                .map(|r| f(r))
                .filter(|x| x.is_finite())
                .collect();
            v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        let mut worst = mine.clone();
        worst.sort_by(|a, b| {
            b.lost
                .cmp(&a.lost)
                .then(b.max_error_m.total_cmp(&a.max_error_m))
                .then(a.index.cmp(&b.index))
        });
        out.insert(
            k.name().to_string(),
            ControllerStats {
                runs: n,
                successes,
                success_rate: successes as f64 / n.max(1) as f64,
                lost: mine.iter().filter(|r| r.lost).count() as u64,
                max_error_m: Percentiles::of(mine.iter().map(|r| r.max_error_m).collect()),
                rms_error_m: Percentiles::of(mine.iter().map(|r| r.rms_error_m).collect()),
                saturated_share: mean(|r| r.saturated_fraction),
                force_std_mean: mean(|r| r.force_std),
                worst: worst
                    .iter()
                    .take(5)
                    .map(|r| WorstRun {
                        index: r.index,
                        parameters: c
                            .spec
                            .parameters
                            .iter()
                            .map(|p| p.key.clone())
                            .zip(r.values.iter().cloned())
                            .collect(),
                        max_error_m: r.max_error_m.is_finite().then_some(r.max_error_m),
                        lost_at_s: r.lost_at_s,
                    })
                    .collect(),
            },
        );
    }
    out
}

pub fn markdown(r: &CampaignReport) -> String {
    let mut s = format!(
        "# Campaign `{}`: {} runs{} × {} controllers\n\nSuccess: not lost, no ground contact, max |position − χ1| < {} m. Seed {}.\n\n",
        r.spec.name,
        r.runs,
        r.shard.map_or(String::new(), |s| format!(" (shard {}/{})", s.k, s.n)),
        r.controllers.len(),
        r.spec.success.max_error_m,
        r.spec.seed
    );
    s += "| controller | runs | success | lost | max error p50 / p95 / p99 / max (m) | RMS error p50 / p95 / p99 / max (m) | saturated | force std (N) |\n|---|---:|---:|---:|---|---|---:|---:|\n";
    let f = |x: Option<f64>| x.map_or("—".into(), |v| format!("{v:.3}"));
    let p = |x: &Percentiles| {
        let inf = if x.infinite > 0 {
            format!(" (+{} ∞)", x.infinite)
        } else {
            String::new()
        };
        format!(
            "{} / {} / {} / {}{inf}",
            f(x.p50),
            f(x.p95),
            f(x.p99),
            f(x.max)
        )
    };
    for (name, c) in &r.controllers {
        let _ = writeln!(
            s,
            "| {name} | {} | {:.1} % | {} | {} | {} | {:.2} % | {:.3} |",
            c.runs,
            c.success_rate * 100.0,
            c.lost,
            p(&c.max_error_m),
            p(&c.rms_error_m),
            c.saturated_share * 100.0,
            c.force_std_mean
        );
    }
    for (name, c) in &r.controllers {
        let _ = writeln!(s, "\nWorst runs of {name}:\n");
        let _ = writeln!(
            s,
            "| index | max error (m) | lost at (s) | parameters |\n|---:|---:|---:|---|"
        );
        for w in &c.worst {
            let params: Vec<String> = w
                .parameters
                .iter()
                .map(|(k, v)| format!("{k} = {v}"))
                .collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} |",
                w.index,
                w.max_error_m.map_or("∞".into(), |v| format!("{v:.3}")),
                w.lost_at_s.map_or("—".into(), |t| format!("{t:.2}")),
                params.join(", ")
            );
        }
    }
    s
}

/// Writes `runs.csv`, `campaign.json` and `campaign.md` into `out`.
pub fn write(
    out: &Path,
    c: &Campaign,
    runs: u64,
    shard: Option<Shard>,
    rows: &[Row],
) -> Result<CampaignReport> {
    let report = CampaignReport {
        spec: c.spec.clone(),
        base_scenario: toml::to_string(&c.base).context("serializing the base scenario")?,
        runs,
        shard,
        controllers: stats(c, rows),
    };
    write_atomic(out, "runs.csv", &runs_csv(&c.spec, rows)?)?;
    write_atomic(out, "campaign.json", &serde_json::to_vec_pretty(&report)?)?;
    write_atomic(out, "campaign.md", markdown(&report).as_bytes())?;
    Ok(report)
}

/// Reads a campaign directory's report and rows.
pub fn read(dir: &Path) -> Result<(CampaignReport, Vec<Row>)> {
    let j = std::fs::read(dir.join("campaign.json"))
        .with_context(|| format!("{}: no campaign.json", dir.display()))?;
    let report: CampaignReport =
        serde_json::from_slice(&j).with_context(|| format!("{}/campaign.json", dir.display()))?;
    let file = std::fs::File::open(dir.join("runs.csv"))
        .with_context(|| format!("{}: no runs.csv", dir.display()))?;
    let mut r = csv::Reader::from_reader(file);
    let header: Vec<String> = r.headers()?.iter().map(str::to_string).collect();
    if header != csv_header(&report.spec) {
        bail!("{}/runs.csv: its header is not the spec's", dir.display());
    }
    let n = report.spec.parameters.len();
    let rows = r
        .records()
        .map(|rec| parse_record(&rec?, n))
        .collect::<Result<_>>()?;
    Ok((report, rows))
}

/// The campaign a report describes (its spec on its embedded base scenario).
pub fn campaign_of(report: &CampaignReport) -> Result<Campaign> {
    let base = scenario::Scenario::from_toml_str(&report.base_scenario, "campaign.json")?;
    Campaign::new(report.spec.clone(), base)
}

/// Joins shard directories into `out`: the same spec, base and run count, every index exactly
/// once; writes what one run of the whole campaign writes.
pub fn merge(dirs: &[&Path], out: &Path) -> Result<CampaignReport> {
    let mut first: Option<CampaignReport> = None;
    let mut rows = Vec::new();
    for d in dirs {
        let (r, mut rs) = read(d)?;
        if let Some(f) = &first {
            if f.spec != r.spec || f.base_scenario != r.base_scenario || f.runs != r.runs {
                bail!(
                    "{}: another campaign (spec, base scenario or run count differ from {})",
                    d.display(),
                    dirs[0].display()
                );
            }
        }
        first.get_or_insert(r);
        rows.append(&mut rs);
    }
    let Some(first) = first else {
        bail!("campaign merge: no directories given");
    };
    let c = campaign_of(&first)?;
    let order: BTreeMap<&str, usize> = c
        .kinds
        .iter()
        .enumerate()
        .map(|(i, k)| (k.name(), i))
        .collect();
    rows.sort_by_key(|r| {
        (
            r.index,
            order
                .get(r.controller.as_str())
                .copied()
                .unwrap_or(usize::MAX),
        )
    });
    let per_index = c.kinds.len() as u64;
    if rows.len() as u64 != first.runs * per_index {
        bail!(
            "campaign merge: {} rows for {} runs × {} controllers (a shard missing or given twice)",
            rows.len(),
            first.runs,
            per_index
        );
    }
    for (i, r) in rows.iter().enumerate() {
        if r.index != i as u64 / per_index {
            bail!(
                "campaign merge: run {} is missing or duplicated",
                i as u64 / per_index
            );
        }
    }
    crate::report::prepare_out_dir(out)?;
    write(out, &c, first.runs, None, &rows)
}
