//! The clock offset to the other side, measured while the run goes: this side answers pings on
//! `quad/<vehicle>/clock/<its side>` and pings the other side's key on its own thread, feeding
//! the exchanges of this run's peer (a bridge of another run on the same key answers too; its
//! pongs are counted and ignored) to a [`ClockSync`]. The newest estimate is shared with the
//! incoming side, which maps every relayed stamp onto this host's clock with it.
//!
//! The exchanges are on the host clocks; relayed stamps are on the run clocks (host − D,
//! `rt_runtime::clock`), so the offset stamps are mapped with is the host offset plus this
//! side's D minus the peer's (each pong carries its D). On the plant side the pinger also
//! steers this host's D ([`ClockDiscipline`]) so that its run clock keeps the controller's rate.

use anyhow::Result;
use bridge::clock_discipline::{ClockDiscipline, DisciplineConfig, DisciplineStatus};
use bridge::clock_sync::{ClockSync, OffsetEstimate};
use bridge::key::VehicleId;
use bridge::role::Role;
use bridge::session::{clock_key, ClockPing, ClockPong};
use rt_runtime::clock::{host_now_ns, run_offset, set_run_offset};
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
    /// The peer's run-clock offset D, from its newest pong (ns).
    pub peer_run_offset_ns: i64,
    /// The offset (this run clock − the peer's, ns) the peer maps this side's stamps with,
    /// when it is fixed (the controller side's join), from its newest pong.
    pub peer_maps_with_ns: Option<i64>,
    /// The plant side steering its run clock onto the controller's rate (None: not steered,
    /// the controller side, `--free-run-clock`, or no estimate yet).
    pub discipline: Option<DisciplineStatus>,
}

impl ClockState {
    /// The offset between the two run clocks now (peer − this side, ns): what relayed stamps
    /// are mapped with. None until the first estimate.
    pub fn run_offset_now(&self) -> Option<f64> {
        let h = host_now_ns();
        self.estimate
            .map(|e| e.offset_at(h) + run_offset().at(h) as f64 - self.peer_run_offset_ns as f64)
    }
}

pub type SharedClock = Arc<Mutex<ClockState>>;

pub fn lock(c: &SharedClock) -> std::sync::MutexGuard<'_, ClockState> {
    c.lock().unwrap_or_else(|e| e.into_inner())
}

/// Answers the other side's pings for run `run_id` (its stamps on this host's clock), saying
/// which offset this side maps the other's stamps with when it is fixed (`maps_with_ns`).
pub fn serve(
    session: &zenoh::Session,
    vehicle: &VehicleId,
    me: Role,
    run_id: u64,
    maps_with_ns: Option<i64>,
) -> Result<zenoh::query::Queryable<()>> {
    session
        .declare_queryable(clock_key(vehicle, me))
        .callback(move |query| {
            let t2 = host_now_ns();
            let Some(ping) = query
                .payload()
                .and_then(|p| ClockPing::decode(&p.to_bytes()))
            else {
                return;
            };
            let t3 = host_now_ns();
            let pong = ClockPong {
                run_id,
                t1: ping.t1,
                t2,
                t3,
                run_offset_ns: run_offset().at(t3),
                maps_with_ns,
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
    let ping = ClockPing { t1: host_now_ns() };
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
    let mut peer_d = None;
    let mut peer_maps = None;
    while let Ok(reply) = replies.recv() {
        let t4 = host_now_ns();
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
            peer_d = Some(pong.run_offset_ns);
            peer_maps = Some(pong.maps_with_ns);
        }
    }
    let mut s = lock(state);
    s.pings += 1;
    s.other_run_pongs += others;
    if let Some(d) = peer_d {
        s.peer_run_offset_ns = d;
    }
    if let Some(m) = peer_maps {
        s.peer_maps_with_ns = m;
    }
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

/// Where the steered line is kept for a restarted bridge: `<run-dir>/proc/run_clock.json`.
const LINE_FILE: &str = "run_clock.json";
/// How often the line is written there (host ns).
const LINE_SAVE_EVERY_NS: u64 = 1_000_000_000;

#[derive(Debug, Serialize, serde::Deserialize)]
struct SavedLine {
    run_id: u64,
    #[serde(flatten)]
    line: msgs::RunOffset,
}

/// Steers this host's run clock after an exchange (plant side): starts once the estimate has
/// settled, from the line in force, then follows the host offset. A restarted bridge continues
/// its predecessor's line (saved in the run directory once a second): the processes on this
/// host run on it, and starting over at D = 0 would step their clock.
pub struct RunClockSteering {
    discipline: Option<ClockDiscipline>,
    cfg: DisciplineConfig,
    path: std::path::PathBuf,
    run_id: u64,
    saved_at: u64,
}

impl RunClockSteering {
    pub fn new(run_dir: &std::path::Path, run_id: u64) -> Self {
        let path = run_dir.join("proc").join(LINE_FILE);
        let saved = std::fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<SavedLine>(&b).ok())
            .filter(|l| l.run_id == run_id);
        if let Some(SavedLine { line, .. }) = saved {
            set_run_offset(line);
            eprintln!(
                "quad-bridge: continuing the run clock's line of the bridge before (D {:.1} µs, {:.2} ppm)",
                line.at(host_now_ns()) as f64 * 1e-3,
                line.rate_ppb as f64 * 1e-3
            );
        }
        Self {
            discipline: None,
            cfg: DisciplineConfig::default(),
            path,
            run_id,
            saved_at: 0,
        }
    }

    fn save(&mut self, line: msgs::RunOffset, h: u64) {
        if h.saturating_sub(self.saved_at) < LINE_SAVE_EVERY_NS {
            return;
        }
        self.saved_at = h;
        let l = SavedLine {
            run_id: self.run_id,
            line,
        };
        if let Err(e) = rt_runtime::process::write_json(&self.path, &l) {
            eprintln!("quad-bridge: {}: {e}", self.path.display());
        }
    }

    pub fn step(&mut self, state: &SharedClock) {
        let h = host_now_ns();
        let mut s = lock(state);
        let Some(e) = s.estimate else { return };
        // The target: the run clocks' offset (host offset + D − D_peer) held at its reference.
        let peer = s.peer_run_offset_ns as f64;
        let theta = e.offset_at(h) - peer;
        let d = match &mut self.discipline {
            None => {
                // As settled as the estimate a join maps t0 with, so the reference is not a
                // first, congested exchange.
                if e.exchanges < crate::join::JOIN_EXCHANGES as u64
                    || e.uncertainty_ns > crate::join::JOIN_MAX_UNCERTAINTY_NS
                {
                    return;
                }
                self.discipline
                    .insert(ClockDiscipline::resume(self.cfg, h, theta, run_offset()))
            }
            Some(d) => d,
        };
        // Once the controller side has joined, hold the offset it maps this side's stamps
        // with (its join's; peer − this on its side, so this side's reference is its
        // negative). The steering's own start is a few seconds off the join's, and at 100 ppm
        // that left the plant's samples ±0.3 ms off the controller's boundaries.
        if let Some(m) = s.peer_maps_with_ns {
            d.retarget(-(m as f64));
        }
        let line = d.update(h, theta);
        set_run_offset(line);
        s.discipline = Some(d.status());
        drop(s);
        self.save(line, h);
    }
}

/// Pings until the stop: fast while the estimate settles, then every 100 ms. With `steer`
/// (plant side) each exchange also steers the run clock.
pub fn ping_loop(
    session: zenoh::Session,
    key: String,
    run_id: u64,
    mut sync: ClockSync,
    state: SharedClock,
    stop: StopFlag,
    mut steer: Option<RunClockSteering>,
) {
    while !stop.is_set() {
        ping_once(&session, &key, run_id, &mut sync, &state);
        if let Some(st) = &mut steer {
            st.step(&state);
        }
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
