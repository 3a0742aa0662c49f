//! Monte Carlo campaigns (`quadctl campaign`): many lockstep runs of the controllers over
//! drawn vehicles and weather, in parallel on every core, summarized per controller.
//!
//! Determinism: run `i` depends on (spec, seed, i) only ([`spec::Campaign::draw`]); the runs
//! are collected in index order, so `runs.csv` is the same bytes whatever the thread count, and
//! shards (`--shard K/N`: the indices `i ≡ K−1 mod N`) merged by [`merge`] are the same bytes
//! as one run of all of them.

#[cfg(feature = "plots")]
pub mod plots;
pub mod report;
pub mod spec;

use crate::lockstep::{self, RunRecord};
use crate::summary::ControllerSummary;
use anyhow::{bail, Context, Result};
use control_core::controller::ControllerKind;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use spec::{Campaign, Draw};
use std::sync::atomic::{AtomicU64, Ordering};

/// One run of one controller: its draw and its verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub index: u64,
    pub controller: String,
    pub seed: u64,
    /// The drawn values, in the spec's parameter order, as written.
    pub values: Vec<String>,
    pub lost: bool,
    pub lost_at_s: Option<f64>,
    pub ground_contacts: u64,
    /// Largest |position − χ1| over x, y, z (m).
    pub max_error_m: f64,
    /// √(rms_x² + rms_y² + rms_z²) against χ1 (m).
    pub rms_error_m: f64,
    pub saturated_fraction: f64,
    pub force_std: f64,
    pub success: bool,
}

/// Which slice of the runs this process does: `k` of `n` (1-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub k: u64,
    pub n: u64,
}

impl Shard {
    pub const ALL: Shard = Shard { k: 1, n: 1 };

    /// `K/N` with 1 <= K <= N.
    pub fn parse(s: &str) -> Result<Self, String> {
        let err = || format!("--shard {s}: expected K/N with 1 <= K <= N (e.g. 3/8)");
        let (k, n) = s.split_once('/').ok_or_else(err)?;
        let (k, n): (u64, u64) = (
            k.trim().parse().map_err(|_| err())?,
            n.trim().parse().map_err(|_| err())?,
        );
        if k == 0 || n == 0 || k > n {
            return Err(err());
        }
        Ok(Self { k, n })
    }

    pub fn indices(&self, runs: u64) -> impl Iterator<Item = u64> + '_ {
        (self.k - 1..runs).step_by(self.n as usize)
    }
}

impl Campaign {
    /// Flies every controller on run `index`'s draw.
    pub fn fly(&self, index: u64) -> Result<Vec<Row>> {
        let d = self.draw(index);
        let scenario = self.scenario(&d)?;
        self.kinds
            .iter()
            .map(|&k| {
                let r = lockstep::run(&scenario, k)
                    .with_context(|| format!("run {index}, {}", k.name()))?;
                Ok(self.row(&d, k, &r))
            })
            .collect()
    }

    fn row(&self, d: &Draw, kind: ControllerKind, r: &RunRecord) -> Row {
        let s = ControllerSummary::from_record(r);
        let max_error_m = [&s.x, &s.y, &s.z]
            .iter()
            .map(|c| c.max_abs_error)
            .fold(0.0, f64::max);
        let rms_error_m = [&s.x, &s.y, &s.z]
            .iter()
            .map(|c| c.rms_error * c.rms_error)
            .sum::<f64>()
            .sqrt();
        // A state gone non-finite is a lost run; its errors read as infinite (never NaN, which
        // has no order and no JSON).
        let finite_or_inf = |x: f64| if x.is_nan() { f64::INFINITY } else { x };
        let (max_error_m, rms_error_m) = (finite_or_inf(max_error_m), finite_or_inf(rms_error_m));
        let lost = s.diverged || !(max_error_m.is_finite() && rms_error_m.is_finite());
        let success = !lost
            && s.ground_contacts == 0
            && max_error_m.is_finite()
            && max_error_m < self.spec.success.max_error_m;
        Row {
            index: d.index,
            controller: kind.name().to_string(),
            seed: d.seed & i64::MAX as u64,
            values: d.values.iter().map(report::value_text).collect(),
            lost,
            lost_at_s: s.diverged_at_s,
            ground_contacts: s.ground_contacts,
            max_error_m,
            rms_error_m,
            saturated_fraction: s.saturated_fraction,
            force_std: s.force_std,
            success,
        }
    }

    /// Flies `shard`'s runs of `runs` on `threads` threads (0 = every core), calling `progress`
    /// with the number of runs done; the rows come back in index order.
    pub fn run(
        &self,
        runs: u64,
        shard: Shard,
        threads: usize,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<Vec<Row>> {
        if runs == 0 {
            bail!("--runs = 0: out of range (allowed: >= 1)");
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .context("starting the worker threads")?;
        let indices: Vec<u64> = shard.indices(runs).collect();
        let done = AtomicU64::new(0);
        // The first failing run stops the campaign (rayon short-circuits the rest).
        let per_run: Vec<Vec<Row>> = pool.install(|| {
            indices
                .par_iter()
                .map(|&i| {
                    let r = self.fly(i);
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1);
                    r
                })
                .collect::<Result<_>>()
        })?;
        Ok(per_run.into_iter().flatten().collect())
    }
}
