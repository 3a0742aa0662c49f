//! The paper's robust law (11): feedback linearization with b(x) and the output derivatives
//! estimated online by four linear ESOs (3 × order 5, 1 × order 3) from the measured position
//! and yaw only. The ESOs are fed the *commanded* Δ(x)τ (the paper's design), or, with
//! `eso_motor_tau_s`, what first-order motors of that time constant make of it: a lagging
//! rotor otherwise shows up in the ESO as a disturbance it cancels a lag too late.

use crate::config::{ConfigError, Design, EsoDesign};
use crate::controller::{
    wrap_angle, ControlInput, ControlOutput, Controller, ControllerKind, FlCore, Measurement,
    OutputDerivatives,
};
use crate::eso::LinearEso;
use crate::model::{self, FlState};
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::Vector4;

#[derive(Debug, Clone)]
pub struct AdrcController {
    core: FlCore,
    position: PositionEsos,
    yaw_eso: LinearEso<3>,
    input: MotorInputModel,
}

/// The ESOs' input through first-order motors, exactly discretized for a command held over
/// the period: the state s follows the command v with e^{−T/τ} per period, and the ESO gets
/// the period's mean v + (s − v)·(τ/T)(1 − e^{−T/τ}).
#[derive(Debug, Clone, Copy)]
struct MotorInputModel {
    decay: f64,
    mean: f64,
    state: Vector4<f64>,
}

impl MotorInputModel {
    fn new(tau: f64, period: f64) -> Self {
        let (decay, mean) = if tau > 0.0 {
            let a = (-period / tau).exp();
            (a, tau / period * (1.0 - a))
        } else {
            (0.0, 0.0)
        };
        Self {
            decay,
            mean,
            state: Vector4::zeros(),
        }
    }

    /// The input the ESOs see over the coming period for the command `v`.
    fn apply(&mut self, v: &Vector4<f64>) -> Vector4<f64> {
        let gap = self.state - v;
        self.state = v + gap * self.decay;
        v + gap * self.mean
    }
}

/// The position channel observers of the chosen design. Stored inline (not boxed): the
/// controller is built once, and the step should not chase a pointer.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
enum PositionEsos {
    /// Order 5 on y: [y, y', y'', y''', b].
    Paper([LinearEso<5>; 3]),
    /// Order 3 on y'': [y'', y''', b]; y and y' from the measurement.
    Accel([LinearEso<3>; 3]),
}

impl AdrcController {
    pub fn new(design: &Design) -> Result<Self, ConfigError> {
        let wrap = |e: crate::eso::EsoError| {
            ConfigError::new(
                "controller.eso_*_poles",
                "ESO",
                e.to_string(),
                "poles that give an observable discrete ESO",
            )
        };
        let position = match design.eso_design {
            EsoDesign::Accel => {
                let e =
                    LinearEso::<3>::new(&design.eso_accel_poles, design.period).map_err(wrap)?;
                PositionEsos::Accel([e.clone(), e.clone(), e])
            }
            EsoDesign::Paper | EsoDesign::Auto => {
                let e =
                    LinearEso::<5>::new(&design.eso_position_poles, design.period).map_err(wrap)?;
                PositionEsos::Paper([e.clone(), e.clone(), e])
            }
        };
        let yaw_eso = LinearEso::<3>::new(&design.eso_yaw_poles, design.period).map_err(wrap)?;
        Ok(Self {
            core: FlCore::new(design)?,
            position,
            yaw_eso,
            input: MotorInputModel::new(design.eso_motor_tau_s, design.period),
        })
    }

    pub fn eso_design(&self) -> EsoDesign {
        match self.position {
            PositionEsos::Paper(_) => EsoDesign::Paper,
            PositionEsos::Accel(_) => EsoDesign::Accel,
        }
    }

    pub fn yaw_eso(&self) -> &LinearEso<3> {
        &self.yaw_eso
    }
}

impl Controller for AdrcController {
    fn kind(&self) -> ControllerKind {
        ControllerKind::Adrc
    }

    fn reset(&mut self, m: &Measurement, setpoint: &Vector4<f64>) {
        self.core.reset(setpoint);
        match &mut self.position {
            PositionEsos::Paper(e) => {
                for (eso, y0) in e.iter_mut().zip(m.position.iter()) {
                    eso.reset(*y0);
                }
            }
            PositionEsos::Accel(e) => {
                for eso in e.iter_mut() {
                    eso.reset(0.0);
                }
            }
        }
        self.yaw_eso.reset(m.euler[2]);
        self.input.state = Vector4::zeros();
    }

    fn snapshot(&mut self, s: &mut Snapshot) {
        self.core.snapshot(s);
        match &mut self.position {
            PositionEsos::Paper(e) => e.iter_mut().for_each(|x| x.snapshot(s)),
            PositionEsos::Accel(e) => e.iter_mut().for_each(|x| x.snapshot(s)),
        }
        self.yaw_eso.snapshot(s);
        s.matrix(&mut self.input.state);
    }

    fn restart_in_flight(&mut self, m: &Measurement) {
        self.core.restart_from(m);
        // The jerk the restarted thrust state gives on the measured rates: a vehicle that
        // is still turning when the law takes over (up to the recovery envelope's 1 rad/s,
        // ≈ 7 m/s³) had its ESOs start at zero jerk, and their correction of that mismatch
        // kicked the disturbance estimate (b̂ ≈ 3000) and the vehicle over within 0.1 s.
        let p = *self.core.params();
        let (_, jerk) = model::nominal_position_derivatives(
            &p,
            &FlState {
                euler: m.euler,
                rates: m.rates,
                zeta: self.core.thrust.zeta,
                xi: self.core.thrust.xi,
            },
        );
        match &mut self.position {
            PositionEsos::Paper(e) => {
                for (i, eso) in e.iter_mut().enumerate() {
                    eso.reset_with(&[m.position[i], m.velocity[i], m.acceleration[i], jerk[i]]);
                }
            }
            PositionEsos::Accel(e) => {
                for (i, eso) in e.iter_mut().enumerate() {
                    eso.reset_with(&[m.acceleration[i], jerk[i]]);
                }
            }
        }
        let psi_rate = crate::controller::yaw_rate(&m.euler, &m.rates);
        self.yaw_eso.reset_with(&[m.euler[2], psi_rate]);
        self.input.state = Vector4::zeros();
    }

    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let m = &input.measurement;
        let sampled = input.sampled;
        let mut y = OutputDerivatives {
            position: [[0.0; 4]; 3],
            yaw: [0.0; 2],
        };
        let mut b_hat = Vector4::zeros();
        match &mut self.position {
            PositionEsos::Paper(e) => {
                for i in 0..3 {
                    let z = if sampled {
                        e[i].correct(m.position[i])
                    } else {
                        e[i].coast()
                    };
                    y.position[i] = [z[0], z[1], z[2], z[3]];
                    b_hat[i] = z[4];
                }
            }
            PositionEsos::Accel(e) => {
                for i in 0..3 {
                    let z = if sampled {
                        e[i].correct(m.acceleration[i])
                    } else {
                        e[i].coast()
                    };
                    y.position[i] = [m.position[i], m.velocity[i], z[0], z[1]];
                    b_hat[i] = z[2];
                }
            }
        }
        // The yaw ESO runs on an unwrapped angle: measure relative to its own estimate.
        let z1 = self.yaw_eso.estimate()[0];
        let psi = z1 + wrap_angle(m.euler[2] - z1);
        let z = if sampled {
            self.yaw_eso.correct(psi)
        } else {
            self.yaw_eso.coast()
        };
        y.yaw = [z[0], z[1]];
        b_hat[3] = z[2];
        let out = self.core.apply(&y, &b_hat, &m.euler, &input.setpoint);
        let att = FlCore::solve_attitude(&m.euler);
        let commanded = model::delta_matrix(self.core.params(), &att, out.zeta) * out.tau;
        let v = self.input.apply(&commanded);
        match &mut self.position {
            PositionEsos::Paper(e) => e.iter_mut().zip(v.iter()).for_each(|(e, v)| e.predict(*v)),
            PositionEsos::Accel(e) => e.iter_mut().zip(v.iter()).for_each(|(e, v)| e.predict(*v)),
        }
        self.yaw_eso.predict(v[3]);
        out
    }
}
