//! A split run (issue 15) over TLS with the run's own credentials, across two network
//! namespaces, and a third namespace on the plant's network that tries to read the stream and
//! command the motors (`quad-probe`). The plant side creates the credentials on first use
//! and the controller side, on the same machine, shares the directory: nothing is copied by
//! hand. Refused, and shown by what each probe got:
//! - no credentials (a TLS client with no certificate), and plain TCP to the TLS port: no link;
//! - credentials of another CA (`quadctl credentials` elsewhere): no link (mutual TLS);
//! - the run's own CA but the plant's certificate: a link, and nothing over it (access control:
//!   the plant side grants that name nothing).
//!
//! And let in, as the check that the probe and the path work: the run's controller
//! certificate sees the stream. Root only; addresses only inside the test's namespaces.

mod common;

use common::netns::{wait_for_file, wait_for_plant_side, NetnsPair, ADDR_A, ADDR_A_TO_C};
use common::{json, serial, short_scenario, text};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

fn probe(net: &NetnsPair, bin: &Path, args: &[&str]) -> std::process::Child {
    let c = net.c.as_ref().expect("the outsider's namespace");
    Command::new("ip")
        .args(["netns", "exec", c])
        .arg(bin)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("quad-probe starts")
}

fn report(o: &Output) -> Value {
    assert!(o.status.success(), "quad-probe: {}", text(o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(o)))
}

#[test]
fn a_host_without_the_runs_credentials_can_neither_read_nor_command() {
    let _g = serial();
    let Some(mut net) = NetnsPair::for_link_test() else {
        return;
    };
    net.add_outsider();
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    // The plant hovers on a stale command, as docs/hil.md has HIL runs do: zenoh's `tls/`
    // link can abort the bridge (eclipse-zenoh/zenoh#2557, an unsound concurrent read and
    // write of the TLS stream; 2 of 10 runs here), and the supervisor's restart takes ~0.5 s,
    // a fall with the default `cut`.
    let mut text_s = std::fs::read_to_string(short_scenario(d, 20.0)).expect("scenario");
    text_s += "\n[realtime.stale_command]\naction = \"hover\"\n";
    let scen = d.join("secure.toml");
    std::fs::write(&scen, text_s).expect("write");
    let q = common::quadctl_bin();
    let probe_bin = q.with_file_name("quad-probe");
    assert!(
        probe_bin.is_file(),
        "{} is missing: build every package first",
        probe_bin.display()
    );
    let (plant, ctrl, creds, rogue) = (
        d.join("plant"),
        d.join("ctrl"),
        d.join("creds"),
        d.join("rogue"),
    );
    let creds_s = creds.to_str().expect("utf8");
    let rogue_s = rogue.to_str().expect("utf8");
    let o = Command::new(&q)
        .args(["credentials", "--dir", rogue_s])
        .output()
        .expect("quadctl runs");
    assert!(o.status.success(), "another CA's credentials: {}", text(&o));

    let mut p = net.side(
        &net.a,
        &q,
        common::plant_side_args(&scen, &plant, "tls/0.0.0.0:7447")
            .into_iter()
            .chain(["--credentials", creds_s].map(Into::into)),
    );
    wait_for_plant_side(&plant);
    assert!(
        creds.join("ca.pem").is_file() && creds.join("controller.key").is_file(),
        "the plant side made no credentials in {}",
        creds.display()
    );
    let mut c = net.side(
        &net.b,
        &q,
        common::controller_side_args(&ctrl, &format!("tls/{ADDR_A}:7447"))
            .into_iter()
            .chain(["--credentials", creds_s].map(Into::into)),
    );
    wait_for_file(
        &plant.join("proc/session.joined.json"),
        Duration::from_secs(90),
        "the join",
    );
    // Mid-flight (t0 is a few s after the join): the outsider's probes, all at once.
    std::thread::sleep(Duration::from_secs(6));
    let target = format!("tls/{ADDR_A_TO_C}:7447");
    let target = target.as_str();
    let plain = format!("tcp/{ADDR_A_TO_C}:7447");
    let plain = plain.as_str();
    let secs = ["--seconds", "4"];
    let cases: Vec<(&str, Vec<&str>)> = vec![
        (
            "no credentials",
            vec!["--connect", target, "--publish", "50"],
        ),
        ("plain TCP", vec!["--connect", plain, "--publish", "50"]),
        (
            "another CA",
            vec!["--connect", target, "--tls-dir", rogue_s, "--publish", "50"],
        ),
        (
            "the plant's certificate",
            vec![
                "--connect",
                target,
                "--tls-dir",
                creds_s,
                "--as",
                "plant",
                "--publish",
                "50",
            ],
        ),
        (
            "the controller's certificate (let in)",
            vec![
                "--connect",
                target,
                "--tls-dir",
                creds_s,
                "--as",
                "controller",
            ],
        ),
    ];
    let children: Vec<_> = cases
        .iter()
        .map(|(_, a)| {
            let mut a = a.clone();
            a.extend(secs);
            probe(&net, &probe_bin, &a)
        })
        .collect();
    let results: Vec<Value> = children
        .into_iter()
        .map(|ch| report(&ch.wait_with_output().expect("quad-probe ends")))
        .collect();
    let co = c.take().wait_with_output().expect("controller side ends");
    let po = p.take().wait_with_output().expect("plant side ends");
    assert!(co.status.success(), "controller side: {}", text(&co));
    assert!(po.status.success(), "plant side: {}", text(&po));

    for ((what, _), r) in cases.iter().zip(&results) {
        eprintln!(
            "{what}: links {}, received {}, offers {}, puts {} (session {})",
            r["peers"],
            r["received"],
            r["offers"],
            r["puts_ok"],
            if r["session_opened"] == true {
                "opened".to_string()
            } else {
                format!("refused: {}", r["session_error"])
            }
        );
    }
    for (i, r) in results.iter().enumerate().take(4) {
        assert_eq!(r["received"], 0, "{}: {r:#}", cases[i].0);
        assert_eq!(r["offers"], 0, "{}: {r:#}", cases[i].0);
    }
    // Who refused: TLS refuses the link itself to the first three; the run's own CA signed the
    // plant's certificate, so that link comes up and the access control refuses the rest.
    for (i, r) in results.iter().enumerate().take(3) {
        assert_eq!(r["peers"], 0, "{}: a link came up: {r:#}", cases[i].0);
    }
    assert_eq!(results[3]["peers"], 1, "{}: {:#}", cases[3].0, results[3]);
    assert_eq!(results[4]["peers"], 1, "{}: {:#}", cases[4].0, results[4]);
    let ok = &results[4];
    assert!(
        ok["received"].as_u64().unwrap_or(0) > 100 && ok["offers"].as_u64().unwrap_or(0) > 0,
        "with the run's controller certificate the stream is readable (else the refusals above prove nothing): {ok:#}"
    );

    // Not one of the 200 frames put on the motor topic reached the plant side's bridge: its
    // motor frames are the controller's, every one of them passed the frame check.
    let rb = json(&plant.join("timing.json"))["bridge"]["report"].clone();
    let motor = &rb["received"]["motor"];
    let refused: u64 = motor["refused"]
        .as_object()
        .map(|o| o.values().filter_map(Value::as_u64).sum())
        .unwrap_or(0);
    let sent = json(&ctrl.join("timing.json"))["bridge"]["report"]["sent"]["motor"]["frames"]
        .as_u64()
        .expect("sent");
    eprintln!(
        "plant side: motor frames {} (controller sent {sent}), refused {refused}, foreign keys {}",
        motor["frames"], rb["foreign_keys"]
    );
    assert_eq!(refused, 0, "{motor:#}");
    // Every motor frame the plant took was one the controller side sent; a restarted bridge
    // loses its first instance's counts (it aborted), so the sum is only known without one.
    let tcb = &json(&ctrl.join("timing.json"))["bridge"];
    match tcb["restarts"].as_u64().unwrap_or(0) {
        0 => assert!(motor["frames"].as_u64().unwrap_or(0) <= sent, "{motor:#}"),
        n => eprintln!(
            "the controller side's bridge restarted {n} time(s): {}",
            tcb["instances"]
        ),
    }
    for side in [&plant, &ctrl] {
        let s = json(&side.join("summary.json"));
        for axis in ["x", "y", "z"] {
            let m = s["adrc"][axis]["max_abs_error"].as_f64().expect("max");
            assert!(m < 1.0, "{axis}: max error {m} m on {}", side.display());
        }
    }
}
