//! Measurement 2: lockstep throughput. The runner (in `quadctl`, which owns the lockstep
//! simulation) is handed in as a closure; this module only times it, interleaving the
//! controllers run by run (A B A B …), and reduces the runs.

use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What one lockstep run reports back to the timer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockstepOutcome {
    /// Simulated seconds actually run (less than the scenario's if it diverged).
    pub sim_s: f64,
    pub plant_steps: u64,
    pub diverged: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LockstepRun {
    /// Wall time of the whole call: construction, the run and its in-memory record.
    pub wall_s: f64,
    pub sim_s: f64,
    pub plant_steps: u64,
    /// Simulated seconds per wall second.
    pub real_time_factor: f64,
    pub plant_steps_per_s: f64,
    pub diverged: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerThroughput {
    pub controller: String,
    pub runs: Vec<LockstepRun>,
    /// Median run (by wall time) and the extremes.
    pub median_wall_s: f64,
    pub min_wall_s: f64,
    pub max_wall_s: f64,
    pub median_real_time_factor: f64,
    pub median_plant_steps_per_s: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

impl ControllerThroughput {
    pub fn from_runs(controller: &str, runs: Vec<LockstepRun>) -> Self {
        let walls: Vec<f64> = runs.iter().map(|r| r.wall_s).collect();
        let rtf: Vec<f64> = runs.iter().map(|r| r.real_time_factor).collect();
        let sps: Vec<f64> = runs.iter().map(|r| r.plant_steps_per_s).collect();
        Self {
            controller: controller.to_string(),
            median_wall_s: median(walls.clone()),
            min_wall_s: walls.iter().copied().reduce(f64::min).unwrap_or(0.0),
            max_wall_s: walls.iter().copied().reduce(f64::max).unwrap_or(0.0),
            median_real_time_factor: median(rtf),
            median_plant_steps_per_s: median(sps),
            runs,
        }
    }
}

/// Times `runs` calls per controller of `run(index_into_names)`, interleaved.
pub fn measure<E>(
    names: &[&str],
    runs: usize,
    mut run: impl FnMut(usize) -> Result<LockstepOutcome, E>,
) -> Result<Vec<ControllerThroughput>, E> {
    let mut all: Vec<Vec<LockstepRun>> = vec![Vec::new(); names.len()];
    for _ in 0..runs.max(1) {
        for (i, slot) in all.iter_mut().enumerate() {
            let t0 = Instant::now();
            let o = run(i)?;
            // A run far below the clock's resolution still yields finite rates.
            let wall_s = t0.elapsed().as_secs_f64().max(1e-9);
            slot.push(LockstepRun {
                wall_s,
                sim_s: o.sim_s,
                plant_steps: o.plant_steps,
                real_time_factor: o.sim_s / wall_s,
                plant_steps_per_s: o.plant_steps as f64 / wall_s,
                diverged: o.diverged,
            });
        }
    }
    Ok(names
        .iter()
        .zip(all)
        .map(|(n, r)| ControllerThroughput::from_runs(n, r))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaves_and_reduces() {
        let mut order = Vec::new();
        let r = measure::<()>(&["a", "b"], 3, |i| {
            order.push(i);
            Ok(LockstepOutcome {
                sim_s: 80.0,
                plant_steps: 80_000,
                diverged: false,
            })
        })
        .expect("measure");
        assert_eq!(order, vec![0, 1, 0, 1, 0, 1]);
        assert_eq!(r.len(), 2);
        assert_eq!(r[0].runs.len(), 3);
        assert!(r[0].median_real_time_factor.is_finite());
        assert!(r[0].min_wall_s <= r[0].median_wall_s && r[0].median_wall_s <= r[0].max_wall_s);
        assert_eq!(median(vec![3.0, 1.0, 2.0, 4.0]), 2.5);
    }

    #[test]
    fn errors_stop_the_measurement() {
        let r = measure(&["a"], 2, |_| Err::<LockstepOutcome, _>("boom"));
        assert_eq!(r, Err("boom"));
    }
}

/// Measurement 2b: Monte Carlo campaign throughput, the paper mission (truth sensors) with
/// every controller, `runs` runs on every core (`quadctl campaign`, handed in as a closure).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CampaignThroughput {
    pub runs: u64,
    pub controllers: u64,
    pub threads: u64,
    pub wall_s: f64,
    pub runs_per_s: f64,
    /// Wall time 1000 runs would take at this rate (the campaign issue's target: ≤ 60 s).
    pub projected_1000_runs_s: f64,
}

impl CampaignThroughput {
    pub fn new(runs: u64, controllers: u64, threads: u64, wall_s: f64) -> Self {
        let runs_per_s = runs as f64 / wall_s.max(1e-9);
        Self {
            runs,
            controllers,
            threads,
            wall_s,
            runs_per_s,
            projected_1000_runs_s: 1000.0 / runs_per_s.max(1e-12),
        }
    }
}
