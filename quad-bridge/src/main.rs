//! `quad-bridge`: carries one side of a split run over Zenoh. The topics this side's processes
//! publish (its [`Role`]) go out as frames on `quad/<vehicle>/<topic>`; the frames of the other
//! side come in, are checked (layout, run id, topic, length, the message's own validation),
//! and are published on this host's iceoryx2 services.
//!
//! **Clocks.** Each side answers clock pings and pings the other (`clock`), and every relayed
//! message's instants are mapped onto this host's CLOCK_MONOTONIC with the measured offset
//! before it is published (`bridge::restamp`), so the receiving processes judge freshness,
//! staleness and the data-triggered wake-up on their own clock. Until a first offset is known
//! incoming frames are dropped and counted (`unsynced`). `--same-clock` (both sides on one
//! host, one clock) relays the stamps as they are. The plant side steers its host's run clock
//! onto the controller's rate and publishes it on `run_clock` for that host's processes
//! (`bridge::clock_discipline`), so long runs stay on the controller's boundaries.
//!
//! **One run.** With `--host-session FILE` (plant side) the bridge answers the vehicle's
//! session query with the offer its supervisor wrote; with `--join` (controller side) it asks
//! for it, learns the run id, the scenario and t0, and maps t0 onto this clock (`join`). Both
//! write `proc/session.joined.json` for their supervisor.
//!
//! Never on an RT loop's path: iceoryx2 on the local side (the RT processes only ever see
//! their own services), Zenoh on its own threads, a newest-sample-wins slot per incoming
//! topic between them. It stops on SIGINT/SIGTERM and writes its counts to
//! `<run-dir>/proc/bridge.<instance>.report.json`.

mod clock;
mod join;
mod ports;

use anyhow::{Context, Result};
use bridge::endpoint::Endpoint;
use bridge::key::{key_expr, parse_key, VehicleId};
use bridge::role::{Relay, Role};
use clap::Parser;
use msgs::Role as IpcRole;
use ports::{Incoming, Outgoing, TopicCounts};
use quad_bridge::{peer_config, RoleArg};
use rt_runtime::process::{exit, ChildArgs, StopFlag};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

#[derive(Parser, Debug)]
#[command(name = "quad-bridge", about = "One side of a split run over Zenoh")]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
    /// Which side this host is.
    #[arg(long, value_enum)]
    role: RoleArg,
    /// The vehicle's id on the network (quad/<vehicle>/...).
    #[arg(long, default_value = "v0")]
    vehicle: String,
    /// Zenoh endpoints to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoints to connect to (repeatable), e.g. tcp/10.0.0.2:7447.
    #[arg(long)]
    connect: Vec<String>,
    /// How often the local topics that do not notify are polled (µs); the others (IMU, truth,
    /// measurement, motor commands) leave as they are published.
    #[arg(long, default_value_t = 100)]
    poll_us: u64,
    /// Both sides read the same clock (one host): relay stamps unmapped.
    #[arg(long)]
    same_clock: bool,
    /// Plant side: host this session offer (JSON written by the supervisor).
    #[arg(long, conflicts_with = "join")]
    host_session: Option<std::path::PathBuf>,
    /// Controller side: learn the run (id, scenario, t0) from the plant side; --run-id is
    /// then only provisional.
    #[arg(long)]
    join: bool,
    /// How long --join waits for a plant side (s).
    #[arg(long, default_value_t = 120.0)]
    join_timeout_s: f64,
    /// An incoming frame longer than this on the way (relay to arrival, ms) is dropped and
    /// counted as expired: the backlog an outage leaves in the network's buffers.
    #[arg(long, default_value_t = 50.0)]
    max_transit_ms: f64,
    /// How far ahead of the first join t0 is fixed (ms): the joining side's set-up.
    #[arg(long, default_value_t = 3000)]
    start_margin_ms: u64,
    /// Plant side: leave this host's run clock on its own crystal instead of steering it onto
    /// the controller's rate (a diagnostic: over a long run the samples then slide off the
    /// controller's boundaries by the crystals' rate difference).
    #[arg(long)]
    free_run_clock: bool,
    /// The run's credentials (`bridge::credentials`): mutual TLS and access control. Required
    /// with `tls/` endpoints, refused with others.
    #[arg(long)]
    tls_dir: Option<std::path::PathBuf>,
}

/// The TLS set-up of `endpoints` with `tls_dir`: every endpoint TLS and the files there, or none
/// and no directory.
fn check_tls(endpoints: &[Endpoint], tls_dir: Option<&std::path::Path>, role: Role) -> Result<()> {
    let tls = bridge::credentials::uses_tls(endpoints).map_err(anyhow::Error::msg)?;
    match tls_dir {
        None if tls => anyhow::bail!(
            "tls/ endpoints need the run's credentials (--tls-dir DIR; `quadctl run` passes its --credentials)"
        ),
        Some(d) if !tls => anyhow::bail!(
            "--tls-dir {}: every endpoint must then be tls/ (a plain link would bypass the credentials)",
            d.display()
        ),
        Some(d) => match bridge::credentials::missing(d, role) {
            Some(f) => anyhow::bail!(
                "--tls-dir {}: {f} is missing (the {} side needs {}; copy them from the host that created the credentials, see docs/hil.md)",
                d.display(),
                role.name(),
                bridge::credentials::needed(role).join(", ")
            ),
            None => Ok(()),
        },
        None => Ok(()),
    }
}

fn main() {
    // Zenoh's own log (links opened and closed, reconnects) on stderr, only when RUST_LOG
    // asks for it: a diagnostic, off in a normal run.
    zenoh::try_init_log_from_env();
    std::process::exit(match run(Args::parse()) {
        Ok(()) => exit::OK,
        Err(e) => {
            eprintln!("quad-bridge: {e:#}");
            exit::CONFIG
        }
    })
}

#[derive(serde::Serialize)]
struct Report {
    role: &'static str,
    vehicle: String,
    run_id: String,
    instance: u64,
    listen: Vec<String>,
    connect: Vec<String>,
    sent: BTreeMap<&'static str, TopicCounts>,
    received: BTreeMap<&'static str, TopicCounts>,
    /// One-way transit of the accepted incoming frames per topic (the sending bridge's relay
    /// stamp, mapped onto this clock, to arrival): the link's delay as this side saw it.
    received_transit: BTreeMap<&'static str, rt_runtime::HistogramSummary>,
    /// Frames whose key names another vehicle or no topic of ours.
    foreign_keys: u64,
    /// Stamps relayed unmapped (`--same-clock`).
    same_clock: bool,
    /// The offset to the other side's clock (peer − this host), its bound and drift, and
    /// how the pings went.
    clock: clock::ClockState,
    /// The session as joined (t0 on this host's clock).
    session: Option<bridge::session::Joined>,
    /// How the link was watched and re-made after a loss.
    link_timing: quad_bridge::LinkTiming,
    /// The scheduling the bridge started with, which every thread it and Zenoh start
    /// inherits (the supervisor asks for SCHED_FIFO; without the privilege it is normal).
    scheduling: Scheduling,
}

#[derive(serde::Serialize)]
struct Scheduling {
    policy: &'static str,
    priority: i32,
}

impl Scheduling {
    fn of_this_thread() -> Self {
        // SAFETY: both calls only read the calling thread's scheduling into a local.
        let (policy, mut param) = (
            unsafe { libc::sched_getscheduler(0) },
            libc::sched_param { sched_priority: 0 },
        );
        let got = unsafe { libc::sched_getparam(0, &mut param) } == 0;
        Self {
            policy: match policy {
                libc::SCHED_FIFO => "fifo",
                libc::SCHED_RR => "rr",
                libc::SCHED_OTHER => "other",
                _ => "unknown",
            },
            priority: if got { param.sched_priority } else { -1 },
        }
    }
}

fn run(a: Args) -> Result<()> {
    // As every child: files owner-only, SIGTERM when the supervisor dies, no orphan start.
    if let Err(code) = rt_runtime::process::prepare_process(&a.child) {
        std::process::exit(code);
    }
    let scheduling = Scheduling::of_this_thread();
    let role = Role::from(a.role);
    let vehicle = VehicleId::new(&a.vehicle)?;
    let listen = a
        .listen
        .iter()
        .map(|v| Endpoint::parse("--listen", v))
        .collect::<Result<Vec<_>, _>>()?;
    let connect = a
        .connect
        .iter()
        .map(|v| Endpoint::parse("--connect", v))
        .collect::<Result<Vec<_>, _>>()?;
    if listen.is_empty() && connect.is_empty() {
        anyhow::bail!(
            "--listen / --connect: give at least one endpoint (allowed: {})",
            bridge::endpoint::ALLOWED
        );
    }
    let stop = StopFlag::install().context("signal handlers")?;
    if a.join && role != Role::Controller {
        anyhow::bail!(
            "--join: only the controller side joins (the plant side hosts with --host-session)"
        );
    }
    if a.host_session.is_some() && role != Role::Plant {
        anyhow::bail!("--host-session: only the plant side hosts a session (the controller side joins with --join)");
    }
    if !(a.join_timeout_s.is_finite() && a.join_timeout_s > 0.0 && a.join_timeout_s <= 86_400.0) {
        anyhow::bail!(
            "--join-timeout-s = {}: out of range (allowed: 0 < s <= 86400)",
            a.join_timeout_s
        );
    }
    if !(a.max_transit_ms.is_finite() && a.max_transit_ms > 0.0 && a.max_transit_ms <= 10_000.0) {
        anyhow::bail!(
            "--max-transit-ms = {}: out of range (allowed: 0 < ms <= 10000)",
            a.max_transit_ms
        );
    }
    let all: Vec<Endpoint> = listen.iter().chain(&connect).cloned().collect();
    check_tls(&all, a.tls_dir.as_deref(), role)?;
    let tls = a
        .tls_dir
        .as_deref()
        .map(|d| bridge::credentials::zenoh_entries(d, role, &vehicle))
        .unwrap_or_default();
    let session = zenoh::open(peer_config(&listen, &connect, tls)?)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let clock_state = clock::SharedClock::default();
    // The join's exchanges are the pinger's first.
    let mut sync = clock::new_sync();
    let mut joined = None;
    let mut _host = None;
    let run_id = if let Some(path) = &a.host_session {
        let bytes =
            std::fs::read(path).with_context(|| format!("--host-session {}", path.display()))?;
        let offer: bridge::session::SessionOffer = serde_json::from_slice(&bytes)
            .with_context(|| format!("--host-session {}: not a session offer", path.display()))?;
        if offer.run_id != a.child.run_id || offer.vehicle != vehicle.as_str() {
            anyhow::bail!(
                "--host-session {}: offers run 0x{:016x} of vehicle {}, this bridge is run 0x{:016x} of vehicle {vehicle}",
                path.display(),
                offer.run_id,
                offer.vehicle,
                a.child.run_id
            );
        }
        let q = join::host(
            &session,
            &vehicle,
            offer,
            Duration::from_millis(a.start_margin_ms),
            &a.child.run_dir,
        )?;
        _host = Some(q);
        a.child.run_id
    } else if a.join {
        let j = join::join(
            &session,
            &vehicle,
            Duration::from_secs_f64(a.join_timeout_s),
            &a.child.run_dir,
            &stop,
            &mut sync,
            &clock_state,
        )?;
        let id = j.offer.run_id;
        joined = Some(j);
        id
    } else {
        a.child.run_id
    };
    let env = msgs::RunEnv::new(run_id, &a.child.prefix, &a.child.ipc_root)
        .context("the run's iceoryx2 environment")?;
    // The joining side maps the other's stamps with its join's offset from here on, and says
    // so in its pongs: the plant side holds its run clock there.
    let maps_with = joined.as_ref().map(|j| j.offset_ns.round() as i64);
    let _clock_queryable = clock::serve(&session, &vehicle, role, run_id, maps_with)?;
    if a.free_run_clock && role != Role::Plant {
        anyhow::bail!("--free-run-clock: only the plant side steers its run clock");
    }
    // The plant side (a simulator) follows the controller's clock; the flight side keeps its
    // own. One clock on one host needs nothing.
    let steer = (role == Role::Plant && !a.same_clock && !a.free_run_clock)
        .then(|| clock::RunClockSteering::new(&a.child.run_dir, run_id));
    let pinger = {
        let (session, key, state, stop) = (
            session.clone(),
            clock::peer_key(&vehicle, role),
            clock_state.clone(),
            stop.clone(),
        );
        std::thread::Builder::new()
            .name("bridge-clock".into())
            .spawn(move || clock::ping_loop(session, key, run_id, sync, state, stop, steer))
            .context("the clock thread")?
    };

    // Incoming: the other side's topics, checked, into newest-sample-wins slots; the
    // publisher thread puts them on this host's services.
    let incoming = Arc::new(Incoming::new(
        role.receives(),
        clock_state.clone(),
        a.same_clock,
        // The joining side maps with the offset its t0 was mapped with: its cycle instants
        // are t0 + k·period on this clock, so the plant's stamps then land on them to the ns,
        // as on one host. The live estimate wanders by tens of µs (hundreds on a congested
        // link: 0.2 ms seen at 2 ± 1 ms delay), and a sample more than 250 µs off its instant
        // is not that instant's. What the clocks drift apart since is reported (`clock`).
        joined.as_ref().map(|j| j.offset_ns),
        (a.max_transit_ms * 1e6) as i64,
    ));
    let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
    let publisher_thread = {
        let incoming = incoming.clone();
        let stop = stop.clone();
        let env = env.clone();
        std::thread::Builder::new()
            .name("bridge-in".into())
            .spawn(move || ports::publish_incoming(&env, &incoming, &stop, ready_tx))
            .context("the incoming thread")?
    };
    if ready_rx.recv_timeout(Duration::from_secs(30)).is_err() {
        stop.set();
        return match publisher_thread.join() {
            Ok(Err(e)) => Err(e),
            _ => Err(anyhow::anyhow!(
                "the incoming thread did not set up its ports"
            )),
        };
    }

    let foreign = Arc::new(Mutex::new(0u64));
    let sub = {
        let incoming = incoming.clone();
        let foreign = foreign.clone();
        let me = vehicle.clone();
        session
            .declare_subscriber(bridge::key::vehicle_wildcard(&vehicle))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                match parse_key(sample.key_expr().as_str()) {
                    Ok((v, topic)) if v == me && incoming.wants(topic) => {
                        incoming.offer(topic, &bytes, run_id)
                    }
                    // Our own frames, which a session delivers to its own subscribers too.
                    Ok((v, topic)) if v == me && role.relay(topic) == Relay::Send => {}
                    _ => *foreign.lock().unwrap_or_else(|e| e.into_inner()) += 1,
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?
    };
    // Outgoing: this side's topics, drained and sent as they come.
    let node = env
        .node("quad-bridge-out", IpcRole::Child)
        .context("iceoryx2 node")?;
    let mut outgoing = Outgoing::new(&node, env.names(), role.sends())?;
    let mut publishers = Vec::new();
    for t in role.sends() {
        let p = session
            .declare_publisher(key_expr(&vehicle, t))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .priority(zenoh::qos::Priority::RealTime)
            .express(true)
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh publisher {t:?}: {e}"))?;
        publishers.push((t, p));
    }
    let poll = Duration::from_micros(a.poll_us.max(10));
    while !stop.is_set() {
        outgoing.drain(run_id, |topic, frame| {
            if let Some((_, p)) = publishers.iter().find(|(t, _)| *t == topic) {
                p.put(frame).wait().is_ok()
            } else {
                false
            }
        });
        outgoing.wait(poll);
    }
    let in_counts = match publisher_thread.join() {
        Ok(Ok(c)) => c,
        Ok(Err(e)) => return Err(e),
        Err(_) => anyhow::bail!("the incoming thread panicked"),
    };
    drop(sub);
    let _ = pinger.join();
    if joined.is_none() {
        // The session file the hosting side wrote (if a join came).
        joined = join::read_joined(&a.child.run_dir);
    }
    let report = Report {
        role: role.name(),
        vehicle: vehicle.to_string(),
        run_id: format!("0x{run_id:016x}"),
        instance: a.child.instance,
        listen: listen.iter().map(|e| e.to_string()).collect(),
        connect: connect.iter().map(|e| e.to_string()).collect(),
        sent: outgoing.counts(),
        received: in_counts,
        received_transit: incoming.transit(),
        foreign_keys: *foreign.lock().unwrap_or_else(|e| e.into_inner()),
        same_clock: a.same_clock,
        clock: clock::lock(&clock_state).clone(),
        session: joined,
        link_timing: quad_bridge::LINK_TIMING,
        scheduling,
    };
    // proc/bridge.<instance>.report.json, renamed into place as every process's report;
    // before the session is closed, which can hang over QUIC (eclipse-zenoh/zenoh#1267: seen
    // here in 3 of 6 split runs over quic/, the supervisor then killed the bridge and its
    // report was lost).
    let path = a.child.report_path("bridge", "report");
    rt_runtime::process::write_json(&path, &report)
        .with_context(|| format!("{}", path.display()))?;
    close_within(session, CLOSE_WAIT);
    Ok(())
}

/// How long the bridge waits for Zenoh's session close before it exits anyway (the peer then
/// sees the link time out, as after any crash).
const CLOSE_WAIT: Duration = Duration::from_secs(2);

/// Closes `session` on a thread of its own and waits at most `limit` for it.
fn close_within(session: zenoh::Session, limit: Duration) {
    let (tx, rx) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new()
        .name("zenoh-close".into())
        .spawn(move || {
            let _ = session.close().wait();
            let _ = tx.send(());
        });
    if spawned.is_ok() && rx.recv_timeout(limit).is_err() {
        eprintln!(
            "quad-bridge: the Zenoh session did not close within {} s; exiting without it",
            limit.as_secs_f64()
        );
    }
}
