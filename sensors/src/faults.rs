//! Fault injection schedule (`--faults FILE`, TOML): what goes wrong, when, for how long. The
//! sensor faults are applied here, purely, to the emulated samples; process faults (kill,
//! stop) and controller overruns are carried out by the supervisor and the controller.
//!
//! ```toml
//! [[faults]]
//! t = 30.0            # start (s of scenario time)
//! target = "gps"      # gps | imu | mag | baro | sensors | controller (or rt-controller) | plant-sim | link
//! kind = "wrong"      # see `FaultKind`
//! duration = 5.0      # s (0 = instantaneous: kill)
//! value = 20.0        # kind-specific magnitude (see `FaultKind`)
//! jitter = 0.0        # link `delayed` only: ± s around `value`, each packet its own draw
//! ```
//!
//! The `link` faults act on the network between the two sides of a split run (issue 15):
//! `quadctl soak --split` carries them out with the mechanisms the link tests use (nftables
//! rules, a delaying relay).

use crate::noise::Stream;
use control_core::estimator::{BaroReading, GpsReading, ImuReading};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::fmt;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Target {
    Gps,
    Imu,
    /// The magnetometer alone (the IMU's heading channel); gyro and accelerometer stay good.
    Mag,
    Baro,
    Sensors,
    /// The controller process; `rt-controller` (its binary's name) is accepted too.
    #[serde(alias = "rt-controller")]
    Controller,
    PlantSim,
    /// The network between a split run's controller side and plant side.
    Link,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// GPS/IMU/barometer: repeats the last sample's values (new stamps).
    Stuck,
    /// GPS: NaN, Inf and 1e9 in turn.
    Garbage,
    /// GPS: position offset by `value` metres (north); barometer: altitude offset by `value` m.
    Wrong,
    /// GPS: `value` seconds of extra latency. Link: every packet held `value` ± `jitter` s,
    /// each way.
    Delayed,
    /// GPS/barometer/magnetometer: each sample lost with probability `value` (1 = lost).
    Intermittent,
    /// IMU/barometer/magnetometer: NaN in every channel.
    Nan,
    /// IMU: every channel at its range limit.
    Saturated,
    /// Process: SIGKILL (the supervisor restarts it).
    Kill,
    /// Process: SIGSTOP for `duration`, then SIGCONT.
    Stop,
    /// Controller: every cycle overruns its deadline by `value` ms for `duration`.
    Overrun,
    /// Link: every packet dropped, both ways, for `duration` (a cable pulled).
    Cut,
    /// Link: each packet dropped with probability `value`, each way.
    Loss,
}

impl FaultKind {
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Stuck => "stuck",
            FaultKind::Garbage => "garbage",
            FaultKind::Wrong => "wrong",
            FaultKind::Delayed => "delayed",
            FaultKind::Intermittent => "intermittent",
            FaultKind::Nan => "nan",
            FaultKind::Saturated => "saturated",
            FaultKind::Kill => "kill",
            FaultKind::Stop => "stop",
            FaultKind::Overrun => "overrun",
            FaultKind::Cut => "cut",
            FaultKind::Loss => "loss",
        }
    }

    /// The targets a kind applies to.
    pub fn targets(self) -> &'static [Target] {
        use Target::*;
        match self {
            FaultKind::Stuck => &[Gps, Imu, Mag, Baro],
            FaultKind::Wrong => &[Gps, Baro],
            FaultKind::Intermittent => &[Gps, Baro, Mag],
            FaultKind::Garbage => &[Gps],
            FaultKind::Delayed => &[Gps, Link],
            FaultKind::Nan => &[Imu, Mag, Baro],
            FaultKind::Saturated => &[Imu],
            FaultKind::Kill | FaultKind::Stop => &[Sensors, Controller, PlantSim],
            FaultKind::Overrun => &[Controller],
            FaultKind::Cut | FaultKind::Loss => &[Link],
        }
    }
}

impl Target {
    /// A sensor the emulators fault (not a process).
    pub fn is_sensor(self) -> bool {
        matches!(self, Target::Gps | Target::Imu | Target::Mag | Target::Baro)
    }
}

impl fmt::Display for Target {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Target::Gps => "gps",
            Target::Imu => "imu",
            Target::Mag => "mag",
            Target::Baro => "baro",
            Target::Sensors => "sensors",
            Target::Controller => "controller",
            Target::PlantSim => "plant-sim",
            Target::Link => "link",
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    pub t: f64,
    pub target: Target,
    pub kind: FaultKind,
    #[serde(default)]
    pub duration: f64,
    #[serde(default)]
    pub value: f64,
    /// Link `delayed`: ± s around `value` (uniform, each packet its own draw).
    #[serde(default)]
    pub jitter: f64,
}

impl Fault {
    pub fn active(&self, t: f64) -> bool {
        t >= self.t && t < self.t + self.duration
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSchedule {
    #[serde(default)]
    pub faults: Vec<Fault>,
}

/// A refused schedule: which entry, which field, the value and what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultError(pub String);

impl fmt::Display for FaultError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for FaultError {}

impl FaultSchedule {
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, FaultError> {
        let s: FaultSchedule = toml::from_str(text)
            .map_err(|e| FaultError(format!("fault schedule {origin} is not valid: {e}")))?;
        s.validate()
            .map_err(|e| FaultError(format!("fault schedule {origin}: {e}")))?;
        Ok(s)
    }

    pub fn validate(&self) -> Result<(), String> {
        for (i, f) in self.faults.iter().enumerate() {
            let field = |n: &str| format!("faults[{i}].{n}");
            if !(f.t.is_finite() && (0.0..=1e7).contains(&f.t)) {
                return Err(format!(
                    "{} = {}: out of range (allowed: 0 <= t <= 1e7 s)",
                    field("t"),
                    f.t
                ));
            }
            if !(f.duration.is_finite() && (0.0..=1e6).contains(&f.duration)) {
                return Err(format!(
                    "{} = {}: out of range (allowed: 0 <= duration <= 1e6 s)",
                    field("duration"),
                    f.duration
                ));
            }
            if !f.kind.targets().contains(&f.target) {
                let allowed: Vec<String> = f.kind.targets().iter().map(|t| t.to_string()).collect();
                return Err(format!(
                    "{} = {}: kind `{}` does not apply to it (allowed: {})",
                    field("target"),
                    f.target,
                    f.kind.name(),
                    allowed.join(", ")
                ));
            }
            let (lo, hi, what) = match f.kind {
                FaultKind::Wrong => (-1e4, 1e4, "offset in m"),
                FaultKind::Delayed if f.target == Target::Link => {
                    (0.0, 1.0, "delay of every packet in s")
                }
                FaultKind::Delayed => (0.0, 10.0, "extra latency in s"),
                FaultKind::Loss => (0.0, 1.0, "loss probability of each packet"),
                FaultKind::Intermittent => (0.0, 1.0, "drop probability"),
                FaultKind::Overrun => (0.0, 1000.0, "extra ms per cycle"),
                _ => (f64::NEG_INFINITY, f64::INFINITY, ""),
            };
            let in_range = f.value.is_finite() && f.value >= lo && f.value <= hi;
            if !what.is_empty() && !in_range {
                return Err(format!(
                    "{} = {}: out of range for `{}` (allowed: {lo} <= value <= {hi}, {what})",
                    field("value"),
                    f.value,
                    f.kind.name()
                ));
            }
            let link_delay = f.kind == FaultKind::Delayed && f.target == Target::Link;
            if link_delay && !(f.jitter.is_finite() && f.jitter >= 0.0 && f.jitter <= f.value) {
                return Err(format!(
                    "{} = {}: out of range (allowed: 0 <= jitter <= value = {} s)",
                    field("jitter"),
                    f.jitter,
                    f.value
                ));
            }
            if !link_delay && f.jitter != 0.0 {
                return Err(format!(
                    "{} = {}: only a link `delayed` fault has a jitter (allowed: 0 or absent)",
                    field("jitter"),
                    f.jitter
                ));
            }
            if f.kind == FaultKind::Kill && f.duration != 0.0 {
                return Err(format!(
                    "{} = {}: `kill` is instantaneous (allowed: duration = 0 or absent)",
                    field("duration"),
                    f.duration
                ));
            }
            if matches!(f.kind, FaultKind::Stop | FaultKind::Overrun) && f.duration > 60.0 {
                return Err(format!(
                    "{} = {}: out of range for `{}` (allowed: 0 < duration <= 60 s)",
                    field("duration"),
                    f.duration,
                    f.kind.name()
                ));
            }
            let needs_duration = !matches!(f.kind, FaultKind::Kill);
            if needs_duration && f.duration <= 0.0 {
                return Err(format!(
                    "{} = {}: `{}` needs a duration (allowed: > 0 s)",
                    field("duration"),
                    f.duration,
                    f.kind.name()
                ));
            }
        }
        Ok(())
    }

    /// Faults the processes (not the sensor emulators) carry out.
    pub fn process_faults(&self) -> impl Iterator<Item = &Fault> {
        self.faults.iter().filter(|f| {
            matches!(
                f.kind,
                FaultKind::Kill | FaultKind::Stop | FaultKind::Overrun
            )
        })
    }

    /// Faults on the link between a split run's two sides.
    pub fn link_faults(&self) -> impl Iterator<Item = &Fault> {
        self.faults.iter().filter(|f| f.target == Target::Link)
    }
}

/// Applies the schedule's sensor faults to emulated samples.
#[derive(Debug, Clone)]
pub struct SensorFaultInjector {
    faults: Vec<Fault>,
    last_imu: Option<ImuReading>,
    last_mag: Option<Vector3<f64>>,
    last_gps: Option<GpsReading>,
    last_baro: Option<BaroReading>,
    garbage_turn: u32,
    rng: Stream,
    /// The barometer's own stream: its faults never shift the GPS's draws.
    baro_rng: Stream,
    /// The magnetometer's own stream, likewise.
    mag_rng: Stream,
    /// Samples a fault altered or dropped, per target.
    pub imu_altered: u64,
    pub mag_altered: u64,
    pub gps_altered: u64,
    pub baro_altered: u64,
}

impl SensorFaultInjector {
    pub fn new(schedule: &FaultSchedule, seed: u64) -> Self {
        Self {
            faults: schedule
                .faults
                .iter()
                .filter(|f| f.target.is_sensor())
                .copied()
                .collect(),
            last_imu: None,
            last_mag: None,
            last_gps: None,
            last_baro: None,
            garbage_turn: 0,
            rng: Stream::new(seed, 300),
            baro_rng: Stream::new(seed, 301),
            mag_rng: Stream::new(seed, 302),
            imu_altered: 0,
            mag_altered: 0,
            gps_altered: 0,
            baro_altered: 0,
        }
    }

    fn active(&self, target: Target, t: f64) -> Option<Fault> {
        self.faults
            .iter()
            .find(|f| f.target == target && f.active(t))
            .copied()
    }

    /// The IMU sample as the faulty sensor delivers it.
    pub fn imu(&mut self, s: ImuReading, ranges: (f64, f64)) -> ImuReading {
        let out = match self.active(Target::Imu, s.stamp) {
            None => s,
            Some(f) => {
                self.imu_altered += 1;
                match f.kind {
                    FaultKind::Stuck => match self.last_imu {
                        Some(prev) => ImuReading {
                            stamp: s.stamp,
                            ..prev
                        },
                        None => s,
                    },
                    FaultKind::Nan => ImuReading {
                        stamp: s.stamp,
                        gyro: Vector3::repeat(f64::NAN),
                        accel: Vector3::repeat(f64::NAN),
                        mag: Vector3::repeat(f64::NAN),
                    },
                    FaultKind::Saturated => ImuReading {
                        stamp: s.stamp,
                        gyro: Vector3::repeat(ranges.0),
                        accel: Vector3::repeat(ranges.1),
                        mag: s.mag,
                    },
                    _ => s,
                }
            }
        };
        if self
            .active(Target::Imu, s.stamp)
            .is_none_or(|f| f.kind != FaultKind::Stuck)
        {
            self.last_imu = Some(out);
        }
        self.mag(out)
    }

    /// The magnetometer's part of an IMU sample: a lost reading is NaN here, as a driver
    /// reports it; `wire::imu` publishes it as "no heading reference".
    fn mag(&mut self, mut s: ImuReading) -> ImuReading {
        let Some(f) = self.active(Target::Mag, s.stamp) else {
            self.last_mag = Some(s.mag);
            return s;
        };
        self.mag_altered += 1;
        match f.kind {
            FaultKind::Stuck => s.mag = self.last_mag.unwrap_or(s.mag),
            FaultKind::Nan => s.mag = Vector3::repeat(f64::NAN),
            FaultKind::Intermittent if self.mag_rng.uniform(0.0, 1.0) < f.value => {
                s.mag = Vector3::repeat(f64::NAN)
            }
            _ => {}
        }
        if f.kind != FaultKind::Stuck {
            self.last_mag = Some(s.mag);
        }
        s
    }

    /// The GPS sample as the faulty receiver delivers it: `None` when lost, otherwise the
    /// reading and the extra delivery delay (s).
    pub fn gps(&mut self, s: GpsReading) -> Option<(GpsReading, f64)> {
        let Some(f) = self.active(Target::Gps, s.stamp) else {
            self.last_gps = Some(s);
            return Some((s, 0.0));
        };
        self.gps_altered += 1;
        let out = match f.kind {
            FaultKind::Stuck => {
                let prev = self.last_gps.unwrap_or(s);
                (
                    GpsReading {
                        stamp: s.stamp,
                        ..prev
                    },
                    0.0,
                )
            }
            FaultKind::Garbage => {
                self.garbage_turn = (self.garbage_turn + 1) % 3;
                let v = [f64::NAN, f64::INFINITY, 1e9][self.garbage_turn as usize];
                (
                    GpsReading {
                        stamp: s.stamp,
                        position: Vector3::repeat(v),
                        velocity: s.velocity,
                    },
                    0.0,
                )
            }
            FaultKind::Wrong => {
                let mut r = s;
                r.position[0] += f.value;
                (r, 0.0)
            }
            FaultKind::Delayed => (s, f.value),
            FaultKind::Intermittent => {
                if self.rng.uniform(0.0, 1.0) < f.value {
                    return None;
                }
                (s, 0.0)
            }
            _ => (s, 0.0),
        };
        if f.kind != FaultKind::Stuck {
            self.last_gps = Some(s);
        }
        Some(out)
    }

    /// The barometer sample as the faulty sensor delivers it: `None` when lost.
    pub fn baro(&mut self, s: BaroReading) -> Option<BaroReading> {
        let Some(f) = self.active(Target::Baro, s.stamp) else {
            self.last_baro = Some(s);
            return Some(s);
        };
        self.baro_altered += 1;
        let out = match f.kind {
            FaultKind::Stuck => BaroReading {
                stamp: s.stamp,
                ..self.last_baro.unwrap_or(s)
            },
            FaultKind::Nan => BaroReading {
                stamp: s.stamp,
                altitude: f64::NAN,
            },
            FaultKind::Wrong => BaroReading {
                altitude: s.altitude + f.value,
                ..s
            },
            FaultKind::Intermittent => {
                if self.baro_rng.uniform(0.0, 1.0) < f.value {
                    return None;
                }
                s
            }
            _ => s,
        };
        if f.kind != FaultKind::Stuck {
            self.last_baro = Some(s);
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_validates() {
        let ok = "[[faults]]\nt = 10.0\ntarget = \"gps\"\nkind = \"wrong\"\nduration = 5.0\nvalue = 20.0\n";
        let s = FaultSchedule::from_toml_str(ok, "x").expect("valid");
        assert_eq!(s.faults[0].kind, FaultKind::Wrong);
        let bad = ok.replace("target = \"gps\"", "target = \"imu\"");
        let e = FaultSchedule::from_toml_str(&bad, "x").unwrap_err();
        assert!(
            e.0.contains("faults[0].target") && e.0.contains("allowed: gps"),
            "{e}"
        );
        let bad = ok.replace("duration = 5.0", "duration = -1.0");
        assert!(FaultSchedule::from_toml_str(&bad, "x")
            .unwrap_err()
            .0
            .contains("faults[0].duration"));
        let bad = ok.replace("kind = \"wrong\"", "kind = \"wobbly\"");
        assert!(FaultSchedule::from_toml_str(&bad, "x")
            .unwrap_err()
            .0
            .contains("unknown variant"));
        let bad = format!("{ok}colour = 1\n");
        assert!(FaultSchedule::from_toml_str(&bad, "x")
            .unwrap_err()
            .0
            .contains("unknown field"));
    }

    #[test]
    fn process_faults_parse_and_bad_ones_name_the_field() {
        let text = "[[faults]]\nt = 20.0\ntarget = \"sensors\"\nkind = \"kill\"\n\n\
                    [[faults]]\nt = 40.0\ntarget = \"rt-controller\"\nkind = \"stop\"\nduration = 0.2\n\n\
                    [[faults]]\nt = 50.0\ntarget = \"controller\"\nkind = \"overrun\"\nduration = 0.5\nvalue = 2.0\n";
        let s = FaultSchedule::from_toml_str(text, "x").expect("valid");
        assert_eq!(s.faults[1].target, Target::Controller);
        assert_eq!(s.process_faults().count(), 3);
        let check = |text: &str, want: &[&str]| {
            let e = FaultSchedule::from_toml_str(text, "x").unwrap_err().0;
            for w in want {
                assert!(e.contains(w), "{e} lacks {w}");
            }
        };
        check(
            &text.replace("kind = \"kill\"", "kind = \"kill\"\nduration = 3.0"),
            &["faults[0].duration = 3", "instantaneous"],
        );
        check(
            &text.replace("duration = 0.2", "duration = 0"),
            &["faults[1].duration = 0", "needs a duration"],
        );
        check(
            &text.replace("duration = 0.2", "duration = 120"),
            &["faults[1].duration = 120", "0 < duration <= 60"],
        );
        check(
            &text.replace("target = \"controller\"", "target = \"sensors\""),
            &["faults[2].target = sensors", "allowed: controller"],
        );
        check(
            &text.replace("target = \"sensors\"", "target = \"gps\""),
            &[
                "faults[0].target = gps",
                "allowed: sensors, controller, plant-sim",
            ],
        );
        check(
            &text.replace("target = \"sensors\"", "target = \"quadctl\""),
            &["not valid", "quadctl"],
        );
        check(
            &text.replace("value = 2.0", "value = 5000"),
            &["faults[2].value = 5000", "0 <= value <= 1000"],
        );
    }

    #[test]
    fn link_faults_parse_and_bad_ones_name_the_field() {
        let text = "[[faults]]\nt = 10.0\ntarget = \"link\"\nkind = \"cut\"\nduration = 1.0\n\n\
                    [[faults]]\nt = 20.0\ntarget = \"link\"\nkind = \"loss\"\nduration = 5.0\nvalue = 0.02\n\n\
                    [[faults]]\nt = 30.0\ntarget = \"link\"\nkind = \"delayed\"\nduration = 5.0\nvalue = 0.002\njitter = 0.001\n";
        let s = FaultSchedule::from_toml_str(text, "t").expect("valid");
        assert_eq!(s.link_faults().count(), 3);
        assert_eq!(s.process_faults().count(), 0);
        assert_eq!(s.faults[2].jitter, 0.001);
        let check = |t: &str, want: &[&str]| {
            let e = FaultSchedule::from_toml_str(t, "t").unwrap_err().0;
            for w in want {
                assert!(e.contains(w), "{e:?} lacks {w:?}");
            }
        };
        check(
            &text.replace("jitter = 0.001", "jitter = 0.005"),
            &["faults[2].jitter = 0.005", "0 <= jitter <= value = 0.002"],
        );
        check(
            &text.replace("value = 0.02", "value = 2"),
            &["faults[1].value = 2", "0 <= value <= 1", "loss probability"],
        );
        check(
            &text.replace("value = 0.002", "value = 3"),
            &[
                "faults[2].value = 3",
                "0 <= value <= 1",
                "delay of every packet",
            ],
        );
        check(
            &text.replace("kind = \"cut\"", "kind = \"stuck\""),
            &["faults[0].target = link", "allowed: gps, imu, mag, baro"],
        );
        check(
            &text.replace(
                "target = \"link\"\nkind = \"cut\"",
                "target = \"gps\"\nkind = \"cut\"",
            ),
            &["faults[0].target = gps", "allowed: link"],
        );
        // A GPS delay has no jitter.
        check(
            "[[faults]]\nt = 1.0\ntarget = \"gps\"\nkind = \"delayed\"\nduration = 1.0\nvalue = 0.5\njitter = 0.1\n",
            &["faults[0].jitter = 0.1", "only a link `delayed`"],
        );
    }

    #[test]
    fn gps_faults_alter_samples_only_while_active() {
        let text = "[[faults]]\nt = 1.0\ntarget = \"gps\"\nkind = \"stuck\"\nduration = 1.0\n";
        let mut inj =
            SensorFaultInjector::new(&FaultSchedule::from_toml_str(text, "x").unwrap(), 1);
        let g = |t: f64, x: f64| GpsReading {
            stamp: t,
            position: Vector3::new(x, 0.0, 0.0),
            velocity: Vector3::zeros(),
        };
        assert_eq!(inj.gps(g(0.9, 5.0)).map(|r| r.0.position[0]), Some(5.0));
        assert_eq!(inj.gps(g(1.1, 6.0)).map(|r| r.0.position[0]), Some(5.0));
        assert_eq!(inj.gps(g(1.5, 7.0)).map(|r| r.0.position[0]), Some(5.0));
        assert_eq!(inj.gps(g(2.1, 8.0)).map(|r| r.0.position[0]), Some(8.0));
        assert_eq!(inj.gps_altered, 2);
    }

    #[test]
    fn baro_faults_alter_samples_only_while_active() {
        let text = "[[faults]]\nt = 1.0\ntarget = \"baro\"\nkind = \"stuck\"\nduration = 1.0\n\n\
                    [[faults]]\nt = 3.0\ntarget = \"baro\"\nkind = \"intermittent\"\nduration = 1.0\nvalue = 1.0\n\n\
                    [[faults]]\nt = 5.0\ntarget = \"baro\"\nkind = \"nan\"\nduration = 1.0\n";
        let mut inj =
            SensorFaultInjector::new(&FaultSchedule::from_toml_str(text, "x").unwrap(), 1);
        let b = |stamp: f64, altitude: f64| BaroReading { stamp, altitude };
        let alt = |r: Option<BaroReading>| r.map(|r| r.altitude);
        assert_eq!(alt(inj.baro(b(0.9, 5.0))), Some(5.0));
        assert_eq!(alt(inj.baro(b(1.1, 6.0))), Some(5.0));
        assert_eq!(alt(inj.baro(b(2.1, 8.0))), Some(8.0));
        assert_eq!(inj.baro(b(3.5, 8.0)), None);
        assert!(alt(inj.baro(b(5.5, 8.0))).is_some_and(f64::is_nan));
        assert_eq!(inj.baro_altered, 3);
        let bad = text.replace("kind = \"nan\"", "kind = \"garbage\"");
        let e = FaultSchedule::from_toml_str(&bad, "x").unwrap_err().0;
        assert!(
            e.contains("faults[2].target = baro") && e.contains("allowed: gps"),
            "{e}"
        );
    }
}
