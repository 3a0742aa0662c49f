//! Two network namespaces joined by a veth pair, and what the link tests and the split soak
//! do to the link between them: cut it and lose a share of its packets (nftables rules inside
//! the namespaces), delay it (netem where the kernel has it; else [`super::DelayRelay`]).
//! Addresses only inside the namespaces, which are removed on drop with their veth ends.

use super::ip;
use std::process::{Command, Stdio};

/// The plant side's address (namespace `a`) and the controller side's (namespace `b`).
pub const ADDR_A: &str = "10.213.0.1";
pub const ADDR_B: &str = "10.213.0.2";
/// The plant side's address towards the outsider (namespace `c`), and the outsider's.
pub const ADDR_A_TO_C: &str = "10.213.1.1";
pub const ADDR_C: &str = "10.213.1.2";

/// Two namespaces and the veth pair between them; removed on drop (with the veth inside).
pub struct NetnsPair {
    pub a: String,
    pub b: String,
    pub veth_a: String,
    pub veth_b: String,
    /// A third namespace on a veth pair of its own to `a` ([`NetnsPair::add_outsider`]).
    pub c: Option<String>,
}

/// The nftables table of the cut and of the loss.
const CUT_TABLE: &str = "qccut";
const LOSS_TABLE: &str = "qcloss";

impl NetnsPair {
    /// Namespaces named after this process (`qca<pid>`, `qcb<pid>`); an error says which
    /// step failed (root? iproute2?).
    pub fn new() -> Result<Self, String> {
        let id = std::process::id();
        let p = Self {
            a: format!("qca{id}"),
            b: format!("qcb{id}"),
            veth_a: format!("qva{id}"),
            veth_b: format!("qvb{id}"),
            c: None,
        };
        let addr = |ns: &str, a: &str, dev: &str| {
            ip(&["-n", ns, "addr", "add", &format!("{a}/30"), "dev", dev])
        };
        let steps: [(&str, bool); 10] = [
            ("netns add a", ip(&["netns", "add", &p.a])),
            ("netns add b", ip(&["netns", "add", &p.b])),
            (
                "veth pair",
                ip(&[
                    "link", "add", &p.veth_a, "type", "veth", "peer", "name", &p.veth_b,
                ]),
            ),
            ("veth to a", ip(&["link", "set", &p.veth_a, "netns", &p.a])),
            ("veth to b", ip(&["link", "set", &p.veth_b, "netns", &p.b])),
            ("address in a", addr(&p.a, ADDR_A, &p.veth_a)),
            ("address in b", addr(&p.b, ADDR_B, &p.veth_b)),
            (
                "veth up in a",
                ip(&["-n", &p.a, "link", "set", &p.veth_a, "up"]),
            ),
            (
                "veth up in b",
                ip(&["-n", &p.b, "link", "set", &p.veth_b, "up"]),
            ),
            (
                "loopback up",
                ip(&["-n", &p.a, "link", "set", "lo", "up"])
                    && ip(&["-n", &p.b, "link", "set", "lo", "up"]),
            ),
        ];
        // The steps ran in order (an array's elements are evaluated in order); the first that
        // failed is the one to name. What was made is removed by the drop.
        if let Some((what, _)) = steps.iter().find(|s| !s.1) {
            return Err(format!(
                "network namespaces {} and {}: `ip` failed at `{what}` (root and iproute2 needed)",
                p.a, p.b
            ));
        }
        Ok(p)
    }

    /// A third namespace `c`, joined to `a` (the plant side) by a veth pair of its own: a host
    /// on the plant's network that is no part of the run.
    pub fn add_outsider(&mut self) -> Result<(), String> {
        let id = std::process::id();
        let (c, va, vc) = (format!("qcc{id}"), format!("qxa{id}"), format!("qxc{id}"));
        if !ip(&["netns", "add", &c]) {
            return Err(format!("netns add {c}"));
        }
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
        if ok {
            Ok(())
        } else {
            Err(format!("the outsider's veth pair {va}/{vc}"))
        }
    }

    /// `nft` in namespace `ns`.
    fn nft_in(&self, ns: &str, rules: &str) -> Result<(), String> {
        let o = Command::new("ip")
            .args(["netns", "exec", ns, "nft", rules])
            .stdout(Stdio::null())
            .output()
            .map_err(|e| format!("nft in {ns}: {e} (apt-get install nftables)"))?;
        if o.status.success() {
            Ok(())
        } else {
            Err(format!(
                "nft in {ns} ({rules}): {}",
                String::from_utf8_lossy(&o.stderr).trim()
            ))
        }
    }

    /// Cuts the link (every packet in or out of the plant side's veth dropped) or restores it.
    /// Not `ip link set down`: a downed interface fails the sends, and Zenoh closes a UDP link
    /// whose send fails (found: no recovery within 10 s); over TCP the retransmission backoff
    /// delays the stream by up to the next retransmission after the link returns (0.4 s and
    /// more after a 1 s cut, long enough for the blind failsafe to switch the motors off).
    pub fn link(&self, up: bool) -> Result<(), String> {
        let v = &self.veth_a;
        if up {
            self.nft_in(&self.a, &format!("delete table inet {CUT_TABLE}"))
        } else {
            self.nft_in(
                &self.a,
                &format!(
                    "add table inet {CUT_TABLE}; \
                     add chain inet {CUT_TABLE} o {{ type filter hook output priority 0 ; policy accept ; }}; \
                     add rule inet {CUT_TABLE} o oifname {v} drop; \
                     add chain inet {CUT_TABLE} i {{ type filter hook input priority 0 ; policy accept ; }}; \
                     add rule inet {CUT_TABLE} i iifname {v} drop"
                ),
            )
        }
    }

    /// Takes namespace b's end of the veth down or brings it back up, as a cable pulled from
    /// that host and plugged in again would: both ends lose their carrier, b's address stays
    /// and its route returns with the link.
    pub fn interface(&self, up: bool) -> Result<(), String> {
        let state = if up { "up" } else { "down" };
        if ip(&["-n", &self.b, "link", "set", &self.veth_b, state]) {
            Ok(())
        } else {
            Err(format!(
                "ip -n {} link set {} {state} failed",
                self.b, self.veth_b
            ))
        }
    }

    /// Drops `percent` % of the packets each way ([`NetnsPair::lose_fraction`]).
    pub fn lose(&self, percent: u32) -> Result<(), String> {
        self.lose_fraction(percent as f64 / 100.0)
    }

    /// Drops a `fraction` (0..=1) of the packets each way, each packet on its own draw
    /// (nftables `numgen random`, in millionths), on arrival: an input rule on each side's
    /// veth. Not on the way out: a packet an output rule drops fails its `sendto` (EPERM), and
    /// Zenoh closes a UDP link whose send fails (found: 90 % of the frames lost while it
    /// reconnected), which a lossy cable never does.
    pub fn lose_fraction(&self, fraction: f64) -> Result<(), String> {
        if !(fraction.is_finite() && (0.0..=1.0).contains(&fraction)) {
            return Err(format!(
                "loss fraction {fraction}: out of range (allowed: 0 <= fraction <= 1)"
            ));
        }
        let ppm = (fraction * 1e6).round() as u64;
        for (ns, v) in [(&self.a, &self.veth_a), (&self.b, &self.veth_b)] {
            self.nft_in(
                ns,
                &format!(
                    "add table inet {LOSS_TABLE}; \
                     add chain inet {LOSS_TABLE} i {{ type filter hook input priority 0 ; policy accept ; }}; \
                     add rule inet {LOSS_TABLE} i iifname {v} numgen random mod 1000000 < {ppm} counter drop"
                ),
            )?;
        }
        Ok(())
    }

    /// Removes the loss rules; returns the packets they dropped (both ways).
    pub fn stop_losing(&self) -> Result<u64, String> {
        let n = self.lost_packets()?;
        for ns in [&self.a, &self.b] {
            self.nft_in(ns, &format!("delete table inet {LOSS_TABLE}"))?;
        }
        Ok(n)
    }

    /// Packets the loss rules dropped (both ways), from their counters.
    pub fn lost_packets(&self) -> Result<u64, String> {
        let mut total = 0;
        for ns in [&self.a, &self.b] {
            let o = Command::new("ip")
                .args([
                    "netns", "exec", ns, "nft", "list", "table", "inet", LOSS_TABLE,
                ])
                .output()
                .map_err(|e| format!("nft in {ns}: {e}"))?;
            if !o.status.success() {
                return Err(format!(
                    "nft list table inet {LOSS_TABLE} in {ns}: {}",
                    String::from_utf8_lossy(&o.stderr).trim()
                ));
            }
            let t = String::from_utf8_lossy(&o.stdout).into_owned();
            total += t
                .split_whitespace()
                .collect::<Vec<_>>()
                .windows(2)
                .filter(|w| w[0] == "packets")
                .filter_map(|w| w[1].parse::<u64>().ok())
                .sum::<u64>();
        }
        Ok(total)
    }

    /// netem delay `delay ± jitter` on both veth ends (each way), if this kernel has netem;
    /// Ok(false) (nothing changed) if not.
    pub fn netem_delay(&self, delay_ms: u32, jitter_ms: u32) -> Result<bool, String> {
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
            return Ok(false);
        }
        if !add(&self.b, &self.veth_b) {
            return Err("netem on one end of the veth and not the other".into());
        }
        Ok(true)
    }

    /// `program` to be run inside namespace `ns` (`ip netns exec`).
    pub fn exec(&self, ns: &str, program: &std::path::Path) -> Command {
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
