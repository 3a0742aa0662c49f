//! What the numbers were measured on: CPU, kernel, real-time settings, and the host's steal
//! time and load during each measurement. Readers are pure functions of file contents (unit
//! tested); the `describe` / `CpuTimes::read` shells read /proc and /sys and never fail:
//! what cannot be read is reported as such.

use serde::{Deserialize, Serialize};
use std::fs;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MachineInfo {
    pub arch: String,
    pub cpu_model: String,
    pub cpus_online: usize,
    /// CPUs this process may run on (its affinity mask).
    pub cpus_allowed: Vec<usize>,
    pub kernel_release: String,
    /// `uname -v`.
    pub kernel_version: String,
    pub preempt_rt: bool,
    /// Why `preempt_rt` is what it is (`/sys/kernel/realtime`, `uname -v`).
    pub preempt_rt_evidence: String,
    pub sched_rt_runtime_us: Option<i64>,
    pub sched_rt_period_us: Option<i64>,
    /// Human reading of the two values above.
    pub rt_throttling: String,
    /// Governor per CPU, or why there is none (no cpufreq in most VMs).
    pub cpu_governor: String,
    /// `/sys/devices/system/cpu/isolated` ("" = none).
    pub isolated_cpus: String,
    pub nohz_full: String,
    pub clocksource: String,
    /// The CPU flags say a hypervisor is underneath.
    pub virtualized: Option<bool>,
    pub memory_total_mib: Option<u64>,
    pub root: bool,
    /// `release` or `debug` (debug numbers are meaningless).
    pub build_profile: String,
    /// 1-minute load average when the bench started.
    pub loadavg_at_start: Option<f64>,
    /// Why this process is believed to run under a user-mode instruction-set emulator
    /// (qemu-user), or None when it runs natively as far as can be told. Under emulation
    /// every timing is the emulator's on the host, not the target hardware's.
    #[serde(default)]
    pub emulated: Option<String>,
}

fn read(path: &str) -> Option<String> {
    fs::read_to_string(path).ok().map(|s| s.trim().to_string())
}

/// The CPU model from /proc/cpuinfo on x86 (`model name`) or arm (`model name`, else
/// `Hardware`/`CPU part`), else "unknown".
pub fn cpu_model_from(cpuinfo: &str, device_tree_model: Option<&str>) -> String {
    let field = |key: &str| {
        cpuinfo.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            (k.trim() == key).then(|| v.trim().to_string())
        })
    };
    if let Some(m) = field("model name").filter(|m| !m.is_empty()) {
        return m;
    }
    if let Some(m) = device_tree_model.map(|m| m.trim_matches('\0').trim().to_string()) {
        if !m.is_empty() {
            return m;
        }
    }
    if let Some(h) = field("Hardware") {
        return h;
    }
    match (field("CPU implementer"), field("CPU part")) {
        (Some(i), Some(p)) => format!("CPU implementer {i}, part {p}"),
        _ => "unknown".to_string(),
    }
}

/// PREEMPT_RT from `/sys/kernel/realtime` (1 on RT kernels) or `PREEMPT_RT` in `uname -v`.
pub fn preempt_rt_from(realtime_file: Option<&str>, uname_v: &str) -> (bool, String) {
    match realtime_file.map(str::trim) {
        Some("1") => (true, "/sys/kernel/realtime = 1".to_string()),
        Some(other) => (
            uname_v.contains("PREEMPT_RT"),
            format!("/sys/kernel/realtime = {other}; uname -v: {uname_v}"),
        ),
        None => {
            let rt = uname_v.contains("PREEMPT_RT");
            (
                rt,
                format!("/sys/kernel/realtime absent; uname -v: {uname_v}"),
            )
        }
    }
}

pub fn rt_throttling_text(runtime_us: Option<i64>, period_us: Option<i64>) -> String {
    match (runtime_us, period_us) {
        (Some(-1), _) => {
            "off (sched_rt_runtime_us = -1): a runaway RT task can hang the CPU".to_string()
        }
        (Some(r), Some(p)) if p > 0 => format!(
            "on: RT tasks get {} ms per {} ms ({:.0} %), then are stalled",
            r / 1000,
            p / 1000,
            100.0 * r as f64 / p as f64
        ),
        (Some(r), _) => format!("sched_rt_runtime_us = {r}"),
        (None, _) => "unknown (no /proc/sys/kernel/sched_rt_runtime_us)".to_string(),
    }
}

/// Which architecture family /proc/cpuinfo describes, from its field names: `x86` (`vendor_id`,
/// `flags`) or `arm` (`CPU implementer`, `Features`); None when it cannot tell.
pub fn cpuinfo_family(cpuinfo: &str) -> Option<&'static str> {
    let has = |key: &str| {
        cpuinfo
            .lines()
            .any(|l| l.split_once(':').is_some_and(|(k, _)| k.trim() == key))
    };
    if has("vendor_id") || has("flags") {
        Some("x86")
    } else if has("CPU implementer") || has("Features") {
        Some("arm")
    } else {
        None
    }
}

fn arch_family(arch: &str) -> Option<&'static str> {
    match arch {
        "x86_64" | "x86" | "i686" | "i386" => Some("x86"),
        "aarch64" | "arm" | "armv7l" | "armv8l" => Some("arm"),
        _ => None,
    }
}

/// Evidence that a process built for `build_arch` runs under a user-mode emulator: the kernel's
/// executable of the thread (`/proc/thread-self/exe`, which qemu-user does not rewrite, unlike
/// `/proc/self/exe`) is a `qemu-*` binary (or lies in a `qemu-*` directory), or /proc/cpuinfo
/// (passed through from the host by qemu-user) describes another architecture family than the
/// binary's. None: native.
pub fn emulation_from(build_arch: &str, cpuinfo: &str, kernel_exe: Option<&str>) -> Option<String> {
    if let Some(exe) = kernel_exe {
        // `/usr/bin/qemu-aarch64-static`, or a wrapper such as
        // `/usr/libexec/qemu-binfmt/aarch64-binfmt-P`.
        if exe.split('/').any(|c| c.starts_with("qemu-")) {
            return Some(format!(
                "{build_arch} binary run by {exe} (qemu user-mode emulation, per \
                 /proc/thread-self/exe)"
            ));
        }
    }
    match (arch_family(build_arch), cpuinfo_family(cpuinfo)) {
        (Some(ours), Some(cpu)) if ours != cpu => Some(format!(
            "{build_arch} binary on a CPU that /proc/cpuinfo describes as {cpu} (user-mode \
             emulation, e.g. qemu-user)"
        )),
        _ => None,
    }
}

/// `uname` release and version.
pub fn uname() -> (String, String, String) {
    // SAFETY: utsname is plain data; uname fills it or fails.
    let mut u: libc::utsname = unsafe { std::mem::zeroed() };
    // SAFETY: `u` is a valid, writable utsname.
    if unsafe { libc::uname(&mut u) } != 0 {
        return ("unknown".into(), "unknown".into(), "unknown".into());
    }
    let s = |f: &[libc::c_char]| {
        let bytes: Vec<u8> = f
            .iter()
            .take_while(|&&c| c != 0)
            .map(|&c| c as u8)
            .collect();
        String::from_utf8_lossy(&bytes).into_owned()
    };
    (s(&u.release), s(&u.version), s(&u.machine))
}

/// CPUs this process may run on, ascending.
pub fn allowed_cpus() -> Vec<usize> {
    let mut v: Vec<usize> = core_affinity::get_core_ids()
        .unwrap_or_default()
        .into_iter()
        .map(|c| c.id)
        .collect();
    v.sort_unstable();
    if v.is_empty() {
        v.push(0);
    }
    v
}

fn governors(cpus: usize) -> String {
    let mut seen: Vec<(usize, String)> = Vec::new();
    for c in 0..cpus {
        if let Some(g) = read(&format!(
            "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
        )) {
            seen.push((c, g));
        }
    }
    if seen.is_empty() {
        return "n/a (no cpufreq: fixed or host-controlled frequency)".to_string();
    }
    let first = seen[0].1.clone();
    if seen.iter().all(|(_, g)| *g == first) {
        format!("{first} (all {} CPUs)", seen.len())
    } else {
        seen.iter()
            .map(|(c, g)| format!("cpu{c}={g}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

pub fn loadavg_1m() -> Option<f64> {
    read("/proc/loadavg")?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Reads everything; never fails.
pub fn describe() -> MachineInfo {
    let (release, version, arch) = uname();
    let cpuinfo = read("/proc/cpuinfo").unwrap_or_default();
    let dt = read("/proc/device-tree/model");
    let (preempt_rt, evidence) = preempt_rt_from(read("/sys/kernel/realtime").as_deref(), &version);
    let num = |p: &str| read(p).and_then(|s| s.parse::<i64>().ok());
    let runtime = num("/proc/sys/kernel/sched_rt_runtime_us");
    let period = num("/proc/sys/kernel/sched_rt_period_us");
    let cpus_online = rt_runtime::config::online_cpus();
    let kernel_exe = fs::read_link("/proc/thread-self/exe")
        .ok()
        .map(|p| p.display().to_string());
    let emulated = emulation_from(std::env::consts::ARCH, &cpuinfo, kernel_exe.as_deref());
    let virtualized = if cpuinfo.is_empty() {
        None
    } else if cpuinfo.contains(" hypervisor") {
        Some(true)
    } else if arch == "x86_64" {
        Some(false)
    } else {
        // No flag to tell on arm: unknown rather than a guess.
        None
    };
    MachineInfo {
        arch,
        cpu_model: cpu_model_from(&cpuinfo, dt.as_deref()),
        cpus_online,
        cpus_allowed: allowed_cpus(),
        kernel_release: release,
        kernel_version: version,
        preempt_rt,
        preempt_rt_evidence: evidence,
        sched_rt_runtime_us: runtime,
        sched_rt_period_us: period,
        rt_throttling: rt_throttling_text(runtime, period),
        cpu_governor: governors(cpus_online),
        isolated_cpus: read("/sys/devices/system/cpu/isolated").unwrap_or_default(),
        nohz_full: read("/sys/devices/system/cpu/nohz_full").unwrap_or_default(),
        clocksource: read("/sys/devices/system/clocksource/clocksource0/current_clocksource")
            .unwrap_or_else(|| "unknown".into()),
        virtualized,
        memory_total_mib: read("/proc/meminfo").and_then(|m| {
            m.lines()
                .find(|l| l.starts_with("MemTotal:"))?
                .split_whitespace()
                .nth(1)?
                .parse::<u64>()
                .ok()
                .map(|kib| kib / 1024)
        }),
        // SAFETY: geteuid has no preconditions.
        root: unsafe { libc::geteuid() } == 0,
        build_profile: if cfg!(debug_assertions) {
            "debug".into()
        } else {
            "release".into()
        },
        loadavg_at_start: loadavg_1m(),
        emulated,
    }
}

/// Aggregate CPU time from the `cpu` line of /proc/stat, in clock ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CpuTimes {
    pub total: u64,
    pub steal: u64,
    pub idle: u64,
}

impl CpuTimes {
    /// From the text of /proc/stat (the first `cpu ` line).
    pub fn parse(stat: &str) -> Option<Self> {
        let line = stat.lines().find(|l| l.starts_with("cpu "))?;
        let v: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .filter_map(|x| x.parse().ok())
            .collect();
        if v.len() < 4 {
            return None;
        }
        // user nice system idle iowait irq softirq steal guest guest_nice; guest time is
        // already inside user, so it is not added again.
        let total: u64 = v.iter().take(8).sum();
        Some(Self {
            total,
            steal: v.get(7).copied().unwrap_or(0),
            idle: v[3] + v.get(4).copied().unwrap_or(0),
        })
    }

    pub fn read() -> Option<Self> {
        Self::parse(&fs::read_to_string("/proc/stat").ok()?)
    }
}

/// Host steal time and load over one measurement window.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Steal {
    /// /proc/stat could be read at both ends.
    pub available: bool,
    /// CPU time stolen by the host, summed over all CPUs (ms).
    pub steal_ms: f64,
    /// Stolen share of all CPU time in the window (%).
    pub steal_pct: f64,
    /// Busy (non-idle) share of all CPU time in the window (%): the other engineers' builds,
    /// the load generator and the bench itself.
    pub busy_pct: f64,
    pub wall_s: f64,
}

/// Starts a steal-time window.
#[derive(Debug, Clone, Copy)]
pub struct StealMeter {
    start: Option<CpuTimes>,
    t0: std::time::Instant,
}

impl StealMeter {
    pub fn start() -> Self {
        Self {
            start: CpuTimes::read(),
            t0: std::time::Instant::now(),
        }
    }

    pub fn stop(&self) -> Steal {
        let wall_s = self.t0.elapsed().as_secs_f64();
        match (self.start, CpuTimes::read()) {
            (Some(a), Some(b)) => window(&a, &b, ticks_per_s(), wall_s),
            _ => Steal {
                wall_s,
                ..Steal::default()
            },
        }
    }
}

fn ticks_per_s() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as f64
    } else {
        100.0
    }
}

/// Steal and busy share between two snapshots.
pub fn window(a: &CpuTimes, b: &CpuTimes, ticks_per_s: f64, wall_s: f64) -> Steal {
    let total = b.total.saturating_sub(a.total);
    let steal = b.steal.saturating_sub(a.steal);
    let idle = b.idle.saturating_sub(a.idle);
    let pct = |x: u64| {
        if total == 0 {
            0.0
        } else {
            100.0 * x as f64 / total as f64
        }
    };
    Steal {
        available: true,
        steal_ms: 1000.0 * steal as f64 / ticks_per_s,
        steal_pct: pct(steal),
        busy_pct: pct(total.saturating_sub(idle).saturating_sub(steal)),
        wall_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_model_on_x86_and_arm() {
        let x86 =
            "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Processor\nflags\t: fpu hypervisor\n";
        assert_eq!(cpu_model_from(x86, None), "Intel(R) Xeon(R) Processor");
        let pi = "processor\t: 0\nBogoMIPS\t: 108.00\nCPU implementer\t: 0x41\nCPU part\t: 0xd08\n";
        assert_eq!(
            cpu_model_from(pi, Some("Raspberry Pi 4 Model B Rev 1.4\0")),
            "Raspberry Pi 4 Model B Rev 1.4"
        );
        assert_eq!(cpu_model_from(pi, None), "CPU implementer 0x41, part 0xd08");
        assert_eq!(cpu_model_from("", None), "unknown");
    }

    #[test]
    fn emulation_detection() {
        let x86 = "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) \
                   Processor\nflags\t\t: fpu vme hypervisor\n";
        let pi = "processor\t: 0\nBogoMIPS\t: 108.00\nFeatures\t: fp asimd\nCPU implementer\t: \
                  0x41\nCPU part\t: 0xd08\n";
        assert_eq!(cpuinfo_family(x86), Some("x86"));
        assert_eq!(cpuinfo_family(pi), Some("arm"));
        assert_eq!(cpuinfo_family(""), None);
        // Native: the binary's architecture matches the CPU, the executable is our own.
        assert_eq!(
            emulation_from("x86_64", x86, Some("/usr/bin/quadctl")),
            None
        );
        assert_eq!(
            emulation_from("aarch64", pi, Some("/opt/quad/bin/quad-bench")),
            None
        );
        assert_eq!(emulation_from("aarch64", "", None), None);
        assert_eq!(emulation_from("riscv64", x86, None), None);
        // qemu-user on x86: the host's cpuinfo shows through, the kernel's exe is qemu.
        let why =
            emulation_from("aarch64", x86, Some("/usr/bin/qemu-aarch64-static")).expect("emulated");
        assert!(why.contains("qemu-aarch64-static"), "{why}");
        let why = emulation_from("aarch64", x86, None).expect("emulated");
        assert!(why.contains("x86"), "{why}");
        // A qemu that emulates /proc/cpuinfo is still caught by its executable.
        assert!(emulation_from("aarch64", pi, Some("/usr/bin/qemu-aarch64")).is_some());
        assert!(emulation_from(
            "aarch64",
            pi,
            Some("/usr/libexec/qemu-binfmt/aarch64-binfmt-P")
        )
        .is_some());
    }

    #[test]
    fn preempt_rt_detection() {
        assert!(preempt_rt_from(Some("1\n"), "#1 SMP PREEMPT_RT").0);
        assert!(!preempt_rt_from(None, "#1 SMP PREEMPT_DYNAMIC").0);
        let (rt, why) = preempt_rt_from(None, "#1 SMP PREEMPT_RT Tue");
        assert!(rt);
        assert!(why.contains("absent"));
        assert!(!preempt_rt_from(Some("0"), "#1 SMP").0);
    }

    #[test]
    fn throttling_text() {
        assert!(rt_throttling_text(Some(950_000), Some(1_000_000)).contains("950 ms per 1000 ms"));
        assert!(rt_throttling_text(Some(-1), Some(1_000_000)).starts_with("off"));
        assert!(rt_throttling_text(None, None).starts_with("unknown"));
    }

    #[test]
    fn proc_stat_and_steal_window() {
        let a = CpuTimes::parse("cpu  100 0 50 800 10 0 0 40 0 0\ncpu0 1 2 3 4\n").expect("a");
        assert_eq!(a.total, 1000);
        assert_eq!(a.steal, 40);
        assert_eq!(a.idle, 810);
        let b = CpuTimes::parse("cpu  150 0 50 840 10 0 0 50 0 0\n").expect("b");
        let s = window(&a, &b, 100.0, 1.0);
        assert!(s.available);
        assert!((s.steal_ms - 100.0).abs() < 1e-9);
        assert!((s.steal_pct - 10.0).abs() < 1e-9);
        assert!((s.busy_pct - 50.0).abs() < 1e-9);
        assert!(CpuTimes::parse("intr 1 2").is_none());
    }

    #[test]
    fn describe_never_fails() {
        let m = describe();
        assert!(m.cpus_online >= 1);
        assert!(!m.cpus_allowed.is_empty());
        assert!(!m.kernel_release.is_empty());
    }
}
