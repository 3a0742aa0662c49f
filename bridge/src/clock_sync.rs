//! The offset between two hosts' CLOCK_MONOTONIC, measured over the link the way NTP does:
//! this host sends its time t1, the peer stamps receipt t2 and reply t3 on its clock, this host
//! stamps the reply's arrival t4. Then
//!
//! - offset θ = ((t2 − t1) + (t3 − t4)) / 2 (peer clock − local clock),
//! - round-trip delay δ = (t4 − t1) − (t3 − t2),
//!
//! and θ is off from the true offset by at most δ/2 (exactly when the two directions' delays
//! differ by δ). Queueing only ever adds delay, so of the last exchanges the one with the
//! smallest δ is the most trustworthy (NTP's clock filter). An older exchange's bound grows
//! with its age at [`AGING_PPM`] (the clocks may drift apart that fast), so a burst of
//! congested exchanges keeps the good one from before it instead of taking the least bad of
//! the burst (on a busy two-core VM over UDP such a burst once moved the offset 2.3 ms), and a
//! fresh good one replaces an old one. Its bound is the uncertainty. Drift (ppm) is the slope
//! of the filtered offsets against local time. No clock is read here.

use serde::Serialize;
use std::collections::VecDeque;

/// One exchange, every stamp in ns (t1, t4 local; t2, t3 the peer's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    pub t1: u64,
    pub t2: u64,
    pub t3: u64,
    pub t4: u64,
}

impl Exchange {
    /// θ (ns, peer − local) and δ (ns); None when the stamps are inconsistent (the reply
    /// arrived before it was sent, or the peer replied before it received).
    pub fn offset_delay(&self) -> Option<(f64, f64)> {
        let (t1, t2, t3, t4) = (
            self.t1 as f64,
            self.t2 as f64,
            self.t3 as f64,
            self.t4 as f64,
        );
        let delay = (t4 - t1) - (t3 - t2);
        if self.t4 < self.t1 || self.t3 < self.t2 || delay < 0.0 {
            return None;
        }
        Some((((t2 - t1) + (t3 - t4)) / 2.0, delay))
    }
}

/// What the estimator says now.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OffsetEstimate {
    /// Peer clock − local clock (ns): a peer stamp s is local time s − offset.
    pub offset_ns: f64,
    /// Half the round-trip delay of the exchange it came from (ns): the offset's error bound.
    pub uncertainty_ns: f64,
    /// Peer clock rate − local rate (parts per million), once enough exchanges span time.
    pub drift_ppm: Option<f64>,
    /// Local time of the exchange the offset came from (ns).
    pub at_ns: u64,
    pub exchanges: u64,
    /// Exchanges refused as inconsistent.
    pub refused: u64,
}

impl OffsetEstimate {
    /// The offset at local time `now_ns`, carried forward with the drift.
    pub fn offset_at(&self, now_ns: u64) -> f64 {
        let dt = now_ns as f64 - self.at_ns as f64;
        self.offset_ns + self.drift_ppm.unwrap_or(0.0) * 1e-6 * dt
    }

    /// A peer stamp on the local clock (ns).
    pub fn to_local(&self, peer_ns: u64, now_ns: u64) -> f64 {
        peer_ns as f64 - self.offset_at(now_ns)
    }

    /// Age at local time `now_ns` of a sample the peer stamped `peer_ns` (ns), and the bound
    /// on its error.
    pub fn age(&self, peer_ns: u64, now_ns: u64) -> (f64, f64) {
        (
            now_ns as f64 - self.to_local(peer_ns, now_ns),
            self.uncertainty_ns,
        )
    }
}

/// The minimum-delay filter over the last `window` exchanges, and the drift over the
/// filtered offsets of the last `drift_window` windows.
#[derive(Debug, Clone)]
pub struct ClockSync {
    window: usize,
    recent: VecDeque<(u64, f64, f64)>,
    /// (local time, filtered offset) history for the drift fit.
    history: VecDeque<(u64, f64)>,
    drift_window: usize,
    exchanges: u64,
    refused: u64,
}

/// How fast an exchange's bound grows with its age (parts per million): two free-running
/// crystal clocks stay well within this of each other.
pub const AGING_PPM: f64 = 50.0;

/// Local time (ns) the drift fit needs to span before it is reported.
const DRIFT_MIN_SPAN_NS: u64 = 10_000_000_000;

impl ClockSync {
    /// `window`: exchanges the filter looks at (NTP uses 8); at least 1.
    pub fn new(window: usize) -> Self {
        Self {
            window: window.max(1),
            recent: VecDeque::new(),
            history: VecDeque::new(),
            drift_window: 64,
            exchanges: 0,
            refused: 0,
        }
    }

    pub fn add(&mut self, e: Exchange) {
        let Some((offset, delay)) = e.offset_delay() else {
            self.refused += 1;
            return;
        };
        self.exchanges += 1;
        if self.recent.len() == self.window {
            self.recent.pop_front();
        }
        self.recent.push_back((e.t4, offset, delay));
        if let Some((at, off, _)) = self.best() {
            if self.history.back().map(|h| h.0) != Some(at) {
                if self.history.len() == self.drift_window {
                    self.history.pop_front();
                }
                self.history.push_back((at, off));
            }
        }
    }

    /// The exchange with the smallest bound now (δ/2 plus its aging), as (t4, offset, bound).
    fn best(&self) -> Option<(u64, f64, f64)> {
        let now = self.recent.back()?.0;
        self.recent
            .iter()
            .map(|&(t4, off, delay)| {
                let age = now.saturating_sub(t4) as f64;
                (t4, off, delay / 2.0 + age * AGING_PPM * 1e-6)
            })
            .min_by(|a, b| a.2.total_cmp(&b.2))
    }

    /// Least-squares slope of the filtered offsets (ppm), over at least 10 s of local time.
    fn drift_ppm(&self) -> Option<f64> {
        let (first, last) = (self.history.front()?, self.history.back()?);
        if last.0.saturating_sub(first.0) < DRIFT_MIN_SPAN_NS || self.history.len() < 3 {
            return None;
        }
        let n = self.history.len() as f64;
        let t0 = first.0 as f64;
        let (mut st, mut so, mut stt, mut sto) = (0.0, 0.0, 0.0, 0.0);
        for &(t, o) in &self.history {
            let t = t as f64 - t0;
            st += t;
            so += o;
            stt += t * t;
            sto += t * o;
        }
        let den = n * stt - st * st;
        (den > 0.0).then(|| (n * sto - st * so) / den * 1e6)
    }

    pub fn estimate(&self) -> Option<OffsetEstimate> {
        let (at, offset, bound) = self.best()?;
        Some(OffsetEstimate {
            offset_ns: offset,
            uncertainty_ns: bound,
            drift_ppm: self.drift_ppm(),
            at_ns: at,
            exchanges: self.exchanges,
            refused: self.refused,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Lcg;

    /// Exchanges once per `every_ns` against a peer whose clock is `offset_ns` ahead and runs
    /// `drift_ppm` fast; each direction takes `base_ns` plus an exponential queueing delay of
    /// mean `queue_ns` (the asymmetry that skews any single exchange).
    fn simulate(
        offset_ns: f64,
        drift_ppm: f64,
        base_ns: f64,
        queue_ns: f64,
        every_ns: u64,
        n: usize,
    ) -> (ClockSync, f64) {
        let mut rng = Lcg(7);
        // The window quad-bridge uses.
        let mut sync = ClockSync::new(64);
        let peer = |local: f64| local + offset_ns + drift_ppm * 1e-6 * local;
        // Late enough that the peer clock (offset negative) is positive too.
        let mut t = 20e9;
        for _ in 0..n {
            let up = base_ns - queue_ns * (1.0 - rng.next()).ln();
            let down = base_ns - queue_ns * (1.0 - rng.next()).ln();
            let turn = 20_000.0 * rng.next();
            let t1 = t;
            let t2 = peer(t1 + up);
            let t3 = t2 + turn;
            let t4 = t1 + up + turn + down;
            sync.add(Exchange {
                t1: t1 as u64,
                t2: t2 as u64,
                t3: t3 as u64,
                t4: t4 as u64,
            });
            t += every_ns as f64;
        }
        (sync, peer(t) - t)
    }

    #[test]
    fn the_offset_is_found_within_its_uncertainty_despite_queueing() {
        // 5 s apart, a LAN's 150 µs each way, queueing of 300 µs mean (often much more).
        let (sync, truth_now) = simulate(5e9, 0.0, 150e3, 300e3, 100_000_000, 200);
        let e = sync.estimate().expect("estimate");
        let err = (e.offset_ns - truth_now).abs();
        eprintln!(
            "offset error {err:.0} ns, uncertainty ±{:.0} ns",
            e.uncertainty_ns
        );
        assert!(
            err <= e.uncertainty_ns,
            "{err} ns > ±{} ns",
            e.uncertainty_ns
        );
        assert!(err < 100e3, "{err} ns");
        assert_eq!((e.exchanges, e.refused), (200, 0));
    }

    #[test]
    fn a_burst_of_congested_exchanges_keeps_the_good_estimate() {
        // 40 clean exchanges (100 µs each way), then 8 whose outbound leg queued 3-5 ms: the
        // least bad of those alone would be ~1.5 ms off.
        let mut sync = ClockSync::new(64);
        let offset = 2e9;
        let mut t = 10e9;
        let add = |sync: &mut ClockSync, up: f64, down: f64, t: f64| {
            sync.add(Exchange {
                t1: t as u64,
                t2: (t + up + offset) as u64,
                t3: (t + up + offset) as u64,
                t4: (t + up + down) as u64,
            })
        };
        for _ in 0..40 {
            add(&mut sync, 100e3, 100e3, t);
            t += 100e6;
        }
        for i in 0..8 {
            add(&mut sync, 3e6 + 250e3 * i as f64, 100e3, t);
            t += 100e6;
        }
        let e = sync.estimate().expect("estimate");
        assert!((e.offset_ns - offset).abs() < 1e3, "{e:?}");
        assert!(e.uncertainty_ns < 200e3, "aged 0.8 s at 50 ppm: {e:?}");
        // The window alone (the newest 8) would have taken the burst.
        let mut narrow = ClockSync::new(8);
        let mut t = 10e9;
        for i in 0..48 {
            let up = if i < 40 {
                100e3
            } else {
                3e6 + 250e3 * (i - 40) as f64
            };
            add(&mut narrow, up, 100e3, t);
            t += 100e6;
        }
        let n = narrow.estimate().expect("estimate");
        assert!((n.offset_ns - offset).abs() > 1e6, "{n:?}");
        assert!(
            (n.offset_ns - offset).abs() <= n.uncertainty_ns,
            "still within its bound"
        );
    }

    #[test]
    fn drift_is_measured_and_carried_forward() {
        // A peer 25 ppm fast, exchanges at 2 Hz for 60 s.
        let (sync, _) = simulate(-3e9, 25.0, 100e3, 50e3, 500_000_000, 120);
        let e = sync.estimate().expect("estimate");
        let d = e.drift_ppm.expect("drift after 60 s");
        eprintln!("drift {d:.2} ppm (true 25)");
        assert!((d - 25.0).abs() < 3.0, "{d} ppm");
        // 10 s later the carried-forward offset is still within its bound plus the drift fit's.
        let later = e.at_ns + 10_000_000_000;
        let truth = -3e9 + 25e-6 * later as f64;
        assert!((e.offset_at(later) - truth).abs() < e.uncertainty_ns + 30e3);
    }

    #[test]
    fn inconsistent_exchanges_are_refused_and_age_uses_the_offset() {
        let mut sync = ClockSync::new(4);
        sync.add(Exchange {
            t1: 10,
            t2: 5,
            t3: 4,
            t4: 20,
        });
        sync.add(Exchange {
            t1: 10,
            t2: 5,
            t3: 6,
            t4: 9,
        });
        assert!(sync.estimate().is_none());
        // Peer 1000 ns ahead, 100 ns each way, no turnaround.
        sync.add(Exchange {
            t1: 10_000,
            t2: 11_100,
            t3: 11_100,
            t4: 10_200,
        });
        let e = sync.estimate().expect("estimate");
        assert_eq!(
            (e.offset_ns, e.uncertainty_ns, e.refused),
            (1000.0, 100.0, 2)
        );
        // A sample the peer stamped 11_000 is local 10_000: at local 10_500 it is 500 ns old.
        assert_eq!(e.age(11_000, 10_500), (500.0, 100.0));
    }
}
