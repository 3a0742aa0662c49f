//! The standard feedback-linearization law (9): b(x) and the output derivatives are computed
//! from the measured state with the nominal parameters, aerodynamic terms neglected. This is
//! the paper's baseline, which is why constant forces and moments leave a steady offset.

use crate::config::{ConfigError, Design};
use crate::controller::{
    ControlInput, ControlOutput, Controller, ControllerKind, FlCore, Measurement, OutputDerivatives,
};
use crate::model::{self, Aero, FlState};
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::Vector4;

#[derive(Debug, Clone)]
pub struct FlController {
    core: FlCore,
}

impl FlController {
    pub fn new(design: &Design) -> Result<Self, ConfigError> {
        Ok(Self {
            core: FlCore::new(design)?,
        })
    }
}

impl Controller for FlController {
    fn kind(&self) -> ControllerKind {
        ControllerKind::Fl
    }

    fn reset(&mut self, _m: &Measurement, setpoint: &Vector4<f64>) {
        self.core.reset(setpoint);
    }

    fn snapshot(&mut self, s: &mut Snapshot) {
        self.core.snapshot(s);
    }

    fn restart_in_flight(&mut self, m: &Measurement) {
        self.core.restart_from(m);
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let m = &input.measurement;
        let p = *self.core.params();
        let s = FlState {
            euler: m.euler,
            rates: m.rates,
            zeta: self.core.thrust.zeta,
            xi: self.core.thrust.xi,
        };
        let (acc, jerk) = model::nominal_position_derivatives(&p, &s);
        let mut y = OutputDerivatives {
            position: [[0.0; 4]; 3],
            yaw: [m.euler[2], model::euler_rates(&m.euler, &m.rates)[2]],
        };
        for i in 0..3 {
            y.position[i] = [m.position[i], m.velocity[i], acc[i], jerk[i]];
        }
        let b = model::b_vector(&p, &s, &Aero::ZERO);
        self.core.apply(&y, &b, &m.euler, &input.setpoint)
    }
}
