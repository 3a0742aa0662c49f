//! The clocks a process reads, in three layers:
//!
//! - **raw**: CLOCK_MONOTONIC, what the kernel sleeps on;
//! - **host**: raw, run `skew` faster. The skew is 0 except in tests that need two hosts whose
//!   crystals disagree (a time namespace shifts a clock but cannot skew it): set
//!   [`CLOCK_SKEW_ENV`] (ppm) and every process that calls [`init_from_env`] runs its host
//!   clock that much fast;
//! - **run**: host minus the run-clock offset D(host). D is 0 on one host and on the controller
//!   side of a split run. On the plant side the bridge steers D so that the run clock keeps the
//!   controller's rate (issue 15): the plant's boundaries, and every stamp and deadline on that
//!   side, stay where the controller expects them however long the run, instead of sliding by
//!   the crystals' rate difference (10 ppm eats the 2.5 ms slack in about 250 s).
//!
//! [`now_ns`] is the run clock; sleeps and waits convert it back to raw. D is a line
//! `offset + rate·(host − anchor)`, changed a few times a second by one writer and read by any
//! thread without a lock (a sequence counter; a reader that keeps meeting a write falls back
//! to the newest offset alone).

use quad_config::ConfigError;
use std::sync::atomic::{fence, AtomicI64, AtomicU64, Ordering};

/// Environment variable: the host clock's skew against CLOCK_MONOTONIC (ppm, tests only).
pub const CLOCK_SKEW_ENV: &str = "QUAD_CLOCK_SKEW_PPM";
/// Largest |skew| accepted (ppm): two crystals disagree by tens of ppm.
pub const MAX_SKEW_PPM: f64 = 1000.0;
/// Largest |rate| of the run-clock offset (ppm): a faster slew would be a step, not a rate.
pub const MAX_RATE_PPM: f64 = 1000.0;

const NS_PER_S: u64 = 1_000_000_000;
const PPB: i128 = 1_000_000_000;

static SKEW_PPB: AtomicI64 = AtomicI64::new(0);

pub use msgs::RunOffset;

/// The process's run-clock offset (one writer at a time; readers lock-free).
struct RunOffsetCell {
    seq: AtomicU64,
    anchor: AtomicU64,
    offset: AtomicI64,
    rate: AtomicI64,
}

static RUN: RunOffsetCell = RunOffsetCell {
    seq: AtomicU64::new(0),
    anchor: AtomicU64::new(0),
    offset: AtomicI64::new(0),
    rate: AtomicI64::new(0),
};

/// Sets the run clock's offset from the host clock (the plant side's bridge, and the processes
/// following its `run_clock` topic). Allocation-free.
pub fn set_run_offset(o: RunOffset) {
    RUN.seq.fetch_add(1, Ordering::Relaxed);
    fence(Ordering::Release);
    RUN.anchor.store(o.anchor_host_ns, Ordering::Relaxed);
    RUN.offset.store(o.offset_ns, Ordering::Relaxed);
    RUN.rate.store(o.rate_ppb, Ordering::Relaxed);
    RUN.seq.fetch_add(1, Ordering::Release);
}

/// The run clock's offset now in force.
pub fn run_offset() -> RunOffset {
    for _ in 0..16 {
        let s1 = RUN.seq.load(Ordering::Acquire);
        if s1 % 2 == 1 {
            std::hint::spin_loop();
            continue;
        }
        let o = RunOffset {
            anchor_host_ns: RUN.anchor.load(Ordering::Relaxed),
            offset_ns: RUN.offset.load(Ordering::Relaxed),
            rate_ppb: RUN.rate.load(Ordering::Relaxed),
        };
        fence(Ordering::Acquire);
        if RUN.seq.load(Ordering::Relaxed) == s1 {
            return o;
        }
    }
    // A writer kept interrupting: its newest offset, without the rate (off by the rate times
    // the time since its anchor, well under a µs between updates).
    RunOffset {
        anchor_host_ns: 0,
        offset_ns: RUN.offset.load(Ordering::Relaxed),
        rate_ppb: 0,
    }
}

/// Reads [`CLOCK_SKEW_ENV`] (once, at start-up: it allocates). Unset or empty is no skew.
pub fn init_from_env() -> Result<(), ConfigError> {
    let Ok(v) = std::env::var(CLOCK_SKEW_ENV) else {
        return Ok(());
    };
    if v.trim().is_empty() {
        return Ok(());
    }
    let ppm: f64 = v.trim().parse().map_err(|_| {
        ConfigError::new(
            CLOCK_SKEW_ENV,
            &v,
            "not a number",
            format!("-{MAX_SKEW_PPM}..={MAX_SKEW_PPM} ppm"),
        )
    })?;
    set_skew_ppm(ppm)
}

/// Runs this process's host clock `ppm` fast (tests).
pub fn set_skew_ppm(ppm: f64) -> Result<(), ConfigError> {
    if !(ppm.is_finite() && ppm.abs() <= MAX_SKEW_PPM) {
        return Err(ConfigError::new(
            CLOCK_SKEW_ENV,
            ppm,
            "out of range",
            format!("-{MAX_SKEW_PPM}..={MAX_SKEW_PPM} ppm"),
        ));
    }
    SKEW_PPB.store((ppm * 1e3).round() as i64, Ordering::Relaxed);
    Ok(())
}

/// The host clock's skew (ppm).
pub fn skew_ppm() -> f64 {
    SKEW_PPB.load(Ordering::Relaxed) as f64 * 1e-3
}

/// CLOCK_MONOTONIC (vDSO: no system call, no allocation).
pub fn raw_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64) * NS_PER_S + ts.tv_nsec as u64
}

fn host_of_raw(raw: u64) -> u64 {
    host_of_raw_at(raw, SKEW_PPB.load(Ordering::Relaxed))
}

fn host_of_raw_at(raw: u64, s: i64) -> u64 {
    if s == 0 {
        return raw;
    }
    (raw as i128 + raw as i128 * s as i128 / PPB).max(0) as u64
}

/// The raw time at which the host clock reads `host` (rounded up: never before it).
fn raw_of_host(host: u64) -> u64 {
    raw_of_host_at(host, SKEW_PPB.load(Ordering::Relaxed))
}

fn raw_of_host_at(host: u64, s: i64) -> u64 {
    let s = s as i128;
    if s == 0 {
        return host;
    }
    let den = PPB + s;
    let num = host as i128 * PPB;
    ((num + den - 1) / den).max(0) as u64 + 1
}

/// The host clock: what two hosts' clock exchanges measure (ns).
pub fn host_now_ns() -> u64 {
    host_of_raw(raw_now_ns())
}

/// The run clock (ns): what every stamp, boundary and deadline of a run is on.
pub fn now_ns() -> u64 {
    let h = host_now_ns();
    let d = run_offset();
    if d.is_zero() {
        return h;
    }
    (h as i128 - d.at(h) as i128).max(0) as u64
}

/// The raw CLOCK_MONOTONIC instant at which the run clock reads `run_ns` (never before it).
pub fn raw_of_run(run_ns: u64) -> u64 {
    let d = run_offset();
    let h = d.host_of(run_ns);
    let raw = raw_of_host(h);
    if d.is_zero() {
        raw
    } else {
        raw + 1
    }
}

/// Sleeps until the run clock reaches `target_ns`. A signal (EINTR) sleeps again to the same
/// target, so the caller never wakes early; a target in the past returns at once.
pub fn sleep_until_ns(target_ns: u64) {
    loop {
        let raw = raw_of_run(target_ns);
        let ts = libc::timespec {
            tv_sec: (raw / NS_PER_S) as libc::time_t,
            tv_nsec: (raw % NS_PER_S) as libc::c_long,
        };
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number itself. Only EINTR is retried: any other
        // error (EINVAL cannot happen with a normalized timespec) must not turn into a spin.
        // The offset may have moved during the sleep: a wake short of the target sleeps on.
        if rc != libc::EINTR && (rc != 0 || now_ns() >= target_ns) {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skew_out_of_range_is_refused_by_name() {
        let e = set_skew_ppm(2000.0).expect_err("refused");
        let s = e.to_string();
        assert!(s.contains(CLOCK_SKEW_ENV) && s.contains("2000"), "{s}");
        assert!(set_skew_ppm(f64::NAN).is_err());
    }

    #[test]
    fn raw_and_host_round_trip_without_waking_early() {
        let h = 7_000_000_000_000u64;
        for s in [0i64, 100_000, -250_000] {
            let raw = raw_of_host_at(h, s);
            assert!(host_of_raw_at(raw, s) >= h, "skew {s}");
            assert!(host_of_raw_at(raw, s) - h <= 3, "skew {s}");
        }
    }
}
