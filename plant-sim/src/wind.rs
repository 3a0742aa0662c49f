//! `[aero]`: the air the vehicle flies in and how it pushes. Linear drag on the air-relative
//! velocity (so wind acts only through drag), a constant wind, 1-cosine gusts and Dryden
//! turbulence ([`crate::turbulence`]). Absent: still air and no drag, today's plant.

use crate::turbulence::{Dryden, DrydenConfig};
use nalgebra::Vector3;
use quad_config::ConfigError;
use serde::{Deserialize, Serialize};

/// `[aero]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AeroConfig {
    /// Linear drag per NED axis (N per m/s of air-relative velocity).
    #[serde(default)]
    pub drag: [f64; 3],
    /// Constant wind, NED (m/s; the velocity of the air: [5, 0, 0] blows towards north).
    #[serde(default)]
    pub wind_mps: [f64; 3],
    #[serde(default)]
    pub gusts: Vec<Gust>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turbulence: Option<DrydenConfig>,
}

/// A 1-cosine gust: `amplitude/2 · (1 − cos(2π (t − t_s)/duration_s))` over its duration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gust {
    pub t_s: f64,
    pub duration_s: f64,
    /// Peak air velocity, NED (m/s).
    pub amplitude_mps: [f64; 3],
}

impl AeroConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (i, k) in self.drag.iter().enumerate() {
            if !(k.is_finite() && (0.0..=100.0).contains(k)) {
                return Err(ConfigError::new(
                    format!("aero.drag[{i}]"),
                    k,
                    "out of range",
                    "0 <= drag <= 100 N/(m/s)",
                ));
            }
        }
        let speed = |field: String, v: &[f64; 3]| {
            for (i, x) in v.iter().enumerate() {
                if !(x.is_finite() && x.abs() <= 100.0) {
                    return Err(ConfigError::new(
                        format!("{field}[{i}]"),
                        x,
                        "out of range",
                        "|wind| <= 100 m/s",
                    ));
                }
            }
            Ok(())
        };
        speed("aero.wind_mps".into(), &self.wind_mps)?;
        for (i, g) in self.gusts.iter().enumerate() {
            if !(g.t_s.is_finite() && g.t_s >= 0.0) {
                return Err(ConfigError::new(
                    format!("aero.gusts[{i}].t_s"),
                    g.t_s,
                    "out of range",
                    "t_s >= 0",
                ));
            }
            if !(g.duration_s.is_finite() && g.duration_s > 0.0 && g.duration_s <= 600.0) {
                return Err(ConfigError::new(
                    format!("aero.gusts[{i}].duration_s"),
                    g.duration_s,
                    "out of range",
                    "0 < duration_s <= 600",
                ));
            }
            speed(format!("aero.gusts[{i}].amplitude_mps"), &g.amplitude_mps)?;
        }
        if let Some(t) = &self.turbulence {
            t.validate()?;
        }
        Ok(())
    }
}

/// The air at the vehicle, stepped with the plant.
#[derive(Debug, Clone)]
pub struct Wind {
    drag: Vector3<f64>,
    mean: Vector3<f64>,
    gusts: Vec<Gust>,
    turbulence: Option<Dryden>,
    /// Unit vectors of the turbulence's u (along the mean wind) and v (across it) in NED.
    along: Vector3<f64>,
    across: Vector3<f64>,
}

impl Wind {
    /// `cfg` stepped every `h` s, the turbulence seeded with `seed`.
    pub fn new(cfg: &AeroConfig, h: f64, seed: u64) -> Self {
        let mean = Vector3::from(cfg.wind_mps);
        let horizontal = Vector3::new(mean[0], mean[1], 0.0);
        let along = if horizontal.norm() > 1e-9 {
            horizontal.normalize()
        } else {
            Vector3::new(1.0, 0.0, 0.0)
        };
        let across = Vector3::new(-along[1], along[0], 0.0);
        Self {
            drag: Vector3::from(cfg.drag),
            mean,
            gusts: cfg.gusts.clone(),
            turbulence: cfg
                .turbulence
                .as_ref()
                .map(|t| Dryden::new(t, mean.norm(), h, seed)),
            along,
            across,
        }
    }

    /// The air's velocity at scenario time `t` (NED, m/s), the turbulence as of its last step.
    pub fn air_velocity(&self, t: f64) -> Vector3<f64> {
        let mut v = self.mean;
        for g in &self.gusts {
            if t >= g.t_s && t < g.t_s + g.duration_s {
                let s =
                    0.5 * (1.0 - (2.0 * std::f64::consts::PI * (t - g.t_s) / g.duration_s).cos());
                v += Vector3::from(g.amplitude_mps) * s;
            }
        }
        if let Some(d) = &self.turbulence {
            let w = d.velocity();
            v += self.along * w[0] + self.across * w[1] + Vector3::new(0.0, 0.0, w[2]);
        }
        v
    }

    /// Drag force on a vehicle moving at `velocity` (NED, N).
    pub fn drag_force(&self, t: f64, velocity: &Vector3<f64>) -> Vector3<f64> {
        -self.drag.component_mul(&(velocity - self.air_velocity(t)))
    }

    /// Advances the turbulence one step.
    pub fn step(&mut self) {
        if let Some(d) = &mut self.turbulence {
            d.step();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drag_acts_on_the_air_relative_velocity_and_a_gust_is_one_minus_cosine() {
        let cfg = AeroConfig {
            drag: [0.5, 0.5, 0.2],
            wind_mps: [4.0, 0.0, 0.0],
            gusts: vec![Gust {
                t_s: 10.0,
                duration_s: 2.0,
                amplitude_mps: [0.0, 6.0, 0.0],
            }],
            turbulence: None,
        };
        let w = Wind::new(&cfg, 0.001, 1);
        // At rest in a 4 m/s wind: pushed downwind with 0.5·4 N.
        let f = w.drag_force(0.0, &Vector3::zeros());
        assert!((f - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-12, "{f}");
        // Flying with the wind: no force.
        assert!(w.drag_force(0.0, &Vector3::new(4.0, 0.0, 0.0)).norm() < 1e-12);
        // The gust peaks at mid-duration and is gone at its ends.
        assert!((w.air_velocity(11.0)[1] - 6.0).abs() < 1e-12);
        assert!(w.air_velocity(10.0)[1].abs() < 1e-12);
        assert!(w.air_velocity(12.0)[1].abs() < 1e-12);
        assert!((w.air_velocity(10.5)[1] - 3.0).abs() < 1e-12);
    }

    #[test]
    fn bad_values_are_refused_by_name() {
        let bad = |cfg: AeroConfig| cfg.validate().expect_err("refused").field;
        assert_eq!(
            bad(AeroConfig {
                drag: [0.1, -0.1, 0.0],
                ..AeroConfig::default()
            }),
            "aero.drag[1]"
        );
        assert_eq!(
            bad(AeroConfig {
                gusts: vec![Gust {
                    t_s: 1.0,
                    duration_s: 0.0,
                    amplitude_mps: [1.0; 3],
                }],
                ..AeroConfig::default()
            }),
            "aero.gusts[0].duration_s"
        );
        assert!(toml::from_str::<AeroConfig>("wind = [1, 0, 0]").is_err());
    }
}
