//! Continuous invariant checks and per-window statistics of a soak.

use crate::lockstep::Sample;
use hdrhistogram::Histogram;
use serde::Serialize;

/// Run-wide error distributions in µm (1 µm .. 1 km, 3 significant figures): constant memory
/// however long the soak, so the RSS leak check measures the stack, not the monitor.
fn micro_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 1_000_000_000, 3).expect("static histogram bounds are valid")
}

fn record_m(h: &mut Histogram<u64>, metres: f64) {
    h.saturating_record((metres * 1e6).clamp(1.0, 1e9) as u64);
}

fn percentiles_m(h: &Histogram<u64>) -> Percentiles {
    if h.is_empty() {
        return Percentiles::default();
    }
    Percentiles {
        p50: h.value_at_quantile(0.5) as f64 * 1e-6,
        p99: h.value_at_quantile(0.99) as f64 * 1e-6,
        max: h.max() as f64 * 1e-6,
    }
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Violation {
    pub t: f64,
    pub kind: &'static str,
    pub detail: String,
}

#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Percentiles {
    pub fn of(values: &mut [f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        values.sort_by(|a, b| a.total_cmp(b));
        let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
        Self {
            p50: at(0.5),
            p99: at(0.99),
            max: values[values.len() - 1],
        }
    }
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct WindowReport {
    pub index: usize,
    pub t_start: f64,
    pub t_end: f64,
    pub samples: usize,
    /// |position − χ1| of the true position (m) and |ψ − χ1| (rad).
    pub tracking: Percentiles,
    pub yaw_max: f64,
    /// |position estimate − truth| (m).
    pub estimation: Percentiles,
    pub invalid_position_samples: usize,
    pub failsafe_samples: usize,
    pub failsafe_entries_expected: usize,
    pub failsafe_entries_unexpected: usize,
    pub non_finite_samples: usize,
    /// Process resources at the end of the window (None when /proc is not readable).
    pub rss_kib: Option<u64>,
    pub open_fds: Option<u64>,
    pub wall_s: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct OutageCheck {
    pub start: f64,
    pub length: f64,
    /// First sample inside the outage with `position_valid` false.
    pub detected_at: Option<f64>,
    /// The latest the flag may drop: last fix before the outage + timeout (+ one period).
    pub deadline: f64,
    pub detected_in_time: bool,
}

/// What must follow an injected fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Expectation {
    /// The failsafe trigger by this time.
    FailsafeBy(f64),
    NoFailsafe,
    /// Either is fine.
    Allowed,
}

/// Whether an injected fault got its expected reaction in time.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FaultOutcome {
    pub fault: String,
    pub start: f64,
    pub end: f64,
    /// "failsafe within X s" or "no failsafe".
    pub expected: String,
    pub deadline: Option<f64>,
    /// First failsafe trigger at or after the start (within the fault + recovery window).
    pub reacted_at: Option<f64>,
    /// A failsafe is allowed but not required.
    pub allowed: bool,
    pub ok: bool,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FailsafeEntry {
    pub t: f64,
    pub expected: bool,
    pub because: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub scenario: String,
    pub mode: &'static str,
    pub seed: u64,
    pub duration_s: f64,
    pub simulated_s: f64,
    pub cycles: u64,
    pub completed: bool,
    pub windows: usize,
    pub tracking: Percentiles,
    pub yaw_max: f64,
    pub estimation: Percentiles,
    pub non_finite_samples: u64,
    pub failsafe_entries: Vec<FailsafeEntry>,
    pub unexpected_failsafes: usize,
    pub outages: Vec<OutageCheck>,
    pub faults: Vec<FaultOutcome>,
    pub violations: Vec<Violation>,
    /// Violations beyond the first 1 000 are counted, not kept.
    pub violations_total: u64,
    pub rss_kib_first_window: Option<u64>,
    pub rss_kib_last_window: Option<u64>,
    pub rss_growth_kib_after_warmup: Option<i64>,
    pub open_fds_first_window: Option<u64>,
    pub open_fds_last_window: Option<u64>,
    pub wall_time_s: f64,
}

const MAX_KEPT_VIOLATIONS: usize = 1000;

pub struct SoakMonitor {
    window_s: f64,
    error_bound: f64,
    expected: Vec<(f64, f64, String)>,
    window_start: f64,
    index: usize,
    track: Vec<f64>,
    est: Vec<f64>,
    yaw_max: f64,
    w_invalid: usize,
    w_failsafe: usize,
    w_entries: (usize, usize),
    w_nan: usize,
    all_track: Histogram<u64>,
    all_est: Histogram<u64>,
    all_yaw_max: f64,
    in_failsafe: bool,
    entries: Vec<FailsafeEntry>,
    outages: Vec<OutageCheck>,
    faults: Vec<FaultOutcome>,
    violations: Vec<Violation>,
    violations_total: u64,
    nan_total: u64,
    cycles: u64,
    last_t: f64,
    first_rss: Option<u64>,
    last_rss: Option<u64>,
    first_fds: Option<u64>,
    last_fds: Option<u64>,
    windows: usize,
}

impl SoakMonitor {
    /// `expected`: windows (start, end, why) in which failsafes are expected; `outages`:
    /// (start, length) that must each be detected within `timeout` of the last fix.
    pub fn new(
        window_s: f64,
        error_bound: f64,
        expected: Vec<(f64, f64, String)>,
        outages: &[(f64, f64)],
    ) -> Self {
        Self {
            window_s,
            error_bound,
            expected,
            window_start: 0.0,
            index: 0,
            track: Vec::new(),
            est: Vec::new(),
            yaw_max: 0.0,
            w_invalid: 0,
            w_failsafe: 0,
            w_entries: (0, 0),
            w_nan: 0,
            all_track: micro_histogram(),
            all_est: micro_histogram(),
            all_yaw_max: 0.0,
            in_failsafe: false,
            entries: Vec::new(),
            outages: outages
                .iter()
                .map(|(a, l)| OutageCheck {
                    start: *a,
                    length: *l,
                    detected_at: None,
                    deadline: f64::INFINITY,
                    detected_in_time: false,
                })
                .collect(),
            faults: Vec::new(),
            violations: Vec::new(),
            violations_total: 0,
            nan_total: 0,
            cycles: 0,
            last_t: 0.0,
            first_rss: None,
            last_rss: None,
            first_fds: None,
            last_fds: None,
            windows: 0,
        }
    }

    fn expected_at(&self, t: f64) -> Option<&str> {
        self.expected
            .iter()
            .find(|(a, b, _)| t >= *a && t < *b)
            .map(|(_, _, why)| why.as_str())
    }

    /// Registers an injected fault and its expected reaction (`Some(deadline)` = a failsafe
    /// trigger by then, `None` = no failsafe while it lasts).
    pub fn expect_fault(&mut self, fault: String, start: f64, end: f64, what: Expectation) {
        let deadline = match what {
            Expectation::FailsafeBy(d) => Some(d),
            _ => None,
        };
        self.faults.push(FaultOutcome {
            expected: match what {
                Expectation::FailsafeBy(d) => format!("failsafe within {:.3} s", d - start),
                Expectation::NoFailsafe => "no failsafe".into(),
                Expectation::Allowed => "failsafe allowed, not required".into(),
            },
            fault,
            start,
            end,
            deadline,
            allowed: what == Expectation::Allowed,
            reacted_at: None,
            // A no-failsafe (or allowed) expectation holds until contradicted.
            ok: deadline.is_none(),
        });
    }

    /// The run was stopped because the vehicle was lost (state non-finite or far from its
    /// reference, or a commanded force no rotor could produce): a violation.
    pub fn diverged(&mut self, t: f64) {
        self.violate(
            t,
            "diverged",
            "the vehicle was lost (state or command out of any sane range); the soak stopped"
                .into(),
        );
    }

    /// Adds a window in which failsafes are expected (the real-time soak adds them as it
    /// sees host stalls and process faults happen).
    pub fn expect_window(&mut self, start: f64, end: f64, why: String) {
        self.expected.push((start, end, why));
    }

    /// Records a violation found outside `observe` (the real-time soak's fault verdicts,
    /// leak checks).
    pub fn record_violation(&mut self, t: f64, kind: &'static str, detail: String) {
        self.violate(t, kind, detail);
    }

    pub fn violations(&self) -> &[Violation] {
        &self.violations
    }

    fn violate(&mut self, t: f64, kind: &'static str, detail: String) {
        self.violations_total += 1;
        if self.violations.len() < MAX_KEPT_VIOLATIONS {
            self.violations.push(Violation { t, kind, detail });
        }
    }

    /// The fix times let each outage compute its detection deadline; call before `observe`.
    pub fn note_fix(&mut self, stamp: f64, timeout: f64, period: f64) {
        for o in &mut self.outages {
            if stamp < o.start {
                o.deadline = stamp + timeout + period;
            }
        }
    }

    /// One control sample. Returns true when a violation was recorded by it.
    pub fn observe(&mut self, s: &Sample) -> bool {
        let before = self.violations_total;
        self.cycles += 1;
        self.last_t = s.t;
        let finite = s
            .state
            .iter()
            .chain(&s.measured)
            .chain(&s.forces)
            .all(|v| v.is_finite());
        let e = s.error();
        let track = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
        let est = s.estimation_error()[0].norm();
        if !finite {
            self.w_nan += 1;
            self.nan_total += 1;
            self.violate(
                s.t,
                "non_finite",
                "a state, estimate or force is NaN/Inf".into(),
            );
        } else {
            self.track.push(track);
            self.est.push(est);
            record_m(&mut self.all_track, track);
            record_m(&mut self.all_est, est);
            self.yaw_max = self.yaw_max.max(e[3].abs());
            self.all_yaw_max = self.all_yaw_max.max(e[3].abs());
        }
        self.w_invalid += (!s.position_valid) as usize;
        self.w_failsafe += s.failsafe_trigger as usize;
        let expected = self.expected_at(s.t).map(str::to_owned);
        if s.failsafe_trigger && !self.in_failsafe {
            let why = expected
                .clone()
                .unwrap_or_else(|| "no fault or outage active".into());
            self.entries.push(FailsafeEntry {
                t: s.t,
                expected: expected.is_some(),
                because: why.clone(),
            });
            if expected.is_some() {
                self.w_entries.0 += 1;
            } else {
                self.w_entries.1 += 1;
                self.violate(s.t, "unexpected_failsafe", why);
            }
        }
        self.in_failsafe = s.failsafe_trigger;
        let mut late = Vec::new();
        for f in &mut self.faults {
            if s.t < f.start {
                continue;
            }
            if s.failsafe_trigger && f.reacted_at.is_none() && s.t < f.end + super::RECOVERY_S {
                f.reacted_at = Some(s.t);
                f.ok = f.allowed
                    || f.deadline.is_some_and(|d| s.t <= d)
                    || (f.deadline.is_none() && expected.is_some());
                // A failsafe another cause explains (a host stall, an outage, another
                // fault's window) is not this fault's.
                if f.deadline.is_none() && !f.allowed && s.t < f.end && expected.is_none() {
                    late.push((
                        f.fault.clone(),
                        "failsafe during a fault that must be absorbed",
                    ));
                }
            }
            if let Some(d) = f.deadline {
                if f.reacted_at.is_none() && s.t > d && s.t - d <= 0.0101 {
                    late.push((f.fault.clone(), "no failsafe by the deadline"));
                }
            }
        }
        for (fault, why) in late {
            self.violate(s.t, "fault_reaction", format!("{fault}: {why}"));
        }
        if finite && track > self.error_bound && expected.is_none() {
            self.violate(
                s.t,
                "tracking",
                format!(
                    "|position − χ1| = {track:.3} m > bound {} m",
                    self.error_bound
                ),
            );
        }
        for o in &mut self.outages {
            if !s.position_valid
                && o.detected_at.is_none()
                && s.t >= o.start
                && s.t < o.start + o.length
            {
                o.detected_at = Some(s.t);
                o.detected_in_time = s.t <= o.deadline;
            }
        }
        let ended: Vec<(f64, f64)> = self
            .outages
            .iter()
            .filter(|o| {
                o.detected_at.is_none()
                    && s.t >= o.start + o.length
                    && s.t - (o.start + o.length) < 1e-9 + 0.01
            })
            .map(|o| (o.start, o.length))
            .collect();
        for (a, l) in ended {
            self.violate(
                s.t,
                "outage_not_detected",
                format!("outage {a}+{l}: position stayed valid"),
            );
        }
        self.violations_total > before
    }

    /// True when the sample at `t` belongs to a new window (call `close_window` first).
    pub fn window_due(&self, t: f64) -> bool {
        t >= self.window_start + self.window_s - 1e-9
    }

    pub fn close_window(
        &mut self,
        rss: Option<u64>,
        fds: Option<u64>,
        wall_s: f64,
    ) -> WindowReport {
        let r = WindowReport {
            index: self.index,
            t_start: self.window_start,
            t_end: self.window_start + self.window_s,
            samples: self.track.len() + self.w_nan,
            tracking: Percentiles::of(&mut self.track),
            yaw_max: self.yaw_max,
            estimation: Percentiles::of(&mut self.est),
            invalid_position_samples: self.w_invalid,
            failsafe_samples: self.w_failsafe,
            failsafe_entries_expected: self.w_entries.0,
            failsafe_entries_unexpected: self.w_entries.1,
            non_finite_samples: self.w_nan,
            rss_kib: rss,
            open_fds: fds,
            wall_s,
        };
        if self.index == 0 {
            self.first_rss = rss;
            self.first_fds = fds;
        }
        self.last_rss = rss;
        self.last_fds = fds;
        self.index += 1;
        self.windows += 1;
        self.window_start += self.window_s;
        self.track.clear();
        self.est.clear();
        self.yaw_max = 0.0;
        self.w_invalid = 0;
        self.w_failsafe = 0;
        self.w_entries = (0, 0);
        self.w_nan = 0;
        r
    }

    pub fn report(
        &self,
        scenario: &str,
        mode: &'static str,
        seed: u64,
        duration_s: f64,
        completed: bool,
        wall_time_s: f64,
    ) -> SoakReport {
        SoakReport {
            scenario: scenario.to_string(),
            mode,
            seed,
            duration_s,
            simulated_s: self.last_t,
            cycles: self.cycles,
            completed,
            windows: self.windows,
            tracking: percentiles_m(&self.all_track),
            yaw_max: self.all_yaw_max,
            estimation: percentiles_m(&self.all_est),
            non_finite_samples: self.nan_total,
            unexpected_failsafes: self.entries.iter().filter(|e| !e.expected).count(),
            failsafe_entries: self.entries.clone(),
            outages: self.outages.clone(),
            faults: self.faults.clone(),
            violations: self.violations.clone(),
            violations_total: self.violations_total,
            rss_kib_first_window: self.first_rss,
            rss_kib_last_window: self.last_rss,
            rss_growth_kib_after_warmup: match (self.first_rss, self.last_rss) {
                (Some(a), Some(b)) => Some(b as i64 - a as i64),
                _ => None,
            },
            open_fds_first_window: self.first_fds,
            open_fds_last_window: self.last_fds,
            wall_time_s,
        }
    }
}
