//! What a `quad-bench` child reports to its parent: one JSON line on stdout at the end,
//! prefixed by [`RESULT_PREFIX`]; a readiness line prefixed by [`READY_PREFIX`] where the
//! parent must wait for set-up.

use rt_runtime::RtStatus;
use serde::{Deserialize, Serialize};

pub const READY_PREFIX: &str = "QB-READY ";
pub const RESULT_PREFIX: &str = "QB-RESULT ";

/// What the OS granted a child's measuring thread (a serde copy of `rt_runtime::RtStatus`).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RtGrant {
    pub sched_fifo: bool,
    pub priority: Option<u8>,
    pub memory_locked: bool,
    pub pinned_cpu: Option<usize>,
    /// Nice value set for a SCHED_OTHER thread (busy-poll), if any.
    #[serde(default)]
    pub nice: Option<i32>,
    pub warnings: Vec<String>,
}

impl From<&RtStatus> for RtGrant {
    fn from(s: &RtStatus) -> Self {
        Self {
            sched_fifo: s.sched_fifo,
            priority: s.priority,
            memory_locked: s.memory_locked,
            pinned_cpu: s.pinned_cpu,
            nice: None,
            warnings: s.warnings.clone(),
        }
    }
}

impl RtGrant {
    /// "SCHED_FIFO 80, cpu 1, mlocked" style.
    pub fn describe(&self) -> String {
        let mut s = match (self.sched_fifo, self.priority) {
            (true, Some(p)) => format!("SCHED_FIFO {p}"),
            _ => match self.nice {
                Some(n) => format!("SCHED_OTHER nice {n}"),
                None => "SCHED_OTHER".to_string(),
            },
        };
        if let Some(c) = self.pinned_cpu {
            s.push_str(&format!(", cpu {c}"));
        }
        if self.memory_locked {
            s.push_str(", mlocked");
        }
        s
    }
}

/// Formats a result line.
pub fn result_line<T: Serialize>(value: &T) -> Result<String, serde_json::Error> {
    Ok(format!("{RESULT_PREFIX}{}", serde_json::to_string(value)?))
}

/// Finds and parses the result line in a child's stdout.
pub fn parse_result<T: for<'de> Deserialize<'de>>(stdout: &str) -> Result<T, String> {
    let line = stdout
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix(RESULT_PREFIX))
        .ok_or_else(|| "the child printed no result line".to_string())?;
    serde_json::from_str(line).map_err(|e| format!("unreadable result line: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn result_round_trip() {
        let g = RtGrant {
            sched_fifo: true,
            priority: Some(80),
            memory_locked: true,
            pinned_cpu: Some(1),
            nice: None,
            warnings: vec![],
        };
        let out = format!("noise\n{}\n", result_line(&g).expect("line"));
        assert_eq!(parse_result::<RtGrant>(&out), Ok(g.clone()));
        assert_eq!(g.describe(), "SCHED_FIFO 80, cpu 1, mlocked");
        assert!(parse_result::<RtGrant>("nothing").is_err());
        assert!(parse_result::<RtGrant>("QB-RESULT {").is_err());
    }
}
