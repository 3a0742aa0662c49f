//! Absolute-deadline periodic wake-ups on the run clock ([`crate::clock`]: CLOCK_MONOTONIC on one host).
//!
//! Absolute sleeps (`TIMER_ABSTIME`) keep the phase: a relative sleep adds every cycle's
//! execution and wake-up latency to the period and drifts. Boundaries are `start + k·period`,
//! so processes handed the same start instant tick in phase.

use crate::config::RtError;
use quad_config::ConfigError;

/// Shortest period accepted: below this the wake-up latency of a VM is the whole period.
pub const MIN_PERIOD_NS: u64 = 1_000;
/// Longest period accepted.
pub const MAX_PERIOD_NS: u64 = 10_000_000_000;

pub use crate::clock::{now_ns, sleep_until_ns};

/// One wake-up of a [`PeriodicTimer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Wake {
    /// The boundary this cycle belongs to (absolute, CLOCK_MONOTONIC ns).
    pub scheduled_ns: u64,
    /// When the thread actually ran again.
    pub woke_ns: u64,
    /// `woke_ns - scheduled_ns`, the cyclictest definition of wake-up latency.
    pub lateness_ns: u64,
    /// Boundaries passed without a cycle since the previous wake (a stall was skipped, not
    /// caught up with a burst).
    pub skipped: u64,
    /// Boundary number since the start instant (`scheduled_ns = start + index·period`).
    pub index: u64,
}

/// Periodic timer with absolute deadlines and no catch-up bursts.
#[derive(Debug, Clone)]
pub struct PeriodicTimer {
    start_ns: u64,
    period_ns: u64,
    /// Index of the next boundary to wait for.
    next_index: u64,
    /// Index of the last boundary a wake was returned for, if any.
    last_index: Option<u64>,
}

impl PeriodicTimer {
    /// First boundary one period from now.
    pub fn new(period_ns: u64) -> Result<Self, RtError> {
        check_period(period_ns)?;
        Self::starting_at(now_ns().saturating_add(period_ns), period_ns)
    }

    /// Boundaries at `start_ns + k·period_ns` (k ≥ 0), the start instant shared across
    /// processes. A start already in the past is honest about it: the first wake reports the
    /// boundaries it missed in `skipped`.
    pub fn starting_at(start_ns: u64, period_ns: u64) -> Result<Self, RtError> {
        check_period(period_ns)?;
        Ok(Self {
            start_ns,
            period_ns,
            next_index: 0,
            last_index: None,
        })
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// Absolute time of the next boundary `wait_next` will sleep to, if nothing stalls.
    pub fn next_boundary_ns(&self) -> u64 {
        self.boundary(self.next_index)
    }

    fn boundary(&self, index: u64) -> u64 {
        self.start_ns
            .saturating_add(index.saturating_mul(self.period_ns))
    }

    /// Sleeps to the next boundary and reports the wake.
    ///
    /// Late by less than a period, the cycle runs at once (its lateness shows). If the
    /// boundary *after* the next one has passed too, running now would start a burst of late
    /// cycles; instead every passed boundary is counted in `skipped` and the timer sleeps to
    /// the first boundary in the future.
    pub fn wait_next(&mut self) -> Wake {
        let now = now_ns();
        let mut target_index = self.next_index;
        let target = self.boundary(target_index);
        if now >= target.saturating_add(self.period_ns) {
            // First boundary strictly in the future.
            target_index = (now - self.start_ns) / self.period_ns + 1;
        }
        let skipped = match self.last_index {
            Some(last) => target_index - last - 1,
            None => target_index,
        };
        let scheduled = self.boundary(target_index);
        sleep_until_ns(scheduled);
        let woke = now_ns();
        self.last_index = Some(target_index);
        self.next_index = target_index + 1;
        Wake {
            scheduled_ns: scheduled,
            woke_ns: woke,
            lateness_ns: woke.saturating_sub(scheduled),
            skipped,
            index: target_index,
        }
    }
}

fn check_period(period_ns: u64) -> Result<(), RtError> {
    if (MIN_PERIOD_NS..=MAX_PERIOD_NS).contains(&period_ns) {
        Ok(())
    } else {
        Err(ConfigError::new(
            "rt.period_ns",
            period_ns,
            "out of range",
            format!("{MIN_PERIOD_NS}..={MAX_PERIOD_NS}"),
        )
        .into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn now_is_monotonic() {
        let a = now_ns();
        let b = now_ns();
        assert!(b >= a);
        assert!(a > 0);
    }

    #[test]
    fn sleep_until_never_wakes_early() {
        let target = now_ns() + 2_000_000;
        sleep_until_ns(target);
        assert!(now_ns() >= target);
        // A target in the past returns at once (no error, no spin).
        sleep_until_ns(1);
    }

    #[test]
    fn period_is_validated() {
        assert!(PeriodicTimer::new(0).is_err());
        assert!(PeriodicTimer::starting_at(0, MAX_PERIOD_NS + 1).is_err());
        assert!(PeriodicTimer::new(1_000_000).is_ok());
    }

    #[test]
    fn wakes_are_on_boundaries_and_account_for_every_boundary() {
        let period = 1_000_000;
        let start = now_ns() + period;
        let mut t = PeriodicTimer::starting_at(start, period).expect("timer");
        let mut prev: Option<Wake> = None;
        for _ in 0..20 {
            let w = t.wait_next();
            assert_eq!(w.scheduled_ns, start + w.index * period);
            assert!(w.woke_ns >= w.scheduled_ns, "woke before its boundary");
            assert_eq!(w.lateness_ns, w.woke_ns - w.scheduled_ns);
            if let Some(p) = prev {
                // Every boundary is either run or counted as skipped.
                assert_eq!(w.index, p.index + 1 + w.skipped);
            }
            prev = Some(w);
        }
    }

    #[test]
    fn start_in_the_past_is_reported_as_skipped() {
        let period = 1_000_000;
        let start = now_ns() - 10 * period;
        let mut t = PeriodicTimer::starting_at(start, period).expect("timer");
        let w = t.wait_next();
        assert!(w.skipped >= 10, "{w:?}");
        assert!(w.scheduled_ns > start + 10 * period - 1);
        assert_eq!(w.index, w.skipped);
    }
}
