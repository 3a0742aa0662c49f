//! `[truth]`: the true vehicle where it differs from the nominal `[vehicle]` the controller is
//! designed on (model error), and a payload change in flight. Absent keys keep the nominal
//! value, so an empty or absent section is today's plant.

use crate::airframe::Airframe;
use quad_config::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthConfig {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ix: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iy: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iz: Option<f64>,
    /// Arm length (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub d: Option<f64>,
    /// Force-to-moment ratio (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mu: Option<f64>,
    /// The true thrust coefficient over the nominal one: every rotor's force scales by it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thrust_coefficient_scale: Option<f64>,
    /// A mass change in flight.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub payload: Option<Payload>,
}

/// `mass_kg` added at scenario time `t_s` (negative: dropped), at the centre of mass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Payload {
    pub t_s: f64,
    pub mass_kg: f64,
}

impl TruthConfig {
    /// The true airframe: `nominal` with this section's values.
    pub fn airframe(&self, nominal: &Airframe) -> Airframe {
        Airframe {
            mass: self.mass.unwrap_or(nominal.mass),
            ix: self.ix.unwrap_or(nominal.ix),
            iy: self.iy.unwrap_or(nominal.iy),
            iz: self.iz.unwrap_or(nominal.iz),
            d: self.d.unwrap_or(nominal.d),
            mu: self.mu.unwrap_or(nominal.mu),
            ..*nominal
        }
    }

    pub fn thrust_coefficient(&self) -> f64 {
        self.thrust_coefficient_scale.unwrap_or(1.0)
    }

    /// Range checks against the nominal airframe.
    pub fn validate(&self, nominal: &Airframe) -> Result<(), ConfigError> {
        let positive = |k: &str, v: Option<f64>, hi: f64| match v {
            Some(v) if !(v.is_finite() && v > 0.0 && v <= hi) => Err(ConfigError::new(
                format!("truth.{k}"),
                v,
                "out of range",
                format!("0 < {k} <= {hi}"),
            )),
            _ => Ok(()),
        };
        positive("mass", self.mass, 1000.0)?;
        positive("ix", self.ix, 1000.0)?;
        positive("iy", self.iy, 1000.0)?;
        positive("iz", self.iz, 1000.0)?;
        positive("d", self.d, 100.0)?;
        positive("mu", self.mu, 100.0)?;
        if let Some(k) = self.thrust_coefficient_scale {
            crate::rotors::scale_in_range("truth.thrust_coefficient_scale", k)?;
        }
        if let Some(p) = self.payload {
            if !(p.t_s.is_finite() && p.t_s >= 0.0) {
                return Err(ConfigError::new(
                    "truth.payload.t_s",
                    p.t_s,
                    "out of range",
                    "t_s >= 0",
                ));
            }
            let m = self.mass.unwrap_or(nominal.mass);
            if !(p.mass_kg.is_finite() && m + p.mass_kg > 0.0 && p.mass_kg <= 1000.0) {
                return Err(ConfigError::new(
                    "truth.payload.mass_kg",
                    p.mass_kg,
                    "the vehicle's mass must stay positive",
                    format!("-{m} < mass_kg <= 1000"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOMINAL: Airframe = Airframe {
        mass: 2.0,
        ix: 1.25,
        iy: 1.25,
        iz: 2.5,
        d: 0.2,
        mu: 0.1,
        g: 9.81,
        f_max: 6.0,
    };

    #[test]
    fn absent_keys_keep_the_nominal_vehicle() {
        assert_eq!(TruthConfig::default().airframe(&NOMINAL), NOMINAL);
        let t: TruthConfig = toml::from_str(
            "mass = 2.4\nthrust_coefficient_scale = 0.9\n[payload]\nt_s = 40\nmass_kg = 0.3\n",
        )
        .expect("parses");
        let a = t.airframe(&NOMINAL);
        assert_eq!((a.mass, a.ix, a.f_max), (2.4, 1.25, 6.0));
        assert_eq!(t.thrust_coefficient(), 0.9);
        assert!(t.validate(&NOMINAL).is_ok());
    }

    #[test]
    fn bad_values_are_refused_by_name() {
        let field = |text: &str| {
            toml::from_str::<TruthConfig>(text)
                .expect("parses")
                .validate(&NOMINAL)
                .expect_err("refused")
                .field
        };
        assert_eq!(field("mass = -1"), "truth.mass");
        assert_eq!(field("iz = 0"), "truth.iz");
        assert_eq!(
            field("thrust_coefficient_scale = 3"),
            "truth.thrust_coefficient_scale"
        );
        assert_eq!(
            field("[payload]\nt_s = 1\nmass_kg = -2.5"),
            "truth.payload.mass_kg"
        );
        assert!(toml::from_str::<TruthConfig>("mas = 1").is_err());
    }
}
