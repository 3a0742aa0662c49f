//! Reading a flight record back: every message of a channel as the `msgs` type it was, from
//! its exact bytes (`raw`). A record cut short (a killed recorder, a full disk) reads up to the
//! cut; the cut is reported, not an error.

use crate::encode::message_from_raw;
use bytemuck::Pod;
use msgs::Message;
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {detail}")]
    Open { path: String, detail: String },
    #[error("{path}: not an MCAP file ({detail})")]
    NotMcap { path: String, detail: String },
    #[error("{path}: message {index} on {topic}: {detail}")]
    Message {
        path: String,
        index: u64,
        topic: String,
        detail: String,
    },
}

/// A record's bytes, read once.
pub struct RecordFile {
    path: String,
    bytes: Vec<u8>,
}

/// What a pass over a record found besides its messages.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReadSummary {
    pub messages: u64,
    /// Where the record stopped being readable, when it does before its end (a cut record).
    pub cut: Option<String>,
}

#[derive(Deserialize)]
struct RawOnly<'a> {
    #[serde(borrow)]
    raw: std::borrow::Cow<'a, str>,
}

impl RecordFile {
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let bytes = std::fs::read(path).map_err(|e| ReadError::Open {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        Ok(Self {
            path: path.display().to_string(),
            bytes,
        })
    }

    /// Calls `each(topic, json)` for every message in record order (the recorder's arrival
    /// order).
    pub fn for_each(
        &self,
        mut each: impl FnMut(&str, &[u8]) -> Result<(), String>,
    ) -> Result<ReadSummary, ReadError> {
        let stream = mcap::MessageStream::new(&self.bytes).map_err(|e| ReadError::NotMcap {
            path: self.path.clone(),
            detail: e.to_string(),
        })?;
        let mut summary = ReadSummary::default();
        for m in stream {
            let m = match m {
                Ok(m) => m,
                Err(e) => {
                    summary.cut = Some(format!("after {} messages: {e}", summary.messages));
                    break;
                }
            };
            each(&m.channel.topic, &m.data).map_err(|detail| ReadError::Message {
                path: self.path.clone(),
                index: summary.messages,
                topic: m.channel.topic.clone(),
                detail,
            })?;
            summary.messages += 1;
        }
        Ok(summary)
    }
}

/// The message a record's JSON carries, from its `raw` bytes.
pub fn decode<M: Message + Pod>(json: &[u8]) -> Result<M, String> {
    let r: RawOnly = serde_json::from_slice(json).map_err(|e| format!("not JSON with raw: {e}"))?;
    message_from_raw(&r.raw)
}

/// The channel topic `M` is recorded on.
pub fn topic_of<M: Message>() -> String {
    format!("/quad/{}", M::TOPIC.suffix())
}
