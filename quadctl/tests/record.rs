//! The flight record degrades, never the flight: a record directory on a tiny tmpfs fills
//! mid-run, and the run still completes with every report, the record says where it was cut,
//! and what it holds still replays bit for bit.
//!
//! Root only (it mounts a tmpfs; CI runs as root). Nothing here asserts a timing.

mod common;

use common::{json, run, serial, short_scenario, text};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A tmpfs of `size` mounted on `dir` for the guard's life.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Option<Self> {
        std::fs::create_dir_all(dir).expect("mount point");
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .output()
            .expect("mount runs");
        o.status.success().then(|| Self(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_record_disk_that_fills_mid_run_cuts_the_record_not_the_flight() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: mounting a tmpfs needs root (CI runs as root)");
        return;
    }
    let _g = serial();
    let d = tempfile::tempdir().expect("tempdir");
    // 1 MiB: the record of a paper run grows by about 0.4 MB/s, so it fills within seconds.
    let disk = Tmpfs::mount(&d.path().join("rec"), "1m").expect("mount a tmpfs (root)");
    let out = d.path().join("rt");
    let o = run(&[
        "run".into(),
        "--scenario".into(),
        short_scenario(d.path(), 20.0).display().to_string(),
        "--sensors".into(),
        "paper".into(),
        "--out".into(),
        out.display().to_string(),
        "--record-dir".into(),
        disk.0.display().to_string(),
        "--ipc-base".into(),
        d.path().join("ipc").display().to_string(),
    ]);
    assert!(o.status.success(), "the run completes: {}", text(&o));

    // The record: cut, with the loss counted per channel.
    let rec = json(&out.join("record.json"));
    assert_eq!(rec["complete"], false, "{rec:#}");
    let err = rec["error"].as_str().unwrap_or("");
    assert!(
        err.contains("No space") || err.contains("space"),
        "the cut names the full disk: {rec:#}"
    );
    let lost: u64 = rec["channels"]
        .as_object()
        .expect("channels")
        .values()
        .map(|c| c["dropped_write_failed"].as_u64().unwrap_or(0))
        .sum();
    assert!(lost > 0, "{rec:#}");

    // The flight: every report written, the whole duration flown, no failsafe, on track.
    let summary = json(&out.join("summary.json"));
    let samples = summary["adrc"]["samples"].as_u64().expect("samples");
    assert!(samples >= 1900, "20 s at 100 Hz: {summary:#}");
    assert_eq!(summary["adrc"]["diverged"], false, "{summary:#}");
    for axis in ["x", "y", "z"] {
        let e = summary["adrc"][axis]["max_abs_error"]
            .as_f64()
            .expect("error");
        assert!(e < 0.5, "{axis}: {e} m: {summary:#}");
    }
    for f in ["timing.json", "timeseries.csv", "truth.csv", "run.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let timing = std::fs::read_to_string(out.join("timing.json")).expect("timing");
    assert!(timing.contains("\"failsafe_entries\": 0"), "no failsafe");

    // What the record holds replays bit for bit up to its cut.
    let rp = d.path().join("replay.json");
    let o = run(&[
        "replay".into(),
        out.display().to_string(),
        "--report".into(),
        rp.display().to_string(),
    ]);
    let r = json(&rp);
    assert_eq!(r["cycles_diverged"], 0, "{}\n{r:#}", text(&o));
    assert!(r["cycles_replayed"].as_u64().unwrap_or(0) > 100, "{r:#}");
    assert!(r["record_cut"].is_string(), "the cut is reported: {r:#}");
    assert_eq!(r["verdict"], "incomplete", "{r:#}");
    assert!(!o.status.success(), "an incomplete replay is not a pass");
}
