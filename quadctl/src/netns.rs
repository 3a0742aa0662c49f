//! Linux network namespaces as the split-run tests and the bridge bench make them (root):
//! `ip` commands that say only whether they worked.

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
