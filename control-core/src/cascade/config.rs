//! The cascade's gains as PX4 names them, with PX4's published defaults, and their mapping to
//! this vehicle's physical units.
//!
//! PX4's position and velocity gains are physical (1/s, m/s² per m/s) and carry over as they
//! are. Its rate gains act on *normalized* torque: the mixer maps ±1 to the airframe's full
//! differential authority. Here that authority is d·f_max for roll and pitch (one rotor of a
//! pair at f_max, the other at 0: the torque limit of the allocation) and μ·f_max for yaw, so
//! a rate gain K (normalized per rad/s) becomes K·d·f_max N·m per rad/s (K·μ·f_max for yaw).
//! Collective thrust: PX4's normalized thrust 1 is 4·f_max, its hover thrust m·g/(4·f_max).

use crate::config::ConfigError;
use crate::model::VehicleParams;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CascadeConfig {
    /// `MPC_XY_P`, `MPC_Z_P`: position → velocity (1/s).
    pub mpc_xy_p: f64,
    pub mpc_z_p: f64,
    /// `MPC_XY_VEL_{P,I,D}_ACC`, `MPC_Z_VEL_{P,I,D}_ACC`: velocity → acceleration.
    pub mpc_xy_vel_p_acc: f64,
    pub mpc_xy_vel_i_acc: f64,
    pub mpc_xy_vel_d_acc: f64,
    pub mpc_z_vel_p_acc: f64,
    pub mpc_z_vel_i_acc: f64,
    pub mpc_z_vel_d_acc: f64,
    /// `MPC_XY_VEL_MAX`, `MPC_Z_VEL_MAX_UP`, `MPC_Z_VEL_MAX_DN` (m/s).
    pub mpc_xy_vel_max: f64,
    pub mpc_z_vel_max_up: f64,
    pub mpc_z_vel_max_dn: f64,
    /// `MPC_TILTMAX_AIR` (deg).
    pub mpc_tiltmax_air_deg: f64,
    /// `MPC_THR_MIN`, `MPC_THR_MAX` (normalized collective thrust).
    pub mpc_thr_min: f64,
    pub mpc_thr_max: f64,
    /// `MC_ROLL_P`, `MC_PITCH_P`, `MC_YAW_P` (1/s) and `MC_YAW_WEIGHT`.
    pub mc_roll_p: f64,
    pub mc_pitch_p: f64,
    pub mc_yaw_p: f64,
    pub mc_yaw_weight: f64,
    /// `MC_ROLLRATE_MAX`, `MC_PITCHRATE_MAX`, `MC_YAWRATE_MAX` (deg/s).
    pub mc_rollrate_max_deg: f64,
    pub mc_pitchrate_max_deg: f64,
    pub mc_yawrate_max_deg: f64,
    /// `MC_{ROLL,PITCH,YAW}RATE_{P,I,D}` (normalized torque per rad/s, per rad, per rad/s²).
    pub mc_rollrate_p: f64,
    pub mc_rollrate_i: f64,
    pub mc_rollrate_d: f64,
    pub mc_pitchrate_p: f64,
    pub mc_pitchrate_i: f64,
    pub mc_pitchrate_d: f64,
    pub mc_yawrate_p: f64,
    pub mc_yawrate_i: f64,
    pub mc_yawrate_d: f64,
    /// `MC_RR_INT_LIM`, `MC_PR_INT_LIM`, `MC_YR_INT_LIM` (normalized torque).
    pub mc_rr_int_lim: f64,
    pub mc_pr_int_lim: f64,
    pub mc_yr_int_lim: f64,
    /// Low-pass cut-off of the rate loop's D term (Hz), `IMU_DGYRO_CUTOFF`.
    pub imu_dgyro_cutoff_hz: f64,
}

impl Default for CascadeConfig {
    /// PX4's defaults (v1.14 parameter reference).
    fn default() -> Self {
        Self {
            mpc_xy_p: 0.95,
            mpc_z_p: 1.0,
            mpc_xy_vel_p_acc: 1.8,
            mpc_xy_vel_i_acc: 0.4,
            mpc_xy_vel_d_acc: 0.2,
            mpc_z_vel_p_acc: 4.0,
            mpc_z_vel_i_acc: 2.0,
            mpc_z_vel_d_acc: 0.0,
            mpc_xy_vel_max: 12.0,
            mpc_z_vel_max_up: 3.0,
            mpc_z_vel_max_dn: 1.5,
            mpc_tiltmax_air_deg: 45.0,
            mpc_thr_min: 0.12,
            mpc_thr_max: 1.0,
            mc_roll_p: 6.5,
            mc_pitch_p: 6.5,
            mc_yaw_p: 2.8,
            mc_yaw_weight: 0.4,
            mc_rollrate_max_deg: 220.0,
            mc_pitchrate_max_deg: 220.0,
            mc_yawrate_max_deg: 200.0,
            mc_rollrate_p: 0.15,
            mc_rollrate_i: 0.2,
            mc_rollrate_d: 0.003,
            mc_pitchrate_p: 0.15,
            mc_pitchrate_i: 0.2,
            mc_pitchrate_d: 0.003,
            mc_yawrate_p: 0.2,
            mc_yawrate_i: 0.1,
            mc_yawrate_d: 0.0,
            mc_rr_int_lim: 0.3,
            mc_pr_int_lim: 0.3,
            mc_yr_int_lim: 0.3,
            imu_dgyro_cutoff_hz: 30.0,
        }
    }
}

/// The gains in this vehicle's units (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CascadeGains {
    pub pos_p: [f64; 3],
    pub vel_p: [f64; 3],
    pub vel_i: [f64; 3],
    pub vel_d: [f64; 3],
    pub vel_max_xy: f64,
    pub vel_max_up: f64,
    pub vel_max_down: f64,
    pub tilt_max: f64,
    /// Collective thrust limits (N).
    pub thrust_min: f64,
    pub thrust_max: f64,
    /// Attitude P (roll, pitch, yaw; the yaw entry already divided by the weight, as PX4's
    /// `setProportionalGain` does) and the yaw weight.
    pub att_p: [f64; 3],
    pub yaw_weight: f64,
    pub rate_max: [f64; 3],
    /// Rate PID in N·m per rad/s, N·m per rad, N·m per rad/s².
    pub rate_p: [f64; 3],
    pub rate_i: [f64; 3],
    pub rate_d: [f64; 3],
    /// Integrator limits (N·m).
    pub rate_int_lim: [f64; 3],
    pub dgyro_cutoff_hz: f64,
}

fn check(field: &str, v: f64, lo: f64, hi: f64, lo_open: bool) -> Result<(), ConfigError> {
    quad_config::check_range(&format!("controller.cascade.{field}"), v, lo, hi, lo_open)
}

impl CascadeConfig {
    /// Validates every field and maps the gains onto `p`'s torque and thrust authority.
    pub fn gains(&self, p: &VehicleParams) -> Result<CascadeGains, ConfigError> {
        for (name, v) in [
            ("mpc_xy_p", self.mpc_xy_p),
            ("mpc_z_p", self.mpc_z_p),
            ("mpc_xy_vel_p_acc", self.mpc_xy_vel_p_acc),
            ("mpc_z_vel_p_acc", self.mpc_z_vel_p_acc),
            ("mc_roll_p", self.mc_roll_p),
            ("mc_pitch_p", self.mc_pitch_p),
            ("mc_yaw_p", self.mc_yaw_p),
            ("mc_rollrate_p", self.mc_rollrate_p),
            ("mc_pitchrate_p", self.mc_pitchrate_p),
            ("mc_yawrate_p", self.mc_yawrate_p),
            ("mpc_xy_vel_max", self.mpc_xy_vel_max),
            ("mpc_z_vel_max_up", self.mpc_z_vel_max_up),
            ("mpc_z_vel_max_dn", self.mpc_z_vel_max_dn),
            ("mc_rollrate_max_deg", self.mc_rollrate_max_deg),
            ("mc_pitchrate_max_deg", self.mc_pitchrate_max_deg),
            ("mc_yawrate_max_deg", self.mc_yawrate_max_deg),
            ("imu_dgyro_cutoff_hz", self.imu_dgyro_cutoff_hz),
        ] {
            check(name, v, 0.0, 1e4, true)?;
        }
        for (name, v) in [
            ("mpc_xy_vel_i_acc", self.mpc_xy_vel_i_acc),
            ("mpc_xy_vel_d_acc", self.mpc_xy_vel_d_acc),
            ("mpc_z_vel_i_acc", self.mpc_z_vel_i_acc),
            ("mpc_z_vel_d_acc", self.mpc_z_vel_d_acc),
            ("mc_rollrate_i", self.mc_rollrate_i),
            ("mc_rollrate_d", self.mc_rollrate_d),
            ("mc_pitchrate_i", self.mc_pitchrate_i),
            ("mc_pitchrate_d", self.mc_pitchrate_d),
            ("mc_yawrate_i", self.mc_yawrate_i),
            ("mc_yawrate_d", self.mc_yawrate_d),
            ("mc_rr_int_lim", self.mc_rr_int_lim),
            ("mc_pr_int_lim", self.mc_pr_int_lim),
            ("mc_yr_int_lim", self.mc_yr_int_lim),
        ] {
            check(name, v, 0.0, 1e4, false)?;
        }
        check("mc_yaw_weight", self.mc_yaw_weight, 0.0, 1.0, true)?;
        check(
            "mpc_tiltmax_air_deg",
            self.mpc_tiltmax_air_deg,
            0.0,
            89.0,
            true,
        )?;
        check("mpc_thr_min", self.mpc_thr_min, 0.0, 1.0, false)?;
        check("mpc_thr_max", self.mpc_thr_max, self.mpc_thr_min, 1.0, true)?;
        let rp = p.d * p.f_max;
        let yaw = p.mu * p.f_max;
        let full = 4.0 * p.f_max;
        let c = self;
        Ok(CascadeGains {
            pos_p: [c.mpc_xy_p, c.mpc_xy_p, c.mpc_z_p],
            vel_p: [c.mpc_xy_vel_p_acc, c.mpc_xy_vel_p_acc, c.mpc_z_vel_p_acc],
            vel_i: [c.mpc_xy_vel_i_acc, c.mpc_xy_vel_i_acc, c.mpc_z_vel_i_acc],
            vel_d: [c.mpc_xy_vel_d_acc, c.mpc_xy_vel_d_acc, c.mpc_z_vel_d_acc],
            vel_max_xy: c.mpc_xy_vel_max,
            vel_max_up: c.mpc_z_vel_max_up,
            vel_max_down: c.mpc_z_vel_max_dn,
            tilt_max: c.mpc_tiltmax_air_deg.to_radians(),
            thrust_min: c.mpc_thr_min * full,
            thrust_max: c.mpc_thr_max * full,
            att_p: [c.mc_roll_p, c.mc_pitch_p, c.mc_yaw_p / c.mc_yaw_weight],
            yaw_weight: c.mc_yaw_weight,
            rate_max: [
                c.mc_rollrate_max_deg.to_radians(),
                c.mc_pitchrate_max_deg.to_radians(),
                c.mc_yawrate_max_deg.to_radians(),
            ],
            rate_p: [
                c.mc_rollrate_p * rp,
                c.mc_pitchrate_p * rp,
                c.mc_yawrate_p * yaw,
            ],
            rate_i: [
                c.mc_rollrate_i * rp,
                c.mc_pitchrate_i * rp,
                c.mc_yawrate_i * yaw,
            ],
            rate_d: [
                c.mc_rollrate_d * rp,
                c.mc_pitchrate_d * rp,
                c.mc_yawrate_d * yaw,
            ],
            rate_int_lim: [
                c.mc_rr_int_lim * rp,
                c.mc_pr_int_lim * rp,
                c.mc_yr_int_lim * yaw,
            ],
            dgyro_cutoff_hz: c.imu_dgyro_cutoff_hz,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_rate_gains_map_onto_this_vehicles_torque_authority() {
        let p = VehicleParams::PAPER;
        let g = CascadeConfig::default()
            .gains(&p)
            .expect("defaults are valid");
        // 0.15 normalized per rad/s × d·f_max = 0.15 × 0.23 × 5.
        assert!((g.rate_p[0] - 0.1725).abs() < 1e-12);
        assert!((g.rate_p[2] - 0.2 * 0.05 * 5.0).abs() < 1e-12);
        assert!((g.att_p[2] - 2.8 / 0.4).abs() < 1e-12);
        assert!((g.thrust_max - 20.0).abs() < 1e-12);
        assert!((g.tilt_max - 45f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn bad_values_are_refused_by_name() {
        let p = VehicleParams::PAPER;
        let mut c = CascadeConfig {
            mc_yaw_weight: 0.0,
            ..CascadeConfig::default()
        };
        let e = c.gains(&p).unwrap_err();
        assert_eq!(e.field, "controller.cascade.mc_yaw_weight");
        c.mc_yaw_weight = 0.4;
        c.mpc_xy_vel_i_acc = -1.0;
        let e = c.gains(&p).unwrap_err();
        assert_eq!(e.field, "controller.cascade.mpc_xy_vel_i_acc");
        assert!(
            e.allowed
                .contains("0 <= controller.cascade.mpc_xy_vel_i_acc <= 10000"),
            "{e:?}"
        );
        c.mpc_xy_vel_i_acc = 0.4;
        c.mpc_thr_max = 0.1;
        assert_eq!(
            c.gains(&p).unwrap_err().field,
            "controller.cascade.mpc_thr_max"
        );
        let bad: Result<CascadeConfig, _> = serde_json::from_str(r#"{"mpc_xy_pp": 1.0}"#);
        assert!(bad.is_err());
    }
}
