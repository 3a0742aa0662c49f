//! `quadctl soak`: the looped mission for a long time with a bad GPS and injected faults.

use anyhow::{bail, Result};
use clap::Args;
use quadctl::report;
use quadctl::soak::{self, SoakConfig};
use sensors::faults::FaultSchedule;
use std::io::Write;
use std::path::PathBuf;

/// Soak test: the paper mission looped, GPS jitter/dropouts/outages, fault injection,
/// invariants checked continuously, one report window every 10 s flushed to disk.
#[derive(Args)]
pub struct SoakArgs {
    /// Length of the soak: 90s, 10m, 2h …
    #[arg(long, default_value = "10m", value_parser = soak::parse_duration)]
    pub duration: f64,
    /// Simulated time as fast as possible (one thread) instead of real time.
    #[arg(long)]
    pub lockstep: bool,
    /// Real-time soak split as across two hosts (root): the plant side in one network
    /// namespace, the controller side in another, over Zenoh UDP on a veth pair; the
    /// schedule's `link` faults (cut, loss, delayed) act on that link. The plant side's run
    /// directory is OUT/plant.
    #[arg(long, conflicts_with = "lockstep")]
    pub split: bool,
    /// Lockstep: also write the flight record (`OUT/run.mcap`, replayable by `quadctl
    /// replay OUT`). Off by default: a lockstep soak is reproduced exactly by its seed, and a
    /// 2 h record is about a gigabyte. A real-time soak always records.
    #[arg(long)]
    pub record: bool,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// GPS inter-arrival jitter ± (ms).
    #[arg(long, default_value_t = 30.0)]
    pub gps_jitter_ms: f64,
    /// Probability that a GPS sample is lost.
    #[arg(long, default_value_t = 0.02)]
    pub gps_dropout: f64,
    /// A GPS outage START+LEN in seconds (repeatable), e.g. --gps-outage 600+5.
    #[arg(long = "gps-outage", value_parser = soak::parse_outage)]
    pub gps_outages: Vec<(f64, f64)>,
    /// Fault schedule (TOML, see sensors::faults).
    #[arg(long)]
    pub faults: Option<PathBuf>,
    /// Lockstep: drive the controller process's `ControllerTask` (input freshness, position
    /// hold, failsafe descent, recovery, estimator re-initialization: real failsafe entries
    /// and exits). Always so (lockstep flies only the task); the flag is kept for scripts.
    #[arg(long)]
    pub controller_task: bool,
    /// Stop at the first invariant violation.
    #[arg(long)]
    pub fail_fast: bool,
    /// Base scenario; default: the embedded paper scenario (its mission is looped).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Report window (s).
    #[arg(long, default_value_t = 10.0)]
    pub window_s: f64,
    /// Tracking error bound outside fault windows (m).
    #[arg(long, default_value_t = 1.0)]
    pub error_bound_m: f64,
    #[arg(long, default_value = "runs/soak")]
    pub out: PathBuf,
    /// Real-time soak: sensor profile; default `paper`.
    #[arg(long, value_enum)]
    pub sensors: Option<sensors::SensorProfile>,
    /// Real-time soak: the `[realtime]` overrides. The stale-command action defaults to
    /// `hover` here unless the scenario states one: with `cut`, a 200 ms stop of the
    /// controller drops the vehicle and the ADRC does not recover.
    #[command(flatten)]
    pub rt: super::rt_flags::RtFlags,
    /// Real-time soak: directory of plant-sim, sensors and rt-controller.
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Real-time soak: parent of the run's private iceoryx2 root; default per user:
    /// /tmp/quadctl-<uid>.
    #[arg(long)]
    pub ipc_base: Option<PathBuf>,
}

pub fn run(a: SoakArgs) -> Result<()> {
    let base = super::load_scenario(&a.scenario)?;
    let faults = match &a.faults {
        None => FaultSchedule::default(),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| anyhow::anyhow!("cannot read fault schedule {}: {e}", p.display()))?;
            FaultSchedule::from_toml_str(&text, &p.display().to_string())?
        }
    };
    let cfg = SoakConfig {
        duration_s: a.duration,
        seed: a.seed,
        gps_jitter_s: a.gps_jitter_ms / 1e3,
        gps_dropout: a.gps_dropout,
        gps_outages: a.gps_outages.clone(),
        faults,
        window_s: a.window_s,
        error_bound_m: a.error_bound_m,
        fail_fast: a.fail_fast,
    };
    cfg.validate().map_err(anyhow::Error::msg)?;
    if !a.lockstep && a.controller_task {
        anyhow::bail!(
            "--controller-task: applies to --lockstep only (a real-time soak always runs the controller process)"
        );
    }
    if !a.lockstep && a.record {
        anyhow::bail!(
            "--record: applies to --lockstep only (a real-time soak always writes its record; --record-dir moves it)"
        );
    }
    if !a.lockstep {
        return run_realtime(&a, &base, &cfg);
    }
    if a.sensors.is_some() {
        bail!(
            "--sensors: only for the real-time soak (the lockstep soak flies the `paper` sensors)"
        );
    }
    report::prepare_out_dir(&a.out)?;
    let interactive = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let (r, record) = soak::run_lockstep(&base, &cfg, &a.out, a.record, |w, r| {
        if interactive {
            eprint!(
                "\r{:>8.0}/{:.0} s simulated, {} cycles, worst |e| {:.3} m, failsafes {} ({} unexpected), violations {}   ",
                w.t_end, cfg.duration_s, r.cycles, r.tracking.max, r.failsafe_entries.len(), r.unexpected_failsafes, r.violations_total
            );
            let _ = std::io::stderr().flush();
        }
    })?;
    if interactive {
        eprintln!();
    }
    super::say(&quadctl::soak::writer::markdown(&r));
    if let Some(s) = &record {
        let messages: u64 = s.channels.values().map(|c| c.written).sum();
        super::say(&format!(
            "flight record {}: {messages} messages, {:.1} MB, writer thread {:.1} s CPU, encoding {:.1} s CPU\n",
            s.path.display(),
            s.bytes as f64 / 1e6,
            s.writer_cpu_s,
            s.recorder_cpu_s
        ));
    }
    super::say(&format!("wrote {}\n", a.out.display()));
    if r.violations_total > 0 {
        std::process::exit(1);
    }
    Ok(())
}

fn run_realtime(a: &SoakArgs, base: &scenario::Scenario, cfg: &SoakConfig) -> Result<()> {
    let mut scenario = cfg.scenario(base);
    if let Some(p) = a.sensors {
        scenario.sensors.profile = p;
    }
    let mut o = quadctl::realtime::RunOptions::new(scenario);
    o.out_dir = a.out.clone();
    let rt = o.rt_mut();
    rt.stale_command
        .get_or_insert(plant_sim::command::StaleCommand {
            action: plant_sim::command::StaleAction::Hover,
            ..Default::default()
        });
    a.rt.apply(rt)?;
    o.record_dir = a.rt.record_dir.clone();
    o.bin_dir = a.bin_dir.clone();
    if let Some(b) = &a.ipc_base {
        o.ipc_base = b.clone();
    }
    o.validate()?;
    let interactive = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let duration = cfg.duration_s;
    let r = soak::realtime::run_realtime(cfg, o, a.split, move |w, r| {
        if interactive {
            eprint!("{}", soak::realtime::progress_line(w, r, duration));
            let _ = std::io::stderr().flush();
        }
    })?;
    if interactive {
        eprintln!();
    }
    super::say(&soak::realtime::markdown(&r));
    super::say(&format!("wrote {}\n", a.out.display()));
    if r.base.violations_total > 0 {
        std::process::exit(1);
    }
    Ok(())
}
