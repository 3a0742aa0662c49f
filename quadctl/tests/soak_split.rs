//! The split soak (issue 15): `quadctl soak --split` flies the soak's mission split as across
//! two hosts (the plant side in one network namespace, the controller side in another, Zenoh
//! UDP over a veth pair) and carries out the schedule's `link` faults with the mechanisms of
//! the link tests (an nftables cut, `numgen random` loss rules, the delaying relay). Every
//! fault's reaction is judged on the controller's clock or from the processes' own reports,
//! so a VM stall delays the evidence, not the verdict; the bounds are the fault's physics
//! (the loss drawn, the delay asked), never a timing of this host. Root only for the run;
//! the refusals run anywhere.

mod common;

use common::{run, serial, short_scenario, soak_report, text};
use serde_json::Value;
use std::path::Path;

const LINK_FAULTS: &str = "\
[[faults]]
t = 7.0
target = \"link\"
kind = \"cut\"
duration = 0.3

[[faults]]
t = 12.0
target = \"link\"
kind = \"loss\"
duration = 6.0
value = 0.01

[[faults]]
t = 20.0
target = \"link\"
kind = \"delayed\"
duration = 6.0
value = 0.002
jitter = 0.001
";

fn soak_args(dir: &Path, out: &Path, faults: &str, extra: &[&str]) -> Vec<String> {
    let f = dir.join("faults.toml");
    std::fs::write(&f, faults).expect("write faults");
    let mut a: Vec<String> = [
        "soak",
        "--duration",
        "40s",
        "--seed",
        "7",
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
    .collect();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// The check `what` of fault `f`: (decided ok, detail).
fn check<'a>(f: &'a Value, what: &str) -> (Option<bool>, &'a str) {
    let c = f["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .find(|c| c["what"] == what)
        .unwrap_or_else(|| panic!("no check `{what}` in {f:#}"));
    (c["ok"].as_bool(), c["detail"].as_str().unwrap_or(""))
}

#[test]
fn link_faults_need_the_split_soak_and_the_split_soak_refuses_the_plant_sides_processes() {
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    let out = d.join("refused");
    // A link fault in a one-host soak: there is no link.
    let o = run(&soak_args(d, &out, LINK_FAULTS, &[]));
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("faults[0]: `cut` on `link` at 7 s needs a link: the split soak"),
        "{}",
        text(&o)
    );
    // Nor in a lockstep one.
    let o = run(&soak_args(d, &out, LINK_FAULTS, &["--lockstep"]));
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("needs the split real-time soak"),
        "{}",
        text(&o)
    );
    // The split soak signals only its own side's processes.
    let kill = "[[faults]]\nt = 5.0\ntarget = \"sensors\"\nkind = \"kill\"\n";
    let o = run(&soak_args(d, &out, kill, &["--split"]));
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains(
            "`kill` on `sensors` at 5 s: in the split soak that process runs on the plant side"
        ),
        "{}",
        text(&o)
    );
    // One link fault at a time.
    let overlap = LINK_FAULTS.replace("t = 12.0", "t = 7.1");
    let o = run(&soak_args(d, &out, &overlap, &["--split"]));
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("overlap"), "{}", text(&o));
    // A jitter larger than the delay names the field.
    let bad = LINK_FAULTS.replace("jitter = 0.001", "jitter = 0.01");
    let o = run(&soak_args(d, &out, &bad, &["--split"]));
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("faults[2].jitter = 0.01"), "{}", text(&o));
    // Nothing was started: no run directory with a report.
    assert!(!out.join("soak.json").exists());
}

#[test]
fn a_split_soak_cuts_loses_and_delays_its_link_on_schedule_and_rides_each_out() {
    let _g = serial();
    if !common::netns::is_root() {
        eprintln!("not root: network namespaces cannot be made here; not exercised");
        return;
    }
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    let out = d.join("soak");
    // The sample's wait covers the delayed link, as across real hosts (docs/hil.md).
    let o = run(&soak_args(
        d,
        &out,
        LINK_FAULTS,
        &["--split", "--imu-grace-us", "6000"],
    ));
    let r = soak_report(&out);
    eprintln!(
        "{}",
        std::fs::read_to_string(out.join("soak.md")).unwrap_or_default()
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert_eq!(r["violations_total"], 0, "{:#}", r["violations"]);
    assert_eq!(r["completed"], true, "{r:#}");

    // The plant side ran its half and ended with the run.
    let sp = &r["split"];
    assert_eq!(sp["plant_exit"], "ok", "{sp:#}");
    assert!(out.join("plant/timing.json").exists());
    assert!(out.join("plant/summary.json").exists());

    let faults = r["process_faults"].as_array().expect("faults");
    let by_kind = |k: &str| {
        faults
            .iter()
            .find(|f| f["target"] == "link" && f["kind"] == k)
            .unwrap_or_else(|| panic!("no link `{k}` in {faults:#?}"))
    };
    let (cut, loss, delay) = (by_kind("cut"), by_kind("loss"), by_kind("delayed"));
    for f in [cut, loss, delay] {
        assert_eq!(f["ok"], true, "{f:#}");
        // Injected on schedule: the supervisor's tick is 10 ms; 0.5 s allows a VM stall.
        let (at, t) = (
            f["injected_at"].as_f64().expect("injected"),
            f["scheduled_at"].as_f64().expect("scheduled"),
        );
        assert!(at >= t && at < t + 0.5, "{f:#}");
        assert!(f["ended_at"].as_f64().is_some(), "{f:#}");
    }

    // The cut: the controller's IMU-stale failsafe within its deadline, the plant's
    // stale-command action, the failsafe left, back on track.
    for what in [
        "imu-stale failsafe within 3 periods",
        "plant stale-command action while cut",
        "failsafe left on fresh valid data",
        "back on track",
    ] {
        let (ok, detail) = check(cut, what);
        eprintln!("cut: {what}: {detail}");
        assert_eq!(ok, Some(true), "{what}: {detail}");
    }
    let entry = r["failsafe_entries"]
        .as_array()
        .expect("entries")
        .iter()
        .find(|e| e["because"].as_str().unwrap_or("").contains("link cut"));
    assert!(entry.is_some(), "no failsafe put down to the cut: {r:#}");

    // The loss: packets dropped by the rules, in proportion to the 1 % asked (of the packets
    // the relay carried over the soak, ~8000 in the 6 s), no failsafe (the monitor's
    // verdict), tracking within the bound throughout (no violation).
    let lost = loss["link"]["lost_packets"].as_u64().expect("lost");
    let relayed = sp["relay_to_plant"]["datagrams"].as_u64().unwrap_or(0)
        + sp["relay_to_controller"]["datagrams"].as_u64().unwrap_or(0);
    let in_fault = relayed as f64 * 6.0 / 40.0;
    eprintln!("loss: {lost} packets dropped of ~{in_fault:.0} in the fault");
    assert!(
        lost as f64 >= 0.002 * in_fault && lost as f64 <= 0.05 * in_fault,
        "{lost} lost of ~{in_fault:.0}"
    );
    let judged = r["faults"]
        .as_array()
        .expect("monitor faults")
        .iter()
        .find(|f| f["fault"].as_str().unwrap_or("").starts_with("link loss"))
        .expect("the loss is judged by the monitor");
    assert_eq!(judged["expected"], "no failsafe", "{judged:#}");
    assert_eq!(judged["ok"], true, "{judged:#}");

    // The delay: every datagram held by the relay, median within 2 ± 1 ms each way.
    let (ok, detail) = check(delay, "link delayed");
    eprintln!("delay: {detail}");
    assert_eq!(ok, Some(true), "{detail}");
    for way in ["held_to_plant", "held_to_controller"] {
        let h = &delay["link"][way];
        let p50 = h["p50_ms"].as_f64().expect("p50");
        assert!(h["datagrams"].as_u64().unwrap_or(0) > 100, "{h:#}");
        assert!((1.0..=3.5).contains(&p50), "{way}: {h:#}");
    }
}
