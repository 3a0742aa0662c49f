//! Asks the OS for real-time treatment, then reads back what was really granted.
//!
//! Call it from the thread that will run the loop: scheduler and affinity are per thread,
//! the memory lock is per process. Without privileges every refused item becomes one warning
//! (or an error with `require_rt`), never a silent assumption.

use crate::config::{RtConfig, RtError, RtItem};
use serde::Serialize;
use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
};

/// Set to `1` to make the privileged calls (mlockall, SCHED_FIFO) behave as if they had
/// returned EPERM, without calling them: exercises the warning path as root.
pub const SIMULATE_EPERM_ENV: &str = "QUAD_RT_SIMULATE_EPERM";

/// Stack kept free below the pre-faulted region for the frames of the caller.
const STACK_MARGIN_BYTES: usize = 64 * 1024;
const PREFAULT_CHUNK: usize = 16 * 1024;
const PAGE: usize = 4096;

/// What the OS granted, as read back after asking.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RtStatus {
    pub sched_fifo: bool,
    /// Real-time priority in force (SCHED_FIFO or SCHED_RR), `None` under SCHED_OTHER.
    pub priority: Option<u8>,
    pub memory_locked: bool,
    /// The single CPU the thread may run on, `None` if it may run on several.
    pub pinned_cpu: Option<usize>,
    pub timer_slack_ns: u64,
    pub stack_prefaulted_bytes: usize,
    /// The CPU wake-up latency constraint in force while this process runs (µs, read back
    /// from `/dev/cpu_dma_latency`), `None` if none was requested or it could not be read.
    pub cpu_dma_latency_us: Option<u32>,
    /// Items that were requested and not granted; simulated denials are marked.
    pub warnings: Vec<String>,
}

/// Whether the privileged calls are made for real.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PrivilegeMode {
    #[default]
    Real,
    /// mlockall and SCHED_FIFO fail with EPERM without being called.
    SimulateEperm,
}

impl PrivilegeMode {
    /// `SimulateEperm` when [`SIMULATE_EPERM_ENV`] is `1`.
    pub fn from_env() -> Self {
        match std::env::var(SIMULATE_EPERM_ENV) {
            Ok(v) if v == "1" => PrivilegeMode::SimulateEperm,
            _ => PrivilegeMode::Real,
        }
    }
}

/// Applies `cfg` (privilege mode from the environment, see [`SIMULATE_EPERM_ENV`]).
pub fn apply(cfg: &RtConfig) -> Result<RtStatus, RtError> {
    apply_with(cfg, PrivilegeMode::from_env())
}

/// Applies `cfg` in the given privilege mode.
pub fn apply_with(cfg: &RtConfig, mode: PrivilegeMode) -> Result<RtStatus, RtError> {
    cfg.validate()?;
    let mut failures: Vec<(RtItem, String)> = Vec::new();
    let simulated = mode == PrivilegeMode::SimulateEperm;
    let eperm = || {
        format!(
            "{} (simulated via {SIMULATE_EPERM_ENV})",
            std::io::Error::from_raw_os_error(libc::EPERM)
        )
    };

    // Timer slack: the kernel may coalesce a SCHED_OTHER thread's wake-ups by up to 50 µs.
    // SAFETY: PR_SET_TIMERSLACK takes an unsigned long by value; no memory is passed.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if rc != 0 {
        failures.push((RtItem::TimerSlack, os_error()));
    }

    let mut memory_locked = false;
    if cfg.lock_memory {
        if simulated {
            failures.push((RtItem::MemoryLock, eperm()));
        } else {
            // SAFETY: mlockall takes flags only.
            let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
            if rc == 0 {
                memory_locked = true;
            } else {
                failures.push((RtItem::MemoryLock, os_error()));
            }
        }
    }

    // After mlockall, so the touched pages are locked as they fault in.
    let stack_prefaulted_bytes = prefault_stack(cfg.prefault_stack_bytes, &mut failures);

    if let Some(cpu) = cfg.cpu {
        if !core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
            failures.push((RtItem::Affinity, format!("cpu {cpu}: {}", os_error())));
        }
    }

    if let Some(p) = cfg.priority {
        let refused = if simulated {
            failures.push((RtItem::Scheduler, eperm()));
            true
        } else if let Err(reason) = set_fifo(p) {
            failures.push((RtItem::Scheduler, format!("priority {p}: {reason}")));
            true
        } else {
            false
        };
        if refused {
            // The set-up priority the supervisor starts a child with must not outlive a
            // refusal: the loop runs where the warning says, at normal priority.
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: sched_setscheduler reads the param it is given; lowering is always allowed.
            unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
        }
    }

    let cpu_dma_latency_us = cfg
        .cpu_dma_latency_us
        .and_then(|us| hold_wake_latency(us, simulated, &mut failures));

    // Read back what is in force, never assume.
    let (sched_fifo, granted_priority, pinned_cpu) = read_back(cfg, &mut failures);
    // SAFETY: PR_GET_TIMERSLACK takes no pointer; it returns the slack.
    let slack = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
    let timer_slack_ns = if slack < 0 { 0 } else { slack as u64 };

    if cfg.require_rt {
        if let Some((item, reason)) = failures
            .iter()
            .find(|(i, _)| matches!(i, RtItem::MemoryLock | RtItem::Scheduler | RtItem::Affinity))
        {
            return Err(RtError::NotGranted {
                item: *item,
                reason: reason.clone(),
            });
        }
    }

    Ok(RtStatus {
        sched_fifo,
        priority: granted_priority,
        memory_locked,
        pinned_cpu,
        timer_slack_ns,
        stack_prefaulted_bytes,
        cpu_dma_latency_us,
        warnings: failures
            .into_iter()
            .map(|(item, reason)| format!("{item}: {reason}"))
            .collect(),
    })
}

/// Touches `requested` bytes of this thread's stack (at most what is free of it, less a
/// margin: a clamp is a failure), so its pages are present before the loop. Returns the bytes
/// touched.
fn prefault_stack(requested: usize, failures: &mut Vec<(RtItem, String)>) -> usize {
    let mut prefault = requested;
    let mut clamped = false;
    if let Some(free) = free_stack_bytes() {
        let usable = free.saturating_sub(STACK_MARGIN_BYTES);
        if prefault > usable {
            failures.push((
                RtItem::StackPrefault,
                format!(
                    "{} bytes requested, only {usable} free on this thread's stack; touched {usable}",
                    requested
                ),
            ));
            prefault = usable;
            clamped = true;
        }
    }
    let chunks = if clamped {
        prefault / PREFAULT_CHUNK
    } else {
        prefault.div_ceil(PREFAULT_CHUNK)
    };
    if chunks > 0 {
        touch_stack(chunks);
    }

    chunks * PREFAULT_CHUNK
}

/// The scheduling policy, priority and CPU in force, each asked-for one that is not recorded
/// as a failure: (SCHED_FIFO, priority, the one CPU the thread may run on).
fn read_back(
    cfg: &RtConfig,
    failures: &mut Vec<(RtItem, String)>,
) -> (bool, Option<u8>, Option<usize>) {
    let (policy, granted_priority) = current_sched();
    let sched_fifo = policy == libc::SCHED_FIFO;
    if let Some(p) = cfg.priority {
        let refused = failures.iter().any(|(i, _)| *i == RtItem::Scheduler);
        if !refused && (!sched_fifo || granted_priority != Some(p)) {
            failures.push((
                RtItem::Scheduler,
                format!(
                    "asked SCHED_FIFO {p}, read back policy {policy} priority {granted_priority:?}"
                ),
            ));
        }
    }
    let pinned_cpu = single_cpu();
    if let Some(cpu) = cfg.cpu {
        let refused = failures.iter().any(|(i, _)| *i == RtItem::Affinity);
        if !refused && pinned_cpu != Some(cpu) {
            failures.push((
                RtItem::Affinity,
                format!("asked cpu {cpu}, read back {pinned_cpu:?}"),
            ));
        }
    }
    (sched_fifo, granted_priority, pinned_cpu)
}

/// The PM QoS request: the kernel keeps it while the descriptor is open, so it is held for
/// the process's lifetime. Returns the constraint read back.
fn hold_wake_latency(
    us: u32,
    simulated: bool,
    failures: &mut Vec<(RtItem, String)>,
) -> Option<u32> {
    use std::io::{Read, Write};
    static HELD: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();
    const PATH: &str = "/dev/cpu_dma_latency";
    if simulated {
        failures.push((
            RtItem::WakeLatency,
            format!("{PATH}: permission denied (simulated via {SIMULATE_EPERM_ENV})"),
        ));
        return None;
    }
    if HELD.get().is_none() {
        let opened = std::fs::OpenOptions::new()
            .write(true)
            .open(PATH)
            .and_then(|mut f| f.write_all(&(us as i32).to_ne_bytes()).map(|_| f));
        match opened {
            Ok(f) => {
                let _ = HELD.set(f);
            }
            Err(e) => {
                failures.push((RtItem::WakeLatency, format!("{PATH}: {e}")));
                return None;
            }
        }
    }
    let mut v = [0u8; 4];
    let read = std::fs::File::open(PATH).and_then(|mut f| f.read_exact(&mut v));
    match read {
        Ok(()) => u32::try_from(i32::from_ne_bytes(v)).ok(),
        Err(e) => {
            failures.push((RtItem::WakeLatency, format!("{PATH} read-back: {e}")));
            None
        }
    }
}

fn os_error() -> String {
    std::io::Error::last_os_error().to_string()
}

fn set_fifo(priority: u8) -> Result<(), String> {
    let value = ThreadPriorityValue::try_from(priority)?;
    thread_priority::set_thread_priority_and_policy(
        thread_priority::thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(code) => std::io::Error::from_raw_os_error(code).to_string(),
        other => format!("{other:?}"),
    })
}

/// Policy and real-time priority of the calling thread.
fn current_sched() -> (libc::c_int, Option<u8>) {
    let mut policy: libc::c_int = libc::SCHED_OTHER;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: both out-pointers are valid for writes; pthread_self is always valid.
    let rc = unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    if rc != 0 {
        return (libc::SCHED_OTHER, None);
    }
    let prio = match policy {
        libc::SCHED_FIFO | libc::SCHED_RR => u8::try_from(param.sched_priority).ok(),
        _ => None,
    };
    (policy, prio)
}

/// The CPU of a single-CPU affinity mask of the calling thread.
fn single_cpu() -> Option<usize> {
    // SAFETY: cpu_set_t is plain data; zeroed is a valid empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `set` is valid for `size_of::<cpu_set_t>()` bytes; pid 0 = calling thread.
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return None;
    }
    let mut found = None;
    for cpu in 0..libc::CPU_SETSIZE as usize {
        // SAFETY: `cpu` < CPU_SETSIZE, `set` is initialized.
        if unsafe { libc::CPU_ISSET(cpu, &set) } {
            if found.is_some() {
                return None;
            }
            found = Some(cpu);
        }
    }
    found
}

/// Bytes of stack between the current frame and the lowest address of this thread's stack.
fn free_stack_bytes() -> Option<usize> {
    let here = 0u8;
    let sp = std::hint::black_box(&here) as *const u8 as usize;
    // SAFETY: the attr is initialized by pthread_getattr_np before use and destroyed after;
    // the out-pointers are valid.
    unsafe {
        let mut attr: libc::pthread_attr_t = std::mem::zeroed();
        if libc::pthread_getattr_np(libc::pthread_self(), &mut attr) != 0 {
            return None;
        }
        let mut addr: *mut libc::c_void = std::ptr::null_mut();
        let mut size: libc::size_t = 0;
        let rc = libc::pthread_attr_getstack(&attr, &mut addr, &mut size);
        libc::pthread_attr_destroy(&mut attr);
        if rc != 0 {
            return None;
        }
        // Stacks grow down on every target we build for (x86_64, aarch64).
        Some(sp.saturating_sub(addr as usize))
    }
}

/// Writes one byte per page of `chunks` stack frames, each `PREFAULT_CHUNK` large, so their
/// pages are resident (and locked, after mlockall) before the loop needs them.
#[inline(never)]
fn touch_stack(chunks: usize) {
    let mut buf = [0u8; PREFAULT_CHUNK];
    let mut i = 0;
    while i < PREFAULT_CHUNK {
        buf[i] = 1;
        i += PAGE;
    }
    std::hint::black_box(&mut buf);
    if chunks > 1 {
        touch_stack(chunks - 1);
    }
    // Keeps the frame alive across the recursive call (no tail call reuses it).
    std::hint::black_box(&buf);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unprivileged_default_reports_without_warnings() {
        let st = apply_with(&RtConfig::default(), PrivilegeMode::Real).expect("apply");
        assert!(st.warnings.is_empty(), "{:?}", st.warnings);
        // RT threads report 0 slack (the kernel never applies it to them).
        assert!(st.timer_slack_ns == 1 || (st.sched_fifo && st.timer_slack_ns == 0));
        assert!(st.stack_prefaulted_bytes >= RtConfig::default().prefault_stack_bytes);
        assert!(!st.memory_locked);
    }

    #[test]
    fn simulated_eperm_warns_per_item_and_carries_on() {
        let cfg = RtConfig::realtime(50, None);
        let st = apply_with(&cfg, PrivilegeMode::SimulateEperm).expect("apply");
        assert!(!st.memory_locked);
        assert!(!st.sched_fifo);
        assert_eq!(st.priority, None);
        assert_eq!(st.warnings.len(), 3, "{:?}", st.warnings);
        assert!(st.warnings.iter().any(|w| w.contains("mlockall")));
        assert!(st.warnings.iter().any(|w| w.contains("SCHED_FIFO")));
        assert!(st.warnings.iter().any(|w| w.contains("cpu_dma_latency")));
        assert_eq!(st.cpu_dma_latency_us, None);
        let json = serde_json::to_string(&st).expect("serialize");
        assert!(json.contains("\"warnings\""));
    }

    #[test]
    fn simulated_eperm_with_require_rt_is_an_error() {
        let cfg = RtConfig {
            require_rt: true,
            ..RtConfig::realtime(50, None)
        };
        match apply_with(&cfg, PrivilegeMode::SimulateEperm) {
            Err(RtError::NotGranted { item, reason }) => {
                assert_eq!(item, RtItem::MemoryLock);
                assert!(reason.contains("simulated"), "{reason}");
            }
            other => panic!("expected NotGranted, got {other:?}"),
        }
    }

    #[test]
    fn oversized_prefault_is_clamped_with_a_warning() {
        // A thread with a 256 KiB stack cannot pre-fault 4 MiB.
        let h = std::thread::Builder::new()
            .stack_size(256 * 1024)
            .spawn(|| {
                apply_with(
                    &RtConfig {
                        prefault_stack_bytes: 4 * 1024 * 1024,
                        ..RtConfig::default()
                    },
                    PrivilegeMode::Real,
                )
            })
            .expect("spawn");
        let st = h.join().expect("join").expect("apply");
        assert_eq!(st.warnings.len(), 1, "{:?}", st.warnings);
        assert!(st.warnings[0].contains("stack pre-fault"));
        assert!(st.stack_prefaulted_bytes < 256 * 1024);
    }
}
