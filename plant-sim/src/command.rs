//! What the rotors do with the controller's commands: the newest valid command is flown; one
//! older than the stale limit is replaced by the stale action (rotors off, last forces, or
//! hover); before the first command the plant hovers for a start-up grace. Pure, so the policy
//! is unit-tested here instead of living in the plant process's loop.

use serde::{Deserialize, Serialize};

/// Before the first command the plant holds hover thrust for this long (s), then a missing
/// command counts as stale.
pub const STARTUP_GRACE_S: f64 = 1.0;

/// Stale-event times kept (a ring: the newest).
pub const STALE_TIMES: usize = 256;

/// What a stale command leads to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum StaleAction {
    /// Rotors off.
    #[default]
    Cut,
    /// The last forces stay.
    Hold,
    /// Hover thrust on every rotor.
    Hover,
}

impl StaleAction {
    pub fn name(self) -> &'static str {
        match self {
            StaleAction::Cut => "cut",
            StaleAction::Hold => "hold",
            StaleAction::Hover => "hover",
        }
    }
}

/// `[realtime.stale_command]`: when the plant calls the newest motor command stale and what
/// it flies then.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StaleCommand {
    /// A command older than this is stale (ms).
    pub after_ms: f64,
    pub action: StaleAction,
}

impl Default for StaleCommand {
    fn default() -> Self {
        Self {
            after_ms: 50.0,
            action: StaleAction::Cut,
        }
    }
}

impl StaleCommand {
    pub fn validate(&self) -> Result<(), quad_config::ConfigError> {
        let a = self.after_ms;
        if !(a.is_finite() && a > 0.0 && a <= 10_000.0) {
            return Err(quad_config::ConfigError::new(
                "realtime.stale_command.after_ms",
                a,
                "out of range",
                "0 < after_ms <= 10000",
            ));
        }
        Ok(())
    }
}

/// The newest valid command, as the policy needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The command's stamp (ns, the run's clock).
    pub stamp_ns: u64,
    pub forces: [f64; 4],
    /// The controller disarmed the rotors (failsafe on the ground).
    pub disarmed: bool,
}

/// The policy and its counters.
#[derive(Debug, Clone)]
pub struct CommandPolicy {
    stale_ns: u64,
    action: StaleAction,
    hover: [f64; 4],
    forces: [f64; 4],
    stale: bool,
    /// Times the newest command became stale (each counted once until a fresh one arrives).
    pub stale_events: u64,
    pub stale_cycles: u64,
    /// Scenario time of the first stale event (s).
    pub first_stale_at_s: Option<f64>,
    stale_at: [f64; STALE_TIMES],
    pub startup_hover_cycles: u64,
    pub disarmed_cycles: u64,
}

impl CommandPolicy {
    /// `hover` is the per-rotor hover force the plant starts with.
    pub fn new(stale_ns: u64, action: StaleAction, hover: [f64; 4]) -> Self {
        Self {
            stale_ns,
            action,
            hover,
            forces: hover,
            stale: false,
            stale_events: 0,
            stale_cycles: 0,
            first_stale_at_s: None,
            stale_at: [0.0; STALE_TIMES],
            startup_hover_cycles: 0,
            disarmed_cycles: 0,
        }
    }

    /// The forces to fly now (`now_ns` on the run's clock, `t` the scenario time) and the age
    /// of the newest command, if there is one.
    pub fn forces(
        &mut self,
        newest: Option<Command>,
        now_ns: u64,
        t: f64,
    ) -> ([f64; 4], Option<u64>) {
        let age = newest.map(|m| now_ns.saturating_sub(m.stamp_ns));
        let is_stale = match age {
            Some(a) => a > self.stale_ns,
            None => t > STARTUP_GRACE_S,
        };
        if is_stale {
            if !self.stale {
                self.stale_at[(self.stale_events % STALE_TIMES as u64) as usize] = t;
                self.stale_events += 1;
                self.first_stale_at_s.get_or_insert(t);
            }
            self.stale_cycles += 1;
            self.forces = match self.action {
                StaleAction::Hold => self.forces,
                StaleAction::Hover => self.hover,
                StaleAction::Cut => [0.0; 4],
            };
        } else if let Some(m) = newest {
            if m.disarmed {
                self.forces = [0.0; 4];
                self.disarmed_cycles += 1;
            } else {
                self.forces = m.forces;
            }
        } else {
            self.forces = self.hover;
            self.startup_hover_cycles += 1;
        }
        self.stale = is_stale;
        (self.forces, age)
    }

    /// The newest command is stale now.
    pub fn is_stale(&self) -> bool {
        self.stale
    }

    /// Scenario times of the newest `STALE_TIMES` stale events (s), oldest first (a soak on a
    /// noisy host has over a hundred; keeping only the first ones hid the one a fault check
    /// looked for).
    pub fn stale_times(&self) -> Vec<f64> {
        let (ring, count) = (&self.stale_at, self.stale_events);
        let n = ring.len();
        if (count as usize) <= n {
            return ring[..count as usize].to_vec();
        }
        let start = (count % n as u64) as usize;
        ring[start..]
            .iter()
            .chain(&ring[..start])
            .copied()
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const HOVER: [f64; 4] = [1.6; 4];

    fn cmd(stamp_ms: u64, f: f64) -> Option<Command> {
        Some(Command {
            stamp_ns: stamp_ms * MS,
            forces: [f; 4],
            disarmed: false,
        })
    }

    #[test]
    fn hover_through_the_start_up_grace_then_stale() {
        let mut p = CommandPolicy::new(50 * MS, StaleAction::Cut, HOVER);
        assert_eq!(p.forces(None, 0, 0.5).0, HOVER);
        assert_eq!(p.startup_hover_cycles, 1);
        assert_eq!(p.forces(None, 0, 1.5).0, [0.0; 4]);
        assert_eq!((p.stale_events, p.first_stale_at_s), (1, Some(1.5)));
    }

    #[test]
    fn every_stale_action_and_the_return_of_fresh_commands() {
        for (action, expect) in [
            (StaleAction::Cut, [0.0; 4]),
            (StaleAction::Hold, [2.0; 4]),
            (StaleAction::Hover, HOVER),
        ] {
            let mut p = CommandPolicy::new(50 * MS, action, HOVER);
            assert_eq!(
                p.forces(cmd(100, 2.0), 110 * MS, 0.11),
                ([2.0; 4], Some(10 * MS))
            );
            // 51 ms old: stale, once as an event, every cycle as a cycle.
            for now in [151, 152, 153] {
                assert_eq!(
                    p.forces(cmd(100, 2.0), now * MS, 0.15).0,
                    expect,
                    "{action:?}"
                );
            }
            assert_eq!((p.stale_events, p.stale_cycles), (1, 3));
            assert!(p.is_stale());
            assert_eq!(p.forces(cmd(160, 3.0), 161 * MS, 0.16).0, [3.0; 4]);
            assert!(!p.is_stale());
        }
    }

    #[test]
    fn disarmed_means_rotors_off() {
        let mut p = CommandPolicy::new(50 * MS, StaleAction::Hold, HOVER);
        let mut c = cmd(100, 2.0);
        if let Some(c) = &mut c {
            c.disarmed = true;
        }
        assert_eq!(p.forces(c, 101 * MS, 0.1).0, [0.0; 4]);
        assert_eq!(p.disarmed_cycles, 1);
    }

    #[test]
    fn the_ring_keeps_the_newest_stale_times_oldest_first() {
        let mut p = CommandPolicy::new(0, StaleAction::Cut, HOVER);
        for k in 0..(STALE_TIMES as u64 + 2) {
            // Fresh, then stale: one event per pair.
            p.forces(cmd(1000 * k, 1.0), 1000 * k * MS, k as f64);
            p.forces(cmd(1000 * k, 1.0), (1000 * k + 1) * MS, k as f64 + 0.5);
        }
        let times = p.stale_times();
        assert_eq!(times.len(), STALE_TIMES);
        assert_eq!(times[0], 2.5);
        assert_eq!(*times.last().expect("times"), STALE_TIMES as f64 + 1.5);
    }
}
