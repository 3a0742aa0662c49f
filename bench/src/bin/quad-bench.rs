//! `quad-bench`: the child process of `quadctl bench`. Each subcommand is one role, started
//! by the parent with its parameters as JSON; it prints `QB-READY …` once set up (where the
//! parent waits for that) and one `QB-RESULT {json}` line at the end.
//!
//! Every role has a hard time bound (a watchdog thread exits the process) and dies with its
//! parent (PR_SET_PDEATHSIG), so no child outlives a crashed or killed bench. Bad arguments
//! exit 2, failures exit 1.

use bench::ipc::{self, IpcParams};
use bench::jitter::{self, LoopParams};
use bench::proto::{result_line, READY_PREFIX};
use clap::{Parser, Subcommand};
use rt_runtime::now_ns;
use std::io::Read as _;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(name = "quad-bench", about = "Child roles of `quadctl bench`", version)]
struct Cli {
    #[command(subcommand)]
    role: Role,
}

#[derive(Subcommand)]
enum Role {
    /// The product's RT loop with an empty body; reports its wake-up lateness.
    Loop {
        /// bench::jitter::LoopParams as JSON.
        #[arg(long)]
        params: String,
    },
    /// IPC subscriber (bench::ipc::IpcParams as JSON).
    IpcSub {
        #[arg(long)]
        params: String,
    },
    /// IPC publisher (bench::ipc::IpcParams as JSON); leaves when stdin closes.
    IpcPub {
        #[arg(long)]
        params: String,
    },
    /// CPU + memory load on the given CPUs for a bounded time.
    Load {
        /// Seconds to run (1..=86400).
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..=86_400))]
        seconds: u64,
        /// Comma-separated CPU list; default: unpinned.
        #[arg(long)]
        cpus: Option<String>,
        /// Memory streamed per CPU (MiB, 1..=4096).
        #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u64).range(1..=4096))]
        mem_mib: u64,
    },
}

enum Failure {
    Usage(String),
    Run(String),
}

fn parse<T: for<'de> serde::Deserialize<'de>>(json: &str, what: &str) -> Result<T, Failure> {
    serde_json::from_str(json)
        .map_err(|e| Failure::Usage(format!("--params is no valid {what}: {e}")))
}

/// Exits the process with code 3 after `d`: a role never runs unbounded.
fn watchdog(d: Duration, role: &'static str) {
    std::thread::spawn(move || {
        std::thread::sleep(d);
        eprintln!("quad-bench {role}: still running after {d:?}, giving up");
        std::process::exit(3);
    });
}

fn die_with_parent() {
    // SAFETY: PR_SET_PDEATHSIG takes a signal number by value.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0,
            0,
            0,
        )
    };
}

fn emit<T: serde::Serialize>(v: &T) -> Result<(), Failure> {
    let line = result_line(v).map_err(|e| Failure::Run(format!("result: {e}")))?;
    println!("{line}");
    Ok(())
}

fn run(role: Role) -> Result<(), Failure> {
    match role {
        Role::Loop { params } => {
            let p: LoopParams = parse(&params, "LoopParams")?;
            if !(rt_runtime::timer::MIN_PERIOD_NS..=1_000_000_000).contains(&p.period_ns)
                || p.cycles == 0
                || p.cycles > 100_000_000
            {
                return Err(Failure::Usage(format!(
                    "period_ns = {}, cycles = {}: allowed period 1000..=1000000000 ns, cycles 1..=100000000",
                    p.period_ns, p.cycles
                )));
            }
            let expected = Duration::from_nanos(p.cycles.saturating_mul(p.period_ns));
            watchdog(expected + Duration::from_secs(60), "loop");
            let o = jitter::run_loop(&p).map_err(|e| Failure::Run(e.to_string()))?;
            emit(&o)
        }
        Role::IpcSub { params } => {
            let p: IpcParams = parse(&params, "IpcParams")?;
            p.validate().map_err(|e| Failure::Usage(e.to_string()))?;
            let left = p.sub_deadline_ns().saturating_sub(now_ns());
            watchdog(
                Duration::from_nanos(left) + Duration::from_secs(30),
                "ipc-sub",
            );
            let o = ipc::run_subscriber(&p, &mut |detail| println!("{READY_PREFIX}{detail}"))
                .map_err(|e| Failure::Run(e.to_string()))?;
            emit(&o)
        }
        Role::IpcPub { params } => {
            let p: IpcParams = parse(&params, "IpcParams")?;
            p.validate().map_err(|e| Failure::Usage(e.to_string()))?;
            let left = p.sub_deadline_ns().saturating_sub(now_ns());
            watchdog(
                Duration::from_nanos(left) + Duration::from_secs(30),
                "ipc-pub",
            );
            let o = ipc::run_publisher(&p, &mut || {
                // Keep the ports open until the parent has the subscriber's result.
                let mut sink = Vec::new();
                let _ = std::io::stdin().read_to_end(&mut sink);
            })
            .map_err(|e| Failure::Run(e.to_string()))?;
            emit(&o)
        }
        Role::Load {
            seconds,
            cpus,
            mem_mib,
        } => {
            let list: Vec<usize> = match cpus.as_deref() {
                None | Some("") => Vec::new(),
                Some(s) => s
                    .split(',')
                    .map(|c| {
                        c.trim().parse::<usize>().map_err(|_| {
                            Failure::Usage(format!(
                                "--cpus {s:?}: allowed a comma-separated list of CPU numbers"
                            ))
                        })
                    })
                    .collect::<Result<_, _>>()?,
            };
            watchdog(Duration::from_secs(seconds + 10), "load");
            bench::load::run_builtin(&list, seconds as f64, mem_mib as usize);
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    die_with_parent();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    match run(cli.role) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Usage(m)) => {
            eprintln!("quad-bench: {m}");
            ExitCode::from(2)
        }
        Err(Failure::Run(m)) => {
            eprintln!("quad-bench: {m}");
            ExitCode::from(1)
        }
    }
}
