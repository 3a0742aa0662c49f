//! The `quadctl` binary on good and bad input: every bad scenario or flag is refused with a
//! message naming the field and the allowed range, exit code 2, no panic, and an existing
//! run's data is never deleted.

mod common;

use common::{quadctl, stderr};
use scenario::PAPER_TOML;
use std::path::Path;
use std::process::Command;

/// Runs `sim` on a scenario text and expects a refusal that mentions every `needles`.
fn refused(dir: &Path, text: &str, needles: &[&str]) {
    let path = dir.join("bad.toml");
    std::fs::write(&path, text).expect("write scenario");
    let out = dir.join("out");
    let o = quadctl(&[
        "sim",
        "--no-plots",
        "--scenario",
        path.to_str().expect("utf8 path"),
        "--out",
        out.to_str().expect("utf8 path"),
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "missing {n:?} in: {err}");
    }
}

fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "{from} not in the paper scenario");
    text.replacen(from, to, 1)
}

#[test]
fn missing_field_is_named() {
    let d = tempfile::tempdir().expect("tempdir");
    let text = replace_once(PAPER_TOML, "mass = 0.65      # kg\n", "");
    refused(d.path(), &text, &["missing field `mass`", "required"]);
}

#[test]
fn negative_mass_is_refused_with_range() {
    let d = tempfile::tempdir().expect("tempdir");
    let text = replace_once(PAPER_TOML, "mass = 0.65", "mass = -0.65");
    refused(
        d.path(),
        &text,
        &["vehicle.mass", "-0.65", "0 < vehicle.mass <= 1000"],
    );
}

#[test]
fn f_max_below_hover_share_is_refused() {
    let d = tempfile::tempdir().expect("tempdir");
    let text = replace_once(PAPER_TOML, "f_max = 5.0", "f_max = 1.5");
    refused(
        d.path(),
        &text,
        &["vehicle.f_max", "1.5", "= 1.5941 N < f_max"],
    );
}

#[test]
fn right_half_plane_pole_is_refused() {
    let d = tempfile::tempdir().expect("tempdir");
    let text = replace_once(
        PAPER_TOML,
        "yaw_poles = [-2.0, -2.0]",
        "yaw_poles = [-2.0, 2.0]",
    );
    refused(
        d.path(),
        &text,
        &[
            "controller.yaw_poles",
            "not in the open left half plane",
            "real part < 0",
        ],
    );
}

#[test]
fn unknown_key_is_refused() {
    let d = tempfile::tempdir().expect("tempdir");
    let text = replace_once(PAPER_TOML, "mu = 0.05", "mu = 0.05\nmuu = 0.05");
    refused(d.path(), &text, &["unknown field `muu`", "expected one of"]);
}

#[test]
fn malformed_toml_is_refused() {
    let d = tempfile::tempdir().expect("tempdir");
    refused(d.path(), "name = \"x\"\n[vehicle\n", &["TOML parse error"]);
}

#[test]
fn missing_scenario_file_is_refused() {
    let o = quadctl(&["sim", "--scenario", "/nonexistent/paper.toml", "--no-plots"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("cannot read scenario /nonexistent/paper.toml"));
}

#[test]
fn unknown_flag_is_refused() {
    let o = quadctl(&["sim", "--frobnicate"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--frobnicate"));
}

#[test]
fn unwritable_output_keeps_existing_data() {
    let d = tempfile::tempdir().expect("tempdir");
    // A regular file where the output directory should be: creation fails.
    let blocker = d.path().join("blocker");
    std::fs::write(&blocker, b"precious").expect("write");
    let out = blocker.join("run");
    let o = quadctl(&["sim", "--no-plots", "--out", out.to_str().expect("utf8")]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("cannot create output directory"));
    assert_eq!(std::fs::read(&blocker).expect("still there"), b"precious");
}

#[test]
fn failed_rerun_does_not_delete_previous_run() {
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("run");
    let out_s = out.to_str().expect("utf8");
    let o = quadctl(&["sim", "--no-plots", "--out", out_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = std::fs::read(out.join("summary.json")).expect("summary");
    let bad = d.path().join("bad.toml");
    std::fs::write(&bad, replace_once(PAPER_TOML, "mass = 0.65", "mass = -1")).expect("write");
    let o = quadctl(&[
        "sim",
        "--no-plots",
        "--scenario",
        bad.to_str().expect("utf8"),
        "--out",
        out_s,
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(
        std::fs::read(out.join("summary.json")).expect("kept"),
        before
    );
}

#[test]
fn sim_writes_summary_with_every_field() {
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("run");
    let o = quadctl(&["sim", "--no-plots", "--out", out.to_str().expect("utf8")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("adrc") && text.contains("fl"), "{text}");
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert!(v["wall_time_s"].as_f64().expect("wall time") > 0.0);
    for ctrl in ["adrc", "fl"] {
        for ch in ["x", "y", "z", "psi"] {
            for f in [
                "rms_error",
                "max_abs_error",
                "rms_error_raw",
                "max_abs_error_raw",
            ] {
                let x = v[ctrl][ch][f].as_f64().unwrap_or(f64::NAN);
                assert!(x.is_finite() && x >= 0.0, "{ctrl}.{ch}.{f} = {x}");
            }
        }
        for f in ["force_min", "force_max", "saturated_fraction"] {
            assert!(
                v[ctrl][f].as_f64().is_some_and(f64::is_finite),
                "{ctrl}.{f}"
            );
        }
    }
    let csv = std::fs::read_to_string(out.join("timeseries.csv")).expect("csv");
    let mut lines = csv.lines();
    let header = lines.next().expect("header");
    for col in [
        "t",
        "ref_x",
        "adrc_e_psi",
        "adrc_b_used_x",
        "adrc_b_true_x",
        "fl_zeta",
        "adrc_f4",
    ] {
        assert!(header.split(',').any(|c| c == col), "column {col}");
    }
    assert_eq!(lines.count(), 8001);
}

#[test]
fn sim_flies_every_listed_controller_and_refuses_bad_lists() {
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("three");
    let o = quadctl(&[
        "sim",
        "--no-plots",
        "--controllers",
        "adrc,fl,cascade,indi",
        "--out",
        out.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary"))
            .expect("json");
    for ctrl in ["adrc", "fl", "cascade", "indi"] {
        assert!(v[ctrl]["x"]["rms_error"].as_f64().is_some(), "{ctrl}: {v}");
    }
    let csv = std::fs::read_to_string(out.join("timeseries.csv")).expect("csv");
    let header = csv.lines().next().expect("header");
    for col in ["adrc_x", "fl_x", "cascade_x", "cascade_f4", "indi_x"] {
        assert!(header.split(',').any(|c| c == col), "column {col}");
    }
    // Only the listed one.
    let one = d.path().join("one");
    let o = quadctl(&[
        "sim",
        "--no-plots",
        "--controllers",
        "cascade",
        "--out",
        one.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(one.join("summary.json")).expect("summary"))
            .expect("json");
    assert!(v.get("cascade").is_some() && v.get("adrc").is_none(), "{v}");
    for (list, needle) in [("adrc,adrc", "listed twice"), ("adrc,pid", "pid")] {
        let o = quadctl(&[
            "sim",
            "--no-plots",
            "--controllers",
            list,
            "--out",
            d.path().join("bad").to_str().expect("utf8"),
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{list}: {err}");
        assert!(err.contains(needle) && !err.contains("panicked"), "{err}");
    }
}

#[test]
fn baselines_rewrites_only_its_tables_and_refuses_a_page_without_markers() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let d = tempfile::tempdir().expect("tempdir");
    let page = d.path().join("page.md");
    let before = "# Page\n\nprose\n\n<!-- quadctl baselines: begin -->\nold\n<!-- quadctl baselines: end -->\n\nmore prose\n";
    std::fs::write(&page, before).expect("write");
    let args = |doc: &Path| {
        vec![
            "baselines".to_string(),
            "--runs".into(),
            "3".into(),
            "--doc".into(),
            doc.display().to_string(),
            "--real-vehicle".into(),
            format!("{root}/scenarios/real-vehicle.toml"),
            "--campaign".into(),
            format!("{root}/campaigns/default.toml"),
            "--tuned-cascade".into(),
            format!("{root}/scenarios/paper-cascade-tuned.toml"),
        ]
    };
    let a = args(&page);
    let o = quadctl(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let after = std::fs::read_to_string(&page).expect("page");
    assert!(after.starts_with("# Page\n\nprose\n\n<!-- quadctl baselines: begin -->\n"));
    assert!(after.ends_with("<!-- quadctl baselines: end -->\n\nmore prose\n"));
    assert!(!after.contains("\nold\n"));
    for needle in [
        "| cascade |",
        "| indi |",
        "adrc, paper design",
        "indi, actuator model 30 ms",
        "(recommended)",
        "Loop margins at hover",
        "adrc, motor model 19 ms, ESO bandwidth × 1",
        "| cascade, tuned for this vehicle |",
    ] {
        assert!(after.contains(needle), "{needle} missing:\n{after}");
    }
    let bare = d.path().join("bare.md");
    std::fs::write(&bare, "no markers here\n").expect("write");
    let a = args(&bare);
    let o = quadctl(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("markers"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(&bare).expect("bare"),
        "no markers here\n"
    );
}

#[test]
fn margins_refuses_bad_options_by_name_and_prints_every_channel() {
    for (arg, field) in [
        ("--computation-delay-ms=500", "--computation-delay-ms = 500"),
        ("--points-per-decade=1", "--points-per-decade = 1"),
    ] {
        let o = quadctl(&["margins", arg]);
        assert_eq!(o.status.code(), Some(2), "{arg}: {}", stderr(&o));
        assert!(stderr(&o).contains(field), "{arg}: {}", stderr(&o));
    }
    let d = tempfile::tempdir().expect("tempdir");
    let csv = d.path().join("l.csv");
    let o = quadctl(&[
        "margins",
        "--controllers",
        "fl",
        "--no-sweep",
        "--points-per-decade",
        "4",
        "--responses",
        csv.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("| fl |") && out.contains("not flown"), "{out}");
    let text = std::fs::read_to_string(&csv).expect("responses");
    for c in ["thrust", "roll", "pitch", "yaw"] {
        assert!(text.contains(&format!("fl,{c},")), "{c} missing:\n{text}");
    }
}

#[test]
fn a_refused_value_is_named_once_and_readably() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let paper = std::fs::read_to_string(format!("{root}/scenarios/paper.toml")).expect("paper");
    let d = tempfile::tempdir().expect("tempdir");
    let bad = d.path().join("bad.toml");
    std::fs::write(&bad, paper.replace("iy = 0.0073", "iy = 1e300")).expect("write");
    let o = quadctl(&[
        "sim",
        "--no-plots",
        "--scenario",
        bad.to_str().expect("utf8"),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("vehicle.iy = 1e300: out of range"), "{e}");
    assert_eq!(
        e.matches("vehicle.iy").count(),
        2,
        "named once (and once in the range): {e}"
    );
    let o = quadctl(&["sim", "--no-plots", "--scenario", "/nonexistent/s.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(
        stderr(&o).matches("No such file").count(),
        1,
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_long_sim_shows_its_progress_on_stderr() {
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("run");
    // Shown from the start instead of after 3 s, so a one-second run shows it.
    let o = Command::new(env!("CARGO_BIN_EXE_quadctl"))
        .args(["sim", "--no-plots", "--out", out.to_str().expect("utf8")])
        .env("QUADCTL_PROGRESS_QUIET_S", "0")
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("sim adrc: ") && e.contains("s simulated), "),
        "no progress line: {e}"
    );
    // By default a run this short says nothing on stderr.
    let o = quadctl(&["sim", "--no-plots", "--out", out.to_str().expect("utf8")]);
    assert!(o.status.success());
    assert_eq!(stderr(&o), "", "a quick run is quiet");
}

/// Every scenario and campaign spec the repository ships loads (the fault schedules in
/// `scenarios/faults-*.toml` are not scenarios).
#[test]
fn every_shipped_scenario_and_campaign_spec_loads() {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let mut n = 0;
    for (dir, campaign) in [("scenarios", false), ("campaigns", true)] {
        for e in std::fs::read_dir(root.join(dir)).expect("dir").flatten() {
            let p = e.path();
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if !name.ends_with(".toml") || name.starts_with("faults-") {
                continue;
            }
            if campaign {
                quadctl::campaign::spec::Campaign::load(&p)
                    .unwrap_or_else(|e| panic!("{}: {e:#}", p.display()));
            } else {
                scenario::Scenario::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            }
            n += 1;
        }
    }
    assert!(n >= 5, "{n} files");
}

#[test]
fn closed_stdout_does_not_panic() {
    use std::io::Read;
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("run");
    let mut child = Command::new(env!("CARGO_BIN_EXE_quadctl"))
        .args(["sim", "--no-plots", "--out", out.to_str().expect("utf8")])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    // Like `quadctl sim | head -c 1`: read one byte, then go away.
    let mut one = [0u8; 1];
    let mut stdout = child.stdout.take().expect("stdout");
    let _ = stdout.read(&mut one);
    drop(stdout);
    let o = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.join("summary.json").exists());
}

#[test]
fn compare_runs_refuses_missing_runs_and_bad_settling() {
    let o = quadctl(&["compare-runs", "/nonexistent/rt", "/nonexistent/ls"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("/nonexistent/rt/timeseries.csv"),
        "{}",
        stderr(&o)
    );
    let d = tempfile::tempdir().expect("tempdir");
    let o = quadctl(&[
        "compare-runs",
        &d.path().display().to_string(),
        &d.path().display().to_string(),
        "--settle=-1",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("--settle -1: allowed 0..=60 s"),
        "{}",
        stderr(&o)
    );
}

/// A split run's flags are checked before anything starts: the value, the flag, what is
/// allowed; the controller side does not choose what the plant side hosts.
#[test]
fn bad_split_run_flags_are_refused_before_anything_starts() {
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("out");
    let out = out.to_str().expect("utf8");
    let empty_creds = d.path().join("creds");
    let empty_creds = empty_creds.to_str().expect("utf8");
    for (args, needles) in [
        (
            vec!["--role", "plant"],
            vec!["--role plant", "--listen or --connect"],
        ),
        (
            vec!["--role", "plant", "--listen", "tcp/0.0.0.0"],
            vec!["--listen", "tcp/0.0.0.0"],
        ),
        (
            vec!["--role", "controller", "--connect", "udp/127.0.0.1:99999"],
            vec!["--connect", "99999"],
        ),
        (
            vec![
                "--role",
                "controller",
                "--connect",
                "udp/127.0.0.1:7447",
                "--imu-grace-us",
                "1000000",
            ],
            vec!["--imu-grace-us", "1000000", "0..1000000"],
        ),
        (
            vec![
                "--role",
                "controller",
                "--connect",
                "tcp/127.0.0.1:7447",
                "--duration",
                "5",
            ],
            vec!["--duration", "plant side"],
        ),
        (
            vec![
                "--role",
                "plant",
                "--listen",
                "tcp/127.0.0.1:7447",
                "--vehicle",
                "a/b",
            ],
            vec!["--vehicle", "a/b"],
        ),
        (
            vec![
                "--role",
                "plant",
                "--listen",
                "tcp/127.0.0.1:7447",
                "--join-timeout",
                "0",
            ],
            vec!["--join-timeout", "allowed"],
        ),
        (
            vec![
                "--role",
                "plant",
                "--listen",
                "tls/0.0.0.0:7447",
                "--listen",
                "udp/0.0.0.0:7448",
            ],
            vec!["every endpoint is tls/ or quic/, or none"],
        ),
        (
            vec![
                "--role",
                "plant",
                "--listen",
                "udp/0.0.0.0:7447",
                "--credentials",
                "/nonexistent",
            ],
            vec!["--credentials", "only with tls/"],
        ),
        (
            vec![
                "--role",
                "controller",
                "--connect",
                "tls/127.0.0.1:7447",
                "--credentials",
                empty_creds,
            ],
            vec!["ca.pem is missing", "controller.key", "docs/hil.md"],
        ),
    ] {
        let mut a = vec!["run", "--out", out];
        a.extend(args.iter().copied());
        let o = quadctl(&a);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        for n in needles {
            assert!(err.contains(n), "{args:?}: missing {n:?} in: {err}");
        }
        assert!(
            !Path::new(out).join("proc").exists(),
            "{args:?}: nothing started"
        );
    }
    // The endpoint flags mean nothing without a role.
    let o = quadctl(&["run", "--out", out, "--listen", "tcp/127.0.0.1:7447"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--role"), "{}", stderr(&o));
}
