//! `quadctl doctor` against fake `/proc` + `/sys` trees (a tuned Pi, a badly set-up Pi, a
//! merely untuned box) and against this machine: statuses, fixes, `--json` and exit codes.

mod common;

use quadctl::doctor::{self, Facts, Options, Status};
use std::fs;
use std::path::Path;

const HASH: &str = "0354a209029e7d094a819e2d4030ea331e6caaf0";

fn write(root: &Path, files: &[(&str, &str)]) {
    for (p, c) in files {
        let path = root.join(p);
        fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
        fs::write(path, c).expect("write");
    }
}

fn limits(rtprio: &str, memlock: &str) -> String {
    format!(
        "Limit                     Soft Limit           Hard Limit           Units     \n\
         Max locked memory         {memlock:<21}{memlock:<21}bytes     \n\
         Max realtime priority     {rtprio:<21}{rtprio:<21}          \n"
    )
}

/// A Raspberry Pi 4 set up as docs/deploy.md says, seen by the unprivileged `quad` user.
fn good_pi(root: &Path) {
    let lim = limits("90", "unlimited");
    let mut files: Vec<(String, String)> = vec![
        ("sys/kernel/realtime".into(), "1\n".into()),
        (
            "proc/sys/kernel/version".into(),
            "#1 SMP PREEMPT_RT Debian 1:6.12.25-1+rpt1 (2025-04-30)\n".into(),
        ),
        ("proc/sys/kernel/osrelease".into(), "6.12.25+rpt-rpi-v8-rt\n".into()),
        ("proc/sys/kernel/sched_rt_runtime_us".into(), "-1\n".into()),
        ("proc/sys/kernel/sched_rt_period_us".into(), "1000000\n".into()),
        ("proc/self/limits".into(), lim),
        (
            "proc/self/status".into(),
            "Name:\tquadctl\nUid:\t998\t998\t998\t998\nCapEff:\t0000000000000000\n".into(),
        ),
        ("sys/devices/system/cpu/online".into(), "0-3\n".into()),
        ("sys/devices/system/cpu/isolated".into(), "2-3\n".into()),
        ("sys/devices/system/cpu/nohz_full".into(), "2-3\n".into()),
        (
            "proc/cmdline".into(),
            "console=tty1 root=PARTUUID=1 isolcpus=2,3 nohz_full=2,3 rcu_nocbs=2,3 irqaffinity=0,1\n"
                .into(),
        ),
        (
            "sys/devices/system/clocksource/clocksource0/current_clocksource".into(),
            "arch_sys_counter\n".into(),
        ),
        (
            "sys/devices/system/clocksource/clocksource0/available_clocksource".into(),
            "arch_sys_counter \n".into(),
        ),
        (
            "proc/device-tree/model".into(),
            "Raspberry Pi 4 Model B Rev 1.5\0".into(),
        ),
        (doctor::PI_THROTTLED_SYSFS.into(), "0\n".into()),
        // The marker every clean iceoryx2 exit leaves behind is not stale.
        (
            format!("dev/shm/iox2_{HASH}_node.0_10_0.global_mgmt"),
            String::new(),
        ),
    ];
    for c in 0..4 {
        files.push((
            format!("sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"),
            "performance\n".into(),
        ));
    }
    let refs: Vec<(&str, &str)> = files
        .iter()
        .map(|(a, b)| (a.as_str(), b.as_str()))
        .collect();
    write(root, &refs);
}

/// The same Pi with blocking problems: no RT priority allowed, RT threads starved, the supply
/// failing, plus warnings (stale files of a crashed run, ondemand governor).
fn bad_pi(root: &Path) {
    good_pi(root);
    write(
        root,
        &[
            ("sys/kernel/realtime", "0\n"),
            ("proc/sys/kernel/version", "#1 SMP PREEMPT Debian\n"),
            ("proc/sys/kernel/sched_rt_runtime_us", "0\n"),
            ("proc/self/limits", &limits("0", "65536")),
            ("sys/devices/system/cpu/isolated", "\n"),
            ("sys/devices/system/cpu/nohz_full", "(null)\n"),
            ("proc/cmdline", "console=tty1 root=PARTUUID=1\n"),
            (
                "sys/devices/system/cpu/cpu1/cpufreq/scaling_governor",
                "ondemand\n",
            ),
            (doctor::PI_THROTTLED_SYSFS, "50005\n"),
            (&format!("dev/shm/iox2_{HASH}_7.data"), "x"),
            ("tmp/iceoryx2/nodes/iox2_7.node_monitor", ""),
        ],
    );
}

/// Nothing blocking, but untuned: RT throttling on, no isolation, not PREEMPT_RT.
fn untuned_pc(root: &Path) {
    good_pi(root);
    write(
        root,
        &[
            ("sys/kernel/realtime", "0\n"),
            ("proc/sys/kernel/version", "#1 SMP PREEMPT_DYNAMIC\n"),
            ("proc/sys/kernel/sched_rt_runtime_us", "950000\n"),
            ("sys/devices/system/cpu/isolated", "\n"),
        ],
    );
    fs::remove_file(root.join(doctor::PI_THROTTLED_SYSFS)).expect("rm");
    fs::remove_file(root.join("proc/device-tree/model")).expect("rm");
}

/// `quadctl` run to its end: (exit code, stdout, stderr).
fn quadctl(args: &[&str]) -> (i32, String, String) {
    let out = common::quadctl(args);
    (
        out.status.code().expect("exit code"),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn doctor_json(root: &Path) -> (i32, serde_json::Value) {
    let r = root.to_str().expect("utf-8 path");
    let (code, out, err) = quadctl(&["doctor", "--json", "--root", r]);
    let v: serde_json::Value =
        serde_json::from_str(&out).unwrap_or_else(|e| panic!("not JSON ({e}): {out}\n{err}"));
    (code, v)
}

fn status_of(v: &serde_json::Value, id: &str) -> String {
    v["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .find(|c| c["id"] == id)
        .unwrap_or_else(|| panic!("no check {id}"))["status"]
        .as_str()
        .expect("status")
        .to_string()
}

#[test]
fn a_tuned_pi_passes_with_exit_0() {
    let d = tempfile::tempdir().expect("tempdir");
    good_pi(d.path());
    let (code, v) = doctor_json(d.path());
    for c in v["checks"].as_array().expect("checks") {
        assert!(
            c["status"] == "ok",
            "{} is {}: {}",
            c["id"],
            c["status"],
            c["summary"]
        );
    }
    assert_eq!(code, 0);
    assert_eq!(v["exit_code"], 0);
    assert_eq!(v["host"]["model"], "Raspberry Pi 4 Model B Rev 1.5");
    // Text mode, same verdict.
    let (code, out, _) = quadctl(&["doctor", "--root", d.path().to_str().expect("utf-8")]);
    assert_eq!(code, 0);
    assert!(
        out.contains("PREEMPT_RT kernel 6.12.25+rpt-rpi-v8-rt"),
        "{out}"
    );
    assert!(out.contains("-> exit 0"), "{out}");
}

#[test]
fn a_badly_set_up_pi_is_blocking_with_exit_2_and_a_fix_for_each() {
    let d = tempfile::tempdir().expect("tempdir");
    bad_pi(d.path());
    let (code, v) = doctor_json(d.path());
    assert_eq!(code, 2, "{v:#}");
    for (id, want) in [
        ("kernel", "warn"),
        ("rt-throttling", "fail"),
        ("rtprio", "fail"),
        ("memlock", "warn"),
        ("isolation", "warn"),
        ("governor", "warn"),
        ("iceoryx2", "warn"),
        ("pi-power", "fail"),
        ("clocksource", "ok"),
        ("shm", "ok"),
    ] {
        assert_eq!(status_of(&v, id), want, "{id}");
    }
    for c in v["checks"].as_array().expect("checks") {
        if c["status"] == "warn" || c["status"] == "fail" {
            let fix = c["fix"].as_str().unwrap_or("");
            assert!(!fix.is_empty(), "{} has no fix", c["id"]);
            assert!(!fix.contains('\n'), "{}: fix is not one line", c["id"]);
        }
    }
    let (_, out, _) = quadctl(&["doctor", "--root", d.path().to_str().expect("utf-8")]);
    assert!(
        out.contains("isolcpus=2-3 nohz_full=2-3 rcu_nocbs=2-3 irqaffinity=0-1"),
        "{out}"
    );
    assert!(out.contains("now under-voltage, throttled"), "{out}");
    assert!(out.contains("rm -f /dev/shm/iox2_*"), "{out}");
}

#[test]
fn an_untuned_machine_warns_with_exit_1() {
    let d = tempfile::tempdir().expect("tempdir");
    untuned_pc(d.path());
    let (code, v) = doctor_json(d.path());
    assert_eq!(code, 1, "{v:#}");
    assert_eq!(status_of(&v, "kernel"), "warn");
    assert_eq!(status_of(&v, "rt-throttling"), "warn");
    assert_eq!(status_of(&v, "isolation"), "warn");
    assert_eq!(status_of(&v, "pi-power"), "info");
}

#[test]
fn a_missing_dev_shm_is_blocking() {
    let d = tempfile::tempdir().expect("tempdir");
    good_pi(d.path());
    fs::remove_dir_all(d.path().join("dev/shm")).expect("rm");
    let (code, v) = doctor_json(d.path());
    assert_eq!(code, 2);
    assert_eq!(status_of(&v, "shm"), "fail");
}

#[test]
fn the_library_gives_the_same_verdict_with_hand_made_facts() {
    let d = tempfile::tempdir().expect("tempdir");
    good_pi(d.path());
    let mut facts = Facts::gather(d.path());
    assert_eq!(
        doctor::diagnose(d.path(), &facts, &Options::default()).exit_code,
        0
    );
    // A full /dev/shm, as statvfs would report it.
    facts.shm = Some(Ok(doctor::FsSpace {
        total_bytes: 64 << 20,
        free_bytes: 1 << 20,
    }));
    let r = doctor::diagnose(d.path(), &facts, &Options::default());
    assert_eq!(r.check("shm").map(|c| c.status), Some(Status::Fail));
    assert_eq!(r.exit_code, 2);
    // A higher priority than RLIMIT_RTPRIO allows is a warning.
    let opts = Options {
        priority: 95,
        ..Options::default()
    };
    facts.shm = None;
    let r = doctor::diagnose(d.path(), &facts, &opts);
    assert_eq!(r.check("rtprio").map(|c| c.status), Some(Status::Warn));
}

#[test]
fn this_machine_gets_a_consistent_report() {
    let (code, v) = doctor_json(Path::new("/"));
    assert_eq!(v["exit_code"], code);
    assert!((0..=2).contains(&code));
    let ids: Vec<&str> = v["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .filter_map(|c| c["id"].as_str())
        .collect();
    for id in [
        "kernel",
        "rt-throttling",
        "rtprio",
        "memlock",
        "isolation",
        "governor",
        "shm",
        "iceoryx2",
        "clocksource",
        "pi-power",
    ] {
        assert!(ids.contains(&id), "missing {id}: {ids:?}");
    }
    // The kernel verdict follows the real files.
    let rt = fs::read_to_string("/sys/kernel/realtime").is_ok_and(|s| s.trim() == "1")
        || fs::read_to_string("/proc/sys/kernel/version").is_ok_and(|s| s.contains("PREEMPT_RT"));
    assert_eq!(status_of(&v, "kernel") == "ok", rt);
    let throttling = fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us")
        .ok()
        .and_then(|s| s.trim().parse::<i64>().ok());
    if throttling == Some(950_000) {
        assert_eq!(status_of(&v, "rt-throttling"), "warn");
    }
}

#[test]
fn a_root_that_is_no_directory_is_refused_with_exit_2() {
    let (code, _, err) = quadctl(&["doctor", "--root", "/nonexistent/quad-doctor"]);
    assert_eq!(code, 2);
    assert!(err.contains("not a directory"), "{err}");
}
