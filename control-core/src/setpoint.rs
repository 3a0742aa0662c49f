//! The mission's set-point rule, one definition for the scenario file (plant-sim), the
//! lockstep runner and the controller process: an initial set-point, changes at given times
//! (components left out keep their value), optionally repeating with a mission period.

use nalgebra::Vector4;
use serde::{Deserialize, Serialize};

/// A raw set-point change at `t` (s of mission time); omitted components keep their value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetpointChange {
    pub t: f64,
    pub x: Option<f64>,
    pub y: Option<f64>,
    pub z: Option<f64>,
    pub psi: Option<f64>,
}

/// Raw set-point (x, y, z, ψ) at time `t`: `initial` with every change up to `t` applied; when
/// `mission_period_s` is given (and positive) the mission repeats, so `t` is taken modulo it
/// and each repetition starts again from `initial`. `changes` must be in time order.
pub fn setpoint_at(
    initial: Vector4<f64>,
    changes: &[SetpointChange],
    mission_period_s: Option<f64>,
    t: f64,
) -> Vector4<f64> {
    let t = match mission_period_s {
        Some(p) if p > 0.0 => t.rem_euclid(p),
        _ => t,
    };
    let mut sp = initial;
    for s in changes.iter().take_while(|s| s.t <= t) {
        for (k, v) in [s.x, s.y, s.z, s.psi].into_iter().enumerate() {
            if let Some(v) = v {
                sp[k] = v;
            }
        }
    }
    sp
}

#[cfg(test)]
mod tests {
    use super::*;

    fn changes() -> Vec<SetpointChange> {
        vec![
            SetpointChange {
                t: 2.0,
                x: None,
                y: None,
                z: Some(-3.0),
                psi: None,
            },
            SetpointChange {
                t: 5.0,
                x: Some(1.0),
                y: None,
                z: None,
                psi: Some(0.5),
            },
        ]
    }

    #[test]
    fn changes_apply_in_order_and_keep_omitted_components() {
        let p0 = Vector4::new(0.0, 0.0, -1.0, 0.0);
        let c = changes();
        assert_eq!(setpoint_at(p0, &c, None, 1.999), p0);
        assert_eq!(
            setpoint_at(p0, &c, None, 2.0),
            Vector4::new(0.0, 0.0, -3.0, 0.0)
        );
        assert_eq!(
            setpoint_at(p0, &c, None, 7.0),
            Vector4::new(1.0, 0.0, -3.0, 0.5)
        );
        // Played once: stays at the last set-point.
        assert_eq!(
            setpoint_at(p0, &c, None, 1e6 + 1.0),
            Vector4::new(1.0, 0.0, -3.0, 0.5)
        );
    }

    #[test]
    fn a_looped_mission_starts_over_from_the_initial_set_point() {
        let p0 = Vector4::new(0.0, 0.0, -1.0, 0.0);
        let c = changes();
        let period = Some(10.0);
        for k in 0..5 {
            let base = 10.0 * k as f64;
            assert_eq!(setpoint_at(p0, &c, period, base + 1.0), p0, "loop {k}");
            assert_eq!(
                setpoint_at(p0, &c, period, base + 3.0),
                Vector4::new(0.0, 0.0, -3.0, 0.0),
                "loop {k}"
            );
            assert_eq!(
                setpoint_at(p0, &c, period, base + 9.5),
                Vector4::new(1.0, 0.0, -3.0, 0.5),
                "loop {k}"
            );
        }
        // A non-positive period is the same as none.
        assert_eq!(
            setpoint_at(p0, &c, Some(0.0), 13.0),
            setpoint_at(p0, &c, None, 13.0)
        );
    }
}
