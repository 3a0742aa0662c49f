//! `quadctl soak --lockstep`: the issue's 2 h acceptance soak, every GPS fault kind with its
//! expected reaction, bad input, and readable data after kill -9.

mod common;

use common::{quadctl, soak_report as report, stderr};
use serde_json::Value;
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn two_hour_lockstep_soak_with_bad_gps() {
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    let o = quadctl(&[
        "soak",
        "--lockstep",
        "--duration",
        "2h",
        "--seed",
        "7",
        "--gps-jitter-ms",
        "30",
        "--gps-dropout",
        "0.02",
        "--gps-outage",
        "1000+5",
        "--gps-outage",
        "3600+5",
        "--gps-outage",
        "6500+5",
        "--out",
        out.to_str().expect("utf8"),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let r = report(&out);
    assert_eq!(r["completed"], true);
    assert_eq!(r["cycles"], 720_001);
    // The controller process's own cycle (position hold, failsafe, recovery) is flown.
    assert_eq!(r["mode"], "lockstep-task");
    assert_eq!(r["unexpected_failsafes"], 0, "{}", r["failsafe_entries"]);
    assert_eq!(r["non_finite_samples"], 0);
    assert_eq!(r["violations_total"], 0, "{}", r["violations"]);
    let outages = r["outages"].as_array().expect("outages");
    assert_eq!(outages.len(), 3);
    for o in outages {
        assert_eq!(o["detected_in_time"], true, "{o}");
    }
    let max = r["tracking"]["max"].as_f64().expect("max");
    assert!(max < 1.0, "tracking max {max}");
    eprintln!(
        "2 h soak: tracking p99 {} max {} m, estimation p99 {} max {} m, RSS growth {} KiB, wall {} s",
        r["tracking"]["p99"], max, r["estimation"]["p99"], r["estimation"]["max"],
        r["rss_growth_kib_after_warmup"], r["wall_time_s"]
    );
    // One window per 10 s, each a JSON line.
    let lines = std::fs::read_to_string(out.join("soak_windows.jsonl")).expect("windows");
    assert_eq!(lines.lines().count(), 721);
    // The human report states numbers, not Rust's Option rendering.
    let md = std::fs::read_to_string(out.join("soak.md")).expect("soak.md");
    assert!(md.contains("RSS first/last window: "), "{md}");
    assert!(!md.contains("Some("), "{md}");
}

#[test]
fn every_gps_fault_kind_gets_its_reaction() {
    let d = tempfile::tempdir().expect("tempdir");
    let faults = d.path().join("faults.toml");
    std::fs::write(
        &faults,
        r#"
[[faults]]
t = 50.0
target = "gps"
kind = "stuck"
duration = 5.0
[[faults]]
t = 100.0
target = "gps"
kind = "garbage"
duration = 5.0
[[faults]]
t = 150.0
target = "gps"
kind = "wrong"
duration = 5.0
value = 20.0
[[faults]]
t = 200.0
target = "gps"
kind = "delayed"
duration = 5.0
value = 0.1
[[faults]]
t = 250.0
target = "gps"
kind = "delayed"
duration = 5.0
value = 1.0
[[faults]]
t = 300.0
target = "gps"
kind = "intermittent"
duration = 10.0
value = 0.3
"#,
    )
    .expect("write");
    let out = d.path().join("soak");
    let o = quadctl(&[
        "soak",
        "--lockstep",
        "--duration",
        "340",
        "--gps-dropout",
        "0",
        "--faults",
        faults.to_str().expect("utf8"),
        "--out",
        out.to_str().expect("utf8"),
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}\n{}",
        stderr(&o),
        String::from_utf8_lossy(&o.stdout)
    );
    let r = report(&out);
    let outcomes = r["faults"].as_array().expect("faults");
    assert_eq!(outcomes.len(), 6);
    for f in outcomes {
        assert_eq!(f["ok"], true, "{f}");
    }
    // Stuck, garbage, wrong and the long delay must trip the failsafe; the short delay must not.
    for i in [0, 1, 2, 4] {
        assert!(outcomes[i]["reacted_at"].is_number(), "{}", outcomes[i]);
    }
    assert!(outcomes[3]["reacted_at"].is_null(), "{}", outcomes[3]);
    assert_eq!(r["unexpected_failsafes"], 0);
}

/// IMU faults: the direct composition raises the failsafe trigger in time but flies no
/// failsafe, so a 2 s NaN IMU loses the vehicle: the soak must say so (exit 1, a `diverged`
/// violation), not report a clean stop. The task-driven mode enters the failsafe within
/// 3 periods for every IMU kind (`quadctl/tests/lockstep_task.rs`).
#[test]
fn imu_faults_react_in_time_and_a_lost_vehicle_fails_the_soak() {
    let d = tempfile::tempdir().expect("tempdir");
    // 2 s without IMU: the failsafe reacts in time. 10 s: no attitude information for longer
    // than the vehicle stays upright (blind flight on the last trim), the vehicle is lost, and
    // the soak says so: exit 1, not completed, a `diverged` violation.
    for seconds in [2.0, 10.0] {
        let faults = d.path().join(format!("faults-{seconds}.toml"));
        std::fs::write(
            &faults,
            format!(
                "[[faults]]\nt = 30.0\ntarget = \"imu\"\nkind = \"nan\"\nduration = {seconds:?}\n"
            ),
        )
        .expect("write");
        let out = d.path().join(format!("soak-{seconds}"));
        let args = vec![
            "soak",
            "--lockstep",
            "--duration",
            "60",
            "--gps-dropout",
            "0",
            "--faults",
            faults.to_str().expect("utf8"),
            "--out",
            out.to_str().expect("utf8"),
        ];
        let o = quadctl(&args);
        let r = report(&out);
        assert_eq!(r["mode"], "lockstep-task");
        let f = &r["faults"][0];
        assert_eq!(f["ok"], true, "{seconds} s: {f}");
        // In time: at the latest 3 control periods (100 Hz) after the fault start.
        let reacted = f["reacted_at"].as_f64().expect("reacted");
        let deadline = f["deadline"].as_f64().expect("deadline");
        assert!(deadline - 30.0 <= 0.03 + 1e-6, "{f}");
        assert!(reacted >= 30.0 && reacted <= deadline, "{seconds} s: {f}");
        if seconds > 5.0 {
            assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
            assert_eq!(r["completed"], false);
            let v = r["violations"].as_array().expect("violations");
            assert!(v.iter().any(|v| v["kind"] == "diverged"), "{v:?}");
        }
    }
}

#[test]
fn bad_input_is_refused_with_exit_2_and_keeps_existing_data() {
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    let out_s = out.to_str().expect("utf8");
    // An earlier run's report.
    std::fs::create_dir_all(&out).expect("mkdir");
    std::fs::write(out.join("soak.json"), b"{\"earlier\": true}").expect("write");
    let bad_toml = d.path().join("bad.toml");
    std::fs::write(&bad_toml, "[[faults]\nt = 1").expect("write");
    let wrong_kind = d.path().join("kind.toml");
    std::fs::write(
        &wrong_kind,
        "[[faults]]\nt = 1.0\ntarget = \"imu\"\nkind = \"wrong\"\nduration = 1.0\n",
    )
    .expect("write");
    let process = d.path().join("kill.toml");
    std::fs::write(
        &process,
        "[[faults]]\nt = 1.0\ntarget = \"sensors\"\nkind = \"kill\"\n",
    )
    .expect("write");
    let late = d.path().join("late.toml");
    std::fs::write(
        &late,
        "[[faults]]\nt = 15.0\ntarget = \"gps\"\nkind = \"stuck\"\nduration = 10.0\n",
    )
    .expect("write");
    let blocker = d.path().join("file");
    std::fs::write(&blocker, b"x").expect("write");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--frobnicate"], "--frobnicate"),
        (vec!["--duration=-5m"], "positive number"),
        (vec!["--duration", "0s"], "positive number"),
        (vec!["--gps-dropout", "1.5"], "--gps-dropout = 1.5"),
        (vec!["--gps-jitter-ms", "500"], "--gps-jitter-ms = 500"),
        (vec!["--gps-outage", "10"], "START+LEN"),
        (
            vec!["--duration", "60", "--gps-outage", "50+20"],
            "ends after the soak",
        ),
        (
            vec!["--faults", late.to_str().expect("utf8")],
            "faults[0] = gps stuck at 15 s for 10 s: ends after the soak",
        ),
        (
            vec!["--faults", "/nonexistent/faults.toml"],
            "cannot read fault schedule",
        ),
        (
            vec!["--faults", bad_toml.to_str().expect("utf8")],
            "is not valid",
        ),
        (
            vec!["--faults", wrong_kind.to_str().expect("utf8")],
            "faults[0].target",
        ),
        (
            vec!["--faults", process.to_str().expect("utf8")],
            "needs the real-time soak",
        ),
        (vec!["--direct"], "unexpected argument '--direct'"),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["soak", "--lockstep", "--out", out_s];
        if !extra.iter().any(|a| a.starts_with("--duration")) {
            args.extend(["--duration", "20"]);
        }
        args.extend(extra.iter());
        let o = quadctl(&args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(
            err.contains(needle),
            "{extra:?}: missing {needle:?} in {err}"
        );
        assert_eq!(
            std::fs::read(out.join("soak.json")).expect("kept"),
            b"{\"earlier\": true}"
        );
    }
    let o = quadctl(&[
        "soak",
        "--lockstep",
        "--duration",
        "20",
        "--out",
        blocker.join("x").to_str().expect("utf8"),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("cannot create output directory"));
}

#[test]
fn data_survives_kill_9_of_quadctl() {
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    let mut child = Command::new(env!("CARGO_BIN_EXE_quadctl"))
        .args([
            "soak",
            "--lockstep",
            "--duration",
            "24h",
            "--out",
            out.to_str().expect("utf8"),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    let windows = out.join("soak_windows.jsonl");
    let started = Instant::now();
    // Wait for a few completed windows (bounded: this is simulated time, seconds of wall).
    while std::fs::read_to_string(&windows).map_or(0, |t| t.lines().count()) < 5 {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no windows written"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("kill -9");
    child.wait().expect("reaped");
    let r = report(&out);
    assert_eq!(r["completed"], false);
    // The kill may land between a window's line and the report rewrite that follows it.
    let n = r["windows"].as_u64().expect("windows");
    assert!(n >= 4, "{n} windows in soak.json");
    let text = std::fs::read_to_string(&windows).expect("windows");
    for line in text.lines() {
        let _: Value = serde_json::from_str(line).expect("every window line parses");
    }
    assert!(text.lines().count() as u64 >= n);
    let csv = std::fs::read_to_string(out.join("soak_timeseries.csv")).expect("csv");
    let fields = csv.lines().next().expect("header").split(',').count();
    for (i, l) in csv.lines().enumerate() {
        assert_eq!(l.split(',').count(), fields, "row {i} is cut: {l}");
    }
    assert!(csv.ends_with('\n'));
}
