//! The periodic loop's invariants: injected overruns are all flagged, escalation fires once
//! per streak, a stall is skipped rather than caught up with a burst, and a refused RT set-up
//! warns (or errors with `require_rt`).
//!
//! Only counts and invariants are asserted: this VM stalls 10–190 ms at random, so a host
//! stall may add misses (allowed and reported) but can never remove an injected one.

use rt_runtime::{
    EscalationAction, MonitorConfig, OverrunInjector, PeriodicTimer, PrivilegeMode, RtConfig,
    RtError, RtItem, RtLoop, SIMULATE_EPERM_ENV,
};
use std::process::Command;

const PERIOD_NS: u64 = 2_000_000;

fn rt_loop(every: u64, escalate_after: u32, escalation: EscalationAction) -> RtLoop {
    RtLoop::new(
        PeriodicTimer::new(PERIOD_NS).expect("timer"),
        MonitorConfig {
            deadline_fraction: 0.5,
            escalate_after,
            escalation,
            ..MonitorConfig::new(PERIOD_NS)
        },
        OverrunInjector::every(every, PERIOD_NS),
    )
    .expect("loop")
}

#[test]
fn every_injected_overrun_is_flagged_and_counted() {
    const CYCLES: u64 = 200;
    const EVERY: u64 = 4;
    let mut l = rt_loop(EVERY, 3, EscalationAction::Warn);
    let mut flagged = 0;
    for _ in 0..CYCLES {
        let before = l.injector.injected();
        let (_wake, v) = l.run_cycle(|_| None);
        if l.injector.injected() > before {
            assert!(
                v.missed,
                "an injected cycle was not flagged as a miss: {v:?}"
            );
            assert!(
                v.overrun,
                "an injected cycle was not flagged as an overrun: {v:?}"
            );
            flagged += 1;
        }
    }
    let c = l.monitor.counters();
    assert_eq!(l.injector.injected(), CYCLES / EVERY);
    assert_eq!(flagged, CYCLES / EVERY);
    assert_eq!(c.cycles, CYCLES);
    assert!(c.misses >= flagged && c.overruns >= flagged, "{c:?}");
    eprintln!(
        "injected {flagged}; counted misses {} (+{} from the host), overruns {} (+{}), skipped {}",
        c.misses,
        c.misses - flagged,
        c.overruns,
        c.overruns - flagged,
        c.skipped_periods
    );
}

#[test]
fn escalation_fires_once_when_the_streak_reaches_the_limit() {
    const CYCLES: u32 = 20;
    const LIMIT: u32 = 5;
    // Every cycle overruns, so the streak cannot be broken by the host.
    let mut l = rt_loop(1, LIMIT, EscalationAction::Failsafe);
    let mut fired = Vec::new();
    for i in 1..=CYCLES {
        let (_, v) = l.run_cycle(|_| None);
        assert!(v.missed && v.overrun, "{v:?}");
        assert_eq!(v.consecutive_misses, i);
        if let Some(action) = v.escalation {
            assert_eq!(action, EscalationAction::Failsafe);
            fired.push(i);
        }
    }
    assert_eq!(
        fired,
        vec![LIMIT],
        "escalation must fire once, at the limit"
    );
    let c = l.monitor.counters();
    assert_eq!(c.escalations, 1);
    assert_eq!(c.misses, u64::from(CYCLES));
    assert_eq!(c.max_consecutive_misses, CYCLES);
    assert_eq!(l.injector.injected(), u64::from(CYCLES));
}

#[test]
fn a_stall_is_skipped_not_caught_up_with_a_burst() {
    const STALL_NS: u64 = 50_000_000;
    let mut timer = PeriodicTimer::new(PERIOD_NS).expect("timer");
    for _ in 0..5 {
        timer.wait_next();
    }
    let stalled = timer.wait_next();
    rt_runtime::sleep_until_ns(stalled.woke_ns + STALL_NS);
    let stall_end = rt_runtime::now_ns();

    let after = timer.wait_next();
    let stalled_periods = STALL_NS / PERIOD_NS; // boundaries that passed during the stall
    assert!(
        after.skipped >= stalled_periods,
        "skipped {} < {stalled_periods}: {after:?}",
        after.skipped
    );
    assert_eq!(after.index, stalled.index + 1 + after.skipped);
    assert_eq!(
        after.scheduled_ns,
        timer.start_ns() + after.index * PERIOD_NS,
        "off the period grid"
    );
    assert!(
        after.scheduled_ns > stall_end,
        "woke for a boundary inside the stall (catch-up burst): {after:?}"
    );
    // No burst afterwards either: every later wake belongs to a boundary after the stall,
    // and each boundary is either run or counted as skipped.
    let mut prev = after;
    for _ in 0..5 {
        let w = timer.wait_next();
        assert!(w.scheduled_ns > stall_end, "{w:?}");
        assert_eq!(w.scheduled_ns, timer.start_ns() + w.index * PERIOD_NS);
        assert_eq!(w.index, prev.index + 1 + w.skipped);
        prev = w;
    }
}

#[test]
fn skipped_periods_reach_the_monitor() {
    let mut l = rt_loop(0, 3, EscalationAction::Warn);
    l.run_cycle(|w| {
        rt_runtime::sleep_until_ns(w.woke_ns + 10 * PERIOD_NS);
        None
    });
    let (w, _) = l.run_cycle(|_| None);
    assert!(w.skipped >= 9, "{w:?}");
    assert!(l.monitor.counters().skipped_periods >= 9);
    assert!(l.monitor.counters().overruns >= 1);
}

#[test]
fn simulated_eperm_warns_per_item_and_runs() {
    let cfg = RtConfig::realtime(80, Some(0));
    let st = rt_runtime::apply_with(&cfg, PrivilegeMode::SimulateEperm).expect("must carry on");
    assert!(!st.sched_fifo);
    assert!(!st.memory_locked);
    assert_eq!(st.pinned_cpu, Some(0), "pinning needs no privilege");
    assert_eq!(st.warnings.len(), 3, "{:?}", st.warnings);
    assert!(st.warnings.iter().any(|w| w.contains("mlockall")));
    assert!(st.warnings.iter().any(|w| w.contains("SCHED_FIFO")));
    assert!(st.warnings.iter().any(|w| w.contains("cpu_dma_latency")));
    assert_eq!(st.cpu_dma_latency_us, None);

    let strict = RtConfig {
        require_rt: true,
        ..cfg
    };
    assert!(matches!(
        rt_runtime::apply_with(&strict, PrivilegeMode::SimulateEperm),
        Err(RtError::NotGranted { .. })
    ));
}

static SIGNALS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

extern "C" fn on_sigusr1(_: libc::c_int) {
    SIGNALS.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
}

#[test]
fn a_signal_during_the_sleep_does_not_wake_the_loop_early() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    // SAFETY: installs a handler that only touches an atomic (async-signal-safe).
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_sigusr1 as extern "C" fn(libc::c_int) as usize;
        libc::sigemptyset(&mut sa.sa_mask);
        assert_eq!(libc::sigaction(libc::SIGUSR1, &sa, std::ptr::null_mut()), 0);
    }
    // SAFETY: pthread_self has no preconditions.
    let me = unsafe { libc::pthread_self() } as usize;
    let done = Arc::new(AtomicBool::new(false));
    let d = done.clone();
    let signaler = std::thread::spawn(move || {
        while !d.load(Ordering::SeqCst) {
            // SAFETY: `me` is the sleeping thread, alive until `done` is set.
            unsafe { libc::pthread_kill(me as libc::pthread_t, libc::SIGUSR1) };
            rt_runtime::sleep_until_ns(rt_runtime::now_ns() + 1_000_000);
        }
    });
    // Sleep until at least one signal landed during a sleep; no wake may be early.
    let mut interrupted = false;
    for _ in 0..50 {
        let before = SIGNALS.load(Ordering::SeqCst);
        let target = rt_runtime::now_ns() + 20_000_000;
        rt_runtime::sleep_until_ns(target);
        assert!(rt_runtime::now_ns() >= target, "woke early after EINTR");
        if SIGNALS.load(Ordering::SeqCst) > before {
            interrupted = true;
            break;
        }
    }
    done.store(true, Ordering::SeqCst);
    signaler.join().expect("signaler");
    assert!(interrupted, "no signal arrived during 50 sleeps");
}

// ---- child-process checks: the real OS calls, without disturbing this test process ----

const CHILD_ENV: &str = "RT_LOOP_CHILD";

/// Runs `child_entry` of this test binary in a child process in `mode`, returns its stdout.
fn run_child(mode: &str, extra_env: &[(&str, &str)]) -> String {
    let exe = std::env::current_exe().expect("current exe");
    let mut cmd = Command::new(exe);
    cmd.args([
        "child_entry",
        "--exact",
        "--nocapture",
        "--test-threads",
        "1",
    ])
    .env(CHILD_ENV, mode);
    for (k, v) in extra_env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("spawn child");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "child {mode} failed: {}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn tagged<'a>(stdout: &'a str, tag: &str) -> Option<&'a str> {
    // The harness prints "test child_entry ... " on the same line as the first output.
    stdout
        .lines()
        .find_map(|l| l.find(tag).map(|i| &l[i + tag.len()..]))
}

fn status_json(stdout: &str) -> serde_json::Value {
    let line = tagged(stdout, "RTSTATUS ").unwrap_or_else(|| panic!("no status in {stdout}"));
    serde_json::from_str(line).expect("status json")
}

fn warnings(v: &serde_json::Value) -> Vec<String> {
    v["warnings"]
        .as_array()
        .expect("warnings array")
        .iter()
        .map(|w| w.as_str().unwrap_or_default().to_string())
        .collect()
}

/// Drops what makes RT possible: RLIMIT_RTPRIO = RLIMIT_MEMLOCK = 0 and, as root, the uid
/// (root ignores rlimits through its capabilities). Returns whether privileges are gone.
fn drop_privileges() -> bool {
    let zero = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: plain system calls with valid arguments.
    unsafe {
        libc::setrlimit(libc::RLIMIT_RTPRIO, &zero);
        libc::setrlimit(libc::RLIMIT_MEMLOCK, &zero);
        if libc::geteuid() == 0 && (libc::setgid(65534) != 0 || libc::setuid(65534) != 0) {
            return false;
        }
        libc::geteuid() != 0
    }
}

#[test]
fn child_entry() {
    let Ok(mode) = std::env::var(CHILD_ENV) else {
        return; // only does something when spawned by the tests below
    };
    let cfg = RtConfig::realtime(10, None);
    match mode.as_str() {
        "env" => {
            let st = rt_runtime::apply(&cfg).expect("apply");
            println!("RTSTATUS {}", serde_json::to_string(&st).expect("json"));
        }
        "dropped" => {
            let dropped = drop_privileges();
            println!("DROPPED {dropped}");
            let st = rt_runtime::apply(&cfg).expect("apply must warn, not fail");
            println!("RTSTATUS {}", serde_json::to_string(&st).expect("json"));
            let strict = RtConfig {
                require_rt: true,
                ..cfg
            };
            match rt_runtime::apply(&strict) {
                Err(RtError::NotGranted { item, reason }) => {
                    println!("RTERROR {item:?}: {reason}")
                }
                Err(e) => println!("RTERROR other: {e}"),
                Ok(st) => println!("RTOK {}", serde_json::to_string(&st).expect("json")),
            }
        }
        "real" => {
            let st = rt_runtime::apply(&cfg).expect("apply");
            println!("RTSTATUS {}", serde_json::to_string(&st).expect("json"));
        }
        other => panic!("unknown child mode {other}"),
    }
}

#[test]
fn env_var_simulates_eperm_in_a_child() {
    let out = run_child("env", &[(SIMULATE_EPERM_ENV, "1")]);
    let st = status_json(&out);
    assert_eq!(st["sched_fifo"], false);
    assert_eq!(st["memory_locked"], false);
    let w = warnings(&st);
    assert_eq!(w.len(), 3, "{w:?}");
    assert!(w.iter().all(|w| w.contains("simulated")), "{w:?}");
}

#[test]
fn real_eperm_without_privileges_warns_and_strict_mode_refuses() {
    let out = run_child("dropped", &[]);
    if tagged(&out, "DROPPED ") != Some("true") {
        eprintln!("could not drop privileges here; real EPERM path not exercised:\n{out}");
        return;
    }
    let st = status_json(&out);
    assert_eq!(st["sched_fifo"], false);
    assert_eq!(st["priority"], serde_json::Value::Null);
    assert_eq!(st["memory_locked"], false);
    let w = warnings(&st);
    assert_eq!(w.len(), 3, "one warning per refused item: {w:?}");
    assert!(w
        .iter()
        .any(|w| w.starts_with(&RtItem::WakeLatency.to_string())));
    assert!(w
        .iter()
        .any(|w| w.starts_with(&RtItem::MemoryLock.to_string())));
    assert!(w
        .iter()
        .any(|w| w.starts_with(&RtItem::Scheduler.to_string())));
    assert!(w.iter().all(|w| !w.contains("simulated")), "{w:?}");
    let err = tagged(&out, "RTERROR ").unwrap_or_else(|| panic!("strict mode ran: {out}"));
    assert!(err.starts_with("MemoryLock"), "{err}");
}

#[test]
fn granted_or_warned_never_assumed() {
    // As root this is granted, without privileges it is refused: either way the status says
    // which, and a requested item is never silently missing.
    let out = run_child("real", &[]);
    let st = status_json(&out);
    let w = warnings(&st);
    let fifo = st["sched_fifo"].as_bool().expect("bool");
    let sched_warned = w
        .iter()
        .any(|w| w.starts_with(&RtItem::Scheduler.to_string()));
    // No warning means granted exactly as asked; not granted means warned.
    assert!(sched_warned || (fifo && st["priority"] == 10), "{st}");
    let locked = st["memory_locked"].as_bool().expect("bool");
    let lock_warned = w
        .iter()
        .any(|w| w.starts_with(&RtItem::MemoryLock.to_string()));
    assert_ne!(locked, lock_warned, "{st}");
    // The wake-up latency request is in force (read back) exactly when it was not refused.
    let held = st["cpu_dma_latency_us"] == 0;
    let wake_warned = w
        .iter()
        .any(|w| w.starts_with(&RtItem::WakeLatency.to_string()));
    assert_ne!(held, wake_warned, "{st}");
    // Linux reports 0 slack for RT threads (the kernel never applies slack to them).
    let slack = st["timer_slack_ns"].as_u64().expect("u64");
    assert!(slack == 1 || (fifo && slack == 0), "{st}");
}
