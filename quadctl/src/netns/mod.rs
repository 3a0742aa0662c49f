//! Linux network namespaces as the split-run tests, the split soak and the bridge bench make
//! them (root): `ip` commands that say only whether they worked, a pair of namespaces joined
//! by a veth pair with what can be done to the link between them ([`NetnsPair`]: cut it, lose
//! a share of its packets), and a relay that delays it ([`DelayRelay`]).

pub mod delay_relay;
pub mod pair;

pub use delay_relay::{DelayRelay, RelayStats};
pub use pair::{NetnsPair, ADDR_A, ADDR_A_TO_C, ADDR_B, ADDR_C};

use std::os::fd::AsRawFd;
use std::process::{Command, Stdio};

pub fn is_root() -> bool {
    // SAFETY: no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// `ip <args>`, its errors silenced: whether it succeeded.
pub fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn setns(f: &std::fs::File, what: &str) -> std::io::Result<()> {
    // SAFETY: a valid namespace file descriptor; setns moves only the calling thread.
    if unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
        let e = std::io::Error::last_os_error();
        return Err(std::io::Error::new(e.kind(), format!("setns {what}: {e}")));
    }
    Ok(())
}

/// Moves the calling thread (only it) into network namespace `ns`. What it spawns from then
/// on (threads, processes) starts there too.
pub fn enter(ns: &str) -> std::io::Result<()> {
    let path = format!("/var/run/netns/{ns}");
    let f = std::fs::File::open(&path)
        .map_err(|e| std::io::Error::new(e.kind(), format!("{path}: {e}")))?;
    setns(&f, &path)
}

/// The calling thread inside a namespace until the guard drops; then back in the one it was
/// in.
pub struct NetnsGuard {
    home: std::fs::File,
}

impl NetnsGuard {
    pub fn enter(ns: &str) -> std::io::Result<Self> {
        let home = std::fs::File::open("/proc/thread-self/ns/net")?;
        enter(ns)?;
        Ok(Self { home })
    }
}

impl Drop for NetnsGuard {
    fn drop(&mut self) {
        if let Err(e) = setns(&self.home, "back to the original namespace") {
            eprintln!("quadctl: {e}");
        }
    }
}
