//! The split soak (`quadctl soak --split`, root; issue 15): the run split as across two
//! hosts, the plant side (`quadctl run --role plant`: plant-sim, sensors, its bridge) in one
//! network namespace and this process's controller side (the soak's supervisor and hook,
//! rt-controller, its bridge) in another, joined by a veth pair over Zenoh UDP. On the
//! controller's side the link goes through a delaying relay (at 0 delay until a fault says
//! otherwise). The schedule's `link` faults act on that link with the mechanisms the link
//! tests use: an nftables rule that drops everything (cut), `numgen random` rules that drop
//! a share of the packets on arrival (loss), the relay holding each datagram (delayed).

use crate::netns::{DelayRelay, NetnsGuard, NetnsPair, RelayStats, ADDR_A};
use anyhow::{bail, Context, Result};
use sensors::faults::{Fault, FaultKind};
use serde::Serialize;
use serde_json::Value;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// The plant side listens here (in its namespace).
pub const PLANT_PORT: u16 = 7447;
/// The relay listens here in the controller's namespace; the controller side connects to it.
pub const RELAY_LISTEN: &str = "127.0.0.1:7448";
/// The plant side's directory inside the soak's.
pub const PLANT_DIR: &str = "plant";
/// How long the sides wait for each other (s).
const JOIN_TIMEOUT_S: f64 = 60.0;

/// What one link fault did, measured when it ended.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LinkEffect {
    /// Loss: packets the rules dropped (both ways).
    pub lost_packets: Option<u64>,
    /// Delayed: datagrams held, and the hold p5/p50/p95 (ms), each way.
    pub held_to_plant: Option<HeldStats>,
    pub held_to_controller: Option<HeldStats>,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct HeldStats {
    pub datagrams: u64,
    pub p5_ms: f64,
    pub p50_ms: f64,
    pub p95_ms: f64,
}

impl HeldStats {
    fn of(s: &RelayStats) -> Self {
        Self {
            datagrams: s.datagrams,
            p5_ms: s.held_quantile_ms(0.05),
            p50_ms: s.held_quantile_ms(0.5),
            p95_ms: s.held_quantile_ms(0.95),
        }
    }
}

/// The split soak's link section of the report.
#[derive(Debug, Clone, Serialize)]
pub struct SplitReport {
    pub plant_dir: PathBuf,
    pub link: String,
    /// The plant side's exit (None while it runs).
    pub plant_exit: Option<String>,
    pub lost_packets: u64,
    /// The relay's holds over the whole soak, each way.
    pub relay_to_plant: Option<HeldStats>,
    pub relay_to_controller: Option<HeldStats>,
}

/// The two namespaces, the relay and the plant side; removed (the plant side killed if it
/// still runs) on drop.
pub struct SplitLink {
    // Dropped in order: the relay's threads, the plant side, then the namespaces.
    relay: DelayRelay,
    plant: Option<Child>,
    net: NetnsPair,
    pub plant_dir: PathBuf,
    plant_log: PathBuf,
    pub lost_packets: u64,
    whole: (RelayStats, RelayStats),
    plant_exit: Option<String>,
}

impl SplitLink {
    /// The namespaces and relay made, the plant side started in its namespace with
    /// `scenario_toml` (the soak's effective scenario), and waited for until it listens.
    pub fn start(out: &Path, scenario_toml: &str, bin_dir: Option<&Path>) -> Result<Self> {
        if !crate::netns::is_root() {
            bail!("--split: needs root (it makes two network namespaces and a veth pair)");
        }
        let net = NetnsPair::new().map_err(anyhow::Error::msg)?;
        let listen: SocketAddr = RELAY_LISTEN.parse().context("relay address")?;
        let up: SocketAddr = format!("{ADDR_A}:{PLANT_PORT}")
            .parse()
            .context("plant address")?;
        let relay = DelayRelay::start(&net.b, listen, up, Duration::ZERO, Duration::ZERO, 1)
            .context("the link's relay in the controller's namespace")?;
        let plant_dir = out.join(PLANT_DIR);
        std::fs::create_dir_all(&plant_dir)
            .with_context(|| format!("cannot create {}", plant_dir.display()))?;
        let scen = crate::report::write_atomic(out, "plant-side.toml", scenario_toml.as_bytes())?;
        let exe = std::env::current_exe().context("cannot find the quadctl executable")?;
        let plant_log = out.join("plant-side.log");
        let log = std::fs::File::create(&plant_log)
            .with_context(|| format!("cannot create {}", plant_log.display()))?;
        let mut cmd = net.exec(&net.a, &exe);
        cmd.args(["run", "--role", "plant", "--join-timeout"])
            .arg(format!("{JOIN_TIMEOUT_S}"))
            .arg("--scenario")
            .arg(&scen)
            .arg("--out")
            .arg(&plant_dir)
            .arg("--listen")
            .arg(format!("udp/{ADDR_A}:{PLANT_PORT}"));
        if let Some(b) = bin_dir {
            cmd.arg("--bin-dir").arg(b);
        }
        let child = cmd
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .context("cannot start the plant side")?;
        let mut s = Self {
            relay,
            plant: Some(child),
            net,
            plant_dir,
            plant_log,
            lost_packets: 0,
            whole: Default::default(),
            plant_exit: None,
        };
        s.wait_for_plant_side()?;
        Ok(s)
    }

    /// The plant side's offer is written once its bridge's session is open; then half a
    /// second for the listener.
    fn wait_for_plant_side(&mut self) -> Result<()> {
        let offer = self.plant_dir.join("proc/session.offer.json");
        let t = Instant::now();
        while !offer.exists() {
            if let Some(c) = self.plant.as_mut() {
                if let Some(st) = c.try_wait()? {
                    bail!(
                        "the plant side ended ({st}) before it listened; its log {}:\n{}",
                        self.plant_log.display(),
                        self.log_tail()
                    );
                }
            }
            if t.elapsed() > Duration::from_secs_f64(JOIN_TIMEOUT_S) {
                bail!(
                    "the plant side did not listen within {JOIN_TIMEOUT_S} s; its log {}:\n{}",
                    self.plant_log.display(),
                    self.log_tail()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(500));
        Ok(())
    }

    fn log_tail(&self) -> String {
        let t = std::fs::read_to_string(&self.plant_log).unwrap_or_default();
        let lines: Vec<&str> = t.lines().collect();
        lines[lines.len().saturating_sub(20)..].join("\n")
    }

    /// The controller side's endpoint (the relay, in the controller's namespace).
    pub fn connect(&self) -> String {
        format!("udp/{RELAY_LISTEN}")
    }

    /// Moves the calling thread into the controller's namespace until the guard drops: the
    /// supervisor and what it spawns (the bridge, rt-controller) run there.
    pub fn enter_controller_side(&self) -> Result<NetnsGuard> {
        NetnsGuard::enter(&self.net.b).context("entering the controller's namespace")
    }

    pub fn describe(&self) -> String {
        format!(
            "veth pair between network namespaces {} (plant side, udp/{ADDR_A}:{PLANT_PORT}) and {} (controller side, through the relay at {RELAY_LISTEN})",
            self.net.a, self.net.b
        )
    }

    /// Starts fault `f` on the link.
    pub fn begin(&mut self, f: &Fault) -> Result<(), String> {
        match f.kind {
            FaultKind::Cut => self.net.link(false),
            FaultKind::Loss => self.net.lose_fraction(f.value),
            FaultKind::Delayed => {
                self.absorb_relay_stats();
                self.relay.set_delay(
                    Duration::from_secs_f64(f.value),
                    Duration::from_secs_f64(f.jitter),
                );
                Ok(())
            }
            k => Err(format!("`{}` is not a link fault", k.name())),
        }
    }

    /// Ends fault `f` on the link; what it did.
    pub fn end(&mut self, f: &Fault) -> Result<LinkEffect, String> {
        let mut e = LinkEffect::default();
        match f.kind {
            FaultKind::Cut => self.net.link(true)?,
            FaultKind::Loss => {
                let n = self.net.stop_losing()?;
                self.lost_packets += n;
                e.lost_packets = Some(n);
            }
            FaultKind::Delayed => {
                self.relay.set_delay(Duration::ZERO, Duration::ZERO);
                let (up, down) = self.absorb_relay_stats();
                e.held_to_plant = Some(HeldStats::of(&up));
                e.held_to_controller = Some(HeldStats::of(&down));
            }
            k => return Err(format!("`{}` is not a link fault", k.name())),
        }
        Ok(e)
    }

    /// The relay's statistics since the last call, added to the whole soak's.
    fn absorb_relay_stats(&mut self) -> (RelayStats, RelayStats) {
        let (up, down) = self.relay.take_stats();
        for (w, s) in [(&mut self.whole.0, &up), (&mut self.whole.1, &down)] {
            w.datagrams += s.datagrams;
            // Same bounds: adding cannot fail.
            let _ = w.held_ns.add(&s.held_ns);
        }
        (up, down)
    }

    /// Waits for the plant side's end (it ends with the run; stopped after `limit`) and
    /// returns its timing.json.
    pub fn finish(&mut self, limit: Duration) -> Option<Value> {
        if let Some(mut c) = self.plant.take() {
            let st = wait_or_stop(&mut c, limit);
            self.plant_exit = Some(match st {
                Some(s) if s.success() => "ok".to_string(),
                Some(s) => format!("{s} (log {})", self.plant_log.display()),
                None => "unknown".to_string(),
            });
        }
        let b = std::fs::read(self.plant_dir.join("timing.json")).ok()?;
        serde_json::from_slice(&b).ok()
    }

    pub fn report(&mut self) -> SplitReport {
        self.absorb_relay_stats();
        let held = |s: &RelayStats| (s.datagrams > 0).then(|| HeldStats::of(s));
        SplitReport {
            plant_dir: self.plant_dir.clone(),
            link: self.describe(),
            plant_exit: self.plant_exit.clone(),
            lost_packets: self.lost_packets,
            relay_to_plant: held(&self.whole.0),
            relay_to_controller: held(&self.whole.1),
        }
    }
}

/// `c`'s exit within `limit`; else SIGTERM (its supervisor stops its processes and writes its
/// reports), and SIGKILL 10 s later.
fn wait_or_stop(c: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let wait = |c: &mut Child, limit: Duration| {
        let t = Instant::now();
        loop {
            match c.try_wait() {
                Ok(Some(st)) => return Some(st),
                Ok(None) if t.elapsed() < limit => std::thread::sleep(Duration::from_millis(50)),
                _ => return None,
            }
        }
    };
    if let Some(st) = wait(c, limit) {
        return Some(st);
    }
    // SAFETY: a plain signal to our own child's pid.
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    if let Some(st) = wait(c, Duration::from_secs(10)) {
        return Some(st);
    }
    let _ = c.kill();
    c.wait().ok()
}

impl Drop for SplitLink {
    fn drop(&mut self) {
        if let Some(c) = self.plant.as_mut() {
            wait_or_stop(c, Duration::ZERO);
        }
    }
}
