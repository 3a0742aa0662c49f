//! Time the controller itself did not run (host stalls), so that a stalled machine is not
//! mistaken for a dead sensor.
//!
//! On a VM the host can pause the whole guest for tens to hundreds of milliseconds: producers
//! and controller stop alike, and when the controller — the highest priority — wakes first, its
//! newest input is as old as the stall. That age says nothing about the producers; the time the
//! controller was away is subtracted before judging freshness. A producer that really died
//! stays silent after the controller is back, and its input then ages one period per cycle.
//!
//! Two signs of absence, both ending at a wake-up: a gap to the previous wake-up longer than
//! 1.5 periods (a long stall the timer skipped boundaries over), and a wake-up later than a
//! tenth of a period after its own boundary (the noisy phases of the host come as bursts of
//! cycles 5–40 ms late, each under 1.5 periods from the last but together as long as the
//! staleness limit). The longer of the two is credited: both intervals end at the wake-up, and
//! each starts after the previous wake-up, so no time is counted twice.

/// Stalls remembered: more than this many since an input's stamp undercount its credit, which
/// errs towards declaring the input stale.
const STALLS: usize = 16;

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

    /// Records a wake-up for boundary `scheduled_ns`: a gap to the previous wake-up longer than
    /// 1.5 periods is a stall of the excess over one period, a wake-up more than a tenth of a
    /// period late one of its lateness; the longer counts.
    pub fn note_wake(&mut self, woke_ns: u64, scheduled_ns: u64) {
        let gap_excess = match self.prev_woke_ns {
            Some(prev) => {
                let gap = woke_ns.saturating_sub(prev);
                if gap > self.period_ns + self.period_ns / 2 {
                    gap - self.period_ns
                } else {
                    0
                }
            }
            None => 0,
        };
        let lateness = woke_ns.saturating_sub(scheduled_ns);
        let late = if lateness > self.period_ns / 10 {
            // Not before the previous wake-up (a boundary the timer was already late for).
            match self.prev_woke_ns {
                Some(prev) => lateness.min(woke_ns.saturating_sub(prev)),
                None => lateness,
            }
        } else {
            0
        };
        let excess = gap_excess.max(late);
        if excess > 0 {
            self.stalls[self.next] = (woke_ns, excess);
            self.next = (self.next + 1) % STALLS;
            self.total_ns = self.total_ns.saturating_add(excess);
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
            // Up to 0.5 ms late: scheduling jitter, not a stall.
            l.note_wake(k * 10 * MS + (k % 3) * MS / 4, k * 10 * MS);
        }
        assert_eq!(l.total_ns(), 0);
        assert_eq!(l.absent_since(0), 0);
    }

    #[test]
    fn a_stall_credits_only_the_time_after_the_stamp() {
        let mut l = StallLedger::new(10 * MS);
        l.note_wake(490 * MS, 490 * MS);
        // Woke 99 ms late; the timer reports the boundary just passed (590 ms) and the skipped
        // ones: the gap tells the stall.
        l.note_wake(599 * MS, 590 * MS);
        assert_eq!(l.total_ns(), 99 * MS);
        // An input stamped before the stall: the whole stall is credited.
        assert_eq!(l.absent_since(480 * MS), 99 * MS);
        // One stamped during it: only the part after its stamp.
        assert_eq!(l.absent_since(580 * MS), 19 * MS);
        // One from after it: nothing.
        assert_eq!(l.absent_since(600 * MS), 0);
        l.note_wake(600 * MS, 600 * MS);
        assert_eq!(l.total_ns(), 99 * MS);
    }

    #[test]
    fn old_stalls_fall_out_and_undercount() {
        let mut l = StallLedger::new(10 * MS);
        let mut t = 0;
        l.note_wake(t, t);
        for _ in 0..(STALLS + 2) {
            t += 30 * MS;
            l.note_wake(t, t);
        }
        assert_eq!(l.total_ns(), (STALLS as u64 + 2) * 20 * MS);
        assert_eq!(l.absent_since(0), STALLS as u64 * 20 * MS);
    }

    #[test]
    fn a_burst_of_late_cycles_is_credited_once() {
        let mut l = StallLedger::new(10 * MS);
        l.note_wake(0, 0);
        // Boundaries 10, 20, 30 ms woken 8, 9, 7 ms late: every gap is under 1.5 periods.
        l.note_wake(18 * MS, 10 * MS);
        l.note_wake(29 * MS, 20 * MS);
        l.note_wake(37 * MS, 30 * MS);
        assert_eq!(l.total_ns(), 24 * MS);
        assert_eq!(l.absent_since(0), 24 * MS);
        // An input stamped at 25 ms: the part of the [20, 29] ms wait after it (4 ms) and the
        // whole [30, 37] ms one.
        assert_eq!(l.absent_since(25 * MS), 11 * MS);
        // On-time again: nothing more.
        l.note_wake(40 * MS + MS / 5, 40 * MS);
        assert_eq!(l.total_ns(), 24 * MS);
    }

    #[test]
    fn a_long_stall_is_not_counted_by_both_rules() {
        let mut l = StallLedger::new(10 * MS);
        l.note_wake(100 * MS, 100 * MS);
        // 150 ms stall: boundary 110 woken at 250 (the timer, late for it, reports it).
        l.note_wake(250 * MS, 110 * MS);
        // gap excess 140 ms, lateness 140 ms: the union is 140 ms, counted once.
        assert_eq!(l.total_ns(), 140 * MS);
    }
}
