//! The plant as a stepping object: RK4 at a fixed step with the rotor forces held over it, the
//! disturbances evaluated at every RK4 stage time, and a ground plane at z = 0.

use crate::airframe::{self, Aero, Airframe};
use crate::disturbance::DisturbanceSchedule;
use crate::dynamics::{self, PlantState};
use crate::rk4::rk4_step;
use nalgebra::Vector4;

#[derive(Debug, Clone)]
pub struct Plant {
    params: Airframe,
    disturbances: DisturbanceSchedule,
    state: PlantState,
    t: f64,
    steps: u64,
    step_s: f64,
    /// Generalized inputs (u1..u4) of the last step, for the true acceleration.
    last_u: Vector4<f64>,
    /// Times the ground plane stopped the vehicle.
    pub ground_contacts: u64,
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
            disturbances,
            state: initial,
            t: 0.0,
            steps: 0,
            step_s,
            last_u: Vector4::new(params.hover_thrust(), 0.0, 0.0, 0.0),
            ground_contacts: 0,
        }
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

    pub fn params(&self) -> &Airframe {
        &self.params
    }

    pub fn aero(&self, t: f64) -> Aero {
        self.disturbances.aero(t)
    }

    /// Advances one step with the commanded rotor forces (clipped here, as the rotors would).
    pub fn step(&mut self, commanded: &[f64; 4]) {
        let f = dynamics::clip_forces(&self.params, commanded);
        let u: Vector4<f64> = airframe::mix(&self.params, &f);
        self.last_u = u;
        let p = self.params;
        let dist = &self.disturbances;
        self.state = rk4_step(self.t, &self.state, self.step_s, |t, x| {
            dynamics::derivative(&p, x, &u, &dist.aero(t))
        });
        self.steps += 1;
        // Time from the step count, so 80 000 steps of 1 ms end at exactly 80 s.
        self.t = self.steps as f64 * self.step_s;
        self.apply_ground();
    }

    /// True NED acceleration now (m/s²), with the inputs of the last step held: what an
    /// accelerometer senses (as specific force) at this instant.
    pub fn acceleration(&self) -> nalgebra::Vector3<f64> {
        let d = dynamics::derivative(&self.params, &self.state, &self.last_u, &self.aero(self.t));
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
