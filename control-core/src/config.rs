//! Controller configuration as written in a scenario, and its validation into a [`Design`]:
//! every gain is computed from poles here, and every bad value is refused with the field, the
//! value and the allowed range.

use crate::model::VehicleParams;
use crate::poles::{self, Pole, PoleError};
use nalgebra::Complex;
use serde::{Deserialize, Serialize};

pub use quad_config::ConfigError;

/// Which signals feed the position ESOs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum EsoDesign {
    /// `paper` on the sampled truth, `accel` when the controller flies on the estimator.
    #[default]
    Auto,
    /// The paper's order-5 ESO per axis on the measured position only.
    Paper,
    /// Reduced order: an order-3 ESO per axis on the IMU-measured NED acceleration (the chain
    /// y^(2) -> y^(3) -> b), with y and y' from the hybrid observer. Noise enters two
    /// differentiations later than on the position, and aerodynamic forces show up in the
    /// accelerometer at once.
    Accel,
}

fn default_accel_poles() -> Vec<Pole> {
    vec![Pole::Real(-50.0); 3]
}

fn one() -> f64 {
    1.0
}
fn default_delta() -> f64 {
    0.1
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Control rate (Hz); the ESOs and differentiators are discretized for it.
    pub rate_hz: f64,
    /// Closed-loop poles of the position chains (4 each; eq. (24)).
    pub position_poles: Vec<Pole>,
    /// Closed-loop poles of the yaw chain (2).
    pub yaw_poles: Vec<Pole>,
    /// Position ESO poles, eig(E) of eq. (19) (5).
    pub eso_position_poles: Vec<Pole>,
    /// Yaw ESO poles (3).
    pub eso_yaw_poles: Vec<Pole>,
    /// Signals that feed the position ESOs (`auto`, `paper`, `accel`).
    #[serde(default)]
    pub eso_design: EsoDesign,
    /// Poles of the acceleration ESO of the `accel` design (3).
    #[serde(default = "default_accel_poles")]
    pub eso_accel_poles: Vec<Pole>,
    /// Scales every ESO pole (bandwidth), 1 = the paper's design.
    #[serde(default = "one")]
    pub eso_bandwidth_scale: f64,
    /// Time constant (s) of the motors as the ESOs model their input: they are fed the
    /// first-order lag of the commanded Δ(x)τ, i.e. what the rotors actually deliver, instead
    /// of the command. 0 = the command (the paper's design).
    #[serde(default)]
    pub eso_motor_tau_s: f64,
    /// Position LD poles, eig(A) of eq. (28) (5).
    pub ld_position_poles: Vec<Pole>,
    /// Yaw ND poles (3).
    pub nd_yaw_poles: Vec<Pole>,
    /// ND exponent α of f_al (eq. (26)); the paper does not give it, α = 1 makes the ND linear.
    #[serde(default = "one")]
    pub nd_alpha: f64,
    /// ND linear-zone half width δ (eq. (26)).
    #[serde(default = "default_delta")]
    pub nd_delta: f64,
    /// The PX4-style cascade's parameters (`[controller.cascade]`, PX4's names and defaults).
    #[serde(default)]
    pub cascade: crate::cascade::CascadeConfig,
    /// The INDI baseline's tuning (`[controller.indi]`).
    #[serde(default)]
    pub indi: crate::indi::IndiConfig,
}

/// A validated controller design: poles as complex numbers and the gains derived from them.
#[derive(Debug, Clone)]
pub struct Design {
    pub params: VehicleParams,
    pub period: f64,
    /// γ0..γ3 of (s − λ)… for the position chains.
    pub position_gamma: [f64; 4],
    /// γ0, γ1 for yaw.
    pub yaw_gamma: [f64; 2],
    pub position_poles: Vec<Complex<f64>>,
    pub yaw_poles: Vec<Complex<f64>>,
    /// ESO poles after `eso_bandwidth_scale`.
    pub eso_position_poles: Vec<Complex<f64>>,
    pub eso_yaw_poles: Vec<Complex<f64>>,
    pub eso_design: EsoDesign,
    pub eso_accel_poles: Vec<Complex<f64>>,
    pub eso_motor_tau_s: f64,
    pub ld_position_poles: Vec<Complex<f64>>,
    pub nd_yaw_poles: Vec<Complex<f64>>,
    pub nd_alpha: f64,
    pub nd_delta: f64,
    /// The cascade's gains in this vehicle's units.
    pub cascade: crate::cascade::CascadeGains,
    pub indi: crate::indi::IndiConfig,
}

fn pole_list(
    section: &str,
    name: &str,
    poles: &[Pole],
    n: usize,
) -> Result<Vec<Complex<f64>>, ConfigError> {
    let field = format!("{section}.{name}");
    let shown = format!("{poles:?}");
    poles::validate(poles, n).map_err(|e| {
        let allowed = format!(
            "{n} finite poles with real part < 0, complex ones as [re, im] with their conjugate"
        );
        let reason = match e {
            PoleError::WrongCount { got, .. } => format!("has {got} poles"),
            other => other.to_string(),
        };
        ConfigError::new(field, shown, reason, allowed)
    })
}

fn positive(field: &str, v: f64, max: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 && v <= max {
        Ok(())
    } else {
        Err(ConfigError::new(
            field,
            v,
            "out of range",
            format!("0 < value <= {max}"),
        ))
    }
}

impl ControllerConfig {
    /// The paper's design (Section "Testing of the control law").
    pub fn paper() -> Self {
        let c = Pole::Complex;
        let r = Pole::Real;
        Self {
            rate_hz: 100.0,
            position_poles: vec![r(-2.5); 4],
            yaw_poles: vec![r(-2.0); 2],
            eso_position_poles: vec![
                c([-28.28, 28.28]),
                c([-28.28, -28.28]),
                r(-169.68),
                r(-226.24),
                r(-282.8),
            ],
            eso_yaw_poles: vec![c([-14.14, 14.14]), c([-14.14, -14.14]), r(-42.42)],
            eso_design: EsoDesign::Auto,
            eso_accel_poles: default_accel_poles(),
            eso_bandwidth_scale: 1.0,
            eso_motor_tau_s: 0.0,
            ld_position_poles: vec![
                r(-1.0),
                r(-5.0),
                r(-8.0),
                c([-15.0, 15.0]),
                c([-15.0, -15.0]),
            ],
            nd_yaw_poles: vec![r(-1.0), r(-5.0), r(-10.0)],
            nd_alpha: 1.0,
            nd_delta: 0.1,
            cascade: crate::cascade::CascadeConfig::default(),
            indi: crate::indi::IndiConfig::default(),
        }
    }

    /// Validates against `section` (used in messages, e.g. "controller") and derives the gains.
    pub fn design(&self, params: &VehicleParams, section: &str) -> Result<Design, ConfigError> {
        positive(&format!("{section}.rate_hz"), self.rate_hz, 10_000.0)?;
        positive(
            &format!("{section}.eso_bandwidth_scale"),
            self.eso_bandwidth_scale,
            100.0,
        )?;
        positive(&format!("{section}.nd_alpha"), self.nd_alpha, 10.0)?;
        let tau = self.eso_motor_tau_s;
        if !(tau.is_finite() && (0.0..=1.0).contains(&tau)) {
            return Err(ConfigError::new(
                format!("{section}.eso_motor_tau_s"),
                tau,
                "out of range",
                "0 <= eso_motor_tau_s <= 1 s (0 = the commanded input)",
            ));
        }
        positive(&format!("{section}.nd_delta"), self.nd_delta, 1e6)?;
        let position_poles = pole_list(section, "position_poles", &self.position_poles, 4)?;
        let yaw_poles = pole_list(section, "yaw_poles", &self.yaw_poles, 2)?;
        let scale = self.eso_bandwidth_scale;
        let eso_position_poles: Vec<_> =
            pole_list(section, "eso_position_poles", &self.eso_position_poles, 5)?
                .into_iter()
                .map(|p| p * scale)
                .collect();
        let eso_yaw_poles: Vec<_> = pole_list(section, "eso_yaw_poles", &self.eso_yaw_poles, 3)?
            .into_iter()
            .map(|p| p * scale)
            .collect();
        let eso_accel_poles: Vec<_> =
            pole_list(section, "eso_accel_poles", &self.eso_accel_poles, 3)?
                .into_iter()
                .map(|p| p * scale)
                .collect();
        let ld_position_poles =
            pole_list(section, "ld_position_poles", &self.ld_position_poles, 5)?;
        let nd_yaw_poles = pole_list(section, "nd_yaw_poles", &self.nd_yaw_poles, 3)?;
        let gp = poles::char_poly(&position_poles);
        let gy = poles::char_poly(&yaw_poles);
        Ok(Design {
            params: *params,
            period: 1.0 / self.rate_hz,
            position_gamma: [gp[0], gp[1], gp[2], gp[3]],
            yaw_gamma: [gy[0], gy[1]],
            position_poles,
            yaw_poles,
            eso_position_poles,
            eso_yaw_poles,
            eso_design: self.eso_design,
            eso_accel_poles,
            eso_motor_tau_s: self.eso_motor_tau_s,
            ld_position_poles,
            nd_yaw_poles,
            nd_alpha: self.nd_alpha,
            nd_delta: self.nd_delta,
            cascade: self.cascade.gains(params)?,
            indi: {
                self.indi.validate(self.rate_hz)?;
                self.indi
            },
        })
    }
}

impl Design {
    /// Resolves `auto`: the paper's ESO on truth, the acceleration ESO on estimates.
    pub fn resolve_eso(mut self, on_estimates: bool) -> Self {
        if self.eso_design == EsoDesign::Auto {
            self.eso_design = if on_estimates {
                EsoDesign::Accel
            } else {
                EsoDesign::Paper
            };
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_gains() {
        let d = ControllerConfig::paper()
            .design(&VehicleParams::PAPER, "controller")
            .unwrap();
        assert_eq!(d.position_gamma, [39.0625, 62.5, 37.5, 10.0]);
        assert_eq!(d.yaw_gamma, [4.0, 4.0]);
    }

    #[test]
    fn right_half_plane_is_named() {
        let mut c = ControllerConfig::paper();
        c.yaw_poles = vec![Pole::Real(-2.0), Pole::Real(0.5)];
        let e = c.design(&VehicleParams::PAPER, "controller").unwrap_err();
        assert_eq!(e.field, "controller.yaw_poles");
        assert!(e.allowed.contains("real part < 0"));
    }
}
