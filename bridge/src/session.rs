//! How the two sides of a split run agree on one run. The plant side hosts it: it has the
//! scenario, picks the run id, and answers a query on `quad/<vehicle>/session` with a
//! [`SessionOffer`]; the controller side joins by asking, learns the run id, the scenario and
//! the controller's configuration, and the start instant t0, which it maps onto its own clock
//! with the measured offset. t0 is fixed at the first join (every later ask, a restarted
//! bridge's, gets the same), far enough ahead for the controller to set up.
//!
//! Clock exchanges ride on `quad/<vehicle>/clock/<side>`: a [`ClockPing`] carries t1, the
//! [`ClockPong`] t2 and t3 and the answering run's id (a bridge of another run on the same key
//! answers too, and is told apart). The stamps are on the hosts' clocks; the pong also carries
//! the answering side's run-clock offset D (`rt_runtime::clock`: its run clock is its host
//! clock − D), so the asker knows the offset between the two *run* clocks, which the relayed
//! stamps are on.

use serde::{Deserialize, Serialize};

/// What the hosting side tells a joining one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionOffer {
    pub run_id: u64,
    pub vehicle: String,
    /// The effective scenario (TOML), `[realtime]` resolved on the hosting side.
    pub scenario_toml: String,
    /// The controller's configuration (JSON of `ControllerTaskConfig`).
    pub controller_json: String,
    /// The control law's name.
    pub controller_kind: String,
    /// t0 on the hosting side's clock (ns); 0 until the first join fixes it.
    pub start_ns: u64,
}

/// What the joining side's bridge writes for its supervisor: the offer with t0 on this host's
/// clock, and the offset it was mapped with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Joined {
    pub offer: SessionOffer,
    /// t0 on this host's clock (ns).
    pub start_ns_local: u64,
    /// Peer − local (ns) and its bound, when t0 was mapped.
    pub offset_ns: f64,
    pub uncertainty_ns: f64,
}

/// File names in `<run-dir>/proc/`.
pub const OFFER_FILE: &str = "session.offer.json";
pub const JOINED_FILE: &str = "session.joined.json";

/// Where a session is asked for.
pub fn session_key(vehicle: &crate::key::VehicleId) -> String {
    format!("quad/{}/session", vehicle.as_str())
}

/// Where a side answers clock pings.
pub fn clock_key(vehicle: &crate::key::VehicleId, side: crate::role::Role) -> String {
    format!("quad/{}/clock/{}", vehicle.as_str(), side.name())
}

/// A clock ping: the asker's t1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockPing {
    pub t1: u64,
}

/// A clock pong: t1 echoed, the answer's receipt t2 and reply t3 (host clock), the answering
/// run, the answering side's run-clock offset D at t3 (ns), and the offset (asker's run clock
/// − answerer's, ns) the answering side maps the asker's stamps with when that is fixed (the
/// joining side maps with its join's): the plant side holds its run clock there.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockPong {
    pub run_id: u64,
    pub t1: u64,
    pub t2: u64,
    pub t3: u64,
    pub run_offset_ns: i64,
    pub maps_with_ns: Option<i64>,
}

const PING_MAGIC: u32 = 0x5143_4b31; // "QCK1"
const PONG_MAGIC: u32 = 0x5143_4b34; // "QCK4"

/// `maps_with_ns` on the wire when the answering side maps with a live estimate.
const NOT_FIXED: i64 = i64::MIN;

fn word(b: &[u8], i: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(i..i + 8)?.try_into().ok()?))
}

impl ClockPing {
    pub fn encode(&self) -> [u8; 12] {
        let mut b = [0u8; 12];
        b[..4].copy_from_slice(&PING_MAGIC.to_le_bytes());
        b[4..].copy_from_slice(&self.t1.to_le_bytes());
        b
    }

    pub fn decode(b: &[u8]) -> Option<Self> {
        (b.len() == 12 && b[..4] == PING_MAGIC.to_le_bytes()).then_some(())?;
        Some(Self { t1: word(b, 4)? })
    }
}

impl ClockPong {
    pub fn encode(&self) -> [u8; 52] {
        let mut b = [0u8; 52];
        b[..4].copy_from_slice(&PONG_MAGIC.to_le_bytes());
        let d = self.run_offset_ns as u64;
        let m = self.maps_with_ns.unwrap_or(NOT_FIXED) as u64;
        for (i, v) in [self.run_id, self.t1, self.t2, self.t3, d, m]
            .iter()
            .enumerate()
        {
            b[4 + 8 * i..12 + 8 * i].copy_from_slice(&v.to_le_bytes());
        }
        b
    }

    pub fn decode(b: &[u8]) -> Option<Self> {
        (b.len() == 52 && b[..4] == PONG_MAGIC.to_le_bytes()).then_some(())?;
        Some(Self {
            run_id: word(b, 4)?,
            t1: word(b, 12)?,
            t2: word(b, 20)?,
            t3: word(b, 28)?,
            run_offset_ns: word(b, 36)? as i64,
            maps_with_ns: Some(word(b, 44)? as i64).filter(|&m| m != NOT_FIXED),
        })
    }

    /// The exchange it completes, received at local `t4`.
    pub fn exchange(&self, t4: u64) -> crate::clock_sync::Exchange {
        crate::clock_sync::Exchange {
            t1: self.t1,
            t2: self.t2,
            t3: self.t3,
            t4,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pings_and_pongs_round_trip_and_anything_else_is_refused() {
        let p = ClockPing { t1: 123_456_789 };
        assert_eq!(ClockPing::decode(&p.encode()), Some(p));
        let q = ClockPong {
            run_id: 0xdead_beef,
            t1: 1,
            t2: 2,
            t3: u64::MAX,
            run_offset_ns: -1_234_567,
            maps_with_ns: Some(-26_880),
        };
        assert_eq!(ClockPong::decode(&q.encode()), Some(q));
        let live = ClockPong {
            maps_with_ns: None,
            ..q
        };
        assert_eq!(ClockPong::decode(&live.encode()), Some(live));
        assert_eq!(ClockPong::decode(&p.encode()), None, "a ping is no pong");
        assert_eq!(ClockPing::decode(&q.encode()), None);
        assert_eq!(ClockPong::decode(&q.encode()[..51]), None, "short");
        let mut bad = q.encode();
        bad[0] ^= 1;
        assert_eq!(ClockPong::decode(&bad), None, "magic");
        let e = q.exchange(9);
        assert_eq!((e.t1, e.t2, e.t3, e.t4), (1, 2, u64::MAX, 9));
    }

    #[test]
    fn keys_name_the_vehicle_and_the_side() {
        let v = crate::key::VehicleId::new("v3").expect("id");
        assert_eq!(session_key(&v), "quad/v3/session");
        assert_eq!(
            clock_key(&v, crate::role::Role::Controller),
            "quad/v3/clock/controller"
        );
    }

    #[test]
    fn an_offer_survives_json() {
        let o = SessionOffer {
            run_id: u64::MAX,
            vehicle: "v0".into(),
            scenario_toml: "name = \"x\"\n".into(),
            controller_json: "{}".into(),
            controller_kind: "adrc".into(),
            start_ns: 42,
        };
        let j = Joined {
            offer: o.clone(),
            start_ns_local: 40,
            offset_ns: 2.0,
            uncertainty_ns: 1.0,
        };
        let back: Joined =
            serde_json::from_str(&serde_json::to_string(&j).expect("json")).expect("back");
        assert_eq!(back, j);
    }
}
