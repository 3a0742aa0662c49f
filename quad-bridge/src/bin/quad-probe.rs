//! `quad-probe`: what a host can see of, and do to, a vehicle on the network. Connects to an
//! endpoint as a Zenoh peer (with credentials, `--tls-dir`, as the side `--as` names, or
//! without), subscribes to `quad/<vehicle>/**`, asks for the session offer, optionally puts
//! frames on the motor topic, and prints what happened as JSON. With the run's credentials it
//! shows the stream; without them it shows the refusal (nothing received, no offer, no link).
//! A diagnostic for `docs/hil.md`'s set-up, and the intruder of the TLS test.

use anyhow::Result;
use bridge::endpoint::Endpoint;
use bridge::key::VehicleId;
use bridge::role::Role;
use clap::Parser;
use quad_bridge::{peer_config, RoleArg};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Wait;

#[derive(Parser, Debug)]
#[command(
    name = "quad-probe",
    about = "What this host can see of a vehicle's stream"
)]
struct Args {
    /// Endpoint to connect to, e.g. tls/10.0.0.2:7447.
    #[arg(long)]
    connect: String,
    #[arg(long, default_value = "v0")]
    vehicle: String,
    /// Credentials to present (tls/ endpoints).
    #[arg(long)]
    tls_dir: Option<std::path::PathBuf>,
    /// Which side's certificate to present from --tls-dir.
    #[arg(long = "as", value_enum, default_value = "controller")]
    as_role: RoleArg,
    /// How long to listen (s).
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    /// Also put this many frames on quad/<vehicle>/motor (bytes no run would accept).
    #[arg(long, default_value_t = 0)]
    publish: u64,
}

#[derive(serde::Serialize)]
struct ProbeReport {
    connect: String,
    tls: bool,
    session_opened: bool,
    session_error: Option<String>,
    /// Peers a link was established with (TLS handshake done, if TLS): 0 when the other side
    /// refused the link itself, 1 when it let the link up and its access control decides.
    peers: usize,
    /// Samples received on quad/<vehicle>/**.
    received: u64,
    /// Replies to the session query (the run's offer: its id, scenario, controller).
    offers: u64,
    puts_ok: u64,
    puts_failed: u64,
}

fn main() {
    // Zenoh's own log on stderr when RUST_LOG asks for it.
    zenoh::try_init_log_from_env();
    let a = Args::parse();
    match probe(&a) {
        Ok(r) => {
            println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
        }
        Err(e) => {
            eprintln!("quad-probe: {e:#}");
            std::process::exit(2);
        }
    }
}

fn probe(a: &Args) -> Result<ProbeReport> {
    let vehicle = VehicleId::new(&a.vehicle)?;
    let ep = Endpoint::parse("--connect", &a.connect)?;
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.seconds <= 3600.0) {
        anyhow::bail!(
            "--seconds = {}: out of range (allowed: 0 < s <= 3600)",
            a.seconds
        );
    }
    let role = Role::from(a.as_role);
    // The probe is no side of the run: it presents the certificate, and lets the other side's
    // access control decide.
    let tls = a
        .tls_dir
        .as_deref()
        .map(|d| bridge::credentials::zenoh_entries(d, role, &vehicle))
        .unwrap_or_default()
        .into_iter()
        .filter(|(k, _)| k != "access_control");
    let c = peer_config(&[], std::slice::from_ref(&ep), tls)?;
    let mut report = ProbeReport {
        connect: ep.to_string(),
        tls: a.tls_dir.is_some(),
        session_opened: false,
        session_error: None,
        peers: 0,
        received: 0,
        offers: 0,
        puts_ok: 0,
        puts_failed: 0,
    };
    let session = match zenoh::open(c).wait() {
        Ok(s) => s,
        Err(e) => {
            report.session_error = Some(e.to_string());
            return Ok(report);
        }
    };
    report.session_opened = true;
    let received = Arc::new(AtomicU64::new(0));
    let sub = {
        let received = received.clone();
        session
            .declare_subscriber(bridge::key::vehicle_wildcard(&vehicle))
            // Only what came over the network (a session hands its own puts to its own
            // subscribers too).
            .allowed_origin(zenoh::sample::Locality::Remote)
            .callback(move |_| {
                received.fetch_add(1, Ordering::Relaxed);
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?
    };
    let motor = bridge::key::key_expr(&vehicle, msgs::Topic::Motor);
    let end = Instant::now() + Duration::from_secs_f64(a.seconds);
    let mut sent = 0;
    while Instant::now() < end {
        if let Ok(replies) = session
            .get(bridge::session::session_key(&vehicle))
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(Duration::from_millis(500))
            .wait()
        {
            while let Ok(r) = replies.recv() {
                if r.result().is_ok() {
                    report.offers += 1;
                }
            }
        }
        while sent < a.publish {
            sent += 1;
            match session.put(&motor, vec![0xA5u8; 64]).wait() {
                Ok(()) => report.puts_ok += 1,
                Err(_) => report.puts_failed += 1,
            }
        }
        report.peers = report.peers.max(session.info().peers_zid().wait().count());
        std::thread::sleep(Duration::from_millis(100));
    }
    drop(sub);
    report.received = received.load(Ordering::Relaxed);
    let _ = session.close().wait();
    Ok(report)
}
