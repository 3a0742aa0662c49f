//! Measurement 1: the cost of one full 100 Hz controller step, and of one plant RK4 step.
//!
//! The loop is `quadctl::lockstep`'s with emulated sensors: the plant integrates at 1 kHz, the
//! IMU and GPS emulators sample it, and the controller reads only the estimator. Per control
//! step the timed work is everything the real controller process does with its inputs:
//! `Estimator::on_gps` for each GPS fix that arrived since the last step, `Estimator::on_imu`
//! for each IMU sample, `Estimator::output`, and `Controller::step` (4 ESOs for ADRC, the
//! reference differentiators, the FL solve and the motor allocation). The plant and the
//! emulators are not timed in the controller figure; `Plant::step` is timed on its own.
//!
//! Each timed span is two CLOCK_MONOTONIC reads apart, so every sample includes one clock
//! read's cost (the `clock_read` figure, reported beside it). A short untimed warm-up pass per
//! controller fills the caches first; after it, every sample is kept.

use crate::stats::{new_hist, Hist, Summary};
use control_core::config::ConfigError;
use control_core::controller::ControllerKind;
use control_core::estimator::Estimator;
use control_core::ControlInput;
use nalgebra::Vector3;
use rt_runtime::now_ns;
use scenario::Scenario;
use sensors::{GpsEmulator, ImuEmulator, SensorProfile};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepCostConfig {
    /// Timed passes of the scenario per controller (interleaved ADRC, FL, ADRC, …).
    pub passes: usize,
    /// Simulated seconds of each timed pass (the scenario's duration is the longest).
    pub pass_s: f64,
    /// Simulated seconds of the untimed warm-up pass per controller.
    pub warmup_s: f64,
    /// Back-to-back clock reads timed for the `clock_read` figure.
    pub clock_samples: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepCostResult {
    pub adrc: Summary,
    pub fl: Summary,
    /// The baselines of issue 14 (PX4-style cascade, INDI), same pass, same estimator.
    pub cascade: Summary,
    pub indi: Summary,
    pub plant_rk4: Summary,
    /// Cost of one CLOCK_MONOTONIC read (two reads back to back): included once in every
    /// sample above.
    pub clock_read: Summary,
    pub passes_per_controller: usize,
    pub control_steps_per_pass: usize,
    pub sensors_profile: String,
    pub control_rate_hz: f64,
    pub plant_step_s: f64,
    /// Passes stopped early because the state left any sane range.
    pub diverged_passes: usize,
}

/// The four histograms of a [`StepCostResult`], for the percentile files.
pub struct StepCostHists {
    pub adrc: Hist,
    pub fl: Hist,
    pub cascade: Hist,
    pub indi: Hist,
    pub plant_rk4: Hist,
    pub clock_read: Hist,
}

/// One closed-loop pass of `duration_s`; records into the histograms when given. Returns the
/// number of control steps run and whether the pass diverged.
fn pass(
    scenario: &Scenario,
    kind: ControllerKind,
    duration_s: f64,
    mut ctrl_hist: Option<&mut Hist>,
    mut plant_hist: Option<&mut Hist>,
) -> Result<(usize, bool), ConfigError> {
    let design = scenario.design()?;
    let mut ctrl = kind.build(&scenario.design()?.resolve_eso(true))?;
    let params = scenario.vehicle;
    let step = scenario.plant.step_s;
    let mut plant = scenario.plant();
    let ctrl_steps = quad_config::steps_per(design.period, step, "controller.rate_hz")? as usize;
    let imu_cfg = scenario.sensors.imu_config();
    let imu_steps =
        quad_config::steps_per(1.0 / imu_cfg.rate_hz, step, "sensors.imu.rate_hz")? as usize;
    let mag = Vector3::from_column_slice(&imu_cfg.mag_field_ned);
    let p0 = Vector3::from_column_slice(&scenario.initial.position);
    let gps_cfg = scenario.sensors.gps_config();
    let mut imu = ImuEmulator::new(imu_cfg, params.g, scenario.seed);
    let mut estimator = Estimator::new(
        &scenario.estimator,
        &gps_cfg.noise_sheet(),
        // The estimator's cost on the IMU and GPS (the paper's sensors): no barometer.
        None,
        params.g,
        &mag,
        &p0,
        scenario.initial.yaw,
        0.0,
    )?;
    let mut gps = GpsEmulator::new(gps_cfg, scenario.seed);
    let n_ctrl = (duration_s.min(scenario.duration_s) / design.period).round() as usize;
    let n_plant = n_ctrl * ctrl_steps;
    let mut forces = [params.hover_thrust() / 4.0; 4];
    let mut pending_ns = 0u64;
    let mut control_steps = 0;
    for j in 0..=n_plant {
        let t = j as f64 * step;
        let truth = scenario::true_kinematics(&plant);
        gps.tick(t, &truth);
        while let Some(g) = gps.poll(t) {
            let reading = g.reading();
            let a = now_ns();
            estimator.on_gps(&reading, t);
            pending_ns += now_ns().saturating_sub(a);
        }
        if j % imu_steps == 0 {
            let sample = imu.sample(t, &truth);
            let a = now_ns();
            estimator.on_imu(&sample);
            pending_ns += now_ns().saturating_sub(a);
        }
        if j % ctrl_steps == 0 {
            let setpoint = scenario.setpoint_at(t);
            let a = now_ns();
            let out = estimator.output(t);
            if j == 0 {
                ctrl.reset(&out.measurement, &scenario.initial_setpoint());
            }
            let cmd = ctrl.step(&ControlInput {
                measurement: out.measurement,
                setpoint,
                sampled: true,
            });
            let cost = pending_ns + now_ns().saturating_sub(a);
            pending_ns = 0;
            forces = cmd.rotor_forces;
            if let Some(h) = ctrl_hist.as_deref_mut() {
                h.saturating_record(cost.max(1));
            }
            control_steps += 1;
            if !plant.state().iter().all(|v| v.is_finite()) {
                return Ok((control_steps, true));
            }
        }
        if j == n_plant {
            break;
        }
        let a = now_ns();
        plant.step(&forces);
        let cost = now_ns().saturating_sub(a);
        if let Some(h) = plant_hist.as_deref_mut() {
            h.saturating_record(cost.max(1));
        }
    }
    Ok((control_steps, false))
}

/// The scenario as measured: emulated sensors (profile `paper` unless the scenario already
/// has emulated sensors), so the estimator is part of every step.
pub fn with_sensors(scenario: &Scenario) -> Scenario {
    let mut s = scenario.clone();
    if s.sensors.profile == SensorProfile::Truth {
        s.sensors.profile = SensorProfile::Paper;
    }
    s
}

/// Runs the measurement in the calling thread (pin it first; it never sleeps, so it must
/// not run under SCHED_FIFO).
pub fn measure(
    scenario: &Scenario,
    cfg: &StepCostConfig,
) -> Result<(StepCostResult, StepCostHists), ConfigError> {
    let scenario = with_sensors(scenario);
    let kinds = ControllerKind::ALL;
    for k in kinds {
        pass(&scenario, k, cfg.warmup_s, None, None)?;
    }
    let mut adrc = new_hist();
    let mut fl = new_hist();
    let mut cascade = new_hist();
    let mut indi = new_hist();
    let mut plant = new_hist();
    let mut diverged = 0;
    let mut per_pass = 0;
    for _ in 0..cfg.passes.max(1) {
        for k in kinds {
            let h = match k {
                ControllerKind::Adrc => &mut adrc,
                ControllerKind::Fl => &mut fl,
                ControllerKind::Cascade => &mut cascade,
                ControllerKind::Indi => &mut indi,
            };
            let (n, div) = pass(&scenario, k, cfg.pass_s, Some(h), Some(&mut plant))?;
            per_pass = per_pass.max(n);
            diverged += usize::from(div);
        }
    }
    let mut clock = new_hist();
    for _ in 0..cfg.clock_samples {
        let a = now_ns();
        let b = now_ns();
        clock.saturating_record(b.saturating_sub(a).max(1));
    }
    let result = StepCostResult {
        adrc: Summary::of(&adrc),
        fl: Summary::of(&fl),
        cascade: Summary::of(&cascade),
        indi: Summary::of(&indi),
        plant_rk4: Summary::of(&plant),
        clock_read: Summary::of(&clock),
        passes_per_controller: cfg.passes.max(1),
        control_steps_per_pass: per_pass,
        sensors_profile: scenario.sensors.profile.name().to_string(),
        control_rate_hz: scenario.controller.rate_hz,
        plant_step_s: scenario.plant.step_s,
        diverged_passes: diverged,
    };
    Ok((
        result,
        StepCostHists {
            adrc,
            fl,
            cascade,
            indi,
            plant_rk4: plant,
            clock_read: clock,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_measurement_produces_every_figure() {
        let cfg = StepCostConfig {
            passes: 1,
            pass_s: 0.5,
            warmup_s: 0.1,
            clock_samples: 100,
        };
        let (r, h) = measure(&Scenario::paper(), &cfg).expect("measure");
        assert_eq!(r.sensors_profile, "paper");
        assert_eq!(r.adrc.count, 51);
        assert_eq!(r.fl.count, 51);
        assert_eq!((r.cascade.count, r.indi.count), (51, 51));
        assert_eq!(r.plant_rk4.count, 4 * 500);
        assert_eq!(r.clock_read.count, 100);
        assert_eq!(r.diverged_passes, 0);
        assert_eq!(h.adrc.len(), 51);
    }
}
