//! `quadctl`: the user-facing command of the quadcopter stack. Each subcommand lives in
//! `commands/`; this file only parses and dispatches, and turns every error into exit code 2.

mod commands;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "quadctl",
    version,
    about = "Quadcopter ADRC flight-control stack"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    Sim(commands::sim::SimArgs),
    Soak(commands::soak::SoakArgs),
    NoiseSweep(commands::noise_sweep::NoiseSweepArgs),
    EsoTable(commands::eso_table::EsoTableArgs),
    CompareSummaries(commands::compare::CompareArgs),
    CompareRuns(commands::compare_runs::CompareRunsArgs),
    Doctor(commands::doctor::DoctorArgs),
    Bench(commands::bench::BenchArgs),
    Run(commands::run::RunArgs),
    Campaign(commands::campaign::CampaignArgs),
    /// Regenerates the tables of docs/baselines.md: every controller on the paper scenario and
    /// the real vehicle, and the default campaign with the variants the page discusses.
    Baselines(commands::baselines::BaselinesArgs),
    /// Delay, phase and gain margins of each controller's loop at hover (broken at the plant
    /// input, measured in lockstep), cross-checked by lockstep delay and motor-lag sweeps.
    Margins(commands::margins::MarginsArgs),
    /// Feeds a real-time run's recorded controller inputs through the same controller task
    /// and compares every motor command and telemetry message bit for bit with the record;
    /// with --set, shows what another tuning would have done on the same inputs.
    Replay(commands::replay::ReplayArgs),
    /// The figures of `quadctl sim` for a real-time run or soak, plus timing: lateness and
    /// execution-time percentile curves per process and a timeline of deadline misses,
    /// stalls, failsafes and injected faults.
    Report(commands::report::ReportArgs),
    /// Creates a split run's TLS credentials (a CA and both sides' certificates) now; `quadctl
    /// run --role plant` with tls/ endpoints does it on first use.
    Credentials(commands::credentials::CredentialsArgs),
    /// Makes the two sides of a split run (each host's run directory) one run directory for
    /// `quadctl report`: every process's timing and percentile files, both bridges' reports;
    /// with --baseline, a one-host run's controller lateness beside the split one's.
    Merge(commands::merge::MergeArgs),
}

fn main() {
    let cli = Cli::parse();
    // A test's clock skew (`QUAD_CLOCK_SKEW_PPM`): the supervisor's stamps on the same host
    // clock as its children's.
    if let Err(e) = rt_runtime::clock::init_from_env() {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
    let result = match cli.command {
        Command::Sim(a) => commands::sim::run(a),
        Command::Soak(a) => commands::soak::run(a),
        Command::NoiseSweep(a) => commands::noise_sweep::run(a),
        Command::EsoTable(a) => commands::eso_table::run(a),
        Command::CompareSummaries(a) => commands::compare::run(a),
        Command::CompareRuns(a) => commands::compare_runs::run(a),
        Command::Doctor(a) => commands::doctor::run(a),
        Command::Credentials(a) => commands::credentials::run(a),
        Command::Run(a) => commands::run::run(a),
        Command::Bench(a) => commands::bench::run(a),
        Command::Campaign(a) => commands::campaign::run(a),
        Command::Baselines(a) => commands::baselines::run(a),
        Command::Margins(a) => commands::margins::run(a),
        Command::Replay(a) => commands::replay::run(a),
        Command::Report(a) => commands::report::run(a),
        Command::Merge(a) => commands::merge::run(a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}
