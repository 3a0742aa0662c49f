//! The fault matrix in lockstep: every fault kind the lockstep flies × every phase of the
//! looped paper mission × two durations, paper sensors. Every cell must survive: never lost,
//! and back within 1 m of the reference from 5 s after the fault's end on. The one class the
//! physics excludes from the second (an IMU loss that leaves the vehicle inverted) must still
//! never be lost; lockstep_task.rs asserts its reaction. The table (the largest error from
//! the fault's start to the settling time) goes to stderr and into docs/soak.md, "Fault matrix
//! (lockstep)".

mod common;

use common::blind_tilt;
use control_core::controller::ControllerKind;
use quadctl::lockstep::{ControllerOutage, Lockstep, Sample};
use scenario::Scenario;
use sensors::faults::{Fault, FaultKind, Target};

/// Mission phases (s): climb, the set-point steps (x 5, y 15, x back 40, y back 45, z down
/// 70), the disturbance switches (10, 20, 30 on; 60 off), hover in the disturbances (12, 35),
/// the yaw turns (25, 50).
const PHASES: [f64; 14] = [
    2.5, 5.0, 10.0, 12.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 60.0, 70.0,
];

/// Back within this of the reference (m) ...
const BOUND_M: f64 = 1.0;
/// ... from this long after the fault's end (s).
const SETTLE_S: f64 = 5.0;

#[derive(Clone, Copy)]
enum Cell {
    Sensor(Target, FaultKind, f64),
    /// The sensors process lost: no IMU sample and no fix for the duration (what the controller
    /// sees of a kill or a stop; the real-time soak kills the process itself).
    SensorsLoss,
    /// The controller process lost for the duration (restart by the supervisor), resumed.
    ControllerLoss,
}

impl Cell {
    fn name(&self) -> String {
        match self {
            Cell::Sensor(t, k, _) => format!("{t} {}", k.name()),
            Cell::SensorsLoss => "sensors loss".to_string(),
            Cell::ControllerLoss => "controller loss".to_string(),
        }
    }
}

/// The kinds with their two durations (s).
fn kinds() -> Vec<(Cell, [f64; 2])> {
    use FaultKind::*;
    use Target::*;
    vec![
        (Cell::Sensor(Imu, Nan, 0.0), [0.3, 0.5]),
        (Cell::Sensor(Imu, Stuck, 0.0), [0.3, 0.5]),
        (Cell::Sensor(Imu, Saturated, 0.0), [0.3, 0.5]),
        // GPS loss: every fix lost.
        (Cell::Sensor(Gps, Intermittent, 1.0), [1.0, 3.0]),
        (Cell::Sensor(Gps, Stuck, 0.0), [1.0, 3.0]),
        (Cell::Sensor(Gps, Garbage, 0.0), [1.0, 3.0]),
        // A 20 m jump north.
        (Cell::Sensor(Gps, Wrong, 20.0), [1.0, 3.0]),
        // 0.3 s of extra latency.
        (Cell::Sensor(Gps, Delayed, 0.3), [1.0, 3.0]),
        // The magnetometer alone: lost (NaN), stuck; the heading runs on the gyro.
        (Cell::Sensor(Mag, Nan, 0.0), [3.0, 10.0]),
        (Cell::Sensor(Mag, Stuck, 0.0), [3.0, 10.0]),
        // The barometer (fitted for these cells): lost, NaN, stuck, a 5 m offset.
        (Cell::Sensor(Baro, Intermittent, 1.0), [3.0, 10.0]),
        (Cell::Sensor(Baro, Nan, 0.0), [3.0, 10.0]),
        (Cell::Sensor(Baro, Stuck, 0.0), [3.0, 10.0]),
        (Cell::Sensor(Baro, Wrong, 5.0), [3.0, 10.0]),
        (Cell::SensorsLoss, [0.3, 0.5]),
        (Cell::ControllerLoss, [0.02, 0.2]),
    ]
}

fn fly(cell: Cell, t0: f64, d: f64) -> (Vec<Sample>, Lockstep) {
    let faults = match cell {
        Cell::Sensor(target, kind, value) => vec![Fault {
            t: t0,
            target,
            kind,
            duration: d,
            value,
            jitter: 0.0,
        }],
        Cell::SensorsLoss => [
            (Target::Imu, FaultKind::Nan, 0.0),
            (Target::Gps, FaultKind::Intermittent, 1.0),
        ]
        .map(|(target, kind, value)| Fault {
            t: t0,
            target,
            kind,
            duration: d,
            value,
            jitter: 0.0,
        })
        .to_vec(),
        Cell::ControllerLoss => Vec::new(),
    };
    let cfg = common::lockstep_soak((t0 + d + SETTLE_S + 3.0).max(30.0), faults);
    let mut scenario = cfg.scenario(&Scenario::paper());
    if let Cell::Sensor(Target::Baro, _, _) = cell {
        scenario.sensors.barometer = Some(true);
    }
    let mut sim = Lockstep::new(&scenario, ControllerKind::Adrc).expect("task");
    if let Cell::ControllerLoss = cell {
        sim.set_controller_outages(vec![ControllerOutage {
            at_s: t0,
            down_s: d,
            resume: true,
        }]);
    }
    let mut samples = Vec::new();
    while let Some(s) = sim.next_sample() {
        samples.push(s);
    }
    (samples, sim)
}

#[test]
fn every_fault_at_every_mission_phase_is_survived_or_shows_its_reaction() {
    let scenario = Scenario::paper();
    let mut table = String::from("| fault | duration (s) |");
    for t0 in PHASES {
        table += &format!(" {t0} |");
    }
    table += "\n|---|---|";
    table += &"---|".repeat(PHASES.len());
    table += "\n";
    let mut failed = Vec::new();
    let mut cells = 0;
    let mut excused = 0;
    let mut worst_after = 0.0f64;
    for (cell, durations) in kinds() {
        for d in durations {
            table += &format!("| {} | {d} |", cell.name());
            for t0 in PHASES {
                let (samples, sim) = fly(cell, t0, d);
                cells += 1;
                let at_t0 = samples
                    .iter()
                    .find(|s| s.t >= t0)
                    .expect("flown to the fault");
                // An IMU blind window that tips the vehicle past 90° (lockstep_task.rs,
                // `imu_losses_across_the_disturbance_schedule_are_survived`, asserts its
                // reaction); it must still never be lost.
                let inverted = matches!(cell, Cell::Sensor(Target::Imu, _, _) | Cell::SensorsLoss)
                    && blind_tilt(&scenario, at_t0, t0, d) > std::f64::consts::FRAC_PI_2;
                let worst = samples
                    .iter()
                    .filter(|s| s.t > t0 + d + SETTLE_S)
                    .map(Sample::tracking_error_m)
                    .fold(0.0, f64::max);
                // What the fault did: the largest error from its start to the settling time.
                let excursion = samples
                    .iter()
                    .filter(|s| s.t >= t0 && s.t <= t0 + d + SETTLE_S)
                    .map(Sample::tracking_error_m)
                    .fold(0.0, f64::max);
                worst_after = worst_after.max(if inverted { 0.0 } else { worst });
                // The fault reached the vehicle's sensor, and the estimator saw it.
                let c = sim.stage_counters();
                match cell {
                    Cell::Sensor(Target::Mag, _, _) => {
                        let refused = sim.health().map_or(0, |h| h.mag_rejected.total());
                        assert!(c.mag_faulted > 0 && refused > 0, "{}: {c:?}", cell.name());
                    }
                    Cell::Sensor(Target::Baro, _, _) => {
                        assert!(c.baro_produced > 0 && c.baro_faulted > 0, "{c:?}")
                    }
                    _ => {}
                }
                let lost = sim.diverged_at.is_some();
                let ok = !lost && (worst < BOUND_M || inverted);
                excused += (inverted && !lost) as usize;
                table += &match sim.diverged_at {
                    Some(t) => format!(" lost {t:.1} s |"),
                    None if ok && inverted => format!(" {excursion:.2}* |"),
                    None if ok => format!(" {excursion:.2} |"),
                    None => format!(" **{excursion:.2} / {worst:.2} after** |"),
                };
                if !ok {
                    failed.push(format!("{} {d} s at {t0} s", cell.name()));
                }
            }
            table += "\n";
        }
    }
    eprintln!(
        "{table}\n{cells} cells: largest |position − χ1| (m) from the fault's start to {SETTLE_S} s \
         after its end; * inverted at the IMU's return ({excused}); from {SETTLE_S} s after the \
         end on at most {worst_after:.2} m (bound {BOUND_M} m); {} not survived",
        failed.len()
    );
    assert!(failed.is_empty(), "not survived: {failed:?}");
}

/// A motor at half its thrust from take-off (`[motors] efficiency`), the looped mission with
/// the disturbances: the ESOs take the lost thrust as a disturbance; the vehicle flies the
/// mission within the soak's 1 m bound.
#[test]
fn a_motor_at_half_efficiency_flies_the_mission() {
    let cfg = common::lockstep_soak(80.0, Vec::new());
    let mut scenario = cfg.scenario(&Scenario::paper());
    // Ideal rotors otherwise (the paper's vehicle), so the loss is the only change.
    scenario.motors = Some(plant_sim::MotorsConfig {
        tau_up_s: 0.0,
        tau_down_s: 0.0,
        thrust_scale: 1.0,
        efficiency: [1.0, 1.0, 1.0, 0.5],
        delay_s: 0.0,
    });
    let mut sim = Lockstep::new(&scenario, ControllerKind::Adrc).expect("task");
    let mut samples = Vec::new();
    while let Some(s) = sim.next_sample() {
        samples.push(s);
    }
    let worst = samples
        .iter()
        .filter(|s| s.t > 3.0)
        .map(Sample::tracking_error_m)
        .fold(0.0, f64::max);
    eprintln!(
        "motor 4 at 50 %: lost {:?}, worst |position − χ1| after 3 s {worst:.2} m",
        sim.diverged_at
    );
    assert_eq!(sim.diverged_at, None);
    assert!(worst < BOUND_M, "{worst} m");
}
