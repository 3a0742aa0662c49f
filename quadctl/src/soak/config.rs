//! What a soak runs: the paper mission looped, the `paper` sensors with the soak's GPS
//! jitter, dropouts and outages, and the fault schedule.

use scenario::Scenario;
use sensors::faults::{Fault, FaultKind, FaultSchedule, Target};
use sensors::SensorProfile;

#[derive(Debug, Clone)]
pub struct SoakConfig {
    pub duration_s: f64,
    pub seed: u64,
    /// GPS inter-arrival jitter ± (s).
    pub gps_jitter_s: f64,
    pub gps_dropout: f64,
    /// Outages as (start, length) in s.
    pub gps_outages: Vec<(f64, f64)>,
    pub faults: FaultSchedule,
    pub window_s: f64,
    /// Tracking error (|position − χ1|, m) above which a sample violates the invariant.
    pub error_bound_m: f64,
    pub fail_fast: bool,
}

/// "90s", "10m", "2h", "1.5h" or plain seconds.
pub fn parse_duration(s: &str) -> Result<f64, String> {
    let s = s.trim();
    let (num, mult) = match s.chars().last() {
        Some('s') => (&s[..s.len() - 1], 1.0),
        Some('m') => (&s[..s.len() - 1], 60.0),
        Some('h') => (&s[..s.len() - 1], 3600.0),
        _ => (s, 1.0),
    };
    match num.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v * mult <= 1e7 => Ok(v * mult),
        _ => Err(format!(
            "duration `{s}`: expected a positive number with an optional unit s, m or h (at most 1e7 s), e.g. 10m or 2h"
        )),
    }
}

/// "START+LEN" in seconds, e.g. "600+5".
pub fn parse_outage(s: &str) -> Result<(f64, f64), String> {
    let err = || {
        format!(
            "outage `{s}`: expected START+LEN in seconds with START >= 0 and LEN > 0, e.g. 600+5"
        )
    };
    let (a, b) = s.split_once('+').ok_or_else(err)?;
    let start: f64 = a.trim().parse().map_err(|_| err())?;
    let len: f64 = b.trim().parse().map_err(|_| err())?;
    if !(start.is_finite() && start >= 0.0 && len.is_finite() && len > 0.0) {
        return Err(err());
    }
    Ok((start, len))
}

impl SoakConfig {
    pub fn validate(&self) -> Result<(), String> {
        let check = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(format!(
                    "{name} = {v}: out of range (allowed: {lo} <= {name} <= {hi})"
                ))
            }
        };
        check("--duration", self.duration_s, 1.0, 1e7)?;
        check("--gps-jitter-ms", self.gps_jitter_s * 1e3, 0.0, 90.0)?;
        check("--gps-dropout", self.gps_dropout, 0.0, 1.0)?;
        check("--window-s", self.window_s, 1.0, 3600.0)?;
        check("--error-bound-m", self.error_bound_m, 0.001, 1000.0)?;
        for (i, (a, l)) in self.gps_outages.iter().enumerate() {
            if a + l > self.duration_s {
                return Err(format!(
                    "--gps-outage #{} = {a}+{l}: ends after the soak (allowed: START+LEN <= --duration = {} s)",
                    i + 1,
                    self.duration_s
                ));
            }
        }
        for (i, f) in self.faults.faults.iter().enumerate() {
            if f.t + f.duration > self.duration_s {
                return Err(format!(
                    "faults[{i}] = {}: ends after the soak (allowed: t + duration <= --duration = {} s)",
                    describe(f),
                    self.duration_s
                ));
            }
        }
        self.faults.validate()
    }

    /// The scenario the soak flies: `base` (the paper scenario by default) with its mission
    /// repeating, on the `paper` sensors modified by the soak's GPS settings.
    pub fn scenario(&self, base: &Scenario) -> Scenario {
        let mut s = base.clone();
        s.name = format!("{}-soak", base.name);
        s.mission_period_s = Some(base.duration_s);
        s.duration_s = self.duration_s;
        s.seed = self.seed;
        if s.sensors.profile == SensorProfile::Truth {
            s.sensors.profile = SensorProfile::Paper;
        }
        let mut gps = s.sensors.gps_config();
        gps.jitter_s = self.gps_jitter_s;
        gps.dropout_probability = self.gps_dropout;
        gps.outages = self.gps_outages.iter().map(|(a, l)| [*a, a + l]).collect();
        s.sensors.gps = Some(gps);
        s.faults.extend(self.faults.faults.iter().copied());
        s
    }

    /// Windows in which a failsafe or an invalid position is expected: every outage and every
    /// fault whose expected reaction is a failsafe, from its start to its end plus `recovery`.
    pub fn expected_windows(
        &self,
        recovery: f64,
        limits: &ReactionLimits,
    ) -> Vec<(f64, f64, String)> {
        let mut w: Vec<(f64, f64, String)> = self
            .gps_outages
            .iter()
            .map(|(a, l)| (*a, a + l + recovery, format!("gps outage {a}+{l}")))
            .collect();
        w.extend(self.faults.faults.iter().filter_map(|f: &Fault| {
            match expected_reaction(f, limits) {
                Reaction::FailsafeWithin(_) | Reaction::Allowed => {
                    Some((f.t, f.t + f.duration + recovery, describe(f)))
                }
                _ => None,
            }
        }));
        w
    }

    /// Refuses faults a lockstep soak cannot carry out (processes, overruns, the link).
    pub fn lockstep_faults_only(&self) -> Result<(), String> {
        if let Some(f) = self.faults.link_faults().next() {
            return Err(format!(
                "fault `{}` on `link` at {} s needs the split real-time soak (`quadctl soak --split`, root); a lockstep soak injects sensor faults only",
                f.kind.name(),
                f.t
            ));
        }
        match self.faults.process_faults().next() {
            Some(f) => Err(format!(
                "fault `{}` on `{}` at {} s needs the real-time soak (processes); a lockstep soak injects sensor faults only",
                f.kind.name(),
                f.target,
                f.t
            )),
            None => Ok(()),
        }
    }
}

pub fn describe(f: &Fault) -> String {
    format!(
        "{} {} at {} s for {} s",
        f.target,
        f.kind.name(),
        f.t,
        f.duration
    )
}

/// What bounds the reaction times: the estimator's GPS timeout, the largest GPS
/// inter-arrival time, the control period, the IMU period and the controller's staleness
/// limit (`stale_periods` control periods, from its task configuration).
#[derive(Debug, Clone, Copy)]
pub struct ReactionLimits {
    pub gps_timeout: f64,
    pub gps_max_gap: f64,
    pub gps_latency: f64,
    pub control_period: f64,
    pub imu_period: f64,
    pub stale_periods: f64,
}

/// A link loss is expected to pass without a failsafe when the chance of one (a run of lost
/// IMU samples long enough to make the input stale) is below this over the fault.
pub const LOSS_FAILSAFE_CHANCE: f64 = 1e-3;

impl ReactionLimits {
    /// Consecutive IMU samples lost that make the input stale: the staleness limit's span in
    /// IMU periods.
    fn stale_run(&self) -> i32 {
        ((self.stale_periods * self.control_period) / self.imu_period).ceil() as i32
    }

    /// A link losing each packet with probability `p` for `duration` s: whether a failsafe is
    /// unlikely (each IMU sample its own packet, the expected number of stale runs below
    /// [`LOSS_FAILSAFE_CHANCE`]). 1 % for 6 s at 100 Hz: 6e-4, absorbed; 2 %: 4.8e-3, allowed.
    pub fn loss_absorbed(&self, p: f64, duration: f64) -> bool {
        let samples = duration / self.imu_period;
        samples * p.powi(self.stale_run()) < LOSS_FAILSAFE_CHANCE
    }

    /// Every sample `delay` s late at most: fresh while a period of the staleness limit is
    /// left for the sensors' own pipeline and the link's normal transit.
    pub fn delay_absorbed(&self, delay: f64) -> bool {
        delay < (self.stale_periods - 1.0) * self.control_period
    }

    /// Latest failsafe entry after the start of an IMU fault of this kind (s).
    ///
    /// The gate rejects a faulty sample after `n` of them (NaN: the first, the message
    /// validation refuses it already; stuck: `FROZEN_AFTER_REPEATS` repeats of the previous
    /// sample; saturated: `SATURATED_AFTER_SAMPLES` at the range limit), so the newest valid
    /// sample is at most one IMU period before the fault start plus `n − 1` IMU periods after
    /// it. The task enters the failsafe at the first cycle whose scheduled instant is more
    /// than `stale_periods` control periods after that sample; cycles come every control
    /// period, so that cycle is at most `stale_periods` periods after the fault start (plus
    /// the detection samples beyond the first).
    pub fn imu_fault_reaction(&self, kind: FaultKind) -> f64 {
        use control_core::estimator::gate::{FROZEN_AFTER_REPEATS, SATURATED_AFTER_SAMPLES};
        let n = match kind {
            FaultKind::Stuck => FROZEN_AFTER_REPEATS,
            FaultKind::Saturated => SATURATED_AFTER_SAMPLES,
            _ => 1,
        };
        // The sample preceding the fault is valid: at most one IMU period before its start.
        let last_valid = -self.imu_period + (n.saturating_sub(1)) as f64 * self.imu_period;
        let stale_at = last_valid + self.stale_periods * self.control_period;
        // The next cycle boundary after the limit is passed (at most one period later).
        stale_at + self.control_period + 1e-9
    }
}

/// How the stack must react to a fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reaction {
    /// The failsafe trigger (IMU stale or position invalid) within this many seconds of the
    /// fault's start.
    FailsafeWithin(f64),
    /// The fault is absorbed: no failsafe.
    NoFailsafe,
    /// A failsafe may or may not follow (e.g. intermittent samples: only a gap longer than
    /// the timeout trips it); either way nothing else may break.
    Allowed,
}

pub fn expected_reaction(f: &Fault, l: &ReactionLimits) -> Reaction {
    // Position invalid: the last good fix is at most one GPS gap before the fault; the flag
    // drops a timeout after it, seen at the next control sample.
    let gps_lost = l.gps_max_gap + l.gps_timeout + l.control_period;
    // IMU stale: the newest valid sample older than the staleness limit.
    let imu_lost = l.imu_fault_reaction(f.kind);
    match (f.target, f.kind) {
        (Target::Gps, FaultKind::Stuck | FaultKind::Garbage | FaultKind::Wrong) => {
            Reaction::FailsafeWithin(gps_lost)
        }
        (Target::Gps, FaultKind::Delayed)
            if l.gps_latency + f.value < l.gps_timeout - l.gps_max_gap =>
        {
            Reaction::NoFailsafe
        }
        (Target::Gps, FaultKind::Delayed) => Reaction::FailsafeWithin(gps_lost + f.value),
        (Target::Gps, FaultKind::Intermittent) => Reaction::Allowed,
        (Target::Imu, _) => Reaction::FailsafeWithin(imu_lost),
        // The vertical falls back to the GPS alone.
        (Target::Baro, _) => Reaction::NoFailsafe,
        // The heading runs on the gyro alone.
        (Target::Mag, _) => Reaction::NoFailsafe,
        // No IMU sample crosses: stale as if the sensors stopped.
        (Target::Link, FaultKind::Cut) => Reaction::FailsafeWithin(imu_lost),
        (Target::Link, FaultKind::Loss) if l.loss_absorbed(f.value, f.duration) => {
            Reaction::NoFailsafe
        }
        (Target::Link, FaultKind::Delayed) if l.delay_absorbed(f.value + f.jitter) => {
            Reaction::NoFailsafe
        }
        (Target::Link, _) => Reaction::Allowed,
        // Process faults: the real-time soak.
        _ => Reaction::FailsafeWithin(imu_lost),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_and_outages_parse_or_say_why() {
        assert_eq!(parse_duration("2h"), Ok(7200.0));
        assert_eq!(parse_duration("10m"), Ok(600.0));
        assert_eq!(parse_duration("90"), Ok(90.0));
        assert!(parse_duration("-5m")
            .unwrap_err()
            .contains("positive number"));
        assert!(parse_duration("abc").is_err());
        assert_eq!(parse_outage("600+5"), Ok((600.0, 5.0)));
        assert!(parse_outage("600").unwrap_err().contains("START+LEN"));
        assert!(parse_outage("600+-5").is_err());
    }
}
