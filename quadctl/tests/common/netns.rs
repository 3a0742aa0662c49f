//! Two Linux network namespaces joined by a veth pair, for the split-run tests of issue 15
//! (root only), and what the tests do to the link between them: cut it, lose a share of its
//! packets (nftables `numgen random`), delay it (netem where the kernel has it, else a
//! delaying UDP relay in the controller's namespace). The mechanisms are `quadctl::netns`'s
//! (the split soak injects its link faults with the same); here they panic on failure, as a
//! test's set-up should. Addresses only inside the namespaces, which are removed on drop with
//! their veth ends.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub use quadctl::netns::is_root;
// Each test binary uses some of them.
#[allow(unused_imports)]
pub use quadctl::netns::{DelayRelay, ADDR_A, ADDR_A_TO_C, ADDR_B, ADDR_C};

/// The library's pair with the tests' panicking API.
pub struct NetnsPair(quadctl::netns::NetnsPair);

impl std::ops::Deref for NetnsPair {
    type Target = quadctl::netns::NetnsPair;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl NetnsPair {
    pub fn new() -> Option<Self> {
        quadctl::netns::NetnsPair::new()
            .map_err(|e| eprintln!("{e}"))
            .ok()
            .map(Self)
    }

    /// For a link test: None (said why) when not root; the pair, with nftables checked to be
    /// installed, when root; a panic when root cannot make them (a broken set-up, not a skip).
    pub fn for_link_test() -> Option<Self> {
        if !is_root() {
            eprintln!("not root: network namespaces cannot be made here; not exercised");
            return None;
        }
        let net = quadctl::netns::NetnsPair::new().unwrap_or_else(|e| {
            panic!("root, yet the namespaces and veth pair could not be made: {e}")
        });
        assert!(
            Command::new("nft")
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success()),
            "nft is missing: `apt-get install nftables` (.ci/run installs it)"
        );
        Some(Self(net))
    }

    pub fn add_outsider(&mut self) {
        self.0.add_outsider().expect("the outsider's namespace");
    }

    /// Cuts the link or restores it ([`quadctl::netns::NetnsPair::link`]).
    pub fn link(&self, up: bool) {
        self.0.link(up).expect("the link's nftables rule");
    }

    /// The controller side's (b's) interface down or up
    /// ([`quadctl::netns::NetnsPair::interface`]).
    pub fn interface(&self, up: bool) {
        self.0.interface(up).expect("ip link set");
    }

    /// Drops `percent` % of the packets each way, on arrival.
    pub fn lose(&self, percent: u32) {
        self.0.lose(percent).expect("the loss rules");
    }

    /// Packets the loss rules dropped (both ways).
    pub fn lost_packets(&self) -> u64 {
        self.0.lost_packets().expect("the loss rules' counters")
    }

    /// netem delay on both veth ends if this kernel has netem; false (nothing changed) if not.
    pub fn netem_delay(&self, delay_ms: u32, jitter_ms: u32) -> bool {
        self.0.netem_delay(delay_ms, jitter_ms).expect("netem")
    }

    /// Starts one side of a split run (`quadctl` with `args`) in namespace `ns`, its output
    /// kept for the end.
    pub fn side<I, S>(&self, ns: &str, program: &Path, args: I) -> Side
    where
        I: IntoIterator<Item = S>,
        S: AsRef<std::ffi::OsStr>,
    {
        Side(Some(
            self.0
                .exec(ns, program)
                .args(args)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("a side of the split run starts"),
        ))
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
