//! The process shell of `quadctl bench`: plans the run, places the measurements on CPUs,
//! spawns and supervises the `quad-bench` children, cyclictest and the load, and assembles
//! the report. The measurements themselves live in their modules.
//!
//! A failure inside one measurement (cyclictest refused, a child timed out) is recorded in
//! the report and the bench goes on; only set-up failures end it.

use crate::child::{which, ChildProc};
use crate::ipc::{IpcParams, Payload, PubOutcome, SubOutcome, Variant};
use crate::jitter::{self, CyclictestRun, LoopOutcome, LoopParams, MAX_TRACKED_US};
use crate::load;
use crate::machine::{self, MachineInfo, Steal, StealMeter};
use crate::proto::parse_result;
use crate::report::*;
use crate::sensor_actuator::SensorToActuator;
use crate::stats::{merge, new_hist, Hist, Ratios, Summary, UsBuckets};
use crate::step_cost::{self, StepCostConfig};
use crate::throughput::{self, LockstepOutcome};
use control_core::config::ConfigError;
use rt_runtime::now_ns;
use scenario::Scenario;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum SuiteError {
    #[error("{0}")]
    Setup(String),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("lockstep run: {0}")]
    Lockstep(String),
}

#[derive(Debug, Clone)]
pub struct SuiteConfig {
    pub quick: bool,
    pub load: bool,
    /// SCHED_FIFO priority of the loop, cyclictest and the IPC subscriber (publisher: −10).
    pub priority: u8,
    /// CPU of the measured thread; default the last allowed CPU.
    pub measure_cpu: Option<usize>,
    /// The `quad-bench` child binary.
    pub quad_bench: PathBuf,
    /// The `quadctl` binary whose `run` (real-time mode) measurement 5 runs; None: pending.
    pub quadctl: Option<PathBuf>,
    /// Shown in the report.
    pub command_line: String,
}

/// How long each measurement runs.
#[derive(Debug, Clone)]
pub struct Plan {
    pub step: StepCostConfig,
    pub lockstep_runs: usize,
    /// Runs of the campaign-throughput measurement.
    pub campaign_runs: u64,
    /// (rate Hz, cycles per round).
    pub jitter: Vec<(f64, u64)>,
    pub jitter_rounds: usize,
    pub ipc_rounds: usize,
    pub ipc_count: u64,
    pub ipc_warmup: u64,
    pub ipc_period_ns: u64,
    /// Simulated (= wall) seconds of the `quadctl run` of measurement 5.
    pub run_s: f64,
    /// Time between planning an IPC chunk's start instant and its first boundary: covers
    /// spawning both children and their iceoryx2 set-up.
    pub ipc_lead: Duration,
}

impl Plan {
    /// The shortest run whose percentiles still mean something: ≥ 16 000 controller steps per
    /// law (p99.9 is the 16th largest), 6 000 loop wakes per side at 1 kHz and 1 000 at
    /// 100 Hz, 1 000 messages per IPC variant and payload, each in two interleaved rounds.
    pub fn quick() -> Self {
        Self {
            step: StepCostConfig {
                passes: 2,
                pass_s: 80.0,
                warmup_s: 2.0,
                clock_samples: 100_000,
            },
            lockstep_runs: 1,
            campaign_runs: 100,
            jitter: vec![(1000.0, 3000), (100.0, 500)],
            jitter_rounds: 2,
            ipc_rounds: 2,
            ipc_count: 500,
            ipc_warmup: 50,
            ipc_period_ns: 1_000_000,
            run_s: 3.0,
            ipc_lead: IPC_LEAD,
        }
    }

    /// The full run: ≥ 100 000 samples where a sample is cheap, 60 000 / 10 000 loop wakes
    /// per side, 10 000 messages per IPC variant and payload, four interleaved rounds each.
    pub fn full() -> Self {
        Self {
            step: StepCostConfig {
                passes: 13,
                pass_s: 80.0,
                warmup_s: 5.0,
                clock_samples: 1_000_000,
            },
            lockstep_runs: 5,
            campaign_runs: 1000,
            jitter: vec![(1000.0, 15_000), (100.0, 2_500)],
            jitter_rounds: 4,
            ipc_rounds: 4,
            ipc_count: 2_500,
            ipc_warmup: 50,
            ipc_period_ns: 1_000_000,
            run_s: 30.0,
            ipc_lead: IPC_LEAD,
        }
    }

    /// Seconds of the loop-jitter measurement (both sides).
    pub fn jitter_s(&self) -> f64 {
        self.jitter
            .iter()
            .map(|(hz, n)| 2.0 * self.jitter_rounds as f64 * *n as f64 / hz)
            .sum()
    }

    /// Seconds of the IPC measurement, start-up included.
    pub fn ipc_s(&self) -> f64 {
        let chunk = (self.ipc_count + self.ipc_warmup) as f64 * self.ipc_period_ns as f64 * 1e-9
            + self.ipc_lead.as_secs_f64()
            + 0.1;
        chunk * (self.ipc_rounds * Variant::ALL.len() * Payload::ALL.len()) as f64
    }
}

/// Time between planning a chunk's start instant and its first boundary: covers spawning both
/// children and their iceoryx2 set-up (4–30 ms here).
const IPC_LEAD: Duration = Duration::from_millis(150);

/// The same under a user-mode emulator, where each child needs 0.2–1 s of start-up (qemu-user
/// translating its code) on a loaded 2-CPU host.
const EMULATED_IPC_LEAD: Duration = Duration::from_secs(2);

impl Plan {
    /// Adapts the plan to an emulated run: only the start-up allowance grows, the measurements
    /// keep their lengths.
    pub fn for_emulation(mut self) -> Self {
        self.ipc_lead = EMULATED_IPC_LEAD;
        self
    }
}

pub struct Outputs {
    pub report: BenchReport,
    /// `(file name, histogram)` for the `.hgrm` files.
    pub hists: Vec<(String, Hist)>,
}

/// Where things run.
#[derive(Debug, Clone)]
struct Placement {
    measure_cpu: Option<usize>,
    /// The first other CPU: the IPC publisher.
    pub_cpu: Option<usize>,
    /// Every other CPU: the load.
    load_cpus: Vec<usize>,
}

fn placement(m: &MachineInfo, requested: Option<usize>) -> Result<Placement, SuiteError> {
    let allowed = &m.cpus_allowed;
    if let Some(c) = requested {
        if !allowed.contains(&c) {
            return Err(SuiteError::Setup(format!(
                "--cpu {c}: not a CPU this process may use (allowed: {allowed:?})"
            )));
        }
    }
    if allowed.len() < 2 {
        return Ok(Placement {
            measure_cpu: requested,
            pub_cpu: None,
            load_cpus: Vec::new(),
        });
    }
    let measure = requested.unwrap_or(allowed[allowed.len() - 1]);
    let others: Vec<usize> = allowed.iter().copied().filter(|&c| c != measure).collect();
    Ok(Placement {
        measure_cpu: Some(measure),
        pub_cpu: others.first().copied(),
        load_cpus: others,
    })
}

/// Removes the scratch directory and this run's iceoryx2 shm files, whatever happens.
struct Scratch {
    dir: PathBuf,
    iox_prefix: String,
}

impl Scratch {
    /// A fresh scratch directory of this bench process (with `iox/` for the IPC runs).
    fn create() -> Result<Self, SuiteError> {
        let pid = std::process::id();
        let dir =
            std::env::temp_dir().join(format!("quad-bench-{pid}-{}", now_ns() % 1_000_000_000));
        std::fs::create_dir_all(dir.join("iox"))
            .map_err(|e| SuiteError::Setup(format!("scratch directory {}: {e}", dir.display())))?;
        Ok(Scratch {
            dir,
            iox_prefix: format!("qb{pid}_"),
        })
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                if e.file_name()
                    .to_string_lossy()
                    .starts_with(self.iox_prefix.as_str())
                {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

/// Runs `f` on a fresh thread pinned to `cpu` (so the pinning is not inherited by the
/// children spawned later from the main thread).
fn on_cpu<R: Send>(cpu: Option<usize>, f: impl FnOnce() -> R + Send) -> (R, String) {
    std::thread::scope(|s| {
        let h = s.spawn(move || {
            let pinned = cpu
                .is_some_and(|c| core_affinity::set_for_current(core_affinity::CoreId { id: c }));
            let r = f();
            let how = match (cpu, pinned) {
                (Some(c), true) => format!("SCHED_OTHER thread pinned to CPU {c}"),
                (Some(c), false) => format!("SCHED_OTHER thread, pinning to CPU {c} refused"),
                _ => "SCHED_OTHER thread, unpinned".to_string(),
            };
            (r, how)
        });
        match h.join() {
            Ok(v) => v,
            Err(p) => std::panic::resume_unwind(p),
        }
    })
}

/// One payload × variant of the IPC measurement, accumulated over its rounds.
struct IpcAcc {
    primary: Hist,
    age: Hist,
    send: Hist,
    expected: u64,
    received: u64,
    lost: u64,
    out_of_order: u64,
    rounds: Vec<IpcRound>,
    errors: Vec<String>,
    scheduling: String,
}

impl IpcAcc {
    fn new() -> Self {
        Self {
            primary: new_hist(),
            age: new_hist(),
            send: new_hist(),
            expected: 0,
            received: 0,
            lost: 0,
            out_of_order: 0,
            rounds: Vec::new(),
            errors: Vec::new(),
            scheduling: String::new(),
        }
    }

    /// One round's subscriber and publisher results.
    fn add(&mut self, round: usize, s: &SubOutcome, p: &PubOutcome, steal: Steal) {
        let h = s.primary.to_hist();
        merge(&mut self.primary, &h);
        if let Some(age) = &s.age {
            merge(&mut self.age, &age.to_hist());
        }
        merge(&mut self.send, &p.send.to_hist());
        self.expected += s.expected;
        self.received += s.received;
        self.lost += s.lost;
        self.out_of_order += s.out_of_order;
        self.scheduling = format!("{} / {}", s.rt.describe(), p.rt.describe());
        self.rounds.push(IpcRound {
            round,
            primary: Summary::of(&h),
            lost: s.lost,
            timed_out: s.timed_out,
            empty_cycles: s.empty_cycles,
            multi_cycles: s.multi_cycles,
            steal,
        });
    }
}

struct Ctx<'a> {
    cfg: &'a SuiteConfig,
    /// Running under a user-mode emulator (see `MachineInfo::emulated`).
    emulated: bool,
    plan: &'a Plan,
    place: Placement,
    scratch: &'a Scratch,
    counter: u64,
    log: &'a mut dyn FnMut(&str),
    hists: Vec<(String, Hist)>,
}

struct CyclictestTool {
    path: PathBuf,
    json: bool,
}

fn detect_cyclictest() -> (CyclictestInfo, Option<CyclictestTool>) {
    let Some(path) = which("cyclictest") else {
        return (
            CyclictestInfo {
                available: false,
                path: None,
                version: None,
                output: None,
                note: "cyclictest is not installed (Debian/Ubuntu: `apt-get install rt-tests`): \
                       only our loop was measured, there are no ratios"
                    .into(),
            },
            None,
        );
    };
    let help = crate::child::run_bounded(
        "cyclictest --help",
        &path,
        &["--help".to_string()],
        Duration::from_secs(10),
    )
    .map(|f| format!("{}\n{}", f.stdout, f.stderr))
    .unwrap_or_default();
    let version = help
        .lines()
        .find(|l| l.contains("cyclictest V"))
        .and_then(|l| l.split_whitespace().last())
        .map(str::to_string);
    let json = help.contains("--json");
    (
        CyclictestInfo {
            available: true,
            path: Some(path.display().to_string()),
            version,
            output: Some(if json { "json" } else { "histogram" }.into()),
            note: "same interval, priority, CPU, loops and mlockall as our loop; it holds \
                   /dev/cpu_dma_latency at 0, and so does our loop"
                .into(),
        },
        Some(CyclictestTool { path, json }),
    )
}

impl Ctx<'_> {
    fn next_id(&mut self) -> u64 {
        self.counter += 1;
        self.counter
    }

    fn our_round(&mut self, params: &LoopParams) -> Result<(LoopOutcome, Steal), String> {
        let json = serde_json::to_string(params).map_err(|e| e.to_string())?;
        let meter = StealMeter::start();
        let mut c = ChildProc::spawn(
            "quad-bench loop",
            &self.cfg.quad_bench,
            &["loop".into(), "--params".into(), json],
        )?;
        let expected = Duration::from_nanos(params.cycles.saturating_mul(params.period_ns));
        let f = c.wait(expected + Duration::from_secs(30))?;
        let steal = meter.stop();
        if !f.success() {
            return Err(format!(
                "quad-bench loop failed ({}): {}",
                f.status, f.stderr
            ));
        }
        Ok((parse_result(&f.stdout)?, steal))
    }

    fn cyclictest_round(
        &mut self,
        tool: &CyclictestTool,
        params: &LoopParams,
    ) -> Result<(CyclictestRun, Steal, String), String> {
        let json_path = self
            .scratch
            .dir
            .join(format!("cyclictest-{}.json", self.next_id()));
        let json_arg = json_path.display().to_string();
        let args = jitter::cyclictest_args(params, tool.json.then_some(json_arg.as_str()));
        let shown = format!(
            "cyclictest {}",
            args.iter()
                .filter(|a| !a.starts_with("--json") && !a.starts_with("--histfile"))
                .cloned()
                .collect::<Vec<_>>()
                .join(" ")
        );
        let meter = StealMeter::start();
        let mut c = ChildProc::spawn("cyclictest", &tool.path, &args)?;
        let expected = Duration::from_nanos(params.cycles.saturating_mul(params.period_ns));
        let f = c.wait(expected + Duration::from_secs(30))?;
        let steal = meter.stop();
        if !f.success() {
            return Err(format!(
                "cyclictest failed ({}): {}",
                f.status,
                f.stderr.lines().last().unwrap_or("")
            ));
        }
        let run = if tool.json {
            let text = std::fs::read_to_string(&json_path)
                .map_err(|e| format!("cyclictest JSON {}: {e}", json_path.display()))?;
            let _ = std::fs::remove_file(&json_path);
            jitter::parse_cyclictest_json(&text)?
        } else {
            jitter::parse_cyclictest_histogram(&f.stdout)?
        };
        Ok((run, steal, shown))
    }

    fn jitter(&mut self, condition: &str) -> JitterSection {
        let (mut info, tool) = detect_cyclictest();
        if self.emulated && info.available {
            info.note.push_str(
                ". EMULATED RUN: cyclictest is the host's native binary while our loop runs \
                 under the emulator, so the ratios compare an emulated loop with a native one",
            );
        }
        let mut rates = Vec::new();
        for &(hz, cycles) in &self.plan.jitter.clone() {
            let params = LoopParams {
                period_ns: (1e9 / hz).round() as u64,
                cycles,
                priority: Some(self.cfg.priority),
                cpu: self.place.measure_cpu,
                pm_qos: true,
            };
            let mut ours_all = new_hist();
            let mut ours_us = UsBuckets::new(MAX_TRACKED_US);
            let mut ct_us = UsBuckets::new(MAX_TRACKED_US);
            let mut ct_any = false;
            let mut rounds = Vec::new();
            for round in 1..=self.plan.jitter_rounds {
                (self.log)(&format!(
                    "[{condition}] loop lateness {hz} Hz, round {round}/{}: ours ({} s)",
                    self.plan.jitter_rounds,
                    cycles as f64 / hz
                ));
                let mut rd = JitterRound {
                    round,
                    ours: None,
                    cyclictest: None,
                    ratios: None,
                    errors: Vec::new(),
                };
                match self.our_round(&params) {
                    Ok((o, steal)) => {
                        let h = o.lateness.to_hist();
                        merge(&mut ours_all, &h);
                        ours_us.merge(&o.lateness_us);
                        rd.ours = Some(OurRound {
                            summary: Summary::of(&h),
                            us: o.lateness_us.summary(),
                            rt: o.rt,
                            skipped_periods: o.skipped_periods,
                            pm_qos_held: o.pm_qos_held,
                            steal,
                        });
                    }
                    Err(e) => rd.errors.push(format!("our loop: {e}")),
                }
                if let Some(tool) = &tool {
                    (self.log)(&format!(
                        "[{condition}] loop lateness {hz} Hz, round {round}/{}: cyclictest",
                        self.plan.jitter_rounds
                    ));
                    match self.cyclictest_round(tool, &params) {
                        Ok((run, steal, command)) => {
                            ct_us.merge(&run.lateness_us);
                            ct_any = true;
                            rd.cyclictest = Some(CyclictestRound {
                                us: run.lateness_us.summary(),
                                avg_us: run.avg_us,
                                command,
                                steal,
                            });
                        }
                        Err(e) => rd.errors.push(e),
                    }
                }
                if let (Some(o), Some(c)) = (&rd.ours, &rd.cyclictest) {
                    rd.ratios = Some(Ratios::of(&o.us, &c.us));
                }
                rounds.push(rd);
            }
            let tag = format!("jitter_{condition}_{}hz", hz as u64);
            let ours_us_sum = ours_us.sparse().summary();
            let ct_sum = ct_any.then(|| ct_us.sparse().summary());
            self.hists
                .push((format!("{tag}_ours.hgrm"), ours_all.clone()));
            if ct_any {
                self.hists
                    .push((format!("{tag}_cyclictest.hgrm"), ct_us.sparse().to_hist()));
            }
            rates.push(JitterRate {
                rate_hz: hz,
                params,
                rounds,
                ours: Summary::of(&ours_all),
                ours_us: ours_us_sum,
                ratios: ct_sum.as_ref().map(|c| Ratios::of(&ours_us_sum, c)),
                cyclictest_us: ct_sum,
            });
        }
        JitterSection {
            cyclictest: info,
            rates,
        }
    }

    fn ipc_chunk(
        &mut self,
        variant: Variant,
        payload: Payload,
    ) -> Result<(SubOutcome, PubOutcome, Steal), String> {
        let id = self.next_id();
        let pid = std::process::id();
        let root = format!("{}/", self.scratch.dir.join("iox").display());
        let base = IpcParams {
            variant,
            payload,
            period_ns: self.plan.ipc_period_ns,
            warmup: self.plan.ipc_warmup,
            count: self.plan.ipc_count,
            start_ns: now_ns() + self.plan.ipc_lead.as_nanos() as u64,
            priority: (!variant.busy_poll()).then_some(self.cfg.priority),
            cpu: self.place.measure_cpu,
            iox_prefix: self.scratch.iox_prefix.clone(),
            iox_root: Some(root),
            service: format!("qb{pid}/c{id}"),
            uds_path: (variant == Variant::Uds).then(|| {
                self.scratch
                    .dir
                    .join(format!("u{id}.sock"))
                    .display()
                    .to_string()
            }),
            udp_port: None,
        };
        let sub_json = serde_json::to_string(&base).map_err(|e| e.to_string())?;
        let mut sub = ChildProc::spawn(
            "quad-bench ipc-sub",
            &self.cfg.quad_bench,
            &["ipc-sub".into(), "--params".into(), sub_json],
        )?;
        let detail = sub.wait_ready(Duration::from_secs(10))?;
        let mut pub_params = base.clone();
        pub_params.priority =
            (!variant.busy_poll()).then(|| self.cfg.priority.saturating_sub(10).max(1));
        pub_params.cpu = self.place.pub_cpu.or(self.place.measure_cpu);
        if variant == Variant::Udp {
            let port = detail
                .strip_prefix("port=")
                .and_then(|p| p.parse::<u16>().ok())
                .ok_or_else(|| format!("udp subscriber gave no port: {detail:?}"))?;
            pub_params.udp_port = Some(port);
        }
        let pub_json = serde_json::to_string(&pub_params).map_err(|e| e.to_string())?;
        let meter = StealMeter::start();
        let mut publ = ChildProc::spawn(
            "quad-bench ipc-pub",
            &self.cfg.quad_bench,
            &["ipc-pub".into(), "--params".into(), pub_json],
        )?;
        let left = Duration::from_nanos(base.sub_deadline_ns().saturating_sub(now_ns()));
        let fs = sub.wait(left + Duration::from_secs(5));
        let steal = meter.stop();
        publ.close_stdin();
        let fp = publ.wait(Duration::from_secs(10));
        let fs = fs?;
        let fp = fp?;
        if !fs.success() {
            return Err(format!("subscriber failed ({}): {}", fs.status, fs.stderr));
        }
        if !fp.success() {
            return Err(format!("publisher failed ({}): {}", fp.status, fp.stderr));
        }
        Ok((parse_result(&fs.stdout)?, parse_result(&fp.stdout)?, steal))
    }

    fn ipc(&mut self, condition: &str) -> IpcSection {
        let mut notes = Vec::new();
        let variants: Vec<Variant> = Variant::ALL
            .into_iter()
            .filter(|v| !(v.busy_poll() && self.place.pub_cpu.is_none()))
            .collect();
        if variants.len() < Variant::ALL.len() {
            notes.push(
                "iox-busy-poll skipped: it needs a second CPU (the spinning subscriber would \
                 starve a publisher on the same CPU)"
                    .to_string(),
            );
        }
        notes.push(
            "iox-next-cycle: the subscriber wakes half a period after the publisher and drains; \
             `read` is its cost from the wake to the payload in hand (what the product pays per \
             cycle), `age` adds the designed half-period wait and is not a transport latency"
                .to_string(),
        );
        notes.push(
            "iox-busy-poll runs SCHED_OTHER (nice -20) on both sides, subscriber and publisher on \
             different CPUs: spinning under SCHED_FIFO would trip RT throttling"
                .to_string(),
        );
        let mut acc: Vec<Vec<IpcAcc>> = Payload::ALL
            .iter()
            .map(|_| variants.iter().map(|_| IpcAcc::new()).collect())
            .collect();
        for round in 1..=self.plan.ipc_rounds {
            (self.log)(&format!(
                "[{condition}] IPC round {round}/{}: {} payloads × {} variants",
                self.plan.ipc_rounds,
                Payload::ALL.len(),
                variants.len()
            ));
            for (pi, &payload) in Payload::ALL.iter().enumerate() {
                for (vi, &variant) in variants.iter().enumerate() {
                    let r = self.ipc_chunk(variant, payload);
                    let a = &mut acc[pi][vi];
                    match r {
                        Ok((s, p, steal)) => a.add(round, &s, &p, steal),
                        Err(e) => a.errors.push(format!("round {round}: {e}")),
                    }
                }
            }
        }
        let mut payloads = Vec::new();
        for (&payload, row) in Payload::ALL.iter().zip(acc) {
            let mut vs = Vec::new();
            for (&variant, a) in variants.iter().zip(row) {
                let tag = format!("ipc_{condition}_{}_{}", payload.name(), variant.name());
                let with_age = variant == Variant::IoxNextCycle;
                self.hists.push((format!("{tag}.hgrm"), a.primary.clone()));
                if with_age {
                    self.hists.push((format!("{tag}_age.hgrm"), a.age.clone()));
                }
                vs.push(IpcVariantResult {
                    variant: variant.name().into(),
                    metric: variant.metric().into(),
                    scheduling: a.scheduling,
                    primary: Summary::of(&a.primary),
                    age: with_age.then(|| Summary::of(&a.age)),
                    send: Summary::of(&a.send),
                    expected: a.expected,
                    received: a.received,
                    lost: a.lost,
                    out_of_order: a.out_of_order,
                    rounds: a.rounds,
                    errors: a.errors,
                });
            }
            payloads.push(IpcPayloadResult {
                payload: payload.name().into(),
                type_name: payload.type_name().into(),
                bytes: payload.bytes(),
                variants: vs,
            });
        }
        IpcSection {
            rate_hz: 1e9 / self.plan.ipc_period_ns as f64,
            rounds: self.plan.ipc_rounds,
            count_per_round: self.plan.ipc_count,
            warmup_per_round: self.plan.ipc_warmup,
            subscriber_cpu: self.place.measure_cpu,
            publisher_cpu: self.place.pub_cpu.or(self.place.measure_cpu),
            subscriber_priority: self.cfg.priority,
            publisher_priority: self.cfg.priority.saturating_sub(10).max(1),
            payloads,
            notes,
        }
    }

    /// Measurement 5: a short `quadctl run` on the measured CPU with the given trigger, its
    /// timing.json read.
    fn sensor_to_actuator(&mut self, trigger: &str) -> SensorToActuator {
        let Some(quadctl) = self.cfg.quadctl.clone() else {
            return SensorToActuator::pending("no quadctl binary given to run `quadctl run`");
        };
        let out = self.scratch.dir.join(format!("run-{trigger}"));
        let mut args = vec![
            "run".to_string(),
            "--trigger".to_string(),
            trigger.to_string(),
            "--duration".to_string(),
            format!("{}", self.plan.run_s),
            "--out".to_string(),
            out.display().to_string(),
            "--priority".to_string(),
            self.cfg.priority.to_string(),
            "--ipc-base".to_string(),
            // Short: iceoryx2's event sockets live under it, and a Unix socket path has at
            // most 107 bytes (`msgs::max_root_len`).
            format!("/tmp/qb-{}", std::process::id()),
        ];
        if let Some(c) = self.place.measure_cpu {
            args.push("--cpu".into());
            args.push(c.to_string());
        }
        let shown = format!("quadctl {}", args.join(" "));
        (self.log)(&format!(
            "sensor-to-actuator: quadctl run --trigger {trigger} for {} s",
            self.plan.run_s
        ));
        let result = ChildProc::spawn("quadctl run", &quadctl, &args).and_then(|mut c| {
            c.wait(Duration::from_secs_f64(self.plan.run_s) + Duration::from_secs(90))
        });
        let _ = std::fs::remove_dir_all(format!("/tmp/qb-{}", std::process::id()));
        let fail = |why: String| {
            let mut r = SensorToActuator::pending(&format!("`quadctl run` failed: {why}"));
            r.command = Some(shown.clone());
            r
        };
        match result {
            Err(e) => fail(e),
            Ok(f) if !f.success() => fail(format!(
                "{}: {}",
                f.status,
                f.stderr.lines().last().unwrap_or("")
            )),
            Ok(_) => match std::fs::read(out.join("timing.json"))
                .map_err(|e| e.to_string())
                .and_then(|b| {
                    serde_json::from_slice::<serde_json::Value>(&b).map_err(|e| e.to_string())
                }) {
                Ok(t) => SensorToActuator::from_timing(&t, &shown),
                Err(e) => fail(format!("timing.json: {e}")),
            },
        }
    }

    /// Measurements 3 and 4 again with the load running on the other CPUs.
    #[allow(clippy::type_complexity)]
    fn under_load(
        &mut self,
        notes: &mut Vec<String>,
    ) -> (Option<LoadRun<JitterSection>>, Option<LoadRun<IpcSection>>) {
        let bound = (1.5 * (self.plan.jitter_s() + self.plan.ipc_s()) + 120.0) as u64;
        match self.start_load(bound) {
            Ok((mut child, generator)) => {
                (self.log)(&format!("load running: {generator}"));
                let j = self.jitter("load");
                let i = self.ipc("load");
                child.stop(Duration::from_secs(5));
                let load_cpus = self.place.load_cpus.clone();
                (
                    Some(LoadRun {
                        generator: generator.clone(),
                        load_cpus: load_cpus.clone(),
                        result: j,
                    }),
                    Some(LoadRun {
                        generator,
                        load_cpus,
                        result: i,
                    }),
                )
            }
            Err(e) => {
                notes.push(format!("--load: the load could not be started: {e}"));
                (None, None)
            }
        }
    }

    /// Starts the load for `seconds` at most; returns the child and its description.
    fn start_load(&mut self, seconds: u64) -> Result<(ChildProc, String), String> {
        let cpus = self.place.load_cpus.clone();
        let (child, generator) = match which("stress-ng") {
            Some(path) => {
                let args = load::stress_ng_args(&cpus, seconds, 256);
                let desc = format!("stress-ng {}", args.join(" "));
                (ChildProc::spawn("stress-ng", &path, &args)?, desc)
            }
            None => {
                let list = cpus
                    .iter()
                    .map(|c| c.to_string())
                    .collect::<Vec<_>>()
                    .join(",");
                let mut args = vec![
                    "load".to_string(),
                    "--seconds".to_string(),
                    seconds.to_string(),
                    "--mem-mib".to_string(),
                    "256".to_string(),
                ];
                if !list.is_empty() {
                    args.push("--cpus".into());
                    args.push(list);
                }
                (
                    ChildProc::spawn("quad-bench load", &self.cfg.quad_bench, &args)?,
                    "built-in load (quad-bench load: one floating-point and one 256 MiB memcpy \
                     thread per load CPU; stress-ng is not installed)"
                        .to_string(),
                )
            }
        };
        let mut child = child;
        // Let it ramp up, and make sure it did not die at once.
        std::thread::sleep(Duration::from_secs(1));
        if let Ok(f) = child.wait(Duration::from_millis(1)) {
            return Err(format!(
                "load generator exited at once ({}): {}",
                f.status, f.stderr
            ));
        }
        Ok((child, generator))
    }
}

fn target(
    name: &str,
    goal: &str,
    measured: Option<f64>,
    unit: &str,
    limit: f64,
    le: bool,
    note: &str,
) -> TargetCheck {
    TargetCheck {
        name: name.into(),
        target: goal.into(),
        measured,
        unit: unit.into(),
        met: measured.map(|m| if le { m <= limit } else { m >= limit }),
        note: note.into(),
    }
}

/// The targets against the measured figures (none is met or missed on an emulated
/// run: its timings are not comparable).
fn targets(report: &BenchReport) -> Vec<TargetCheck> {
    let mut t = target_rows(report);
    if report.machine.emulated.is_some() {
        for r in &mut t {
            r.met = None;
            r.note = "emulated run: not comparable".into();
        }
    }
    t
}

fn target_rows(report: &BenchReport) -> Vec<TargetCheck> {
    let mut t = Vec::new();
    let step = &report.controller_step.result;
    for (n, s) in [("ADRC", &step.adrc), ("FL", &step.fl)] {
        t.push(target(
            &format!("{n} step p50"),
            "≤ 2 µs",
            Some(s.p50_ns as f64 / 1000.0),
            "µs",
            2.0,
            true,
            "",
        ));
        t.push(target(
            &format!("{n} step p99.9"),
            "≤ 10 µs",
            Some(s.p999_ns as f64 / 1000.0),
            "µs",
            10.0,
            true,
            "",
        ));
    }
    for r in &report.loop_jitter.idle.rates {
        for (q, v) in [
            ("p50", r.ratios.map(|x| x.p50)),
            ("p99", r.ratios.map(|x| x.p99)),
        ] {
            t.push(target(
                &format!("loop {q} / cyclictest {q} at {} Hz", r.rate_hz),
                "≤ 1.2",
                v,
                "×",
                1.2,
                true,
                if v.is_some() { "" } else { "no cyclictest" },
            ));
        }
    }
    let nc = report
        .ipc
        .idle
        .payloads
        .iter()
        .find(|p| p.payload == Payload::Imu.name())
        .and_then(|p| {
            p.variants
                .iter()
                .find(|v| v.variant == Variant::IoxNextCycle.name())
        })
        .filter(|v| v.primary.count > 0)
        .map(|v| v.primary.p50_ns as f64 / 1000.0);
    t.push(target(
        &format!(
            "iceoryx2 next-cycle read p50 (imu, {} B)",
            Payload::Imu.bytes()
        ),
        "≤ 2 µs",
        nc,
        "µs",
        2.0,
        true,
        if nc.is_some() { "" } else { "not measured" },
    ));
    let p50 = |sa: &SensorToActuator| {
        sa.imu_to_command
            .as_ref()
            .filter(|s| s.count > 0)
            .map(|s| s.p50_ns as f64 / 1000.0)
    };
    let (data, time) = (
        p50(&report.sensor_to_actuator),
        p50(&report.sensor_to_actuator_time),
    );
    let beside = match time {
        Some(t) => format!("time-triggered in the same run: {t:.1} µs"),
        None => "time-triggered run not measured".into(),
    };
    t.push(target(
        "IMU stamp → command sent p50 (data-triggered)",
        "≤ 60 µs",
        data,
        "µs",
        60.0,
        true,
        &if data.is_some() {
            beside
        } else {
            "not measured".into()
        },
    ));
    for c in &report.lockstep.controllers {
        t.push(target(
            &format!("lockstep {} paper run", c.controller),
            "≥ 2000 × real time",
            Some(c.median_real_time_factor),
            "×",
            2000.0,
            false,
            "",
        ));
    }
    let c = report.lockstep.campaign;
    t.push(target(
        "campaign: 1000 runs × 2 controllers, paper mission, truth sensors",
        "≤ 60 s",
        c.map(|c| c.projected_1000_runs_s),
        "s",
        60.0,
        true,
        &c.map_or("not measured".into(), |c| {
            format!(
                "projected from {} runs in {:.2} s on {} threads ({:.1} runs/s)",
                c.runs, c.wall_s, c.threads, c.runs_per_s
            )
        }),
    ));
    t
}

/// The child binary and the priority the bench was asked to use are there and valid.
fn check_setup(cfg: &SuiteConfig) -> Result<(), SuiteError> {
    if !crate::child::is_executable(&cfg.quad_bench) {
        return Err(SuiteError::Setup(format!(
            "the child binary {} is missing or not executable (build it with \
             `cargo build --release -p bench`, or pass --quad-bench PATH)",
            cfg.quad_bench.display()
        )));
    }
    if !rt_runtime::config::PRIORITY_RANGE.contains(&cfg.priority) {
        return Err(SuiteError::Setup(format!(
            "priority {}: allowed 1..=99",
            cfg.priority
        )));
    }
    Ok(())
}

/// What the reader of the report must know about the machine before any number.
fn machine_notes(machine: &MachineInfo, place: &Placement) -> Vec<String> {
    let mut notes = Vec::new();
    if let Some(why) = &machine.emulated {
        notes.push(emulation_note(why, &machine.arch));
    }
    if machine.build_profile == "debug" {
        notes.push("DEBUG BUILD: every timing below is meaningless; build with --release".into());
    }
    if !machine.preempt_rt {
        notes.push(format!(
            "kernel is not PREEMPT_RT ({}): wake-up tails are those of a general-purpose \
             kernel",
            machine.preempt_rt_evidence
        ));
    }
    if !machine.root {
        notes.push(
            "not root: SCHED_FIFO, mlockall and /dev/cpu_dma_latency may be refused; each \
             measurement reports what was granted"
                .into(),
        );
    }
    if machine.virtualized == Some(true) {
        notes.push("virtual machine: host preemption shows up as steal time and long tails".into());
    }
    if place.pub_cpu.is_none() {
        notes.push(
            "a single usable CPU: nothing is pinned and any load shares the measured CPU".into(),
        );
    }
    if machine.sched_rt_runtime_us.is_some_and(|r| r >= 0) {
        notes.push(
            "RT throttling is on: nothing in this bench spins under SCHED_FIFO (the busy-poll \
             IPC variant runs SCHED_OTHER)"
                .into(),
        );
    }
    notes
}

/// Runs the whole bench. `lockstep(i)` runs the lockstep scenario once with controller `i`
/// (0 = ADRC, 1 = FL); `log` gets progress lines.
pub fn run(
    cfg: &SuiteConfig,
    scenario: &Scenario,
    lockstep: &mut (dyn FnMut(usize) -> Result<LockstepOutcome, String> + Send),
    campaign: &mut dyn FnMut(u64) -> Result<throughput::CampaignThroughput, String>,
    log: &mut dyn FnMut(&str),
) -> Result<Outputs, SuiteError> {
    let t_start = Instant::now();
    let started_unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    check_setup(cfg)?;
    let machine = machine::describe();
    let mut plan = if cfg.quick {
        Plan::quick()
    } else {
        Plan::full()
    };
    let place = placement(&machine, cfg.measure_cpu)?;
    if machine.emulated.is_some() {
        plan = plan.for_emulation();
    }
    let mut notes = machine_notes(&machine, &place);
    let scratch = Scratch::create()?;

    log(&format!(
        "controller step cost: {} passes × 80 s per controller",
        plan.step.passes
    ));
    let meter = StealMeter::start();
    let step_cfg = plan.step;
    let (step, step_thread) = on_cpu(place.measure_cpu, || {
        step_cost::measure(scenario, &step_cfg)
    });
    let step_steal = meter.stop();
    let (step, step_hists) = step?;

    log(&format!(
        "lockstep throughput: {} runs per controller",
        plan.lockstep_runs
    ));
    let meter = StealMeter::start();
    let runs = plan.lockstep_runs;
    let (ls, ls_thread) = on_cpu(place.measure_cpu, || {
        throughput::measure(&["adrc", "fl"], runs, &mut *lockstep)
    });
    let ls_steal = meter.stop();
    let ls = ls.map_err(SuiteError::Lockstep)?;

    let (campaign, campaign_steal) = campaign_throughput(&plan, campaign, log, &mut notes);

    let mut ctx = Ctx {
        cfg,
        emulated: machine.emulated.is_some(),
        plan: &plan,
        place: place.clone(),
        scratch: &scratch,
        counter: 0,
        log,
        hists: vec![
            ("controller_step_adrc.hgrm".into(), step_hists.adrc),
            ("controller_step_fl.hgrm".into(), step_hists.fl),
            ("controller_step_cascade.hgrm".into(), step_hists.cascade),
            ("controller_step_indi.hgrm".into(), step_hists.indi),
            ("plant_rk4_step.hgrm".into(), step_hists.plant_rk4),
            ("clock_read.hgrm".into(), step_hists.clock_read),
        ],
    };
    let jitter_idle = ctx.jitter("idle");
    let ipc_idle = ctx.ipc("idle");
    // Data-triggered (the default) and time-triggered, back to back in the same bench run.
    let sensor_to_actuator = ctx.sensor_to_actuator("data");
    let sensor_to_actuator_time = ctx.sensor_to_actuator("time");
    let (jitter_load, ipc_load) = if cfg.load {
        ctx.under_load(&mut notes)
    } else {
        (None, None)
    };
    let hists = std::mem::take(&mut ctx.hists);
    drop(ctx);
    drop(scratch);

    let mut report = BenchReport {
        schema_version: SCHEMA_VERSION,
        command: cfg.command_line.clone(),
        quick: cfg.quick,
        load: cfg.load,
        started_unix_s,
        duration_s: t_start.elapsed().as_secs_f64(),
        machine,
        notes,
        controller_step: ControllerStepSection {
            result: step,
            thread: step_thread,
            steal: step_steal,
        },
        lockstep: LockstepSection {
            scenario: scenario.name.clone(),
            sensors_profile: scenario.sensors.profile.name().into(),
            controllers: ls,
            thread: ls_thread,
            steal: ls_steal,
            campaign,
            campaign_steal: Some(campaign_steal),
        },
        loop_jitter: Conditions {
            idle: jitter_idle,
            load: jitter_load,
        },
        ipc: Conditions {
            idle: ipc_idle,
            load: ipc_load,
        },
        sensor_to_actuator,
        sensor_to_actuator_time,
        targets: Vec::new(),
        files: hists.iter().map(|(n, _)| n.clone()).collect(),
    };
    report.targets = targets(&report);
    Ok(Outputs { report, hists })
}

/// Measurement 2b: the campaign's runs per second (a failure is a note, not an error).
fn campaign_throughput(
    plan: &Plan,
    campaign: &mut dyn FnMut(u64) -> Result<throughput::CampaignThroughput, String>,
    log: &mut dyn FnMut(&str),
    notes: &mut Vec<String>,
) -> (Option<throughput::CampaignThroughput>, Steal) {
    log(&format!(
        "campaign throughput: {} runs of the paper mission on every core",
        plan.campaign_runs
    ));
    let meter = StealMeter::start();
    let result = campaign(plan.campaign_runs);
    let steal = meter.stop();
    match result {
        Ok(c) => (Some(c), steal),
        Err(e) => {
            notes.push(format!("campaign throughput not measured: {e}"));
            (None, steal)
        }
    }
}

/// The first note of an emulated run.
pub fn emulation_note(why: &str, arch: &str) -> String {
    format!(
        "EMULATED RUN ({why}): every timing below is the emulator's on this host, not what \
         {arch} hardware (e.g. a Raspberry Pi) would show, and the targets are not judged. \
         The run checks that the bench works on {arch}; the CPU model, steal time and \
         virtualization rows describe the host. IPC start-up allowance raised to {} s",
        EMULATED_IPC_LEAD.as_secs()
    )
}

/// The default location of the child binary: next to the running executable.
pub fn default_quad_bench() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let sibling = exe.parent()?.join("quad-bench");
    if crate::child::is_executable(&sibling) {
        return Some(sibling);
    }
    // `cargo test` runs from target/<profile>/deps.
    let up = exe.parent()?.parent()?.join("quad-bench");
    if crate::child::is_executable(&up) {
        return Some(up);
    }
    which("quad-bench")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn machine(cpus: Vec<usize>) -> MachineInfo {
        MachineInfo {
            cpus_allowed: cpus,
            ..machine::describe()
        }
    }

    #[test]
    fn placement_uses_the_last_cpu_and_loads_the_others() {
        let p = placement(&machine(vec![0, 1, 2, 3]), None).expect("place");
        assert_eq!(p.measure_cpu, Some(3));
        assert_eq!(p.pub_cpu, Some(0));
        assert_eq!(p.load_cpus, vec![0, 1, 2]);
        let p = placement(&machine(vec![0, 1]), Some(0)).expect("place");
        assert_eq!((p.measure_cpu, p.pub_cpu), (Some(0), Some(1)));
        let p = placement(&machine(vec![0]), None).expect("place");
        assert_eq!((p.measure_cpu, p.pub_cpu), (None, None));
        assert!(placement(&machine(vec![0, 1]), Some(5)).is_err());
    }

    #[test]
    fn emulation_only_lengthens_the_ipc_start_up() {
        let q = Plan::quick();
        let e = Plan::quick().for_emulation();
        assert_eq!(q.ipc_lead, IPC_LEAD);
        assert_eq!(e.ipc_lead, EMULATED_IPC_LEAD);
        assert!(e.ipc_s() > q.ipc_s());
        assert_eq!(e.jitter_s(), q.jitter_s());
        assert_eq!(
            (
                e.ipc_count,
                e.ipc_rounds,
                e.step.passes,
                e.lockstep_runs,
                e.run_s
            ),
            (
                q.ipc_count,
                q.ipc_rounds,
                q.step.passes,
                q.lockstep_runs,
                q.run_s
            )
        );
        let n = emulation_note(
            "aarch64 binary run by /usr/bin/qemu-aarch64-static",
            "aarch64",
        );
        assert!(n.starts_with("EMULATED RUN"), "{n}");
        assert!(n.contains("not judged"), "{n}");
    }

    #[test]
    fn quick_plan_fits_in_its_budget() {
        let q = Plan::quick();
        let s = q.jitter_s() + q.ipc_s();
        assert!(
            s < 150.0,
            "quick plan takes {s} s of wall time in its slow parts"
        );
        assert!(Plan::full().jitter_s() > q.jitter_s());
    }
}
