//! The imperative shell shared by the three real-time processes (`plant-sim`, `sensors`,
//! `rt-controller`): the command-line contract with the supervisor, signal handling, the
//! real-time set-up, health messages and the report files. Nothing here runs inside a loop
//! body except [`StopFlag::is_set`] (an atomic load) and [`health`] (plain arithmetic).

use crate::{
    EscalationAction, MonitorConfig, MonitorCounters, MonitorReport, OverrunInjector,
    PeriodicTimer, RtConfig, RtError, RtLoop, RtStatus,
};
use msgs::{Header, HealthStats, ProcessKind, RunEnv};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Exit codes of a child process, read by the supervisor.
pub mod exit {
    /// Stopped on request.
    pub const OK: i32 = 0;
    /// Bad configuration or arguments (never restarted).
    pub const CONFIG: i32 = 2;
    /// `--require-rt` and real-time treatment was not granted (never restarted).
    pub const RT_NOT_GRANTED: i32 = 3;
    /// iceoryx2 set-up failed.
    pub const IPC: i32 = 4;
    /// The supervisor is gone.
    pub const ORPHANED: i32 = 5;
}

/// What every child gets from the supervisor on its command line.
#[derive(Debug, Clone, clap::Args)]
pub struct ChildArgs {
    /// Run id (every message carries it; others are refused).
    #[arg(long, value_parser = parse_u64)]
    pub run_id: u64,
    /// Run prefix: service names and iceoryx2 file names.
    #[arg(long)]
    pub prefix: String,
    /// The run's private iceoryx2 root directory.
    #[arg(long)]
    pub ipc_root: PathBuf,
    /// Shared start instant t0 (CLOCK_MONOTONIC ns): scenario time is `now - t0`.
    #[arg(long)]
    pub start_ns: u64,
    /// Run directory: reports go to `<run-dir>/proc/`.
    #[arg(long)]
    pub run_dir: PathBuf,
    /// Which start of this process this is (0 = first).
    #[arg(long, default_value_t = 0)]
    pub instance: u64,
    /// SCHED_FIFO priority 1..=99 of the loop thread (unset: SCHED_OTHER).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub priority: Option<u8>,
    /// CPU to pin the loop thread to.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// mlockall the process.
    #[arg(long)]
    pub lock_memory: bool,
    /// Exit (code 3) instead of warning when real-time treatment is not granted.
    #[arg(long)]
    pub require_rt: bool,
    /// Exit when the parent is not this process (the supervisor died before we started).
    #[arg(long)]
    pub supervisor_pid: Option<i32>,
    /// Every N-th cycle sleeps past the next period boundary (0 = never).
    #[arg(long, default_value_t = 0)]
    pub inject_overrun_every: u64,
    /// Overrun while the scenario time is in START+LEN (s), each cycle ending MS ms past
    /// the next boundary (0 = a tenth of the period): `START+LEN+MS`, repeatable (at most 8).
    #[arg(long = "inject-overrun-window", value_parser = parse_overrun_window)]
    pub inject_overrun_windows: Vec<(f64, f64, f64)>,
    /// Deadline as a share of the period.
    #[arg(long, default_value_t = 0.5)]
    pub deadline_fraction: f64,
    /// Consecutive misses that escalate.
    #[arg(long, default_value_t = 3)]
    pub escalate_after: u32,
    /// What an escalation does: warn or failsafe.
    #[arg(long, default_value = "failsafe", value_parser = ["warn", "failsafe"])]
    pub escalation: String,
}

/// `START+LEN+MS` (s, s, ms) with START >= 0, 0 < LEN <= 60 and 0 <= MS <= 1000.
pub fn parse_overrun_window(s: &str) -> Result<(f64, f64, f64), String> {
    let err = || {
        format!("overrun window `{s}`: expected START+LEN+MS with START >= 0 s, 0 < LEN <= 60 s and 0 <= MS <= 1000 ms")
    };
    let v: Vec<f64> = s
        .split('+')
        .map(|x| x.trim().parse::<f64>().map_err(|_| err()))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [a, l, ms]
            if a.is_finite()
                && a >= 0.0
                && l.is_finite()
                && l > 0.0
                && l <= 60.0
                && ms.is_finite()
                && (0.0..=1000.0).contains(&ms) =>
        {
            Ok((a, l, ms))
        }
        _ => Err(err()),
    }
}

fn parse_u64(s: &str) -> Result<u64, String> {
    let r = match s.strip_prefix("0x") {
        Some(h) => u64::from_str_radix(h, 16),
        None => s.parse(),
    };
    r.map_err(|e| format!("{s:?} is not a u64 (decimal or 0x hex): {e}"))
}

impl ChildArgs {
    pub fn run_env(&self) -> Result<RunEnv, msgs::RunEnvError> {
        RunEnv::new(self.run_id, &self.prefix, &self.ipc_root)
    }

    pub fn rt_config(&self) -> RtConfig {
        RtConfig {
            priority: self.priority,
            cpu: self.cpu,
            lock_memory: self.lock_memory,
            require_rt: self.require_rt,
            ..RtConfig::default()
        }
    }

    pub fn escalation_action(&self) -> EscalationAction {
        if self.escalation == "warn" {
            EscalationAction::Warn
        } else {
            EscalationAction::Failsafe
        }
    }

    /// The periodic loop: boundaries at `start_ns + phase_ns + k·period_ns`.
    pub fn rt_loop(&self, period_ns: u64, phase_ns: u64) -> Result<RtLoop, RtError> {
        let timer = PeriodicTimer::starting_at(self.start_ns.saturating_add(phase_ns), period_ns)?;
        RtLoop::new(
            timer,
            MonitorConfig {
                deadline_fraction: self.deadline_fraction,
                escalate_after: self.escalate_after,
                escalation: self.escalation_action(),
                ..MonitorConfig::new(period_ns)
            },
            self.overrun_injector(period_ns)?,
        )
    }

    /// `--inject-overrun-every` alone: every N-th cycle; with windows: every N-th (at least
    /// every) cycle inside them.
    pub fn overrun_injector(&self, period_ns: u64) -> Result<OverrunInjector, RtError> {
        if self.inject_overrun_windows.is_empty() {
            return Ok(OverrunInjector::every(self.inject_overrun_every, period_ns));
        }
        // All windows share one overshoot: the largest asked for.
        let ms = self
            .inject_overrun_windows
            .iter()
            .map(|w| w.2)
            .fold(0.0, f64::max);
        let overshoot = if ms > 0.0 {
            (ms * 1e6) as u64
        } else {
            period_ns / 10
        };
        let windows: Vec<(u64, u64)> = self
            .inject_overrun_windows
            .iter()
            .map(|(a, l, _)| {
                let a = self.start_ns.saturating_add((a * 1e9) as u64);
                (a, a.saturating_add((l * 1e9) as u64))
            })
            .collect();
        OverrunInjector::windowed(self.inject_overrun_every, overshoot, &windows).ok_or_else(|| {
            RtError::Config(quad_config::ConfigError::new(
                "--inject-overrun-window",
                format!("{} windows", windows.len()),
                "too many",
                format!("at most {}", crate::overrun::MAX_WINDOWS),
            ))
        })
    }

    pub fn report_path(&self, process: &str, what: &str) -> PathBuf {
        self.run_dir
            .join("proc")
            .join(format!("{process}.{}.{what}.json", self.instance))
    }
}

/// Set by SIGINT or SIGTERM; the loop checks it once per cycle and leaves cleanly.
#[derive(Debug, Clone)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    pub fn install() -> std::io::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, Arc::clone(&flag))?;
        }
        Ok(Self(flag))
    }

    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    pub fn set(&self) {
        self.0.store(true, Ordering::Relaxed)
    }
}

/// Process set-up before anything is created: files owner-only, and SIGTERM when the
/// supervisor dies (so a kill -9 of `quadctl` does not leave the children flying).
pub fn prepare_process(args: &ChildArgs) -> Result<(), i32> {
    // SAFETY: umask and prctl take plain integers.
    unsafe {
        libc::umask(0o077);
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGTERM as libc::c_ulong,
            0,
            0,
            0,
        );
    }
    if let Some(pid) = args.supervisor_pid {
        // SAFETY: getppid has no preconditions.
        if unsafe { libc::getppid() } != pid {
            return Err(exit::ORPHANED);
        }
    }
    Ok(())
}

/// Applies the real-time set-up and writes the status file the supervisor reads (one warning
/// for the whole run is printed there, not here). `Err` carries the exit code.
pub fn apply_rt(args: &ChildArgs, process: &str) -> Result<RtStatus, i32> {
    let status = match crate::apply(&args.rt_config()) {
        Ok(s) => s,
        Err(RtError::NotGranted { item, reason }) => {
            eprintln!("{process}: {item} not granted: {reason} (--require-rt)");
            let _ = write_json(
                &args.report_path(process, "status"),
                &serde_json::json!({ "error": format!("{item} not granted: {reason}") }),
            );
            return Err(exit::RT_NOT_GRANTED);
        }
        Err(e) => {
            eprintln!("{process}: {e}");
            return Err(exit::CONFIG);
        }
    };
    if let Err(e) = write_json(&args.report_path(process, "status"), &status) {
        eprintln!("{process}: cannot write status file: {e}");
    }
    Ok(status)
}

/// Writes JSON via a temporary file and a rename (a reader never sees half a file).
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension("json.tmp");
    let bytes = serde_json::to_vec_pretty(value).map_err(std::io::Error::other)?;
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}

/// Health counters of one process (allocation-free).
#[allow(clippy::too_many_arguments)]
pub fn health(
    run_id: u64,
    seq: u64,
    now_ns: u64,
    process: ProcessKind,
    instance: u64,
    c: &MonitorCounters,
    lateness: (u64, u64, u64),
    seq_gaps: u64,
    rejected: u64,
    faults: u64,
    mode: u8,
) -> HealthStats {
    let (p50, p99, max) = lateness;
    HealthStats {
        header: Header::new(run_id, seq, now_ns, now_ns),
        cycles: c.cycles,
        misses: c.misses.min(c.cycles),
        overruns: c.overruns.min(c.cycles),
        skipped_periods: c.skipped_periods,
        seq_gaps,
        rejected,
        lateness_p50_ns: p50,
        lateness_p99_ns: p99.max(p50),
        lateness_max_ns: max.max(p99).max(p50),
        faults,
        instance,
        process: process as u8,
        mode,
        reserved: [0; 6],
    }
}

/// Sequence accounting of one subscribed topic, for the report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct TopicStats {
    pub received: u64,
    pub gaps: u64,
    pub lost: u64,
    pub duplicates: u64,
    pub restarts: u64,
    /// Refused by validation (NaN, range, wrong run id, stale or future stamp).
    pub rejected: u64,
    pub stale: u64,
}

impl TopicStats {
    pub fn of<M: msgs::Message>(inbox: &msgs::Inbox<M>) -> Self {
        Self {
            received: inbox.seq.received,
            gaps: inbox.seq.gaps,
            lost: inbox.seq.lost,
            duplicates: inbox.seq.duplicates,
            restarts: inbox.seq.restarts,
            rejected: inbox.rejected,
            stale: inbox.stale,
        }
    }
}

/// The report a process writes when it stops.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessReport<E: Serialize> {
    pub process: String,
    pub instance: u64,
    pub pid: u32,
    pub rt_status: RtStatus,
    pub monitor: MonitorReport,
    pub injected_overruns: u64,
    /// Injected cycles the monitor flagged as overruns (must equal `injected_overruns`).
    pub injected_flagged: u64,
    /// Health messages that could not be sent.
    pub health_send_errors: u64,
    pub topics: std::collections::BTreeMap<String, TopicStats>,
    pub extra: E,
}
