//! What the rotors really produce from a command: the `[motors]` section (a first-order lag per
//! rotor with separate spin-up and spin-down time constants, a thrust-coefficient scale for
//! battery sag, a per-motor efficiency for a partial failure) and the `[truth]` thrust
//! coefficient, with the clip to [0, f_max] on the actual force, and a transport delay of the
//! command (ESC protocol, bus and computation latency). Without either, the rotors are ideal:
//! the actual force is the clipped command, as in the paper.

use quad_config::ConfigError;
use serde::{Deserialize, Serialize};

/// `[motors]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorsConfig {
    /// Time constant while the command is above the rotor's state (s; 0 = instant). PX4's x500
    /// simulation model: 12.5 ms.
    pub tau_up_s: f64,
    /// Time constant while the command is below it (s; 0 = instant). PX4's x500: 25 ms.
    pub tau_down_s: f64,
    /// Every rotor's thrust coefficient over the nominal one (battery sag: < 1).
    #[serde(default = "one")]
    pub thrust_scale: f64,
    /// Each rotor's share of its nominal force (one motor at 0.8 = a partial failure).
    #[serde(default = "ones")]
    pub efficiency: [f64; 4],
    /// Time from the command to the rotors acting on it (s; 0 = none; a whole number of plant
    /// steps): the ESC protocol, the bus and the controller's computation. The loop margins'
    /// delay sweep varies it.
    #[serde(default)]
    pub delay_s: f64,
}

/// The longest command delay `[motors]` accepts (s).
pub const MAX_DELAY_S: f64 = 0.5;

fn one() -> f64 {
    1.0
}
fn ones() -> [f64; 4] {
    [1.0; 4]
}

impl MotorsConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (k, v) in [("tau_up_s", self.tau_up_s), ("tau_down_s", self.tau_down_s)] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(ConfigError::new(
                    format!("motors.{k}"),
                    v,
                    "out of range",
                    "0 <= tau <= 1 s (0 = instant)",
                ));
            }
        }
        if !(self.delay_s.is_finite() && (0.0..=MAX_DELAY_S).contains(&self.delay_s)) {
            return Err(ConfigError::new(
                "motors.delay_s",
                self.delay_s,
                "out of range",
                "0 <= delay <= 0.5 s (0 = none)",
            ));
        }
        scale_in_range("motors.thrust_scale", self.thrust_scale)?;
        for (i, e) in self.efficiency.iter().enumerate() {
            if !(e.is_finite() && (0.0..=1.5).contains(e)) {
                return Err(ConfigError::new(
                    format!("motors.efficiency[{i}]"),
                    e,
                    "out of range",
                    "0 <= efficiency <= 1.5 (0 = a dead motor)",
                ));
            }
        }
        Ok(())
    }
}

/// A thrust-coefficient scale: `0 < scale <= 2`.
pub fn scale_in_range(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 && v <= 2.0 {
        Ok(())
    } else {
        Err(ConfigError::new(field, v, "out of range", "0 < scale <= 2"))
    }
}

/// The four rotors with their lag state: the force each would produce at the nominal thrust
/// coefficient and full efficiency (what the lag acts on).
#[derive(Debug, Clone, PartialEq)]
pub struct Rotors {
    tau_up_s: f64,
    tau_down_s: f64,
    /// Per rotor: thrust scale × efficiency (× the `[truth]` thrust coefficient).
    gain: [f64; 4],
    f_max: f64,
    state: [f64; 4],
    /// The commands in flight, oldest at `next` (empty: no delay). Sized once, at set-up.
    in_flight: Vec<[f64; 4]>,
    next: usize,
}

impl Rotors {
    /// `motors` (None: no lag, full efficiency) with the true thrust coefficient scale
    /// `thrust_coefficient`, starting at `initial` per rotor.
    pub fn new(
        motors: Option<&MotorsConfig>,
        thrust_coefficient: f64,
        f_max: f64,
        initial: f64,
    ) -> Self {
        let (tau_up_s, tau_down_s, scale, eff) = match motors {
            Some(m) => (m.tau_up_s, m.tau_down_s, m.thrust_scale, m.efficiency),
            None => (0.0, 0.0, 1.0, [1.0; 4]),
        };
        Self {
            tau_up_s,
            tau_down_s,
            gain: eff.map(|e| e * scale * thrust_coefficient),
            f_max,
            state: [initial.clamp(0.0, f_max); 4],
            in_flight: Vec::new(),
            next: 0,
        }
    }

    /// The same rotors acting on each command `steps` plant steps after it was given; until
    /// then on the force they started at (hover), as the commands before the first were.
    pub fn with_delay(mut self, steps: usize) -> Self {
        self.in_flight = vec![self.state; steps];
        self.next = 0;
        self
    }

    /// Hands `commanded` to the delay line and returns the command the rotors act on now.
    pub fn delayed(&mut self, commanded: [f64; 4]) -> [f64; 4] {
        match self.in_flight.get_mut(self.next) {
            None => commanded,
            Some(slot) => {
                let out = std::mem::replace(slot, commanded);
                self.next = (self.next + 1) % self.in_flight.len();
                out
            }
        }
    }

    /// The lag states (N at the nominal coefficient).
    pub fn state(&self) -> [f64; 4] {
        self.state
    }

    /// The lag states `s` seconds after the start of a step that holds `commanded` (the exact
    /// solution of the lag: the state approaches the command monotonically, so its direction,
    /// and with it the time constant, cannot change within the step).
    pub fn state_at(&self, commanded: &[f64; 4], s: f64) -> [f64; 4] {
        let mut out = [0.0; 4];
        for i in 0..4 {
            let (c, x) = (commanded[i], self.state[i]);
            let tau = if c > x {
                self.tau_up_s
            } else {
                self.tau_down_s
            };
            out[i] = if tau <= 0.0 {
                c
            } else {
                c + (x - c) * (-s / tau).exp()
            };
        }
        out
    }

    /// The forces the rotors produce from lag states `state`, clipped to [0, f_max].
    pub fn actual(&self, state: &[f64; 4]) -> [f64; 4] {
        let mut f = [0.0; 4];
        for i in 0..4 {
            f[i] = (self.gain[i] * state[i]).clamp(0.0, self.f_max);
        }
        f
    }

    /// Ends a step of `h` s that held `commanded`.
    pub fn advance(&mut self, commanded: &[f64; 4], h: f64) {
        self.state = self.state_at(commanded, h);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motors(up: f64, down: f64) -> MotorsConfig {
        MotorsConfig {
            tau_up_s: up,
            tau_down_s: down,
            thrust_scale: 1.0,
            efficiency: [1.0; 4],
            delay_s: 0.0,
        }
    }

    #[test]
    fn a_delayed_command_is_acted_on_its_steps_later_and_the_first_ones_hold_the_start() {
        let mut r = Rotors::new(Some(&motors(0.0, 0.0)), 1.0, 5.0, 1.5).with_delay(3);
        let out: Vec<f64> = (0..6).map(|k| r.delayed([k as f64; 4])[0]).collect();
        assert_eq!(out, [1.5, 1.5, 1.5, 0.0, 1.0, 2.0]);
        let mut r = Rotors::new(None, 1.0, 5.0, 1.5);
        assert_eq!(r.delayed([4.0; 4]), [4.0; 4]);
    }

    /// Steps of `h` until the first whose end is at or past `t`: the force there and one
    /// step before.
    fn bracket(r: &mut Rotors, cmd: [f64; 4], h: f64, t: f64) -> (f64, f64) {
        let n = (t / h).ceil() as usize;
        let mut before = r.actual(&r.state())[0];
        for _ in 0..n {
            before = r.actual(&r.state())[0];
            r.advance(&cmd, h);
        }
        (before, r.actual(&r.state())[0])
    }

    #[test]
    fn a_step_reaches_63_percent_at_its_time_constant_up_and_down() {
        let (up, down, h) = (0.0125, 0.025, 0.001);
        let target = 1.0 - (-1.0f64).exp();
        // Up: 1 N → 5 N.
        let mut r = Rotors::new(Some(&motors(up, down)), 1.0, 10.0, 1.0);
        let (a, b) = bracket(&mut r, [5.0; 4], h, up);
        let frac = |f: f64| (f - 1.0) / 4.0;
        assert!(frac(a) < target && frac(b) >= target, "{a} {b}");
        // Exactly at τ (continuous time, no step grid).
        let r = Rotors::new(Some(&motors(up, down)), 1.0, 10.0, 1.0);
        let at = r.state_at(&[5.0; 4], up)[0];
        assert!((frac(at) - target).abs() < 1e-12, "{at}");
        // Down: 5 N → 1 N with the slower constant.
        let mut r = Rotors::new(Some(&motors(up, down)), 1.0, 10.0, 5.0);
        let (a, b) = bracket(&mut r, [1.0; 4], h, down);
        let frac = |f: f64| (5.0 - f) / 4.0;
        assert!(frac(a) < target && frac(b) >= target, "{a} {b}");
        let at = r.state_at(&[1.0; 4], 0.0)[0];
        assert_eq!(at, r.state()[0]);
    }

    #[test]
    fn scale_efficiency_and_the_clip_act_on_the_actual_force() {
        let m = MotorsConfig {
            thrust_scale: 0.9,
            efficiency: [1.0, 1.0, 1.0, 0.8],
            ..motors(0.0, 0.0)
        };
        let mut r = Rotors::new(Some(&m), 1.0, 6.0, 0.0);
        r.advance(&[5.0; 4], 0.001);
        let f = r.actual(&r.state());
        assert!(
            (f[0] - 4.5).abs() < 1e-12 && (f[3] - 3.6).abs() < 1e-12,
            "{f:?}"
        );
        // A stronger thrust coefficient is clipped at f_max.
        let r = Rotors::new(None, 1.5, 6.0, 5.0);
        assert_eq!(r.actual(&r.state()), [6.0; 4]);
        // Ideal rotors: the actual force is the command.
        let r = Rotors::new(None, 1.0, 6.0, 0.0);
        assert_eq!(r.state_at(&[2.0; 4], 0.0005), [2.0; 4]);
    }

    #[test]
    fn bad_values_are_refused_by_name() {
        let e = motors(-0.01, 0.02).validate().expect_err("refused");
        assert_eq!(e.field, "motors.tau_up_s");
        let e = MotorsConfig {
            efficiency: [1.0, 1.0, 2.0, 1.0],
            ..motors(0.01, 0.02)
        }
        .validate()
        .expect_err("refused");
        assert_eq!(e.field, "motors.efficiency[2]");
        let e = MotorsConfig {
            thrust_scale: 0.0,
            ..motors(0.01, 0.02)
        }
        .validate()
        .expect_err("refused");
        assert_eq!(e.field, "motors.thrust_scale");
        let e = MotorsConfig {
            delay_s: 0.6,
            ..motors(0.01, 0.02)
        }
        .validate()
        .expect_err("refused");
        assert_eq!(e.field, "motors.delay_s");
        assert!(
            toml::from_str::<MotorsConfig>("tau_up_s = 0.01\ntau_down_s = 0.02\ntau = 1\n")
                .is_err()
        );
    }
}
