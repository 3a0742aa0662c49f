//! The clock offset to the other side, measured while the run goes: this side answers pings on
//! `quad/<vehicle>/clock/<its side>` and pings the other side's key on its own thread, feeding
//! the exchanges of this run's peer (a bridge of another run on the same key answers too; its
//! pongs are counted and ignored) to a [`ClockSync`]. The newest estimate is shared with the
//! incoming side, which maps every relayed stamp onto this host's clock with it.

use anyhow::Result;
use bridge::clock_sync::{ClockSync, OffsetEstimate};
use bridge::key::VehicleId;
use bridge::role::Role;
use bridge::session::{clock_key, ClockPing, ClockPong};
use rt_runtime::now_ns;
use rt_runtime::process::StopFlag;
use serde::Serialize;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Wait;

/// Exchanges the minimum-delay filter looks at: 6.4 s at 10 Hz, so a few seconds of a
/// congested link keep the good exchange from before (its bound aging at 50 ppm).
const WINDOW: usize = 64;
/// Ping spacing while the estimate settles (the first exchanges), then afterwards.
const FAST: Duration = Duration::from_millis(10);
const FAST_EXCHANGES: u64 = 40;
const SLOW: Duration = Duration::from_millis(100);
/// How long a ping's pongs are waited for.
const PING_TIMEOUT: Duration = Duration::from_millis(500);

/// What the pinger has found, shared with the incoming side and the report.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ClockState {
    pub estimate: Option<OffsetEstimate>,
    pub pings: u64,
    /// Pings no pong of this run answered in time (a cut link, a peer not up yet).
    pub unanswered: u64,
    /// Pongs of another run (same vehicle key), ignored.
    pub other_run_pongs: u64,
    /// Smallest and largest offset estimate over the run (ns): their spread shows the drift
    /// and the filter's wander together.
    pub offset_min_ns: Option<f64>,
    pub offset_max_ns: Option<f64>,
    pub uncertainty_max_ns: Option<f64>,
}

pub type SharedClock = Arc<Mutex<ClockState>>;

pub fn lock(c: &SharedClock) -> std::sync::MutexGuard<'_, ClockState> {
    c.lock().unwrap_or_else(|e| e.into_inner())
}

/// Answers the other side's pings for run `run_id` (its stamps on this host's clock).
pub fn serve(
    session: &zenoh::Session,
    vehicle: &VehicleId,
    me: Role,
    run_id: u64,
) -> Result<zenoh::query::Queryable<()>> {
    session
        .declare_queryable(clock_key(vehicle, me))
        .callback(move |query| {
            let t2 = now_ns();
            let Some(ping) = query
                .payload()
                .and_then(|p| ClockPing::decode(&p.to_bytes()))
            else {
                return;
            };
            let pong = ClockPong {
                run_id,
                t1: ping.t1,
                t2,
                t3: now_ns(),
            };
            let _ = query
                .reply(query.key_expr().clone(), pong.encode().to_vec())
                .wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh clock queryable: {e}"))
}

/// One ping of `peer`'s clock key: the pongs of run `run_id` go into `sync`.
pub fn ping_once(
    session: &zenoh::Session,
    key: &str,
    run_id: u64,
    sync: &mut ClockSync,
    state: &SharedClock,
) {
    let ping = ClockPing { t1: now_ns() };
    let replies = match session
        .get(key)
        .payload(ping.encode().to_vec())
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(PING_TIMEOUT)
        .wait()
    {
        Ok(r) => r,
        Err(_) => {
            let mut s = lock(state);
            s.pings += 1;
            s.unanswered += 1;
            return;
        }
    };
    let mut answered = false;
    let mut others = 0;
    while let Ok(reply) = replies.recv() {
        let t4 = now_ns();
        let Ok(sample) = reply.result() else { continue };
        let Some(pong) = ClockPong::decode(&sample.payload().to_bytes()) else {
            continue;
        };
        if pong.run_id != run_id {
            others += 1;
            continue;
        }
        if pong.t1 == ping.t1 {
            sync.add(pong.exchange(t4));
            answered = true;
        }
    }
    let mut s = lock(state);
    s.pings += 1;
    s.other_run_pongs += others;
    if !answered {
        s.unanswered += 1;
    }
    if let Some(e) = sync.estimate() {
        let o = e.offset_ns;
        s.offset_min_ns = Some(s.offset_min_ns.map_or(o, |m| m.min(o)));
        s.offset_max_ns = Some(s.offset_max_ns.map_or(o, |m| m.max(o)));
        s.uncertainty_max_ns = Some(
            s.uncertainty_max_ns
                .map_or(e.uncertainty_ns, |m| m.max(e.uncertainty_ns)),
        );
        s.estimate = Some(e);
    }
}

/// Pings until the stop: fast while the estimate settles, then every 100 ms.
pub fn ping_loop(
    session: zenoh::Session,
    key: String,
    run_id: u64,
    mut sync: ClockSync,
    state: SharedClock,
    stop: StopFlag,
) {
    while !stop.is_set() {
        ping_once(&session, &key, run_id, &mut sync, &state);
        let settled = lock(&state).pings >= FAST_EXCHANGES;
        std::thread::sleep(if settled { SLOW } else { FAST });
    }
}

/// A fresh filter of the window the bridge uses.
pub fn new_sync() -> ClockSync {
    ClockSync::new(WINDOW)
}

/// The other side's clock key.
pub fn peer_key(vehicle: &VehicleId, me: Role) -> String {
    clock_key(
        vehicle,
        match me {
            Role::Controller => Role::Plant,
            Role::Plant => Role::Controller,
        },
    )
}
