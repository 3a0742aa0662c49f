//! Helpers the `quadctl` integration tests share: running the binary, reading its outputs, the
//! short scenarios and the lock that keeps real-time runs from sharing the two CPUs.
#![allow(dead_code)] // each test file uses its own subset

pub mod netns;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;

/// Real-time runs in one test binary take turns: two at once would share the CPUs and the
/// SCHED_FIFO priorities.
static SERIAL: Mutex<()> = Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// The `quadctl` binary, its siblings (which `quadctl run` starts) checked to be there.
pub fn quadctl_bin() -> PathBuf {
    let q = PathBuf::from(env!("CARGO_BIN_EXE_quadctl"));
    let dir = q.parent().expect("bin dir").to_path_buf();
    for b in ["plant-sim", "sensors", "rt-controller"] {
        assert!(
            dir.join(b).is_file(),
            "the `{b}` binary is missing from {}: build every package first \
             (`cargo test --workspace --release` or `cargo build --release --workspace`)",
            dir.display()
        );
    }
    q
}

/// A TCP port nothing listens on now, on loopback.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// The one-host run of `scenario` into `out`, which a split run's tracking is judged against.
pub fn one_host_run(q: &Path, scenario: &Path, out: &Path) {
    let o = Command::new(q)
        .args(["run", "--scenario"])
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .output()
        .expect("quadctl runs");
    assert!(o.status.success(), "one-host run: {}", text(&o));
}

/// Runs `quadctl` with `args` to its end.
pub fn quadctl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_quadctl"))
        .args(args)
        .output()
        .expect("quadctl runs")
}

/// Runs `quadctl` (with its siblings) with `args` and extra environment variables.
pub fn run_with_env(args: &[String], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(quadctl_bin());
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("quadctl runs")
}

pub fn run(args: &[String]) -> Output {
    run_with_env(args, &[])
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Exit status, stdout and stderr, for assertion messages and needle searches.
pub fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

pub fn json(path: &Path) -> Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A soak's `soak.json`.
pub fn soak_report(dir: &Path) -> Value {
    json(&dir.join("soak.json"))
}

/// The paper scenario cut to `duration` seconds, written into `dir`.
pub fn short_scenario(dir: &Path, duration: f64) -> PathBuf {
    let text = scenario::PAPER_TOML.replacen(
        "duration_s = 80.0",
        &format!("duration_s = {duration:.1}"),
        1,
    );
    assert!(text.contains(&format!("duration_s = {duration:.1}")));
    let p = dir.join(format!("short{duration}.toml"));
    std::fs::write(&p, text).expect("write scenario");
    p
}

/// The tilt (rad) the vehicle reaches by the end of a blind window `[t0, t0 + d]` if nothing
/// opposes the change of the disturbance moment since `t0` (the blind failsafe holds the
/// trim the law needed before): |tilt at t0| + ½·|ΔM|/I·d², the worse of roll and pitch.
pub fn blind_tilt(
    scenario: &scenario::Scenario,
    at_t0: &quadctl::lockstep::Sample,
    t0: f64,
    d: f64,
) -> f64 {
    let dist = scenario.disturbance_schedule();
    let dm = dist.aero(t0 + d).moment - dist.aero(t0 - 1e-3).moment;
    let v = &scenario.vehicle;
    let roll = at_t0.state[3].abs() + 0.5 * dm[0].abs() / v.ix * d * d;
    let pitch = at_t0.state[4].abs() + 0.5 * dm[1].abs() / v.iy * d * d;
    roll.max(pitch)
}

/// The lockstep fault tests' soak: seed 7, 30 ms GPS jitter, no random dropouts, the faults
/// given, 1 m tracking bound over 10 s windows.
pub fn lockstep_soak(
    duration_s: f64,
    faults: Vec<sensors::faults::Fault>,
) -> quadctl::soak::SoakConfig {
    let cfg = quadctl::soak::SoakConfig {
        duration_s,
        seed: 7,
        gps_jitter_s: 0.03,
        gps_dropout: 0.0,
        gps_outages: Vec::new(),
        faults: sensors::faults::FaultSchedule { faults },
        window_s: 10.0,
        error_bound_m: 1.0,
        fail_fast: false,
    };
    cfg.validate().expect("valid soak");
    cfg
}

/// The independent Python `mcap` reader on `dir`'s record (`scripts/check-mcap.py`): every
/// channel's count equals `record.json`'s, every message validates against its schema.
pub fn check_mcap(dir: &Path) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/check-mcap.py");
    let o = Command::new("python3")
        .arg(&script)
        .arg(dir)
        .output()
        .expect("python3 runs");
    assert!(o.status.success(), "{}", text(&o));
}

/// `quadctl run` arguments of a split run's plant side (issue 15): hosts `scenario`, listens
/// on `endpoint`.
pub fn plant_side_args(scenario: &Path, out: &Path, endpoint: &str) -> Vec<std::ffi::OsString> {
    let mut a: Vec<std::ffi::OsString> = ["run", "--role", "plant", "--join-timeout", "60"]
        .iter()
        .map(Into::into)
        .collect();
    a.extend([
        "--scenario".into(),
        scenario.into(),
        "--out".into(),
        out.into(),
    ]);
    a.extend(["--listen".into(), endpoint.into()]);
    a
}

/// `quadctl run` arguments of a split run's controller side: joins the plant side at
/// `endpoint`.
pub fn controller_side_args(out: &Path, endpoint: &str) -> Vec<std::ffi::OsString> {
    let mut a: Vec<std::ffi::OsString> = ["run", "--role", "controller", "--join-timeout", "60"]
        .iter()
        .map(Into::into)
        .collect();
    a.extend([
        "--out".into(),
        out.into(),
        "--connect".into(),
        endpoint.into(),
    ]);
    a
}

/// A test's scratch directory: removed at the end, or kept (and named) with `QC_KEEP=1` for a
/// look after a failure. Hold the first element as long as the directory is used.
pub fn scratch_dir() -> (Option<tempfile::TempDir>, PathBuf) {
    let tmp = tempfile::tempdir().expect("tempdir");
    if std::env::var_os("QC_KEEP").is_some() {
        let p = tmp.keep();
        eprintln!("keeping {}", p.display());
        (None, p)
    } else {
        let p = tmp.path().to_path_buf();
        (Some(tmp), p)
    }
}

/// The ADRC's tracking rms on `axis` in run directory `dir`'s summary.
pub fn rms(dir: &Path, axis: &str) -> f64 {
    json(&dir.join("summary.json"))["adrc"][axis]["rms_error"]
        .as_f64()
        .unwrap_or_else(|| panic!("{}: no {axis} rms", dir.display()))
}

/// Each split side's tracking within 10 % (+1 cm) of the one-host run `one`, every axis
/// (the acceptance for a clean link).
pub fn tracks_as_one_host(one: &Path, sides: &[&Path]) {
    for axis in ["x", "y", "z"] {
        let base = rms(one, axis);
        for side in sides {
            let r = rms(side, axis);
            eprintln!(
                "{axis}: rms {r:.4} m ({}) vs {base:.4} m (one host)",
                side.display()
            );
            assert!(
                r <= 1.1 * base + 0.01,
                "{axis}: rms {r} m on the {} side against {base} m on one host",
                side.display()
            );
        }
    }
}
