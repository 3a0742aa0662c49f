//! Measurement 4: one-way IPC latency across processes, per payload size, for five variants:
//!
//! | variant | subscriber | figure |
//! |---|---|---|
//! | `iox-next-cycle` | periodic loop (same period, half a period after the publisher) that drains `receive()` at each wake: the product's pattern | `read`: wake → payload in hand; `age`: publish → payload in hand |
//! | `iox-event` | blocks in a WaitSet on the event service of the same name; the publisher notifies after `send` | one-way: before `loan` → payload in hand |
//! | `iox-busy-poll` | spins on `receive()` — **SCHED_OTHER** (never spin under SCHED_FIFO) | one-way |
//! | `uds` | blocking `recv` on a Unix datagram socket | one-way: before `send` → after `recv` |
//! | `udp` | blocking `recv` on UDP loopback | one-way |
//!
//! The publisher is always a periodic loop (absolute `clock_nanosleep`), stamps CLOCK_MONOTONIC
//! just before it loans/sends, and times its own send (`send`). Both sides are separate
//! `quad-bench` processes; stamps are comparable because CLOCK_MONOTONIC is system-wide.
//! The first `warmup` messages are not counted; after that nothing is dropped.

pub mod iox;
pub mod payload;
pub mod sock;

use crate::proto::RtGrant;
use crate::stats::{new_hist, Buckets, Hist};
use rt_runtime::{RtConfig, RtError};
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use payload::Payload;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    IoxNextCycle,
    IoxEvent,
    IoxBusyPoll,
    Uds,
    Udp,
}

impl Variant {
    pub const ALL: [Variant; 5] = [
        Variant::IoxNextCycle,
        Variant::IoxEvent,
        Variant::IoxBusyPoll,
        Variant::Uds,
        Variant::Udp,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Variant::IoxNextCycle => "iox-next-cycle",
            Variant::IoxEvent => "iox-event",
            Variant::IoxBusyPoll => "iox-busy-poll",
            Variant::Uds => "uds",
            Variant::Udp => "udp",
        }
    }

    /// What the primary figure measures.
    pub fn metric(self) -> &'static str {
        match self {
            Variant::IoxNextCycle => "read (wake → payload)",
            _ => "one-way (send → payload)",
        }
    }

    /// The subscriber spins: it must run SCHED_OTHER, on its own CPU.
    pub fn busy_poll(self) -> bool {
        self == Variant::IoxBusyPoll
    }
}

/// Everything both roles of one measurement chunk need (passed as JSON on the command line).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct IpcParams {
    pub variant: Variant,
    pub payload: Payload,
    pub period_ns: u64,
    pub warmup: u64,
    pub count: u64,
    /// First publisher boundary (CLOCK_MONOTONIC ns), shared by both roles.
    pub start_ns: u64,
    /// SCHED_FIFO priority of this role (ignored, SCHED_OTHER, for a busy-poll subscriber).
    pub priority: Option<u8>,
    pub cpu: Option<usize>,
    /// iceoryx2 file prefix and root directory (an isolated domain per bench run).
    pub iox_prefix: String,
    pub iox_root: Option<String>,
    pub service: String,
    pub uds_path: Option<String>,
    /// UDP port of the subscriber (publisher side only).
    pub udp_port: Option<u16>,
}

impl IpcParams {
    pub fn total(&self) -> u64 {
        self.warmup + self.count
    }

    /// When the subscriber gives up waiting for the last message: twice the planned length
    /// plus 1 s (a stalled publisher skips boundaries and so takes longer than planned; the
    /// messages never sent count as lost).
    pub fn sub_deadline_ns(&self) -> u64 {
        self.start_ns
            .saturating_add((2 * self.total() + 2).saturating_mul(self.period_ns))
            .saturating_add(1_000_000_000)
    }

    pub fn validate(&self) -> Result<(), IpcError> {
        let bad = |what: String| Err(IpcError::Params(what));
        if !(rt_runtime::timer::MIN_PERIOD_NS..=1_000_000_000).contains(&self.period_ns) {
            return bad(format!(
                "period_ns = {}: allowed {}..=1000000000",
                self.period_ns,
                rt_runtime::timer::MIN_PERIOD_NS
            ));
        }
        if self.count == 0 || self.total() > 10_000_000 {
            return bad(format!(
                "count = {}, warmup = {}: allowed 1 <= count, count + warmup <= 10000000",
                self.count, self.warmup
            ));
        }
        if self.variant == Variant::Uds && self.uds_path.is_none() {
            return bad("variant uds needs uds_path".into());
        }
        Ok(())
    }
}

#[derive(Debug, Error)]
pub enum IpcError {
    #[error("bad parameters: {0}")]
    Params(String),
    #[error("iceoryx2 {what}: {detail}")]
    Iox { what: &'static str, detail: String },
    // The cause is in the message, so not a `source` (a chain printer would repeat it).
    #[error("{what}: {cause}")]
    Io { what: String, cause: std::io::Error },
    #[error(transparent)]
    Rt(#[from] RtError),
}

pub(crate) fn iox_err(what: &'static str, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Iox {
        what,
        detail: format!("{e:?}"),
    }
}

pub(crate) fn io_err(what: impl Into<String>, cause: std::io::Error) -> IpcError {
    IpcError::Io {
        what: what.into(),
        cause,
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubOutcome {
    pub rt: RtGrant,
    /// The variant's primary figure (see [`Variant::metric`]).
    pub primary: Buckets,
    /// Publish → payload in hand (next-cycle only; the primary figure of the others).
    pub age: Option<Buckets>,
    pub expected: u64,
    pub received: u64,
    pub lost: u64,
    pub out_of_order: u64,
    /// Next-cycle only: wakes that found nothing new / more than one sample.
    pub empty_cycles: u64,
    pub multi_cycles: u64,
    pub timed_out: bool,
    pub notes: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PubOutcome {
    pub rt: RtGrant,
    /// Stamp → send returned (loan + write + send [+ notify] for iceoryx2).
    pub send: Buckets,
    pub sent: u64,
    /// iceoryx2 sends that reached no subscriber.
    pub undelivered: u64,
    pub skipped_periods: u64,
}

/// Per-sample accounting shared by every subscriber loop. Allocation-free after `new`.
pub(crate) struct Tally {
    warmup: u64,
    expected: u64,
    last_seq: Option<u64>,
    pub primary: Hist,
    pub age: Hist,
    pub received: u64,
    pub out_of_order: u64,
}

impl Tally {
    pub fn new(p: &IpcParams) -> Self {
        Self {
            warmup: p.warmup,
            expected: p.count,
            last_seq: None,
            primary: new_hist(),
            age: new_hist(),
            received: 0,
            out_of_order: 0,
        }
    }

    /// One sample: its seq, its publish stamp, when it was in hand, and (next-cycle) when the
    /// subscriber woke.
    pub fn observe(&mut self, seq: u64, t0: u64, t1: u64, woke: Option<u64>) {
        if let Some(last) = self.last_seq {
            if seq <= last {
                self.out_of_order += 1;
                return;
            }
        }
        self.last_seq = Some(seq);
        if seq < self.warmup {
            return;
        }
        self.received += 1;
        let age = t1.saturating_sub(t0).max(1);
        match woke {
            Some(w) => {
                self.primary.saturating_record(t1.saturating_sub(w).max(1));
                self.age.saturating_record(age);
            }
            None => self.primary.saturating_record(age),
        }
    }

    /// The last message has been seen.
    pub fn done(&self) -> bool {
        self.last_seq
            .is_some_and(|s| s + 1 >= self.warmup + self.expected)
    }

    pub fn outcome(self, rt: RtGrant, with_age: bool, timed_out: bool) -> SubOutcome {
        SubOutcome {
            rt,
            primary: Buckets::of(&self.primary),
            age: with_age.then(|| Buckets::of(&self.age)),
            expected: self.expected,
            received: self.received,
            lost: self.expected.saturating_sub(self.received),
            out_of_order: self.out_of_order,
            empty_cycles: 0,
            multi_cycles: 0,
            timed_out,
            notes: Vec::new(),
        }
    }
}

/// Nice value of the SCHED_OTHER (busy-poll) roles: the most CPU share CFS gives without
/// real-time scheduling, so a spinning subscriber is not time-sliced with every build job.
pub const BUSY_POLL_NICE: i32 = -20;

/// The RT set-up of a role. A busy-poll subscriber is forced to SCHED_OTHER; the roles meant
/// to run SCHED_OTHER (busy-poll) ask for [`BUSY_POLL_NICE`].
pub(crate) fn apply_rt(p: &IpcParams, spinning: bool) -> Result<RtGrant, IpcError> {
    let cfg = match (p.priority, spinning) {
        (Some(prio), false) => RtConfig::realtime(prio, p.cpu),
        _ => RtConfig {
            cpu: p.cpu,
            lock_memory: true,
            ..RtConfig::default()
        },
    };
    let mut g = RtGrant::from(&rt_runtime::apply(&cfg)?);
    if spinning || p.priority.is_none() {
        // SAFETY: setpriority/getpriority take plain values; who = 0 is the calling thread.
        unsafe {
            if libc::setpriority(libc::PRIO_PROCESS, 0, BUSY_POLL_NICE) != 0 {
                g.warnings.push(format!(
                    "nice {BUSY_POLL_NICE}: {}",
                    std::io::Error::last_os_error()
                ));
            }
            g.nice = Some(libc::getpriority(libc::PRIO_PROCESS, 0));
        }
    }
    Ok(g)
}

/// Runs the subscriber role; `ready` is called once set up, with a detail for the parent
/// (the UDP port).
pub fn run_subscriber(p: &IpcParams, ready: &mut dyn FnMut(&str)) -> Result<SubOutcome, IpcError> {
    p.validate()?;
    match p.variant {
        Variant::Uds | Variant::Udp => sock::run_subscriber(p, ready),
        _ => iox::run_subscriber(p, ready),
    }
}

/// Runs the publisher role; `linger` is called after the last send, before the ports close
/// (so the subscriber can still read the last sample).
pub fn run_publisher(p: &IpcParams, linger: &mut dyn FnMut()) -> Result<PubOutcome, IpcError> {
    p.validate()?;
    match p.variant {
        Variant::Uds | Variant::Udp => sock::run_publisher(p, linger),
        _ => iox::run_publisher(p, linger),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn params(variant: Variant, payload: Payload) -> IpcParams {
        IpcParams {
            variant,
            payload,
            period_ns: 1_000_000,
            warmup: 2,
            count: 5,
            start_ns: 1_000,
            priority: None,
            cpu: None,
            iox_prefix: "qbtest_".into(),
            iox_root: None,
            service: "qbtest/x".into(),
            uds_path: None,
            udp_port: None,
        }
    }

    #[test]
    fn tally_counts_warmup_order_and_loss() {
        let p = params(Variant::IoxEvent, Payload::Imu);
        let mut t = Tally::new(&p);
        t.observe(0, 10, 20, None);
        t.observe(1, 10, 20, None);
        t.observe(2, 100, 150, None);
        t.observe(2, 100, 150, None);
        t.observe(4, 100, 170, None);
        assert!(!t.done());
        t.observe(6, 100, 101, None);
        assert!(t.done());
        assert_eq!(t.received, 3);
        assert_eq!(t.out_of_order, 1);
        let o = t.outcome(RtGrant::default(), false, false);
        assert_eq!(o.lost, 2);
        assert_eq!(o.primary.to_hist().len(), 3);
        assert!(o.age.is_none());
    }

    #[test]
    fn next_cycle_records_read_and_age() {
        let p = params(Variant::IoxNextCycle, Payload::Imu);
        let mut t = Tally::new(&p);
        t.observe(3, 1_000, 600_000, Some(599_000));
        let o = t.outcome(RtGrant::default(), true, false);
        let read = o.primary.to_hist();
        assert_eq!(read.max(), 1_000);
        assert!(o.age.expect("age").to_hist().max() >= 599_000);
    }

    #[test]
    fn params_are_validated() {
        let mut p = params(Variant::Uds, Payload::Imu);
        assert!(p.validate().is_err(), "uds without a path");
        p.uds_path = Some("/tmp/x".into());
        assert!(p.validate().is_ok());
        p.period_ns = 10;
        assert!(p.validate().is_err());
        let json =
            serde_json::to_string(&params(Variant::IoxBusyPoll, Payload::Blob4k)).expect("json");
        assert!(json.contains("\"iox-busy-poll\""), "{json}");
        let back: IpcParams = serde_json::from_str(&json).expect("parse");
        assert_eq!(back.payload, Payload::Blob4k);
    }
}
