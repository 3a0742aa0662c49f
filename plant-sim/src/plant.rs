//! The plant as a stepping object: RK4 at a fixed step with the rotor forces held over it, the
//! disturbances evaluated at every RK4 stage time, and a ground plane at z = 0.

use crate::airframe::{self, Aero, Airframe};
use crate::disturbance::DisturbanceSchedule;
use crate::dynamics::{self, PlantState};
use crate::rk4::rk4_step;
use crate::rotors::{MotorsConfig, Rotors};
use crate::true_vehicle::{Payload, TruthConfig};
use crate::wind::{AeroConfig, Wind};
use nalgebra::Vector4;

#[derive(Debug, Clone)]
pub struct Plant {
    params: Airframe,
    /// The `[vehicle]` the controller is designed on (before `[truth]`).
    nominal: Airframe,
    disturbances: DisturbanceSchedule,
    state: PlantState,
    t: f64,
    steps: u64,
    step_s: f64,
    /// Generalized inputs (u1..u4) of the last step, for the true acceleration.
    last_u: Vector4<f64>,
    /// Times the ground plane stopped the vehicle.
    pub ground_contacts: u64,
    /// Rotor dynamics and thrust coefficient (`[motors]`, `[truth]`); None: ideal rotors.
    rotors: Option<Rotors>,
    payload: Option<Payload>,
    /// Drag, wind, gusts and turbulence (`[aero]`); None: still air, no drag.
    wind: Option<Wind>,
}

/// The optional sections that make the vehicle real (all None: the paper's plant).
#[derive(Debug, Clone, Copy, Default)]
pub struct Realism<'a> {
    pub motors: Option<&'a MotorsConfig>,
    pub truth: Option<&'a TruthConfig>,
    pub aero: Option<&'a AeroConfig>,
    /// Seeds the turbulence.
    pub seed: u64,
}

impl Plant {
    pub fn new(
        params: Airframe,
        disturbances: DisturbanceSchedule,
        initial: PlantState,
        step_s: f64,
    ) -> Self {
        Self {
            params,
            nominal: params,
            disturbances,
            state: initial,
            t: 0.0,
            steps: 0,
            step_s,
            last_u: Vector4::new(params.hover_thrust(), 0.0, 0.0, 0.0),
            ground_contacts: 0,
            rotors: None,
            payload: None,
            wind: None,
        }
    }

    /// The vehicle made real: `truth` replaces the nominal parameters it names, `motors` adds
    /// the rotor dynamics, `aero` the air. All None leave the plant exactly as it was.
    pub fn with_realism(mut self, r: Realism<'_>) -> Self {
        let (motors, truth) = (r.motors, r.truth);
        self.wind = r.aero.map(|a| Wind::new(a, self.step_s, r.seed));
        if let Some(t) = truth {
            self.params = t.airframe(&self.params);
            self.payload = t.payload;
            self.last_u = Vector4::new(self.params.hover_thrust(), 0.0, 0.0, 0.0);
        }
        let k = truth.map_or(1.0, TruthConfig::thrust_coefficient);
        if motors.is_some() || k != 1.0 {
            // At rest and hovering on the nominal coefficient, as the controller starts.
            let hover = self.params.hover_thrust() / 4.0;
            let delay = motors.map_or(0, |m| (m.delay_s / self.step_s).round() as usize);
            self.rotors = Some(Rotors::new(motors, k, self.params.f_max, hover).with_delay(delay));
        }
        self
    }

    /// The true parameters at scenario time `t` (the payload on from its time).
    fn params_at(&self, t: f64) -> Airframe {
        match self.payload {
            Some(p) if t >= p.t_s => Airframe {
                mass: self.params.mass + p.mass_kg,
                ..self.params
            },
            _ => self.params,
        }
    }

    /// The aerodynamic load on the vehicle in state `x` at `t`: the scheduled disturbances and
    /// the drag on the air-relative velocity (its second derivative is not in `force_dd`).
    fn load(&self, t: f64, x: &PlantState) -> Aero {
        let mut a = self.disturbances.aero(t);
        if let Some(w) = &self.wind {
            a.force += w.drag_force(t, &dynamics::velocity(x));
        }
        a
    }

    /// The rotors' lag states, if they have dynamics.
    pub fn rotor_states(&self) -> Option<[f64; 4]> {
        self.rotors.as_ref().map(Rotors::state)
    }

    pub fn state(&self) -> &PlantState {
        &self.state
    }

    pub fn time(&self) -> f64 {
        self.t
    }

    pub fn step_s(&self) -> f64 {
        self.step_s
    }

    /// The true parameters (`[truth]` applied, before a payload change).
    pub fn params(&self) -> &Airframe {
        &self.params
    }

    /// The nominal `[vehicle]`: what a plant-side fallback (the stale-command hover) may know.
    pub fn nominal(&self) -> &Airframe {
        &self.nominal
    }

    pub fn aero(&self, t: f64) -> Aero {
        self.disturbances.aero(t)
    }

    /// Advances one step with the commanded rotor forces (clipped here, as the rotors would).
    pub fn step(&mut self, commanded: &[f64; 4]) {
        let mut f = dynamics::clip_forces(&self.params, commanded);
        if let Some(r) = &mut self.rotors {
            f = r.delayed(f);
        }
        let u: Vector4<f64> = airframe::mix(&self.params, &f);
        let (t0, h) = (self.t, self.step_s);
        let (state, last_u) = {
            let this = &*self;
            // With rotor dynamics every RK4 stage sees the exact lag at its time; ideal rotors
            // hold the clipped command over the step.
            let inputs = |t: f64| match &this.rotors {
                Some(r) => airframe::mix(&this.params, &r.actual(&r.state_at(&f, t - t0))),
                None => u,
            };
            let state = rk4_step(t0, &this.state, h, |t, x| {
                dynamics::derivative(&this.params_at(t), x, &inputs(t), &this.load(t, x))
            });
            (state, inputs(t0 + h))
        };
        self.state = state;
        self.last_u = last_u;
        if let Some(r) = &mut self.rotors {
            r.advance(&f, h);
        }
        if let Some(w) = &mut self.wind {
            w.step();
        }
        self.steps += 1;
        // Time from the step count, so 80 000 steps of 1 ms end at exactly 80 s.
        self.t = self.steps as f64 * self.step_s;
        self.apply_ground();
    }

    /// True NED acceleration now (m/s²), with the inputs of the last step held: what an
    /// accelerometer senses (as specific force) at this instant.
    pub fn acceleration(&self) -> nalgebra::Vector3<f64> {
        let d = dynamics::derivative(
            &self.params_at(self.t),
            &self.state,
            &self.last_u,
            &self.load(self.t, &self.state),
        );
        dynamics::velocity(&d)
    }

    /// z = 0 is the ground (NED: z > 0 is below it). Touching it stops downward motion, and
    /// while the thrust cannot lift the vehicle it rests there.
    fn apply_ground(&mut self) {
        if self.state[2] > 0.0 {
            self.state[2] = 0.0;
            if self.state[8] > 0.0 {
                self.state[8] = 0.0;
                self.state[6] = 0.0;
                self.state[7] = 0.0;
                for i in 9..12 {
                    self.state[i] = 0.0;
                }
                self.ground_contacts += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotors::MotorsConfig;
    use crate::true_vehicle::{Payload, TruthConfig};
    use crate::wind::AeroConfig;

    const AIRFRAME: Airframe = Airframe {
        mass: 0.65,
        ix: 0.0073,
        iy: 0.0073,
        iz: 0.013,
        d: 0.23,
        mu: 0.05,
        g: 9.81,
        f_max: 5.0,
    };

    fn plant(r: Realism<'_>) -> Plant {
        Plant::new(
            AIRFRAME,
            DisturbanceSchedule::new(Vec::new()),
            dynamics::at_rest([0.0, 0.0, -5.0], 0.0),
            0.001,
        )
        .with_realism(r)
    }

    fn hover() -> [f64; 4] {
        [AIRFRAME.hover_thrust() / 4.0; 4]
    }

    /// Steps `n` times with `f`; returns the NED velocity.
    fn fly(p: &mut Plant, f: [f64; 4], n: usize) -> nalgebra::Vector3<f64> {
        for _ in 0..n {
            p.step(&f);
        }
        dynamics::velocity(p.state())
    }

    #[test]
    fn wind_pushes_through_the_drag_on_the_dynamics_and_the_accelerometer() {
        let aero = AeroConfig {
            drag: [0.5, 0.5, 0.5],
            wind_mps: [2.0, 0.0, 0.0],
            ..AeroConfig::default()
        };
        let mut p = plant(Realism {
            aero: Some(&aero),
            ..Realism::default()
        });
        let v = fly(&mut p, hover(), 100);
        // m v' = 0.5 (2 − v): v = 2 (1 − e^(−0.5 t/m)) after 0.1 s.
        let expected = 2.0 * (1.0 - (-0.5 * 0.1 / 0.65f64).exp());
        assert!(
            (v[0] - expected).abs() < 1e-6 * expected,
            "{v} vs {expected}"
        );
        assert!(p.acceleration()[0] > 1.4, "{}", p.acceleration());
        // Still air and no drag: hover stays hover.
        let mut p = plant(Realism::default());
        assert!(fly(&mut p, hover(), 100).norm() < 1e-9);
    }

    #[test]
    fn a_motor_lag_delays_the_climb_and_a_payload_sinks_the_hover() {
        let climb = [AIRFRAME.hover_thrust() / 4.0 + 0.5; 4];
        let mut ideal = plant(Realism::default());
        let m = MotorsConfig {
            tau_up_s: 0.05,
            tau_down_s: 0.05,
            thrust_scale: 1.0,
            efficiency: [1.0; 4],
            delay_s: 0.0,
        };
        let mut lagged = plant(Realism {
            motors: Some(&m),
            ..Realism::default()
        });
        // After 50 ms (one τ) the lagged climb rate is behind: ∫(1 − e^(−t/τ)) = τ(1/e) of τ.
        let vi = fly(&mut ideal, climb, 50)[2];
        let vl = fly(&mut lagged, climb, 50)[2];
        assert!(vi < 0.0 && vl < 0.0, "{vi} {vl}");
        let ratio = vl / vi;
        assert!((ratio - (-1.0f64).exp()).abs() < 0.01, "{ratio}");
        let t = TruthConfig {
            payload: Some(Payload {
                t_s: 0.05,
                mass_kg: 0.1,
            }),
            ..TruthConfig::default()
        };
        let mut p = plant(Realism {
            truth: Some(&t),
            ..Realism::default()
        });
        // Hover until the step that ends on the payload's time (its last RK4 stage sees it).
        assert!(fly(&mut p, hover(), 49)[2].abs() < 1e-9);
        // Then g·0.1/0.75 downward: 50 ms of it after 100 steps, within the one shared step.
        let v = fly(&mut p, hover(), 51)[2];
        let expected = 9.81 * 0.1 / 0.75 * 0.05;
        assert!((v - expected).abs() < 0.02 * expected, "{v} vs {expected}");
    }
}
