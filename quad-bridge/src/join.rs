//! The two sides agreeing on one run (see `bridge::session`): the plant side's bridge hosts
//! the offer its supervisor wrote, fixing t0 at the first ask; the controller side's bridge
//! asks until an offer comes, measures the clock offset, and writes what it learned (t0 on
//! this host's clock) for its supervisor. Both write `proc/session.joined.json`, which their
//! supervisor waits for before it starts the real-time processes.

use crate::clock::{self, SharedClock};
use anyhow::{bail, Context, Result};
use bridge::clock_sync::ClockSync;
use bridge::key::VehicleId;
use bridge::role::Role;
use bridge::session::{session_key, Joined, SessionOffer, JOINED_FILE};
use rt_runtime::now_ns;
use rt_runtime::process::{write_json, StopFlag};
use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Wait;

/// Exchanges measured before t0 is mapped, at 10 ms spacing: at least the first number, then
/// on until the offset's bound is within [`JOIN_MAX_UNCERTAINTY_NS`], at most the second and never
/// past [`JOIN_LEAVE_BEFORE_T0_NS`] before t0.
pub(crate) const JOIN_EXCHANGES: usize = 24;
const JOIN_MAX_EXCHANGES: usize = 300;
/// t0 is mapped once the offset is known this well (ns). The controller's cycle boundaries are
/// t0 + k·period on its clock, so an error in t0 moves every sample against its instant by as
/// much; the controller takes a sample within 250 µs of its instant as that instant's
/// (`rt_controller::task`), and the offset keeps wandering by tens of µs after the join.
pub(crate) const JOIN_MAX_UNCERTAINTY_NS: f64 = 250_000.0;
/// The measuring stops, whatever the bound, once t0 is this close (ns): the joining side's
/// supervisor still has to start its processes. On a slow link (a 4 ms round trip bounds the
/// offset to ±2 ms at best) the bound is never reached, and lost pings wait out their timeout.
const JOIN_LEAVE_BEFORE_T0_NS: u64 = 1_500_000_000;

/// `proc/session.joined.json`, renamed into place (the supervisor polls for it).
fn write_joined(run_dir: &Path, j: &Joined) -> Result<()> {
    let path = run_dir.join("proc").join(JOINED_FILE);
    write_json(&path, j).with_context(|| format!("{}", path.display()))
}

/// The join this run directory has (written by either side's bridge).
pub fn read_joined(run_dir: &Path) -> Option<Joined> {
    let bytes = std::fs::read(run_dir.join("proc").join(JOINED_FILE)).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// Hosts `offer`: answers `quad/<vehicle>/session`; the first ask fixes t0 at `margin` ahead
/// and writes the session file.
pub fn host(
    session: &zenoh::Session,
    vehicle: &VehicleId,
    offer: SessionOffer,
    margin: Duration,
    run_dir: &Path,
) -> Result<zenoh::query::Queryable<()>> {
    // t0 once fixed (the callback runs on Zenoh's threads).
    let fixed: Mutex<Option<u64>> = Mutex::new(None);
    let run_dir = run_dir.to_path_buf();
    let q = session
        .declare_queryable(session_key(vehicle))
        .callback(move |query| {
            let start = {
                let mut g = fixed.lock().unwrap_or_else(|e| e.into_inner());
                match *g {
                    Some(s) => s,
                    None => {
                        let s = now_ns() + margin.as_nanos() as u64;
                        let j = Joined {
                            offer: SessionOffer {
                                start_ns: s,
                                ..offer.clone()
                            },
                            start_ns_local: s,
                            offset_ns: 0.0,
                            uncertainty_ns: 0.0,
                        };
                        if let Err(e) = write_joined(&run_dir, &j) {
                            eprintln!("quad-bridge: {e:#}");
                            return;
                        }
                        *g = Some(s);
                        s
                    }
                }
            };
            let offer = SessionOffer {
                start_ns: start,
                ..offer.clone()
            };
            if let Ok(bytes) = serde_json::to_vec(&offer) {
                let _ = query.reply(query.key_expr().clone(), bytes).wait();
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh session queryable: {e}"))?;
    Ok(q)
}

/// Asks for the vehicle's session until an offer comes (or `timeout`, or the stop), measures
/// the offset into `sync` (which the bridge's pinger then carries on), and writes the session
/// file with t0 on this host's clock.
pub fn join(
    session: &zenoh::Session,
    vehicle: &VehicleId,
    timeout: Duration,
    run_dir: &Path,
    stop: &StopFlag,
    sync: &mut ClockSync,
    state: &SharedClock,
) -> Result<Joined> {
    let started = Instant::now();
    let offer = loop {
        if stop.is_set() {
            bail!("stopped before a plant side offered vehicle {vehicle}");
        }
        if started.elapsed() > timeout {
            bail!(
                "no plant side offered vehicle {vehicle} within {:.0} s (--join-timeout): is `quadctl run --role plant` running and reachable at the --connect endpoint?",
                timeout.as_secs_f64()
            );
        }
        let replies = session
            .get(session_key(vehicle))
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(Duration::from_secs(1))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh session query: {e}"))?;
        let mut offers: Vec<SessionOffer> = Vec::new();
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                match serde_json::from_slice::<SessionOffer>(&s.payload().to_bytes()) {
                    Ok(o) if !offers.iter().any(|x| x.run_id == o.run_id) => offers.push(o),
                    Ok(_) => {}
                    Err(e) => eprintln!("quad-bridge: an unreadable session offer: {e}"),
                }
            }
        }
        match offers.len() {
            0 => std::thread::sleep(Duration::from_millis(200)),
            1 => break offers.remove(0),
            _ => bail!(
                "{} runs offer vehicle {vehicle} (run ids {}): give each vehicle one plant side",
                offers.len(),
                offers
                    .iter()
                    .map(|o| format!("0x{:016x}", o.run_id))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }
    };
    // A restarted bridge rejoining a run it joined before keeps that join: the controller's
    // instants were mapped with its offset, and the stamps must stay mapped with it.
    if let Some(prev) = read_joined(run_dir).filter(|p| p.offer.run_id == offer.run_id) {
        eprintln!(
            "quad-bridge: rejoined run 0x{:016x}; stamps stay mapped with the first join's offset ({:.1} µs)",
            offer.run_id,
            prev.offset_ns * 1e-3
        );
        return Ok(prev);
    }
    let key = clock::peer_key(vehicle, Role::Controller);
    for i in 0..JOIN_MAX_EXCHANGES {
        if stop.is_set() {
            bail!("stopped while measuring the clock offset");
        }
        clock::ping_once(session, &key, offer.run_id, sync, state);
        let good = sync
            .estimate()
            .is_some_and(|e| e.uncertainty_ns <= JOIN_MAX_UNCERTAINTY_NS);
        if i + 1 >= JOIN_EXCHANGES && good {
            break;
        }
        let t0_near = clock::lock(state).run_offset_now().is_some_and(|o| {
            let t0 = (offer.start_ns as f64 - o).max(0.0) as u64;
            t0.saturating_sub(now_ns()) < JOIN_LEAVE_BEFORE_T0_NS
        });
        if t0_near {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let Some(e) = sync.estimate() else {
        bail!(
            "the plant side of run 0x{:016x} answered its session but none of {JOIN_MAX_EXCHANGES} clock pings",
            offer.run_id
        );
    };
    if e.uncertainty_ns > JOIN_MAX_UNCERTAINTY_NS {
        eprintln!(
            "quad-bridge: warning: t0 mapped with an offset known only to ±{:.0} µs after {} exchanges (wanted ±{:.0} µs): a slow or congested link",
            e.uncertainty_ns * 1e-3,
            clock::lock(state).pings,
            JOIN_MAX_UNCERTAINTY_NS * 1e-3
        );
    }
    // t0 may be past already: a restarted bridge rejoins a run that is flying (its
    // supervisor judges the first join). t0 is on the plant's run clock: mapped with the run
    // clocks' offset (the host offset less the plant's run-clock offset, from its pongs).
    let offset = clock::lock(state).run_offset_now().unwrap_or(e.offset_ns);
    let local = (offer.start_ns as f64 - offset).max(1.0);
    let j = Joined {
        start_ns_local: local.round() as u64,
        offset_ns: offset,
        uncertainty_ns: e.uncertainty_ns,
        offer,
    };
    write_joined(run_dir, &j)?;
    Ok(j)
}
