//! Two Linux network namespaces joined by a veth pair, for the split-run tests of issue 15
//! (root only), and what the tests do to the link between them: cut it, lose a share of its
//! packets (nftables `numgen random`), delay it (netem where the kernel has it, else a
//! delaying UDP relay in the controller's namespace). Addresses only inside the namespaces,
//! which are removed on drop with their veth ends.

use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub use quadctl::netns::is_root;

use quadctl::netns::ip;

/// The plant side's address (namespace `a`) and the controller side's (namespace `b`).
pub const ADDR_A: &str = "10.213.0.1";
pub const ADDR_B: &str = "10.213.0.2";

/// Two namespaces and the veth pair between them; removed on drop (with the veth inside).
pub struct NetnsPair {
    pub a: String,
    pub b: String,
    pub veth_a: String,
    pub veth_b: String,
    /// A third namespace on a veth pair of its own to `a` ([`NetnsPair::add_outsider`]).
    pub c: Option<String>,
}

/// The plant side's address towards the outsider (namespace `c`), and the outsider's.
pub const ADDR_A_TO_C: &str = "10.213.1.1";
pub const ADDR_C: &str = "10.213.1.2";

impl NetnsPair {
    pub fn new() -> Option<Self> {
        let id = std::process::id();
        let p = Self {
            a: format!("qca{id}"),
            b: format!("qcb{id}"),
            veth_a: format!("qva{id}"),
            veth_b: format!("qvb{id}"),
            c: None,
        };
        let ok = ip(&["netns", "add", &p.a])
            && ip(&["netns", "add", &p.b])
            && ip(&[
                "link", "add", &p.veth_a, "type", "veth", "peer", "name", &p.veth_b,
            ])
            && ip(&["link", "set", &p.veth_a, "netns", &p.a])
            && ip(&["link", "set", &p.veth_b, "netns", &p.b])
            && ip(&[
                "-n",
                &p.a,
                "addr",
                "add",
                &format!("{ADDR_A}/30"),
                "dev",
                &p.veth_a,
            ])
            && ip(&[
                "-n",
                &p.b,
                "addr",
                "add",
                &format!("{ADDR_B}/30"),
                "dev",
                &p.veth_b,
            ])
            && ip(&["-n", &p.a, "link", "set", &p.veth_a, "up"])
            && ip(&["-n", &p.b, "link", "set", &p.veth_b, "up"])
            && ip(&["-n", &p.a, "link", "set", "lo", "up"])
            && ip(&["-n", &p.b, "link", "set", "lo", "up"]);
        if !ok {
            // What was made is removed by the drop.
            drop(p);
            return None;
        }
        Some(p)
    }

    /// A third namespace `c`, joined to `a` (the plant side) by a veth pair of its own: a host
    /// on the plant's network that is no part of the run.
    pub fn add_outsider(&mut self) {
        let id = std::process::id();
        let (c, va, vc) = (format!("qcc{id}"), format!("qxa{id}"), format!("qxc{id}"));
        assert!(ip(&["netns", "add", &c]), "netns add {c}");
        self.c = Some(c.clone());
        let ok = ip(&["link", "add", &va, "type", "veth", "peer", "name", &vc])
            && ip(&["link", "set", &va, "netns", &self.a])
            && ip(&["link", "set", &vc, "netns", &c])
            && ip(&[
                "-n",
                &self.a,
                "addr",
                "add",
                &format!("{ADDR_A_TO_C}/30"),
                "dev",
                &va,
            ])
            && ip(&["-n", &c, "addr", "add", &format!("{ADDR_C}/30"), "dev", &vc])
            && ip(&["-n", &self.a, "link", "set", &va, "up"])
            && ip(&["-n", &c, "link", "set", &vc, "up"])
            && ip(&["-n", &c, "link", "set", "lo", "up"]);
        assert!(ok, "the outsider's veth pair");
    }

    /// For a link test: None (said why) when not root; the pair, with nftables checked to be
    /// installed, when root; a panic when root cannot make them (a broken set-up, not a skip).
    pub fn for_link_test() -> Option<Self> {
        if !is_root() {
            eprintln!("not root: network namespaces cannot be made here; not exercised");
            return None;
        }
        let net = Self::new().expect(
            "root, yet the namespaces and veth pair could not be made (is iproute2 installed?)",
        );
        assert!(
            Command::new("nft")
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success()),
            "nft is missing: `apt-get install nftables` (.ci/run installs it)"
        );
        Some(net)
    }

    /// `nft` in namespace `ns`, asserted to succeed.
    fn nft_in(&self, ns: &str, rules: &str) {
        let ok = Command::new("ip")
            .args(["netns", "exec", ns, "nft", rules])
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "nft in {ns}: {rules}");
    }

    /// `nft` in namespace `a` (the plant side).
    fn nft(&self, rules: &str) {
        self.nft_in(&self.a, rules)
    }

    /// Cuts the link (every packet in or out of the plant side's veth dropped) or restores it.
    /// Not `ip link set down`: a downed interface fails the sends, and Zenoh closes a UDP link
    /// whose send fails (found: no recovery within 10 s); over TCP the retransmission backoff
    /// delays the stream by up to the next retransmission after the link returns (0.4 s and
    /// more after a 1 s cut, long enough for the blind failsafe to switch the motors off).
    pub fn link(&self, up: bool) {
        let v = &self.veth_a;
        if up {
            self.nft("delete table inet qccut");
        } else {
            self.nft(&format!(
                "add table inet qccut; \
                 add chain inet qccut o {{ type filter hook output priority 0 ; policy accept ; }}; \
                 add rule inet qccut o oifname {v} drop; \
                 add chain inet qccut i {{ type filter hook input priority 0 ; policy accept ; }}; \
                 add rule inet qccut i iifname {v} drop"
            ));
        }
    }

    /// Drops `percent` % of the packets each way, each packet on its own draw (nftables
    /// `numgen random`), on arrival: an input rule on each side's veth. Not on the way out: a
    /// packet an output rule drops fails its `sendto` (EPERM), and Zenoh closes a UDP link
    /// whose send fails (found: 90 % of the frames lost while it reconnected), which a lossy
    /// cable never does.
    pub fn lose(&self, percent: u32) {
        for (ns, v) in [(&self.a, &self.veth_a), (&self.b, &self.veth_b)] {
            self.nft_in(
                ns,
                &format!(
                    "add table inet qcloss; \
                     add chain inet qcloss i {{ type filter hook input priority 0 ; policy accept ; }}; \
                     add rule inet qcloss i iifname {v} numgen random mod 100 < {percent} counter drop"
                ),
            );
        }
    }

    /// Packets the loss rules dropped (both ways), from their counters.
    pub fn lost_packets(&self) -> u64 {
        [&self.a, &self.b]
            .into_iter()
            .map(|ns| {
                let o = Command::new("ip")
                    .args([
                        "netns", "exec", ns, "nft", "list", "table", "inet", "qcloss",
                    ])
                    .output()
                    .expect("nft runs");
                let t = String::from_utf8_lossy(&o.stdout).into_owned();
                t.split_whitespace()
                    .collect::<Vec<_>>()
                    .windows(2)
                    .filter(|w| w[0] == "packets")
                    .filter_map(|w| w[1].parse::<u64>().ok())
                    .sum::<u64>()
            })
            .sum()
    }

    /// netem delay `delay ± jitter` on both veth ends (each way), if this kernel has netem;
    /// false (nothing changed) if not.
    pub fn netem_delay(&self, delay_ms: u32, jitter_ms: u32) -> bool {
        let add = |ns: &str, dev: &str| {
            Command::new("ip")
                .args([
                    "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root",
                ])
                .args(["netem", "delay"])
                .arg(format!("{delay_ms}ms"))
                .arg(format!("{jitter_ms}ms"))
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        };
        if !add(&self.a, &self.veth_a) {
            return false;
        }
        assert!(
            add(&self.b, &self.veth_b),
            "netem on one end of the veth and not the other"
        );
        true
    }

    /// Starts one side of a split run (`quadctl` with `args`) in namespace `ns`, its output
    /// kept for the end.
    pub fn side<I, S>(&self, ns: &str, program: &Path, args: I) -> Side
    where
        I: IntoIterator<Item = S>,
        S: AsRef<std::ffi::OsStr>,
    {
        Side(Some(
            self.exec(ns, program)
                .args(args)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("a side of the split run starts"),
        ))
    }

    pub fn exec(&self, ns: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program);
        c
    }
}

impl Drop for NetnsPair {
    fn drop(&mut self) {
        ip(&["netns", "del", &self.a]);
        ip(&["netns", "del", &self.b]);
        if let Some(c) = &self.c {
            ip(&["netns", "del", c]);
        }
    }
}

/// Kills a side still running when the test fails early.
pub struct Side(pub Option<Child>);

impl Side {
    /// The child, for its end (once).
    pub fn take(&mut self) -> Child {
        self.0.take().expect("the side's child, taken once")
    }

    /// Waits for this (plant) side after the controller side's `ctrl` ended: both succeeded.
    pub fn both_succeeded(&mut self, ctrl: &std::process::Output) {
        let p = self.take().wait_with_output().expect("the plant side ends");
        assert!(
            ctrl.status.success(),
            "controller side: {}",
            super::text(ctrl)
        );
        assert!(p.status.success(), "plant side: {}", super::text(&p));
    }
}

impl Drop for Side {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// What the delaying relay did, per direction.
#[derive(Debug, Default, Clone)]
pub struct RelayStats {
    pub datagrams: u64,
    /// Held (receive to send, ns), every datagram: the delay the link added.
    pub held_ns: Vec<u64>,
}

impl RelayStats {
    pub fn held_quantile_ms(&self, q: f64) -> f64 {
        if self.held_ns.is_empty() {
            return f64::NAN;
        }
        let mut v = self.held_ns.clone();
        v.sort_unstable();
        let i = ((v.len() - 1) as f64 * q).round() as usize;
        v[i] as f64 * 1e-6
    }
}

/// A UDP relay inside a namespace that holds every datagram for `base ± jitter` (uniform,
/// each datagram its own draw), in order, as a link whose queueing delay varies does: the
/// delay this kernel's missing netem would add. Each way has a receiving thread and a sending
/// one that sleeps until each datagram is due (the kernel's high-resolution sleep; a socket
/// timeout would be rounded to ticks, milliseconds on this VM).
pub struct DelayRelay {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    pub to_upstream: Arc<Mutex<RelayStats>>,
    pub to_client: Arc<Mutex<RelayStats>>,
}

/// Enters network namespace `ns` on this thread (only this thread).
fn enter_netns(ns: &str) -> std::io::Result<()> {
    let f = std::fs::File::open(format!("/var/run/netns/{ns}"))?;
    use std::os::fd::AsRawFd;
    // SAFETY: a valid namespace file descriptor; affects the calling thread only.
    if unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// xorshift64*: the relay's draws (seeded: a rerun draws the same delays).
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
}

type Due = (Instant, Instant, Vec<u8>);

impl DelayRelay {
    /// Listens on `listen` in namespace `ns` and relays to `upstream` (reached from `ns`);
    /// what comes back goes to the last client heard from.
    pub fn start(
        ns: &str,
        listen: SocketAddr,
        upstream: SocketAddr,
        base: Duration,
        jitter: Duration,
        seed: u64,
    ) -> std::io::Result<Self> {
        // The sockets are made in the namespace, by a thread that entered it; a socket stays
        // in its namespace whichever thread then uses it.
        let ns = ns.to_string();
        let (client, up) = std::thread::spawn(move || -> std::io::Result<_> {
            enter_netns(&ns)?;
            let client = UdpSocket::bind(listen)?;
            let up = UdpSocket::bind("0.0.0.0:0")?;
            up.connect(upstream)?;
            Ok((client, up))
        })
        .join()
        .map_err(|_| std::io::Error::other("the set-up thread panicked"))??;
        for s in [&client, &up] {
            s.set_read_timeout(Some(Duration::from_millis(50)))?;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let peer: Arc<Mutex<Option<SocketAddr>>> = Arc::default();
        let (to_upstream, to_client): (Arc<Mutex<RelayStats>>, Arc<Mutex<RelayStats>>) =
            (Arc::default(), Arc::default());
        let mut threads = Vec::new();
        let (client, up) = (Arc::new(client), Arc::new(up));
        for (dir, (rx_sock, tx_sock, stats)) in [
            (client.clone(), up.clone(), to_upstream.clone()),
            (up.clone(), client.clone(), to_client.clone()),
        ]
        .into_iter()
        .enumerate()
        {
            let (tx, rx) = mpsc::channel::<Due>();
            let (stop_r, peer_r) = (stop.clone(), peer.clone());
            let mut rng = Rng((seed ^ 0x9e37_79b9_7f4a_7c15_u64.wrapping_mul(dir as u64 + 1)) | 1);
            threads.push(std::thread::spawn(move || {
                let mut buf = vec![0u8; 65_536];
                let mut last_due = Instant::now();
                while !stop_r.load(Ordering::Relaxed) {
                    let (n, from) = match rx_sock.recv_from(&mut buf) {
                        Ok(v) => v,
                        Err(_) => continue,
                    };
                    let now = Instant::now();
                    if dir == 0 {
                        *peer_r.lock().expect("peer") = Some(from);
                    }
                    let d = base.as_secs_f64() + jitter.as_secs_f64() * (2.0 * rng.unit() - 1.0);
                    // In order: never before the one received before it.
                    let due = (now + Duration::from_secs_f64(d.max(0.0))).max(last_due);
                    last_due = due;
                    if tx.send((now, due, buf[..n].to_vec())).is_err() {
                        break;
                    }
                }
            }));
            let (stop_s, peer_s) = (stop.clone(), peer.clone());
            threads.push(std::thread::spawn(move || {
                while !stop_s.load(Ordering::Relaxed) {
                    let Ok((got, due, bytes)) = rx.recv_timeout(Duration::from_millis(50)) else {
                        continue;
                    };
                    let now = Instant::now();
                    if due > now {
                        std::thread::sleep(due - now);
                    }
                    let sent = if dir == 0 {
                        tx_sock.send(&bytes).is_ok()
                    } else {
                        let to = *peer_s.lock().expect("peer");
                        to.is_some_and(|to| tx_sock.send_to(&bytes, to).is_ok())
                    };
                    if sent {
                        let mut s = stats.lock().expect("stats");
                        s.datagrams += 1;
                        s.held_ns.push(got.elapsed().as_nanos() as u64);
                    }
                }
            }));
        }
        Ok(Self {
            stop,
            threads,
            to_upstream,
            to_client,
        })
    }
}

impl Drop for DelayRelay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// A run's events (`timing.json`): (scenario time, what).
pub fn events(t: &serde_json::Value) -> Vec<(f64, String)> {
    t["events"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|e| Some((e["t"].as_f64()?, e["what"].as_str()?.to_string())))
                .collect()
        })
        .unwrap_or_default()
}

/// Waits until the plant side in `plant_dir` listens: its offer is written once the bridge's
/// session is open; then half a second for the listener.
pub fn wait_for_plant_side(plant_dir: &Path) {
    wait_for_file(
        &plant_dir.join("proc/session.offer.json"),
        Duration::from_secs(60),
        "the plant side",
    );
    std::thread::sleep(Duration::from_millis(500));
}

/// Waits for `path` to appear (a side's progress file), at most `limit`.
pub fn wait_for_file(path: &Path, limit: Duration, what: &str) {
    let t = Instant::now();
    while !path.exists() {
        assert!(
            t.elapsed() < limit,
            "{what}: {} not written",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}
