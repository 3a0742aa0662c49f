//! The controller's flight mode as one explicit state machine: in normal flight, or in a
//! failsafe for a cause (stale IMU, lost position, deadline escalation) with or without its
//! descent law having flown the vehicle. Each cycle, [`FlightMode::transition`] takes what the
//! controller knows (input freshness, position validity, escalation, attitude) and says
//! whether a failsafe began or ended; [`FlightMode::action`] then says what flies the vehicle
//! this cycle: the law, the held command, the law holding position, or the descent law.
//!
//! Pure and allocation-free; the side effects (engaging the descent law, restarting the law
//! after a descent, the counters) are the caller's. The table test below covers every mode
//! against every input condition.

use crate::snapshot::{Snapshot, Snapshotable};

/// Why a failsafe is in progress (the most basic cause still present).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailsafeCause {
    /// The newest IMU sample (or sampled-truth measurement) is older than the limit.
    ImuStale,
    /// The estimator's position is invalid (GPS lost beyond its timeout).
    GpsInvalid,
    /// The deadline monitor escalated (consecutive misses).
    DeadlineEscalation,
}

/// What the controller knows at the start of a cycle's mode decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Inputs {
    /// No input yet, and still within the start-up allowance: nothing is wrong yet.
    pub starting: bool,
    /// The newest input is fresh (judged without the controller's own stalls).
    pub fresh: bool,
    pub position_valid: bool,
    /// The deadline monitor's escalation is in force.
    pub escalated: bool,
    /// The measured attitude is within the envelope the law can take over from.
    pub recoverable_attitude: bool,
}

/// What a cycle's mode decision changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Transition {
    /// A failsafe began, for this cause.
    pub engaged: Option<FailsafeCause>,
    /// The failsafe ended; `Some(true)` when its descent law had flown the vehicle (the law
    /// must then start over from the measured state).
    pub left: Option<bool>,
}

/// What the controller can fly with this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Means {
    /// The law has started (reset on a first measurement).
    pub law_started: bool,
    /// The law has produced a command.
    pub have_command: bool,
    /// The newest input is fresh.
    pub fresh: bool,
    /// Time is left to hold the dead-reckoned position (position hold configured, GPS lost for
    /// less than its timeout plus the hold time).
    pub position_hold_time_left: bool,
}

/// What flies the vehicle this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Nothing measured yet: hover thrust.
    Startup,
    /// The law flies the mission.
    Fly,
    /// Stale IMU: the last command's thrust with the trim torques, for the hold time.
    HoldCommand,
    /// Position lost (or the machine late), attitude fresh: the law holds the position.
    HoldPosition,
    /// The failsafe's level descent (and landing, motors off).
    Descend,
}

#[derive(Debug, Clone)]
pub struct FlightMode {
    recovery_cycles: u32,
    hold_cycles: u64,
    cause: Option<FailsafeCause>,
    /// The descent law has flown the vehicle since the last failsafe began (kept after the
    /// failsafe ends, until the next one: the law was restarted, the hold no longer applies).
    descended: bool,
    /// The failsafe suspends the mission and the law holds position (a lost position or a late
    /// machine, decided when it began).
    hold_position: bool,
    fresh_streak: u32,
    /// Cycles of the current failsafe.
    cycles: u64,
}

impl FlightMode {
    /// `recovery_cycles` good cycles in a row end a failsafe; a stale IMU holds the last
    /// command for at most `hold_cycles` cycles.
    pub fn new(recovery_cycles: u32, hold_cycles: u64) -> Self {
        Self {
            recovery_cycles,
            hold_cycles,
            cause: None,
            descended: false,
            hold_position: false,
            fresh_streak: 0,
            cycles: 0,
        }
    }

    pub fn in_failsafe(&self) -> bool {
        self.cause.is_some()
    }

    /// The failsafe's cause, `None` in normal flight.
    pub fn cause(&self) -> Option<FailsafeCause> {
        self.cause
    }

    /// The descent law has flown the vehicle since the last failsafe began.
    pub fn descended(&self) -> bool {
        self.descended
    }

    /// The mission is suspended and the law holds position.
    pub fn holds_position(&self) -> bool {
        self.hold_position
    }

    /// The cause the inputs call for, the most basic first.
    fn wanted(i: &Inputs) -> Option<FailsafeCause> {
        if i.starting {
            None
        } else if !i.fresh {
            Some(FailsafeCause::ImuStale)
        } else if !i.position_valid {
            Some(FailsafeCause::GpsInvalid)
        } else if i.escalated {
            Some(FailsafeCause::DeadlineEscalation)
        } else {
            None
        }
    }

    /// Enters a failsafe when something is wrong, follows its cause while it lasts, and leaves
    /// it after `recovery_cycles` good cycles in a row — after a descent only with the
    /// attitude back in the recovery envelope.
    pub fn transition(&mut self, i: &Inputs) -> Transition {
        let wanted = Self::wanted(i);
        let mut t = Transition::default();
        if let (Some(w), None) = (wanted, self.cause) {
            self.cause = Some(w);
            self.hold_position = matches!(
                w,
                FailsafeCause::GpsInvalid | FailsafeCause::DeadlineEscalation
            );
            self.fresh_streak = 0;
            self.cycles = 0;
            self.descended = false;
            t.engaged = Some(w);
        }
        if self.cause.is_some() {
            match wanted {
                None => self.fresh_streak = self.fresh_streak.saturating_add(1),
                Some(w) => {
                    self.fresh_streak = 0;
                    // Report the most basic cause still present.
                    self.cause = Some(w);
                }
            }
            let recoverable = !self.descended || i.recoverable_attitude;
            if self.fresh_streak >= self.recovery_cycles && recoverable {
                self.cause = None;
                self.hold_position = false;
                t.left = Some(self.descended);
            }
        }
        t
    }

    /// A restarted controller resumed a state whose inputs end longer ago than the stale
    /// limit: for that long nothing flew the law's commands (the plant flew its stale-command
    /// action), as in a stale-IMU failsafe past its hold. The descent law levels the vehicle
    /// and the law restarts on it once the attitude is in the recovery envelope.
    pub fn after_restart_gap(&mut self) {
        self.cause = Some(FailsafeCause::ImuStale);
        self.hold_position = false;
        self.fresh_streak = 0;
        self.cycles = self.hold_cycles;
        self.descended = true;
    }

    /// What flies the vehicle this cycle (after [`FlightMode::transition`] and the caller's
    /// reaction to it).
    pub fn action(&mut self, m: &Means) -> Action {
        let Some(cause) = self.cause else {
            return if m.law_started && m.have_command {
                Action::Fly
            } else {
                Action::Startup
            };
        };
        self.cycles += 1;
        let holding = cause == FailsafeCause::ImuStale
            && !self.descended
            && self.cycles <= self.hold_cycles
            && m.have_command;
        // A late sample during the position hold holds the newest command, as in normal
        // flight (see `Means::fresh`): the hold needs fresh attitude.
        let holding_position = cause != FailsafeCause::ImuStale
            && m.fresh
            && !self.descended
            && m.position_hold_time_left
            && m.have_command;
        if holding {
            Action::HoldCommand
        } else if holding_position {
            Action::HoldPosition
        } else {
            self.descended = true;
            Action::Descend
        }
    }
}

impl Snapshotable for FlightMode {
    fn snapshot(&mut self, s: &mut Snapshot) {
        let mut cause = match self.cause {
            None => 0,
            Some(FailsafeCause::ImuStale) => 1,
            Some(FailsafeCause::GpsInvalid) => 2,
            Some(FailsafeCause::DeadlineEscalation) => 3,
        };
        s.bounded(&mut cause, 4);
        self.cause = match cause {
            1 => Some(FailsafeCause::ImuStale),
            2 => Some(FailsafeCause::GpsInvalid),
            3 => Some(FailsafeCause::DeadlineEscalation),
            _ => None,
        };
        s.bool(&mut self.descended);
        s.bool(&mut self.hold_position);
        s.u32(&mut self.fresh_streak);
        s.u64(&mut self.cycles);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use FailsafeCause::*;

    const RECOVERY: u32 = 3;
    const HOLD: u64 = 10;

    /// The modes a cycle can start in.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum State {
        Nominal,
        Stale,
        StaleHoldOver,
        Gps,
        Escalation,
        Descended,
        /// A good streak one cycle short of recovery, after a descent.
        DescendedRecovering,
        /// Normal flight again after a descent (the descent stays on record).
        AfterDescent,
    }

    /// The input conditions of a cycle.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Cond {
        Starting,
        Stale,
        NoPosition,
        Escalated,
        Good,
        GoodTumbling,
    }

    fn inputs(c: Cond) -> Inputs {
        let good = Inputs {
            starting: false,
            fresh: true,
            position_valid: true,
            escalated: false,
            recoverable_attitude: true,
        };
        match c {
            Cond::Starting => Inputs {
                starting: true,
                fresh: false,
                ..good
            },
            Cond::Stale => Inputs {
                fresh: false,
                ..good
            },
            Cond::NoPosition => Inputs {
                position_valid: false,
                ..good
            },
            Cond::Escalated => Inputs {
                escalated: true,
                ..good
            },
            Cond::Good => good,
            Cond::GoodTumbling => Inputs {
                recoverable_attitude: false,
                ..good
            },
        }
    }

    fn means(c: Cond) -> Means {
        Means {
            law_started: true,
            have_command: true,
            fresh: !matches!(c, Cond::Stale | Cond::Starting),
            position_hold_time_left: true,
        }
    }

    /// A machine in `s`, built by driving it through the conditions that lead there.
    fn machine(s: State) -> FlightMode {
        let mut f = FlightMode::new(RECOVERY, HOLD);
        let step = |f: &mut FlightMode, c: Cond| {
            f.transition(&inputs(c));
            f.action(&means(c));
        };
        match s {
            State::Nominal => {}
            State::Stale => step(&mut f, Cond::Stale),
            State::StaleHoldOver => {
                for _ in 0..HOLD {
                    step(&mut f, Cond::Stale);
                }
            }
            State::Gps => step(&mut f, Cond::NoPosition),
            State::Escalation => step(&mut f, Cond::Escalated),
            State::Descended => {
                f.transition(&inputs(Cond::Stale));
                f.action(&Means {
                    have_command: false,
                    ..means(Cond::Stale)
                });
            }
            State::DescendedRecovering => {
                machine_into(&mut f, State::Descended);
                for _ in 1..RECOVERY {
                    step(&mut f, Cond::GoodTumbling);
                }
            }
            State::AfterDescent => {
                machine_into(&mut f, State::DescendedRecovering);
                step(&mut f, Cond::Good);
            }
        }
        f
    }

    fn machine_into(f: &mut FlightMode, s: State) {
        *f = machine(s);
    }

    #[test]
    fn the_built_states_are_what_they_say() {
        assert_eq!(machine(State::Nominal).cause(), None);
        assert_eq!(machine(State::Stale).cause(), Some(ImuStale));
        assert!(machine(State::Descended).descended());
        let a = machine(State::AfterDescent);
        assert_eq!((a.cause(), a.descended()), (None, true));
        assert!(machine(State::Gps).holds_position());
    }

    /// Every mode × every input condition: (transition, action, cause after, descended after).
    #[test]
    fn every_mode_against_every_condition() {
        use Action::*;
        use Cond as C;
        use State as S;
        let none = Transition::default();
        let eng = |c| Transition {
            engaged: Some(c),
            left: None,
        };
        let left = |d| Transition {
            engaged: None,
            left: Some(d),
        };
        #[rustfmt::skip]
        let table: Vec<(S, C, Transition, Action, Option<FailsafeCause>, bool)> = vec![
            // In normal flight: every fault engages its failsafe; start-up and good data fly.
            (S::Nominal, C::Starting, none, Fly, None, false),
            (S::Nominal, C::Stale, eng(ImuStale), HoldCommand, Some(ImuStale), false),
            (S::Nominal, C::NoPosition, eng(GpsInvalid), HoldPosition, Some(GpsInvalid), false),
            (S::Nominal, C::Escalated, eng(DeadlineEscalation), HoldPosition, Some(DeadlineEscalation), false),
            (S::Nominal, C::Good, none, Fly, None, false),
            (S::Nominal, C::GoodTumbling, none, Fly, None, false),
            // Stale IMU, within the hold time: hold the command; the cause follows the data.
            (S::Stale, C::Starting, none, HoldCommand, Some(ImuStale), false),
            (S::Stale, C::Stale, none, HoldCommand, Some(ImuStale), false),
            (S::Stale, C::NoPosition, none, HoldPosition, Some(GpsInvalid), false),
            (S::Stale, C::Escalated, none, HoldPosition, Some(DeadlineEscalation), false),
            (S::Stale, C::Good, none, HoldCommand, Some(ImuStale), false),
            (S::Stale, C::GoodTumbling, none, HoldCommand, Some(ImuStale), false),
            // Stale IMU past the hold time: the descent law takes over.
            (S::StaleHoldOver, C::Stale, none, Descend, Some(ImuStale), true),
            (S::StaleHoldOver, C::Good, none, Descend, Some(ImuStale), true),
            (S::StaleHoldOver, C::NoPosition, none, HoldPosition, Some(GpsInvalid), false),
            (S::StaleHoldOver, C::Starting, none, Descend, Some(ImuStale), true),
            (S::StaleHoldOver, C::Escalated, none, HoldPosition, Some(DeadlineEscalation), false),
            (S::StaleHoldOver, C::GoodTumbling, none, Descend, Some(ImuStale), true),
            // Position lost: the law holds position while the attitude is fresh (a stale
            // IMU then holds the command; no fresh attitude, the descent).
            (S::Gps, C::Starting, none, Descend, Some(GpsInvalid), true),
            (S::Gps, C::Stale, none, HoldCommand, Some(ImuStale), false),
            (S::Gps, C::NoPosition, none, HoldPosition, Some(GpsInvalid), false),
            (S::Gps, C::Escalated, none, HoldPosition, Some(DeadlineEscalation), false),
            (S::Gps, C::Good, none, HoldPosition, Some(GpsInvalid), false),
            (S::Gps, C::GoodTumbling, none, HoldPosition, Some(GpsInvalid), false),
            // Deadline escalation: the same hold (the state is good, the machine late).
            (S::Escalation, C::Stale, none, HoldCommand, Some(ImuStale), false),
            (S::Escalation, C::Good, none, HoldPosition, Some(DeadlineEscalation), false),
            (S::Escalation, C::NoPosition, none, HoldPosition, Some(GpsInvalid), false),
            (S::Escalation, C::Starting, none, Descend, Some(DeadlineEscalation), true),
            (S::Escalation, C::Escalated, none, HoldPosition, Some(DeadlineEscalation), false),
            (S::Escalation, C::GoodTumbling, none, HoldPosition, Some(DeadlineEscalation), false),
            // After the descent law flew: no more holds; recovery needs the attitude envelope.
            (S::Descended, C::Stale, none, Descend, Some(ImuStale), true),
            (S::Descended, C::NoPosition, none, Descend, Some(GpsInvalid), true),
            (S::Descended, C::Good, none, Descend, Some(ImuStale), true),
            (S::Descended, C::Starting, none, Descend, Some(ImuStale), true),
            (S::Descended, C::Escalated, none, Descend, Some(DeadlineEscalation), true),
            (S::Descended, C::GoodTumbling, none, Descend, Some(ImuStale), true),
            (S::DescendedRecovering, C::Good, left(true), Fly, None, true),
            (S::DescendedRecovering, C::GoodTumbling, none, Descend, Some(ImuStale), true),
            (S::DescendedRecovering, C::Starting, left(true), Fly, None, true),
            (S::DescendedRecovering, C::Stale, none, Descend, Some(ImuStale), true),
            (S::DescendedRecovering, C::NoPosition, none, Descend, Some(GpsInvalid), true),
            (S::DescendedRecovering, C::Escalated, none, Descend, Some(DeadlineEscalation), true),
            // Flying again after a descent: a new failsafe starts over (holds allowed again).
            (S::AfterDescent, C::Good, none, Fly, None, true),
            (S::AfterDescent, C::GoodTumbling, none, Fly, None, true),
            (S::AfterDescent, C::Starting, none, Fly, None, true),
            (S::AfterDescent, C::Stale, eng(ImuStale), HoldCommand, Some(ImuStale), false),
            (S::AfterDescent, C::NoPosition, eng(GpsInvalid), HoldPosition, Some(GpsInvalid), false),
            (S::AfterDescent, C::Escalated, eng(DeadlineEscalation), HoldPosition, Some(DeadlineEscalation), false),
        ];
        let states = [
            S::Nominal,
            S::Stale,
            S::StaleHoldOver,
            S::Gps,
            S::Escalation,
            S::Descended,
            S::DescendedRecovering,
            S::AfterDescent,
        ];
        let conds = [
            C::Starting,
            C::Stale,
            C::NoPosition,
            C::Escalated,
            C::Good,
            C::GoodTumbling,
        ];
        for s in states {
            for c in conds {
                let row = table
                    .iter()
                    .find(|r| r.0 == s && r.1 == c)
                    .unwrap_or_else(|| panic!("no row for {s:?} × {c:?}"));
                let mut f = machine(s);
                let t = f.transition(&inputs(c));
                let a = f.action(&means(c));
                assert_eq!(
                    (t, a, f.cause(), f.descended()),
                    (row.2, row.3, row.4, row.5),
                    "{s:?} × {c:?}"
                );
            }
        }
    }

    #[test]
    fn recovery_takes_its_cycles_in_a_row() {
        let mut f = machine(State::Gps);
        for k in 1..RECOVERY {
            assert_eq!(f.transition(&inputs(Cond::Good)).left, None, "cycle {k}");
            f.action(&means(Cond::Good));
        }
        // A bad cycle restarts the count.
        f.transition(&inputs(Cond::NoPosition));
        f.action(&means(Cond::NoPosition));
        for _ in 1..RECOVERY {
            assert_eq!(f.transition(&inputs(Cond::Good)).left, None);
            f.action(&means(Cond::Good));
        }
        assert_eq!(f.transition(&inputs(Cond::Good)).left, Some(false));
        assert!(!f.holds_position());
    }

    #[test]
    fn without_a_command_there_is_nothing_to_hold() {
        let mut f = FlightMode::new(RECOVERY, HOLD);
        f.transition(&inputs(Cond::NoPosition));
        let a = f.action(&Means {
            have_command: false,
            ..means(Cond::NoPosition)
        });
        assert_eq!(a, Action::Descend);
        let mut f = FlightMode::new(RECOVERY, HOLD);
        assert_eq!(
            f.action(&Means {
                law_started: false,
                ..means(Cond::Good)
            }),
            Action::Startup
        );
    }
}
