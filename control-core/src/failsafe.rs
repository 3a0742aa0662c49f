//! The failsafe law: level attitude, controlled descent, rotors off on the ground.
//!
//! Used when the controller can no longer trust its inputs (stale IMU, GPS lost beyond the
//! estimator's timeout, a deadline escalation). It needs far less than the ADRC law:
//! - **attitude** (from a fresh IMU, if there is one): a PD on roll and pitch towards level and a
//!   damper on the yaw rate; without it, equal rotor forces (no torque at all);
//! - **vertical state** (z and w, NED, from the estimator or a raw GPS fix, if trustworthy): a
//!   velocity loop on the descent rate, and landing detection (near z = 0, slow, for a while);
//!   without it, the same loop runs on a model of the vertical motion integrated from the
//!   commanded thrust (blind descent), and the rotors go off once the model has reached the
//!   ground plus a margin.
//!
//! Pure: `step` reads no clock and allocates nothing; the period is fixed at construction.

use crate::config::ConfigError;
use crate::model::{self, VehicleParams};
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::{Vector3, Vector4};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeConfig {
    /// Target descent rate (m/s, positive down).
    pub descent_rate_mps: f64,
    /// Vertical velocity loop gain (1/s).
    pub velocity_gain: f64,
    /// Roll/pitch PD towards level: stiffness (1/s²) and damping (1/s). Critically damped
    /// at 10 rad/s: the tilt a blind phase leaves (0.8 rad and 4 rad/s after a 0.3 s IMU
    /// loss at the paper's 0.09 N·m moment step) must be gone before the vehicle has sped
    /// off; at 4 rad/s (kp 16) the tilt stayed near 1 rad for half a second, the vehicle
    /// reached 8 m/s and the law restarted 6 m off was lost.
    pub attitude_kp: f64,
    pub attitude_kd: f64,
    /// Yaw-rate damping (1/s); with `yaw_rate_ki` critically damped at 2 rad/s.
    pub yaw_rate_kd: f64,
    /// Integral action on the roll/pitch error (1/s³) and on the yaw rate (1/s²), from the
    /// trim the law left: the PD alone holds a 0.1 N·m disturbance moment at 0.14 rad of
    /// tilt (and the yaw damper at 1.9 rad/s), and a trim that no longer matches the
    /// disturbance (it changed, or the law's average was off) leaves a tilt at the edge of
    /// the recovery envelope. kp/ki = 1 s, within the PID's stability bound ki < kp·kd.
    pub attitude_ki: f64,
    pub yaw_rate_ki: f64,
    /// Total thrust limits as fractions of the hover thrust m·g.
    pub thrust_min_fraction: f64,
    pub thrust_max_fraction: f64,
    /// Landed: z above -this (m, NED), |w| below `landed_speed_mps`, for `landed_time_s`.
    pub landed_altitude_m: f64,
    pub landed_speed_mps: f64,
    pub landed_time_s: f64,
    /// Blind descent: rotors off this long after the model reached the ground (s) ...
    pub blind_margin_s: f64,
    /// ... and at the latest after this long in the failsafe without vertical state (s).
    pub blind_max_s: f64,
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        Self {
            descent_rate_mps: 0.5,
            velocity_gain: 2.0,
            attitude_kp: 100.0,
            attitude_kd: 20.0,
            yaw_rate_kd: 4.0,
            attitude_ki: 100.0,
            yaw_rate_ki: 4.0,
            thrust_min_fraction: 0.6,
            thrust_max_fraction: 1.3,
            landed_altitude_m: 0.1,
            landed_speed_mps: 0.2,
            landed_time_s: 0.3,
            blind_margin_s: 2.0,
            blind_max_s: 30.0,
        }
    }
}

fn check(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::new(
            format!("failsafe.{field}"),
            v,
            "out of range",
            format!("{lo} < {field} <= {hi}"),
        ))
    }
}

fn check_non_negative(field: &str, v: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && (0.0..=hi).contains(&v) {
        Ok(())
    } else {
        Err(ConfigError::new(
            format!("failsafe.{field}"),
            v,
            "out of range",
            format!("0 <= {field} <= {hi}"),
        ))
    }
}

impl FailsafeConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check("descent_rate_mps", self.descent_rate_mps, 0.0, 10.0)?;
        check("velocity_gain", self.velocity_gain, 0.0, 100.0)?;
        check("attitude_kp", self.attitude_kp, 0.0, 1e4)?;
        check("attitude_kd", self.attitude_kd, 0.0, 1e3)?;
        check("yaw_rate_kd", self.yaw_rate_kd, 0.0, 1e3)?;
        check_non_negative("attitude_ki", self.attitude_ki, 1e5)?;
        check_non_negative("yaw_rate_ki", self.yaw_rate_ki, 1e4)?;
        if self.attitude_ki >= self.attitude_kp * self.attitude_kd {
            return Err(ConfigError::new(
                "failsafe.attitude_ki",
                self.attitude_ki,
                "unstable",
                format!(
                    "attitude_ki < attitude_kp · attitude_kd = {}",
                    self.attitude_kp * self.attitude_kd
                ),
            ));
        }
        check("thrust_min_fraction", self.thrust_min_fraction, 0.0, 1.0)?;
        check("thrust_max_fraction", self.thrust_max_fraction, 1.0, 4.0)?;
        check("landed_altitude_m", self.landed_altitude_m, 0.0, 10.0)?;
        check("landed_speed_mps", self.landed_speed_mps, 0.0, 10.0)?;
        check("landed_time_s", self.landed_time_s, 0.0, 60.0)?;
        check("blind_margin_s", self.blind_margin_s, 0.0, 600.0)?;
        check("blind_max_s", self.blind_max_s, 0.0, 3600.0)?;
        Ok(())
    }
}

/// What the failsafe can still trust this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FailsafeSensing {
    /// Euler angles and body rates from a fresh IMU.
    pub attitude: Option<(Vector3<f64>, Vector3<f64>)>,
    /// NED z (m) and w (m/s).
    pub vertical: Option<(f64, f64)>,
    /// Roll, pitch, yaw torque inputs (u2, u3, u4 of `model::mix`) the normal law needed on
    /// average just before: mostly the compensation of steady disturbance moments, which the
    /// descent keeps as feed-forward. Blind, equal rotor forces let the paper's 0.1 N·m
    /// aerodynamic moments tip the vehicle over within half a second.
    pub trim_torque: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailsafePhase {
    Descent,
    MotorsOff,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FailsafeOutput {
    /// Rotor forces f1..f4 (N), within [0, f_max].
    pub forces: [f64; 4],
    pub phase: FailsafePhase,
    /// Total thrust commanded (N).
    pub thrust: f64,
}

#[derive(Debug, Clone)]
pub struct Failsafe {
    cfg: FailsafeConfig,
    params: VehicleParams,
    dt: f64,
    active: bool,
    phase: FailsafePhase,
    elapsed: f64,
    /// Vertical model (blind descent): z, w.
    model_z: f64,
    model_w: f64,
    model_grounded_for: f64,
    landed_for: f64,
    last_thrust: f64,
    /// Integrated roll/pitch error (rad·s) and yaw rate (rad), since the engagement.
    attitude_integral: Vector3<f64>,
}

impl Failsafe {
    pub fn new(
        cfg: FailsafeConfig,
        params: VehicleParams,
        period: f64,
    ) -> Result<Self, ConfigError> {
        cfg.validate()?;
        if !(period.is_finite() && period > 0.0 && period <= 1.0) {
            return Err(ConfigError::new(
                "failsafe.period",
                period,
                "out of range",
                "0 < period <= 1 s",
            ));
        }
        Ok(Self {
            cfg,
            params,
            dt: period,
            active: false,
            phase: FailsafePhase::Descent,
            elapsed: 0.0,
            model_z: 0.0,
            model_w: 0.0,
            model_grounded_for: 0.0,
            landed_for: 0.0,
            last_thrust: params.hover_thrust(),
            attitude_integral: Vector3::zeros(),
        })
    }

    pub fn config(&self) -> &FailsafeConfig {
        &self.cfg
    }

    pub fn is_active(&self) -> bool {
        self.active
    }

    pub fn phase(&self) -> FailsafePhase {
        self.phase
    }

    /// Time in the failsafe (s).
    pub fn elapsed(&self) -> f64 {
        self.elapsed
    }

    /// Enters the failsafe from the last trusted vertical state (z, w NED). Engaging while
    /// active changes nothing.
    pub fn engage(&mut self, last_z: f64, last_w: f64) {
        if self.active {
            return;
        }
        self.active = true;
        self.phase = FailsafePhase::Descent;
        self.elapsed = 0.0;
        self.model_z = if last_z.is_finite() {
            last_z.min(0.0)
        } else {
            0.0
        };
        self.model_w = if last_w.is_finite() { last_w } else { 0.0 };
        self.model_grounded_for = 0.0;
        self.landed_for = 0.0;
        self.attitude_integral = Vector3::zeros();
    }

    pub fn disengage(&mut self) {
        self.active = false;
        self.phase = FailsafePhase::Descent;
    }

    /// One cycle of the law (engages with a rest state at the ground if not engaged).
    pub fn step(&mut self, s: &FailsafeSensing) -> FailsafeOutput {
        if !self.active {
            self.engage(0.0, 0.0);
        }
        let p = self.params;
        let c = self.cfg;
        let dt = self.dt;
        self.elapsed += dt;
        if self.phase == FailsafePhase::MotorsOff {
            return self.off();
        }
        // Vertical state: measured when available (and the model follows it), else the model.
        let (z, w, blind) = match s.vertical {
            Some((z, w)) if z.is_finite() && w.is_finite() => {
                self.model_z = z;
                self.model_w = w;
                (z, w, false)
            }
            _ => (self.model_z, self.model_w, true),
        };
        let hover = p.hover_thrust();
        let tilt = match s.attitude {
            Some((e, _)) => (e[0].cos() * e[1].cos()).max(0.5),
            None => 1.0,
        };
        let accel_cmd = c.velocity_gain * (c.descent_rate_mps - w); // m/s², NED down positive
        let thrust = (p.mass * (p.g - accel_cmd) / tilt)
            .clamp(c.thrust_min_fraction * hover, c.thrust_max_fraction * hover);
        self.last_thrust = thrust;

        // Landing.
        if blind {
            // The model: level vehicle, the commanded thrust, no disturbance.
            self.model_w += (p.g - thrust / p.mass) * dt;
            self.model_z += self.model_w * dt;
            if self.model_z >= 0.0 {
                self.model_z = 0.0;
                self.model_w = 0.0;
                self.model_grounded_for += dt;
            }
            if self.model_grounded_for >= c.blind_margin_s || self.elapsed >= c.blind_max_s {
                self.phase = FailsafePhase::MotorsOff;
                return self.off();
            }
        } else {
            if z >= -c.landed_altitude_m && w.abs() <= c.landed_speed_mps {
                self.landed_for += dt;
            } else {
                self.landed_for = 0.0;
            }
            if self.landed_for >= c.landed_time_s {
                self.phase = FailsafePhase::MotorsOff;
                return self.off();
            }
        }

        let (u2, u3, u4) = match s.attitude {
            Some((e, r)) if e.iter().chain(r.iter()).all(|v| v.is_finite()) => {
                let i = &mut self.attitude_integral;
                i[0] += e[0] * dt;
                i[1] += e[1] * dt;
                i[2] += r[2] * dt;
                (
                    p.ix * (-c.attitude_kp * e[0] - c.attitude_kd * r[0] - c.attitude_ki * i[0])
                        / p.d,
                    p.iy * (-c.attitude_kp * e[1] - c.attitude_kd * r[1] - c.attitude_ki * i[1])
                        / p.d,
                    p.iz * (-c.yaw_rate_kd * r[2] - c.yaw_rate_ki * i[2]),
                )
            }
            // Blind: the integral holds what it had learnt.
            _ => {
                let i = self.attitude_integral;
                (
                    -p.ix * c.attitude_ki * i[0] / p.d,
                    -p.iy * c.attitude_ki * i[1] / p.d,
                    -p.iz * c.yaw_rate_ki * i[2],
                )
            }
        };
        let trim = if s.trim_torque.iter().all(|v| v.is_finite()) {
            s.trim_torque
        } else {
            Vector3::zeros()
        };
        let (u2, u3, u4) = (u2 + trim[0], u3 + trim[1], u4 + trim[2]);
        let f = model::allocate(&p, &Vector4::new(thrust, u2, u3, u4));
        FailsafeOutput {
            forces: f.map(|x| {
                if x.is_finite() {
                    x.clamp(0.0, p.f_max)
                } else {
                    0.0
                }
            }),
            phase: FailsafePhase::Descent,
            thrust,
        }
    }

    fn off(&mut self) -> FailsafeOutput {
        self.last_thrust = 0.0;
        FailsafeOutput {
            forces: [0.0; 4],
            phase: FailsafePhase::MotorsOff,
            thrust: 0.0,
        }
    }
}

impl Snapshotable for Failsafe {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.bool(&mut self.active);
        let mut phase = (self.phase == FailsafePhase::MotorsOff) as u64;
        s.bounded(&mut phase, 2);
        self.phase = if phase == 1 {
            FailsafePhase::MotorsOff
        } else {
            FailsafePhase::Descent
        };
        for x in [
            &mut self.elapsed,
            &mut self.model_z,
            &mut self.model_w,
            &mut self.model_grounded_for,
            &mut self.landed_for,
            &mut self.last_thrust,
        ] {
            s.f64(x);
        }
        s.matrix(&mut self.attitude_integral);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: VehicleParams = VehicleParams::PAPER;
    const DT: f64 = 0.01;

    fn law() -> Failsafe {
        Failsafe::new(FailsafeConfig::default(), P, DT).expect("failsafe")
    }

    /// Vertical point mass plus roll/pitch/yaw rotation driven by the rotor forces, ground at 0.
    #[derive(Default)]
    struct Toy {
        z: f64,
        w: f64,
        att: Vector3<f64>,
        rates: Vector3<f64>,
        landed_hard: bool,
        /// A steady disturbance on (u2, u3, u4), in the mixer's units.
        disturbance: Vector3<f64>,
    }

    impl Toy {
        fn step(&mut self, f: &[f64; 4], dt: f64) {
            let mut u = model::mix(&P, f);
            for i in 0..3 {
                u[i + 1] += self.disturbance[i];
            }
            let tilt = self.att[0].cos() * self.att[1].cos();
            self.w += (P.g - u[0] * tilt / P.mass) * dt;
            self.z += self.w * dt;
            if self.z >= 0.0 {
                if self.w > 1.0 {
                    self.landed_hard = true;
                }
                self.z = 0.0;
                self.w = self.w.min(0.0);
            }
            let acc = Vector3::new(P.d * u[1] / P.ix, P.d * u[2] / P.iy, u[3] / P.iz);
            self.rates += acc * dt;
            self.att += self.rates * dt;
        }
    }

    #[test]
    fn bad_config_names_the_field() {
        let e = Failsafe::new(
            FailsafeConfig {
                descent_rate_mps: -1.0,
                ..FailsafeConfig::default()
            },
            P,
            DT,
        )
        .expect_err("negative descent rate");
        assert_eq!(e.field, "failsafe.descent_rate_mps");
        assert!(Failsafe::new(FailsafeConfig::default(), P, 0.0).is_err());
    }

    #[test]
    fn levels_a_tilted_vehicle() {
        let mut fs = law();
        let mut toy = Toy {
            z: -5.0,
            att: Vector3::new(0.3, -0.2, 0.0),
            rates: Vector3::new(0.5, 0.0, 1.0),
            ..Toy::default()
        };
        fs.engage(toy.z, 0.0);
        for _ in 0..500 {
            let out = fs.step(&FailsafeSensing {
                attitude: Some((toy.att, toy.rates)),
                vertical: Some((toy.z, toy.w)),
                ..FailsafeSensing::default()
            });
            toy.step(&out.forces, DT);
        }
        assert!(
            toy.att[0].abs() < 0.01 && toy.att[1].abs() < 0.01,
            "{}",
            toy.att
        );
        assert!(toy.rates.norm() < 0.02, "{}", toy.rates);
    }

    #[test]
    fn descends_at_the_set_rate_lands_and_turns_the_rotors_off() {
        let mut fs = law();
        let mut toy = Toy {
            z: -3.0,
            w: -0.5, // climbing when it engages
            ..Toy::default()
        };
        fs.engage(toy.z, toy.w);
        let mut max_w: f64 = 0.0;
        let mut off_at = None;
        for i in 0..3000 {
            let out = fs.step(&FailsafeSensing {
                attitude: Some((toy.att, toy.rates)),
                vertical: Some((toy.z, toy.w)),
                ..FailsafeSensing::default()
            });
            for f in out.forces {
                assert!((0.0..=P.f_max).contains(&f), "{f}");
            }
            if out.phase == FailsafePhase::MotorsOff {
                assert_eq!(out.forces, [0.0; 4]);
                off_at.get_or_insert(i);
            } else {
                assert!(off_at.is_none(), "rotors came back on by themselves");
            }
            toy.step(&out.forces, DT);
            max_w = max_w.max(toy.w);
        }
        assert!(off_at.is_some(), "never turned the rotors off");
        assert!(toy.z == 0.0 && !toy.landed_hard);
        assert!(max_w < 0.7, "descent too fast: {max_w} m/s");
        // 3 m at 0.5 m/s is about 6 s.
        let t = off_at.map(|i| i as f64 * DT).unwrap_or(0.0);
        assert!((5.0..10.0).contains(&t), "off after {t} s");
    }

    #[test]
    fn blind_descent_uses_equal_forces_and_ends_with_rotors_off() {
        let mut fs = law();
        let mut toy = Toy {
            z: -2.0,
            ..Toy::default()
        };
        fs.engage(toy.z, 0.0);
        let mut phases = Vec::new();
        for _ in 0..1500 {
            let out = fs.step(&FailsafeSensing::default());
            let f0 = out.forces[0];
            assert!(
                out.forces.iter().all(|f| (f - f0).abs() < 1e-12),
                "torque without attitude"
            );
            toy.step(&out.forces, DT);
            phases.push(out.phase);
        }
        assert_eq!(phases.last(), Some(&FailsafePhase::MotorsOff));
        assert!(
            toy.z == 0.0 && !toy.landed_hard,
            "z {} hard {}",
            toy.z,
            toy.landed_hard
        );
        // Off only after the model reached the ground plus the margin: >= 4 s + 2 s.
        let first_off = phases
            .iter()
            .position(|p| *p == FailsafePhase::MotorsOff)
            .unwrap_or(0);
        assert!(
            first_off as f64 * DT > 5.0,
            "off after {} s",
            first_off as f64 * DT
        );
    }

    #[test]
    fn blind_descent_keeps_the_trim_against_a_steady_disturbance_moment() {
        let disturbance = Vector3::new(0.5, -0.3, 0.1);
        let fly = |trim: Vector3<f64>| {
            let mut fs = law();
            let mut toy = Toy {
                z: -5.0,
                disturbance,
                ..Toy::default()
            };
            fs.engage(toy.z, 0.0);
            for _ in 0..50 {
                let out = fs.step(&FailsafeSensing {
                    trim_torque: trim,
                    ..FailsafeSensing::default()
                });
                toy.step(&out.forces, DT);
            }
            toy.att.norm()
        };
        // The trim the normal law held: the disturbance's compensation.
        let with = fly(-disturbance);
        let without = fly(Vector3::zeros());
        assert!(with < 1e-3, "tilt with the trim after 0.5 s: {with} rad");
        assert!(without > 0.1, "tilt without it: {without} rad");
        // A non-finite trim is ignored (equal forces).
        let mut fs = law();
        fs.engage(-5.0, 0.0);
        let out = fs.step(&FailsafeSensing {
            trim_torque: Vector3::new(f64::NAN, 0.0, 0.0),
            ..FailsafeSensing::default()
        });
        assert!(out.forces.iter().all(|f| (f - out.forces[0]).abs() < 1e-12));
    }

    #[test]
    fn levels_against_a_disturbance_moment_the_trim_does_not_match() {
        // The disturbance changed since the law's trim was taken: half of it is left over.
        let disturbance = Vector3::new(0.1 / P.d, -0.1 / P.d, 0.1);
        let mut fs = law();
        let mut toy = Toy {
            z: -20.0,
            disturbance,
            ..Toy::default()
        };
        fs.engage(toy.z, 0.0);
        for _ in 0..600 {
            let out = fs.step(&FailsafeSensing {
                attitude: Some((toy.att, toy.rates)),
                vertical: Some((toy.z, toy.w)),
                trim_torque: -disturbance * 0.5,
            });
            toy.step(&out.forces, DT);
        }
        // PD alone would settle at 0.07 rad of tilt (0.05 N·m / (ix·kp)) and 0.96 rad/s of yaw.
        assert!(
            toy.att[0].abs() < 0.02 && toy.att[1].abs() < 0.02,
            "tilt {}",
            toy.att
        );
        assert!(toy.rates.norm() < 0.05, "rates {}", toy.rates);
    }

    #[test]
    fn an_unstable_integral_gain_is_refused() {
        let d = FailsafeConfig::default();
        let cfg = FailsafeConfig {
            attitude_ki: d.attitude_kp * d.attitude_kd,
            ..d
        };
        let e = cfg.validate().expect_err("unstable");
        assert!(e.to_string().contains("attitude_ki"), "{e}");
    }

    #[test]
    fn disengage_and_engage_start_over() {
        let mut fs = law();
        fs.engage(0.0, 0.0);
        for _ in 0..100 {
            fs.step(&FailsafeSensing {
                attitude: None,
                vertical: Some((0.0, 0.0)),
                ..FailsafeSensing::default()
            });
        }
        assert_eq!(fs.phase(), FailsafePhase::MotorsOff);
        fs.disengage();
        assert!(!fs.is_active());
        fs.engage(-3.0, 0.0);
        let out = fs.step(&FailsafeSensing {
            attitude: None,
            vertical: Some((-3.0, 0.0)),
            ..FailsafeSensing::default()
        });
        assert_eq!(out.phase, FailsafePhase::Descent);
        assert!(out.thrust > 0.0 && out.thrust < P.hover_thrust());
    }
}
