//! Real-time mode (`quadctl run`): the supervisor that spawns `plant-sim`, `sensors` and
//! `rt-controller` with one shared CLOCK_MONOTONIC start instant and a run of their own
//! (id, prefix, private iceoryx2 root), supervises and restarts them, records their
//! telemetry, and writes `summary.json` (as `quadctl sim`) and `timing.json` at the end, also
//! when stopped by SIGINT/SIGTERM.
//!
//! The supervisor runs SCHED_OTHER. It is the only process that cleans up dead iceoryx2 nodes
//! (a file-system scan: never in an RT loop).

pub mod credentials;
pub mod fleet;
pub mod flight_log;
pub mod foxglove;
pub mod merge;
pub mod recorder;
pub mod setup;
pub mod supervisor;
pub mod timing;
pub mod versus;

pub use supervisor::{run, run_with, ChildView, HookAction, RunOutcome, SuperviseHook};

use anyhow::{bail, Result};
use control_core::controller::ControllerKind;
use scenario::{RealtimeSection, Scenario};
use std::path::PathBuf;

/// What `quadctl run` was asked to do: the effective scenario (its `[realtime]` section with
/// the command line's overrides applied) and what only the supervisor needs. `validate`
/// refuses bad values naming the key.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The effective scenario (overrides applied); written into the run directory, where
    /// every process reads its sections.
    pub scenario: Scenario,
    pub out_dir: PathBuf,
    pub controller: ControllerKind,
    pub progress: bool,
    /// Where the three binaries are; default: next to `quadctl`.
    pub bin_dir: Option<PathBuf>,
    pub ipc_base: PathBuf,
    /// Where `run.mcap` goes; default: `out_dir`.
    pub record_dir: Option<PathBuf>,
    /// One side of a run split across hosts (None: every process on this host).
    pub split: Option<Split>,
}

/// SCHED_FIFO priority of a split run's bridge and of every thread it starts (Zenoh's own
/// inherit it): the relay is in the control loop's path, and at normal priority ordinary load
/// on either host (a build, `stress-ng --cpu 2`) delayed relayed samples past the
/// controller's deadlines. Below the default loops (controller 80, sensors 75, plant 70), so
/// on each host the loop a sample is for runs before the relay's next one. The controller
/// side starts its bridge before it learns the scenario, hence one default for both sides.
pub const BRIDGE_PRIORITY: u8 = 60;

/// Which side of a split run this host is, and how it reaches the other (issue 15).
#[derive(Debug, Clone)]
pub struct Split {
    pub role: bridge::role::Role,
    pub vehicle: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// How long the sides wait for each other before the run starts (s).
    pub join_timeout_s: f64,
    /// Both sides on one host: stamps cross unmapped.
    pub same_clock: bool,
    /// Plant side: the run clock is not steered onto the controller's rate.
    pub free_run_clock: bool,
    /// SCHED_FIFO priority of the bridge (0: normal scheduling).
    pub bridge_priority: u8,
    /// The run's TLS credentials (with `tls/` endpoints); default
    /// [`credentials::default_dir`].
    pub credentials: Option<std::path::PathBuf>,
}

impl Split {
    /// `--listen` and `--connect` parsed, in that order (an error names the flag and value).
    pub(crate) fn endpoints(&self) -> Result<Vec<bridge::endpoint::Endpoint>> {
        let parse = |flag: &str, v: &String| bridge::endpoint::Endpoint::parse(flag, v);
        let listen = self.listen.iter().map(|v| parse("--listen", v));
        let connect = self.connect.iter().map(|v| parse("--connect", v));
        Ok(listen.chain(connect).collect::<Result<_, _>>()?)
    }

    /// The credentials directory when the endpoints are TLS (None: a plain link).
    pub fn tls_dir(&self) -> Result<Option<std::path::PathBuf>> {
        if !bridge::credentials::uses_tls(&self.endpoints()?).map_err(anyhow::Error::msg)? {
            return Ok(None);
        }
        match self.credentials.clone().or_else(credentials::default_dir) {
            Some(d) => Ok(Some(d)),
            None => bail!("tls/ or quic/ endpoints: no HOME or XDG_CONFIG_HOME to keep the credentials in; give --credentials DIR"),
        }
    }

    /// The values checked as the bridge will read them: an error names the flag, the value
    /// and what is allowed.
    pub fn validate(&self) -> Result<()> {
        bridge::key::VehicleId::new(&self.vehicle)
            .map_err(|e| anyhow::anyhow!("--vehicle = {:?}: {e}", self.vehicle))?;
        let tls = bridge::credentials::uses_tls(&self.endpoints()?).map_err(anyhow::Error::msg)?;
        if !tls {
            if let Some(d) = &self.credentials {
                bail!(
                    "--credentials {}: only with tls/ or quic/ endpoints (the credentials secure a TLS link)",
                    d.display()
                );
            }
        }
        // The controller side brings its credentials (the plant side makes them if missing).
        if self.role == bridge::role::Role::Controller {
            if let Some(dir) = self.tls_dir()? {
                credentials::check(&dir, self.role)?;
            }
        }
        if self.listen.is_empty() && self.connect.is_empty() {
            bail!(
                "--role {}: give --listen or --connect (allowed: {})",
                self.role.name(),
                bridge::endpoint::ALLOWED
            );
        }
        let t = self.join_timeout_s;
        if !(t.is_finite() && t > 0.0 && t <= 86_400.0) {
            bail!("--join-timeout = {t}: out of range (allowed: 0 < s <= 86400)");
        }
        Ok(())
    }
}

impl RunOptions {
    pub fn new(scenario: Scenario) -> Self {
        let out_dir = PathBuf::from("runs").join(&scenario.name);
        Self {
            scenario,
            out_dir,
            controller: ControllerKind::Adrc,
            progress: false,
            bin_dir: None,
            ipc_base: setup::default_ipc_base(),
            record_dir: None,
            split: None,
        }
    }

    /// The run's `[realtime]` section.
    pub fn rt(&self) -> &RealtimeSection {
        &self.scenario.realtime
    }

    pub fn rt_mut(&mut self) -> &mut RealtimeSection {
        &mut self.scenario.realtime
    }

    pub fn validate(&self) -> Result<()> {
        let d = self.scenario.duration_s;
        if !(d.is_finite() && d > 0.0 && d <= 1e6) {
            bail!("--duration = {d}: out of range (allowed: 0 < duration <= 1000000 s)");
        }
        if !self.ipc_base.is_absolute() {
            bail!(
                "--ipc-base = {}: must be an absolute path",
                self.ipc_base.display()
            );
        }
        if let Some(r) = &self.record_dir {
            if !r.is_dir() {
                bail!("--record-dir = {}: not an existing directory", r.display());
            }
        }
        if let Some(sp) = &self.split {
            sp.validate()?;
        }
        self.scenario.validate()?;
        // The CPUs against this machine's, now that processes will run on it.
        self.rt().validate(rt_runtime::config::online_cpus())?;
        Ok(())
    }
}
