//! Per-cycle deadline accounting with pre-sized HDR histograms.
//!
//! `record` runs inside the loop: it only adds to counters and histogram buckets that were
//! allocated and touched in `new`, so it never allocates or faults a page in. Percentiles are
//! computed outside the loop by `snapshot`.

use crate::config::RtError;
use crate::timer::Wake;
use hdrhistogram::Histogram;
use quad_config::ConfigError;
use serde::{Deserialize, Serialize};

/// Histogram range: 1 ns .. 60 s at 3 significant figures (about 200 KiB each). Longer values
/// are clamped to 60 s, which is already far beyond any failsafe reaction.
pub const HIST_LOW_NS: u64 = 1;
pub const HIST_HIGH_NS: u64 = 60_000_000_000;
pub const HIST_SIGFIG: u8 = 3;

/// What to do when misses keep coming.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum EscalationAction {
    /// Report and go on (benches, soak runs).
    Warn,
    /// The caller must switch to its failsafe (controller: failsafe descent).
    Failsafe,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorConfig {
    pub period_ns: u64,
    /// Deadline as a share of the period, measured from the scheduled start (0 < f <= 1).
    pub deadline_fraction: f64,
    /// Consecutive misses that trigger `escalation` (>= 1).
    pub escalate_after: u32,
    pub escalation: EscalationAction,
}

impl MonitorConfig {
    /// Deadline at half the period, escalate to failsafe after 3 consecutive misses.
    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            deadline_fraction: 0.5,
            escalate_after: 3,
            escalation: EscalationAction::Failsafe,
        }
    }

    pub fn validate(&self) -> Result<(), RtError> {
        if self.period_ns == 0 || self.period_ns > HIST_HIGH_NS {
            return Err(ConfigError::new(
                "rt.period_ns",
                self.period_ns,
                "out of range",
                format!("1..={HIST_HIGH_NS}"),
            )
            .into());
        }
        let f = self.deadline_fraction;
        if !(f.is_finite() && f > 0.0 && f <= 1.0) {
            return Err(ConfigError::new(
                "rt.deadline_fraction",
                f,
                "out of range",
                "0 < value <= 1",
            )
            .into());
        }
        if self.escalate_after == 0 {
            return Err(ConfigError::new(
                "rt.escalate_after",
                self.escalate_after,
                "out of range",
                format!("1..={}", u32::MAX),
            )
            .into());
        }
        Ok(())
    }

    /// Deadline in ns after the scheduled start (at least 1 ns).
    pub fn deadline_ns(&self) -> u64 {
        ((self.period_ns as f64 * self.deadline_fraction) as u64).max(1)
    }
}

/// The monitor's judgement of one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleVerdict {
    /// Lateness + execution (from the scheduled start to the end of the work).
    pub response_ns: u64,
    /// Response past the deadline.
    pub missed: bool,
    /// Response past the next period boundary (the next cycle is late because of this one).
    pub overrun: bool,
    /// Length of the current miss streak, this cycle included (0 if it met its deadline).
    pub consecutive_misses: u32,
    /// Set once per streak, on the cycle where the streak reaches `escalate_after`.
    pub escalation: Option<EscalationAction>,
}

/// Counters only: `Copy`, cheap, safe to read inside the loop (e.g. for a health message).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct MonitorCounters {
    pub cycles: u64,
    pub misses: u64,
    pub overruns: u64,
    pub skipped_periods: u64,
    pub escalations: u64,
    pub consecutive_misses: u32,
    pub max_consecutive_misses: u32,
}

/// Percentiles of one histogram, in ns; all 0 when empty.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct HistogramSummary {
    pub count: u64,
    pub min_ns: u64,
    pub p50_ns: u64,
    pub p90_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
}

impl HistogramSummary {
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            min_ns: h.min(),
            p50_ns: h.value_at_quantile(0.50),
            p90_ns: h.value_at_quantile(0.90),
            p99_ns: h.value_at_quantile(0.99),
            p999_ns: h.value_at_quantile(0.999),
            max_ns: h.max(),
        }
    }
}

/// Everything the monitor knows, for reports (serde).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MonitorReport {
    pub period_ns: u64,
    pub deadline_ns: u64,
    pub escalate_after: u32,
    pub escalation: EscalationAction,
    pub counters: MonitorCounters,
    /// Wake-up lateness (actual − scheduled).
    pub lateness: HistogramSummary,
    /// Execution time of the cycle body (wake to end of work).
    pub exec: HistogramSummary,
    /// Age of the newest input sample used, at the start of the work (end-to-end latency).
    pub input_age: HistogramSummary,
}

#[derive(Debug, Clone)]
pub struct DeadlineMonitor {
    cfg: MonitorConfig,
    deadline_ns: u64,
    lateness: Histogram<u64>,
    exec: Histogram<u64>,
    input_age: Histogram<u64>,
    counters: MonitorCounters,
}

/// A pre-sized latency histogram (1 ns .. 60 s, 3 digits, pages faulted in, no auto-resize):
/// recording into it inside an RT loop neither allocates nor faults.
pub fn latency_histogram() -> Result<Histogram<u64>, RtError> {
    histogram()
}

fn histogram() -> Result<Histogram<u64>, RtError> {
    let mut h =
        Histogram::<u64>::new_with_bounds(HIST_LOW_NS, HIST_HIGH_NS, HIST_SIGFIG).map_err(|e| {
            ConfigError::new(
                "rt.histogram",
                format!("{e:?}"),
                "cannot create",
                "1 ns..60 s",
            )
        })?;
    // The counts vector comes from calloc: untouched zero pages. Writing them now faults them
    // in here instead of on the first sample of each bucket inside the loop.
    h.reset();
    h.auto(false);
    Ok(h)
}

impl DeadlineMonitor {
    pub fn new(cfg: MonitorConfig) -> Result<Self, RtError> {
        cfg.validate()?;
        Ok(Self {
            deadline_ns: cfg.deadline_ns(),
            cfg,
            lateness: histogram()?,
            exec: histogram()?,
            input_age: histogram()?,
            counters: MonitorCounters::default(),
        })
    }

    pub fn config(&self) -> &MonitorConfig {
        &self.cfg
    }

    pub fn deadline_ns(&self) -> u64 {
        self.deadline_ns
    }

    /// Accounts one cycle. Allocation-free: histogram values are clamped to the pre-sized
    /// range (`saturating_record`), counters saturate.
    pub fn record(&mut self, wake: &Wake, exec_ns: u64, input_age_ns: Option<u64>) -> CycleVerdict {
        self.lateness.saturating_record(wake.lateness_ns);
        self.exec.saturating_record(exec_ns);
        if let Some(age) = input_age_ns {
            self.input_age.saturating_record(age);
        }
        let c = &mut self.counters;
        c.cycles = c.cycles.saturating_add(1);
        c.skipped_periods = c.skipped_periods.saturating_add(wake.skipped);
        let response_ns = wake.lateness_ns.saturating_add(exec_ns);
        let missed = response_ns > self.deadline_ns;
        let overrun = response_ns > self.cfg.period_ns;
        let mut escalation = None;
        if missed {
            c.misses = c.misses.saturating_add(1);
            c.consecutive_misses = c.consecutive_misses.saturating_add(1);
            c.max_consecutive_misses = c.max_consecutive_misses.max(c.consecutive_misses);
            if c.consecutive_misses == self.cfg.escalate_after {
                c.escalations = c.escalations.saturating_add(1);
                escalation = Some(self.cfg.escalation);
            }
        } else {
            c.consecutive_misses = 0;
        }
        if overrun {
            c.overruns = c.overruns.saturating_add(1);
        }
        CycleVerdict {
            response_ns,
            missed,
            overrun,
            consecutive_misses: c.consecutive_misses,
            escalation,
        }
    }

    pub fn counters(&self) -> MonitorCounters {
        self.counters
    }

    /// Lateness p50, p99 and max so far (ns). No allocation: a bucket scan, fine at a
    /// health-message rate (about 1 Hz) inside the loop.
    pub fn lateness_p50_p99_max(&self) -> (u64, u64, u64) {
        let h = &self.lateness;
        if h.is_empty() {
            return (0, 0, 0);
        }
        (h.value_at_quantile(0.5), h.value_at_quantile(0.99), h.max())
    }

    pub fn lateness_histogram(&self) -> &Histogram<u64> {
        &self.lateness
    }

    pub fn exec_histogram(&self) -> &Histogram<u64> {
        &self.exec
    }

    pub fn input_age_histogram(&self) -> &Histogram<u64> {
        &self.input_age
    }

    /// Percentiles and counters, outside the loop.
    pub fn snapshot(&self) -> MonitorReport {
        MonitorReport {
            period_ns: self.cfg.period_ns,
            deadline_ns: self.deadline_ns,
            escalate_after: self.cfg.escalate_after,
            escalation: self.cfg.escalation,
            counters: self.counters,
            lateness: HistogramSummary::of(&self.lateness),
            exec: HistogramSummary::of(&self.exec),
            input_age: HistogramSummary::of(&self.input_age),
        }
    }

    /// Alias of [`snapshot`](Self::snapshot), for the end of a run.
    pub fn report(&self) -> MonitorReport {
        self.snapshot()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 10_000_000;

    fn wake(lateness: u64, skipped: u64) -> Wake {
        Wake {
            scheduled_ns: 1_000,
            woke_ns: 1_000 + lateness,
            lateness_ns: lateness,
            skipped,
            index: 0,
        }
    }

    fn monitor(escalate_after: u32) -> DeadlineMonitor {
        DeadlineMonitor::new(MonitorConfig {
            escalate_after,
            ..MonitorConfig::new(P)
        })
        .expect("monitor")
    }

    #[test]
    fn config_is_validated() {
        let bad = |c: MonitorConfig| match c.validate() {
            Err(RtError::Config(e)) => e.field,
            other => panic!("{other:?}"),
        };
        let base = MonitorConfig::new(P);
        assert_eq!(
            bad(MonitorConfig {
                deadline_fraction: 0.0,
                ..base
            }),
            "rt.deadline_fraction"
        );
        assert_eq!(
            bad(MonitorConfig {
                deadline_fraction: f64::NAN,
                ..base
            }),
            "rt.deadline_fraction"
        );
        assert_eq!(
            bad(MonitorConfig {
                escalate_after: 0,
                ..base
            }),
            "rt.escalate_after"
        );
        assert_eq!(bad(MonitorConfig::new(0)), "rt.period_ns");
        assert_eq!(base.deadline_ns(), P / 2);
    }

    #[test]
    fn classifies_miss_and_overrun_from_the_scheduled_start() {
        let mut m = monitor(3);
        // 1 ms late + 3 ms work: meets the 5 ms deadline.
        let v = m.record(&wake(1_000_000, 0), 3_000_000, Some(2_000_000));
        assert!(!v.missed && !v.overrun);
        assert_eq!(v.response_ns, 4_000_000);
        // 3 ms late + 3 ms work: misses the deadline because of lateness alone.
        let v = m.record(&wake(3_000_000, 0), 3_000_000, None);
        assert!(v.missed && !v.overrun);
        // Past the next boundary: miss and overrun.
        let v = m.record(&wake(0, 2), 11_000_000, None);
        assert!(v.missed && v.overrun);
        let c = m.counters();
        assert_eq!(c.cycles, 3);
        assert_eq!(c.misses, 2);
        assert_eq!(c.overruns, 1);
        assert_eq!(c.skipped_periods, 2);
        let r = m.snapshot();
        assert_eq!(r.lateness.count, 3);
        assert_eq!(r.input_age.count, 1);
        assert!(r.exec.max_ns >= 11_000_000);
    }

    #[test]
    fn escalates_once_per_streak() {
        let mut m = monitor(3);
        let miss = wake(6_000_000, 0);
        let ok = wake(0, 0);
        let mut fired = Vec::new();
        for i in 0..6 {
            if m.record(&miss, 0, None).escalation.is_some() {
                fired.push(i);
            }
        }
        assert_eq!(fired, vec![2]);
        assert_eq!(m.counters().consecutive_misses, 6);
        assert_eq!(m.record(&ok, 0, None).consecutive_misses, 0);
        for _ in 0..3 {
            m.record(&miss, 0, None);
        }
        let c = m.counters();
        assert_eq!(c.escalations, 2);
        assert_eq!(c.max_consecutive_misses, 6);
    }

    #[test]
    fn huge_values_are_clamped_not_lost() {
        let mut m = monitor(1);
        let v = m.record(&wake(u64::MAX / 2, 0), u64::MAX / 2, Some(u64::MAX));
        assert!(v.missed && v.overrun);
        assert_eq!(v.escalation, Some(EscalationAction::Failsafe));
        let r = m.snapshot();
        assert_eq!(r.exec.count, 1);
        assert!(r.exec.max_ns >= HIST_HIGH_NS / 2);
        let (p50, p99, max) = m.lateness_p50_p99_max();
        assert!(p50 <= p99 && p99 <= max);
    }
}
