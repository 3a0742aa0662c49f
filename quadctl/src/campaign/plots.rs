//! The campaign's figures: the CDF of the max error per controller, the max error against each
//! drawn parameter, and the success rate against each drawn parameter (binned when numeric,
//! per value when a choice): with the default spec, against the motor lags; with a spec that
//! draws `aero.turbulence.severity`, against the turbulence level.

use super::spec::{Distribution, Spec};
use super::Row;
use crate::plots::write_png;
use anyhow::Result;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

const COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];
const FONT: &str = "sans-serif";
const BINS: usize = 8;

/// Writes every figure into `out`; returns the files written.
pub fn write_all(out: &Path, spec: &Spec, rows: &[Row]) -> Result<Vec<PathBuf>> {
    let mut files = vec![cdf(out, spec, rows)?];
    for (i, p) in spec.parameters.iter().enumerate() {
        if matches!(p.dist, Distribution::Fixed { .. }) {
            continue;
        }
        let slug = p.key.replace('.', "_");
        let numeric: Option<Vec<f64>> = rows.iter().map(|r| r.values[i].parse().ok()).collect();
        if let Some(x) = &numeric {
            files.push(scatter(out, spec, rows, &p.key, &slug, x)?);
        }
        files.push(success_rate(
            out,
            spec,
            rows,
            &p.key,
            &slug,
            i,
            numeric.as_deref(),
        )?);
    }
    Ok(files)
}

fn cdf(out: &Path, spec: &Spec, rows: &[Row]) -> Result<PathBuf> {
    write_png(out, "campaign_cdf_max_error.png", |tmp| {
        let root = BitMapBackend::new(tmp, (900, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let hi = rows
            .iter()
            .map(|r| r.max_error_m)
            .filter(|e| e.is_finite())
            .fold(1e-2, f64::max);
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "{}: CDF of the max error against χ1 ({} runs)",
                    spec.name,
                    rows.len() / spec.controllers.len().max(1)
                ),
                (FONT, 20),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d((1e-3..hi * 1.2).log_scale(), 0.0..1.0)?;
        chart
            .configure_mesh()
            .x_desc("max |position − χ1| (m)")
            .y_desc("share of runs")
            .draw()?;
        for (k, c) in spec.controllers.iter().enumerate() {
            let mut e: Vec<f64> = rows
                .iter()
                .filter(|r| &r.controller == c)
                .map(|r| r.max_error_m.max(1e-3))
                .collect();
            e.sort_by(f64::total_cmp);
            let n = e.len().max(1) as f64;
            let color = COLORS[k % COLORS.len()];
            chart
                .draw_series(LineSeries::new(
                    e.iter().enumerate().map(|(i, x)| (*x, (i + 1) as f64 / n)),
                    color.stroke_width(2),
                ))?
                .label(c.as_str())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        let limit = spec.success.max_error_m;
        chart.draw_series(LineSeries::new(
            [(limit, 0.0), (limit, 1.0)],
            BLACK.mix(0.5).stroke_width(1),
        ))?;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    })
}

fn scatter(
    out: &Path,
    spec: &Spec,
    rows: &[Row],
    key: &str,
    slug: &str,
    x: &[f64],
) -> Result<PathBuf> {
    write_png(out, &format!("campaign_max_error_vs_{slug}.png"), |tmp| {
        let root = BitMapBackend::new(tmp, (900, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let (lo, hi) = x
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(*v), b.max(*v))
            });
        let pad = ((hi - lo) * 0.05).max(1e-9);
        let ymax = rows
            .iter()
            .map(|r| r.max_error_m)
            .filter(|e| e.is_finite())
            .fold(1e-2, f64::max);
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("max error against {key}"), (FONT, 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(lo - pad..hi + pad, (1e-3..ymax * 1.2).log_scale())?;
        chart
            .configure_mesh()
            .x_desc(key)
            .y_desc("max |position − χ1| (m)")
            .draw()?;
        for (k, c) in spec.controllers.iter().enumerate() {
            let color = COLORS[k % COLORS.len()];
            chart
                .draw_series(rows.iter().zip(x).filter(|(r, _)| &r.controller == c).map(
                    |(r, v)| {
                        let style = if r.lost {
                            color.filled()
                        } else {
                            color.mix(0.6).stroke_width(1)
                        };
                        Circle::new((*v, r.max_error_m.max(1e-3)), 3, style)
                    },
                ))?
                .label(format!("{c} (filled: lost)"))
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    })
}

fn success_rate(
    out: &Path,
    spec: &Spec,
    rows: &[Row],
    key: &str,
    slug: &str,
    i: usize,
    numeric: Option<&[f64]>,
) -> Result<PathBuf> {
    // Bins: BINS equal-width intervals of a numeric parameter, else one per drawn value.
    let (labels, bin_of): (Vec<String>, Box<dyn Fn(usize) -> usize>) = match numeric {
        Some(x) => {
            let (lo, hi) = x
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(*v), b.max(*v))
                });
            let w = ((hi - lo) / BINS as f64).max(1e-12);
            let labels = (0..BINS)
                .map(|b| format!("{:.3}", lo + w * (b as f64 + 0.5)))
                .collect();
            let x = x.to_vec();
            (
                labels,
                Box::new(move |r| (((x[r] - lo) / w) as usize).min(BINS - 1)),
            )
        }
        None => {
            let mut values: Vec<String> = rows.iter().map(|r| r.values[i].clone()).collect();
            values.sort();
            values.dedup();
            let v2 = values.clone();
            let vals: Vec<String> = rows.iter().map(|r| r.values[i].clone()).collect();
            (
                values,
                Box::new(move |r| v2.iter().position(|v| *v == vals[r]).unwrap_or(0)),
            )
        }
    };
    write_png(out, &format!("campaign_success_vs_{slug}.png"), |tmp| {
        let root = BitMapBackend::new(tmp, (900, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let n = labels.len();
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("success rate against {key}"), (FONT, 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..n as f64, 0.0..1.0)?;
        let labels2 = labels.clone();
        chart
            .configure_mesh()
            .x_desc(key)
            .y_desc("success rate")
            .x_labels(n)
            .x_label_formatter(&move |v| labels2.get(*v as usize).cloned().unwrap_or_default())
            .draw()?;
        let m = spec.controllers.len().max(1) as f64;
        for (k, c) in spec.controllers.iter().enumerate() {
            let color = COLORS[k % COLORS.len()];
            let mut ok = vec![0usize; n];
            let mut all = vec![0usize; n];
            for (j, r) in rows.iter().enumerate() {
                if &r.controller == c {
                    let b = bin_of(j);
                    all[b] += 1;
                    ok[b] += r.success as usize;
                }
            }
            chart
                .draw_series((0..n).filter(|b| all[*b] > 0).map(|b| {
                    let x0 = b as f64 + 0.1 + 0.8 * k as f64 / m;
                    let rate = ok[b] as f64 / all[b] as f64;
                    Rectangle::new([(x0, 0.0), (x0 + 0.8 / m, rate)], color.filled())
                }))?
                .label(c.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 10, y + 5)], color.filled())
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    })
}
