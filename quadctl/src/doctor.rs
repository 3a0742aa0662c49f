//! `quadctl doctor`: is this machine ready for a real-time run, and if not, what to change.
//!
//! Every check reads files under a configurable root (`/` on the live system, a fake `/proc` +
//! `/sys` tree in tests) plus a few [`Facts`] that are not files: the process's resource limits
//! (getrlimit), the space on `/dev/shm` (statvfs) and the output of `vcgencmd get_throttled`.
//! [`Facts::gather`] collects them from the live system or, for a fake root, from the tree's
//! `proc/self/limits` and `proc/self/status`; tests may also build them by hand.
//!
//! Each [`Check`] has a status, a one-line summary, why it matters and a one-line fix. The exit
//! code is 2 when any check is blocking ([`Status::Fail`]), 1 when any warns, 0 otherwise.

use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// RLIMIT value meaning "no limit" (RLIM_INFINITY on Linux).
pub const UNLIMITED: u64 = u64::MAX;
/// Capability bits of `CapEff` (linux/capability.h).
pub const CAP_IPC_LOCK: u32 = 14;
pub const CAP_SYS_NICE: u32 = 23;
/// Locked memory that comfortably covers mlockall of one stack process (code, heap, stacks,
/// iceoryx2 segments).
pub const MEMLOCK_ENOUGH: u64 = 512 * 1024 * 1024;
/// `/dev/shm` free space below which iceoryx2 services may fail to be created.
pub const SHM_BLOCKING_BYTES: u64 = 8 * 1024 * 1024;
/// `/dev/shm` free space below which a long or parallel run may run out.
pub const SHM_WARN_BYTES: u64 = 64 * 1024 * 1024;
/// Default iceoryx2 root path (relative to the root).
pub const ICEORYX2_ROOT: &str = "tmp/iceoryx2";
/// The shared parent of the private iceoryx2 roots that `quadctl run` used before its default
/// became per user (still scanned: older runs may have left files there).
pub const QUADCTL_IPC_BASE: &str = "tmp/quadctl-ipc";
/// Where Raspberry Pi kernels expose the firmware's throttling flags (hex).
pub const PI_THROTTLED_SYSFS: &str = "sys/devices/platform/soc/soc:firmware/get_throttled";

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Fine for a real-time run.
    Ok,
    /// Not applicable here, or informative only; does not change the exit code.
    Info,
    /// The run works but may jitter or miss deadlines.
    Warn,
    /// The run fails, or cannot be real-time at all.
    Fail,
}

impl Status {
    pub fn label(self) -> &'static str {
        match self {
            Status::Ok => " OK ",
            Status::Info => "INFO",
            Status::Warn => "WARN",
            Status::Fail => "FAIL",
        }
    }
}

/// One finding.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub id: &'static str,
    pub status: Status,
    pub summary: String,
    /// Why this matters for the control loop.
    pub why: Option<String>,
    /// One line that fixes it.
    pub fix: Option<String>,
}

impl Check {
    fn new(id: &'static str, status: Status, summary: impl Into<String>) -> Self {
        Self {
            id,
            status,
            summary: summary.into(),
            why: None,
            fix: None,
        }
    }
    fn why(mut self, why: impl Into<String>) -> Self {
        self.why = Some(why.into());
        self
    }
    fn fix(mut self, fix: impl Into<String>) -> Self {
        self.fix = Some(fix.into());
        self
    }
}

/// Soft and hard value of one resource limit; [`UNLIMITED`] for none.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Rlimit {
    pub soft: u64,
    pub hard: u64,
}

/// Free and total bytes of a file system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct FsSpace {
    pub total_bytes: u64,
    pub free_bytes: u64,
}

/// What the checks need that is not a file under the root.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize)]
pub struct Facts {
    pub euid: Option<u32>,
    pub rtprio: Option<Rlimit>,
    pub memlock: Option<Rlimit>,
    /// statvfs of `<root>/dev/shm`, or why it failed.
    pub shm: Option<Result<FsSpace, String>>,
    /// Output of `vcgencmd get_throttled` (e.g. `throttled=0x50000`), when it exists.
    pub vcgencmd_throttled: Option<String>,
    /// `uname -v`, when `/proc/sys/kernel/version` is unreadable.
    pub uname_version: Option<String>,
}

impl Facts {
    /// The live system's facts for root `/`; for any other root, the limits and user come from
    /// the tree's `proc/self/limits` and `proc/self/status`, and `vcgencmd` is not run.
    pub fn gather(root: &Path) -> Self {
        let tree = Tree::new(root);
        let shm = Some(statvfs(&root.join("dev/shm")));
        if root != Path::new("/") {
            let limits = tree.read("proc/self/limits");
            let parsed = limits.as_deref().map(parse_limits).unwrap_or_default();
            return Facts {
                euid: tree
                    .read("proc/self/status")
                    .as_deref()
                    .and_then(|s| status_field(s, "Uid:"))
                    .and_then(|v| v.split_whitespace().nth(1)?.parse().ok()),
                rtprio: parsed.get("Max realtime priority").copied(),
                memlock: parsed.get("Max locked memory").copied(),
                shm,
                vcgencmd_throttled: None,
                uname_version: None,
            };
        }
        Facts {
            // SAFETY: geteuid has no preconditions and cannot fail.
            euid: Some(unsafe { libc::geteuid() }),
            rtprio: getrlimit(libc::RLIMIT_RTPRIO),
            memlock: getrlimit(libc::RLIMIT_MEMLOCK),
            shm,
            vcgencmd_throttled: run_vcgencmd(),
            uname_version: uname_version(),
        }
    }
}

fn getrlimit(resource: libc::__rlimit_resource_t) -> Option<Rlimit> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `r` is a valid, writable rlimit for the duration of the call.
    let rc = unsafe { libc::getrlimit(resource, &mut r) };
    (rc == 0).then_some(Rlimit {
        soft: r.rlim_cur,
        hard: r.rlim_max,
    })
}

fn statvfs(path: &Path) -> Result<FsSpace, String> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes())
        .map_err(|_| format!("{} contains a NUL byte", path.display()))?;
    // SAFETY: all-zero is a valid `statvfs` (plain integers).
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is NUL-terminated and `s` is valid and writable during the call.
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut s) };
    if rc != 0 {
        return Err(format!(
            "{}: {}",
            path.display(),
            std::io::Error::last_os_error()
        ));
    }
    let frag = s.f_frsize as u64;
    Ok(FsSpace {
        total_bytes: (s.f_blocks as u64).saturating_mul(frag),
        free_bytes: (s.f_bavail as u64).saturating_mul(frag),
    })
}

fn uname_version() -> Option<String> {
    // SAFETY: all-zero is a valid `utsname` (byte arrays).
    let mut u: libc::utsname = unsafe { std::mem::zeroed() };
    // SAFETY: `u` is valid and writable during the call.
    if unsafe { libc::uname(&mut u) } != 0 {
        return None;
    }
    let bytes: Vec<u8> = u
        .version
        .iter()
        .take_while(|&&c| c != 0)
        .map(|&c| c as u8)
        .collect();
    Some(String::from_utf8_lossy(&bytes).into_owned())
}

/// `vcgencmd get_throttled` when `vcgencmd` is on the PATH.
fn run_vcgencmd() -> Option<String> {
    let path = std::env::var_os("PATH")?;
    let exe = std::env::split_paths(&path)
        .map(|d| d.join("vcgencmd"))
        .find(|p| p.is_file())?;
    let out = std::process::Command::new(exe)
        .arg("get_throttled")
        .stdin(std::process::Stdio::null())
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Read-only view of a file tree (`/` or a fake one).
#[derive(Debug, Clone)]
pub struct Tree {
    root: PathBuf,
}

impl Tree {
    pub fn new(root: &Path) -> Self {
        Self {
            root: root.to_path_buf(),
        }
    }
    fn path(&self, rel: &str) -> PathBuf {
        self.root.join(rel.trim_start_matches('/'))
    }
    /// File content, trimmed of surrounding whitespace and NULs.
    pub fn read(&self, rel: &str) -> Option<String> {
        let s = std::fs::read(self.path(rel)).ok()?;
        Some(
            String::from_utf8_lossy(&s)
                .trim_matches(|c: char| c.is_whitespace() || c == '\0')
                .to_string(),
        )
    }
    fn entries(&self, rel: &str) -> Option<Vec<(String, std::fs::FileType)>> {
        let rd = std::fs::read_dir(self.path(rel)).ok()?;
        let mut v: Vec<_> = rd
            .filter_map(|e| e.ok())
            .filter_map(|e| Some((e.file_name().into_string().ok()?, e.file_type().ok()?)))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        Some(v)
    }
    fn is_dir(&self, rel: &str) -> bool {
        self.path(rel).is_dir()
    }
    /// Files (not directories) below `rel`, as paths relative to the root.
    fn files_below(&self, rel: &str, out: &mut Vec<String>, depth: usize) {
        if depth > 8 {
            return;
        }
        for (name, ty) in self.entries(rel).unwrap_or_default() {
            let child = format!("{rel}/{name}");
            if ty.is_dir() {
                self.files_below(&child, out, depth + 1);
            } else {
                out.push(child);
            }
        }
    }
}

/// What the checks are asked for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Options {
    /// SCHED_FIFO priority the stack will ask for.
    pub priority: u8,
    /// iceoryx2 root paths to scan, relative to the root.
    pub iceoryx2_roots: Vec<String>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            priority: 80,
            iceoryx2_roots: vec![
                ICEORYX2_ROOT.to_string(),
                QUADCTL_IPC_BASE.to_string(),
                // This user's default `--ipc-base`.
                crate::realtime::setup::default_ipc_base()
                    .display()
                    .to_string()
                    .trim_start_matches('/')
                    .to_string(),
            ],
        }
    }
}

/// The machine, as far as the report cares.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Host {
    pub model: Option<String>,
    pub kernel_release: Option<String>,
    pub kernel_version: Option<String>,
    pub cpus_online: Vec<usize>,
}

/// All findings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub root: String,
    pub host: Host,
    pub checks: Vec<Check>,
    pub exit_code: i32,
}

impl Report {
    pub fn count(&self, s: Status) -> usize {
        self.checks.iter().filter(|c| c.status == s).count()
    }

    pub fn check(&self, id: &str) -> Option<&Check> {
        self.checks.iter().find(|c| c.id == id)
    }

    /// Human-readable report.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "quadctl doctor: real-time readiness (root {})",
            self.root
        );
        let h = &self.host;
        let _ = writeln!(
            s,
            "host: {} | kernel {} {} | CPUs online {}",
            h.model.as_deref().unwrap_or("unknown model"),
            h.kernel_release.as_deref().unwrap_or("?"),
            h.kernel_version.as_deref().unwrap_or(""),
            format_cpulist(&h.cpus_online)
        );
        for c in &self.checks {
            let _ = writeln!(s, "[{}] {:<13} {}", c.status.label(), c.id, c.summary);
            if matches!(c.status, Status::Warn | Status::Fail | Status::Info) {
                if let Some(w) = &c.why {
                    let _ = writeln!(s, "       {:<13} why: {w}", "");
                }
                if let Some(f) = &c.fix {
                    let _ = writeln!(s, "       {:<13} fix: {f}", "");
                }
            }
        }
        let _ = writeln!(
            s,
            "{} blocking, {} warnings, {} ok, {} info -> exit {}",
            self.count(Status::Fail),
            self.count(Status::Warn),
            self.count(Status::Ok),
            self.count(Status::Info),
            self.exit_code
        );
        s
    }
}

/// Exit code for a set of findings: 2 blocking, 1 warnings, 0 otherwise.
pub fn exit_code(checks: &[Check]) -> i32 {
    match checks.iter().map(|c| c.status).max() {
        Some(Status::Fail) => 2,
        Some(Status::Warn) => 1,
        _ => 0,
    }
}

/// Runs every check.
pub fn diagnose(root: &Path, facts: &Facts, opts: &Options) -> Report {
    let t = Tree::new(root);
    let cpus = t
        .read("sys/devices/system/cpu/online")
        .map(|s| parse_cpulist(&s))
        .unwrap_or_default();
    let caps = t
        .read("proc/self/status")
        .as_deref()
        .and_then(|s| status_field(s, "CapEff:"))
        .and_then(|v| u64::from_str_radix(v.trim(), 16).ok());
    let checks = vec![
        check_kernel(&t, facts),
        check_rt_throttling(&t),
        check_rtprio(facts, caps, opts.priority),
        check_memlock(facts, caps),
        check_isolation(&t, &cpus),
        check_governor(&t, &cpus),
        check_shm(&t, facts),
        check_stale_iceoryx2(&t, &opts.iceoryx2_roots),
        check_clocksource(&t),
        check_pi_throttling(&t, facts),
    ];
    let host = Host {
        model: pi_model(&t).or_else(|| cpu_model(&t)),
        kernel_release: t.read("proc/sys/kernel/osrelease"),
        kernel_version: t
            .read("proc/sys/kernel/version")
            .or_else(|| facts.uname_version.clone()),
        cpus_online: cpus,
    };
    Report {
        root: root.display().to_string(),
        host,
        exit_code: exit_code(&checks),
        checks,
    }
}

// ---------------------------------------------------------------------------------------------
// Parsers

/// `0-3,5,7-8` → [0, 1, 2, 3, 5, 7, 8]; empty or `(null)` → [].
pub fn parse_cpulist(s: &str) -> Vec<usize> {
    let mut v = BTreeSet::new();
    for part in s.trim().split(',') {
        let part = part.trim();
        if part.is_empty() || part == "(null)" {
            continue;
        }
        // `isolcpus=` may carry flags (`managed_irq,domain,2-3`): non-numeric parts are skipped.
        let range = part.split(':').next().unwrap_or(part);
        match range.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    if a <= b && b - a < 4096 {
                        v.extend(a..=b);
                    }
                }
            }
            None => {
                if let Ok(n) = range.parse() {
                    v.insert(n);
                }
            }
        }
    }
    v.into_iter().collect()
}

/// [0, 1, 2, 5] → `0-2,5`.
pub fn format_cpulist(cpus: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let start = cpus[i];
        let mut end = start;
        while i + 1 < cpus.len() && cpus[i + 1] == end + 1 {
            i += 1;
            end = cpus[i];
        }
        out.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    if out.is_empty() {
        "none".into()
    } else {
        out.join(",")
    }
}

/// `/proc/<pid>/limits` rows by name ("Max realtime priority" → soft, hard).
pub fn parse_limits(s: &str) -> BTreeMap<String, Rlimit> {
    let mut m = BTreeMap::new();
    for line in s.lines().skip(1) {
        // The name column is 26 characters wide; values follow.
        let Some((name, rest)) = line.split_at_checked(26.min(line.len())) else {
            continue;
        };
        let mut vals = rest.split_whitespace();
        let parse = |v: Option<&str>| match v {
            Some("unlimited") => Some(UNLIMITED),
            Some(x) => x.parse().ok(),
            None => None,
        };
        if let (Some(soft), Some(hard)) = (parse(vals.next()), parse(vals.next())) {
            m.insert(name.trim().to_string(), Rlimit { soft, hard });
        }
    }
    m
}

fn status_field<'a>(status: &'a str, key: &str) -> Option<&'a str> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .map(str::trim)
}

/// Kernel command-line parameters (`key=value`; bare flags map to "").
pub fn parse_cmdline(s: &str) -> BTreeMap<String, String> {
    s.split_whitespace()
        .take_while(|w| *w != "--")
        .map(|w| match w.split_once('=') {
            Some((k, v)) => (k.to_string(), v.to_string()),
            None => (w.to_string(), String::new()),
        })
        .collect()
}

/// `throttled=0x50005`, `0x50005` or `50005` → 0x50005.
pub fn parse_throttled(s: &str) -> Option<u32> {
    let v = s.trim();
    let v = v.strip_prefix("throttled=").unwrap_or(v);
    let v = v
        .strip_prefix("0x")
        .or_else(|| v.strip_prefix("0X"))
        .unwrap_or(v);
    u32::from_str_radix(v, 16).ok()
}

/// The flags of a throttled word that are set, now and since boot.
pub fn throttled_flags(bits: u32) -> (Vec<&'static str>, Vec<&'static str>) {
    const NOW: [(u32, &str); 4] = [
        (0, "under-voltage"),
        (1, "ARM frequency capped"),
        (2, "throttled"),
        (3, "soft temperature limit"),
    ];
    let now = NOW
        .iter()
        .filter(|(b, _)| bits & (1 << b) != 0)
        .map(|(_, n)| *n)
        .collect();
    let past = NOW
        .iter()
        .filter(|(b, _)| bits & (1 << (b + 16)) != 0)
        .map(|(_, n)| *n)
        .collect();
    (now, past)
}

fn fmt_bytes(b: u64) -> String {
    if b == UNLIMITED {
        return "unlimited".into();
    }
    const MIB: f64 = 1024.0 * 1024.0;
    if b as f64 >= 1024.0 * MIB {
        format!("{:.1} GiB", b as f64 / (1024.0 * MIB))
    } else if b >= 1024 * 1024 {
        format!("{:.0} MiB", b as f64 / MIB)
    } else {
        format!("{} KiB", b / 1024)
    }
}

fn fmt_limit(v: u64) -> String {
    if v == UNLIMITED {
        "unlimited".into()
    } else {
        v.to_string()
    }
}

fn has_cap(caps: Option<u64>, bit: u32) -> Option<bool> {
    caps.map(|c| c & (1u64 << bit) != 0)
}

fn pi_model(t: &Tree) -> Option<String> {
    t.read("proc/device-tree/model")
        .or_else(|| t.read("sys/firmware/devicetree/base/model"))
        .filter(|m| !m.is_empty())
}

fn cpu_model(t: &Tree) -> Option<String> {
    let info = t.read("proc/cpuinfo")?;
    info.lines()
        .find_map(|l| {
            let (k, v) = l.split_once(':')?;
            matches!(k.trim(), "model name" | "Model").then(|| v.trim().to_string())
        })
        .filter(|m| !m.is_empty())
}

// ---------------------------------------------------------------------------------------------
// Checks

const DOC: &str = "docs/deploy.md";

fn check_kernel(t: &Tree, f: &Facts) -> Check {
    let realtime = t.read("sys/kernel/realtime");
    let version = t
        .read("proc/sys/kernel/version")
        .or_else(|| f.uname_version.clone());
    let release = t
        .read("proc/sys/kernel/osrelease")
        .unwrap_or_else(|| "?".into());
    let rt_flag = realtime.as_deref() == Some("1");
    let rt_version = version.as_deref().is_some_and(|v| v.contains("PREEMPT_RT"));
    if rt_flag || rt_version {
        return Check::new(
            "kernel",
            Status::Ok,
            format!(
                "PREEMPT_RT kernel {release} ({})",
                if rt_flag {
                    "/sys/kernel/realtime = 1"
                } else {
                    "uname -v says PREEMPT_RT"
                }
            ),
        );
    }
    let Some(version) = version else {
        return Check::new(
            "kernel",
            Status::Warn,
            "cannot tell whether the kernel is PREEMPT_RT (no /sys/kernel/realtime, no \
             /proc/sys/kernel/version)",
        )
        .fix("check `uname -v` for PREEMPT_RT by hand");
    };
    let model = if version.contains("PREEMPT_DYNAMIC") || version.contains("PREEMPT ") {
        "a preemptible but not fully real-time kernel"
    } else {
        "a standard kernel"
    };
    Check::new(
        "kernel",
        Status::Warn,
        format!("not PREEMPT_RT: {release} ({version})"),
    )
    .why(format!(
        "{model} can delay a SCHED_FIFO thread's wake-up by milliseconds inside \
         non-preemptible sections; the stack runs, but its deadlines are not guaranteed"
    ))
    .fix(format!(
        "boot a PREEMPT_RT kernel (Ubuntu 24.04: `sudo pro enable realtime-kernel`; Raspberry Pi \
         OS: build raspberrypi/linux with CONFIG_PREEMPT_RT=y), see {DOC}"
    ))
}

fn check_rt_throttling(t: &Tree) -> Check {
    let runtime = t
        .read("proc/sys/kernel/sched_rt_runtime_us")
        .and_then(|s| s.parse::<i64>().ok());
    let period = t
        .read("proc/sys/kernel/sched_rt_period_us")
        .and_then(|s| s.parse::<i64>().ok())
        .unwrap_or(1_000_000);
    const FIX: &str = "sudo sysctl -w kernel.sched_rt_runtime_us=-1 (persist: `deploy/install.sh \
                       --tune` or /etc/sysctl.d/90-quad-adrc.conf)";
    match runtime {
        None => Check::new(
            "rt-throttling",
            Status::Info,
            "cannot read /proc/sys/kernel/sched_rt_runtime_us",
        ),
        Some(r) if r < 0 => Check::new(
            "rt-throttling",
            Status::Ok,
            "RT throttling off (sched_rt_runtime_us = -1)",
        ),
        Some(0) => Check::new(
            "rt-throttling",
            Status::Fail,
            "sched_rt_runtime_us = 0: SCHED_FIFO threads get no CPU time at all",
        )
        .why("every real-time thread of the stack would starve")
        .fix(FIX),
        Some(r) if r >= period => Check::new(
            "rt-throttling",
            Status::Ok,
            format!("RT throttling never triggers (runtime {r} µs >= period {period} µs)"),
        ),
        Some(r) => Check::new(
            "rt-throttling",
            Status::Warn,
            format!("RT throttling on: sched_rt_runtime_us = {r} of sched_rt_period_us = {period}"),
        )
        .why(format!(
            "when real-time threads use more than {r} µs of a {period} µs period, the kernel \
             stops all of them for the rest ({} ms), a gap no control loop survives; keep it on \
             while debugging code that could spin",
            (period - r) / 1000
        ))
        .fix(FIX),
    }
}

fn privileged(facts: &Facts, caps: Option<u64>, cap: u32) -> bool {
    has_cap(caps, cap).unwrap_or(facts.euid == Some(0))
}

fn check_rtprio(facts: &Facts, caps: Option<u64>, priority: u8) -> Check {
    const FIX: &str = "run it from the systemd unit (LimitRTPRIO=90), or add `@quad - rtprio 90` \
                       to /etc/security/limits.d/quad-adrc.conf and log in again";
    if privileged(facts, caps, CAP_SYS_NICE) {
        let who = if facts.euid == Some(0) {
            "root"
        } else {
            "CAP_SYS_NICE"
        };
        return Check::new(
            "rtprio",
            Status::Ok,
            format!("{who}: SCHED_FIFO at any priority is allowed"),
        );
    }
    let Some(l) = facts.rtprio else {
        return Check::new("rtprio", Status::Warn, "cannot read RLIMIT_RTPRIO").fix(FIX);
    };
    let hint = if l.hard > l.soft {
        format!(
            " (hard limit {}: `ulimit -r {}` raises it)",
            fmt_limit(l.hard),
            fmt_limit(l.hard)
        )
    } else {
        String::new()
    };
    if l.soft >= u64::from(priority) {
        Check::new(
            "rtprio",
            Status::Ok,
            format!(
                "RLIMIT_RTPRIO = {} >= the stack's priority {priority}",
                fmt_limit(l.soft)
            ),
        )
    } else if l.soft == 0 {
        Check::new(
            "rtprio",
            Status::Fail,
            format!("RLIMIT_RTPRIO = 0 and no CAP_SYS_NICE: SCHED_FIFO is refused{hint}"),
        )
        .why(
            "the RT loops fall back to SCHED_OTHER and share the CPU with everything else; \
              `--require-rt` refuses to run",
        )
        .fix(FIX)
    } else {
        Check::new(
            "rtprio",
            Status::Warn,
            format!(
                "RLIMIT_RTPRIO = {} is below the stack's priority {priority}{hint}",
                l.soft
            ),
        )
        .why("asking for a higher SCHED_FIFO priority than the limit fails with EPERM")
        .fix(FIX)
    }
}

fn check_memlock(facts: &Facts, caps: Option<u64>) -> Check {
    const FIX: &str = "run it from the systemd unit (LimitMEMLOCK=infinity), or add \
                       `@quad - memlock unlimited` to /etc/security/limits.d/quad-adrc.conf";
    if privileged(facts, caps, CAP_IPC_LOCK) {
        let who = if facts.euid == Some(0) {
            "root"
        } else {
            "CAP_IPC_LOCK"
        };
        return Check::new(
            "memlock",
            Status::Ok,
            format!("{who}: mlockall is not limited by RLIMIT_MEMLOCK"),
        );
    }
    match facts.memlock {
        None => Check::new("memlock", Status::Warn, "cannot read RLIMIT_MEMLOCK").fix(FIX),
        Some(l) if l.soft >= MEMLOCK_ENOUGH => Check::new(
            "memlock",
            Status::Ok,
            format!("RLIMIT_MEMLOCK = {}", fmt_bytes(l.soft)),
        ),
        Some(l) => Check::new(
            "memlock",
            Status::Warn,
            format!(
                "RLIMIT_MEMLOCK = {} (< {}) and no CAP_IPC_LOCK",
                fmt_bytes(l.soft),
                fmt_bytes(MEMLOCK_ENOUGH)
            ),
        )
        .why(
            "mlockall(MCL_CURRENT|MCL_FUTURE) fails or later allocations do; unlocked pages \
              can fault inside the loop (tens of µs to ms)",
        )
        .fix(FIX),
    }
}

/// Kernel parameters that isolate the CPUs after the first half (at least one, never CPU 0).
pub fn suggested_isolation(cpus: &[usize]) -> Option<String> {
    if cpus.len() < 2 {
        return None;
    }
    let n_iso = if cpus.len() >= 4 { 2 } else { 1 };
    let (house, iso) = cpus.split_at(cpus.len() - n_iso);
    let iso = format_cpulist(iso);
    Some(format!(
        "isolcpus={iso} nohz_full={iso} rcu_nocbs={iso} irqaffinity={}",
        format_cpulist(house)
    ))
}

fn check_isolation(t: &Tree, cpus: &[usize]) -> Check {
    let isolated = t
        .read("sys/devices/system/cpu/isolated")
        .map(|s| parse_cpulist(&s))
        .unwrap_or_default();
    let nohz = t
        .read("sys/devices/system/cpu/nohz_full")
        .map(|s| parse_cpulist(&s))
        .unwrap_or_default();
    let cmdline = t.read("proc/cmdline").unwrap_or_default();
    let params = parse_cmdline(&cmdline);
    let shown: Vec<String> = ["isolcpus", "nohz_full", "rcu_nocbs", "irqaffinity"]
        .iter()
        .filter_map(|k| params.get(*k).map(|v| format!("{k}={v}")))
        .collect();
    let fix = suggested_isolation(cpus).map(|p| {
        format!(
            "append `{p}` to the kernel command line (/boot/firmware/cmdline.txt on a Pi, one \
             line) and reboot; pin the controller to an isolated CPU"
        )
    });
    if cpus.len() == 1 {
        return Check::new(
            "isolation",
            Status::Info,
            "one CPU online: nothing to isolate",
        );
    }
    if isolated.is_empty() {
        let mut c = Check::new(
            "isolation",
            Status::Warn,
            format!(
                "no isolated CPUs (/sys/devices/system/cpu/isolated empty{})",
                if shown.is_empty() {
                    String::from("; no isolcpus/nohz_full on the command line")
                } else {
                    format!("; command line has {}", shown.join(" "))
                }
            ),
        )
        .why("the RT threads share their CPU with every other task, interrupt and RCU callback");
        if let Some(f) = fix {
            c = c.fix(f);
        }
        return c;
    }
    if !cpus.is_empty() && isolated.iter().all(|c| cpus.contains(c)) && isolated.len() >= cpus.len()
    {
        return Check::new(
            "isolation",
            Status::Warn,
            format!("every CPU is isolated ({})", format_cpulist(&isolated)),
        )
        .why("no housekeeping CPU is left for the kernel, interrupts and the recorder")
        .fix("leave CPU 0 out of isolcpus= / nohz_full=");
    }
    let missing_nohz: Vec<usize> = isolated
        .iter()
        .copied()
        .filter(|c| !nohz.contains(c))
        .collect();
    let mut summary = format!("isolated CPUs {}", format_cpulist(&isolated));
    if missing_nohz.is_empty() {
        summary += &format!(", nohz_full {}", format_cpulist(&nohz));
    } else {
        summary += &format!(
            "; the scheduler tick still runs on {} (no nohz_full there)",
            format_cpulist(&missing_nohz)
        );
    }
    if !shown.is_empty() {
        summary += &format!(" [{}]", shown.join(" "));
    }
    Check::new("isolation", Status::Ok, summary)
}

fn check_governor(t: &Tree, cpus: &[usize]) -> Check {
    let mut by_gov: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for &c in cpus {
        if let Some(g) = t.read(&format!(
            "sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
        )) {
            by_gov.entry(g).or_default().push(c);
        }
    }
    if by_gov.is_empty() {
        return Check::new(
            "governor",
            Status::Info,
            "no cpufreq interface (a VM or a fixed clock): nothing to set",
        );
    }
    let desc = by_gov
        .iter()
        .map(|(g, c)| format!("{g} on {}", format_cpulist(c)))
        .collect::<Vec<_>>()
        .join(", ");
    if by_gov.keys().all(|g| g == "performance") {
        Check::new("governor", Status::Ok, format!("CPU governor {desc}"))
    } else {
        Check::new("governor", Status::Warn, format!("CPU governor {desc}"))
            .why("frequency changes stretch the loop's execution time and add wake-up latency")
            .fix(
                "echo performance | sudo tee /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor \
                 (persist: `deploy/install.sh --tune`)",
            )
    }
}

fn check_shm(t: &Tree, facts: &Facts) -> Check {
    const FIX_SIZE: &str = "sudo mount -o remount,size=256M /dev/shm (persist in /etc/fstab), \
                            or free space there";
    if !t.is_dir("dev/shm") {
        return Check::new("shm", Status::Fail, "/dev/shm does not exist")
            .why("iceoryx2 keeps every service's shared memory there")
            .fix("sudo mount -t tmpfs -o mode=1777,size=256M tmpfs /dev/shm");
    }
    match &facts.shm {
        None => Check::new("shm", Status::Info, "/dev/shm exists (space not measured)"),
        Some(Err(e)) => Check::new("shm", Status::Warn, format!("statvfs /dev/shm failed: {e}")),
        Some(Ok(s)) => {
            let summary = format!(
                "/dev/shm: {} free of {}",
                fmt_bytes(s.free_bytes),
                fmt_bytes(s.total_bytes)
            );
            if s.free_bytes < SHM_BLOCKING_BYTES {
                Check::new("shm", Status::Fail, summary)
                    .why("creating the run's iceoryx2 services fails with no space left")
                    .fix(FIX_SIZE)
            } else if s.free_bytes < SHM_WARN_BYTES {
                Check::new("shm", Status::Warn, summary)
                    .why("enough for one run, not for several or for stale files piling up")
                    .fix(FIX_SIZE)
            } else {
                Check::new("shm", Status::Ok, summary)
            }
        }
    }
}

/// The iceoryx2 file prefix of a `/dev/shm` name (`iox2_<40 hex>…` → `iox2_`), if it is one.
pub fn iceoryx2_shm_prefix(name: &str) -> Option<&str> {
    const SUFFIXES: [&str; 6] = [
        ".dynamic",
        ".data",
        ".connection",
        ".event_mgmt",
        ".global_mgmt",
        ".resizable",
    ];
    if !SUFFIXES.iter().any(|s| name.ends_with(s)) && !name.contains(".global_mgmt") {
        return None;
    }
    let b = name.as_bytes();
    (1..b.len()).find_map(|i| {
        let end = i + 40;
        (b[i - 1] == b'_'
            && end <= b.len()
            && b[i..end].iter().all(|c| c.is_ascii_hexdigit())
            && (end == b.len() || matches!(b[end], b'_' | b'.')))
        .then(|| &name[..i])
    })
}

/// Absolute paths held open or mapped by live processes, and how many could not be inspected.
fn held_paths(t: &Tree) -> (BTreeMap<String, Vec<(u32, String)>>, usize) {
    let mut held: BTreeMap<String, Vec<(u32, String)>> = BTreeMap::new();
    let mut hidden = 0;
    let self_pid = std::process::id();
    for (name, _) in t.entries("proc").unwrap_or_default() {
        let Ok(pid) = name.parse::<u32>() else {
            continue;
        };
        if t.root == Path::new("/") && pid == self_pid {
            continue;
        }
        let comm = t.read(&format!("proc/{pid}/comm")).unwrap_or_default();
        let mut add = |p: String| {
            let v = held.entry(p).or_default();
            if !v.iter().any(|(q, _)| *q == pid) {
                v.push((pid, comm.clone()));
            }
        };
        match std::fs::read_dir(t.path(&format!("proc/{pid}/fd"))) {
            Ok(rd) => {
                for e in rd.flatten() {
                    if let Ok(target) = std::fs::read_link(e.path()) {
                        add(target.to_string_lossy().into_owned());
                    }
                }
            }
            Err(_) => hidden += 1,
        }
        if let Some(maps) = t.read(&format!("proc/{pid}/maps")) {
            for line in maps.lines() {
                if let Some(p) = line
                    .split_whitespace()
                    .nth(5)
                    .filter(|p| p.starts_with('/'))
                {
                    add(p.to_string());
                }
            }
        }
    }
    (held, hidden)
}

/// The files of one iceoryx2 domain on disk: a whole iceoryx2 root (it has `nodes/` or
/// `services/`), or one run's private root below a base such as `/tmp/quadctl-ipc`.
fn root_groups(t: &Tree, roots: &[String]) -> Vec<(String, Vec<String>)> {
    let mut groups = Vec::new();
    for r in roots {
        let r = r.trim_matches('/').to_string();
        let is_iox_root = t.is_dir(&format!("{r}/nodes")) || t.is_dir(&format!("{r}/services"));
        if is_iox_root {
            let mut v = Vec::new();
            t.files_below(&r, &mut v, 0);
            groups.push((format!("/{r}"), v));
            continue;
        }
        let mut loose = Vec::new();
        for (name, ty) in t.entries(&r).unwrap_or_default() {
            let child = format!("{r}/{name}");
            if ty.is_dir() {
                let mut v = Vec::new();
                t.files_below(&child, &mut v, 0);
                groups.push((format!("/{child}"), v));
            } else {
                loose.push(child);
            }
        }
        if !loose.is_empty() {
            groups.push((format!("/{r}"), loose));
        }
    }
    for (_, files) in &mut groups {
        for f in files.iter_mut() {
            *f = format!("/{f}");
        }
    }
    groups.retain(|(_, files)| !files.is_empty());
    groups
}

/// iceoryx2 segments in /dev/shm by file prefix, and the count of harmless `global_mgmt`
/// markers (16 bytes each, left after every clean exit).
fn iceoryx2_shm_files(t: &Tree) -> (BTreeMap<String, Vec<String>>, usize) {
    let mut shm_by_prefix: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut benign = 0usize;
    for (name, ty) in t.entries("dev/shm").unwrap_or_default() {
        if ty.is_dir() {
            continue;
        }
        if let Some(prefix) = iceoryx2_shm_prefix(&name) {
            if name.ends_with(".global_mgmt") {
                benign += 1;
                continue;
            }
            shm_by_prefix
                .entry(prefix.to_string())
                .or_default()
                .push(format!("/dev/shm/{name}"));
        }
    }
    (shm_by_prefix, benign)
}

/// The `/dev/shm` files of dead `quadctl` runs of user `uid`: iceoryx2 segments whose prefix is a
/// run's (`quad` + 16 hex digits), that `uid` owns, that no live process holds or maps (a run's
/// processes map every segment of theirs), and none of whose files changed in the last `min_age`
/// (a run starting this instant has not mapped its first segment yet). Another user's files and
/// a live run's are never listed.
pub fn dead_run_shm_files(t: &Tree, uid: u32, min_age: std::time::Duration) -> Vec<PathBuf> {
    use std::os::unix::fs::MetadataExt;
    let (shm_by_prefix, _) = iceoryx2_shm_files(t);
    let (held, _) = held_paths(t);
    let now = std::time::SystemTime::now();
    let names: Vec<String> = t
        .entries("dev/shm")
        .unwrap_or_default()
        .into_iter()
        .filter(|(_, ty)| !ty.is_dir())
        .map(|(name, _)| name)
        .collect();
    let mut out = Vec::new();
    for (prefix, files) in &shm_by_prefix {
        let is_run = prefix.len() == 21
            && prefix.starts_with("quad")
            && prefix.ends_with('_')
            && prefix[4..20].bytes().all(|c| c.is_ascii_hexdigit());
        if !is_run || files.iter().any(|f| held.contains_key(f)) {
            continue;
        }
        // Every file of the prefix, its global_mgmt marker too.
        let paths: Vec<PathBuf> = names
            .iter()
            .filter(|name| name.starts_with(prefix.as_str()))
            .map(|name| t.path(&format!("dev/shm/{name}")))
            .collect();
        let settled = paths.iter().all(|p| {
            std::fs::symlink_metadata(p).is_ok_and(|m| {
                m.uid() == uid
                    && m.modified()
                        .ok()
                        .and_then(|at| now.duration_since(at).ok())
                        .is_some_and(|age| age >= min_age)
            })
        });
        if settled {
            out.extend(paths);
        }
    }
    out
}

fn check_stale_iceoryx2(t: &Tree, roots: &[String]) -> Check {
    let (shm_by_prefix, benign) = iceoryx2_shm_files(t);
    let groups = root_groups(t, roots);
    if shm_by_prefix.is_empty() && groups.is_empty() {
        let mut s = String::from("no iceoryx2 files left from a dead run");
        if benign > 0 {
            s += &format!(" ({benign} harmless global_mgmt marker(s) in /dev/shm)");
        }
        return Check::new("iceoryx2", Status::Ok, s);
    }
    let (held, hidden) = held_paths(t);
    let holders = |files: &[String]| -> BTreeSet<String> {
        files
            .iter()
            .filter_map(|f| held.get(f))
            .flatten()
            .map(|(pid, comm)| format!("{pid} ({comm})"))
            .collect()
    };
    let mut active: BTreeSet<String> = BTreeSet::new();
    let mut active_prefixes: Vec<&str> = Vec::new();
    let mut stale_shm: Vec<(&str, usize)> = Vec::new();
    for (prefix, files) in &shm_by_prefix {
        let h = holders(files);
        if h.is_empty() {
            stale_shm.push((prefix, files.len()));
        } else {
            active_prefixes.push(prefix);
            active.extend(h);
        }
    }
    let mut stale_dirs: Vec<(&str, usize)> = Vec::new();
    for (dir, files) in &groups {
        let h = holders(files);
        let of_active_prefix = files.iter().any(|f| {
            let name = f.rsplit('/').next().unwrap_or(f);
            active_prefixes.iter().any(|p| name.starts_with(p))
        });
        if h.is_empty() && !of_active_prefix {
            stale_dirs.push((dir, files.len()));
        } else {
            active.extend(h);
        }
    }
    let active_note = if active.is_empty() {
        String::new()
    } else {
        format!(
            "a run is active (pid {})",
            active.iter().cloned().collect::<Vec<_>>().join(", ")
        )
    };
    if stale_shm.is_empty() && stale_dirs.is_empty() {
        return Check::new(
            "iceoryx2",
            Status::Ok,
            format!("no stale iceoryx2 files; {active_note}"),
        );
    }
    let mut parts = Vec::new();
    if !stale_shm.is_empty() {
        parts.push(format!(
            "{} in /dev/shm (prefix {})",
            stale_shm.iter().map(|(_, n)| n).sum::<usize>(),
            stale_shm
                .iter()
                .map(|(p, _)| *p)
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    for (dir, n) in &stale_dirs {
        parts.push(format!("{n} under {dir}"));
    }
    let mut summary = format!("stale iceoryx2 files of a dead run: {}", parts.join(", "));
    if !active_note.is_empty() {
        summary += &format!("; also {active_note}");
    }
    if hidden > 0 {
        summary += &format!(
            " ({hidden} processes could not be inspected: run as root to be sure they are stale)"
        );
    }
    let mut cmds = Vec::new();
    if !stale_shm.is_empty() {
        let globs: Vec<String> = stale_shm
            .iter()
            .map(|(p, _)| format!("/dev/shm/{p}*"))
            .collect();
        cmds.push(format!("sudo rm -f {}", globs.join(" ")));
    }
    if !stale_dirs.is_empty() {
        let dirs: Vec<&str> = stale_dirs.iter().map(|(d, _)| *d).collect();
        cmds.push(format!("sudo rm -rf {}", dirs.join(" ")));
    }
    Check::new("iceoryx2", Status::Warn, summary)
        .why(
            "they hold /dev/shm space, and a service left by a crashed run of another version \
             or QoS can refuse to open",
        )
        .fix(format!(
            "with no quad-adrc process of that run alive: `{}` (a new run also removes dead \
             nodes itself)",
            cmds.join(" && ")
        ))
}

fn check_clocksource(t: &Tree) -> Check {
    let base = "sys/devices/system/clocksource/clocksource0";
    let Some(cur) = t.read(&format!("{base}/current_clocksource")) else {
        return Check::new("clocksource", Status::Info, "cannot read the clock source");
    };
    let avail = t
        .read(&format!("{base}/available_clocksource"))
        .unwrap_or_default();
    match cur.as_str() {
        "tsc" | "arch_sys_counter" => Check::new(
            "clocksource",
            Status::Ok,
            format!("clock source {cur} (fast clock_gettime in the vDSO)"),
        ),
        "kvm-clock" | "hyperv_clocksource_tsc_page" | "xen" => Check::new(
            "clocksource",
            Status::Ok,
            format!("clock source {cur} (paravirtual VM clock; available: {avail})"),
        ),
        "hpet" | "acpi_pm" | "jiffies" | "refined-jiffies" | "pit" => {
            let fix = if avail.split_whitespace().any(|c| c == "tsc") {
                format!("echo tsc | sudo tee /{base}/current_clocksource (or clocksource=tsc on the kernel command line)")
            } else {
                format!("choose a faster one of `{avail}` via /{base}/current_clocksource")
            };
            Check::new(
                "clocksource",
                Status::Warn,
                format!("clock source {cur} (available: {avail})"),
            )
            .why(
                "every clock_gettime is a slow hardware read or has jiffy resolution; the \
                  deadline monitor reads the clock twice per cycle",
            )
            .fix(fix)
        }
        other => Check::new(
            "clocksource",
            Status::Info,
            format!("clock source {other} (available: {avail})"),
        ),
    }
}

fn check_pi_throttling(t: &Tree, facts: &Facts) -> Check {
    let model = pi_model(t);
    let is_pi = model.as_deref().is_some_and(|m| m.contains("Raspberry Pi"));
    let (raw, source) = match (&facts.vcgencmd_throttled, t.read(PI_THROTTLED_SYSFS)) {
        (Some(v), _) => (Some(v.clone()), "vcgencmd get_throttled"),
        (None, Some(v)) => (Some(v), "/sys/…/soc:firmware/get_throttled"),
        (None, None) => (None, ""),
    };
    const FIX: &str = "use the official supply (Pi 4: 5.1 V 3 A, Pi 5: 5.1 V 5 A) and a \
                       heatsink or fan; check with `vcgencmd get_throttled`";
    let Some(raw) = raw else {
        return if is_pi {
            Check::new(
                "pi-power",
                Status::Info,
                "Raspberry Pi without vcgencmd: throttling flags not read",
            )
            .fix("sudo apt install raspi-utils (or libraspberrypi-bin), then rerun")
        } else {
            Check::new(
                "pi-power",
                Status::Info,
                "not a Raspberry Pi (no vcgencmd): throttling check skipped",
            )
        };
    };
    let Some(bits) = parse_throttled(&raw) else {
        return Check::new(
            "pi-power",
            Status::Warn,
            format!("cannot parse {source} output {raw:?}"),
        );
    };
    let (now, past) = throttled_flags(bits);
    if now.is_empty() && past.is_empty() {
        return Check::new(
            "pi-power",
            Status::Ok,
            format!("no under-voltage or throttling (0x{bits:x}, {source})"),
        );
    }
    let blocking = bits & 0b101 != 0;
    let mut summary = format!("0x{bits:x} ({source}):");
    if !now.is_empty() {
        summary += &format!(" now {}", now.join(", "));
    }
    if !past.is_empty() {
        summary += &format!(
            "{} since boot {}",
            if now.is_empty() { "" } else { ";" },
            past.join(", ")
        );
    }
    Check::new(
        "pi-power",
        if blocking { Status::Fail } else { Status::Warn },
        summary,
    )
    .why(
        "under-voltage and thermal throttling lower the CPU clock mid-run, so execution \
          times and every timing figure change under the loop",
    )
    .fix(FIX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    fn tree(files: &[(&str, &str)]) -> tempfile::TempDir {
        let d = tempfile::tempdir().expect("tempdir");
        for (p, c) in files {
            let path = d.path().join(p);
            fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
            fs::write(path, c).expect("write");
        }
        d
    }

    fn t(d: &tempfile::TempDir) -> Tree {
        Tree::new(d.path())
    }

    #[test]
    fn cpulists_parse_and_format() {
        assert_eq!(parse_cpulist("0-3,5,7-8\n"), vec![0, 1, 2, 3, 5, 7, 8]);
        assert_eq!(parse_cpulist(""), Vec::<usize>::new());
        assert_eq!(parse_cpulist("(null)"), Vec::<usize>::new());
        assert_eq!(parse_cpulist("managed_irq,domain,2-3"), vec![2, 3]);
        assert_eq!(format_cpulist(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
        assert_eq!(format_cpulist(&[]), "none");
        assert_eq!(
            suggested_isolation(&[0, 1, 2, 3]).as_deref(),
            Some("isolcpus=2-3 nohz_full=2-3 rcu_nocbs=2-3 irqaffinity=0-1")
        );
        assert_eq!(
            suggested_isolation(&[0, 1]).as_deref(),
            Some("isolcpus=1 nohz_full=1 rcu_nocbs=1 irqaffinity=0")
        );
        assert_eq!(suggested_isolation(&[0]), None);
    }

    #[test]
    fn proc_limits_parse() {
        let s = "Limit                     Soft Limit           Hard Limit           Units     \n\
                 Max locked memory         8388608              unlimited            bytes     \n\
                 Max realtime priority     0                    95                             \n";
        let m = parse_limits(s);
        assert_eq!(
            m["Max locked memory"],
            Rlimit {
                soft: 8388608,
                hard: UNLIMITED
            }
        );
        assert_eq!(m["Max realtime priority"], Rlimit { soft: 0, hard: 95 });
    }

    #[test]
    fn throttled_words_parse() {
        assert_eq!(parse_throttled("throttled=0x50005"), Some(0x50005));
        assert_eq!(parse_throttled("50000\n"), Some(0x50000));
        assert_eq!(parse_throttled("nonsense"), None);
        let (now, past) = throttled_flags(0x50005);
        assert_eq!(now, vec!["under-voltage", "throttled"]);
        assert_eq!(past, vec!["under-voltage", "throttled"]);
    }

    #[test]
    fn kernel_check_reads_the_realtime_flag_and_the_version() {
        let d = tree(&[("sys/kernel/realtime", "1\n")]);
        assert_eq!(check_kernel(&t(&d), &Facts::default()).status, Status::Ok);
        let d = tree(&[(
            "proc/sys/kernel/version",
            "#1 SMP PREEMPT_RT Debian 6.1.0-rt",
        )]);
        assert_eq!(check_kernel(&t(&d), &Facts::default()).status, Status::Ok);
        let d = tree(&[("proc/sys/kernel/version", "#1 SMP PREEMPT_DYNAMIC")]);
        let c = check_kernel(&t(&d), &Facts::default());
        assert_eq!(c.status, Status::Warn);
        assert!(c.fix.is_some());
        // uname -v is the fallback when the file is missing.
        let d = tree(&[]);
        let f = Facts {
            uname_version: Some("#1 SMP PREEMPT_RT".into()),
            ..Facts::default()
        };
        assert_eq!(check_kernel(&t(&d), &f).status, Status::Ok);
    }

    #[test]
    fn rt_throttling_levels() {
        for (v, want) in [
            ("-1", Status::Ok),
            ("950000", Status::Warn),
            ("0", Status::Fail),
            ("1000000", Status::Ok),
        ] {
            let d = tree(&[
                ("proc/sys/kernel/sched_rt_runtime_us", v),
                ("proc/sys/kernel/sched_rt_period_us", "1000000"),
            ]);
            assert_eq!(check_rt_throttling(&t(&d)).status, want, "{v}");
        }
    }

    #[test]
    fn limits_and_capabilities() {
        let user = |rt: u64, mem: u64| Facts {
            euid: Some(1000),
            rtprio: Some(Rlimit { soft: rt, hard: rt }),
            memlock: Some(Rlimit {
                soft: mem,
                hard: mem,
            }),
            ..Facts::default()
        };
        let none = Some(0u64);
        assert_eq!(check_rtprio(&user(0, 0), none, 80).status, Status::Fail);
        assert_eq!(check_rtprio(&user(50, 0), none, 80).status, Status::Warn);
        assert_eq!(check_rtprio(&user(90, 0), none, 80).status, Status::Ok);
        // CAP_SYS_NICE overrides the limit; root without the capability does not.
        let nice = Some(1u64 << CAP_SYS_NICE);
        assert_eq!(check_rtprio(&user(0, 0), nice, 80).status, Status::Ok);
        let mut root = user(0, 0);
        root.euid = Some(0);
        assert_eq!(check_rtprio(&root, none, 80).status, Status::Fail);
        assert_eq!(check_rtprio(&root, None, 80).status, Status::Ok);

        assert_eq!(check_memlock(&user(0, 8 << 20), none).status, Status::Warn);
        assert_eq!(check_memlock(&user(0, UNLIMITED), none).status, Status::Ok);
        let lock = Some(1u64 << CAP_IPC_LOCK);
        assert_eq!(check_memlock(&user(0, 0), lock).status, Status::Ok);
    }

    #[test]
    fn isolation_levels() {
        let cpus = [0, 1, 2, 3];
        let d = tree(&[("sys/devices/system/cpu/isolated", "\n")]);
        let c = check_isolation(&t(&d), &cpus);
        assert_eq!(c.status, Status::Warn);
        assert!(c.fix.as_deref().is_some_and(|f| f.contains("isolcpus=2-3")));
        let d = tree(&[
            ("sys/devices/system/cpu/isolated", "2-3"),
            ("sys/devices/system/cpu/nohz_full", "2-3"),
            ("proc/cmdline", "console=tty1 isolcpus=2,3 nohz_full=2,3"),
        ]);
        let c = check_isolation(&t(&d), &cpus);
        assert_eq!(c.status, Status::Ok, "{c:?}");
        assert!(c.summary.contains("isolcpus=2,3"));
        let d = tree(&[("sys/devices/system/cpu/isolated", "0-3")]);
        assert_eq!(check_isolation(&t(&d), &cpus).status, Status::Warn);
        assert_eq!(check_isolation(&t(&d), &[0]).status, Status::Info);
    }

    #[test]
    fn governor_levels() {
        let d = tree(&[
            (
                "sys/devices/system/cpu/cpu0/cpufreq/scaling_governor",
                "performance",
            ),
            (
                "sys/devices/system/cpu/cpu1/cpufreq/scaling_governor",
                "ondemand",
            ),
        ]);
        let c = check_governor(&t(&d), &[0, 1]);
        assert_eq!(c.status, Status::Warn);
        assert!(c.summary.contains("ondemand on 1"), "{}", c.summary);
        let d = tree(&[]);
        assert_eq!(check_governor(&t(&d), &[0, 1]).status, Status::Info);
    }

    #[test]
    fn shm_levels() {
        let d = tree(&[("dev/shm/.keep", "")]);
        let f = |free: u64| Facts {
            shm: Some(Ok(FsSpace {
                total_bytes: 1 << 30,
                free_bytes: free,
            })),
            ..Facts::default()
        };
        assert_eq!(check_shm(&t(&d), &f(1 << 30)).status, Status::Ok);
        assert_eq!(check_shm(&t(&d), &f(32 << 20)).status, Status::Warn);
        assert_eq!(check_shm(&t(&d), &f(1 << 20)).status, Status::Fail);
        let empty = tree(&[]);
        assert_eq!(check_shm(&t(&empty), &f(1 << 30)).status, Status::Fail);
    }

    #[test]
    fn iceoryx2_names_are_recognized() {
        let h = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        assert_eq!(
            iceoryx2_shm_prefix(&format!("iox2_{h}_node.0_10_0.global_mgmt")),
            Some("iox2_")
        );
        assert_eq!(
            iceoryx2_shm_prefix(&format!("quad_run_{h}_3169.data")),
            Some("quad_run_")
        );
        assert_eq!(iceoryx2_shm_prefix(&format!("x_{h}.dynamic")), Some("x_"));
        assert_eq!(iceoryx2_shm_prefix("pulse-shm-1234"), None);
        assert_eq!(iceoryx2_shm_prefix("iox2_short.data"), None);
    }

    #[cfg(unix)]
    #[test]
    fn only_this_users_dead_runs_shm_files_are_listed_for_removal() {
        use std::time::Duration;
        let h = "0354a209029e7d094a819e2d4030ea331e6caaf0";
        let dead = format!("dev/shm/quad0123456789abcdef_{h}_1.data");
        let marker = format!("dev/shm/quad0123456789abcdef_{h}_node.0_10_0.global_mgmt");
        let live = format!("dev/shm/quadfedcba9876543210_{h}_2.data");
        let other = format!("dev/shm/iox2_{h}_3.data");
        let files = [
            (dead.as_str(), "x"),
            (marker.as_str(), ""),
            (live.as_str(), "x"),
            (other.as_str(), "x"),
            ("proc/77/comm", "rt-controller"),
        ];
        let d = tree(&files);
        fs::create_dir_all(d.path().join("proc/77/fd")).expect("fd dir");
        std::os::unix::fs::symlink(format!("/{live}"), d.path().join("proc/77/fd/5"))
            .expect("symlink");
        // SAFETY: no preconditions.
        let me = unsafe { libc::geteuid() };
        let mut got = dead_run_shm_files(&t(&d), me, Duration::ZERO);
        got.sort();
        assert_eq!(got, vec![d.path().join(&dead), d.path().join(&marker)]);
        // Another user's files, and files younger than the age limit, are left alone.
        assert!(dead_run_shm_files(&t(&d), me.wrapping_add(1), Duration::ZERO).is_empty());
        assert!(dead_run_shm_files(&t(&d), me, Duration::from_secs(3600)).is_empty());
    }

    #[cfg(unix)]
    #[test]
    fn stale_iceoryx2_files_are_told_from_a_live_run() {
        let h = "0354a209029e7d094a819e2d4030ea331e6caaf0";
        let data = format!("dev/shm/iox2_{h}_31.data");
        let files = [
            (data.as_str(), "x"),
            ("tmp/iceoryx2/nodes/iox2_1.node_monitor", ""),
            ("proc/77/comm", "rt-controller"),
        ];
        let d = tree(&files);
        let roots = vec![ICEORYX2_ROOT.to_string()];
        fs::create_dir_all(d.path().join("proc/77/fd")).expect("fd dir");
        let c = check_stale_iceoryx2(&t(&d), &roots);
        assert_eq!(c.status, Status::Warn, "{c:?}");
        assert!(c
            .summary
            .contains("1 in /dev/shm (prefix iox2_), 1 under /tmp/iceoryx2"));
        assert!(c
            .fix
            .as_deref()
            .is_some_and(|f| f.contains("rm -f /dev/shm/iox2_*")));
        // The same files held open by a live process: an active run, nothing stale.
        std::os::unix::fs::symlink(format!("/{data}"), d.path().join("proc/77/fd/5"))
            .expect("symlink");
        let c = check_stale_iceoryx2(&t(&d), &roots);
        assert_eq!(c.status, Status::Ok, "{c:?}");
        assert!(c.summary.contains("77 (rt-controller)"));
        // Only the clean-exit marker: nothing to report.
        let d = tree(&[(
            "dev/shm/iox2_9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt",
            "",
        )]);
        assert_eq!(check_stale_iceoryx2(&t(&d), &roots).status, Status::Ok);
    }

    #[cfg(unix)]
    #[test]
    fn quadctl_run_roots_are_judged_one_run_at_a_time() {
        let h = "112437a14a36c452eeea7e2aefc2af954fc5a3f2";
        let live_shm = format!("dev/shm/qlive_{h}_1.dynamic");
        let dead_shm = format!("dev/shm/qdead_{h}_2.dynamic");
        let d = tree(&[
            (live_shm.as_str(), "x"),
            (dead_shm.as_str(), "x"),
            ("tmp/quadctl-ipc/qlive/owner.json", "{}"),
            ("tmp/quadctl-ipc/qlive/services/qlive_a.service", ""),
            ("tmp/quadctl-ipc/qdead/owner.json", "{}"),
            ("tmp/quadctl-ipc/qdead/nodes/qdead_1.node_monitor", ""),
            ("proc/42/comm", "quadctl"),
        ]);
        fs::create_dir_all(d.path().join("proc/42/fd")).expect("fd dir");
        std::os::unix::fs::symlink(format!("/{live_shm}"), d.path().join("proc/42/fd/3"))
            .expect("symlink");
        let c = check_stale_iceoryx2(&t(&d), &Options::default().iceoryx2_roots);
        assert_eq!(c.status, Status::Warn, "{c:?}");
        assert!(
            c.summary
                .contains("1 in /dev/shm (prefix qdead_), 2 under /tmp/quadctl-ipc/qdead"),
            "{}",
            c.summary
        );
        assert!(c.summary.contains("a run is active (pid 42 (quadctl))"));
        let fix = c.fix.unwrap_or_default();
        assert!(fix.contains("rm -f /dev/shm/qdead_*"), "{fix}");
        assert!(fix.contains("rm -rf /tmp/quadctl-ipc/qdead"), "{fix}");
        assert!(!fix.contains("qlive"), "{fix}");
    }

    #[test]
    fn clocksource_levels() {
        let base = "sys/devices/system/clocksource/clocksource0";
        for (cur, want) in [
            ("arch_sys_counter", Status::Ok),
            ("tsc", Status::Ok),
            ("hpet", Status::Warn),
            ("jiffies", Status::Warn),
        ] {
            let d = tree(&[
                (&format!("{base}/current_clocksource"), cur),
                (&format!("{base}/available_clocksource"), "tsc hpet acpi_pm"),
            ]);
            assert_eq!(check_clocksource(&t(&d)).status, want, "{cur}");
        }
    }

    #[test]
    fn pi_throttling_levels() {
        let pi = "Raspberry Pi 4 Model B Rev 1.5\0";
        for (word, want) in [
            ("0", Status::Ok),
            ("50000", Status::Warn),
            ("8", Status::Warn),
            ("50005", Status::Fail),
        ] {
            let d = tree(&[("proc/device-tree/model", pi), (PI_THROTTLED_SYSFS, word)]);
            assert_eq!(check_pi_throttling(&t(&d), &Facts::default()).status, want);
        }
        // vcgencmd output wins over the sysfs file.
        let d = tree(&[("proc/device-tree/model", pi), (PI_THROTTLED_SYSFS, "0")]);
        let f = Facts {
            vcgencmd_throttled: Some("throttled=0x1".into()),
            ..Facts::default()
        };
        assert_eq!(check_pi_throttling(&t(&d), &f).status, Status::Fail);
        let d = tree(&[("proc/device-tree/model", pi)]);
        assert_eq!(
            check_pi_throttling(&t(&d), &Facts::default()).status,
            Status::Info
        );
        let d = tree(&[]);
        let c = check_pi_throttling(&t(&d), &Facts::default());
        assert_eq!(c.status, Status::Info);
        assert!(c.summary.contains("not a Raspberry Pi"));
    }

    #[test]
    fn exit_code_is_the_worst_status() {
        let c = |s| Check::new("x", s, "");
        assert_eq!(exit_code(&[c(Status::Ok), c(Status::Info)]), 0);
        assert_eq!(exit_code(&[c(Status::Ok), c(Status::Warn)]), 1);
        assert_eq!(exit_code(&[c(Status::Warn), c(Status::Fail)]), 2);
        assert_eq!(exit_code(&[]), 0);
    }

    #[test]
    fn fake_root_facts_come_from_the_tree() {
        let d = tree(&[
            (
                "proc/self/limits",
                "Limit                     Soft Limit           Hard Limit           Units     \n\
                 Max locked memory         unlimited            unlimited            bytes     \n\
                 Max realtime priority     95                   95                             \n",
            ),
            (
                "proc/self/status",
                "Name:\tquadctl\nUid:\t1000\t1001\t1000\t1000\n",
            ),
            ("dev/shm/.keep", ""),
        ]);
        let f = Facts::gather(d.path());
        assert_eq!(f.euid, Some(1001));
        assert_eq!(f.rtprio, Some(Rlimit { soft: 95, hard: 95 }));
        assert_eq!(f.memlock.map(|l| l.soft), Some(UNLIMITED));
        assert!(matches!(f.shm, Some(Ok(_))));
        assert_eq!(f.vcgencmd_throttled, None);
    }
}
