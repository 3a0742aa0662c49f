//! The supervisor loop of `quadctl run`.

use super::recorder::Recorder;
use super::setup::{self, Owner};
use super::timing::{self, CpuTimes, InstanceInfo};
use super::RunOptions;
use crate::report;
use crate::summary::{ControllerSummary, RunSummary};
use anyhow::{anyhow, bail, Context, Result};
use msgs::iceoryx2::port::publisher::Publisher;
use msgs::{
    cleanup_dead_nodes, open_service, publisher, Header, ProcessKind, Role, RunControl, RunEnv,
};
use rt_runtime::process::exit;
use rt_runtime::{now_ns, sleep_until_ns};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::ffi::OsString;
use std::fs::OpenOptions;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Supervisor loop period.
const TICK_NS: u64 = 10_000_000;
/// Scenario time past the duration before the run is stopped (the last sample is at
/// `duration`; a little more lets it reach the recorder).
const END_MARGIN_S: f64 = 0.15;
/// SCHED_FIFO priority of a real-time child's set-up: above every ordinary process, below
/// every real-time loop (the others keep running while one restarts).
const SETUP_PRIORITY: i32 = 1;
/// The bridge process of a split run.
const BRIDGE: &str = "quad-bridge";
/// How far past the join timeout the supervisor waits for its bridge's word.
const JOIN_GRACE_S: f64 = 10.0;
/// The least time between the first join and t0 a joining side needs to start its processes.
const JOIN_MIN_LEAD_NS: u64 = 300_000_000;
/// How long children get to stop after SIGTERM before SIGKILL.
const STOP_GRACE_NS: u64 = 3_000_000_000;

/// How a run ended.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    pub out_dir: PathBuf,
    /// The signal that stopped it early (SIGINT = 2, SIGTERM = 15).
    pub interrupted_by: Option<i32>,
    pub summary: RunSummary,
    pub timing: Value,
    pub table: String,
}

struct ChildProc {
    name: &'static str,
    kind: ProcessKind,
    bin: PathBuf,
    args: Vec<OsString>,
    log: PathBuf,
    child: Option<Child>,
    instance: u64,
    instances: Vec<InstanceInfo>,
    /// A restart is due at this CLOCK_MONOTONIC instant.
    restart_at: Option<u64>,
    /// SCHED_FIFO priority the process starts with (its set-up, before it applies its own):
    /// a restarted controller's set-up starved by ordinary load (a build) took 360 ms instead
    /// of 40, and the vehicle, its motors held, tilted past recovery meanwhile.
    setup_priority: Option<i32>,
}

impl ChildProc {
    fn spawn(&mut self, started: &Instant) -> Result<()> {
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
            .with_context(|| format!("cannot open {}", self.log.display()))?;
        let log2 = log.try_clone()?;
        let mut cmd = Command::new(&self.bin);
        cmd.args(&self.args)
            .arg("--instance")
            .arg(self.instance.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::from(log))
            .stderr(Stdio::from(log2));
        if let Some(priority) = self.setup_priority {
            use std::os::unix::process::CommandExt;
            // SAFETY: the hook runs in the forked child before exec and only makes one
            // async-signal-safe system call on a copied integer. Not granted (no privilege):
            // the set-up runs at normal priority, and the process reports its own RT status.
            unsafe {
                cmd.pre_exec(move || {
                    let param = libc::sched_param {
                        sched_priority: priority,
                    };
                    libc::sched_setscheduler(0, libc::SCHED_FIFO, &param);
                    Ok(())
                });
            }
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start {}", self.bin.display()))?;
        self.instances.push(InstanceInfo {
            instance: self.instance,
            pid: child.id(),
            exit: "running".into(),
            wall_start_s: started.elapsed().as_secs_f64(),
            wall_end_s: None,
        });
        self.child = Some(child);
        Ok(())
    }

    fn pid(&self) -> Option<i32> {
        self.child.as_ref().map(|c| c.id() as i32)
    }

    /// The exit of the running instance, if it has exited.
    fn poll_exit(&mut self, started: &Instant) -> Option<std::process::ExitStatus> {
        let st = self.child.as_mut()?.try_wait().ok()??;
        self.child = None;
        if let Some(i) = self.instances.last_mut() {
            i.exit = describe(&st);
            i.wall_end_s = Some(started.elapsed().as_secs_f64());
        }
        Some(st)
    }

    /// SIGTERM, then waits for the exit (for a child nothing else reaps yet).
    fn terminate(&mut self) {
        self.signal(libc::SIGTERM);
        if let Some(mut c) = self.child.take() {
            let _ = c.wait();
        }
    }

    fn signal(&self, sig: i32) {
        if let Some(pid) = self.pid() {
            // SAFETY: kill with a pid of our own child and a valid signal.
            unsafe { libc::kill(pid, sig) };
        }
    }

    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(5)..].join("\n")
    }
}

fn describe(st: &std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(s)) => format!("signal {s}"),
        _ => "unknown".into(),
    }
}

fn find_bins(opts: &RunOptions) -> Result<PathBuf> {
    let dir = match (&opts.bin_dir, std::env::var_os("QUADCTL_BIN_DIR")) {
        (Some(d), _) => d.clone(),
        (None, Some(d)) => PathBuf::from(d),
        (None, None) => std::env::current_exe()
            .context("cannot find the quadctl executable")?
            .parent()
            .map(Path::to_path_buf)
            .ok_or_else(|| anyhow!("quadctl executable has no directory"))?,
    };
    let split = opts.split.is_some().then_some(BRIDGE);
    for b in ["plant-sim", "sensors", "rt-controller"]
        .into_iter()
        .chain(split)
    {
        if !dir.join(b).is_file() {
            bail!(
                "cannot find the `{b}` binary in {} (build every package: `cargo build --release --workspace`, or point --bin-dir / QUADCTL_BIN_DIR at them)",
                dir.display()
            );
        }
    }
    Ok(dir)
}

/// What a [`SuperviseHook`] sees of a child at a tick.
#[derive(Debug, Clone, Copy)]
pub struct ChildView {
    pub name: &'static str,
    pub kind: ProcessKind,
    /// None while it is dead and waiting for its restart.
    pub pid: Option<i32>,
    /// Which start of it is running (0 = first).
    pub instance: u64,
}

/// What a hook asks the supervisor to do after a tick.
#[derive(Debug, Clone, Default)]
pub struct HookAction {
    /// Signals to send: (child name, signal).
    pub signals: Vec<(&'static str, i32)>,
    /// End the run now (as at its end: stop, reports).
    pub stop: bool,
}

/// Something that rides along a real-time run (the real-time soak): called at every
/// supervisor tick (10 ms, SCHED_OTHER) after the recorder has been polled and dead children
/// handled.
pub trait SuperviseHook {
    fn tick(
        &mut self,
        scenario_t: f64,
        recorder: &mut Recorder,
        children: &[ChildView],
    ) -> Result<HookAction>;
}

/// One real-time run, start to end.
pub fn run(opts: &RunOptions) -> Result<RunOutcome> {
    run_inner(opts, None)
}

/// A real-time run with a hook called at every supervisor tick.
pub fn run_with(opts: &RunOptions, hook: &mut dyn SuperviseHook) -> Result<RunOutcome> {
    run_inner(opts, Some(hook))
}

fn run_inner(opts: &RunOptions, hook: Option<&mut dyn SuperviseHook>) -> Result<RunOutcome> {
    opts.validate()?;
    let bins = find_bins(opts)?;
    // Files of the run (data, reports, iceoryx2) are for this user only.
    // SAFETY: umask takes a plain mode.
    unsafe { libc::umask(0o077) };
    report::prepare_out_dir(&opts.out_dir)?;
    let out = opts.out_dir.clone();
    let proc_dir = out.join("proc");
    if proc_dir.exists() {
        std::fs::remove_dir_all(&proc_dir)
            .with_context(|| format!("cannot clear {}", proc_dir.display()))?;
    }
    std::fs::create_dir_all(&proc_dir)?;
    let started = Instant::now();
    msgs::iceoryx2::prelude::set_log_level(msgs::iceoryx2::prelude::LogLevel::Error);

    // Signals: count them; the loop stops on the first.
    let signal = Arc::new(AtomicUsize::new(0));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_usize(sig, Arc::clone(&signal), sig as usize)
            .context("cannot install signal handlers")?;
    }

    for p in setup::remove_dead_runs(&opts.ipc_base) {
        eprintln!("removed the files of an earlier run that was killed ({p})");
    }
    let n = setup::remove_dead_shm();
    if n > 0 {
        eprintln!("removed {n} /dev/shm file(s) of this user's dead runs");
    }
    let run_id = setup::new_run_id();
    let prefix = setup::prefix_of(run_id);
    let root = setup::create_root(
        &opts.ipc_base,
        &Owner {
            pid: std::process::id() as i32,
            run_id,
            prefix: prefix.clone(),
        },
    )?;
    let env = RunEnv::new(run_id, &prefix, &root)?;
    let ctx = Ctx {
        bins: &bins,
        out: &out,
        started: &started,
        signal: &signal,
    };
    let (result, env) = match &opts.split {
        None => (supervise(opts, &env, &ctx, hook, None), env),
        Some(sp) => match start_split(opts, sp, env.clone(), &ctx) {
            Ok((eff, env, split)) => (supervise(&eff, &env, &ctx, hook, Some(split)), env),
            Err(e) => (Err(e), env),
        },
    };
    // Whatever happened: every file of the run goes.
    if let Ok(cfg) = env.config(Role::Supervisor) {
        cleanup_dead_nodes(&cfg);
    }
    env.remove_files();
    result
}

/// The bridge of a split run, already running, and the agreed t0 on this host's clock.
struct SplitStart {
    bridge: ChildProc,
    start_ns: u64,
}

/// The scenario this side runs with: the plant side's own; the controller side's is the plant
/// side's, offered over the link, with this host's `[realtime]` section.
fn effective_scenario(sc: &scenario::Scenario) -> scenario::Scenario {
    let mut effective = sc.clone();
    effective.realtime = effective
        .realtime
        .resolved(rt_runtime::config::online_cpus());
    effective
}

/// A split run's start: the bridge up, the two sides agreed on one run (the plant side hosts
/// the offer, the controller side joins), t0 known on this clock. Returns the options and the
/// environment this side runs with (the controller side's learned run id).
fn start_split(
    opts: &RunOptions,
    sp: &super::Split,
    env: RunEnv,
    ctx: &Ctx,
) -> Result<(RunOptions, RunEnv, SplitStart)> {
    let (out, started) = (ctx.out, ctx.started);
    use bridge::role::Role as Side;
    use bridge::session::{SessionOffer, OFFER_FILE};
    let proc_dir = out.join("proc");
    let mut args = child_common(&env, out, 1, &out.join("scenario.toml"));
    args.extend(["--role".into(), sp.role.name().into()]);
    args.extend(["--vehicle".into(), sp.vehicle.clone().into()]);
    for l in &sp.listen {
        args.extend(["--listen".into(), l.into()]);
    }
    for c in &sp.connect {
        args.extend(["--connect".into(), c.into()]);
    }
    args.extend([
        "--join-timeout-s".into(),
        format!("{}", sp.join_timeout_s).into(),
    ]);
    if sp.same_clock {
        args.push("--same-clock".into());
    }
    if sp.free_run_clock {
        args.push("--free-run-clock".into());
    }
    if sp
        .endpoints()?
        .iter()
        .any(|e| e.protocol == bridge::endpoint::Protocol::Tls)
    {
        eprintln!(
            "quadctl: warning: Zenoh's tls/ link can abort the bridge (an unsound concurrent read and write, eclipse-zenoh/zenoh#2557; the supervisor restarts it, the link is down ~0.5 s): prefer quic/ (docs/hil.md)"
        );
    }
    if let Some(dir) = sp.tls_dir()? {
        if super::credentials::ensure(&dir, sp.role)? {
            eprintln!(
                "quadctl: created the split runs' credentials in {} (docs/hil.md says what the controller host needs)",
                dir.display()
            );
        }
        args.extend(["--tls-dir".into(), dir.into()]);
    }
    match sp.role {
        Side::Plant => {
            let sc = effective_scenario(&opts.scenario);
            let task = setup::controller_task_config(&sc, opts.controller);
            let offer = SessionOffer {
                run_id: env.run_id(),
                vehicle: sp.vehicle.clone(),
                scenario_toml: toml::to_string(&sc).context("serializing the scenario")?,
                controller_json: serde_json::to_string(&task)?,
                controller_kind: opts.controller.name().to_string(),
                start_ns: 0,
            };
            report::write_atomic(&proc_dir, OFFER_FILE, &serde_json::to_vec_pretty(&offer)?)?;
            let margin_ms = (sc.realtime.startup_margin_s * 1e3) as u64 + 2_000;
            args.extend([
                "--host-session".into(),
                proc_dir.join(OFFER_FILE).into(),
                "--start-margin-ms".into(),
                margin_ms.to_string().into(),
            ]);
        }
        Side::Controller => args.push("--join".into()),
    }
    let mut bridge = ChildProc {
        name: BRIDGE,
        kind: ProcessKind::Supervisor,
        bin: ctx.bins.join(BRIDGE),
        args,
        log: proc_dir.join(format!("{BRIDGE}.log")),
        child: None,
        instance: 0,
        instances: Vec::new(),
        restart_at: None,
        setup_priority: (sp.bridge_priority > 0).then_some(i32::from(sp.bridge_priority)),
    };
    bridge.spawn(started)?;
    match agree(opts, sp, env, ctx, &mut bridge) {
        Ok((eff, env, start_ns)) => Ok((eff, env, SplitStart { bridge, start_ns })),
        Err(e) => {
            // Nothing supervises the bridge yet: it goes with the failed start.
            bridge.terminate();
            Err(e)
        }
    }
}

/// Waits for the bridge's word that the sides agreed, and derives this side's options and
/// environment from it; returns them with t0 on this clock.
fn agree(
    opts: &RunOptions,
    sp: &super::Split,
    env: RunEnv,
    ctx: &Ctx,
    bridge: &mut ChildProc,
) -> Result<(RunOptions, RunEnv, u64)> {
    use bridge::role::Role as Side;
    use bridge::session::{Joined, JOINED_FILE};
    let proc_dir = ctx.out.join("proc");
    let what = match sp.role {
        Side::Plant => "a controller side to join",
        Side::Controller => "the plant side's session",
    };
    eprintln!("quadctl: waiting for {what} (vehicle {}) ...", sp.vehicle);
    let deadline = now_ns() + ((sp.join_timeout_s + JOIN_GRACE_S) * 1e9) as u64;
    let joined: Joined = loop {
        if let Ok(b) = std::fs::read(proc_dir.join(JOINED_FILE)) {
            break serde_json::from_slice(&b).context("the bridge's session file")?;
        }
        let sig = ctx.signal.load(Ordering::Relaxed);
        let gone = bridge.poll_exit(ctx.started);
        if sig != 0 || gone.is_some() || now_ns() > deadline {
            let tail = bridge.log_tail();
            match (sig, gone) {
                (s, _) if s != 0 => bail!("stopped by signal {s} while waiting for {what}"),
                (_, Some(st)) => bail!(
                    "{BRIDGE} ended ({}) while waiting for {what}:\n{tail}",
                    describe(&st)
                ),
                _ => bail!(
                    "no word from {BRIDGE} within {:.0} s while waiting for {what}:\n{tail}",
                    sp.join_timeout_s + JOIN_GRACE_S
                ),
            }
        }
        sleep_until_ns(now_ns() + TICK_NS);
    };
    let now = now_ns();
    if joined.start_ns_local < now + JOIN_MIN_LEAD_NS {
        bail!(
            "joined run 0x{:016x} too late: its t0 is {:.2} s away on this host (at least {:.1} s needed to start the processes)",
            joined.offer.run_id,
            (joined.start_ns_local as f64 - now as f64) * 1e-9,
            JOIN_MIN_LEAD_NS as f64 * 1e-9
        );
    }
    let mut eff = opts.clone();
    let env = match sp.role {
        Side::Plant => env,
        Side::Controller => {
            let o = &joined.offer;
            let mut sc: scenario::Scenario = toml::from_str(&o.scenario_toml)
                .context("the plant side's scenario (are both sides the same quadctl version?)")?;
            sc.realtime = opts.scenario.realtime.clone();
            eff.controller = control_core::controller::ControllerKind::parse(&o.controller_kind)
                .ok_or_else(|| anyhow!("the plant side asks for control law {:?}, which this quadctl does not know", o.controller_kind))?;
            // The controller's configuration derived here must be the one the plant side
            // derived: anything else is two versions of quadctl.
            let mine = serde_json::to_value(setup::controller_task_config(
                &effective_scenario(&sc),
                eff.controller,
            ))?;
            let theirs: Value = serde_json::from_str(&o.controller_json)
                .context("the plant side's controller configuration")?;
            if mine != theirs {
                bail!("the controller configuration derived here differs from the plant side's: the two hosts run different versions of quadctl");
            }
            eff.scenario = sc;
            setup::write_owner(
                env.root(),
                &Owner {
                    pid: std::process::id() as i32,
                    run_id: o.run_id,
                    prefix: env.prefix().to_string(),
                },
            )?;
            RunEnv::new(o.run_id, env.prefix(), env.root())?
        }
    };
    eprintln!(
        "quadctl: run 0x{:016x} joined; t0 in {:.2} s (clock offset to the other side {:.1} µs ± {:.1} µs)",
        joined.offer.run_id,
        (joined.start_ns_local as f64 - now as f64) * 1e-9,
        joined.offset_ns * 1e-3,
        joined.uncertainty_ns * 1e-3
    );
    // The offset's bound is half the fastest round trip: the link's one-way delay at best.
    // A sample later than the grace after its boundary runs its cycle without it.
    if sp.role == Side::Controller {
        let grace_ns = eff.scenario.realtime.imu_grace_us as f64 * 1e3;
        if joined.uncertainty_ns + 1e6 > grace_ns {
            eprintln!(
                "quadctl: warning: the link takes {:.1} ms or more one way and the controller waits {:.1} ms for a sample after its boundary (realtime.imu_grace_us): give it the link's delay with --imu-grace-us",
                joined.uncertainty_ns * 1e-6,
                grace_ns * 1e-6
            );
        }
    }
    Ok((eff, env, joined.start_ns_local))
}

/// What every part of a run's supervision shares: where the binaries are, the run directory,
/// the wall-clock start and the signal flag.
struct Ctx<'a> {
    bins: &'a Path,
    out: &'a Path,
    started: &'a Instant,
    signal: &'a Arc<AtomicUsize>,
}

fn supervise(
    opts: &RunOptions,
    env: &RunEnv,
    ctx: &Ctx,
    hook: Option<&mut dyn SuperviseHook>,
    split: Option<SplitStart>,
) -> Result<RunOutcome> {
    let (out, started) = (ctx.out, ctx.started);
    // The effective configuration: every process reads its sections from this file.
    let effective = effective_scenario(&opts.scenario);
    let sc = &effective;
    let scenario_path = out.join("scenario.toml");
    report::write_atomic(
        out,
        "scenario.toml",
        toml::to_string(sc)
            .context("serializing the scenario")?
            .as_bytes(),
    )?;
    let task_cfg = setup::controller_task_config(sc, opts.controller);
    task_cfg.validate()?;
    let config_path = out.join("controller.json");
    report::write_atomic(
        out,
        "controller.json",
        &serde_json::to_vec_pretty(&task_cfg)?,
    )?;

    let node = env.node("quadctl", Role::Supervisor)?;
    env.harden_files();
    let recorder = Recorder::new(
        &node,
        env.names(),
        env.run_id(),
        out,
        &record_file(opts, out, env.run_id()),
        sc.vehicle,
        sc.disturbance_schedule(),
        sc.plant.step_s,
        sc.duration_s,
        opts.controller,
        sc.sensors.profile,
    )?;
    let control_svc = open_service::<_, RunControl>(&node, env.names())?;
    let control: Publisher<msgs::Transport, RunControl, ()> = publisher(&control_svc)?;

    let cpu_start = CpuTimes::read();
    let start_ns = match &split {
        Some(s) => s.start_ns,
        None => now_ns() + (sc.realtime.startup_margin_s * 1e9) as u64,
    };
    let [plant_args, sensor_args, ctrl_args] =
        child_argv(env, out, start_ns, &scenario_path, &config_path);
    let rt = &sc.realtime;
    let mk = |name: &'static str, kind, args| ChildProc {
        setup_priority: match kind {
            ProcessKind::Controller => rt.controller.priority,
            ProcessKind::Sensors => rt.sensors.priority,
            _ => rt.plant.priority,
        }
        .gt(&0)
        .then_some(SETUP_PRIORITY),
        name,
        kind,
        bin: ctx.bins.join(name),
        args,
        log: out.join("proc").join(format!("{name}.log")),
        child: None,
        instance: 0,
        instances: Vec::new(),
        restart_at: None,
    };
    // Consumers first, so the first samples find their subscribers.
    let here = |side: bridge::role::Role| opts.split.as_ref().is_none_or(|sp| sp.role == side);
    let mut children = Vec::new();
    if here(bridge::role::Role::Controller) {
        children.push(mk("rt-controller", ProcessKind::Controller, ctrl_args));
    }
    if here(bridge::role::Role::Plant) {
        children.push(mk("sensors", ProcessKind::Sensors, sensor_args));
        children.push(mk("plant-sim", ProcessKind::Plant, plant_args));
    }
    for c in children.iter_mut() {
        c.spawn(started)?;
    }
    // A split run's bridge is running already: it is supervised as the others from here.
    if let Some(s) = split {
        children.push(s.bridge);
    }
    write_run_json(out, env, start_ns, &children)?;

    let duration = sc.duration_s;
    let progress = opts.progress.then(|| {
        let pb = indicatif::ProgressBar::new((duration * 10.0).round() as u64);
        pb.set_style(
            indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        pb
    });
    let mut run = Supervision {
        opts,
        env,
        out,
        started,
        start_ns,
        control,
        recorder,
        node,
        children,
        control_seq: 0,
        fatal: None,
        rt_warned: false,
        interrupted_by: None,
        progress,
    };
    run.watch(ctx.signal, hook)?;
    run.stop_children()?;
    let cpu_end = CpuTimes::read();
    if !run.rt_warned {
        rt_warning(out, &run.children, true);
    }
    run.reports(cpu_start, cpu_end)
}

/// The command lines of plant-sim, sensors and rt-controller for this run: ids and paths; the
/// rest is in the effective scenario at `scenario_path`.
fn child_argv(
    env: &RunEnv,
    out: &Path,
    start_ns: u64,
    scenario_path: &Path,
    config_path: &Path,
) -> [Vec<OsString>; 3] {
    let common = || child_common(env, out, start_ns, scenario_path);
    let mut ctrl_args = common();
    ctrl_args.extend([OsString::from("--config"), config_path.into()]);
    [common(), common(), ctrl_args]
}

/// Every child's arguments: the run's ids and paths (`rt_runtime::process::ChildArgs`).
fn child_common(env: &RunEnv, out: &Path, start_ns: u64, scenario_path: &Path) -> Vec<OsString> {
    vec![
        "--run-id".into(),
        format!("0x{:x}", env.run_id()).into(),
        "--prefix".into(),
        env.prefix().into(),
        "--ipc-root".into(),
        env.root().into(),
        "--start-ns".into(),
        start_ns.to_string().into(),
        "--run-dir".into(),
        out.into(),
        "--scenario".into(),
        scenario_path.into(),
        "--supervisor-pid".into(),
        std::process::id().to_string().into(),
    ]
}

/// A run being supervised: its children, the recorder, the control topic and what happened.
struct Supervision<'a> {
    opts: &'a RunOptions,
    env: &'a RunEnv,
    out: &'a Path,
    started: &'a Instant,
    start_ns: u64,
    // Dropped in this order, the ports before their node.
    control: Publisher<msgs::Transport, RunControl, ()>,
    recorder: Recorder,
    node: msgs::iceoryx2::node::Node<msgs::Transport>,
    children: Vec<ChildProc>,
    control_seq: u64,
    fatal: Option<String>,
    rt_warned: bool,
    interrupted_by: Option<i32>,
    progress: Option<indicatif::ProgressBar>,
}

impl Supervision<'_> {
    /// The supervisor's 10 ms tick until the run ends, a signal, a fatal child or the hook
    /// stops it: record, watch and restart the children, the hook, run control, hardening,
    /// the one real-time warning, progress.
    fn watch(
        &mut self,
        signal: &Arc<AtomicUsize>,
        mut hook: Option<&mut dyn SuperviseHook>,
    ) -> Result<()> {
        let duration = self.opts.scenario.duration_s;
        let mut tick = 0u64;
        let mut next = now_ns();
        loop {
            next += TICK_NS;
            sleep_until_ns(next);
            if now_ns() > next + 10 * TICK_NS {
                next = now_ns();
            }
            tick += 1;
            self.recorder.poll(false)?;
            let sig = signal.load(Ordering::Relaxed);
            if sig != 0 {
                self.interrupted_by = Some(sig as i32);
                let t = self.recorder.newest_t;
                self.recorder
                    .event(Some(t), format!("signal {sig}: stopping"));
                break;
            }
            let now = now_ns();
            let scenario_t = (now as f64 - self.start_ns as f64) * 1e-9;
            let mut died = self.handle_exits(now, scenario_t)?;
            died |= self.restart_due(now, scenario_t)?;
            if self.run_hook(&mut hook, scenario_t)? {
                break;
            }
            if died {
                write_run_json(self.out, self.env, self.start_ns, &self.children)?;
            }
            if self.fatal.is_some() {
                break;
            }
            if tick.is_multiple_of(10) {
                let msg = RunControl {
                    header: Header::new(self.env.run_id(), self.control_seq, now, now),
                    start_ns: self.start_ns,
                    scenario_time_ns: now.saturating_sub(self.start_ns),
                    stop: 0,
                    reserved: [0; 7],
                };
                self.control_seq += 1;
                let _ = self.control.send_copy(msg);
            }
            if died || (tick < 1000 && tick.is_multiple_of(20)) {
                // iceoryx2 makes some shared memory world-writable: not in this run.
                self.env.harden_files();
            }
            if !self.rt_warned && scenario_t > 0.5 {
                self.rt_warned = rt_warning(self.out, &self.children, scenario_t > 5.0);
            }
            if let Some(pb) = &self.progress {
                pb.set_position((self.recorder.newest_t.max(0.0) * 10.0) as u64);
                pb.set_message(format!(
                    "t = {:.1} / {duration} s",
                    self.recorder.newest_t.max(0.0)
                ));
            }
            if scenario_t >= duration + END_MARGIN_S && self.recorder.newest_t >= duration - 1e-9
                || scenario_t >= duration + 5.0
            {
                break;
            }
        }
        if let Some(pb) = &self.progress {
            pb.finish_and_clear();
        }
        Ok(())
    }

    /// Children that ended: a configuration error is fatal, a crash is restarted after the
    /// delay while restarts are left. Returns whether any ended.
    fn handle_exits(&mut self, now: u64, scenario_t: f64) -> Result<bool> {
        let mut died = false;
        for c in self.children.iter_mut() {
            let Some(st) = c.poll_exit(self.started) else {
                continue;
            };
            died = true;
            let code = st.code();
            let what = format!(
                "{} (instance {}) ended: {}",
                c.name,
                c.instance,
                describe(&st)
            );
            self.recorder.event(Some(scenario_t.max(0.0)), what.clone());
            if matches!(code, Some(exit::CONFIG) | Some(exit::RT_NOT_GRANTED)) {
                self.fatal = Some(format!("{what}\n{}", c.log_tail()));
            } else if (c.instance as u32) < self.opts.rt().max_restarts {
                // Dead nodes first (the supervisor's job), the replacement after the delay.
                cleanup_dead_nodes(self.node.config());
                c.restart_at = Some(now + self.opts.rt().restart_delay_ms * 1_000_000);
            } else {
                self.fatal = Some(format!(
                    "{what}; no restarts left (--max-restarts {})\n{}",
                    self.opts.rt().max_restarts,
                    c.log_tail()
                ));
            }
        }
        Ok(died)
    }

    /// Restarts the children whose restart is due. Returns whether any was.
    fn restart_due(&mut self, now: u64, scenario_t: f64) -> Result<bool> {
        let mut died = false;
        for c in self.children.iter_mut() {
            if c.restart_at.is_some_and(|at| now >= at) {
                c.restart_at = None;
                c.instance += 1;
                c.spawn(self.started)?;
                died = true;
                self.recorder.event(
                    Some(scenario_t.max(0.0)),
                    format!("{} restarted (instance {})", c.name, c.instance),
                );
            }
        }
        Ok(died)
    }

    /// The hook's tick and the signals it asks for. Returns whether it stops the run.
    fn run_hook(
        &mut self,
        hook: &mut Option<&mut dyn SuperviseHook>,
        scenario_t: f64,
    ) -> Result<bool> {
        if let Some(h) = hook.as_deref_mut() {
            let views: Vec<ChildView> = self
                .children
                .iter()
                .map(|c| ChildView {
                    name: c.name,
                    kind: c.kind,
                    pid: c.pid(),
                    instance: c.instance,
                })
                .collect();
            let action = h.tick(scenario_t, &mut self.recorder, &views)?;
            for (name, sig) in action.signals {
                if let Some(c) = self.children.iter().find(|c| c.name == name) {
                    c.signal(sig);
                    self.recorder.event(
                        Some(scenario_t.max(0.0)),
                        format!("{name}: signal {sig} sent (fault injection)"),
                    );
                }
            }
            if action.stop {
                let t = self.recorder.newest_t;
                self.recorder.event(Some(t), "stopped by the soak");
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Stop: tell everybody, then SIGTERM, then SIGKILL stragglers; the recorder's last poll.
    fn stop_children(&mut self) -> Result<()> {
        let now = now_ns();
        let _ = self.control.send_copy(RunControl {
            header: Header::new(self.env.run_id(), self.control_seq, now, now),
            start_ns: self.start_ns,
            scenario_time_ns: now.saturating_sub(self.start_ns),
            stop: 1,
            reserved: [0; 7],
        });
        for c in self.children.iter() {
            c.signal(libc::SIGTERM);
        }
        let deadline = now_ns() + STOP_GRACE_NS;
        while self.children.iter().any(|c| c.child.is_some()) && now_ns() < deadline {
            sleep_until_ns(now_ns() + TICK_NS);
            self.recorder.poll(false)?;
            for c in self.children.iter_mut() {
                c.poll_exit(self.started);
            }
        }
        for c in self.children.iter_mut() {
            if c.child.is_some() {
                c.signal(libc::SIGKILL);
                if let Some(mut ch) = c.child.take() {
                    let st = ch.wait();
                    if let (Ok(st), Some(i)) = (st, c.instances.last_mut()) {
                        i.exit = format!("{} (killed after the stop grace)", describe(&st));
                        i.wall_end_s = Some(self.started.elapsed().as_secs_f64());
                    }
                }
            }
        }
        self.recorder.poll(true)?;
        self.recorder.close()?;
        Ok(())
    }

    /// summary.json, timing.json and the outcome.
    fn reports(self, cpu_start: Option<CpuTimes>, cpu_end: Option<CpuTimes>) -> Result<RunOutcome> {
        let sc = &self.opts.scenario;
        let wall_time_s = self.started.elapsed().as_secs_f64();
        // Reports.
        let mut processes = serde_json::Map::new();
        let mut topics: BTreeMap<String, BTreeMap<String, Value>> = BTreeMap::new();
        let mut ground_contacts = 0;
        let mut bridge = Value::Null;
        for c in &self.children {
            if c.name == BRIDGE {
                bridge = bridge_entry(self.out, c);
                continue;
            }
            let health = self.recorder.last_health.get(&(c.kind as u8)).map(|h| {
                json!({
                    "instance": h.instance, "cycles": h.cycles, "misses": h.misses,
                    "overruns": h.overruns, "skipped_periods": h.skipped_periods,
                    "seq_gaps": h.seq_gaps, "rejected": h.rejected, "faults": h.faults,
                    "mode": h.mode, "lateness_p50_ns": h.lateness_p50_ns,
                    "lateness_p99_ns": h.lateness_p99_ns, "lateness_max_ns": h.lateness_max_ns,
                })
            });
            let (entry, t) = timing::process_entry(self.out, c.name, &c.instances, health);
            if c.kind == ProcessKind::Plant {
                ground_contacts = entry["extra"]
                    .as_array()
                    .map(|a| a.iter().filter_map(|x| x["ground_contacts"].as_u64()).sum())
                    .unwrap_or(0);
            }
            for (topic, stats) in t {
                topics
                    .entry(topic)
                    .or_default()
                    .insert(c.name.to_string(), stats);
            }
            processes.insert(c.name.to_string(), entry);
        }
        let sensor_to_actuator = timing::sensor_to_actuator(&processes);
        for (topic, stats) in self.recorder.topic_stats() {
            topics
                .entry(topic)
                .or_default()
                .insert("quadctl".to_string(), serde_json::to_value(stats)?);
        }
        let record = self.recorder.record_of(wall_time_s, ground_contacts);
        let mut controllers = BTreeMap::new();
        controllers.insert(
            self.opts.controller.name().to_string(),
            ControllerSummary::from_record(&record),
        );
        let summary = RunSummary {
            scenario: sc.name.clone(),
            duration_s: sc.duration_s,
            seed: sc.seed,
            wall_time_s,
            controllers,
        };
        report::write_summary(self.out, &summary)?;
        let timing = json!({
            "run_id": format!("0x{:016x}", self.env.run_id()),
            "prefix": self.env.prefix(),
            "scenario": sc.name,
            "controller": self.opts.controller.name(),
            "sensors": sc.sensors.profile.name(),
            "duration_s": sc.duration_s,
            "start_ns": self.start_ns,
            "wall_time_s": wall_time_s,
            "interrupted_by_signal": self.interrupted_by,
            "fatal": self.fatal,
            "host": timing::steal(cpu_start, cpu_end),
            "processes": processes,
            "sensor_to_actuator": sensor_to_actuator,
            "topics": topics,
            "recorder": self.recorder.stats,
            "events": self.recorder.events,
            "split": self.opts.split.as_ref().map(|sp| json!({
                "role": sp.role.name(),
                "vehicle": sp.vehicle,
                "listen": sp.listen,
                "connect": sp.connect,
                "same_clock": sp.same_clock,
            })),
            "bridge": bridge,
        });
        report::write_atomic(
            self.out,
            "timing.json",
            &serde_json::to_vec_pretty(&timing)?,
        )?;
        let (out, interrupted_by, fatal) =
            (self.out.to_path_buf(), self.interrupted_by, self.fatal);
        drop(self.control);
        drop(self.recorder);
        drop(self.node);
        if let Some(f) = fatal {
            bail!("{f}");
        }
        let table = table(&summary, &timing);
        Ok(RunOutcome {
            out_dir: out,
            interrupted_by,
            summary,
            timing,
            table,
        })
    }
}

/// Prints one warning for the whole run when real-time treatment was not granted to some
/// process. Returns whether it has decided (all status files read, or `force`).
fn rt_warning(out: &Path, children: &[ChildProc], force: bool) -> bool {
    let mut missing = false;
    let mut refused = Vec::new();
    for c in children.iter().filter(|c| c.name != BRIDGE) {
        let path = out.join(format!("proc/{}.0.status.json", c.name));
        match std::fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
        {
            Some(v) => {
                if let Some(w) = v["warnings"].as_array().filter(|w| !w.is_empty()) {
                    let w: Vec<String> = w
                        .iter()
                        .filter_map(|x| x.as_str().map(String::from))
                        .collect();
                    refused.push(format!("{}: {}", c.name, w.join("; ")));
                }
            }
            None => missing = true,
        }
    }
    if missing && !force {
        return false;
    }
    if !refused.is_empty() {
        eprintln!(
            "warning: real-time treatment was not granted, the run goes on without it (timings are not representative; --require-rt makes this fatal): {}",
            refused.join(" | ")
        );
    }
    true
}

/// The bridge's instances and the report of its last one (counts per topic, clock offset).
fn bridge_entry(out: &Path, c: &ChildProc) -> Value {
    let report = c.instances.last().and_then(|i| {
        let p = out.join(format!("proc/bridge.{}.report.json", i.instance));
        serde_json::from_slice::<Value>(&std::fs::read(p).ok()?).ok()
    });
    json!({
        "instances": c.instances.iter().map(|i| json!({
            "instance": i.instance, "pid": i.pid, "exit": i.exit,
            "wall_start_s": i.wall_start_s, "wall_end_s": i.wall_end_s,
        })).collect::<Vec<_>>(),
        "restarts": c.instances.len().saturating_sub(1),
        "report": report,
    })
}

fn write_run_json(out: &Path, env: &RunEnv, start_ns: u64, children: &[ChildProc]) -> Result<()> {
    let pids: BTreeMap<&str, Option<i32>> = children.iter().map(|c| (c.name, c.pid())).collect();
    let v = json!({
        "run_id": format!("0x{:016x}", env.run_id()),
        "prefix": env.prefix(),
        "file_prefix": env.file_prefix(),
        "ipc_root": env.root(),
        "start_ns": start_ns,
        "supervisor_pid": std::process::id(),
        "pids": pids,
    });
    report::write_atomic(out, "run.json", &serde_json::to_vec_pretty(&v)?)?;
    Ok(())
}

fn us(v: &Value) -> String {
    v.as_u64()
        .map(|n| format!("{:.0}", n as f64 / 1e3))
        .unwrap_or_else(|| "-".into())
}

/// The short table `quadctl run` prints.
pub fn table(summary: &RunSummary, timing: &Value) -> String {
    let mut s = summary.table();
    s += &format!(
        "{:<14} {:>8} {:>32} {:>10} {:>7} {:>8} {:>6} {:>8} {:>4}\n",
        "process",
        "cycles",
        "lateness p50/p99/p99.9/max µs",
        "exec p99",
        "misses",
        "overruns",
        "gaps",
        "restarts",
        "rt"
    );
    if let Some(Value::Object(ps)) = timing.get("processes") {
        for (name, p) in ps {
            let l = &p["lateness"];
            let gaps: u64 = timing["topics"]
                .as_object()
                .map(|t| {
                    t.values()
                        .filter_map(|subs| subs.get(name))
                        .map(|x| x["gaps"].as_u64().unwrap_or(0))
                        .sum()
                })
                .unwrap_or(0);
            let rt = if p["rt_status"]["sched_fifo"].as_bool() == Some(true) {
                "fifo"
            } else {
                "other"
            };
            s += &format!(
                "{:<14} {:>8} {:>32} {:>10} {:>7} {:>8} {:>6} {:>8} {:>4}\n",
                name,
                p["cycles"],
                format!(
                    "{}/{}/{}/{}",
                    us(&l["p50_ns"]),
                    us(&l["p99_ns"]),
                    us(&l["p999_ns"]),
                    us(&l["max_ns"])
                ),
                us(&p["execution"]["p99_ns"]),
                p["deadline_misses"],
                p["overruns"],
                gaps,
                p["restarts"],
                rt
            );
        }
    }
    let sa = &timing["sensor_to_actuator"];
    if let Some(t) = sa["trigger"].as_str() {
        s += &format!("controller and sensors triggered by: {t}\n");
    }
    for (label, k) in [
        ("sensor→command", "imu_to_command"),
        ("  boundary→truth sent", "boundary_to_truth_published"),
        ("  truth→IMU sent", "truth_to_sample_published"),
        ("  IMU sent→command", "publish_to_command"),
        ("sensor→plant", "imu_to_plant"),
    ] {
        let h = &sa[k];
        if h.is_object() {
            s += &format!(
                "{label:<23} latency p50/p99/p99.9/max µs {}/{}/{}/{}\n",
                us(&h["p50_ns"]),
                us(&h["p99_ns"]),
                us(&h["p999_ns"]),
                us(&h["max_ns"])
            );
        }
    }
    let clock = &timing["bridge"]["report"]["clock"];
    if let Some(e) = clock["estimate"].as_object() {
        let f = |k: &str| e.get(k).and_then(Value::as_f64);
        s += &format!(
            "clock offset to the other side {:.1} µs ± {:.1} µs, drift {} ({} pings, {} unanswered)\n",
            f("offset_ns").unwrap_or(f64::NAN) * 1e-3,
            f("uncertainty_ns").unwrap_or(f64::NAN) * 1e-3,
            f("drift_ppm").map_or("-".into(), |d| format!("{d:.2} ppm")),
            clock["pings"],
            clock["unanswered"]
        );
    }
    if let Some(d) = clock["discipline"].as_object() {
        let f = |k: &str| d.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
        s += &format!(
            "run clock steered onto the controller's: rate after 20 s {:.2} ppm (mean {:.2}), correction {:.1} µs (error now {:.1} µs, max after 20 s {:.1} µs, {} updates)\n",
            f("settled_rate_ppm"),
            f("mean_rate_ppm"),
            f("correction_ns") * 1e-3,
            f("error_ns") * 1e-3,
            f("max_error_after_settle_ns") * 1e-3,
            d.get("updates").and_then(Value::as_u64).unwrap_or(0)
        );
    }
    // The link as this side saw it: per incoming topic, transit and what was lost.
    let r = &timing["bridge"]["report"];
    if let Some(received) = r["received"].as_object() {
        for (topic, c) in received {
            let tr = &r["received_transit"][topic];
            let n = |k: &str| c[k].as_u64().unwrap_or(0);
            s += &format!(
                "link {topic:<10} transit p50/p99/max µs {}/{}/{}, {} frames, {} lost, {} expired, {} refused\n",
                us(&tr["p50_ns"]),
                us(&tr["p99_ns"]),
                us(&tr["max_ns"]),
                n("frames"),
                n("gaps"),
                n("expired"),
                c["refused"]
                    .as_object()
                    .map(|o| o.values().filter_map(Value::as_u64).sum::<u64>())
                    .unwrap_or(0)
            );
        }
    }
    if let Some(st) = timing["host"]["steal_s"].as_f64() {
        s += &format!(
            "host steal time {:.2} s ({:.2} % of CPU time)\n",
            st,
            timing["host"]["steal_fraction"].as_f64().unwrap_or(0.0) * 100.0
        );
    }
    s
}

/// The flight record's file: `run.mcap` in the run directory, or in `--record-dir` named by the
/// run id (a record disk holds many runs'), absolute so `record.json` names it from anywhere.
fn record_file(opts: &RunOptions, out: &Path, run_id: u64) -> PathBuf {
    match &opts.record_dir {
        None => out.join(super::flight_log::FILE),
        Some(d) => std::fs::canonicalize(d)
            .unwrap_or_else(|_| d.clone())
            .join(format!("run-{run_id:016x}.mcap")),
    }
}
