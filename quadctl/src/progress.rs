//! Progress of a long command on stderr: nothing for the first seconds (a quick run prints no
//! noise), then a line at most every few seconds with the share done and an estimate of the time
//! left, so a run that takes minutes is never silent.

use std::io::Write as _;
use std::time::{Duration, Instant};

/// Silent this long after the start (`QUADCTL_PROGRESS_QUIET_S` overrides it: 0 shows the
/// first line at once, which is how the tests see it on runs that take a second).
const QUIET: Duration = Duration::from_secs(3);
const QUIET_ENV: &str = "QUADCTL_PROGRESS_QUIET_S";
/// At most one line per this long.
const EVERY: Duration = Duration::from_secs(5);

pub struct Progress {
    what: String,
    started: Instant,
    quiet: Duration,
    last: Option<Instant>,
}

impl Progress {
    pub fn new(what: impl Into<String>) -> Self {
        let quiet = std::env::var(QUIET_ENV)
            .ok()
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|s| s.is_finite() && *s >= 0.0)
            .map_or(QUIET, Duration::from_secs_f64);
        Self {
            what: what.into(),
            started: Instant::now(),
            quiet,
            last: None,
        }
    }

    /// `done` of `total` (any unit, `unit` names it).
    pub fn update(&mut self, done: f64, total: f64, unit: &str) {
        let now = Instant::now();
        let elapsed = now - self.started;
        if elapsed < self.quiet || self.last.is_some_and(|l| now - l < EVERY) || total <= 0.0 {
            return;
        }
        self.last = Some(now);
        let _ = writeln!(
            std::io::stderr().lock(),
            "{}",
            line(&self.what, done, total, unit, elapsed)
        );
    }
}

/// "what: 45 % (36 / 80 s), about 12 s left".
fn line(what: &str, done: f64, total: f64, unit: &str, elapsed: Duration) -> String {
    let share = (done / total).clamp(0.0, 1.0);
    let left = if share > 0.0 {
        let s = elapsed.as_secs_f64() * (1.0 - share) / share;
        format!("about {} left", human(s))
    } else {
        "no estimate yet".to_string()
    };
    format!(
        "{what}: {:.0} % ({done:.0} / {total:.0}{unit}), {left}",
        100.0 * share
    )
}

fn human(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_gives_the_share_and_the_time_left() {
        let l = line("sim adrc", 20.0, 80.0, " s", Duration::from_secs(10));
        assert_eq!(l, "sim adrc: 25 % (20 / 80 s), about 30 s left");
        let l = line("x", 0.0, 10.0, "", Duration::from_secs(10));
        assert!(l.ends_with("no estimate yet"), "{l}");
        assert_eq!(human(7200.0 * 3.0), "6.0 h");
        assert_eq!(human(600.0), "10 min");
    }
}
