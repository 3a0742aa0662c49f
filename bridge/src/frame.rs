//! One relayed message on the wire: a fixed header, then the message's own `repr(C)` bytes
//! (`msgs::wire`). The receiving bridge checks the layout version, the run id, the topic, the
//! length and the message's own validation before anything reaches a local subscriber; a
//! refusal names its reason and the bridge counts it by reason ([`Refusals`]).

use bytemuck::{Pod, Zeroable};
use msgs::{InvalidReason, Message, Topic};
use serde::Serialize;

/// "QBR1" little-endian: a bridge frame of this format.
pub const MAGIC: u32 = u32::from_le_bytes(*b"QBR1");
pub const HEADER_BYTES: usize = std::mem::size_of::<FrameHeader>();

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable)]
pub struct FrameHeader {
    pub magic: u32,
    /// `msgs::wire::LAYOUT_VERSION` of the sender's build.
    pub layout_version: u32,
    pub run_id: u64,
    /// The sending bridge's count of frames on this topic (gaps = frames lost on the link).
    pub relay_seq: u64,
    /// The sending bridge's CLOCK_MONOTONIC when it relayed the message (ns): with the clock
    /// offset, the link's one-way delay.
    pub relay_ns: u64,
    pub payload_len: u32,
    /// Index of the topic in `msgs::Topic::ALL`.
    pub topic: u8,
    pub reserved: [u8; 3],
}

/// Why a frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("{got} bytes: shorter than the {HEADER_BYTES}-byte frame header")]
    TooShort { got: usize },
    #[error("magic {got:#010x}: not a bridge frame (expected {MAGIC:#010x})")]
    Magic { got: u32 },
    #[error("message layout version {got}: this build reads {want} (build both hosts from the same source)")]
    Layout { got: u32, want: u32 },
    #[error("run id {got:#x}: this run is {want:#x}")]
    RunId { got: u64, want: u64 },
    #[error("topic {got}: expected {want} (index {want_index})")]
    Topic {
        got: u8,
        want: &'static str,
        want_index: u8,
    },
    #[error("{got} payload bytes: a {topic} message is {want}")]
    Length {
        got: usize,
        want: usize,
        topic: &'static str,
    },
    #[error("{topic} message refused: {reason}")]
    Invalid {
        topic: &'static str,
        reason: InvalidReason,
    },
}

/// Refused frames by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Refusals {
    pub too_short: u64,
    pub magic: u64,
    pub layout: u64,
    pub run_id: u64,
    pub topic: u64,
    pub length: u64,
    pub invalid: u64,
}

impl Refusals {
    pub fn count(&mut self, e: &FrameError) {
        let c = match e {
            FrameError::TooShort { .. } => &mut self.too_short,
            FrameError::Magic { .. } => &mut self.magic,
            FrameError::Layout { .. } => &mut self.layout,
            FrameError::RunId { .. } => &mut self.run_id,
            FrameError::Topic { .. } => &mut self.topic,
            FrameError::Length { .. } => &mut self.length,
            FrameError::Invalid { .. } => &mut self.invalid,
        };
        *c += 1;
    }

    pub fn add(&mut self, o: &Refusals) {
        self.too_short += o.too_short;
        self.magic += o.magic;
        self.layout += o.layout;
        self.run_id += o.run_id;
        self.topic += o.topic;
        self.length += o.length;
        self.invalid += o.invalid;
    }

    pub fn total(&self) -> u64 {
        self.too_short
            + self.magic
            + self.layout
            + self.run_id
            + self.topic
            + self.length
            + self.invalid
    }
}

/// Index of `topic` in `Topic::ALL` (the frame's topic byte).
pub fn topic_index(topic: Topic) -> u8 {
    Topic::ALL.iter().position(|t| *t == topic).unwrap_or(0) as u8
}

/// Appends the frame of `m` to `out` (cleared first; no allocation once `out` has grown).
pub fn encode<M: Message + Pod>(
    m: &M,
    run_id: u64,
    relay_seq: u64,
    relay_ns: u64,
    out: &mut Vec<u8>,
) {
    let payload = msgs::wire::bytes_of(m);
    let h = FrameHeader {
        magic: MAGIC,
        layout_version: msgs::wire::LAYOUT_VERSION,
        run_id,
        relay_seq,
        relay_ns,
        payload_len: payload.len() as u32,
        topic: topic_index(M::TOPIC),
        reserved: [0; 3],
    };
    out.clear();
    out.extend_from_slice(bytemuck::bytes_of(&h));
    out.extend_from_slice(payload);
}

/// The header of a frame, checked for format, layout and run (not yet for a topic).
pub fn header(bytes: &[u8], run_id: u64) -> Result<FrameHeader, FrameError> {
    let h: FrameHeader = bytes
        .get(..HEADER_BYTES)
        .map(bytemuck::pod_read_unaligned)
        .ok_or(FrameError::TooShort { got: bytes.len() })?;
    if h.magic != MAGIC {
        return Err(FrameError::Magic { got: h.magic });
    }
    if h.layout_version != msgs::wire::LAYOUT_VERSION {
        return Err(FrameError::Layout {
            got: h.layout_version,
            want: msgs::wire::LAYOUT_VERSION,
        });
    }
    if h.run_id != run_id {
        return Err(FrameError::RunId {
            got: h.run_id,
            want: run_id,
        });
    }
    Ok(h)
}

/// The topic a checked header names.
pub fn topic_of(h: &FrameHeader) -> Option<Topic> {
    Topic::ALL.get(h.topic as usize).copied()
}

/// The `publish_ns` of the message a frame carries (every message starts with its
/// [`msgs::Header`]: run id, sequence, stamp, publish), without decoding the rest; None for a
/// frame too short to hold it.
pub fn message_publish_ns(bytes: &[u8]) -> Option<u64> {
    let at = HEADER_BYTES + 3 * 8;
    let b: [u8; 8] = bytes.get(at..at + 8)?.try_into().ok()?;
    Some(u64::from_ne_bytes(b))
}

/// The message of a frame of topic `M::TOPIC`, every check passed: format, layout, run, topic,
/// length, and the message's own validation against `run_id`.
pub fn decode<M: Message + Pod>(bytes: &[u8], run_id: u64) -> Result<(FrameHeader, M), FrameError> {
    let h = header(bytes, run_id)?;
    let want_index = topic_index(M::TOPIC);
    if h.topic != want_index {
        return Err(FrameError::Topic {
            got: h.topic,
            want: M::TOPIC.suffix(),
            want_index,
        });
    }
    let payload = &bytes[HEADER_BYTES..];
    let want = std::mem::size_of::<M>();
    if payload.len() != want || h.payload_len as usize != want {
        return Err(FrameError::Length {
            got: payload.len(),
            want,
            topic: M::TOPIC.suffix(),
        });
    }
    let m: M = msgs::wire::from_bytes(payload).map_err(|_| FrameError::Length {
        got: payload.len(),
        want,
        topic: M::TOPIC.suffix(),
    })?;
    m.validate(run_id).map_err(|reason| FrameError::Invalid {
        topic: M::TOPIC.suffix(),
        reason,
    })?;
    Ok((h, m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::{Header, ImuSample, MotorCommand};

    const RUN: u64 = 0xfeed;

    fn imu() -> ImuSample {
        ImuSample {
            header: Header::new(RUN, 5, 1_000, 1_100),
            gyro: [0.1, -0.2, 0.3],
            accel: [0.0, 0.0, -9.81],
            mag: [0.5, 0.0, 0.866],
        }
    }

    #[test]
    fn a_message_crosses_bit_for_bit() {
        let mut buf = Vec::new();
        encode(&imu(), RUN, 42, 7_000, &mut buf);
        assert_eq!(buf.len(), HEADER_BYTES + std::mem::size_of::<ImuSample>());
        let (h, back) = decode::<ImuSample>(&buf, RUN).expect("decodes");
        assert_eq!((h.relay_seq, h.relay_ns), (42, 7_000));
        assert_eq!(topic_of(&h), Some(msgs::Topic::Imu));
        assert_eq!(bytemuck::bytes_of(&back), bytemuck::bytes_of(&imu()));
        // Unaligned bytes decode too (a network buffer has no alignment).
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&buf);
        assert!(decode::<ImuSample>(&shifted[1..], RUN).is_ok());
    }

    #[test]
    fn the_carried_messages_publish_stamp_is_read_without_decoding() {
        let mut buf = Vec::new();
        let m = imu();
        encode(&m, RUN, 1, 2, &mut buf);
        assert_eq!(message_publish_ns(&buf), Some(m.header.publish_ns));
        assert_eq!(message_publish_ns(&buf[..HEADER_BYTES + 20]), None);
    }

    #[test]
    fn every_mismatch_is_refused_with_its_reason_and_counted() {
        let mut good = Vec::new();
        encode(&imu(), RUN, 0, 0, &mut good);
        let mut refusals = Refusals::default();
        let mut check = |bytes: &[u8], run: u64, what: &str| {
            let e = decode::<ImuSample>(bytes, run).expect_err(what);
            refusals.count(&e);
            e
        };
        assert!(matches!(
            check(&good[..10], RUN, "short"),
            FrameError::TooShort { got: 10 }
        ));
        let mut bad = good.clone();
        bad[0] ^= 1;
        assert!(matches!(
            check(&bad, RUN, "magic"),
            FrameError::Magic { .. }
        ));
        let mut bad = good.clone();
        bad[4] = bad[4].wrapping_add(1);
        let e = check(&bad, RUN, "layout");
        assert!(e.to_string().contains("same source"), "{e}");
        let e = check(&good, RUN + 1, "run");
        assert_eq!(
            e,
            FrameError::RunId {
                got: RUN,
                want: RUN + 1
            }
        );
        let mut motor = Vec::new();
        encode(&MotorCommand::default(), RUN, 0, 0, &mut motor);
        assert!(matches!(
            check(&motor, RUN, "topic"),
            FrameError::Topic { want: "imu", .. }
        ));
        assert!(matches!(
            check(&good[..good.len() - 1], RUN, "length"),
            FrameError::Length { .. }
        ));
        let mut nan = imu();
        nan.gyro[0] = f64::NAN;
        let mut bad = Vec::new();
        encode(&nan, RUN, 0, 0, &mut bad);
        assert!(matches!(
            check(&bad, RUN, "invalid"),
            FrameError::Invalid { .. }
        ));
        assert_eq!(refusals.total(), 7);
        assert_eq!(
            [
                refusals.too_short,
                refusals.magic,
                refusals.layout,
                refusals.run_id
            ],
            [1, 1, 1, 1]
        );
        assert_eq!(
            [refusals.topic, refusals.length, refusals.invalid],
            [1, 1, 1]
        );
    }
}
