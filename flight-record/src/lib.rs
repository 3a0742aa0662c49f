//! Flight records: every message of a run in one MCAP file that Foxglove and PlotJuggler open
//! without configuration (JSON messages, a JSON schema per channel), each message also carrying
//! its exact bytes (`raw`, base64) so a replay feeds the controller the same bits.
//!
//! The writer runs on its own thread behind a bounded queue: a slow or full disk degrades the
//! record (messages dropped and counted), never the process that records.

pub mod encode;
pub mod read;
pub mod writer;

pub use encode::{json_schema, message_from_raw, message_json, raw_of};
pub use read::{decode, topic_of, ReadError, ReadSummary, RecordFile};
pub use writer::{ChannelSpec, ChannelStats, FlightRecord, RecordError, RecordStats};
