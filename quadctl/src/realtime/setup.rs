//! Before a real-time run: the controller's self-contained configuration derived from the
//! scenario, the run's identity (id, prefix), its private iceoryx2 root, and the removal of
//! what earlier runs left behind when they were killed.

use anyhow::{Context, Result};
use control_core::controller::ControllerKind;
use msgs::{cleanup_dead_nodes, Role, RunEnv};
use rt_controller::task::{ControllerTaskConfig, GpsSheet, MeasurementSource};
use scenario::Scenario;
use sensors::SensorProfile;
use serde::{Deserialize, Serialize};
use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The default parent of the run roots, one per user: the base is made 0700 by whoever creates
/// it, so one fixed directory locked every other user out after root's first run.
/// `/tmp/quadctl-<euid>`, or `/tmp/qc-<euid>` where a long uid would make a run's root too long
/// for the Unix socket paths under it (`msgs::max_root_len`: 40 bytes with the run's 20-byte
/// name; `$XDG_RUNTIME_DIR/…` is left out for that reason: `/run/user/1000/quadctl/quad…`
/// does not fit).
pub fn default_ipc_base() -> PathBuf {
    // SAFETY: geteuid has no preconditions and cannot fail.
    let uid = unsafe { libc::geteuid() };
    let root_len = |base: &str| base.len() + 1 + prefix_of(0).len();
    let long = format!("/tmp/quadctl-{uid}");
    if root_len(&long) <= msgs::max_root_len(&prefix_of(0)) {
        PathBuf::from(long)
    } else {
        PathBuf::from(format!("/tmp/qc-{uid}"))
    }
}

/// The file in a run's root naming its supervisor.
const OWNER_FILE: &str = "owner.json";

/// The controller process's configuration: everything it needs, derived from the scenario
/// the way the lockstep runner reads it (the controller never depends on simulator types).
pub fn controller_task_config(s: &Scenario, kind: ControllerKind) -> ControllerTaskConfig {
    let gps = s.sensors.gps_config();
    let sheet = gps.noise_sheet();
    let imu = s.sensors.imu_config();
    let profile = s.sensors.profile;
    ControllerTaskConfig {
        controller_kind: kind.name().to_string(),
        vehicle: s.vehicle,
        controller: s.controller.clone(),
        estimator: s.estimator,
        source: if profile == SensorProfile::Truth {
            MeasurementSource::Truth
        } else {
            MeasurementSource::Estimator
        },
        sensors_profile: profile.name().to_string(),
        gps_noise: GpsSheet {
            position_std_h: sheet.position_std_h,
            position_std_v: sheet.position_std_v,
            velocity_std: sheet.velocity_std,
            position_std_v_aided: Some(sheet.position_std_v_aided),
        },
        baro: s.sensors.baro_config().map(|b| b.noise_sheet()),
        gps_latency_s: gps.latency_s,
        gps_period_s: gps.period_s,
        mag_field_ned: imu.mag_field_ned,
        imu_ranges: Some([imu.gyro.range, imu.accel.range]),
        initial_position: s.initial.position,
        initial_yaw: s.initial.yaw,
        setpoints: s.setpoints.clone(),
        mission_period_s: s.mission_period_s,
        failsafe: Default::default(),
        stale_periods: 3.0,
        failsafe_hold_s: 0.1,
        recovery_cycles: 5,
        reinit_after_s: 1.0,
        position_hold_s: 10.0,
    }
}

/// A fresh run id: 64 random bits from the kernel.
pub fn new_run_id() -> u64 {
    let mut b = [0u8; 8];
    let ok = std::fs::File::open("/dev/urandom")
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut b))
        .is_ok();
    let id = u64::from_le_bytes(b);
    if ok && id != 0 {
        id
    } else {
        // Fallback: time and pid (unique enough on one machine).
        rt_runtime::now_ns() ^ ((std::process::id() as u64) << 40) | 1
    }
}

/// Service and file prefix of a run.
pub fn prefix_of(run_id: u64) -> String {
    format!("quad{run_id:016x}")
}

/// Who owns a run's root, so a later run can tell a dead run from a live one.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Owner {
    pub pid: i32,
    pub run_id: u64,
    pub prefix: String,
}

fn alive(pid: i32) -> bool {
    // SAFETY: kill with signal 0 only checks for existence and permission.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Creates `base` (0700) and the run's root under it (0700), and records the owner.
pub fn create_root(base: &Path, owner: &Owner) -> Result<PathBuf> {
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(base)
        .with_context(|| format!("cannot create ipc base {}", base.display()))?;
    let _ = std::fs::set_permissions(base, std::fs::Permissions::from_mode(0o700));
    let root = base.join(&owner.prefix);
    std::fs::DirBuilder::new()
        .mode(0o700)
        .create(&root)
        .with_context(|| format!("cannot create ipc root {}", root.display()))?;
    write_owner(&root, owner)?;
    Ok(root)
}

/// Records (or rewrites: a joining side learns its run id after the root exists) the owner
/// of a root, renamed into place so a cleaner never reads half a file.
pub fn write_owner(root: &Path, owner: &Owner) -> Result<()> {
    let tmp = root.join(format!("{OWNER_FILE}.tmp"));
    std::fs::write(&tmp, serde_json::to_vec(owner)?)
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, root.join(OWNER_FILE))
        .with_context(|| format!("cannot write {}", root.join(OWNER_FILE).display()))?;
    Ok(())
}

/// Removes the files of every run under `base` whose supervisor is dead (kill -9 of
/// everything): dead iceoryx2 nodes first, then the shm files of its prefix and its root.
/// Returns the prefixes cleaned.
pub fn remove_dead_runs(base: &Path) -> Vec<String> {
    let mut cleaned = Vec::new();
    let Ok(rd) = std::fs::read_dir(base) else {
        return cleaned;
    };
    for e in rd.flatten() {
        let dir = e.path();
        let Ok(bytes) = std::fs::read(dir.join(OWNER_FILE)) else {
            continue;
        };
        let Ok(owner) = serde_json::from_slice::<Owner>(&bytes) else {
            continue;
        };
        if alive(owner.pid) {
            continue;
        }
        if let Ok(env) = RunEnv::new(owner.run_id, &owner.prefix, &dir) {
            if let Ok(cfg) = env.config(Role::Supervisor) {
                cleanup_dead_nodes(&cfg);
            }
            env.remove_files();
            cleaned.push(owner.prefix);
        }
    }
    cleaned
}

/// A dead run's `/dev/shm` files are removed only once none changed for this long.
const SHM_SETTLE: std::time::Duration = std::time::Duration::from_secs(10);

/// Removes the `/dev/shm` files of this user's dead runs wherever their roots were (a run whose
/// supervisor was killed with a temporary `--ipc-base` leaves them with no root to find them
/// by): see [`crate::doctor::dead_run_shm_files`] for what counts as dead. Returns how many.
pub fn remove_dead_shm() -> usize {
    // SAFETY: geteuid has no preconditions and cannot fail.
    let uid = unsafe { libc::geteuid() };
    let tree = crate::doctor::Tree::new(Path::new("/"));
    crate::doctor::dead_run_shm_files(&tree, uid, SHM_SETTLE)
        .iter()
        .filter(|p| std::fs::remove_file(p).is_ok())
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controller_config_matches_the_scenario() {
        let s = Scenario::paper();
        let c = controller_task_config(&s, ControllerKind::Adrc);
        c.validate().expect("valid");
        for i in 0..1000 {
            let t = i as f64 * 0.1;
            assert_eq!(c.setpoint_at(t), s.setpoint_at(t), "t = {t}");
        }
        let mut looped = s.clone();
        looped.mission_period_s = Some(80.0);
        let c = controller_task_config(&looped, ControllerKind::Fl);
        assert_eq!(c.setpoint_at(85.0), looped.setpoint_at(85.0));
        assert_eq!(c.source, MeasurementSource::Truth);
        let json = serde_json::to_string(&c).expect("json");
        let back: ControllerTaskConfig = serde_json::from_str(&json).expect("back");
        assert_eq!(back, c);
    }

    #[test]
    fn the_default_ipc_base_is_this_users_and_leaves_room_for_the_run_root() {
        let base = default_ipc_base();
        // SAFETY: no preconditions.
        let uid = unsafe { libc::geteuid() };
        assert!(
            base.display().to_string().ends_with(&format!("-{uid}")),
            "{base:?}"
        );
        let root = base.join(prefix_of(new_run_id()));
        assert!(RunEnv::new(1, &prefix_of(1), &root).is_ok(), "{root:?}");
    }

    #[test]
    fn prefixes_are_valid_service_prefixes() {
        let id = new_run_id();
        assert!(msgs::ServiceNames::new(&prefix_of(id)).is_ok());
        assert_ne!(new_run_id(), id);
    }
}
