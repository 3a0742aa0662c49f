//! `quadctl campaign`: determinism across thread counts and shards, a run redone alone equals
//! `quadctl sim`, and bad specs are refused by name.

mod common;

use common::{quadctl, text};
use std::path::Path;

/// A short campaign on the paper scenario: 10 s missions, truth sensors, drawn motor lags and
/// mass, moderate turbulence through drag.
fn spec(dir: &Path, runs: u64) -> std::path::PathBuf {
    let base = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
    let text = format!(
        r#"name = "test"
base = "{base}"
controllers = ["adrc", "fl"]
seed = 7
runs = {runs}
[success]
max_error_m = 1.0
[[parameters]]
key = "duration_s"
dist = "fixed"
value = 10.0
[[parameters]]
key = "motors.tau_up_s"
dist = "uniform"
low = 0.01
high = 0.03
[[parameters]]
key = "motors.tau_down_s"
dist = "log-uniform"
low = 0.02
high = 0.06
[[parameters]]
key = "truth.mass"
dist = "normal"
mean = 1.0
std = 0.05
relative_to = "vehicle.mass"
[[parameters]]
key = "aero.drag"
dist = "fixed"
value = [0.1, 0.1, 0.1]
[[parameters]]
key = "aero.turbulence.severity"
dist = "choice"
values = ["light", "moderate"]
"#
    );
    let p = dir.join("spec.toml");
    std::fs::write(&p, text).expect("spec");
    p
}

fn campaign(args: &[&str]) -> std::process::Output {
    let mut a = vec!["campaign"];
    a.extend_from_slice(args);
    quadctl(&a)
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn runs_csv_is_the_same_bytes_for_any_thread_count_and_any_sharding() {
    let d = tempfile::tempdir().expect("tempdir");
    let s = spec(d.path(), 6);
    let s = s.to_str().expect("utf-8");
    let out = |name: &str| d.path().join(name);
    for (name, threads) in [("t1", "1"), ("t2", "2")] {
        let o = campaign(&[
            "--spec",
            s,
            "--threads",
            threads,
            "--out",
            out(name).to_str().expect("utf-8"),
        ]);
        assert!(o.status.success(), "{}", text(&o));
    }
    let one = read(&out("t1").join("runs.csv"));
    assert_eq!(one, read(&out("t2").join("runs.csv")));
    // 6 runs × 2 controllers + the header.
    assert_eq!(String::from_utf8_lossy(&one).lines().count(), 13);
    for k in 1..=3 {
        let shard = format!("{k}/3");
        let o = campaign(&[
            "--spec",
            s,
            "--shard",
            &shard,
            "--threads",
            "2",
            "--out",
            out(&format!("s{k}")).to_str().expect("utf-8"),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        // A shard holds its slice only: runs k−1 and k+2.
        assert_eq!(
            String::from_utf8_lossy(&read(&out(&format!("s{k}")).join("runs.csv")))
                .lines()
                .count(),
            5
        );
    }
    let merged = out("merged");
    let o = campaign(&[
        "merge",
        out("s2").to_str().expect("utf-8"),
        out("s1").to_str().expect("utf-8"),
        out("s3").to_str().expect("utf-8"),
        "--out",
        merged.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    for f in ["runs.csv", "campaign.json", "campaign.md"] {
        assert_eq!(read(&merged.join(f)), read(&out("t1").join(f)), "{f}");
    }
    // A shard missing is refused, naming the problem.
    let o = campaign(&[
        "merge",
        out("s1").to_str().expect("utf-8"),
        out("s3").to_str().expect("utf-8"),
        "--out",
        out("bad").to_str().expect("utf-8"),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("missing"), "{}", text(&o));
}

#[test]
fn a_run_redone_alone_equals_quadctl_sim_and_its_row() {
    let d = tempfile::tempdir().expect("tempdir");
    // No realism sections at all: the base scenario with the run's seed.
    let base = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
    let s = d.path().join("plain.toml");
    std::fs::write(
        &s,
        format!("name = \"plain\"\nbase = \"{base}\"\ncontrollers = [\"adrc\", \"fl\"]\nseed = 3\nruns = 1\n[success]\nmax_error_m = 1.0\n"),
    )
    .expect("spec");
    let c = d.path().join("c");
    let o = campaign(&[
        "--spec",
        s.to_str().expect("utf-8"),
        "--out",
        c.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let csv = String::from_utf8(read(&c.join("runs.csv"))).expect("utf-8");
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    let seed = rows[0][2];
    let r = d.path().join("rerun");
    let o = campaign(&[
        "--rerun",
        c.to_str().expect("utf-8"),
        "--index",
        "0",
        "--no-plots",
        "--out",
        r.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let sim = d.path().join("sim");
    let o = quadctl(&[
        "sim",
        "--seed",
        seed,
        "--no-plots",
        "--out",
        sim.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let o = quadctl(&[
        "compare-summaries",
        sim.join("summary.json").to_str().expect("utf-8"),
        r.join("summary.json").to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "rerun differs from sim: {}", text(&o));
    assert_eq!(
        read(&sim.join("timeseries.csv")),
        read(&r.join("timeseries.csv"))
    );
    // The campaign's row carries the sim's numbers exactly.
    let summary: serde_json::Value =
        serde_json::from_slice(&read(&sim.join("summary.json"))).expect("json");
    for row in &rows {
        let c = &summary[row[1]];
        let max = ["x", "y", "z"]
            .iter()
            .map(|a| c[a]["max_abs_error"].as_f64().expect("number"))
            .fold(0.0, f64::max);
        let col: f64 = row[6].parse().expect("max_error_m");
        assert_eq!(col, max, "{row:?}");
    }
}

#[test]
fn bad_specs_exit_2_naming_the_field() {
    let d = tempfile::tempdir().expect("tempdir");
    let base = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
    let head = format!("name = \"bad\"\nbase = \"{base}\"\ncontrollers = [\"adrc\"]\nseed = 1\n[success]\nmax_error_m = 1.0\n");
    let cases = [
        ("[[parameters]]\nkey = \"truth.mass\"\ndist = \"beta\"\nlow = 1\nhigh = 2\n", vec![], "dist = \"beta\" is not a distribution"),
        ("[[parameters]]\nkey = \"truth.mass\"\ndist = \"normal\"\nmean = 1\nstd = -0.1\n", vec![], "parameters[0].std"),
        (
            "[[parameters]]\nkey = \"motors.tau_up_s\"\ndist = \"fixed\"\nvalue = -0.01\n[[parameters]]\nkey = \"motors.tau_down_s\"\ndist = \"fixed\"\nvalue = 0.02\n",
            vec![],
            "motors.tau_up_s = -0.01",
        ),
        ("", vec!["--runs", "0"], "--runs = 0"),
        ("[[parameters]]\nkey = \"truth.mass\"\ndist = \"uniform\"\nlow = 1\nhigh = 2\nstd = 1\n", vec![], "`std` is not a field"),
        ("[[parameters]]\nkey = \"motors.tau\"\ndist = \"fixed\"\nvalue = 0.01\n", vec![], "tau"),
        ("bogus = 1\n", vec![], "bogus"),
        ("[[parameters]]\nkey = \"truth.mass\"\ndist = \"uniform\"\nlow = 1\nhigh = inf\n", vec![], "must be finite"),
        (
            "[[parameters]]\nkey = \"aero.turbulence.severity\"\ndist = \"choice\"\nvalues = [\"light\", \"extreme\"]\n",
            vec![],
            "parameters[0].values[1] = \"extreme\" (aero.turbulence.severity)",
        ),
        ("", vec!["--runs", "4", "--shard", "5/8"], "would be empty"),
    ];
    for (i, (extra, flags, needle)) in cases.iter().enumerate() {
        let p = d.path().join(format!("bad{i}.toml"));
        std::fs::write(&p, format!("{head}{extra}")).expect("spec");
        let out = d.path().join(format!("out{i}"));
        let mut a = vec![
            "--spec",
            p.to_str().expect("utf-8"),
            "--out",
            out.to_str().expect("utf-8"),
        ];
        a.extend(flags.iter());
        let o = campaign(&a);
        assert_eq!(o.status.code(), Some(2), "{needle}: {}", text(&o));
        assert!(text(&o).contains(needle), "{needle}: {}", text(&o));
        assert!(!text(&o).contains("panicked"), "{}", text(&o));
    }
    // An unknown controller, and one listed twice.
    for (list, needle) in [
        ("[\"pid\"]", "`pid` is not a controller"),
        ("[\"adrc\", \"adrc\"]", "listed twice"),
    ] {
        let p = d.path().join("ctl.toml");
        std::fs::write(&p, head.replace("[\"adrc\"]", list)).expect("spec");
        let o = campaign(&[
            "--spec",
            p.to_str().expect("utf-8"),
            "--out",
            d.path().join("o").to_str().expect("utf-8"),
        ]);
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(text(&o).contains(needle), "{needle}: {}", text(&o));
    }
}
