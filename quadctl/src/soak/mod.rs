//! Soak tests: a repeating mission for hours (lockstep) with a deliberately bad GPS and
//! injected faults; invariants checked continuously, one report window every 10 s flushed to
//! disk so an abnormal stop loses at most the window in progress.

pub mod config;
pub mod monitor;
pub mod proc_stats;
pub mod realtime;
pub mod split;
pub mod writer;

pub use config::{
    expected_reaction, parse_duration, parse_outage, Reaction, ReactionLimits, SoakConfig,
};
pub use monitor::{SoakMonitor, SoakReport, Violation, WindowReport};

use crate::lockstep::Lockstep;
use anyhow::Result;
use control_core::controller::ControllerKind;
use scenario::Scenario;
use std::path::Path;
use std::time::Instant;

/// Seconds after an outage or fault during which a failsafe still counts as expected
/// (reacquisition and leaving the failsafe take some GPS samples).
pub const RECOVERY_S: f64 = 2.0;

/// A lockstep soak of ADRC on the looped mission; writes the report into `out` as it goes.
/// `progress` is called once per window with (the window, the report so far). With `record`,
/// also its flight record (`out/run.mcap`, replayable by `quadctl replay out`), whose counts
/// are returned beside the report.
pub fn run_lockstep(
    base: &Scenario,
    cfg: &SoakConfig,
    out: &Path,
    record: bool,
    mut progress: impl FnMut(&WindowReport, &SoakReport),
) -> Result<(SoakReport, Option<flight_record::RecordStats>)> {
    let scenario = cfg.scenario(base);
    scenario
        .validate()
        .map_err(|e| anyhow::anyhow!("soak scenario: {e}"))?;
    cfg.lockstep_faults_only().map_err(anyhow::Error::msg)?;
    // The controller process's task: its failsafe entries and exits are the reactions.
    let mut sim = Lockstep::new(&scenario, ControllerKind::Adrc)?;
    if record {
        sim.record_to(&out.join(crate::realtime::flight_log::FILE))?;
    }
    let period = 1.0 / scenario.controller.rate_hz;
    let timeout = scenario.estimator.gps_timeout_s;
    let gps = scenario.sensors.gps_config();
    // The controller process's staleness limit.
    let stale_periods =
        crate::realtime::setup::controller_task_config(&scenario, ControllerKind::Adrc)
            .stale_periods;
    let limits = ReactionLimits {
        gps_timeout: timeout,
        gps_max_gap: gps.period_s + gps.jitter_s,
        gps_latency: gps.latency_s,
        control_period: period,
        imu_period: 1.0 / scenario.sensors.imu_config().rate_hz,
        stale_periods,
    };
    let mut monitor = SoakMonitor::new(
        cfg.window_s,
        cfg.error_bound_m,
        cfg.expected_windows(RECOVERY_S, &limits),
        &cfg.gps_outages,
    );
    expect_sensor_fault_reactions(&mut monitor, &cfg.faults.faults, &limits);
    // 10 Hz rows in the soak CSV.
    let decimate = (scenario.controller.rate_hz / 10.0).round().max(1.0) as u64;
    let mut writer = writer::SoakWriter::create(out, decimate)?;
    let me = std::process::id();
    let started = Instant::now();
    let report = |m: &SoakMonitor, done: bool, wall: f64| {
        m.report(
            &scenario.name,
            "lockstep-task",
            cfg.seed,
            cfg.duration_s,
            done,
            wall,
        )
    };
    let mut stopped_early = false;
    while let Some(s) = sim.next_sample() {
        for g in sim.take_gps() {
            if g.accepted {
                monitor.note_fix(g.stamp, timeout, period);
            }
        }
        if monitor.window_due(s.t) {
            let wall = started.elapsed().as_secs_f64();
            let w = monitor.close_window(proc_stats::rss_kib(me), proc_stats::open_fds(me), wall);
            let r = report(&monitor, false, wall);
            writer.window(&w, &r)?;
            progress(&w, &r);
        }
        let violated = monitor.observe(&s);
        writer.sample(&s)?;
        if violated && cfg.fail_fast {
            stopped_early = true;
            break;
        }
    }
    if let Some(t) = sim.diverged_at {
        monitor.diverged(t);
    }
    let wall = started.elapsed().as_secs_f64();
    let w = monitor.close_window(proc_stats::rss_kib(me), proc_stats::open_fds(me), wall);
    let done = !stopped_early && sim.diverged_at.is_none();
    let r = report(&monitor, done, wall);
    writer.window(&w, &r)?;
    progress(&w, &r);
    let stats = match sim.finish_record() {
        Some(stats) => {
            let stats = stats?;
            crate::lockstep_record::write_replay_files(
                out,
                &scenario,
                ControllerKind::Adrc,
                &stats,
            )?;
            Some(stats)
        }
        None => None,
    };
    Ok((r, stats))
}

/// Registers the expected reaction of every sensor fault (GPS, IMU, magnetometer, barometer)
/// and link loss or delay with the monitor (lockstep and real time judge them alike, on the controller's time).
fn expect_sensor_fault_reactions(
    monitor: &mut SoakMonitor,
    faults: &[sensors::faults::Fault],
    limits: &ReactionLimits,
) {
    // A link cut is judged by the real-time soak from the moment its rule was in place.
    let judged_here = |f: &&sensors::faults::Fault| {
        f.target.is_sensor()
            || (f.target == sensors::faults::Target::Link
                && f.kind != sensors::faults::FaultKind::Cut)
    };
    for f in faults.iter().filter(judged_here) {
        let expectation = match expected_reaction(f, limits) {
            Reaction::FailsafeWithin(d) => monitor::Expectation::FailsafeBy(f.t + d),
            Reaction::NoFailsafe => monitor::Expectation::NoFailsafe,
            Reaction::Allowed => monitor::Expectation::Allowed,
        };
        monitor.expect_fault(config::describe(f), f.t, f.t + f.duration, expectation);
    }
}
