//! The header every message starts with, and the trait tying a message type to its topic.

use crate::invalid::InvalidReason;
use crate::names::Topic;
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::*;
use serde::Serialize;

/// Identity and timing of one message. All times are CLOCK_MONOTONIC ns, the one clock of a
/// run, so ages and latencies are differences across processes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::Header")]
pub struct Header {
    /// Identifies the run: a message from another (stale) run is rejected.
    pub run_id: u64,
    /// Per-publisher sequence number from 0; gaps show overwritten or lost samples.
    pub seq: u64,
    /// When the content was true: sampling instant of a sensor, cycle start of a command.
    pub stamp_ns: u64,
    /// When it was sent; later than `stamp_ns` by the emulated or real latency.
    pub publish_ns: u64,
}

impl Header {
    pub fn new(run_id: u64, seq: u64, stamp_ns: u64, publish_ns: u64) -> Self {
        Self {
            run_id,
            seq,
            stamp_ns,
            publish_ns,
        }
    }

    pub fn validate(&self, expected_run_id: u64) -> Result<(), InvalidReason> {
        if self.run_id != expected_run_id {
            return Err(InvalidReason::WrongRunId {
                got: self.run_id,
                expected: expected_run_id,
            });
        }
        if self.stamp_ns == 0 {
            return Err(InvalidReason::Unstamped);
        }
        Ok(())
    }
}

/// The first message stamped after `stamp_ns` in a stamp-ordered run of them, else the
/// newest: what a restarted controller checks its checkpoint against (the topic's history
/// holds the restart gap, oldest first).
pub fn first_stamped_after<M: Message>(messages: &[M], stamp_ns: u64) -> Option<M> {
    messages
        .iter()
        .find(|m| m.header().stamp_ns > stamp_ns)
        .or(messages.last())
        .copied()
}

/// A message type of the stack: its topic, header access and payload checks.
pub trait Message: core::fmt::Debug + Copy + ZeroCopySend + 'static {
    const TOPIC: Topic;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
    /// Finiteness, ranges and enum values of the payload (not the header).
    fn validate_payload(&self) -> Result<(), InvalidReason>;

    /// Everything a receiver checks before use. Allocation-free (the reason is `Copy`).
    fn validate(&self, expected_run_id: u64) -> Result<(), InvalidReason> {
        self.header().validate(expected_run_id)?;
        self.validate_payload()
    }
}
