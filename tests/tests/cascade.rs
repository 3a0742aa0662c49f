//! The PX4-style cascade on the real plant, lockstep, truth sensors: its velocity integrator
//! removes a constant force, and its response to a force step is the one its gains imply
//! (the linearized cascade: position P, velocity PI with D on the measured acceleration,
//! inner attitude and rate loops taken as ideal).

use control_core::cascade::CascadeConfig;
use control_core::controller::ControllerKind;
use quadctl::lockstep::{self, RunRecord};
use scenario::Scenario;

/// The paper vehicle hovering at (0, 0, −1) for `duration` s with a constant force `value` (N)
/// on `channel` from 5 s on.
fn hover_with_force(channel: &str, value: f64, duration: f64) -> Scenario {
    let base = scenario::PAPER_TOML;
    let head = &base[..base.find("[[setpoints]]").expect("paper setpoints")];
    let text = format!(
        "{head}\n[[disturbances]]\nchannel = \"{channel}\"\nstart = 5.0\nstop = 1000.0\n\
         kind = \"constant\"\nvalue = {value}\n"
    );
    let mut s = Scenario::from_toml_str(&text, "cascade test").expect("valid scenario");
    s.duration_s = duration;
    s
}

fn fly(s: &Scenario) -> RunRecord {
    let r = lockstep::run(s, ControllerKind::Cascade).expect("runs");
    assert_eq!(r.diverged_at, None, "the cascade lost the vehicle");
    r
}

/// The linearized loop's response of the position deviation to a force step `d/m` (m/s²):
/// a = (kv·e_v + ki·∫e_v + d/m)/(1 + kd), e_v = −kp·x − v; RK4 at 1 ms, sampled at `times`.
fn linear_response(kp: f64, kv: f64, ki: f64, kd: f64, accel: f64, times: &[f64]) -> Vec<f64> {
    let f = |s: [f64; 3]| {
        let e_v = -kp * s[0] - s[1];
        let a = (kv * e_v + ki * s[2] + accel) / (1.0 + kd);
        [s[1], a, e_v]
    };
    let h = 1e-3;
    let mut s = [0.0; 3];
    let mut t = 0.0;
    let mut out = Vec::with_capacity(times.len());
    for &want in times {
        while t + h / 2.0 < want {
            let add = |a: [f64; 3], b: [f64; 3], k: f64| {
                [a[0] + k * b[0], a[1] + k * b[1], a[2] + k * b[2]]
            };
            let k1 = f(s);
            let k2 = f(add(s, k1, h / 2.0));
            let k3 = f(add(s, k2, h / 2.0));
            let k4 = f(add(s, k3, h));
            for i in 0..3 {
                s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            t += h;
        }
        out.push(s[0]);
    }
    out
}

/// Peak |deviation| and its time (s after the step) of `axis` in a run, and the same of the
/// linear model.
fn peaks(r: &RunRecord, axis: usize, lin: (f64, f64, f64, f64), accel: f64) -> [(f64, f64); 2] {
    let after: Vec<_> = r.samples.iter().filter(|s| s.t >= 5.0).collect();
    let times: Vec<f64> = after.iter().map(|s| s.t - 5.0).collect();
    let start = match axis {
        2 => -1.0,
        _ => 0.0,
    };
    let real: Vec<f64> = after.iter().map(|s| s.state[axis] - start).collect();
    let model = linear_response(lin.0, lin.1, lin.2, lin.3, accel, &times);
    let peak = |v: &[f64]| {
        v.iter().enumerate().fold((0.0f64, 0.0), |(m, t), (i, &x)| {
            if x.abs() > m {
                (x.abs(), times[i])
            } else {
                (m, t)
            }
        })
    };
    [peak(&real), peak(&model)]
}

/// The run's peak deviation and its time after the force step within 20 % of the linearized
/// cascade's.
fn like_the_linear_loop(
    name: &str,
    r: &RunRecord,
    axis: usize,
    gains: (f64, f64, f64, f64),
    accel: f64,
) {
    let [real, model] = peaks(r, axis, gains, accel);
    eprintln!(
        "{name} after a 1 N step: peak {:.3} m at {:.2} s; linearized cascade {:.3} m at {:.2} s",
        real.0, real.1, model.0, model.1
    );
    assert!(
        (real.0 / model.0 - 1.0).abs() < 0.2,
        "{name}: {real:?} vs {model:?}"
    );
    assert!(
        (real.1 / model.1 - 1.0).abs() < 0.2,
        "{name}: {real:?} vs {model:?}"
    );
}

#[test]
fn the_velocity_integrator_removes_a_constant_force_and_the_step_response_is_the_linear_one() {
    let px4 = CascadeConfig::default();
    let s = hover_with_force("ax", 1.0, 65.0);
    let r = fly(&s);
    let mass = s.vehicle.mass;
    // Steady state: the last 5 s within 1 mm of the set-point.
    let late = r.samples.iter().filter(|s| s.t >= 60.0);
    let offset = late.map(|s| s.state[0].abs()).fold(0.0, f64::max);
    eprintln!("constant 1 N on x: steady-state offset {:.2e} m", offset);
    assert!(offset < 1e-3, "steady-state x offset {offset} m");
    let xy = (
        px4.mpc_xy_p,
        px4.mpc_xy_vel_p_acc,
        px4.mpc_xy_vel_i_acc,
        px4.mpc_xy_vel_d_acc,
    );
    like_the_linear_loop("x", &r, 0, xy, 1.0 / mass);
    // Vertical: a 1 N downward force (NED +z).
    let r = fly(&hover_with_force("az", 1.0, 30.0));
    let z = (
        px4.mpc_z_p,
        px4.mpc_z_vel_p_acc,
        px4.mpc_z_vel_i_acc,
        px4.mpc_z_vel_d_acc,
    );
    like_the_linear_loop("z", &r, 2, z, 1.0 / mass);
}

#[test]
fn the_cascade_flies_the_paper_mission() {
    let s = Scenario::paper();
    let r = fly(&s);
    let c = quadctl::summary::ControllerSummary::from_record(&r);
    eprintln!("cascade on the paper scenario (truth): {c:?}");
    // Physical sanity, not a tuning target: the 2 m steps are tracked within a metre.
    for (axis, ch) in [("x", c.x), ("y", c.y), ("z", c.z)] {
        assert!(ch.max_abs_error < 1.0, "{axis}: {ch:?}");
    }
    assert!(c.psi.max_abs_error < 0.5, "{:?}", c.psi);
}
