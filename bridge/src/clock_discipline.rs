//! Steering the plant side's run clock onto the controller's rate (issue 15).
//!
//! The controller's cycle boundaries are t0 + k·period on its own crystal, and it maps the
//! plant's stamps with the one offset it joined with. The plant paces its boundaries on *its*
//! crystal, so at a rate difference r its samples arrive r·T later (or earlier) against the
//! controller's boundaries after T seconds: 10 ppm eats the 2.5 ms between a sample's arrival
//! and its deadline in about 250 s. The flight side is the device under test and keeps its
//! clock; the plant side, a simulator, follows it: its run clock is host − D, with D steered so
//! that the offset from the controller's clock to the run clock stays what it was when the
//! discipline started. Then the plant's boundaries, stamps and stale checks all keep the
//! controller's rate.
//!
//! The loop: each clock exchange gives the offset θ (controller − plant host) the
//! [`crate::clock_sync::ClockSync`] filter estimates; the target is D* = θ_ref − θ, and D is a
//! line whose rate is set by a critically damped PI law on the error D* − D (time constant
//! [`DisciplineConfig::tau_s`]). It follows a constant rate difference with no lasting error,
//! averages the estimate's wander (tens of µs), and never steps: each update re-anchors the
//! line where the old one was, so the run clock stays continuous and monotonic (|rate| is
//! clamped to [`DisciplineConfig::max_rate_ppm`]). No clock is read here.

use msgs::RunOffset;
use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisciplineConfig {
    /// The PI law's time constant (s): both poles at −1/(2τ).
    pub tau_s: f64,
    /// Largest |dD/dh| (ppm).
    pub max_rate_ppm: f64,
}

impl Default for DisciplineConfig {
    fn default() -> Self {
        Self {
            tau_s: 2.0,
            max_rate_ppm: 500.0,
        }
    }
}

/// What the discipline has done, for the bridge's report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DisciplineStatus {
    /// The run clocks' offset held (θ + D, ns): where the discipline started, until the other
    /// side says which offset it maps with ([`ClockDiscipline::retarget`]).
    pub reference_offset_ns: f64,
    /// D now (ns) and its rate (ppm).
    pub correction_ns: f64,
    pub rate_ppm: f64,
    /// The mean rate since the start (ppm): the rate difference of the two clocks the
    /// discipline found, plus any slew onto a new reference (the momentary `rate_ppm` also
    /// carries the law's correction).
    pub mean_rate_ppm: f64,
    /// The mean rate after the first [`SETTLE_NS`] (ppm; 0 before): the rate difference
    /// alone once the start's transients are over.
    pub settled_rate_ppm: f64,
    /// The error D* − D at the newest update (ns).
    pub error_ns: f64,
    /// Largest |error| after the first [`SETTLE_NS`] (ns).
    pub max_error_after_settle_ns: f64,
    pub updates: u64,
}

/// Updates after this much host time since the start count towards `max_error_after_settle_ns`.
pub const SETTLE_NS: u64 = 20_000_000_000;

#[derive(Debug, Clone)]
pub struct ClockDiscipline {
    cfg: DisciplineConfig,
    reference: f64,
    started_ns: u64,
    started_d_ns: i64,
    line: RunOffset,
    /// Integral part of the rate (ppb).
    integral_ppb: f64,
    last_ns: u64,
    /// (host ns, D) at the first update past [`SETTLE_NS`].
    settled_at: Option<(u64, i64)>,
    status: DisciplineStatus,
}

impl ClockDiscipline {
    /// Starts at host time `host_ns` with the offset estimate `offset_ns` as the reference:
    /// D = 0 there (the run clock is the host clock at that instant).
    pub fn start(cfg: DisciplineConfig, host_ns: u64, offset_ns: f64) -> Self {
        Self::resume(cfg, host_ns, offset_ns, RunOffset::default())
    }

    /// Starts from the line `line` in force (a restarted bridge continues its predecessor's),
    /// at its rate, holding the run clocks' offset `offset_ns` + D(`host_ns`).
    pub fn resume(cfg: DisciplineConfig, host_ns: u64, offset_ns: f64, line: RunOffset) -> Self {
        let d_now = line.at(host_ns);
        let line = RunOffset {
            anchor_host_ns: host_ns.max(1),
            offset_ns: d_now,
            rate_ppb: line.rate_ppb,
        };
        let reference = offset_ns + d_now as f64;
        Self {
            cfg,
            reference,
            started_ns: host_ns,
            started_d_ns: d_now,
            line,
            integral_ppb: line.rate_ppb as f64,
            last_ns: host_ns,
            settled_at: None,
            status: DisciplineStatus {
                reference_offset_ns: reference,
                correction_ns: d_now as f64,
                rate_ppm: 0.0,
                mean_rate_ppm: 0.0,
                settled_rate_ppm: 0.0,
                error_ns: 0.0,
                max_error_after_settle_ns: 0.0,
                updates: 0,
            },
        }
    }

    /// The offset estimate at host time `host_ns` (θ, ns): returns the new line for D.
    pub fn update(&mut self, host_ns: u64, offset_ns: f64) -> RunOffset {
        let dt = host_ns.saturating_sub(self.last_ns) as f64 * 1e-9;
        if dt <= 0.0 {
            return self.line;
        }
        self.last_ns = host_ns;
        let d_now = self.line.at(host_ns);
        let error = (self.reference - offset_ns) - d_now as f64;
        let tau = self.cfg.tau_s;
        // s² + s/τ + 1/(4τ²): kp = 1/τ, ki = 1/(4τ²). An error of e ns asks e/τ ns per s,
        // and 1 ns/s is 1 ppb.
        let kp = 1.0 / tau;
        let ki = 1.0 / (4.0 * tau * tau);
        let max_ppb = self.cfg.max_rate_ppm * 1e3;
        let candidate_integral = self.integral_ppb + ki * error * dt;
        let mut rate = kp * error + candidate_integral;
        if rate.abs() <= max_ppb {
            // Integrate only while the rate is not clamped (no wind-up).
            self.integral_ppb = candidate_integral;
        } else {
            rate = rate.clamp(-max_ppb, max_ppb);
        }
        self.line = RunOffset {
            anchor_host_ns: host_ns,
            offset_ns: d_now,
            rate_ppb: rate.round() as i64,
        };
        let s = &mut self.status;
        s.correction_ns = d_now as f64;
        s.rate_ppm = rate * 1e-3;
        s.error_ns = error;
        s.updates += 1;
        let span = host_ns.saturating_sub(self.started_ns);
        if span > 0 {
            s.mean_rate_ppm = (d_now - self.started_d_ns) as f64 / span as f64 * 1e6;
        }
        if span >= SETTLE_NS {
            s.max_error_after_settle_ns = s.max_error_after_settle_ns.max(error.abs());
            let (h0, d0) = *self.settled_at.get_or_insert((host_ns, d_now));
            if host_ns > h0 {
                s.settled_rate_ppm = (d_now - d0) as f64 / (host_ns - h0) as f64 * 1e6;
            }
        }
        self.line
    }

    /// Holds the run clocks' offset at `reference` from now on (the offset the other side
    /// maps this side's stamps with, once it is known): the line stays continuous and the
    /// law slews onto the new reference at its own rate, within the clamp.
    pub fn retarget(&mut self, reference: f64) {
        self.reference = reference;
        self.status.reference_offset_ns = reference;
    }

    pub fn line(&self) -> RunOffset {
        self.line
    }

    pub fn reference_offset_ns(&self) -> f64 {
        self.reference
    }

    pub fn status(&self) -> DisciplineStatus {
        self.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Lcg;

    /// Runs the discipline for `secs` at 10 Hz against a peer whose clock runs `drift_ppm`
    /// fast, with the estimate off by up to ±`noise_ns`; returns (time s, run-clock offset
    /// error ns) per update, where the error is how far the peer-to-run-clock offset has moved
    /// from the reference.
    fn fly(drift_ppm: f64, noise_ns: f64, secs: f64) -> Vec<(f64, f64)> {
        let start = 1_000_000_000_000u64;
        let theta0 = 7.0e9;
        let theta = |h: u64| theta0 + drift_ppm * 1e-6 * (h - start) as f64;
        let mut rng = Lcg(7);
        let mut d = ClockDiscipline::start(DisciplineConfig::default(), start, theta(start));
        let mut out = Vec::new();
        let mut prev: Option<RunOffset> = None;
        for i in 1..=(secs * 10.0) as u64 {
            let h = start + i * 100_000_000;
            let est = theta(h) + noise_ns * (2.0 * rng.next() - 1.0);
            let line = d.update(h, est);
            // Continuity: the new line starts where the old one was.
            if let Some(p) = prev {
                assert!((p.at(h) - line.at(h)).abs() <= 1, "a step at {i}");
            }
            prev = Some(line);
            // peer − run = θ(h) + D(h): the reference is θ0.
            let err = theta(h) + line.at(h) as f64 - theta0;
            out.push((i as f64 * 0.1, err));
        }
        out
    }

    #[test]
    fn a_constant_rate_difference_is_followed_with_no_lasting_error() {
        for drift in [100.0, -50.0, 10.0] {
            let run = fly(drift, 0.0, 120.0);
            let late = run.iter().filter(|(t, _)| *t >= 60.0);
            let worst = late.map(|(_, e)| e.abs()).fold(0.0, f64::max);
            // Without it the offset would have moved drift·60 s (6 ms at 100 ppm).
            eprintln!("{drift} ppm: worst error after 60 s {worst:.1} ns");
            assert!(worst < 1_000.0, "{drift} ppm: {worst} ns");
            let early = run.iter().map(|(_, e)| e.abs()).fold(0.0, f64::max);
            // The transient is bounded by a few τ of the drift (2 s · 100 ppm = 200 µs).
            assert!(early < drift.abs() * 1e-6 * 4.0 * 2.0e9, "{drift}: {early}");
        }
    }

    #[test]
    fn the_estimates_wander_is_averaged_not_followed() {
        let run = fly(20.0, 50_000.0, 120.0);
        let worst = run
            .iter()
            .filter(|(t, _)| *t >= 30.0)
            .map(|(_, e)| e.abs())
            .fold(0.0, f64::max);
        eprintln!("±50 µs wander: worst run-clock error after 30 s {worst:.0} ns");
        assert!(worst < 25_000.0, "{worst} ns");
    }

    #[test]
    fn a_new_reference_is_slewed_onto_without_a_step() {
        // Steering since 3 s before the other side's join fixed its mapping 300 µs away (100
        // ppm for 3 s): the run clocks' offset must move there and stay.
        let start = 1_000_000_000_000u64;
        let (theta0, drift) = (7.0e9, 100.0e-6);
        let theta = |h: u64| theta0 + drift * (h - start) as f64;
        let mut d = ClockDiscipline::start(DisciplineConfig::default(), start, theta(start));
        let target = theta0 + 300_000.0;
        let mut prev = d.line();
        let mut worst_late = 0.0f64;
        for i in 1..=1200u64 {
            let h = start + i * 100_000_000;
            if i == 30 {
                d.retarget(target);
                assert_eq!(d.reference_offset_ns(), target);
            }
            let line = d.update(h, theta(h));
            assert!((prev.at(h) - line.at(h)).abs() <= 1, "a step at {i}");
            assert!(line.rate_ppb.abs() <= 500_000, "{line:?}");
            prev = line;
            if i >= 600 {
                worst_late = worst_late.max((theta(h) + line.at(h) as f64 - target).abs());
            }
        }
        assert!(
            worst_late < 1_000.0,
            "{worst_late} ns off the new reference"
        );
        assert_eq!(d.status().reference_offset_ns, target);
        // D follows −θ: −100 ppm once settled; the 300 µs slew up is in the mean since the
        // start (−97.5 ppm over 120 s), not in the settled rate.
        let st = d.status();
        assert!(st.mean_rate_ppm > -99.0, "{st:?}");
        assert!((st.settled_rate_ppm + 100.0).abs() < 0.5, "{st:?}");
    }

    #[test]
    fn a_restart_continues_the_line_in_force() {
        let h0 = 9_000_000_000u64;
        let before = RunOffset {
            anchor_host_ns: 1_000_000_000,
            offset_ns: 400_000,
            rate_ppb: 100_000,
        };
        // The host offset has moved by the drift since: θ + D is what was held.
        let d_now = before.at(h0);
        let theta = 7.0e9 - d_now as f64;
        let mut d = ClockDiscipline::resume(DisciplineConfig::default(), h0, theta, before);
        assert_eq!(d.line().at(h0), d_now, "no step at the restart");
        assert_eq!(d.reference_offset_ns(), 7.0e9);
        // Following the same drift, the rate stays where it was.
        let line = d.update(h0 + 100_000_000, theta - 0.1e9 * 1e-4);
        assert!((line.rate_ppb - 100_000).abs() < 2_000, "{line:?}");
    }

    #[test]
    fn a_jump_in_the_estimate_is_slewed_at_the_rate_limit_never_stepped() {
        let start = 5_000_000_000u64;
        let mut d = ClockDiscipline::start(DisciplineConfig::default(), start, 0.0);
        let mut prev = d.line();
        for i in 1..=100u64 {
            let h = start + i * 100_000_000;
            // A 50 ms jump (a bad estimate, or a peer's clock stepped).
            let line = d.update(h, -50.0e6);
            assert!(line.rate_ppb.abs() <= 500_000, "{line:?}");
            assert!((prev.at(h) - line.at(h)).abs() <= 1);
            prev = line;
        }
        // 10 s at most 500 ppm: at most 5 ms of the 50 ms.
        assert!(prev.at(start + 10_000_000_000) <= 5_000_001, "{prev:?}");
    }
}
