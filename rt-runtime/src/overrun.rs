//! Deliberate overruns (`--inject-overrun-every N`), so the deadline accounting and the
//! escalation path can be exercised and counted exactly.
//!
//! The injected cycle *sleeps* (absolute `clock_nanosleep`) to a point past the next period
//! boundary: a spin would do the same to the counters but, under SCHED_FIFO, trip the kernel's
//! RT throttling and stall the machine.

use crate::timer::{sleep_until_ns, Wake};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OverrunInjector {
    /// Inject on every `every`-th call of `after_work` (1-based); 0 = never.
    every: u64,
    /// How far past the next period boundary the injected cycle ends.
    overshoot_ns: u64,
    calls: u64,
    injected: u64,
    /// When any is set: inject only in cycles scheduled in one of these CLOCK_MONOTONIC
    /// windows `[start, end)` (ns); unused entries are `(0, 0)`.
    windows: [(u64, u64); MAX_WINDOWS],
    windowed: bool,
}

/// Overrun windows one injector holds (a fixed array: the RT loop must not allocate).
pub const MAX_WINDOWS: usize = 8;

impl OverrunInjector {
    /// Never injects.
    pub fn disabled() -> Self {
        Self::default()
    }

    /// Every `every`-th cycle (0 = never) ends `overshoot_ns` after the next period boundary,
    /// so it is a deadline miss and an overrun whatever the deadline share.
    pub fn new(every: u64, overshoot_ns: u64) -> Self {
        Self {
            every,
            overshoot_ns: overshoot_ns.max(1),
            calls: 0,
            injected: 0,
            windows: [(0, 0); MAX_WINDOWS],
            windowed: false,
        }
    }

    /// Every `every`-th cycle (at least 1) scheduled inside one of `windows` (CLOCK_MONOTONIC
    /// ns, `[start, end)`, at most [`MAX_WINDOWS`]; more are refused) ends `overshoot_ns`
    /// after the next period boundary: the fault schedule's `overrun` for a while.
    pub fn windowed(every: u64, overshoot_ns: u64, windows: &[(u64, u64)]) -> Option<Self> {
        if windows.len() > MAX_WINDOWS {
            return None;
        }
        let mut s = Self::new(every.max(1), overshoot_ns);
        s.windows[..windows.len()].copy_from_slice(windows);
        s.windowed = !windows.is_empty();
        if !s.windowed {
            s.every = 0;
        }
        Some(s)
    }

    /// Every `every`-th cycle overruns by a tenth of the period.
    pub fn every(every: u64, period_ns: u64) -> Self {
        Self::new(every, period_ns / 10)
    }

    pub fn is_enabled(&self) -> bool {
        self.every > 0
    }

    /// Cycles injected so far.
    pub fn injected(&self) -> u64 {
        self.injected
    }

    /// Call once per cycle after the real work. Returns whether this cycle was injected (then
    /// it has slept until `scheduled + period + overshoot`).
    pub fn after_work(&mut self, wake: &Wake, period_ns: u64) -> bool {
        if self.every == 0 {
            return false;
        }
        if self.windowed
            && !self
                .windows
                .iter()
                .any(|(a, b)| wake.scheduled_ns >= *a && wake.scheduled_ns < *b)
        {
            return false;
        }
        self.calls += 1;
        if !self.calls.is_multiple_of(self.every) {
            return false;
        }
        self.injected += 1;
        sleep_until_ns(
            wake.scheduled_ns
                .saturating_add(period_ns)
                .saturating_add(self.overshoot_ns),
        );
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::timer::now_ns;

    #[test]
    fn injects_every_nth_and_sleeps_past_the_boundary() {
        let period = 1_000_000;
        let mut inj = OverrunInjector::every(3, period);
        let mut hits = Vec::new();
        for i in 1..=9 {
            let now = now_ns();
            let w = Wake {
                scheduled_ns: now,
                woke_ns: now,
                ..Wake::default()
            };
            if inj.after_work(&w, period) {
                assert!(now_ns() > w.scheduled_ns + period);
                hits.push(i);
            }
        }
        assert_eq!(hits, vec![3, 6, 9]);
        assert_eq!(inj.injected(), 3);
        // Windowed: only cycles scheduled inside the window, every one of them.
        let base = now_ns();
        let w = [(base + 2 * period, base + 4 * period)];
        let mut inj = OverrunInjector::windowed(1, 1, &w).expect("one window");
        let mut hits = Vec::new();
        for k in 0..6u64 {
            let wake = Wake {
                scheduled_ns: base + k * period,
                woke_ns: now_ns(),
                ..Wake::default()
            };
            if inj.after_work(&wake, 1) {
                hits.push(k);
            }
        }
        assert_eq!(hits, vec![2, 3]);
        assert!(OverrunInjector::windowed(1, 1, &[(0, 1); MAX_WINDOWS + 1]).is_none());
        assert!(!OverrunInjector::windowed(1, 1, &[])
            .expect("none")
            .is_enabled());
        let mut off = OverrunInjector::disabled();
        assert!(!off.after_work(&Wake::default(), period));
        assert!(!off.is_enabled());
    }
}
