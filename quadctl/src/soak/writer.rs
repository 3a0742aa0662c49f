//! Soak output, written so that an abnormal stop (even kill -9) leaves readable data: the
//! windows as JSON lines and a 10 Hz CSV, both flushed at every window, and `soak.json` /
//! `soak.md` rewritten atomically after every window.

use super::monitor::{SoakReport, WindowReport};
use crate::lockstep::Sample;
use crate::report::write_atomic;
use anyhow::{Context, Result};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

pub struct SoakWriter {
    dir: PathBuf,
    windows: File,
    csv: File,
    /// Rows of the window in progress: written in one piece at the window's end, so the file
    /// on disk always ends with a whole row.
    rows: Vec<u8>,
    /// Write one CSV row every this many samples.
    decimate: u64,
    seen: u64,
}

impl SoakWriter {
    pub fn create(dir: &Path, decimate: u64) -> Result<Self> {
        let open = |name: &str| {
            File::create(dir.join(name))
                .with_context(|| format!("cannot create {}", dir.join(name).display()))
        };
        let mut csv = open("soak_timeseries.csv")?;
        csv.write_all(
            b"t,x,y,z,yaw,ref_x,ref_y,ref_z,ref_psi,est_x,est_y,est_z,position_valid,failsafe_trigger,f1,f2,f3,f4\n",
        )?;
        Ok(Self {
            dir: dir.to_path_buf(),
            windows: open("soak_windows.jsonl")?,
            csv,
            rows: Vec::with_capacity(1 << 16),
            decimate: decimate.max(1),
            seen: 0,
        })
    }

    pub fn sample(&mut self, s: &Sample) -> Result<()> {
        self.seen += 1;
        if !(self.seen - 1).is_multiple_of(self.decimate) {
            return Ok(());
        }
        let st = &s.state;
        writeln!(
            self.rows,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.t,
            st[0],
            st[1],
            st[2],
            st[5],
            s.reference[0],
            s.reference[1],
            s.reference[2],
            s.reference[3],
            s.measured[0],
            s.measured[1],
            s.measured[2],
            s.position_valid as u8,
            s.failsafe_trigger as u8,
            s.forces[0],
            s.forces[1],
            s.forces[2],
            s.forces[3]
        )?;
        Ok(())
    }

    /// Appends the window, flushes everything, and rewrites the report.
    pub fn window(&mut self, w: &WindowReport, report: &SoakReport) -> Result<()> {
        self.csv.write_all(&self.rows)?;
        self.csv.sync_data()?;
        self.rows.clear();
        let mut line = serde_json::to_vec(w)?;
        line.push(b'\n');
        self.windows.write_all(&line)?;
        self.windows.sync_data()?;
        self.report(report)
    }

    /// As [`Self::window`] for a report of another shape (the real-time soak's): appends
    /// `line` to the windows, flushes, and rewrites `soak.json` / `soak.md`.
    pub fn window_as(
        &mut self,
        line: &impl serde::Serialize,
        json: &impl serde::Serialize,
        md: &str,
    ) -> Result<()> {
        self.csv.write_all(&self.rows)?;
        self.csv.sync_data()?;
        self.rows.clear();
        let mut l = serde_json::to_vec(line)?;
        l.push(b'\n');
        self.windows.write_all(&l)?;
        self.windows.sync_data()?;
        write_atomic(&self.dir, "soak.json", &serde_json::to_vec_pretty(json)?)?;
        write_atomic(&self.dir, "soak.md", md.as_bytes())?;
        Ok(())
    }

    pub fn report(&mut self, report: &SoakReport) -> Result<()> {
        write_atomic(&self.dir, "soak.json", &serde_json::to_vec_pretty(report)?)?;
        write_atomic(&self.dir, "soak.md", markdown(report).as_bytes())?;
        Ok(())
    }
}

/// A number, or "n/a" where it was not measured (a report is for people, not `Some(…)`).
pub fn or_na<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "n/a".to_string(), |v| v.to_string())
}

pub fn markdown(r: &SoakReport) -> String {
    let mut out = format!(
        "# Soak report: {} ({} mode, seed {})\n\n{} of {} s simulated in {:.1} s wall, {} cycles, {} windows, {}.\n\n",
        r.scenario,
        r.mode,
        r.seed,
        r.simulated_s,
        r.duration_s,
        r.wall_time_s,
        r.cycles,
        r.windows,
        if r.completed { "completed" } else { "IN PROGRESS or stopped early" }
    );
    out += "| | p50 | p99 | max |\n|---|---|---|---|\n";
    out += &format!(
        "| tracking \\|position − χ1\\| (m) | {:.4} | {:.4} | {:.4} |\n| estimation \\|p̂ − p\\| (m) | {:.4} | {:.4} | {:.4} |\n\n",
        r.tracking.p50, r.tracking.p99, r.tracking.max, r.estimation.p50, r.estimation.p99, r.estimation.max
    );
    out += &format!(
        "Yaw error max {:.4} rad. Non-finite samples: {}. Failsafe entries: {} ({} unexpected). Violations: {}.\n\n",
        r.yaw_max,
        r.non_finite_samples,
        r.failsafe_entries.len(),
        r.unexpected_failsafes,
        r.violations_total
    );
    if !r.outages.is_empty() {
        out += "| GPS outage | detected at | deadline | in time |\n|---|---|---|---|\n";
        for o in &r.outages {
            out += &format!(
                "| {}+{} s | {} | {:.3} | {} |\n",
                o.start,
                o.length,
                o.detected_at.map_or("never".into(), |t| format!("{t:.3}")),
                o.deadline,
                if o.detected_in_time { "yes" } else { "NO" }
            );
        }
        out += "\n";
    }
    if !r.faults.is_empty() {
        out += "| injected fault | expected | reacted at | in time |\n|---|---|---|---|\n";
        for f in &r.faults {
            out += &format!(
                "| {} | {} | {} | {} |\n",
                f.fault,
                f.expected,
                f.reacted_at.map_or("—".into(), |t| format!("{t:.3}")),
                if f.ok { "yes" } else { "NO" }
            );
        }
        out += "\n";
    }
    if !r.failsafe_entries.is_empty() {
        out += "| failsafe at (s) | expected | because |\n|---|---|---|\n";
        for e in r.failsafe_entries.iter().take(50) {
            out += &format!(
                "| {:.2} | {} | {} |\n",
                e.t,
                if e.expected { "yes" } else { "NO" },
                e.because
            );
        }
        out += "\n";
    }
    out += &format!(
        "RSS first/last window: {} / {} KiB (growth after warm-up {} KiB); open fds {} / {}.\n",
        or_na(r.rss_kib_first_window),
        or_na(r.rss_kib_last_window),
        or_na(r.rss_growth_kib_after_warmup),
        or_na(r.open_fds_first_window),
        or_na(r.open_fds_last_window)
    );
    for v in r.violations.iter().take(20) {
        out += &format!("- violation at {:.2} s: {} — {}\n", v.t, v.kind, v.detail);
    }
    out
}
