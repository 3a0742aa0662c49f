//! The run clock with a skewed host clock and a steered offset (issue 15): its rate is what the
//! two say, it never runs backwards, and sleeps and waits on it never end early. Its own test
//! binary: the skew and the offset are process-wide.

use rt_runtime::clock::{
    host_now_ns, now_ns, raw_now_ns, set_run_offset, set_skew_ppm, sleep_until_ns,
};
use rt_runtime::{wait_readable, PeriodicTimer, Readiness, RunOffset};

#[test]
fn a_skewed_and_steered_run_clock_keeps_its_rate_and_never_wakes_early() {
    set_skew_ppm(250.0).expect("skew");
    let h0 = host_now_ns();
    // D grows 400 ppm from 3 ms: the run clock runs 400 ppm slow against the host clock.
    set_run_offset(RunOffset {
        anchor_host_ns: h0,
        offset_ns: 3_000_000,
        rate_ppb: 400_000,
    });
    let (r0, v0, hh0) = (raw_now_ns(), now_ns(), host_now_ns());
    assert!(
        (hh0 as i128 - v0 as i128 - 3_000_000).abs() < 10_000,
        "run = host − D"
    );
    let mut prev = v0;
    for _ in 0..10_000 {
        let v = now_ns();
        assert!(v >= prev, "the run clock went back");
        prev = v;
    }
    // Sleeps on the run clock end at or after their target.
    for k in 1..=20u64 {
        let target = now_ns() + k * 1_000_000;
        sleep_until_ns(target);
        assert!(now_ns() >= target, "woke early at step {k}");
    }
    // A periodic timer's wakes are on its boundaries of the run clock, never before them.
    let mut t = PeriodicTimer::new(2_000_000).expect("timer");
    for _ in 0..10 {
        let w = t.wait_next();
        assert!(w.woke_ns >= w.scheduled_ns);
    }
    // A wait that times out has waited its whole timeout on the run clock.
    let mut fds = [0i32; 2];
    // SAFETY: a valid array of two descriptors.
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
    let before = now_ns();
    assert_eq!(wait_readable(fds[0], 3_000_000), Readiness::TimedOut);
    assert!(now_ns() >= before + 3_000_000, "the wait ended early");
    // SAFETY: closing the two descriptors made above.
    unsafe {
        libc::close(fds[0]);
        libc::close(fds[1]);
    }
    // The rates, from the clock readings themselves (not from how long anything took).
    let (r1, v1, hh1) = (raw_now_ns(), now_ns(), host_now_ns());
    let host_rate = (hh1 - hh0) as f64 / (r1 - r0) as f64 - 1.0;
    let run_rate = (v1 - v0) as f64 / (hh1 - hh0) as f64 - 1.0;
    eprintln!(
        "host {:.1} ppm against raw, run {:.1} ppm against host",
        host_rate * 1e6,
        run_rate * 1e6
    );
    assert!((host_rate * 1e6 - 250.0).abs() < 5.0, "{host_rate}");
    assert!((run_rate * 1e6 + 400.0).abs() < 5.0, "{run_rate}");
}
