//! `quadctl bench --quick` into a temporary directory: every figure of bench.json exists and is
//! finite, and the files it lists were written. No timing is asserted anywhere (this runs on
//! noisy CI machines); the only bound is a hang guard far above the quick run's length.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Kills a bench that hangs (the quick run takes about 2 minutes on 2 cores).
const HANG_GUARD: Duration = Duration::from_secs(15 * 60);

/// The `quad-bench` child next to `quadctl` (built by `cargo test --workspace`), else built
/// now with the same profile (`cargo test -p quadctl` builds only quadctl's own binaries).
fn quad_bench(quadctl: &Path) -> PathBuf {
    let sibling = quadctl.with_file_name("quad-bench");
    if sibling.exists() {
        return sibling;
    }
    let target_dir = quadctl
        .parent()
        .and_then(Path::parent)
        .expect("quadctl lives in target/<profile>/");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "-p", "bench", "--bin", "quad-bench"])
        .env("CARGO_TARGET_DIR", target_dir);
    if !cfg!(debug_assertions) {
        cmd.arg("--release");
    }
    let st = cmd.status().expect("run cargo build for quad-bench");
    assert!(st.success(), "building quad-bench failed");
    assert!(sibling.exists(), "{} not built", sibling.display());
    sibling
}

fn get<'a>(v: &'a Value, path: &str) -> &'a Value {
    let mut cur = v;
    for key in path.split('.') {
        cur = match key.parse::<usize>() {
            Ok(i) => &cur[i],
            Err(_) => &cur[key],
        };
        assert!(
            !cur.is_null(),
            "bench.json has no {path} (missing at {key:?})"
        );
    }
    cur
}

fn finite(v: &Value, what: &str) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!(x.is_finite(), "{what} = {x} is not finite");
    x
}

/// A `Summary` (ns) or `UsSummary` (µs): every percentile a finite number, at least one sample.
fn summary(v: &Value, what: &str) {
    let keys: &[&str] = if v.get("p50_ns").is_some() {
        &[
            "count", "min_ns", "p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns", "mean_ns",
        ]
    } else {
        &[
            "count", "min_us", "p50_us", "p90_us", "p99_us", "p999_us", "max_us",
        ]
    };
    for k in keys {
        finite(&v[*k], &format!("{what}.{k}"));
    }
    assert!(
        v["count"].as_u64().unwrap_or(0) > 0,
        "{what} has no samples: {v}"
    );
}

fn ratios(v: &Value, what: &str) {
    for k in ["p50", "p90", "p99", "p999", "max"] {
        let x = finite(&v[k], &format!("{what}.{k}"));
        assert!(x > 0.0, "{what}.{k} = {x}");
    }
}

fn check_jitter(j: &Value, what: &str) {
    let ct = get(j, "cyclictest.available").as_bool() == Some(true);
    let rates = get(j, "rates").as_array().expect("rates is a list");
    assert_eq!(rates.len(), 2, "{what}: 1 kHz and 100 Hz");
    for (i, r) in rates.iter().enumerate() {
        let w = format!("{what}.rates.{i}");
        finite(get(r, "rate_hz"), &w);
        summary(get(r, "ours"), &format!("{w}.ours"));
        summary(get(r, "ours_us"), &format!("{w}.ours_us"));
        let rounds = get(r, "rounds").as_array().expect("rounds");
        assert!(rounds.len() >= 2, "{w}: interleaved rounds");
        for (k, rd) in rounds.iter().enumerate() {
            let wr = format!("{w}.rounds.{k}");
            assert_eq!(
                rd["errors"].as_array().map(Vec::len),
                Some(0),
                "{wr}: {}",
                rd["errors"]
            );
            summary(get(rd, "ours.summary"), &format!("{wr}.ours"));
            finite(get(rd, "ours.steal.steal_pct"), &format!("{wr}.ours.steal"));
            if ct {
                summary(get(rd, "cyclictest.us"), &format!("{wr}.cyclictest"));
                ratios(get(rd, "ratios"), &format!("{wr}.ratios"));
            }
        }
        if ct {
            summary(get(r, "cyclictest_us"), &format!("{w}.cyclictest_us"));
            ratios(get(r, "ratios"), &format!("{w}.ratios"));
        }
    }
}

fn check_ipc(ipc: &Value, what: &str) {
    let payloads = get(ipc, "payloads").as_array().expect("payloads");
    assert_eq!(payloads.len(), 8, "{what}: 7 topic sizes and 4 KiB");
    for (i, p) in payloads.iter().enumerate() {
        let w = format!("{what}.payloads.{i}");
        assert!(get(p, "bytes").as_u64().unwrap_or(0) >= 16, "{w}.bytes");
        let vs = get(p, "variants").as_array().expect("variants");
        let names: Vec<&str> = vs.iter().filter_map(|v| v["variant"].as_str()).collect();
        for needed in ["iox-next-cycle", "iox-event", "uds", "udp"] {
            assert!(names.contains(&needed), "{w}: no {needed} in {names:?}");
        }
        for v in vs {
            let wv = format!("{w}.{}", v["variant"]);
            assert_eq!(
                v["errors"].as_array().map(Vec::len),
                Some(0),
                "{wv}: {}",
                v["errors"]
            );
            summary(get(v, "primary"), &format!("{wv}.primary"));
            summary(get(v, "send"), &format!("{wv}.send"));
            finite(get(v, "lost"), &format!("{wv}.lost"));
            if v["variant"] == "iox-next-cycle" {
                summary(get(v, "age"), &format!("{wv}.age"));
            }
            for (k, rd) in get(v, "rounds")
                .as_array()
                .expect("rounds")
                .iter()
                .enumerate()
            {
                summary(get(rd, "primary"), &format!("{wv}.rounds.{k}"));
                finite(
                    get(rd, "steal.steal_pct"),
                    &format!("{wv}.rounds.{k}.steal"),
                );
            }
        }
    }
}

#[test]
fn quick_bench_produces_every_figure() {
    let quadctl = PathBuf::from(env!("CARGO_BIN_EXE_quadctl"));
    let child = quad_bench(&quadctl);
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("bench");
    let mut proc = Command::new(&quadctl)
        .args(["bench", "--quick", "--out"])
        .arg(&out)
        .arg("--quad-bench")
        .arg(&child)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn quadctl bench");
    let stdout = proc.stdout.take().expect("stdout");
    let reader = std::thread::spawn(move || std::io::read_to_string(stdout).unwrap_or_default());
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = proc.try_wait().expect("wait") {
            break st;
        }
        if t0.elapsed() > HANG_GUARD {
            let _ = proc.kill();
            let _ = proc.wait();
            panic!("quadctl bench --quick hung (killed after {HANG_GUARD:?})");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let printed = reader.join().unwrap_or_default();
    assert!(
        status.success(),
        "quadctl bench --quick failed: {status}\n{printed}"
    );
    assert!(
        printed.contains("Controller step cost"),
        "tables printed:\n{printed}"
    );

    let text = std::fs::read_to_string(out.join("bench.json")).expect("bench.json");
    let md = std::fs::read_to_string(out.join("bench.md")).expect("bench.md");
    assert!(md.contains("## Machine") && md.contains("Lockstep throughput"));
    let j: Value = serde_json::from_str(&text).expect("bench.json parses");
    assert_eq!(get(&j, "schema_version").as_u64(), Some(1));
    assert_eq!(get(&j, "quick").as_bool(), Some(true));
    finite(get(&j, "duration_s"), "duration_s");

    let m = get(&j, "machine");
    for k in [
        "cpu_model",
        "kernel_release",
        "kernel_version",
        "rt_throttling",
        "cpu_governor",
    ] {
        assert!(!get(m, k).as_str().unwrap_or("").is_empty(), "machine.{k}");
    }
    assert!(get(m, "preempt_rt").is_boolean());
    // The tests run natively: no emulation note, no emulated-run banner.
    assert!(
        m["emulated"].is_null(),
        "native run flagged: {}",
        m["emulated"]
    );
    assert!(
        !md.contains("EMULATED RUN"),
        "native bench.md says emulated"
    );
    assert!(get(m, "cpus_online").as_u64().unwrap_or(0) >= 1);

    for k in ["adrc", "fl", "plant_rk4", "clock_read"] {
        summary(
            get(&j, &format!("controller_step.result.{k}")),
            &format!("controller_step.{k}"),
        );
    }
    finite(
        get(&j, "controller_step.steal.steal_pct"),
        "controller_step.steal",
    );

    let cs = get(&j, "lockstep.controllers")
        .as_array()
        .expect("controllers");
    assert_eq!(cs.len(), 2, "ADRC and FL");
    for c in cs {
        for k in [
            "median_wall_s",
            "median_real_time_factor",
            "median_plant_steps_per_s",
        ] {
            assert!(finite(&c[k], k) > 0.0, "lockstep.{k}");
        }
    }

    check_jitter(get(&j, "loop_jitter.idle"), "loop_jitter.idle");
    check_ipc(get(&j, "ipc.idle"), "ipc.idle");
    assert!(j["loop_jitter"]["load"].is_null() && j["ipc"]["load"].is_null());

    // Measurement 5 must be produced, not left pending.
    let sa = get(&j, "sensor_to_actuator");
    assert_eq!(
        get(sa, "status").as_str(),
        Some("measured"),
        "sensor_to_actuator: {sa}"
    );
    summary(
        get(sa, "imu_to_command"),
        "sensor_to_actuator.imu_to_command",
    );
    summary(get(sa, "imu_to_plant"), "sensor_to_actuator.imu_to_plant");
    summary(
        get(sa, "publish_to_command"),
        "sensor_to_actuator.publish_to_command",
    );
    assert_eq!(get(sa, "trigger").as_str(), Some("data"), "{sa}");
    // The time-triggered figure beside it, from the same bench run.
    let st = get(&j, "sensor_to_actuator_time");
    assert_eq!(get(st, "status").as_str(), Some("measured"), "{st}");
    assert_eq!(get(st, "trigger").as_str(), Some("time"), "{st}");
    summary(
        get(st, "imu_to_command"),
        "sensor_to_actuator_time.imu_to_command",
    );

    for t in get(&j, "targets").as_array().expect("targets") {
        if !t["measured"].is_null() {
            finite(&t["measured"], &format!("target {}", t["name"]));
            // A measured row must not tell the reader it was not measured.
            let note = t["note"].as_str().unwrap_or("");
            assert!(
                !note.contains("not measured") && !note.contains("no cyclictest"),
                "target {}: measured, but the note says {note:?}",
                t["name"]
            );
        }
    }
    let files = get(&j, "files").as_array().expect("files");
    assert!(files.len() >= 4 + 2 + 8 * 4);
    for f in files {
        let name = f.as_str().expect("file name");
        assert!(name.ends_with(".hgrm"));
        let body = std::fs::read_to_string(out.join(name)).expect("listed file exists");
        assert!(body.contains("Total count"), "{name} is no percentile file");
    }
}

/// `quadctl bench --bridge --quick` (issue 15): the three paths (Zenoh over udp/ and quic/, a
/// plain UDP relay) measured message by message, every message accounted for (arrived or
/// lost), the percentile files written, cyclictest beside them when installed. As root,
/// across a veth pair between two namespaces.
#[test]
fn bridge_bench_measures_every_path_and_accounts_for_every_message() {
    let quadctl = PathBuf::from(env!("CARGO_BIN_EXE_quadctl"));
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("bridge");
    let o = Command::new(&quadctl)
        .args(["bench", "--bridge", "--quick", "--out"])
        .arg(&out)
        .output()
        .expect("quadctl bench --bridge runs");
    let printed = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "quadctl bench --bridge: {}\n{printed}{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    eprintln!("{printed}");
    let text = std::fs::read_to_string(out.join("bridge.json")).expect("bridge.json");
    let r: Value = serde_json::from_str(&text).expect("bridge.json is JSON");
    let n = get(&r, "messages_per_path").as_u64().expect("count");
    for path in ["zenoh", "zenoh_quic", "udp"] {
        let s = get(&r, &format!("{path}.one_way"));
        summary(s, path);
        let lost = get(&r, &format!("{path}.lost")).as_u64().expect("lost");
        assert_eq!(s["count"].as_u64().unwrap_or(0) + lost, n, "{path}: {r:#}");
        // A clean veth pair (or loopback) loses nothing; a lost message here is a fault of
        // the path, not noise.
        assert!(lost * 100 <= n, "{path}: {lost} of {n} lost: {r:#}");
    }
    ratios(get(&r, "ratio_zenoh_over_udp"), "ratio");
    ratios(get(&r, "ratio_zenoh_quic_over_udp"), "ratio quic");
    for f in [
        "bridge-zenoh.hgrm",
        "bridge-zenoh-quic.hgrm",
        "bridge-udp.hgrm",
    ] {
        let t = std::fs::read_to_string(out.join(f)).expect(f);
        assert!(t.lines().count() > 5, "{f}:\n{t}");
    }
    // SAFETY: no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        assert!(
            get(&r, "link").as_str().unwrap_or("").starts_with("veth"),
            "{r:#}"
        );
    }
    if which_cyclictest() {
        summary(get(&r, "cyclictest_1khz.summary_us"), "cyclictest");
    }
    assert!(printed.contains("plain UDP relay"), "{printed}");
}

fn which_cyclictest() -> bool {
    Command::new("cyclictest")
        .arg("--help")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok()
}
