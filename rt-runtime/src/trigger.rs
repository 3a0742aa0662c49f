//! What starts a cycle. Time-triggered: the period boundary ([`crate::PeriodicTimer`]).
//! Data-triggered: the arrival of the input the cycle works on (as PX4 runs its rate
//! controller on the gyro sample), with the boundary plus a margin as the deadline, so a
//! missing input still starts a cycle — and trips the stale reaction — when a time-triggered
//! cycle that waited for it would have given up.
//!
//! [`DataTrigger`] only does the accounting (which boundary a cycle belongs to, when it was due,
//! what was skipped); the waiting is the task's ([`crate::shell::RtTask::wait_for_input`]), on
//! whatever it is woken by.

use crate::config::RtError;
use crate::timer::Wake;
use quad_config::ConfigError;
use serde::{Deserialize, Serialize};

/// What a wait on a file descriptor ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Readiness {
    Readable,
    TimedOut,
    Failed,
}

/// Sleeps until `fd` is readable or `timeout_ns` has passed, on the kernel's high-resolution
/// timer (`ppoll`; with the timer slack of the RT set-up, 1 ns). A socket's own receive timeout
/// (what iceoryx2's `Listener::timed_wait` uses) is rounded up to scheduler ticks — 4–6 ms late
/// on this VM, longer than a deadline margin — so the data-triggered waits use this instead.
/// A signal (EINTR) waits again for the rest of the time. Allocation-free.
pub fn wait_readable(fd: i32, timeout_ns: u64) -> Readiness {
    // The end on the raw clock the kernel waits on (the run clock may be skewed or steered).
    let end = crate::clock::raw_of_run(crate::timer::now_ns().saturating_add(timeout_ns));
    loop {
        let left = end.saturating_sub(crate::clock::raw_now_ns());
        let ts = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change (null).
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        match rc {
            0 => return Readiness::TimedOut,
            n if n > 0 => {
                return if pfd.revents & libc::POLLIN != 0 {
                    Readiness::Readable
                } else {
                    Readiness::Failed
                }
            }
            _ if std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR) => {}
            _ => return Readiness::Failed,
        }
    }
}

/// How a process's cycles start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TriggerMode {
    /// On the arrival of the cycle's input; the boundary plus a margin is the deadline.
    #[default]
    Data,
    /// On the period boundaries (plus the process's phase).
    Time,
}

impl TriggerMode {
    pub fn name(self) -> &'static str {
        match self {
            TriggerMode::Data => "data",
            TriggerMode::Time => "time",
        }
    }
}

/// The input that started a data-triggered cycle: its sample stamp (the instant it describes)
/// and when it was published (its arrival, as far as the reader can tell).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Arrival {
    pub stamp_ns: u64,
    pub publish_ns: u64,
}

/// Boundary accounting of data-triggered cycles. Inputs are stamped on the boundaries
/// `start + k·period`; the input of boundary k is due by `start + k·period + margin`.
#[derive(Debug, Clone)]
pub struct DataTrigger {
    start_ns: u64,
    period_ns: u64,
    margin_ns: u64,
    next_index: u64,
    last_index: Option<u64>,
}

impl DataTrigger {
    pub fn new(start_ns: u64, period_ns: u64, margin_ns: u64) -> Result<Self, RtError> {
        if period_ns == 0 || margin_ns >= 10 * period_ns.max(1) {
            return Err(ConfigError::new(
                "trigger.margin_ns",
                margin_ns,
                "out of range for the period",
                format!("period > 0 and margin < 10 periods ({} ns)", 10 * period_ns),
            )
            .into());
        }
        Ok(Self {
            start_ns,
            period_ns,
            margin_ns,
            next_index: 0,
            last_index: None,
        })
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    fn boundary(&self, index: u64) -> u64 {
        self.start_ns
            .saturating_add(index.saturating_mul(self.period_ns))
    }

    /// By when the input of the next boundary must have arrived.
    pub fn deadline_ns(&self) -> u64 {
        self.boundary(self.next_index)
            .saturating_add(self.margin_ns)
    }

    /// The wake of a cycle started at `woke_ns` by `arrival`, or by the deadline (`None`).
    ///
    /// An arrival belongs to the boundary its stamp is on; one for a boundary already run (a
    /// late input) runs again as the newest boundary, counting nothing as skipped. Lateness is
    /// measured against the arrival, or against the deadline that passed.
    pub fn wake(&mut self, arrival: Option<Arrival>, woke_ns: u64) -> Wake {
        let (index, scheduled) = match arrival {
            Some(a) => {
                let since = a.stamp_ns.saturating_sub(self.start_ns);
                let k = (since + self.period_ns / 2) / self.period_ns;
                let index = match self.last_index {
                    Some(last) if k <= last => last,
                    _ => k,
                };
                (index, a.publish_ns.min(woke_ns))
            }
            None => {
                // The newest boundary whose deadline has passed (after a stall, the ones
                // before it are skipped, not run in a burst).
                let first_due = self.start_ns.saturating_add(self.margin_ns);
                let passed = if woke_ns >= first_due {
                    (woke_ns - first_due) / self.period_ns
                } else {
                    0
                };
                let index = passed.max(self.next_index);
                (index, self.boundary(index).saturating_add(self.margin_ns))
            }
        };
        let skipped = match self.last_index {
            Some(last) => index.saturating_sub(last + 1),
            None => index,
        };
        self.last_index = Some(index);
        self.next_index = index + 1;
        Wake {
            scheduled_ns: scheduled,
            woke_ns,
            lateness_ns: woke_ns.saturating_sub(scheduled),
            skipped,
            index,
        }
    }
}

/// An input a data-triggered process waits for: its subscriber(s) and its event listener.
pub trait ArrivalSource {
    /// Drains what has arrived (`now_ns` on the source's clock) and returns the newest input.
    fn drain_newest(&mut self, now_ns: u64) -> Option<Arrival>;
    /// The listener's descriptor: readable while a notification is pending.
    fn event_fd(&self) -> i32;
    /// Consumes the pending notifications.
    fn consume_events(&mut self);
    /// The clock stamps and the deadline are judged by (CLOCK_MONOTONIC; tests shift it).
    fn clock_ns(&self) -> u64 {
        crate::timer::now_ns()
    }
}

/// Waits until `source` has an input or `deadline_ns` passes (allocation-free, never a spin).
/// A wake-up without a new input (a notification of one drained before) sleeps again; a
/// broken event channel waits out the deadline and counts in `wait_errors`.
pub fn wait_for_arrival(
    source: &mut impl ArrivalSource,
    mut deadline_ns: u64,
    wait_errors: &mut u64,
) -> Option<Arrival> {
    loop {
        let now = source.clock_ns();
        if let Some(a) = source.drain_newest(now) {
            // Notifications of what was just drained would only wake the next wait.
            source.consume_events();
            return Some(a);
        }
        if now >= deadline_ns {
            return None;
        }
        match wait_readable(source.event_fd(), deadline_ns - now) {
            // Woken: consume the notifications, drain and look again.
            Readiness::Readable => source.consume_events(),
            // The deadline passed: one last look, then the cycle runs without it.
            Readiness::TimedOut => deadline_ns = 0,
            Readiness::Failed => {
                *wait_errors += 1;
                crate::timer::sleep_until_ns(crate::timer::now_ns() + (deadline_ns - now));
                deadline_ns = 0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;
    const P: u64 = 10_000_000;
    const M: u64 = 3_100_000;

    fn arrival(k: u64, after: u64) -> Option<Arrival> {
        Some(Arrival {
            stamp_ns: S + k * P,
            publish_ns: S + k * P + after,
        })
    }

    #[test]
    fn an_arrival_runs_its_boundary_and_lateness_is_against_the_arrival() {
        let mut t = DataTrigger::new(S, P, M).expect("trigger");
        assert_eq!(t.deadline_ns(), S + M);
        let w = t.wake(arrival(0, 80_000), S + 110_000);
        assert_eq!((w.index, w.skipped, w.lateness_ns), (0, 0, 30_000));
        assert_eq!(t.deadline_ns(), S + P + M);
        let w = t.wake(arrival(1, 80_000), S + P + 95_000);
        assert_eq!((w.index, w.skipped, w.lateness_ns), (1, 0, 15_000));
    }

    #[test]
    fn a_missing_input_runs_at_the_deadline_and_a_gap_is_skipped() {
        let mut t = DataTrigger::new(S, P, M).expect("trigger");
        t.wake(arrival(0, 50_000), S + 60_000);
        // Boundary 1's input never comes: the cycle runs at its deadline.
        let w = t.wake(None, S + P + M + 20_000);
        assert_eq!((w.index, w.skipped, w.scheduled_ns), (1, 0, S + P + M));
        assert_eq!(w.lateness_ns, 20_000);
        // A stall: woken 35 ms after boundary 2's deadline.
        let w = t.wake(None, S + 2 * P + M + 35_000_000);
        assert_eq!((w.index, w.skipped), (5, 3));
        // Boundary 7's input after boundary 6 was lost: 6 is skipped.
        let w = t.wake(arrival(7, 40_000), S + 7 * P + 50_000);
        assert_eq!((w.index, w.skipped), (7, 1));
    }

    #[test]
    fn a_late_input_of_a_boundary_already_run_runs_it_again() {
        let mut t = DataTrigger::new(S, P, M).expect("trigger");
        t.wake(None, S + M);
        let w = t.wake(arrival(0, 4_000_000), S + 4_100_000);
        assert_eq!((w.index, w.skipped), (0, 0));
        assert_eq!(t.deadline_ns(), S + P + M);
    }

    #[test]
    fn a_wait_on_a_silent_descriptor_times_out_and_a_written_one_is_readable() {
        let mut fds = [0i32; 2];
        // SAFETY: a valid array of two descriptors.
        assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
        assert_eq!(wait_readable(fds[0], 2_000_000), Readiness::TimedOut);
        // SAFETY: one byte from a valid buffer to the pipe's write end.
        assert_eq!(unsafe { libc::write(fds[1], [1u8].as_ptr().cast(), 1) }, 1);
        assert_eq!(wait_readable(fds[0], 1_000_000_000), Readiness::Readable);
        // SAFETY: closing the two descriptors made above.
        unsafe {
            libc::close(fds[0]);
            libc::close(fds[1]);
        }
    }

    #[test]
    fn a_margin_beyond_ten_periods_is_refused() {
        assert!(DataTrigger::new(S, P, 10 * P).is_err());
    }
}
