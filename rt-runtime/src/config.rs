//! What a process asks of the OS for its real-time thread, and the errors of asking.
//!
//! Bad values are refused before anything is applied, with the field, the value and the
//! allowed range (the same [`ConfigError`] the control core uses).

use quad_config::ConfigError;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Default stack pre-fault: enough for the controller's deepest call chain with margin, small
/// against the 2 MiB a spawned Rust thread gets.
pub const DEFAULT_PREFAULT_STACK_BYTES: usize = 512 * 1024;
/// Upper bound of `prefault_stack_bytes`: the main thread's usual 8 MiB stack rlimit.
pub const MAX_PREFAULT_STACK_BYTES: usize = 8 * 1024 * 1024;
/// SCHED_FIFO priorities on Linux.
pub const PRIORITY_RANGE: std::ops::RangeInclusive<u8> = 1..=99;

/// Real-time requests for the calling thread (scheduler, affinity) and the process (memory).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtConfig {
    /// SCHED_FIFO priority 1..=99; `None` keeps SCHED_OTHER (no privileges needed).
    pub priority: Option<u8>,
    /// CPU to pin the thread to; `None` leaves the affinity alone.
    pub cpu: Option<usize>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE): no page fault can stall the loop later.
    pub lock_memory: bool,
    /// Stack bytes touched once so the loop never faults a stack page in.
    pub prefault_stack_bytes: usize,
    /// Refuse to run (error) instead of warning when a requested item is not granted.
    pub require_rt: bool,
    /// Hold a PM QoS request on `/dev/cpu_dma_latency` (µs) for the process's lifetime, as
    /// cyclictest does: with 0 no CPU enters an idle state it wakes from slower than that.
    /// `None` leaves the system's setting alone.
    pub cpu_dma_latency_us: Option<u32>,
}

impl Default for RtConfig {
    /// Best effort without privileges: nothing requested but the stack pre-fault.
    fn default() -> Self {
        Self {
            priority: None,
            cpu: None,
            lock_memory: false,
            prefault_stack_bytes: DEFAULT_PREFAULT_STACK_BYTES,
            require_rt: false,
            cpu_dma_latency_us: None,
        }
    }
}

impl RtConfig {
    /// The deployment set-up: SCHED_FIFO at `priority`, optional pinning, locked memory.
    pub fn realtime(priority: u8, cpu: Option<usize>) -> Self {
        Self {
            priority: Some(priority),
            cpu,
            lock_memory: true,
            cpu_dma_latency_us: Some(0),
            ..Self::default()
        }
    }

    /// Validates against the CPUs online now.
    pub fn validate(&self) -> Result<(), RtError> {
        self.validate_with_cpus(online_cpus())
    }

    /// Validates with `cpus` CPUs online (separate so tests need not depend on the machine).
    pub fn validate_with_cpus(&self, cpus: usize) -> Result<(), RtError> {
        if let Some(p) = self.priority {
            if !PRIORITY_RANGE.contains(&p) {
                return Err(ConfigError::new(
                    "rt.priority",
                    p,
                    "out of range for SCHED_FIFO",
                    "1..=99, or unset for SCHED_OTHER",
                )
                .into());
            }
        } else if self.require_rt {
            return Err(ConfigError::new(
                "rt.priority",
                "unset",
                "a priority is required when rt.require_rt = true",
                "1..=99",
            )
            .into());
        }
        if let Some(c) = self.cpu {
            if c >= cpus.max(1) {
                return Err(ConfigError::new(
                    "rt.cpu",
                    c,
                    "no such CPU online",
                    format!("0..={}, or unset", cpus.max(1) - 1),
                )
                .into());
            }
        }
        if self.prefault_stack_bytes > MAX_PREFAULT_STACK_BYTES {
            return Err(ConfigError::new(
                "rt.prefault_stack_bytes",
                self.prefault_stack_bytes,
                "larger than any thread stack",
                format!("0..={MAX_PREFAULT_STACK_BYTES}"),
            )
            .into());
        }
        Ok(())
    }
}

/// Number of CPUs online (at least 1).
pub fn online_cpus() -> usize {
    // SAFETY: sysconf has no memory-safety preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n < 1 {
        1
    } else {
        n as usize
    }
}

/// One thing `setup::apply` asks the OS for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RtItem {
    MemoryLock,
    StackPrefault,
    WakeLatency,
    Scheduler,
    Affinity,
    TimerSlack,
}

impl std::fmt::Display for RtItem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RtItem::MemoryLock => "memory lock (mlockall)",
            RtItem::StackPrefault => "stack pre-fault",
            RtItem::WakeLatency => "CPU wake-up latency request (/dev/cpu_dma_latency)",
            RtItem::Scheduler => "SCHED_FIFO scheduling",
            RtItem::Affinity => "CPU affinity",
            RtItem::TimerSlack => "timer slack",
        })
    }
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum RtError {
    /// A configuration value out of range (field, value, allowed range).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// `require_rt` is set and the OS refused or changed a requested item.
    #[error("{item} not granted: {reason} (rt.require_rt = true)")]
    NotGranted { item: RtItem, reason: String },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_unprivileged() {
        let c = RtConfig::default();
        assert!(c.validate_with_cpus(2).is_ok());
        assert_eq!(c.priority, None);
        assert!(!c.lock_memory);
    }

    #[test]
    fn bad_values_name_field_value_and_range() {
        let bad = |c: RtConfig| match c.validate_with_cpus(2) {
            Err(RtError::Config(e)) => e,
            other => panic!("expected a config error, got {other:?}"),
        };
        let e = bad(RtConfig {
            priority: Some(0),
            ..RtConfig::default()
        });
        assert_eq!(e.field, "rt.priority");
        assert_eq!(e.value, "0");
        assert!(e.allowed.contains("1..=99"));
        let e = bad(RtConfig {
            priority: Some(120),
            ..RtConfig::default()
        });
        assert_eq!(e.value, "120");
        let e = bad(RtConfig {
            cpu: Some(2),
            ..RtConfig::default()
        });
        assert_eq!(e.field, "rt.cpu");
        assert!(e.allowed.contains("0..=1"), "{}", e.allowed);
        let e = bad(RtConfig {
            prefault_stack_bytes: MAX_PREFAULT_STACK_BYTES + 1,
            ..RtConfig::default()
        });
        assert_eq!(e.field, "rt.prefault_stack_bytes");
        let e = bad(RtConfig {
            require_rt: true,
            ..RtConfig::default()
        });
        assert_eq!(e.field, "rt.priority");
        let msg = RtError::Config(e).to_string();
        assert!(msg.contains("rt.priority"), "{msg}");
    }

    #[test]
    fn toml_style_config_round_trips() {
        let c = RtConfig::realtime(80, Some(1));
        let s = serde_json::to_string(&c).expect("serialize");
        let back: RtConfig = serde_json::from_str(&s).expect("deserialize");
        assert_eq!(back, c);
        let partial: RtConfig = serde_json::from_str(r#"{"priority": 70}"#).expect("partial");
        assert_eq!(partial.priority, Some(70));
        assert_eq!(partial.prefault_stack_bytes, DEFAULT_PREFAULT_STACK_BYTES);
        assert!(serde_json::from_str::<RtConfig>(r#"{"prio": 70}"#).is_err());
    }
}
