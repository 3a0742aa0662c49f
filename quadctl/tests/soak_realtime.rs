//! `quadctl soak` in real time (no `--lockstep`): the supervisor's processes fly the looped
//! mission with a jittered GPS while the soak kills, stops and overruns them.
//!
//! This VM stalls 10–190 ms at random, so nothing here asserts a timing: the fault verdicts
//! are judged on the controller's own clock (a stall delays the evidence, not the verdict),
//! a failsafe whose entry cycle was more than one period late is put down to a stall, and
//! the rest are counts, invariants and physical tolerances. The runs are serialized.

mod common;

use common::{quadctl_bin, run, serial, short_scenario, soak_report as report, text};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn soak_args(dir: &Path, out: &Path, faults: &str, sensors: &str, duration: &str) -> Vec<String> {
    let f = dir.join("faults.toml");
    std::fs::write(&f, faults).expect("write faults");
    [
        "soak",
        "--duration",
        duration,
        "--seed",
        "7",
        "--gps-jitter-ms",
        "30",
        "--gps-dropout",
        "0.02",
        "--sensors",
        sensors,
        "--faults",
        f.to_str().expect("utf8"),
        "--scenario",
        short_scenario(dir, 30.0).to_str().expect("utf8"),
        "--out",
        out.to_str().expect("utf8"),
        "--ipc-base",
        dir.join("ipc").to_str().expect("utf8"),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// The checks of one process fault, by name: Some(ok) when decided.
fn check(f: &Value, what: &str) -> Option<bool> {
    f["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .find(|c| c["what"] == what)
        .unwrap_or_else(|| panic!("no check `{what}` in {f}"))["ok"]
        .as_bool()
}

/// Every process fault's reaction held, every failsafe is explained (a fault, an outage or a
/// host stall), no violation, exit 0.
fn all_faults_ok_and_every_failsafe_explained(r: &Value, o: &Output) {
    for f in r["process_faults"].as_array().expect("process_faults") {
        assert_eq!(f["ok"], true, "{f}");
    }
    for e in r["failsafe_entries"].as_array().expect("entries") {
        assert_eq!(e["expected"], true, "{e}");
    }
    assert_eq!(r["violations_total"], 0, "{}", r["violations"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(o));
}

fn windows(out: &Path) -> Vec<Value> {
    let t = std::fs::read_to_string(out.join("soak_windows.jsonl")).expect("windows");
    t.lines()
        .map(|l| serde_json::from_str(l).expect("every window line parses"))
        .collect()
}

fn csv_whole(out: &Path) -> usize {
    let csv = std::fs::read_to_string(out.join("soak_timeseries.csv")).expect("csv");
    let fields = csv.lines().next().expect("header").split(',').count();
    for (i, l) in csv.lines().enumerate() {
        assert_eq!(l.split(',').count(), fields, "row {i} is cut: {l}");
        if i > 0 {
            for v in l.split(',') {
                let x: f64 = v.parse().unwrap_or_else(|_| panic!("row {i}: {v}"));
                assert!(x.is_finite(), "row {i}: {l}");
            }
        }
    }
    assert!(csv.ends_with('\n'));
    csv.lines().count() - 1
}

const FAULTS: &str = r#"
[[faults]]
t = 12.0
target = "sensors"
kind = "kill"

[[faults]]
t = 27.0
target = "rt-controller"
kind = "stop"
duration = 0.2

[[faults]]
t = 42.0
target = "rt-controller"
kind = "overrun"
duration = 0.5
"#;

/// The CI version of the acceptance soak: 60 s real time, jittered GPS with dropouts, one
/// kill of `sensors`, one 200 ms SIGSTOP of the controller and a 0.5 s controller overrun,
/// on the sampled-truth sensors (see `paper_sensors_after_a_sensors_kill` for `paper`).
#[test]
fn sixty_second_realtime_soak_every_process_fault_detected_and_recovered() {
    let _g = serial();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    let o = run(&soak_args(d.path(), &out, FAULTS, "truth", "60s"));
    let r = report(&out);
    eprintln!("{}", text(&o));
    // A vehicle lost right after a host stall is a known controller defect (it leaves the
    // failsafe after a stall and the ADRC law diverges, see docs/soak.md): say so plainly.
    if let Some(v) = r["violations"]
        .as_array()
        .and_then(|v| v.iter().find(|v| v["kind"] == "tracking"))
    {
        let t = v["t"].as_f64().unwrap_or(0.0);
        let stall = r["stall_failsafes"].as_array().and_then(|s| {
            s.iter()
                .filter_map(Value::as_f64)
                .find(|s| *s <= t && t - s < 5.0)
        });
        if let Some(s) = stall {
            panic!("vehicle lost after the host stall at {s:.2} s (tracking violation at {t:.2} s): known controller defect, not the soak: {v}");
        }
    }
    assert_eq!(r["mode"], "real-time");
    assert_eq!(r["completed"], true, "{}", text(&o));
    assert_eq!(r["non_finite_samples"], 0);
    assert_eq!(r["unexpected_failsafes"], 0, "{}", r["failsafe_entries"]);
    let faults = r["process_faults"].as_array().expect("process_faults");
    assert_eq!(faults.len(), 3);

    // kill sensors: IMU-stale failsafe in controller time, restart, failsafe left on fresh
    // valid data, back on track.
    let kill = &faults[0];
    assert_eq!(kill["kind"], "kill");
    for c in [
        "imu-stale failsafe within 3 periods",
        "restarted",
        "failsafe left on fresh valid data",
        "back on track",
    ] {
        assert_eq!(check(kill, c), Some(true), "{c}: {kill}");
    }
    assert_eq!(r["restarts"]["sensors"], 1, "{}", r["restarts"]);
    // stop rt-controller 200 ms: the plant's 50 ms stale-command action fired while it was
    // stopped, the controller resumed with the stopped boundaries skipped, back on track.
    let stop = &faults[1];
    assert_eq!(stop["kind"], "stop");
    for c in [
        "plant stale-command action while stopped",
        "controller resumed",
        "boundaries skipped and gaps counted",
        "back on track",
    ] {
        assert_eq!(check(stop, c), Some(true), "{c}: {stop}");
    }
    let (a, b) = (
        stop["injected_at"].as_f64().expect("stopped"),
        stop["ended_at"].as_f64().expect("continued"),
    );
    assert!(b > a, "{stop}");
    // overrun: misses counted, escalation to the failsafe (default --escalation failsafe).
    let over = &faults[2];
    for c in [
        "deadline misses counted",
        "escalation to failsafe",
        "back on track",
    ] {
        assert_eq!(check(over, c), Some(true), "{c}: {over}");
    }
    assert!(r["deadline_misses"].as_u64().unwrap_or(0) >= 3, "{r}");
    all_faults_ok_and_every_failsafe_explained(&r, &o);

    // Windows: 6 full ones and the partial end, flushed, each with the real-time numbers.
    let w = windows(&out);
    assert!(w.len() >= 6, "{} windows", w.len());
    for (i, win) in w.iter().enumerate().take(6) {
        assert_eq!(win["index"], i as u64);
        assert!(win["cycles"].as_u64().unwrap_or(0) > 0, "{win}");
        assert!(win["lateness"]["p99_us"].is_number(), "{win}");
        for p in ["quadctl", "rt-controller", "sensors", "plant-sim"] {
            assert!(
                win["processes"][p]["rss_kib"].as_u64().is_some(),
                "{p}: {win}"
            );
            assert!(
                win["processes"][p]["open_fds"].as_u64().is_some(),
                "{p}: {win}"
            );
        }
    }
    assert!(csv_whole(&out) >= 500);
    // Leak numbers for every process instance; fds stable for each judged one.
    let leaks = r["leaks"].as_array().expect("leaks");
    for p in ["quadctl", "rt-controller", "sensors", "plant-sim"] {
        assert!(leaks.iter().any(|l| l["process"] == p), "{p}: {leaks:?}");
    }
    for l in leaks.iter().filter(|l| l["ok"].is_boolean()) {
        assert_eq!(l["fd_growth"], 0, "{l}");
        assert!(l["rss_growth_kib"].is_i64(), "{l}");
    }
    for f in ["soak.md", "timing.json", "timeseries.csv"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let md = std::fs::read_to_string(out.join("soak.md")).expect("soak.md");
    assert!(!md.contains("Some("), "{md}");
    eprintln!(
        "60 s real-time soak: lateness {} tracking p99 {} max {} m, misses {}, stalls {}, leaks {}",
        r["lateness"],
        r["tracking"]["p99"],
        r["tracking"]["max"],
        r["deadline_misses"],
        r["stall_failsafes"],
        r["leaks"]
    );
}

/// The process faults the 60 s soak does not inject: kill -9 of the controller (the plant
/// flies its stale-command action, the supervisor restarts the controller), SIGSTOP of
/// `sensors` for 0.3 s and of `plant-sim` for 0.2 s (both leave the controller without IMU:
/// IMU-stale failsafe within 3 periods, left after SIGCONT). Each at a mission time away from
/// the disturbance steps (10 and 20 s of the 30 s mission): a blind 0.3 s across a step is
/// not survived yet (docs/soak.md, "Not yet covered").
#[test]
fn kill_of_the_controller_and_stops_of_sensors_and_plant_are_detected_and_recovered() {
    let _g = serial();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    let faults = r#"
[[faults]]
t = 5.0
target = "rt-controller"
kind = "kill"

[[faults]]
t = 15.0
target = "sensors"
kind = "stop"
duration = 0.3

[[faults]]
t = 25.0
target = "plant-sim"
kind = "stop"
duration = 0.2
"#;
    let o = run(&soak_args(d.path(), &out, faults, "truth", "40s"));
    let r = report(&out);
    eprintln!("{}", text(&o));
    assert_eq!(r["mode"], "real-time");
    assert_eq!(r["completed"], true, "{}", text(&o));
    assert_eq!(r["non_finite_samples"], 0);
    let faults = r["process_faults"].as_array().expect("process_faults");
    assert_eq!(faults.len(), 3);
    let kill = &faults[0];
    for c in ["restarted", "back on track"] {
        assert_eq!(check(kill, c), Some(true), "{c}: {kill}");
    }
    assert_eq!(r["restarts"]["rt-controller"], 1, "{}", r["restarts"]);
    for stop in &faults[1..] {
        assert_eq!(stop["kind"], "stop");
        for c in [
            "imu-stale failsafe within 3 periods",
            "failsafe left on fresh valid data",
            "back on track",
        ] {
            assert_eq!(check(stop, c), Some(true), "{c}: {stop}");
        }
    }
    all_faults_ok_and_every_failsafe_explained(&r, &o);
}

/// kill -9 of the controller at four mission phases on the `paper` IMU/GPS (the looped 30 s
/// mission): every restarted instance resumes the dead one's checkpoint (its log says so,
/// with the reason when it does not), every kill is back on track, every failsafe is
/// explained and the soak exits 0. A cold start at these phases ran off by 15–38 m in
/// lockstep; in real time it lost the vehicle in 2 of 3 tries. The restarted instance gets
/// the restart gap's IMU samples from the topic's history (before that, it resumed on the
/// newest sample only and was refused or lost in 2 of 3 runs).
#[test]
fn paper_sensors_after_controller_kills_resume_their_checkpoint() {
    let _g = serial();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    let mut faults = String::new();
    for t in [5.0, 15.0, 26.0, 35.0] {
        faults += &format!("[[faults]]\nt = {t}\ntarget = \"rt-controller\"\nkind = \"kill\"\n\n");
    }
    let mut args = soak_args(d.path(), &out, &faults, "paper", "48s");
    args.extend(["--max-restarts".to_string(), "10".to_string()]);
    let o = run(&args);
    let r = report(&out);
    eprintln!("{}", text(&o));
    assert_eq!(r["restarts"]["rt-controller"], 4, "{}", r["restarts"]);
    let log = std::fs::read_to_string(out.join("proc/rt-controller.log")).expect("log");
    for i in 1..=4 {
        assert!(
            log.contains(&format!("instance {i}: resumed")),
            "instance {i} did not resume:\n{log}"
        );
    }
    let faults = r["process_faults"].as_array().expect("process_faults");
    assert_eq!(faults.len(), 4);
    for kill in faults {
        for c in ["restarted", "back on track"] {
            assert_eq!(check(kill, c), Some(true), "{c}: {kill}");
        }
    }
    all_faults_ok_and_every_failsafe_explained(&r, &o);
}

/// The same kill with the `paper` IMU/GPS: the estimator must re-initialize from the first
/// fix after the restart and the law start on the moving vehicle; every failsafe explained.
#[test]
fn paper_sensors_after_a_sensors_kill() {
    let _g = serial();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    let faults = "[[faults]]\nt = 12.0\ntarget = \"sensors\"\nkind = \"kill\"\n";
    let o = run(&soak_args(d.path(), &out, faults, "paper", "30s"));
    let r = report(&out);
    let kill = &r["process_faults"][0];
    assert_eq!(kill["ok"], true, "{kill}\n{}", text(&o));
    assert_eq!(r["violations_total"], 0, "{}", r["violations"]);
}

/// GPS and IMU faults in real time: the sensors process injects them (`sensors::faults`, as in
/// lockstep) and the soak judges each reaction on the controller's time. GPS stuck and wrong:
/// position invalid, the dead-reckoned position held, left on good fixes. IMU saturated
/// (last): rejected, IMU-stale failsafe within 3 periods, and the vehicle back on track after
/// it (the descent law's 10 rad/s levelling; before it, a CI run lost the vehicle 4 s after a
/// 0.3 s IMU loss). The whole run: every failsafe explained, no violation, exit 0.
#[test]
fn sensor_faults_in_real_time_get_their_reactions() {
    let _g = serial();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    let imu_at = 28.0;
    let faults = format!(
        r#"
[[faults]]
t = 5.0
target = "gps"
kind = "stuck"
duration = 3.0

[[faults]]
t = 15.0
target = "gps"
kind = "wrong"
duration = 3.0
value = 20.0

[[faults]]
t = {imu_at}
target = "imu"
kind = "saturated"
duration = 0.3
"#
    );
    let o = run(&soak_args(d.path(), &out, &faults, "paper", "34s"));
    let r = report(&out);
    eprintln!("{}", text(&o));
    assert_eq!(r["mode"], "real-time");
    let injected = r["faults"].as_array().expect("faults");
    assert_eq!(injected.len(), 3, "{injected:?}");
    for f in injected {
        assert_eq!(f["ok"], true, "{f}");
        assert!(f["reacted_at"].is_number(), "{f}");
    }
    assert_eq!(r["non_finite_samples"], 0);
    all_faults_ok_and_every_failsafe_explained(&r, &o);
    // The sensors process counted what it altered (3 s of GPS at 10 Hz, 0.3 s of IMU at 100 Hz).
    let sensors: Value = serde_json::from_slice(
        &std::fs::read(out.join("proc").join("sensors.0.report.json")).expect("sensors report"),
    )
    .expect("parses");
    let extra = &sensors["extra"];
    assert!(extra["gps_faulted"].as_u64().unwrap_or(0) >= 50, "{extra}");
    assert!(extra["imu_faulted"].as_u64().unwrap_or(0) >= 25, "{extra}");
}

/// Removes what a run killed with its supervisor left (once its processes are gone) and checks
/// that none of its /dev/shm files remain.
fn remove_run_files(run: &Value) {
    let id = run["run_id"].as_str().expect("run_id");
    let id = u64::from_str_radix(id.trim_start_matches("0x"), 16).expect("hex run id");
    let prefix = run["prefix"].as_str().expect("prefix");
    let root = Path::new(run["ipc_root"].as_str().expect("ipc_root"));
    let env = msgs::RunEnv::new(id, prefix, root).expect("run env");
    let started = Instant::now();
    // The killed processes' mappings go when the kernel has reaped them.
    while !env.files().is_empty() && started.elapsed() < Duration::from_secs(10) {
        env.remove_files();
        std::thread::sleep(Duration::from_millis(100));
    }
    let left: Vec<std::path::PathBuf> = env
        .files()
        .into_iter()
        .filter(|f| f.starts_with("/dev/shm"))
        .collect();
    assert!(
        left.is_empty(),
        "the killed run left /dev/shm files: {left:?}"
    );
}

/// A kill -9 of quadctl mid-soak leaves every completed window and whole CSV rows.
#[test]
fn realtime_soak_data_survives_kill_9_of_quadctl() {
    let _g = serial();
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    let args = soak_args(d.path(), &out, "", "truth", "10m");
    let mut child = Command::new(quadctl_bin())
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let started = Instant::now();
    let wf = out.join("soak_windows.jsonl");
    while std::fs::read_to_string(&wf).map_or(0, |t| t.lines().count()) < 2 {
        assert!(
            started.elapsed() < Duration::from_secs(90),
            "no windows written"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let run_json: Value =
        serde_json::from_slice(&std::fs::read(out.join("run.json")).expect("run.json"))
            .expect("run.json parses");
    child.kill().expect("kill -9");
    child.wait().expect("reaped");
    // The orphaned children: ours to end.
    for pid in run_json["pids"].as_object().expect("pids").values() {
        if let Some(p) = pid.as_i64() {
            // SAFETY: our grandchildren, by pid.
            unsafe { libc::kill(p as i32, libc::SIGKILL) };
        }
    }
    // Nobody is left to remove the run's files (its root goes with the temporary directory,
    // its /dev/shm segments would not): the test that killed everything does.
    remove_run_files(&run_json);
    let r = report(&out);
    assert_eq!(r["completed"], false);
    let n = r["windows"].as_u64().expect("windows");
    assert!(n >= 1, "{n}");
    let w = windows(&out);
    assert!(w.len() as u64 >= n);
    assert!(csv_whole(&out) >= 100);
}

/// Real-time soak input errors: exit 2, the field, the value and what is allowed; nothing
/// started, earlier data kept.
#[test]
fn realtime_soak_bad_input_exit_2() {
    let d = tempfile::tempdir().expect("tempdir");
    let out = d.path().join("soak");
    std::fs::create_dir_all(&out).expect("mkdir");
    std::fs::write(out.join("soak.json"), b"{\"earlier\": true}").expect("write");
    let gps = "[[faults]]\nt = 5.0\ntarget = \"gps\"\nkind = \"stuck\"\nduration = 1.0\n";
    let stop0 = "[[faults]]\nt = 5.0\ntarget = \"rt-controller\"\nkind = \"stop\"\n";
    let kill_d = "[[faults]]\nt = 5.0\ntarget = \"sensors\"\nkind = \"kill\"\nduration = 2.0\n";
    let over_s = "[[faults]]\nt = 5.0\ntarget = \"sensors\"\nkind = \"overrun\"\nduration = 1.0\n";
    let late =
        "[[faults]]\nt = 19.9\ntarget = \"rt-controller\"\nkind = \"stop\"\nduration = 1.0\n";
    let cases = [
        (gps, vec![], "no GPS or IMU to fault"),
        (stop0, vec![], "faults[0].duration = 0"),
        (kill_d, vec![], "instantaneous"),
        (over_s, vec![], "faults[0].target = sensors"),
        (late, vec![], "ends after the soak"),
        (
            "",
            vec!["--stale-command-ms", "0"],
            "--stale-command-ms = 0",
        ),
        ("", vec!["--escalation", "panic"], "panic"),
        ("", vec!["--controller-task"], "applies to --lockstep only"),
    ];
    for (faults, extra, needle) in cases {
        let mut a = soak_args(d.path(), &out, faults, "truth", "20s");
        a.extend(extra.iter().map(|s| s.to_string()));
        let o = run(&a);
        let t = text(&o);
        assert_eq!(o.status.code(), Some(2), "{needle}: {t}");
        assert!(t.contains(needle), "missing {needle:?}: {t}");
        assert!(!t.contains("panicked"), "{t}");
        assert_eq!(
            std::fs::read(out.join("soak.json")).expect("kept"),
            b"{\"earlier\": true}"
        );
    }
}
