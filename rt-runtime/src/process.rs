//! The imperative shell shared by the three real-time processes (`plant-sim`, `sensors`,
//! `rt-controller`): the command-line contract with the supervisor, signal handling, the
//! real-time set-up, health messages and the report files. Nothing here runs inside a loop
//! body except [`StopFlag::is_set`] (an atomic load) and [`health`] (plain arithmetic).

use crate::realtime::ProcessRealtime;
use crate::{MonitorCounters, MonitorReport, PeriodicTimer, RtError, RtLoop, RtStatus};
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

/// What every child gets from the supervisor on its command line: ids and paths only. The
/// rest (priorities, CPUs, deadlines, escalation, the stale policies, injected overruns) is
/// in the run's effective scenario, `--scenario`, where each process reads its own sections.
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
    /// The run's effective scenario (TOML, with its `[realtime]` section complete), written
    /// by the supervisor into the run directory.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Which start of this process this is (0 = first).
    #[arg(long, default_value_t = 0)]
    pub instance: u64,
    /// Exit when the parent is not this process (the supervisor died before we started).
    #[arg(long)]
    pub supervisor_pid: Option<i32>,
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

    /// The effective scenario's text (exit code on failure, the reason printed).
    pub fn read_scenario(&self, process: &str) -> Result<String, i32> {
        std::fs::read_to_string(&self.scenario).map_err(|e| {
            eprintln!("{process}: scenario {}: {e}", self.scenario.display());
            exit::CONFIG
        })
    }

    /// The periodic loop: boundaries at `start_ns + phase_ns + k·period_ns`.
    pub fn rt_loop(
        &self,
        rt: &ProcessRealtime,
        period_ns: u64,
        phase_ns: u64,
    ) -> Result<RtLoop, RtError> {
        let timer = PeriodicTimer::starting_at(self.start_ns.saturating_add(phase_ns), period_ns)?;
        let injector = rt
            .overrun_injector(self.start_ns, period_ns)
            .ok_or_else(|| {
                RtError::Config(quad_config::ConfigError::new(
                    "overrun_windows",
                    rt.overrun_windows.len(),
                    "too many",
                    format!("at most {}", crate::overrun::MAX_WINDOWS),
                ))
            })?;
        RtLoop::new(timer, rt.monitor_config(period_ns), injector)
    }

    pub fn report_path(&self, process: &str, what: &str) -> PathBuf {
        self.run_dir
            .join("proc")
            .join(format!("{process}.{}.{what}.json", self.instance))
    }

    /// `proc/<process>.<instance>.<what>.hgrm`: one histogram of the monitor, at exit.
    pub fn hgrm_path(&self, process: &str, what: &str) -> PathBuf {
        self.run_dir
            .join("proc")
            .join(format!("{process}.{}.{what}.hgrm", self.instance))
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
    // A test's clock skew (inherited from the supervisor), before any stamp is taken.
    crate::clock::init_from_env().map_err(|e| {
        eprintln!("{e}");
        exit::CONFIG
    })?;
    Ok(())
}

/// Applies the real-time set-up and writes the status file the supervisor reads (one warning
/// for the whole run is printed there, not here). `Err` carries the exit code.
pub fn apply_rt(args: &ChildArgs, rt: &ProcessRealtime, process: &str) -> Result<RtStatus, i32> {
    let status = match crate::apply(&rt.rt_config()) {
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
