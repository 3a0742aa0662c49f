//! `quadctl bench`: controller cost, lockstep throughput, RT-loop jitter against cyclictest
//! and IPC latency against sockets, in one command (issue 5). The measurements live in the
//! `bench` crate; this shell parses the arguments, hands it the lockstep runner, writes the
//! files and prints the tables.

use anyhow::{Context, Result};
use bench::suite::{self, SuiteConfig};
use bench::throughput::LockstepOutcome;
use clap::Args;
use control_core::controller::ControllerKind;
use quadctl::lockstep;
use quadctl::report;
use scenario::Scenario;
use std::path::PathBuf;

/// Benchmarks: controller step cost, lockstep throughput, RT-loop wake-up lateness against
/// cyclictest, IPC latency (iceoryx2 against sockets). Writes bench.json, bench.md and HDR
/// percentile files (*.hgrm) and prints the tables. Never asserts a timing.
#[derive(Args)]
pub struct BenchArgs {
    /// Short run (under 3 minutes on 2 cores, for CI): every measurement, fewer samples.
    #[arg(long)]
    pub quick: bool,
    /// Repeat the loop-jitter and IPC measurements under CPU + memory load on the other
    /// CPU(s) (stress-ng when installed, else a built-in generator).
    #[arg(long)]
    pub load: bool,
    /// Output directory.
    #[arg(long, default_value = "runs/bench")]
    pub out: PathBuf,
    /// SCHED_FIFO priority of our loop, cyclictest and the IPC subscriber (the IPC publisher
    /// runs 10 lower).
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub priority: u8,
    /// CPU of the measured thread; default: the last CPU this process may use (the load and
    /// the IPC publisher go to the others).
    #[arg(long)]
    pub cpu: Option<usize>,
    /// The `quad-bench` child binary; default: next to this executable, else on PATH.
    #[arg(long)]
    pub quad_bench: Option<PathBuf>,
    /// Only the bridge measurement (issue 15): one-way latency iceoryx2 -> Zenoh -> iceoryx2
    /// through two quad-bridges across a veth pair (root; else loopback), against a plain UDP
    /// relay of the same bytes, beside cyclictest. Writes bridge.json and bridge-*.hgrm.
    #[arg(long, conflicts_with = "load")]
    pub bridge: bool,
}

/// `--bridge`: the bridge measurement alone.
fn bridge(a: &BenchArgs) -> Result<()> {
    let exe = std::env::current_exe().context("cannot find the quadctl executable")?;
    let bridge_bin = exe
        .parent()
        .map(|d| d.join("quad-bridge"))
        .filter(|p| p.is_file())
        .context("the quad-bridge binary is not next to quadctl: build it with `cargo build --release --workspace`")?;
    report::prepare_out_dir(&a.out)?;
    let cfg = quadctl::bridge_bench::BridgeBenchConfig {
        quick: a.quick,
        priority: a.priority,
        cpu: a.cpu,
        bridge_bin,
        ipc_base: quadctl::realtime::setup::default_ipc_base(),
    };
    let out = quadctl::bridge_bench::run(&cfg)?;
    report::write_atomic(
        &a.out,
        "bridge.json",
        &serde_json::to_vec_pretty(&out.report)?,
    )?;
    for (stem, h) in &out.hists {
        let name = format!("{stem}.hgrm");
        report::write_atomic(&a.out, &name, bench::stats::percentile_text(h).as_bytes())?;
    }
    super::say(&format!(
        "{}wrote {}/bridge.json and {} .hgrm files\n",
        out.table,
        a.out.display(),
        out.hists.len()
    ));
    Ok(())
}

fn lockstep_outcome(scenario: &Scenario, i: usize) -> Result<LockstepOutcome, String> {
    let kind = if i == 0 {
        ControllerKind::Adrc
    } else {
        ControllerKind::Fl
    };
    let r = lockstep::run(scenario, kind).map_err(|e| e.to_string())?;
    let sim_s = r.diverged_at.unwrap_or(scenario.duration_s);
    Ok(LockstepOutcome {
        sim_s,
        plant_steps: (sim_s / scenario.plant.step_s).round() as u64,
        diverged: r.diverged_at.is_some(),
    })
}

pub fn run(a: BenchArgs) -> Result<()> {
    if a.bridge {
        return bridge(&a);
    }
    let quad_bench = match a.quad_bench {
        Some(p) => p,
        None => suite::default_quad_bench().context(
            "the quad-bench child binary is not next to quadctl nor on PATH: build it with \
             `cargo build --release -p bench`, or pass --quad-bench PATH",
        )?,
    };
    report::prepare_out_dir(&a.out)?;
    let mut command_line = String::from("quadctl bench");
    for arg in std::env::args().skip(2) {
        command_line.push(' ');
        command_line.push_str(&arg);
    }
    let cfg = SuiteConfig {
        quick: a.quick,
        load: a.load,
        priority: a.priority,
        measure_cpu: a.cpu,
        quad_bench,
        // Measurement 5 runs this binary's `run` (real-time mode).
        quadctl: std::env::current_exe().ok(),
        command_line,
    };
    let scenario = Scenario::paper();
    let mut runner = |i: usize| lockstep_outcome(&scenario, i);
    let mut campaign =
        |runs: u64| campaign_throughput(&scenario, runs).map_err(|e| format!("{e:#}"));
    let mut log = |line: &str| eprintln!("bench: {line}");
    let out = suite::run(&cfg, &scenario, &mut runner, &mut campaign, &mut log)?;
    bench::report::write_all(&a.out, &out.report, &out.hists)
        .with_context(|| format!("writing the results to {}", a.out.display()))?;
    let mut text = out.report.tables();
    for n in &out.report.notes {
        text.push_str(&format!("note: {n}\n"));
    }
    text.push_str(&format!(
        "wrote {}/bench.json, bench.md and {} .hgrm files\n",
        a.out.display(),
        out.report.files.len()
    ));
    super::say(&text);
    Ok(())
}

/// `runs` campaign runs of `scenario` (no parameters drawn), both controllers, every core.
fn campaign_throughput(
    scenario: &Scenario,
    runs: u64,
) -> Result<bench::throughput::CampaignThroughput> {
    use quadctl::campaign::spec::{Campaign, Spec, SuccessRule};
    let spec = Spec {
        name: "bench".into(),
        base: "paper".into(),
        controllers: vec!["adrc".into(), "fl".into()],
        seed: 1,
        runs,
        success: SuccessRule { max_error_m: 1.0 },
        parameters: Vec::new(),
    };
    let c = Campaign::new(spec, scenario.clone())?;
    let threads = rayon::current_num_threads() as u64;
    let started = std::time::Instant::now();
    let rows = c.run(runs, quadctl::campaign::Shard::ALL, 0, &|_| {})?;
    let wall = started.elapsed().as_secs_f64();
    anyhow::ensure!(
        rows.len() as u64 == 2 * runs,
        "{} rows for {runs} runs",
        rows.len()
    );
    Ok(bench::throughput::CampaignThroughput::new(
        runs, 2, threads, wall,
    ))
}
