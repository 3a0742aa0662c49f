//! A secure UDP link (issue 15): `quic/` endpoints, QUIC datagrams (TLS 1.3 over UDP, no
//! retransmission: a late sample is dropped as over `udp/`), with the run's credentials, mutual
//! TLS and the access control of `tls/`. A plant-side bridge on loopback streams IMU samples;
//! `quad-probe`s show who sees them: the run's controller certificate does; no credentials,
//! another CA, and the run's CA under the plant's name (the access control) do not. No
//! real-time processes, no timing asserted.

mod common;

use common::text;
use msgs::{open_service, publisher, Header, ImuSample, Role, RunEnv};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

const RUN: u64 = 0x9c1c_0001;
const PREFIX: &str = "qql";

fn credentials(q: &Path, dir: &Path) {
    let o = Command::new(q)
        .args(["credentials", "--dir"])
        .arg(dir)
        .output()
        .expect("quadctl credentials runs");
    assert!(o.status.success(), "credentials: {}", text(&o));
}

fn probe(bin: &Path, endpoint: &str, args: &[&str]) -> Value {
    let o: Output = Command::new(bin)
        .args(["--connect", endpoint, "--seconds", "4"])
        .args(args)
        .output()
        .expect("quad-probe runs");
    assert!(o.status.success(), "quad-probe: {}", text(&o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&o)))
}

#[test]
fn a_quic_link_streams_to_the_runs_controller_only() {
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    let q = common::quadctl_bin();
    let (bridge_bin, probe_bin) = (
        q.with_file_name("quad-bridge"),
        q.with_file_name("quad-probe"),
    );
    for b in [&bridge_bin, &probe_bin] {
        assert!(
            b.is_file(),
            "{} is missing: build every package first",
            b.display()
        );
    }
    let (creds, rogue) = (d.join("creds"), d.join("rogue"));
    credentials(&q, &creds);
    credentials(&q, &rogue);
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free port");
    let endpoint = format!("quic/127.0.0.1:{port}");
    let (root, run_dir) = (d.join("ipc"), d.join("run"));
    std::fs::create_dir_all(&root).expect("root");
    std::fs::create_dir_all(run_dir.join("proc")).expect("run dir");
    let mut bridge = common::netns::Side(Some(
        Command::new(&bridge_bin)
            .args(["--run-id", &format!("0x{RUN:x}"), "--prefix", PREFIX])
            .arg("--ipc-root")
            .arg(&root)
            .args(["--start-ns", "1", "--role", "plant", "--vehicle", "v0"])
            .arg("--run-dir")
            .arg(&run_dir)
            .arg("--scenario")
            .arg(run_dir.join("none.toml"))
            .args(["--same-clock", "--listen", &endpoint])
            .arg("--tls-dir")
            .arg(&creds)
            .spawn()
            .expect("quad-bridge starts"),
    ));
    // The plant's IMU stream, every 2 ms until the probes are done.
    let stop = Arc::new(AtomicBool::new(false));
    let streamer = {
        let (stop, root) = (stop.clone(), root.clone());
        std::thread::spawn(move || {
            let env = RunEnv::new(RUN, PREFIX, &root).expect("run env");
            let node = env.node("test-plant", Role::Child).expect("node");
            let p = publisher(&open_service::<_, ImuSample>(&node, env.names()).expect("svc"))
                .expect("pub");
            let mut i = 1u64;
            while !stop.load(Ordering::Relaxed) {
                let now = rt_runtime::now_ns();
                let _ = p.send_copy(ImuSample {
                    header: Header::new(RUN, i, now, now),
                    gyro: [0.0; 3],
                    accel: [0.0, 0.0, -9.81],
                    mag: [0.5, 0.0, 0.866],
                });
                i += 1;
                std::thread::sleep(Duration::from_millis(2));
            }
        })
    };
    let as_ctrl = [
        "--tls-dir",
        creds.to_str().expect("utf-8"),
        "--as",
        "controller",
    ];
    // The check that the path works: the run's controller certificate sees the stream (the
    // listener may take a moment to come up: a few tries).
    let mut seen = probe(&probe_bin, &endpoint, &as_ctrl);
    for _ in 0..4 {
        if seen["received"].as_u64().unwrap_or(0) > 0 {
            break;
        }
        seen = probe(&probe_bin, &endpoint, &as_ctrl);
    }
    let refused = [
        ("no credentials", probe(&probe_bin, &endpoint, &[])),
        (
            "another CA",
            probe(
                &probe_bin,
                &endpoint,
                &[
                    "--tls-dir",
                    rogue.to_str().expect("utf-8"),
                    "--as",
                    "controller",
                ],
            ),
        ),
        (
            "the run's CA, the plant's name",
            probe(
                &probe_bin,
                &endpoint,
                &["--tls-dir", creds.to_str().expect("utf-8"), "--as", "plant"],
            ),
        ),
    ];
    stop.store(true, Ordering::Relaxed);
    let _ = streamer.join();
    // SAFETY: kill has no memory effects; the pid is our child's.
    unsafe {
        libc::kill(
            bridge.0.as_ref().map_or(0, |c| c.id() as i32),
            libc::SIGTERM,
        )
    };
    let status = bridge.take().wait().expect("the bridge ends");
    assert!(status.success(), "quad-bridge: {status:?}");
    eprintln!("the run's controller: {seen}");
    assert!(
        seen["received"].as_u64().unwrap_or(0) > 100,
        "the run's controller certificate saw too little over quic/: {seen:#}"
    );
    for (who, r) in &refused {
        eprintln!("{who}: {r}");
        assert_eq!(r["received"], 0, "{who} read the stream: {r:#}");
        assert_eq!(r["offers"], 0, "{who}: {r:#}");
    }
    // TLS refuses the first two outright: no link at all.
    for (who, r) in &refused[..2] {
        assert_eq!(r["peers"], 0, "{who} got a link: {r:#}");
    }
}
