//! A controller's loop transfer at hover, measured on the code that flies: the lockstep run
//! with a sinusoid added to one wrench channel of the motor command on its way to the plant
//! (the loop broken at the plant input, every other loop closed). With u_c the controller's
//! command and u_p = u_c + d what reaches the plant, u_c = −L u_p, so L(jω) = −U_c/U_p from
//! their Fourier coefficients over whole periods. Measured in closed loop, so it works on the
//! double integrators a broken loop would let drift, and it holds whatever the law is made of
//! (observers, filters, the ZOH of the 100 Hz command, the plant's delay and motor lag).

use super::analysis::FrequencyPoint;
use crate::lockstep::Lockstep;
use anyhow::{bail, Result};
use control_core::controller::ControllerKind;
use control_core::model;
use nalgebra::Complex;
use rayon::prelude::*;
use scenario::Scenario;
use sensors::SensorProfile;
use std::f64::consts::PI;

/// The loops broken one at a time: the wrench channels of `model::mix`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    Thrust,
    Roll,
    Pitch,
    Yaw,
}

impl Channel {
    pub const ALL: [Channel; 4] = [Channel::Thrust, Channel::Roll, Channel::Pitch, Channel::Yaw];

    pub fn name(self) -> &'static str {
        match self {
            Channel::Thrust => "thrust",
            Channel::Roll => "roll",
            Channel::Pitch => "pitch",
            Channel::Yaw => "yaw",
        }
    }

    fn index(self) -> usize {
        self as usize
    }

    /// The test signal's amplitude: 1 % of the channel's authority (collective 4·f_max, roll and
    /// pitch force difference f_max, yaw moment 2·μ·f_max) — small enough to stay linear at hover,
    /// far above the rounding of a noise-free run.
    pub fn amplitude(self, p: &control_core::VehicleParams) -> f64 {
        0.01 * match self {
            Channel::Thrust => 4.0 * p.f_max,
            Channel::Roll | Channel::Pitch => p.f_max,
            Channel::Yaw => 2.0 * p.mu * p.f_max,
        }
    }
}

/// Where the vehicle hovers for the measurement (NED, m): high enough that no oscillation the
/// sweeps provoke reaches the ground before it counts as lost.
pub const HOVER_POSITION: [f64; 3] = [0.0, 0.0, -20.0];

/// Hover before the test signal starts (s).
const SETTLE_S: f64 = 2.0;
/// The signal's transient left out of the measurement: at least this long and two periods.
const TRANSIENT_S: f64 = 4.0;
/// The measurement: at least this long and three whole periods.
const WINDOW_S: f64 = 4.0;

/// `base`'s vehicle, plant and controller hovering at [`HOVER_POSITION`] in still air: no
/// set-point changes, disturbances, wind, gusts, turbulence or faults, truth sensors (the loop of
/// the law, not of the estimator), and `computation_delay_s` added to the command's delay
/// (`[motors] delay_s`; the real-time stack applies a command on the plant step after the state
/// it was computed from, which lockstep does not).
pub fn hover(base: &Scenario, computation_delay_s: f64) -> Scenario {
    let mut s = base.clone();
    s.name = format!("{}-hover", base.name);
    s.initial.position = HOVER_POSITION;
    s.setpoints.clear();
    s.disturbances.clear();
    s.mission_period_s = None;
    s.faults.clear();
    s.sensors.profile = SensorProfile::Truth;
    if let Some(a) = &mut s.aero {
        a.wind_mps = [0.0; 3];
        a.gusts.clear();
        a.turbulence = None;
    }
    let mut m = s.motors.unwrap_or(plant_sim::MotorsConfig {
        tau_up_s: 0.0,
        tau_down_s: 0.0,
        thrust_scale: 1.0,
        efficiency: [1.0; 4],
        delay_s: 0.0,
    });
    m.delay_s += computation_delay_s;
    s.motors = Some(m);
    if let Some(t) = &mut s.truth {
        t.payload = None;
    }
    s
}

/// L(jω) of `kind` on the hover scenario `s`, broken at `channel`. Err when the run loses the
/// vehicle (the loop is not stable enough to measure).
pub fn loop_at(
    s: &Scenario,
    kind: ControllerKind,
    channel: Channel,
    omega: f64,
) -> Result<Complex<f64>> {
    let period = 2.0 * PI / omega;
    let from = SETTLE_S + TRANSIENT_S.max(2.0 * period);
    let n = (3.0f64).max((WINDOW_S / period).ceil());
    let to = from + n * period;
    let mut run = s.clone();
    run.duration_s = to + 0.1;
    let p = s.vehicle;
    let a = channel.amplitude(&p);
    let k = channel.index();
    let d = move |t: f64| {
        if t >= SETTLE_S {
            a * (omega * (t - SETTLE_S)).sin()
        } else {
            0.0
        }
    };
    let mut sim = Lockstep::new(&run, kind)?;
    sim.set_input_signal(Some(Box::new(move |t| {
        let mut du = [0.0; 4];
        du[k] = d(t);
        du
    })));
    let (mut uc, mut up, mut ts) = (Vec::new(), Vec::new(), Vec::new());
    while let Some(sample) = sim.next_sample() {
        if sample.t >= from && sample.t < to {
            let c = model::mix(&p, &sample.forces)[k];
            uc.push(c);
            up.push(c + d(sample.t));
            ts.push(sample.t);
        }
    }
    if let Some(t) = sim.diverged_at {
        bail!(
            "{} lost the vehicle at {t:.2} s with the {} loop driven at {omega:.3} rad/s",
            kind.name(),
            channel.name()
        );
    }
    let coefficient = |u: &[f64]| {
        let mean = u.iter().sum::<f64>() / u.len().max(1) as f64;
        u.iter()
            .zip(&ts)
            .map(|(v, t)| (v - mean) * Complex::new(0.0, -omega * t).exp())
            .sum::<Complex<f64>>()
    };
    Ok(-coefficient(&uc) / coefficient(&up))
}

/// `points_per_decade` log-spaced frequencies from `from` to `to` (rad/s), both included.
pub fn log_grid(from: f64, to: f64, points_per_decade: usize) -> Vec<f64> {
    let decades = (to / from).log10();
    let n = (decades * points_per_decade as f64).ceil().max(1.0) as usize;
    (0..=n)
        .map(|i| from * (to / from).powf(i as f64 / n as f64))
        .collect()
}

/// L(jω) over `omegas`, one lockstep run per frequency, in parallel.
pub fn frequency_response(
    s: &Scenario,
    kind: ControllerKind,
    channel: Channel,
    omegas: &[f64],
) -> Result<Vec<FrequencyPoint>> {
    omegas
        .par_iter()
        .map(|&omega| {
            Ok(FrequencyPoint {
                omega,
                l: loop_at(s, kind, channel, omega)?,
            })
        })
        .collect()
}
