//! One periodic loop iteration glued together: wait for the boundary, run the body, inject an
//! overrun if asked, account the cycle. The plant, sensor and controller processes share it.

use crate::config::RtError;
use crate::monitor::{CycleVerdict, DeadlineMonitor, MonitorConfig};
use crate::overrun::OverrunInjector;
use crate::timer::{now_ns, PeriodicTimer, Wake};

#[derive(Debug, Clone)]
pub struct RtLoop {
    pub timer: PeriodicTimer,
    pub monitor: DeadlineMonitor,
    pub injector: OverrunInjector,
}

impl RtLoop {
    /// Timer, monitor and injector for one period (the monitor's period is the timer's).
    pub fn new(
        timer: PeriodicTimer,
        mut monitor_cfg: MonitorConfig,
        injector: OverrunInjector,
    ) -> Result<Self, RtError> {
        monitor_cfg.period_ns = timer.period_ns();
        Ok(Self {
            monitor: DeadlineMonitor::new(monitor_cfg)?,
            timer,
            injector,
        })
    }

    /// Runs one cycle. `body` gets the wake and returns the age of the newest input it used
    /// (ns), if it used one. Execution time runs from the wake to the end of the body plus
    /// any injected overrun.
    pub fn run_cycle<F>(&mut self, body: F) -> (Wake, CycleVerdict)
    where
        F: FnOnce(&Wake) -> Option<u64>,
    {
        let wake = self.timer.wait_next();
        self.run_woken(wake, body)
    }

    /// Runs one cycle woken by something else than the timer (a data-triggered wait): the body,
    /// any injected overrun, and the monitor's accounting, as in [`RtLoop::run_cycle`].
    pub fn run_woken<F>(&mut self, wake: Wake, body: F) -> (Wake, CycleVerdict)
    where
        F: FnOnce(&Wake) -> Option<u64>,
    {
        let input_age = body(&wake);
        self.injector.after_work(&wake, self.timer.period_ns());
        let exec = now_ns().saturating_sub(wake.woke_ns);
        let verdict = self.monitor.record(&wake, exec, input_age);
        (wake, verdict)
    }
}
