//! Time the controller itself did not run (host stalls), so that a stalled machine is not
//! mistaken for a dead sensor.
//!
//! On a VM the host can pause the whole guest for tens to hundreds of milliseconds: producers
//! and controller stop alike, and when the controller — the highest priority — wakes first, its
//! newest input is as old as the stall. That age says nothing about the producers; the time the
//! controller was away is subtracted before judging freshness. A producer that really died
//! stays silent after the controller is back, and its input then ages one period per cycle.

/// Stalls remembered: more than this many since an input's stamp undercount its credit, which
/// errs towards declaring the input stale.
const STALLS: usize = 8;

#[derive(Debug, Clone)]
pub struct StallLedger {
    period_ns: u64,
    /// (wake-up that ended the stall, time lost beyond one period), newest at `next − 1`.
    stalls: [(u64, u64); STALLS],
    next: usize,
    prev_woke_ns: Option<u64>,
    total_ns: u64,
}

impl StallLedger {
    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            stalls: [(0, 0); STALLS],
            next: 0,
            prev_woke_ns: None,
            total_ns: 0,
        }
    }

    /// Records a wake-up; a gap to the previous one longer than 1.5 periods is a stall of the
    /// excess over one period.
    pub fn note_wake(&mut self, woke_ns: u64) {
        if let Some(prev) = self.prev_woke_ns {
            let gap = woke_ns.saturating_sub(prev);
            if gap > self.period_ns + self.period_ns / 2 {
                let excess = gap - self.period_ns;
                self.stalls[self.next] = (woke_ns, excess);
                self.next = (self.next + 1) % STALLS;
                self.total_ns = self.total_ns.saturating_add(excess);
            }
        }
        self.prev_woke_ns = Some(woke_ns);
    }

    /// Time the controller was stalled after `stamp_ns` (ns).
    pub fn absent_since(&self, stamp_ns: u64) -> u64 {
        self.stalls
            .iter()
            .filter(|(end, excess)| *excess > 0 && *end > stamp_ns)
            .map(|(end, excess)| (*excess).min(end - stamp_ns))
            .sum()
    }

    /// Sum of every stall so far (ns).
    pub fn total_ns(&self) -> u64 {
        self.total_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn on_time_wake_ups_and_jitter_are_no_stall() {
        let mut l = StallLedger::new(10 * MS);
        for k in 0..100u64 {
            l.note_wake(k * 10 * MS + (k % 3) * MS);
        }
        assert_eq!(l.total_ns(), 0);
        assert_eq!(l.absent_since(0), 0);
    }

    #[test]
    fn a_stall_credits_only_the_time_after_the_stamp() {
        let mut l = StallLedger::new(10 * MS);
        l.note_wake(490 * MS);
        // Woke 99 ms late, the monitor skipped to the current boundary.
        l.note_wake(599 * MS);
        assert_eq!(l.total_ns(), 99 * MS);
        // An input stamped before the stall: the whole stall is credited.
        assert_eq!(l.absent_since(480 * MS), 99 * MS);
        // One stamped during it: only the part after its stamp.
        assert_eq!(l.absent_since(580 * MS), 19 * MS);
        // One from after it: nothing.
        assert_eq!(l.absent_since(600 * MS), 0);
        l.note_wake(609 * MS);
        assert_eq!(l.total_ns(), 99 * MS);
    }

    #[test]
    fn old_stalls_fall_out_and_undercount() {
        let mut l = StallLedger::new(10 * MS);
        let mut t = 0;
        l.note_wake(t);
        for _ in 0..(STALLS + 2) {
            t += 30 * MS;
            l.note_wake(t);
        }
        assert_eq!(l.total_ns(), (STALLS as u64 + 2) * 20 * MS);
        assert_eq!(l.absent_since(0), STALLS as u64 * 20 * MS);
    }
}
