//! Which side of a split run owns which topic. With `--role controller` the controller runs on
//! this host and the plant (plant-sim + sensors) on the other; each topic has exactly one
//! publishing side, and the bridge relays it to the other. The supervisor's own topics (run
//! control, health) stay local: each side supervises its own processes.

use msgs::Topic;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// rt-controller here; the plant across the link.
    Controller,
    /// plant-sim and sensors here; the controller across the link.
    Plant,
}

/// What the bridge does with a topic on one side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Relay {
    /// Published here, relayed to the link.
    Send,
    /// Published across the link, relayed here.
    Receive,
    /// Stays on this host.
    Local,
}

/// The side whose processes publish `topic` (None: the supervisor's, on both sides).
pub fn owner(topic: Topic) -> Option<Role> {
    match topic {
        Topic::Truth | Topic::Imu | Topic::Gps | Topic::Measured | Topic::Baro => Some(Role::Plant),
        Topic::Motor | Topic::Telemetry | Topic::Cycle => Some(Role::Controller),
        // The checkpoint goes from a controller instance to its successor, on its host.
        Topic::Checkpoint => None,
        // The run clock is each host's own.
        Topic::Health | Topic::Control | Topic::RunClock => None,
    }
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Controller => "controller",
            Role::Plant => "plant",
        }
    }

    pub fn relay(self, topic: Topic) -> Relay {
        match owner(topic) {
            None => Relay::Local,
            Some(r) if r == self => Relay::Send,
            Some(_) => Relay::Receive,
        }
    }

    /// The topics this side sends, in `Topic::ALL` order.
    pub fn sends(self) -> impl Iterator<Item = Topic> {
        Topic::ALL
            .into_iter()
            .filter(move |t| self.relay(*t) == Relay::Send)
    }

    pub fn receives(self) -> impl Iterator<Item = Topic> {
        Topic::ALL
            .into_iter()
            .filter(move |t| self.relay(*t) == Relay::Receive)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_one_side_sends_the_other_receives_and_nothing_goes_both_ways() {
        let c: Vec<Topic> = Role::Controller.sends().collect();
        let p: Vec<Topic> = Role::Plant.sends().collect();
        assert_eq!(c, Role::Plant.receives().collect::<Vec<_>>());
        assert_eq!(p, Role::Controller.receives().collect::<Vec<_>>());
        assert!(c.iter().all(|t| !p.contains(t)));
        assert!(c.contains(&Topic::Motor) && p.contains(&Topic::Imu));
        // The truth crosses for the controller side's recorder; run control never does.
        assert!(p.contains(&Topic::Truth));
        for r in [Role::Controller, Role::Plant] {
            assert_eq!(r.relay(Topic::Control), Relay::Local);
            assert_eq!(r.relay(Topic::Checkpoint), Relay::Local);
        }
    }
}
