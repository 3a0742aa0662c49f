//! The real-time runtime the three processes of real-time mode run on, with nothing of the
//! control law in it: the process shell ([`process`]), OS set-up with read-back ([`setup`]), absolute
//! periodic wake-ups that skip instead of bursting ([`timer`]), per-cycle deadline accounting
//! in pre-sized HDR histograms ([`monitor`]), deliberate overruns for tests ([`overrun`]) and
//! one cycle glued together ([`cycle`]).
//!
//! Everything on the per-cycle path (`wait_next`, `record`, `after_work`, `run_cycle`) is
//! free of allocation, locks, logging and I/O; set-up and reports are not, and run outside.

pub mod clock;
pub mod config;
pub mod cycle;
pub mod hgrm;
pub mod monitor;
pub mod overrun;
pub mod process;
pub mod realtime;
pub mod setup;
pub mod shell;
pub mod timer;
pub mod trigger;

pub use clock::{host_now_ns, RunOffset};
pub use config::{RtConfig, RtError, RtItem};
pub use cycle::RtLoop;
pub use monitor::{
    CycleVerdict, DeadlineMonitor, EscalationAction, HistogramSummary, MonitorConfig,
    MonitorCounters, MonitorReport,
};
pub use overrun::OverrunInjector;
pub use realtime::{CpuPin, OverrunWindow, ProcessRealtime};
pub use setup::{apply, apply_with, PrivilegeMode, RtStatus, SIMULATE_EPERM_ENV};
pub use timer::{now_ns, sleep_until_ns, PeriodicTimer, Wake};
pub use trigger::{
    wait_for_arrival, wait_readable, Arrival, ArrivalSource, DataTrigger, Readiness, TriggerMode,
};
