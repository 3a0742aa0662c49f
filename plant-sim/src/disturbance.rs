//! Aerodynamic disturbances as a schedule of switched profiles (the paper: a_x = 1 N from 10 s,
//! a_y = a_z = 0.4 N from 20 s and 30 s, moments 0.1 sin(0.1 t) N·m from 10/20/30 s, all off at
//! 60 s). Forces are NED, moments body axes.

use crate::airframe::Aero;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Channel {
    Ax,
    Ay,
    Az,
    Ap,
    Aq,
    Ar,
}

/// Shape of a disturbance while it is on; `t` is absolute scenario time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// `value`, constant.
    Constant,
    /// `amplitude · sin(omega t + phase)`.
    Sine,
}

/// One scheduled disturbance. Flat fields (not a tagged enum) so unknown keys are refused.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Disturbance {
    pub channel: Channel,
    /// On from `start` (s) ...
    pub start: f64,
    /// ... until `stop` (s); omitted = never removed.
    #[serde(default = "forever")]
    pub stop: f64,
    pub kind: Profile,
    /// Constant value (N or N·m), for `kind = "constant"`.
    #[serde(default)]
    pub value: f64,
    /// Sine amplitude (N or N·m), angular frequency (rad/s) and phase (rad), for `kind = "sine"`.
    #[serde(default)]
    pub amplitude: f64,
    #[serde(default)]
    pub omega: f64,
    #[serde(default)]
    pub phase: f64,
}

fn forever() -> f64 {
    f64::INFINITY
}

impl Disturbance {
    fn active(&self, t: f64) -> bool {
        t >= self.start && t < self.stop
    }

    /// Value and second time derivative at t (0 when off; the switching instants themselves
    /// are impulses in a'' that no sampled signal can carry).
    fn eval(&self, t: f64) -> (f64, f64) {
        if !self.active(t) {
            return (0.0, 0.0);
        }
        match self.kind {
            Profile::Constant => (self.value, 0.0),
            Profile::Sine => {
                let s = (self.omega * t + self.phase).sin();
                (
                    self.amplitude * s,
                    -self.amplitude * self.omega * self.omega * s,
                )
            }
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct DisturbanceSchedule {
    entries: Vec<Disturbance>,
    /// When set, the schedule repeats with this period (s): a looped mission.
    period: Option<f64>,
}

impl DisturbanceSchedule {
    pub fn new(entries: Vec<Disturbance>) -> Self {
        Self {
            entries,
            period: None,
        }
    }

    /// The same schedule, repeating every `period` seconds.
    pub fn repeating(mut self, period: Option<f64>) -> Self {
        self.period = period;
        self
    }

    pub fn entries(&self) -> &[Disturbance] {
        &self.entries
    }

    /// Sum of every active disturbance at t.
    pub fn aero(&self, t: f64) -> Aero {
        let t = match self.period {
            Some(p) if p > 0.0 => t.rem_euclid(p),
            _ => t,
        };
        let mut force = Vector3::zeros();
        let mut moment = Vector3::zeros();
        let mut force_dd = Vector3::zeros();
        for d in &self.entries {
            let (v, vdd) = d.eval(t);
            match d.channel {
                Channel::Ax => (force[0] += v, force_dd[0] += vdd),
                Channel::Ay => (force[1] += v, force_dd[1] += vdd),
                Channel::Az => (force[2] += v, force_dd[2] += vdd),
                Channel::Ap => (moment[0] += v, ()),
                Channel::Aq => (moment[1] += v, ()),
                Channel::Ar => (moment[2] += v, ()),
            };
        }
        Aero {
            force,
            moment,
            force_dd,
        }
    }
}
