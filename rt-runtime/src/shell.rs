//! The one process shell of real-time mode. A process is an [`RtTask`] (the Copper lifecycle:
//! built before the loop, `cycle` alone on the critical path, `report` after it), and
//! [`run_process`] owns everything around it the three processes share: the command line and
//! signals ([`start`]), the run's iceoryx2 node, the real-time set-up, the periodic loop with
//! its deadline monitor, the run's control topic (stop requests), the once-a-second health
//! message and the report file.

use crate::monitor::{CycleVerdict, MonitorCounters};
use crate::process::{self, exit, health, ChildArgs, ProcessReport, StopFlag, TopicStats};
use crate::realtime::ProcessRealtime;
use crate::timer::{now_ns, sleep_until_ns, Wake};
use crate::trigger::{Arrival, DataTrigger, TriggerMode};
use msgs::iceoryx2::node::Node;
use msgs::iceoryx2::port::publisher::Publisher;
use msgs::iceoryx2::port::subscriber::Subscriber;
use msgs::iceoryx2::service::Service;
use msgs::{
    open_service, publisher, subscriber, HealthStats, Inbox, ProcessKind, RunClockOffset,
    RunControl, RunEnv, ServiceError, ServiceNames, Transport,
};
use serde::Serialize;
use std::collections::BTreeMap;

/// What a process reports in its health message besides the loop's counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HealthFields {
    pub seq_gaps: u64,
    pub rejected: u64,
    pub faults: u64,
    pub mode: u8,
}

/// A real-time process's work. Only [`RtTask::cycle`] and [`RtTask::after_cycle`] run in the
/// loop, and with [`RtTask::health`] they must not allocate, lock, log or do I/O.
pub trait RtTask {
    /// The process-specific part of the report (`extra`).
    type Extra: Serialize;
    /// One cycle at a wake-up of the loop; returns the age (ns) of the newest input it used,
    /// if it used one. `prev_exec_ns` is the previous cycle's execution time.
    fn cycle(&mut self, wake: &Wake, prev_exec_ns: u64) -> Option<u64>;
    /// Data-triggered processes: sleeps until the cycle's input has arrived (returning it) or
    /// `deadline_ns` (CLOCK_MONOTONIC) has passed (`None`). It may receive the input already;
    /// the cycle then uses it. Never a spin. The default sleeps to the deadline.
    fn wait_for_input(&mut self, deadline_ns: u64) -> Option<Arrival> {
        sleep_until_ns(deadline_ns);
        None
    }
    /// The monitor's verdict on the cycle just run (a controller reacts to deadline misses).
    fn after_cycle(&mut self, _wake: &Wake, _verdict: &CycleVerdict) {}
    /// What the health message carries besides the loop's counters.
    fn health(&self) -> HealthFields;
    /// After the loop: the subscribed topics' accounting and the `extra` report.
    fn report(&mut self) -> (BTreeMap<String, TopicStats>, Self::Extra);
}

/// The ports every process has: the run's control topic, its health topic and the run clock
/// (published by a plant side's bridge only; followed by every process on that host).
pub struct ShellPorts<S: Service> {
    run_id: u64,
    instance: u64,
    kind: ProcessKind,
    control_sub: Subscriber<S, RunControl, ()>,
    health_pub: Publisher<S, HealthStats, ()>,
    run_clock_sub: Subscriber<S, RunClockOffset, ()>,
    pub control: Inbox<RunControl>,
    pub run_clock: Inbox<RunClockOffset>,
    health_seq: u64,
    pub stop_requested: bool,
    pub send_errors: u64,
}

impl<S: Service> ShellPorts<S> {
    pub fn new(
        node: &Node<S>,
        names: &ServiceNames,
        kind: ProcessKind,
        run_id: u64,
        instance: u64,
    ) -> Result<Self, ServiceError> {
        Ok(Self {
            run_id,
            instance,
            kind,
            control_sub: subscriber(&open_service::<S, RunControl>(node, names)?)?,
            health_pub: publisher(&open_service::<S, HealthStats>(node, names)?)?,
            run_clock_sub: subscriber(&open_service::<S, RunClockOffset>(node, names)?)?,
            control: Inbox::new(run_id),
            run_clock: Inbox::new(run_id),
            health_seq: 0,
            stop_requested: false,
            send_errors: 0,
        })
    }

    /// Reads run control (stop requests) and the run clock. Allocation-free.
    pub fn poll_control(&mut self) {
        while let Ok(Some(s)) = self.control_sub.receive() {
            let m = *s.payload();
            if self.control.accept(&m).is_ok() && m.stop_requested() {
                self.stop_requested = true;
            }
        }
        self.poll_run_clock();
    }

    /// Follows the run clock's offset, when this host's bridge steers one. Allocation-free.
    pub fn poll_run_clock(&mut self) {
        while let Ok(Some(s)) = self.run_clock_sub.receive() {
            let m = *s.payload();
            if self.run_clock.accept(&m).is_ok() {
                crate::clock::set_run_offset(m.line);
            }
        }
    }

    /// Publishes the health message. Allocation-free.
    pub fn publish_health(
        &mut self,
        counters: &MonitorCounters,
        lateness: (u64, u64, u64),
        f: HealthFields,
    ) {
        let h = health(
            self.run_id,
            self.health_seq,
            now_ns(),
            self.kind,
            self.instance,
            counters,
            lateness,
            f.seq_gaps,
            f.rejected,
            f.faults,
            f.mode,
        );
        self.health_seq += 1;
        if self.health_pub.send_copy(h).is_err() {
            self.send_errors += 1;
        }
    }
}

/// Why a process's task could not be set up: its ports, or its pre-sized histograms.
#[derive(Debug, thiserror::Error)]
pub enum NodeSetupError {
    #[error(transparent)]
    Service(#[from] msgs::ServiceError),
    #[error(transparent)]
    Rt(#[from] crate::RtError),
}

/// A started process: its parsed arguments and the stop flag of SIGINT/SIGTERM.
pub struct Started<A> {
    pub args: A,
    pub stop: StopFlag,
}

/// Parses the command line and prepares the process (owner-only files, SIGTERM when the
/// supervisor dies, quiet iceoryx2, signal handlers). `Err` is the exit code (`--help` is 0).
pub fn start<A: clap::Parser>(
    name: &str,
    child: impl Fn(&A) -> &ChildArgs,
) -> Result<Started<A>, i32> {
    prepare(name, A::try_parse(), child)
}

/// [`start`] for a process whose command line is [`ChildArgs`] alone.
pub fn start_child(name: &'static str, about: &'static str) -> Result<Started<ChildArgs>, i32> {
    use clap::{Args, FromArgMatches};
    let cmd = ChildArgs::augment_args(clap::Command::new(name).about(about));
    let parsed = cmd
        .try_get_matches()
        .and_then(|m| ChildArgs::from_arg_matches(&m));
    prepare(name, parsed, |a| a)
}

fn prepare<A>(
    name: &str,
    parsed: Result<A, clap::Error>,
    child: impl Fn(&A) -> &ChildArgs,
) -> Result<Started<A>, i32> {
    let args = match parsed {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return Err(if e.use_stderr() {
                exit::CONFIG
            } else {
                exit::OK
            });
        }
    };
    process::prepare_process(child(&args))?;
    msgs::iceoryx2::prelude::set_log_level(msgs::iceoryx2::prelude::LogLevel::Error);
    let stop = StopFlag::install().map_err(|e| {
        eprintln!("{name}: cannot install signal handlers: {e}");
        exit::CONFIG
    })?;
    Ok(Started { args, stop })
}

/// A process joined to its run: its identity, arguments, stop flag, the run's environment and
/// its iceoryx2 node. Built before the loop; [`Process::run`] runs the loop.
pub struct Process<'a> {
    pub name: &'static str,
    pub kind: ProcessKind,
    pub child: &'a ChildArgs,
    /// This process's `[realtime.<process>]` table of the effective scenario.
    pub rt: ProcessRealtime,
    pub stop: &'a StopFlag,
    pub env: RunEnv,
    pub node: Node<Transport>,
}

/// Prints a set-up error and returns its exit code (for `map_err` in the adapters).
pub fn fail<E: std::fmt::Display>(name: &str, code: i32) -> impl Fn(E) -> i32 + '_ {
    move |e| {
        eprintln!("{name}: {e}");
        code
    }
}

/// How the loop paces the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Cycles start on the boundaries `start + phase_ns + k·period_ns`.
    Time { period_ns: u64, phase_ns: u64 },
    /// Cycles start on the input's arrival; without one, `margin_ns` after the boundary
    /// `start + k·period_ns` it belongs to.
    Data { period_ns: u64, margin_ns: u64 },
}

impl Pacing {
    /// `trigger` with the time-triggered `phase_ns` and the data-triggered `margin_ns`.
    pub fn new(trigger: TriggerMode, period_ns: u64, phase_ns: u64, margin_ns: u64) -> Self {
        match trigger {
            TriggerMode::Time => Pacing::Time {
                period_ns,
                phase_ns,
            },
            TriggerMode::Data => Pacing::Data {
                period_ns,
                margin_ns,
            },
        }
    }

    pub fn period_ns(&self) -> u64 {
        match *self {
            Pacing::Time { period_ns, .. } | Pacing::Data { period_ns, .. } => period_ns,
        }
    }
}

impl<'a> Process<'a> {
    /// Joins the run the supervisor described on the command line (exit code on failure).
    pub fn join(
        name: &'static str,
        kind: ProcessKind,
        child: &'a ChildArgs,
        rt: &ProcessRealtime,
        stop: &'a StopFlag,
    ) -> Result<Self, i32> {
        let section = match kind {
            ProcessKind::Controller => "realtime.controller",
            ProcessKind::Sensors => "realtime.sensors",
            _ => "realtime.plant",
        };
        rt.validate(section, crate::config::online_cpus())
            .map_err(fail(name, exit::CONFIG))?;
        let env = child.run_env().map_err(fail(name, exit::CONFIG))?;
        let node = env
            .node(name, msgs::Role::Child)
            .map_err(fail(name, exit::IPC))?;
        Ok(Self {
            name,
            kind,
            child,
            rt: rt.clone(),
            stop,
            env,
            node,
        })
    }

    /// Prints a set-up error of this process and returns its exit code.
    pub fn fail<E: std::fmt::Display>(&self, code: i32) -> impl Fn(E) -> i32 + '_ {
        fail(self.name, code)
    }

    /// Runs `task` to the end of the run: real-time set-up, the loop (cycle, verdict, control
    /// topic, health once a second) until SIGINT/SIGTERM or the run's stop request, then the
    /// report. Returns the exit code.
    pub fn run<T: RtTask>(&self, pacing: Pacing, task: &mut T) -> i32 {
        let (name, c) = (self.name, self.child);
        let ports = ShellPorts::new(
            &self.node,
            self.env.names(),
            self.kind,
            c.run_id,
            c.instance,
        );
        let mut ports = match ports {
            Ok(p) => p,
            Err(e) => return fail(name, exit::IPC)(e),
        };
        // Time-triggered, the timer's boundaries carry the phase; data-triggered, the timer
        // only keeps the monitor's period and the margin sets each cycle's deadline.
        let (period_ns, timer_phase, margin_ns) = match pacing {
            Pacing::Time {
                period_ns,
                phase_ns,
            } => (period_ns, phase_ns, period_ns),
            Pacing::Data {
                period_ns,
                margin_ns,
            } => (period_ns, 0, margin_ns),
        };
        let mut rt_loop = match c.rt_loop(&self.rt, period_ns, timer_phase) {
            Ok(l) => l,
            Err(e) => return fail(name, exit::CONFIG)(e),
        };
        let mut data = match DataTrigger::new(c.start_ns, period_ns, margin_ns) {
            Ok(d) => d,
            Err(e) => return fail(name, exit::CONFIG)(e),
        };
        let rt_started = now_ns();
        let status = match process::apply_rt(c, &self.rt, name) {
            Ok(s) => s,
            Err(code) => return code,
        };
        if c.instance > 0 {
            // A restart's cost, beside the set-up the process itself logs.
            eprintln!(
                "{name}: instance {}: real-time set-up (mlockall, priority) {:.1} ms",
                c.instance,
                now_ns().saturating_sub(rt_started) as f64 * 1e-6
            );
        }
        // The run clock first (a process restarted mid-run takes the newest offset from the
        // topic's history before its first boundary).
        ports.poll_run_clock();
        let health_every = (1_000_000_000 / period_ns).max(1);
        let mut prev_exec = 0u64;
        let mut injected_flagged = 0u64;
        // ---- the RT loop: no allocation, no I/O, no locks from here to its end ----
        while !(self.stop.is_set() || ports.stop_requested) {
            let injected_before = rt_loop.injector.injected();
            let (wake, verdict) = match pacing {
                Pacing::Time { .. } => rt_loop.run_cycle(|w| task.cycle(w, prev_exec)),
                Pacing::Data { .. } => {
                    let arrival = task.wait_for_input(data.deadline_ns());
                    let wake = data.wake(arrival, now_ns());
                    rt_loop.run_woken(wake, |w| task.cycle(w, prev_exec))
                }
            };
            prev_exec = verdict.response_ns.saturating_sub(wake.lateness_ns);
            if rt_loop.injector.injected() > injected_before && verdict.overrun {
                injected_flagged += 1;
            }
            task.after_cycle(&wake, &verdict);
            ports.poll_control();
            let counters = rt_loop.monitor.counters();
            if counters.cycles % health_every == 1 {
                let lateness = rt_loop.monitor.lateness_p50_p99_max();
                ports.publish_health(&counters, lateness, task.health());
            }
        }
        // ---- after the loop: reports may allocate ----
        let (mut topics, extra) = task.report();
        topics.insert("control".to_string(), TopicStats::of(&ports.control));
        if ports.run_clock.latest().is_some() || ports.run_clock.rejected > 0 {
            topics.insert("run_clock".to_string(), TopicStats::of(&ports.run_clock));
        }
        let report = ProcessReport {
            process: name.to_string(),
            instance: c.instance,
            pid: std::process::id(),
            rt_status: status,
            monitor: rt_loop.monitor.snapshot(),
            injected_overruns: rt_loop.injector.injected(),
            injected_flagged,
            health_send_errors: ports.send_errors,
            topics,
            extra,
        };
        if let Err(e) = process::write_json(&c.report_path(name, "report"), &report) {
            eprintln!("{name}: cannot write report: {e}");
        }
        // The whole distributions, for `quadctl report`'s percentile curves.
        for (what, h) in [
            ("lateness", rt_loop.monitor.lateness_histogram()),
            ("exec", rt_loop.monitor.exec_histogram()),
        ] {
            let path = c.hgrm_path(name, what);
            // Renamed into place: a kill mid-write leaves no truncated curve.
            let tmp = path.with_extension("hgrm.tmp");
            let r = std::fs::write(&tmp, crate::hgrm::percentile_text(h))
                .and_then(|_| std::fs::rename(&tmp, &path));
            if let Err(e) = r {
                eprintln!("{name}: cannot write {}: {e}", path.display());
            }
        }
        exit::OK
    }
}
