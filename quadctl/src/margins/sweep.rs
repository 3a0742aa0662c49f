//! The cross-check of the predicted margins: lockstep hover flights with ever more command delay
//! (or a slower symmetric motor lag), each kicked once in every channel, until the first that
//! does not settle. A flight fails when the vehicle is lost or when any of its errors (x, y, z,
//! ψ, φ, θ) is at least [`SUSTAINED`] of its early peak 20 s later: a loop past its margin
//! oscillates with a growing (or, once saturated, steady) amplitude, a stable one decays.

use super::response::Channel;
use crate::lockstep::Lockstep;
use anyhow::Result;
use control_core::controller::ControllerKind;
use rayon::prelude::*;
use scenario::Scenario;

/// What the sweep varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sweep {
    /// `[motors] delay_s` added to the hover scenario's.
    Delay,
    /// `[motors] tau_up_s = tau_down_s`.
    Lag,
}

impl Sweep {
    pub fn name(self) -> &'static str {
        match self {
            Sweep::Delay => "delay",
            Sweep::Lag => "lag",
        }
    }
}

/// The kick: 0.1 s at the response measurement's amplitude (linear), in every channel at once.
const KICK_AT_S: f64 = 1.0;
const KICK_S: f64 = 0.1;
const KICK_GAIN: f64 = 1.0;
/// The early peak is taken over this window (s) …
const EARLY: (f64, f64) = (1.0, 10.0);
/// … and compared with the peak over this one.
const LATE: (f64, f64) = (22.0, 30.0);
/// A late peak at least this share of the early one: the oscillation is not dying out.
pub const SUSTAINED: f64 = 0.8;

/// Whether the hover flight `s` fails (see the module doc).
pub fn fails(s: &Scenario, kind: ControllerKind) -> Result<bool> {
    let mut run = s.clone();
    run.duration_s = LATE.1;
    let p = s.vehicle;
    let kick: [f64; 4] = Channel::ALL.map(|c| KICK_GAIN * c.amplitude(&p));
    let mut sim = Lockstep::new(&run, kind)?;
    sim.set_input_signal(Some(Box::new(move |t| {
        if (KICK_AT_S..KICK_AT_S + KICK_S).contains(&t) {
            kick
        } else {
            [0.0; 4]
        }
    })));
    let (mut early, mut late) = ([0.0f64; 6], [0.0f64; 6]);
    while let Some(sample) = sim.next_sample() {
        let e = sample.error();
        let errors = [e[0], e[1], e[2], e[3], sample.state[3], sample.state[4]];
        let peak = if (EARLY.0..EARLY.1).contains(&sample.t) {
            &mut early
        } else if (LATE.0..=LATE.1).contains(&sample.t) {
            &mut late
        } else {
            continue;
        };
        for (p, e) in peak.iter_mut().zip(errors) {
            *p = p.max(e.abs());
        }
    }
    if sim.diverged_at.is_some() {
        return Ok(true);
    }
    Ok(early
        .iter()
        .zip(&late)
        .any(|(e, l)| *e > 1e-9 && *l >= SUSTAINED * e))
}

/// `hover` with `value` applied as `sweep` says.
pub fn with(hover: &Scenario, sweep: Sweep, value: f64) -> Scenario {
    let mut s = hover.clone();
    if let Some(m) = &mut s.motors {
        match sweep {
            Sweep::Delay => m.delay_s += value,
            Sweep::Lag => {
                m.tau_up_s = value;
                m.tau_down_s = value;
            }
        }
    }
    s
}

/// The smallest value on the grid `step, 2·step, …, max` at which the hover flight fails (None:
/// none up to `max`). The delay's grid is the plant step (the command's resolution).
pub fn first_failing(
    hover: &Scenario,
    kind: ControllerKind,
    sweep: Sweep,
    step: f64,
    max: f64,
) -> Result<Option<f64>> {
    let n = (max / step).round() as usize;
    let found = (1..=n)
        .into_par_iter()
        .map(|k| {
            let v = k as f64 * step;
            fails(&with(hover, sweep, v), kind).map(|f| f.then_some(v))
        })
        .find_first(|r| !matches!(r, Ok(None)));
    found.transpose().map(Option::flatten)
}
