//! Two `quad-bridge`s between two "hosts" on one machine: two private iceoryx2 roots (separate
//! shared-memory domains that share nothing) joined only by Zenoh on loopback. What one side's
//! processes publish arrives on the other side's services bit for bit; a third bridge of
//! another run is refused and counted. Nothing here asserts a timing.

use msgs::{
    open_service, publisher, subscriber, Header, ImuSample, MotorCommand, MotorMode, Role, RunEnv,
};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

const RUN: u64 = 0x5eed_0001;
const PREFIX: &str = "qbt";

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

struct Host {
    root: PathBuf,
    run_dir: PathBuf,
}

impl Host {
    fn new(base: &Path, name: &str) -> Self {
        let root = base.join(format!("{name}-ipc"));
        let run_dir = base.join(format!("{name}-run"));
        std::fs::create_dir_all(&root).expect("root");
        std::fs::create_dir_all(run_dir.join("proc")).expect("run dir");
        Self { root, run_dir }
    }

    fn env(&self, run_id: u64) -> RunEnv {
        RunEnv::new(run_id, PREFIX, &self.root).expect("run env")
    }

    fn bridge(&self, run_id: u64, role: &str, endpoints: &[(&str, String)]) -> Child {
        let mut c = Command::new(env!("CARGO_BIN_EXE_quad-bridge"));
        c.args(["--run-id", &format!("0x{run_id:x}"), "--prefix", PREFIX])
            .arg("--ipc-root")
            .arg(&self.root)
            .args(["--start-ns", "1"])
            .arg("--run-dir")
            .arg(&self.run_dir)
            .arg("--scenario")
            .arg(self.run_dir.join("none.toml"))
            .args(["--role", role, "--vehicle", "v0"])
            // One host, one clock: the fake stamps below cross as they are.
            .arg("--same-clock");
        for (flag, ep) in endpoints {
            c.args([*flag, ep.as_str()]);
        }
        c.spawn().expect("quad-bridge starts")
    }

    fn report(&self) -> Value {
        let p = self.run_dir.join("proc/bridge.0.report.json");
        serde_json::from_slice(&std::fs::read(&p).expect("report")).expect("json")
    }
}

fn imu(run_id: u64, i: u64) -> ImuSample {
    ImuSample {
        header: Header::new(run_id, i, 1_000 + i, 1_000 + i),
        gyro: [0.001 * i as f64, -0.2, f64::MIN_POSITIVE],
        accel: [0.0, 0.0, -9.81],
        mag: [0.5, 0.0, 0.866],
    }
}

/// Until something accepts on `port` (bounded: a stalled VM pauses everything alike).
fn wait_listening(port: u16) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "nothing listens on {port}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn stop(mut c: Child) {
    // SAFETY: kill has no memory effects; the pid is our child's.
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    let status = c.wait().expect("wait");
    assert!(status.success(), "{status:?}");
}

#[test]
fn topics_cross_between_two_hosts_and_another_run_is_refused() {
    let d = tempfile::tempdir().expect("tempdir");
    let (a, b, c) = (
        Host::new(d.path(), "plant"),
        Host::new(d.path(), "ctrl"),
        Host::new(d.path(), "other"),
    );
    let (pa, pb) = (free_port(), free_port());
    // Each listener up before its peer connects (a connect that fails is retried only after
    // a second, then two).
    let ba = a.bridge(RUN, "plant", &[("--listen", format!("tcp/127.0.0.1:{pa}"))]);
    wait_listening(pa);
    let bb = b.bridge(
        RUN,
        "controller",
        &[
            ("--connect", format!("tcp/127.0.0.1:{pa}")),
            ("--listen", format!("tcp/127.0.0.1:{pb}")),
        ],
    );
    wait_listening(pb);
    // A bridge of another run, on the same vehicle key, connected to the controller side.
    let other = RUN + 1;
    let bc = c.bridge(
        other,
        "plant",
        &[("--connect", format!("tcp/127.0.0.1:{pb}"))],
    );
    let c_started = Instant::now();

    let (ea, eb, ec) = (a.env(RUN), b.env(RUN), c.env(other));
    let na = ea.node("test-plant", Role::Child).expect("node");
    let nb = eb.node("test-ctrl", Role::Child).expect("node");
    let nc = ec.node("test-other", Role::Child).expect("node");
    let imu_a =
        publisher(&open_service::<_, ImuSample>(&na, ea.names()).expect("svc")).expect("pub");
    let imu_c =
        publisher(&open_service::<_, ImuSample>(&nc, ec.names()).expect("svc")).expect("pub");
    let imu_b =
        subscriber(&open_service::<_, ImuSample>(&nb, eb.names()).expect("svc")).expect("sub");
    let motor_b =
        publisher(&open_service::<_, MotorCommand>(&nb, eb.names()).expect("svc")).expect("pub");
    let motor_a =
        subscriber(&open_service::<_, MotorCommand>(&na, ea.names()).expect("svc")).expect("sub");

    // Publish until the link is up and 200 samples have crossed (at 2 ms spacing: the
    // newest-sample-wins slot rarely has to overwrite), within a generous wall-time budget
    // (a stalled VM pauses everything alike).
    let mut got: Vec<ImuSample> = Vec::new();
    let mut motors = 0u64;
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut i = 1u64;
    // The other run's bridge has no sign to give that its link is up (everything it sends is
    // refused): it gets 5 s of traffic, ample for a loopback connection.
    while (got.len() < 200 || c_started.elapsed() < Duration::from_secs(5))
        && Instant::now() < deadline
    {
        imu_a.send_copy(imu(RUN, i)).expect("send");
        imu_c.send_copy(imu(other, i)).expect("send");
        let m = MotorCommand {
            header: Header::new(RUN, i, 5_000 + i, 5_000 + i),
            rotor_forces: [1.0, 1.5, 2.0, i as f64 * 1e-3],
            source_stamp_ns: 1_000 + i,
            mode: MotorMode::Normal as u8,
            reserved: [0; 7],
        };
        motor_b.send_copy(m).expect("send");
        i += 1;
        std::thread::sleep(Duration::from_millis(2));
        while let Ok(Some(s)) = imu_b.receive() {
            got.push(*s.payload());
        }
        while let Ok(Some(s)) = motor_a.receive() {
            let m = s.payload();
            assert_eq!(m.header.run_id, RUN);
            assert_eq!(m.rotor_forces[3], m.header.seq as f64 * 1e-3, "{m:?}");
            motors += 1;
        }
    }
    assert!(
        got.len() >= 200,
        "{} IMU samples crossed in 60 s",
        got.len()
    );
    assert!(motors > 0, "no motor command crossed back");
    // Bit for bit, in order, from this run only; but `publish_ns`, which is the bridge's
    // publication on this side (a data-triggered reader's lateness runs from there).
    let t_start = rt_runtime::now_ns();
    for w in got.windows(2) {
        assert!(
            w[1].header.seq > w[0].header.seq,
            "{:?}",
            (w[0].header, w[1].header)
        );
    }
    for s in &got {
        assert_eq!(s.header.run_id, RUN, "another run's sample got through");
        let mut want = imu(RUN, s.header.seq);
        assert!(
            s.header.publish_ns > want.header.publish_ns && s.header.publish_ns < t_start,
            "publish_ns {} is no publication on this host before {t_start}",
            s.header.publish_ns
        );
        want.header.publish_ns = s.header.publish_ns;
        assert_eq!(bytemuck::bytes_of(s), bytemuck::bytes_of(&want));
    }
    stop(bc);
    stop(bb);
    stop(ba);
    let (ra, rb) = (a.report(), b.report());
    assert_eq!(rb["role"], "controller");
    let imu_in = &rb["received"]["imu"];
    assert!(imu_in["published"].as_u64().unwrap_or(0) >= 200, "{rb:#}");
    assert!(
        imu_in["refused"]["run_id"].as_u64().unwrap_or(0) > 0,
        "the other run's frames are refused and counted: {rb:#}"
    );
    assert!(
        ra["sent"]["imu"]["frames"].as_u64().unwrap_or(0) >= 200,
        "{ra:#}"
    );
    assert!(
        ra["received"]["motor"]["published"].as_u64().unwrap_or(0) >= motors,
        "{ra:#}"
    );
    // One clock: the measured offset is zero within its own bound (half the round trip).
    for r in [&ra, &rb] {
        let e = &r["clock"]["estimate"];
        let (off, unc) = (
            e["offset_ns"].as_f64().expect("an offset estimate"),
            e["uncertainty_ns"].as_f64().expect("its bound"),
        );
        assert!(
            off.abs() <= unc,
            "offset {off} ns beyond its bound {unc} ns: {r:#}"
        );
    }
    assert!(
        rb["clock"]["other_run_pongs"].as_u64().unwrap_or(0) > 0,
        "the other run's bridge answers pings on the same key, and is told apart: {rb:#}"
    );
    eprintln!(
        "clock: offset {} ns ± {} ns (plant side), {} ns ± {} ns (controller side)",
        ra["clock"]["estimate"]["offset_ns"],
        ra["clock"]["estimate"]["uncertainty_ns"],
        rb["clock"]["estimate"]["offset_ns"],
        rb["clock"]["estimate"]["uncertainty_ns"]
    );
    eprintln!(
        "imu: {} sent, {} published, {} overwritten, {} gaps; other run refused: {}",
        ra["sent"]["imu"]["frames"],
        imu_in["published"],
        imu_in["overwritten"],
        imu_in["gaps"],
        imu_in["refused"]["run_id"]
    );
}
