//! The iceoryx2 domain of one run: its run id, its prefix (service names *and* file names),
//! and its root path, so a run's files are found, owned and removed as one set.
//!
//! Isolation and access: every run gets a private root directory (mode 0700, created by the
//! supervisor before any child starts) and an iceoryx2 file prefix of its own, so the shared
//! memory in `/dev/shm` and the static files under the root are named after the run. iceoryx2
//! creates its files owner-only (0600) unless its `dev_permissions` feature is on (it is not);
//! together with the private root a process of another user can neither open nor create a
//! service of the run.

use crate::names::{NameError, ServiceNames};
use crate::transport::Transport;
use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Longest path a Unix socket can have (`sun_path` less its terminating NUL).
pub const SOCKET_PATH_MAX: usize = 107;

/// Longest root a run with `prefix` can have: iceoryx2's event sockets are
/// `<root>/<prefix>_<id>.event` with an id of up to 39 digits (a u128).
pub fn max_root_len(prefix: &str) -> usize {
    SOCKET_PATH_MAX.saturating_sub(1 + prefix.len() + 1 + 39 + ".event".len())
}

/// Where POSIX shared memory lives on Linux.
pub const SHM_DIR: &str = "/dev/shm";

#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum RunEnvError {
    #[error(transparent)]
    Name(#[from] NameError),
    #[error(
        "ipc root {path:?}: {reason} (allowed: an absolute UTF-8 path of at most {max} bytes)"
    )]
    Root {
        path: String,
        reason: String,
        max: usize,
    },
    #[error("iceoryx2 node {name:?}: {detail}")]
    Node { name: String, detail: String },
}

/// Which side opens the domain. Only the supervisor cleans up dead nodes (a file-system scan
/// and unlinks: never in an RT loop).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Supervisor,
    Child,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunEnv {
    run_id: u64,
    names: ServiceNames,
    root: PathBuf,
}

impl RunEnv {
    /// `prefix` names the services and the files; `root` is the run's private directory.
    pub fn new(run_id: u64, prefix: &str, root: &Path) -> Result<Self, RunEnvError> {
        let names = ServiceNames::new(prefix)?;
        let shown = root.display().to_string();
        let max = max_root_len(prefix);
        let bad = |reason: &str| RunEnvError::Root {
            path: shown.clone(),
            reason: reason.to_string(),
            max,
        };
        if !root.is_absolute() {
            return Err(bad("not absolute"));
        }
        match root.to_str() {
            None => return Err(bad("not UTF-8")),
            Some(s) if s.len() > max => {
                return Err(bad(&format!(
                    "{} bytes long: the event sockets under it would exceed the {} bytes of a \
                     Unix socket path",
                    s.len(),
                    SOCKET_PATH_MAX
                )))
            }
            Some(_) => {}
        }
        Ok(Self {
            run_id,
            names,
            root: root.to_path_buf(),
        })
    }

    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    pub fn prefix(&self) -> &str {
        self.names.prefix()
    }

    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Prefix of every file iceoryx2 creates for this run.
    pub fn file_prefix(&self) -> String {
        format!("{}_", self.names.prefix())
    }

    /// The iceoryx2 configuration of the run for `role`.
    pub fn config(&self, role: Role) -> Result<Config, RunEnvError> {
        let mut c = Config::default();
        let mut root = self.root.display().to_string();
        if !root.ends_with('/') {
            root.push('/');
        }
        let path =
            iceoryx2::prelude::Path::new(root.as_bytes()).map_err(|e| RunEnvError::Root {
                path: root.clone(),
                reason: format!("{e:?}"),
                max: max_root_len(self.names.prefix()),
            })?;
        c.global.set_root_path(&path);
        c.global.prefix =
            FileName::new(self.file_prefix().as_bytes()).map_err(|e| RunEnvError::Root {
                path: root.clone(),
                reason: format!("file prefix: {e:?}"),
                max: max_root_len(self.names.prefix()),
            })?;
        let supervisor = role == Role::Supervisor;
        c.global.node.cleanup_dead_nodes_on_creation = supervisor;
        c.global.node.cleanup_dead_nodes_on_destruction = supervisor;
        c.global.service.cleanup_dead_nodes_on_open = supervisor;
        Ok(c)
    }

    /// A node of the run. iceoryx2's own signal handling is off: every process handles SIGINT
    /// and SIGTERM itself and drops its ports on the way out.
    pub fn node(&self, name: &str, role: Role) -> Result<Node<Transport>, RunEnvError> {
        let err = |detail: String| RunEnvError::Node {
            name: name.to_string(),
            detail,
        };
        let node_name = NodeName::new(name).map_err(|e| err(format!("{e:?}")))?;
        let config = self.config(role)?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Transport>()
            .map_err(|e| err(format!("{e:?}")))
    }

    /// Every file of the run: `/dev/shm/<file prefix>*` and everything under the root.
    pub fn files(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        let prefix = self.file_prefix();
        if let Ok(rd) = std::fs::read_dir(SHM_DIR) {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    out.push(e.path());
                }
            }
        }
        walk(&self.root, &mut out);
        out
    }

    /// Removes whatever is left of the run (after every process of it has exited): the shm
    /// files of its prefix and its root directory. Returns how many entries were removed.
    pub fn remove_files(&self) -> usize {
        let mut n = 0;
        let prefix = self.file_prefix();
        if let Ok(rd) = std::fs::read_dir(SHM_DIR) {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&prefix)
                    && std::fs::remove_file(e.path()).is_ok()
                {
                    n += 1;
                }
            }
        }
        let mut under = Vec::new();
        walk(&self.root, &mut under);
        if std::fs::remove_dir_all(&self.root).is_ok() {
            n += under.len() + 1;
        }
        n
    }

    /// Takes write access from group and others on every file of the run (iceoryx2 creates
    /// its per-node-name `global_mgmt` shared memory world-writable). Returns how many files
    /// were changed. Call it after the nodes are up.
    pub fn harden_files(&self) -> usize {
        use std::os::unix::fs::PermissionsExt;
        let mut n = 0;
        for f in self.files() {
            let Ok(m) = std::fs::symlink_metadata(&f) else {
                continue;
            };
            let mode = m.permissions().mode();
            if !m.file_type().is_symlink() && mode & 0o022 != 0 {
                let new = std::fs::Permissions::from_mode(mode & !0o022 & 0o7777);
                if std::fs::set_permissions(&f, new).is_ok() {
                    n += 1;
                }
            }
        }
        n
    }
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            walk(&p, out);
        }
        out.push(p);
    }
}

/// Outcome of a dead-node sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Cleanup {
    pub dead: usize,
    pub removed: usize,
    pub failed: usize,
}

/// Removes the resources of every dead node of the domain `config` (the supervisor's job).
pub fn cleanup_dead_nodes(config: &Config) -> Cleanup {
    let mut c = Cleanup::default();
    let mut dead = Vec::new();
    let _ = Node::<Transport>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    for view in dead {
        c.dead += 1;
        match view.try_remove_stale_resources() {
            Ok(()) => c.removed += 1,
            Err(_) => c.failed += 1,
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_carries_root_and_prefix() {
        let env = RunEnv::new(7, "quadtest", Path::new("/tmp/quadtest-root")).expect("env");
        let c = env.config(Role::Child).expect("config");
        assert_eq!(c.global.root_path().to_string(), "/tmp/quadtest-root/");
        assert_eq!(c.global.prefix.to_string(), "quadtest_");
        assert!(!c.global.node.cleanup_dead_nodes_on_creation);
        let s = env.config(Role::Supervisor).expect("config");
        assert!(s.global.node.cleanup_dead_nodes_on_creation);
        assert!(RunEnv::new(7, "quad", Path::new("relative")).is_err());
        assert!(RunEnv::new(7, "a/b", Path::new("/tmp")).is_err());
    }

    #[test]
    fn a_root_too_long_for_the_event_sockets_is_refused_by_name() {
        let prefix = "quad0123456789abcdef";
        let max = max_root_len(prefix);
        let ok = format!("/tmp/{}", "r".repeat(max - 5));
        assert!(RunEnv::new(7, prefix, Path::new(&ok)).is_ok());
        let long = format!("{ok}x");
        let e = RunEnv::new(7, prefix, Path::new(&long)).expect_err("too long");
        let msg = e.to_string();
        assert!(
            msg.contains(&long) && msg.contains(&format!("at most {max} bytes")),
            "{msg}"
        );
        // The longest socket under the longest root fits in a Unix socket path.
        let socket = format!("{ok}/{prefix}_{}.event", u128::MAX);
        assert!(socket.len() <= SOCKET_PATH_MAX, "{} bytes", socket.len());
    }
}
