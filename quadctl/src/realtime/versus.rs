//! Real-time run against the lockstep run of the same scenario, sensor profile and seed:
//! tracking errors instant by instant, over every row and over the rows no host stall touched.
//!
//! During a stall of the machine (on this VM 10–190 ms, the whole guest paused) the plant flies
//! on the held command, as a real vehicle would, and the loop then needs its settling time to
//! take the deviation out. With the paper's 4-fold controller pole at −2.5 rad/s an initial
//! error decays as (1 + at + (at)²/2 + (at)³/6)·e^(−at), below 5 % after at = 7.75 (3.1 s):
//! rows within `settle_s` after a stall are set apart. A stall is a controller cycle woken more
//! than half a period late, or a skipped period.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::Path;

pub const DEFAULT_SETTLE_S: f64 = 3.5;
pub const CHANNELS: [&str; 4] = ["x", "y", "z", "psi"];

/// Errors of one channel: real-time and lockstep over the same rows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ChannelPair {
    pub rt_rms: f64,
    pub lockstep_rms: f64,
    pub rt_max: f64,
    pub lockstep_max: f64,
}

impl ChannelPair {
    /// RMS ratio real-time / lockstep.
    pub fn rms_ratio(&self) -> f64 {
        self.rt_rms / self.lockstep_rms
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RowSet {
    pub rows: usize,
    /// Per channel, in `CHANNELS` order.
    pub channels: Vec<ChannelPair>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Versus {
    pub controller: String,
    pub settle_s: f64,
    /// Scenario times of the stalls found (s).
    pub stalls_at_s: Vec<f64>,
    pub all: RowSet,
    pub outside_stalls: RowSet,
}

struct Csv {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Csv {
    fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .unwrap_or("")
            .split(',')
            .map(String::from)
            .collect();
        // A row cut short by an abnormal stop is skipped, not misread.
        let rows = lines
            .map(|l| {
                l.split(',')
                    .map(|x| x.parse().unwrap_or(f64::NAN))
                    .collect::<Vec<f64>>()
            })
            .filter(|r| r.len() == header.len())
            .collect();
        Ok(Self { header, rows })
    }
    fn col(&self, name: &str, path: &Path) -> Result<usize> {
        match self.header.iter().position(|h| h == name) {
            Some(c) => Ok(c),
            None => bail!("{}: no column `{name}`", path.display()),
        }
    }
}

fn rowset(pairs: &[(usize, usize)], rt: &[Vec<usize>; 2], a: &Csv, b: &Csv) -> RowSet {
    let mut channels = Vec::new();
    for (&ca, &cb) in rt[0].iter().zip(rt[1].iter()) {
        let (mut sa, mut sb, mut ma, mut mb) = (0.0, 0.0, 0.0f64, 0.0f64);
        for &(i, j) in pairs {
            let (ea, eb) = (a.rows[i][ca], b.rows[j][cb]);
            sa += ea * ea;
            sb += eb * eb;
            ma = ma.max(ea.abs());
            mb = mb.max(eb.abs());
        }
        let n = pairs.len().max(1) as f64;
        channels.push(ChannelPair {
            rt_rms: (sa / n).sqrt(),
            lockstep_rms: (sb / n).sqrt(),
            rt_max: ma,
            lockstep_max: mb,
        });
    }
    RowSet {
        rows: pairs.len(),
        channels,
    }
}

/// Compares the `timeseries.csv` of a real-time run with that of a lockstep run.
pub fn compare(
    realtime: &Path,
    lockstep: &Path,
    controller: &str,
    settle_s: f64,
) -> Result<Versus> {
    if !(settle_s.is_finite() && (0.0..=60.0).contains(&settle_s)) {
        bail!("--settle {settle_s}: allowed 0..=60 s");
    }
    let (pa, pb) = (
        realtime.join("timeseries.csv"),
        lockstep.join("timeseries.csv"),
    );
    let (a, b) = (Csv::load(&pa)?, Csv::load(&pb)?);
    let (ta, tb) = (a.col("t", &pa)?, b.col("t", &pb)?);
    let late = a.col("lateness_us", &pa)?;
    let mut cols = [Vec::new(), Vec::new()];
    for ch in CHANNELS {
        let name = format!("{controller}_e_{ch}");
        cols[0].push(a.col(&name, &pa)?);
        cols[1].push(b.col(&name, &pb)?);
    }
    let mut stalls = Vec::new();
    for i in 0..a.rows.len() {
        let skipped = i > 0 && a.rows[i][ta] - a.rows[i - 1][ta] > 0.015;
        if a.rows[i][late] > 5_000.0 || skipped {
            stalls.push(a.rows[i][ta]);
        }
    }
    // Rows matched by scenario time (both runs are on the same control grid).
    let mut all = Vec::new();
    let mut j = 0;
    for i in 0..a.rows.len() {
        let t = a.rows[i][ta];
        while j < b.rows.len() && b.rows[j][tb] < t - 1e-6 {
            j += 1;
        }
        if j < b.rows.len() && (b.rows[j][tb] - t).abs() < 1e-6 {
            all.push((i, j));
        }
    }
    if all.is_empty() {
        bail!(
            "no common instants between {} and {}",
            pa.display(),
            pb.display()
        );
    }
    let outside: Vec<(usize, usize)> = all
        .iter()
        .copied()
        .filter(|&(i, _)| {
            let t = a.rows[i][ta];
            !stalls.iter().any(|s| t >= *s && t < s + settle_s)
        })
        .collect();
    Ok(Versus {
        controller: controller.to_string(),
        settle_s,
        stalls_at_s: stalls,
        all: rowset(&all, &cols, &a, &b),
        outside_stalls: rowset(&outside, &cols, &a, &b),
    })
}

impl Versus {
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} stalls; rows compared: {} all, {} outside stalls (+{} s settling)\n",
            self.stalls_at_s.len(),
            self.all.rows,
            self.outside_stalls.rows,
            self.settle_s
        );
        s += &format!(
            "{:<4} {:>28} {:>28}\n",
            "", "all rows: rms rt/ls (ratio)", "outside stalls: rms rt/ls"
        );
        for (k, ch) in CHANNELS.iter().enumerate() {
            let (a, b) = (self.all.channels[k], self.outside_stalls.channels[k]);
            s += &format!(
                "{:<4} {:>10.4}/{:.4} ({:>5.2}) {:>12.4}/{:.4} ({:>5.2})   max {:.3}/{:.3} | {:.3}/{:.3}\n",
                ch,
                a.rt_rms,
                a.lockstep_rms,
                a.rms_ratio(),
                b.rt_rms,
                b.lockstep_rms,
                b.rms_ratio(),
                a.rt_max,
                a.lockstep_max,
                b.rt_max,
                b.lockstep_max
            );
        }
        s
    }
}
