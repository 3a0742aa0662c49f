//! Topics and their service names under a run prefix.
//!
//! A prefix per run (or per test) keeps runs apart: two runs with different prefixes share no
//! service even on one machine.

use thiserror::Error;

/// Longest run prefix; the longest service name stays far below iceoryx2's 255.
pub const MAX_PREFIX_LEN: usize = 64;
const ALLOWED: &str = "1..=64 characters from [A-Za-z0-9_-]";

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    Truth,
    Imu,
    Gps,
    Motor,
    Telemetry,
    Health,
    Control,
    Measured,
    Baro,
    Checkpoint,
    Cycle,
    RunClock,
}

impl Topic {
    pub const ALL: [Topic; 12] = [
        Topic::Truth,
        Topic::Imu,
        Topic::Gps,
        Topic::Motor,
        Topic::Telemetry,
        Topic::Health,
        Topic::Control,
        Topic::Measured,
        Topic::Baro,
        Topic::Checkpoint,
        Topic::Cycle,
        Topic::RunClock,
    ];

    pub fn suffix(self) -> &'static str {
        match self {
            Topic::Truth => "truth",
            Topic::Imu => "imu",
            Topic::Gps => "gps",
            Topic::Motor => "motor",
            Topic::Telemetry => "telemetry",
            Topic::Health => "health",
            Topic::Control => "control",
            Topic::Measured => "measured",
            Topic::Baro => "baro",
            Topic::Checkpoint => "checkpoint",
            Topic::Cycle => "cycle",
            Topic::RunClock => "run_clock",
        }
    }
}

#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum NameError {
    #[error("run prefix is empty (allowed: {ALLOWED})")]
    Empty,
    #[error("run prefix {prefix:?} has {len} characters (allowed: {ALLOWED})")]
    TooLong { prefix: String, len: usize },
    #[error("run prefix {prefix:?} has {ch:?} at {index} (allowed: {ALLOWED})")]
    BadChar {
        prefix: String,
        ch: char,
        index: usize,
    },
}

/// The service name of every topic of one run: `"{prefix}/{topic}"`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: String,
    names: [String; Topic::ALL.len()],
}

impl ServiceNames {
    pub fn new(run_prefix: &str) -> Result<Self, NameError> {
        if run_prefix.is_empty() {
            return Err(NameError::Empty);
        }
        let len = run_prefix.chars().count();
        if len > MAX_PREFIX_LEN {
            return Err(NameError::TooLong {
                prefix: run_prefix.to_string(),
                len,
            });
        }
        if let Some((index, ch)) = run_prefix
            .chars()
            .enumerate()
            .find(|(_, c)| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
        {
            return Err(NameError::BadChar {
                prefix: run_prefix.to_string(),
                ch,
                index,
            });
        }
        Ok(Self {
            prefix: run_prefix.to_string(),
            names: Topic::ALL.map(|t| format!("{run_prefix}/{}", t.suffix())),
        })
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    pub fn get(&self, topic: Topic) -> &str {
        &self.names[topic as usize]
    }

    pub fn truth(&self) -> &str {
        self.get(Topic::Truth)
    }
    pub fn imu(&self) -> &str {
        self.get(Topic::Imu)
    }
    pub fn gps(&self) -> &str {
        self.get(Topic::Gps)
    }
    pub fn motor(&self) -> &str {
        self.get(Topic::Motor)
    }
    pub fn telemetry(&self) -> &str {
        self.get(Topic::Telemetry)
    }
    pub fn health(&self) -> &str {
        self.get(Topic::Health)
    }
    pub fn control(&self) -> &str {
        self.get(Topic::Control)
    }
    pub fn measured(&self) -> &str {
        self.get(Topic::Measured)
    }
    pub fn baro(&self) -> &str {
        self.get(Topic::Baro)
    }
    pub fn checkpoint(&self) -> &str {
        self.get(Topic::Checkpoint)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_prefix() {
        let n = ServiceNames::new("run_42-a").expect("valid");
        assert_eq!(n.truth(), "run_42-a/truth");
        assert_eq!(n.imu(), "run_42-a/imu");
        assert_eq!(n.gps(), "run_42-a/gps");
        assert_eq!(n.motor(), "run_42-a/motor");
        assert_eq!(n.telemetry(), "run_42-a/telemetry");
        assert_eq!(n.health(), "run_42-a/health");
        assert_eq!(n.control(), "run_42-a/control");
        assert_eq!(n.measured(), "run_42-a/measured");
        assert_eq!(n.baro(), "run_42-a/baro");
        assert_eq!(n.checkpoint(), "run_42-a/checkpoint");
        for t in Topic::ALL {
            assert!(n.get(t).ends_with(t.suffix()));
            assert!(iceoryx2::prelude::ServiceName::new(n.get(t)).is_ok());
        }
    }

    #[test]
    fn bad_prefixes_are_refused_with_a_reason() {
        assert_eq!(ServiceNames::new(""), Err(NameError::Empty));
        match ServiceNames::new("a/b") {
            Err(NameError::BadChar { ch, index, .. }) => assert_eq!((ch, index), ('/', 1)),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            ServiceNames::new("é"),
            Err(NameError::BadChar { .. })
        ));
        assert!(matches!(
            ServiceNames::new(" run"),
            Err(NameError::BadChar { index: 0, .. })
        ));
        let long = "x".repeat(MAX_PREFIX_LEN + 1);
        let e = ServiceNames::new(&long).expect_err("too long");
        assert!(matches!(e, NameError::TooLong { len: 65, .. }));
        assert!(e.to_string().contains("1..=64"), "{e}");
        assert!(ServiceNames::new(&"x".repeat(MAX_PREFIX_LEN)).is_ok());
    }
}
