//! `quadctl bench --bridge` (issue 15): the one-way latency of an IMU sample from an iceoryx2
//! publisher on one "host" to an iceoryx2 subscriber on the other, through two `quad-bridge`s
//! and Zenoh, over `udp/` and over `quic/` (TLS 1.3 datagrams with the run's credentials,
//! made for the bench in its scratch directory), against a plain UDP relay of the same bytes,
//! in one run, message by message in turn, beside cyclictest. As root the two hosts are two
//! network namespaces joined by a veth pair (the bridges and the relay's sockets inside;
//! iceoryx2, shared memory, is not namespaced); else both on loopback. Each path has its own two iceoryx2 roots, so neither
//! sees the other's samples. Never asserts a timing.

use crate::netns::{ip, is_root};
use anyhow::{bail, Context, Result};
use bench::stats::{new_hist, Hist, Summary};
use msgs::iceoryx2::prelude::FileDescriptorBased;
use msgs::{listener, notifier, open_event, open_service, publisher, subscriber};
use msgs::{Header, ImuSample, Role, RunEnv, Topic};
use rt_runtime::now_ns;
use rt_runtime::trigger::{wait_readable, Readiness};
use serde_json::{json, Value};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const RUN: u64 = 0xb1d9_e000_0001;
const PREFIX: &str = "qbb";
const ADDR_A: &str = "10.214.0.1";
const ADDR_B: &str = "10.214.0.2";
/// Zenoh's ports on side A (udp/, quic/), the relay's on side B (inside the namespaces).
const ZENOH_PORT: u16 = 7447;
const QUIC_PORT: u16 = 7448;
const RELAY_PORT: u16 = 7450;
/// Time between two messages: each has the link to itself.
const SPACING_NS: u64 = 1_000_000;
/// A message not seen by then is lost.
const ARRIVAL_TIMEOUT_NS: u64 = 50_000_000;

#[derive(Debug, Clone)]
pub struct BridgeBenchConfig {
    pub quick: bool,
    /// SCHED_FIFO priority of the measuring thread and cyclictest.
    pub priority: u8,
    pub cpu: Option<usize>,
    pub bridge_bin: PathBuf,
    pub ipc_base: PathBuf,
}

pub struct BridgeBenchOutcome {
    pub report: Value,
    pub table: String,
    /// (file stem, histogram) of each path.
    pub hists: Vec<(String, Hist)>,
}

/// Where the two hosts are: namespaces (root) or this one (loopback).
struct Link {
    ns: Option<[String; 2]>,
    veth: String,
    addr: [String; 2],
}

impl Link {
    /// Two namespaces and a veth pair as root; loopback otherwise (and say why).
    fn new(notes: &mut Vec<String>) -> Self {
        let id = std::process::id();
        if is_root() {
            let (a, b) = (format!("qbba{id}"), format!("qbbb{id}"));
            let (va, vb) = (format!("qbva{id}"), format!("qbvb{id}"));
            let link = Self {
                ns: Some([a.clone(), b.clone()]),
                veth: va.clone(),
                addr: [ADDR_A.into(), ADDR_B.into()],
            };
            let steps: [Vec<&str>; 11] = [
                vec!["netns", "add", &a],
                vec!["netns", "add", &b],
                vec!["link", "add", &va, "type", "veth", "peer", "name", &vb],
                vec!["link", "set", &va, "netns", &a],
                vec!["link", "set", &vb, "netns", &b],
                vec!["-n", &a, "addr", "add", "10.214.0.1/30", "dev", &va],
                vec!["-n", &b, "addr", "add", "10.214.0.2/30", "dev", &vb],
                vec!["-n", &a, "link", "set", &va, "up"],
                vec!["-n", &b, "link", "set", &vb, "up"],
                vec!["-n", &a, "link", "set", "lo", "up"],
                vec!["-n", &b, "link", "set", "lo", "up"],
            ];
            if steps.iter().all(|s| ip(s)) {
                return link;
            }
            notes
                .push("root, but no network namespaces and veth pair (iproute2?): loopback".into());
        } else {
            notes.push("not root: no network namespaces; both hosts on loopback".into());
        }
        Self {
            ns: None,
            veth: String::new(),
            addr: ["127.0.0.1".into(), "127.0.0.1".into()],
        }
    }

    fn name(&self) -> String {
        match &self.ns {
            Some(_) => format!("veth pair between two network namespaces ({})", self.veth),
            None => "loopback".into(),
        }
    }

    /// `program` in host `side`'s namespace.
    fn command(&self, side: usize, program: &Path) -> Command {
        match &self.ns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", &ns[side]]).arg(program);
                c
            }
            None => Command::new(program),
        }
    }

    /// Moves the calling thread into host `side`'s namespace (its sockets are made there).
    fn enter(&self, side: usize) -> Result<()> {
        let Some(ns) = &self.ns else { return Ok(()) };
        crate::netns::enter(&ns[side])?;
        Ok(())
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        if let Some(ns) = &self.ns {
            for n in ns {
                ip(&["netns", "del", n]);
            }
        }
    }
}

/// A child killed when the bench ends, however it ends.
struct Kid(Child);

impl Drop for Kid {
    fn drop(&mut self) {
        // SAFETY: kill with our child's pid.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let _ = self.0.wait();
    }
}

fn free_udp_port() -> Result<u16> {
    Ok(UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// One iceoryx2 "host": its own root under `base`.
fn host_env(base: &Path, name: &str) -> Result<RunEnv> {
    let root = base.join(name);
    std::fs::create_dir_all(root.join("run/proc"))?;
    Ok(RunEnv::new(RUN, PREFIX, &root)?)
}

fn spawn_bridge(
    link: &Link,
    cfg: &BridgeBenchConfig,
    env: &RunEnv,
    side: usize,
    endpoint: &str,
    tls_dir: Option<&Path>,
) -> Result<Kid> {
    let run_dir = env.root().join("run");
    let mut c = link.command(side, &cfg.bridge_bin);
    if let Some(d) = tls_dir {
        c.arg("--tls-dir").arg(d);
    }
    c.args(["--run-id", &format!("0x{RUN:x}"), "--prefix", PREFIX])
        .arg("--ipc-root")
        .arg(env.root())
        .args(["--start-ns", "1"])
        .arg("--run-dir")
        .arg(&run_dir)
        .arg("--scenario")
        .arg(run_dir.join("none.toml"))
        .args(["--vehicle", "v0", "--same-clock"])
        .args(if side == 0 {
            ["--role", "plant", "--listen", endpoint]
        } else {
            ["--role", "controller", "--connect", endpoint]
        })
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(std::fs::File::create(
            run_dir.join("bridge.log"),
        )?));
    Ok(Kid(c.spawn().with_context(|| {
        format!("cannot start {}", cfg.bridge_bin.display())
    })?))
}

/// The UDP relay: host A's thread sends each IMU sample's bytes as a datagram as soon as it is
/// published (woken by its event, as the bridge is); host B's publishes each datagram.
fn spawn_relay(
    link: &Arc<Link>,
    envs: [RunEnv; 2],
    port: u16,
    stop: &Arc<AtomicBool>,
) -> Vec<std::thread::JoinHandle<Result<()>>> {
    let [ea, eb] = envs;
    let (la, lb, sa, sb) = (link.clone(), link.clone(), stop.clone(), stop.clone());
    let dest = format!("{}:{port}", link.addr[1]);
    let bind_b = dest.clone();
    let bind_a = format!("{}:0", link.addr[0]);
    let a = std::thread::spawn(move || -> Result<()> {
        la.enter(0)?;
        let sock = UdpSocket::bind(&bind_a)?;
        sock.connect(&dest)?;
        let node = ea.node("relay-a", Role::Child)?;
        let sub = subscriber(&open_service::<_, ImuSample>(&node, ea.names())?)?;
        let l = listener(&open_event(&node, ea.names(), Topic::Imu)?)?;
        // SAFETY: the listener's own descriptor, alive as long as it.
        let fd = unsafe { l.file_descriptor().native_handle() };
        while !sa.load(Ordering::Relaxed) {
            wait_readable(fd, 20_000_000);
            let _ = l.try_wait(|_| {});
            while let Ok(Some(s)) = sub.receive() {
                let _ = sock.send(bytemuck::bytes_of(s.payload()));
            }
        }
        Ok(())
    });
    let b = std::thread::spawn(move || -> Result<()> {
        lb.enter(1)?;
        let sock = UdpSocket::bind(&bind_b)?;
        sock.set_read_timeout(Some(Duration::from_millis(20)))?;
        let node = eb.node("relay-b", Role::Child)?;
        let p = publisher(&open_service::<_, ImuSample>(&node, eb.names())?)?;
        let n = notifier(&open_event(&node, eb.names(), Topic::Imu)?)?;
        let mut buf = [0u8; 2048];
        while !sb.load(Ordering::Relaxed) {
            if let Ok(len) = sock.recv(&mut buf) {
                if len == std::mem::size_of::<ImuSample>() {
                    let m: ImuSample = bytemuck::pod_read_unaligned(&buf[..len]);
                    let _ = p.send_copy(m);
                    let _ = n.notify();
                }
            }
        }
        Ok(())
    });
    vec![a, b]
}

/// One path's two ends as the measuring thread holds them.
struct Path2 {
    name: &'static str,
    pub_a: msgs::iceoryx2::port::publisher::Publisher<msgs::Transport, ImuSample, ()>,
    notify_a: msgs::iceoryx2::port::notifier::Notifier<msgs::Transport>,
    sub_b: msgs::iceoryx2::port::subscriber::Subscriber<msgs::Transport, ImuSample, ()>,
    listen_b: msgs::iceoryx2::port::listener::Listener<msgs::Transport>,
    hist: Hist,
    lost: u64,
}

impl Path2 {
    /// Sends sample `seq` stamped now; its one-way time when it arrives within the timeout.
    fn trip(&mut self, seq: u64) -> Option<u64> {
        // What arrived late for an earlier message goes first.
        while let Ok(Some(_)) = self.sub_b.receive() {}
        let _ = self.listen_b.try_wait(|_| {});
        let t0 = now_ns();
        let m = ImuSample {
            header: Header::new(RUN, seq, t0, t0),
            gyro: [0.0; 3],
            accel: [0.0, 0.0, -9.81],
            mag: [0.5, 0.0, 0.866],
        };
        let _ = self.pub_a.send_copy(m);
        let _ = self.notify_a.notify();
        // SAFETY: the listener's own descriptor, alive as long as it.
        let fd = unsafe { self.listen_b.file_descriptor().native_handle() };
        let end = t0 + ARRIVAL_TIMEOUT_NS;
        loop {
            let left = end.saturating_sub(now_ns());
            if left == 0 || wait_readable(fd, left) != Readiness::Readable {
                return None;
            }
            let _ = self.listen_b.try_wait(|_| {});
            while let Ok(Some(s)) = self.sub_b.receive() {
                if s.payload().header.seq == seq {
                    return Some(now_ns().saturating_sub(s.payload().header.stamp_ns));
                }
            }
        }
    }
}

fn open_path(
    name: &'static str,
    a: &RunEnv,
    b: &RunEnv,
    na: &msgs::iceoryx2::node::Node<msgs::Transport>,
    nb: &msgs::iceoryx2::node::Node<msgs::Transport>,
) -> Result<Path2> {
    Ok(Path2 {
        name,
        pub_a: publisher(&open_service::<_, ImuSample>(na, a.names())?)?,
        notify_a: notifier(&open_event(na, a.names(), Topic::Imu)?)?,
        sub_b: subscriber(&open_service::<_, ImuSample>(nb, b.names())?)?,
        listen_b: listener(&open_event(nb, b.names(), Topic::Imu)?)?,
        hist: new_hist(),
        lost: 0,
    })
}

/// cyclictest at 1 kHz on the measuring CPU and priority, for `cycles` cycles: the machine's
/// own wake-up noise in the same run.
fn cyclictest(cfg: &BridgeBenchConfig, cycles: u64) -> Result<Value> {
    let p = bench::jitter::LoopParams {
        period_ns: 1_000_000,
        cycles,
        priority: Some(cfg.priority),
        cpu: cfg.cpu,
        pm_qos: false,
    };
    let o = Command::new("cyclictest")
        .args(bench::jitter::cyclictest_args(&p, None))
        .output()
        .context("cyclictest (apt-get install rt-tests)")?;
    if !o.status.success() {
        bail!("cyclictest: {}", String::from_utf8_lossy(&o.stderr).trim());
    }
    let r = bench::jitter::parse_cyclictest_histogram(&String::from_utf8_lossy(&o.stdout))
        .map_err(anyhow::Error::msg)?;
    let s = r.lateness_us.summary();
    Ok(json!({ "cycles": r.cycles, "summary_us": s }))
}

/// The measuring thread's real-time treatment: SCHED_FIFO and a CPU, as a loop would have.
fn realtime(cfg: &BridgeBenchConfig) -> Value {
    let param = libc::sched_param {
        sched_priority: cfg.priority as i32,
    };
    // SAFETY: a valid sched_param for this thread.
    let fifo = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0;
    let pinned = cfg
        .cpu
        .is_some_and(|c| core_affinity::set_for_current(core_affinity::CoreId { id: c }));
    json!({ "sched_fifo": fifo, "priority": cfg.priority, "cpu": cfg.cpu, "pinned": pinned })
}

pub fn run(cfg: &BridgeBenchConfig) -> Result<BridgeBenchOutcome> {
    let mut notes = Vec::new();
    let link = Arc::new(Link::new(&mut notes));
    let (zport, rport) = match link.ns {
        Some(_) => (ZENOH_PORT, RELAY_PORT),
        None => (free_udp_port()?, free_udp_port()?),
    };
    let base = cfg.ipc_base.join(format!("bb{}", std::process::id()));
    if base.exists() {
        std::fs::remove_dir_all(&base)?;
    }
    let _clean = Cleanup(base.clone());
    let qport = match link.ns {
        Some(_) => QUIC_PORT,
        None => free_udp_port()?,
    };
    let [za, zb, qa, qb, ua, ub] = ["za", "zb", "qa", "qb", "ua", "ub"].map(|n| host_env(&base, n));
    let (za, zb, qa, qb, ua, ub) = (za?, zb?, qa?, qb?, ua?, ub?);
    let endpoint = format!("udp/{}:{zport}", link.addr[0]);
    let _ba = spawn_bridge(&link, cfg, &za, 0, &endpoint, None)?;
    // quic/: the run's credentials, made here (both "hosts" share the directory, as both
    // roles on one machine do).
    let creds = base.join("credentials");
    crate::realtime::credentials::create(&creds)?;
    let quic = format!("quic/{}:{qport}", link.addr[0]);
    let _qa = spawn_bridge(&link, cfg, &qa, 0, &quic, Some(&creds))?;
    std::thread::sleep(Duration::from_millis(300));
    let _bb = spawn_bridge(&link, cfg, &zb, 1, &endpoint, None)?;
    let _qb = spawn_bridge(&link, cfg, &qb, 1, &quic, Some(&creds))?;
    let stop = Arc::new(AtomicBool::new(false));
    let relay = spawn_relay(&link, [ua.clone(), ub.clone()], rport, &stop);
    let (na, nb) = (
        za.node("bench-a", Role::Child)?,
        zb.node("bench-b", Role::Child)?,
    );
    let (nqa, nqb) = (
        qa.node("bench-qa", Role::Child)?,
        qb.node("bench-qb", Role::Child)?,
    );
    let (nua, nub) = (
        ua.node("bench-ua", Role::Child)?,
        ub.node("bench-ub", Role::Child)?,
    );
    let mut zenoh = open_path("zenoh", &za, &zb, &na, &nb)?;
    let mut zquic = open_path("zenoh-quic", &qa, &qb, &nqa, &nqb)?;
    let mut udp = open_path("udp", &ua, &ub, &nua, &nub)?;

    let (count, warmup) = if cfg.quick {
        (2_000u64, 200u64)
    } else {
        (20_000, 500)
    };
    let ct = cyclictest(cfg, if cfg.quick { 5_000 } else { 20_000 });
    let rt = realtime(cfg);
    // Both links up: a message through each (the Zenoh session takes up to a few seconds).
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seq = 1u64;
    for p in [&mut zenoh, &mut zquic, &mut udp] {
        while p.trip(seq).is_none() {
            seq += 1;
            if Instant::now() > deadline {
                stop.store(true, Ordering::Relaxed);
                bail!(
                    "the {} path carried nothing within 60 s ({}; the bridges' logs are under {})",
                    p.name,
                    link.name(),
                    base.display()
                );
            }
        }
        seq += 1;
    }
    let started = Instant::now();
    let mut next = now_ns();
    for i in 0..3 * (warmup + count) {
        // In turn, the order of the three rotated every round: no path always follows the
        // same other one.
        let round = i / 3;
        let p = match (i + round) % 3 {
            0 => &mut zenoh,
            1 => &mut zquic,
            _ => &mut udp,
        };
        next += SPACING_NS;
        rt_runtime::sleep_until_ns(next);
        seq += 1;
        let r = p.trip(seq);
        if i >= 3 * warmup {
            match r {
                Some(ns) => {
                    let _ = p.hist.record(ns.max(1));
                }
                None => p.lost += 1,
            }
        }
        if now_ns() > next + 10 * SPACING_NS {
            next = now_ns();
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    for h in relay {
        match h.join() {
            Ok(r) => r?,
            Err(_) => bail!("a relay thread panicked"),
        }
    }
    let (sz, sq, su) = (
        Summary::of(&zenoh.hist),
        Summary::of(&zquic.hist),
        Summary::of(&udp.hist),
    );
    let ct = ct.unwrap_or_else(|e| json!({ "error": format!("{e:#}") }));
    let report = json!({
        "link": link.name(),
        "payload_bytes": std::mem::size_of::<ImuSample>(),
        "messages_per_path": count,
        "warmup_per_path": warmup,
        "spacing_ns": SPACING_NS,
        "wall_s": wall_s,
        "measuring_thread": rt,
        "zenoh": { "one_way": sz, "lost": zenoh.lost, "path": "iceoryx2 -> quad-bridge (plant) -> Zenoh udp -> quad-bridge (controller) -> iceoryx2" },
        "zenoh_quic": { "one_way": sq, "lost": zquic.lost, "path": "iceoryx2 -> quad-bridge (plant) -> Zenoh quic (TLS 1.3 datagrams, mutual TLS) -> quad-bridge (controller) -> iceoryx2" },
        "udp": { "one_way": su, "lost": udp.lost, "path": "iceoryx2 -> relay thread -> UDP datagram -> relay thread -> iceoryx2" },
        "ratio_zenoh_over_udp": ratios(&sz, &su),
        "ratio_zenoh_quic_over_udp": ratios(&sq, &su),
        "target_p50_us": 250,
        "cyclictest_1khz": ct,
        "notes": notes,
    });
    let table = table(&report, &sz, &sq, &su);
    Ok(BridgeBenchOutcome {
        report,
        table,
        hists: vec![
            ("bridge-zenoh".into(), zenoh.hist),
            ("bridge-zenoh-quic".into(), zquic.hist),
            ("bridge-udp".into(), udp.hist),
        ],
    })
}

/// Percentile by percentile, `a` over `b`.
fn ratios(a: &Summary, b: &Summary) -> Value {
    let ratio = |a: u64, b: u64| if b > 0 { a as f64 / b as f64 } else { f64::NAN };
    json!({
        "p50": ratio(a.p50_ns, b.p50_ns),
        "p90": ratio(a.p90_ns, b.p90_ns),
        "p99": ratio(a.p99_ns, b.p99_ns),
        "p999": ratio(a.p999_ns, b.p999_ns),
        "max": ratio(a.max_ns, b.max_ns),
    })
}

struct Cleanup(PathBuf);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn table(r: &Value, sz: &Summary, sq: &Summary, su: &Summary) -> String {
    let row = |name: &str, s: &Summary, lost: &Value| {
        let [a, b, c, d, e] = s.row_us();
        format!(
            "{name:<24} {:>7} {:>5} {a:>8.1} {b:>8.1} {c:>8.1} {d:>8.1} {e:>9.1}\n",
            s.count,
            lost.to_string()
        )
    };
    let mut t = format!(
        "bridge one-way latency, {} ({} B IMU sample, {} per path, alternated)\n{:<24} {:>7} {:>5} {:>8} {:>8} {:>8} {:>8} {:>9}\n",
        r["link"].as_str().unwrap_or("?"),
        r["payload_bytes"],
        r["messages_per_path"],
        "path (µs)", "count", "lost", "p50", "p90", "p99", "p99.9", "max"
    );
    t += &row("zenoh udp/ (quad-bridge)", sz, &r["zenoh"]["lost"]);
    t += &row("zenoh quic/ (quad-bridge)", sq, &r["zenoh_quic"]["lost"]);
    t += &row("plain UDP relay", su, &r["udp"]["lost"]);
    let f = |v: &Value| v.as_f64().map_or("-".into(), |x| format!("{x:.2}"));
    let met = |s: &Summary| {
        if (s.p50_ns as f64) <= 250_000.0 && s.count > 0 {
            "met"
        } else {
            "NOT met"
        }
    };
    for (name, key, s) in [
        ("zenoh udp/", "ratio_zenoh_over_udp", sz),
        ("zenoh quic/", "ratio_zenoh_quic_over_udp", sq),
    ] {
        let q = &r[key];
        t += &format!(
            "ratio {name} over plain UDP: p50 {}, p99 {}, p99.9 {}; target p50 <= 250 µs: {}\n",
            f(&q["p50"]),
            f(&q["p99"]),
            f(&q["p999"]),
            met(s)
        );
    }
    let c = &r["cyclictest_1khz"];
    match c.get("summary_us") {
        Some(s) => {
            t += &format!(
                "cyclictest 1 kHz, same run ({} cycles): p50 {} µs, p99 {}, p99.9 {}, max {}\n",
                c["cycles"], s["p50_us"], s["p99_us"], s["p999_us"], s["max_us"]
            )
        }
        None => t += &format!("cyclictest: {}\n", c["error"].as_str().unwrap_or("not run")),
    }
    for n in r["notes"].as_array().into_iter().flatten() {
        t += &format!("note: {}\n", n.as_str().unwrap_or(""));
    }
    t
}
