//! The MCAP writer behind a bounded queue on its own thread.

use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread::JoinHandle;

/// Messages waiting for the disk before new ones are dropped (about 10 s of a run's topics).
pub const QUEUE_LEN: usize = 16_384;

/// One channel of the record: a topic and the JSON schema of its messages.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    pub topic: String,
    pub schema_name: String,
    pub schema: serde_json::Value,
}

/// What happened to one channel's messages.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ChannelStats {
    /// Offered to the record.
    pub offered: u64,
    /// Handed to the file. With the record `complete`, in it; after a write error, part of
    /// them may have been in the lost buffer (an MCAP reader recovers the file's prefix).
    pub written: u64,
    /// Dropped because the writer was behind by a full queue (slow disk).
    pub dropped_queue_full: u64,
    /// Dropped because the file could no longer be written (full disk, I/O error).
    pub dropped_write_failed: u64,
}

/// The record's outcome, per topic.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecordStats {
    pub path: PathBuf,
    pub channels: BTreeMap<String, ChannelStats>,
    pub bytes: u64,
    /// The first write error, if the record was cut short.
    pub error: Option<String>,
    /// Whether the file has its summary (a complete MCAP); false after a write error.
    pub complete: bool,
    /// CPU time of the writer thread (s).
    pub writer_cpu_s: f64,
    /// CPU time the recording process spent handing messages to the record (receive, JSON
    /// encoding, queueing), when it measured it (s).
    pub recorder_cpu_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {what}: {message}")]
    Mcap {
        path: PathBuf,
        what: &'static str,
        message: String,
    },
    #[error("cannot start the record's writer thread: {0}")]
    Thread(std::io::Error),
}

struct Entry {
    channel: usize,
    log_time: u64,
    publish_time: u64,
    sequence: u32,
    data: Vec<u8>,
}

/// A flight record being written. `offer` never blocks.
pub struct FlightRecord {
    tx: Option<SyncSender<Entry>>,
    thread: Option<JoinHandle<WriterOutcome>>,
    topics: Vec<String>,
    offered: Vec<u64>,
    dropped_full: Vec<u64>,
    path: PathBuf,
}

struct WriterOutcome {
    written: Vec<u64>,
    dropped_failed: Vec<u64>,
    error: Option<String>,
    complete: bool,
    cpu_s: f64,
}

impl FlightRecord {
    /// Creates the file with its channels (the schemas go in at once).
    pub fn create(path: &Path, channels: &[ChannelSpec]) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        Self::with_sink(BufWriter::with_capacity(1 << 20, file), path, channels)
    }

    /// A record into any seekable sink (`path` names it in errors and the stats).
    pub fn with_sink<W: Write + Seek + Send + 'static>(
        sink: W,
        path: &Path,
        channels: &[ChannelSpec],
    ) -> Result<Self, RecordError> {
        let mcap_err = |what: &'static str, e: mcap::McapError| RecordError::Mcap {
            path: path.to_path_buf(),
            what,
            message: describe(&e),
        };
        let opts = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("quadctl flight-record ", env!("CARGO_PKG_VERSION")))
            // zstd: a third of the size for a fifth more writer CPU (docs/records.md,
            // "Compression"); every MCAP reader named there decodes it.
            .compression(Some(mcap::Compression::Zstd));
        let mut w = Some(opts.create(sink).map_err(|e| mcap_err("header", e))?);
        let mut ids = Vec::with_capacity(channels.len());
        for c in channels {
            let schema = serde_json::to_vec(&c.schema).unwrap_or_default();
            let Some(writer) = w.as_mut() else { break };
            let id = writer
                .add_schema(&c.schema_name, "jsonschema", &schema)
                .and_then(|sid| writer.add_channel(sid, &c.topic, "json", &BTreeMap::new()));
            match id {
                Ok(id) => ids.push(id),
                Err(e) => {
                    abandon(&mut w);
                    return Err(mcap_err("channel", e));
                }
            }
        }
        let Some(w) = w else {
            return Err(mcap_err(
                "channel",
                mcap::McapError::AttemptedWriteAfterFailure,
            ));
        };
        let (tx, rx) = sync_channel(QUEUE_LEN);
        let n = channels.len();
        let thread = std::thread::Builder::new()
            .name("flight-record".into())
            .spawn(move || write_all(w, rx, ids))
            .map_err(RecordError::Thread)?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            topics: channels.iter().map(|c| c.topic.clone()).collect(),
            offered: vec![0; n],
            dropped_full: vec![0; n],
            path: path.to_path_buf(),
        })
    }

    /// Offers one message of channel `channel` (its index in `create`'s list). `log_time`:
    /// when the recorder received it; `publish_time`: the message's own publication stamp.
    pub fn offer(
        &mut self,
        channel: usize,
        log_time: u64,
        publish_time: u64,
        sequence: u64,
        data: Vec<u8>,
    ) {
        self.put(channel, log_time, publish_time, sequence, data, false);
    }

    /// Like [`FlightRecord::offer`], but waits for room in the queue: for a record written
    /// offline (a replay's), where nothing must be dropped and nobody waits on the caller.
    pub fn write(
        &mut self,
        channel: usize,
        log_time: u64,
        publish_time: u64,
        sequence: u64,
        data: Vec<u8>,
    ) {
        self.put(channel, log_time, publish_time, sequence, data, true);
    }

    fn put(
        &mut self,
        channel: usize,
        log_time: u64,
        publish_time: u64,
        sequence: u64,
        data: Vec<u8>,
        wait: bool,
    ) {
        let (Some(tx), Some(o)) = (self.tx.as_ref(), self.offered.get_mut(channel)) else {
            return;
        };
        *o += 1;
        let e = Entry {
            channel,
            log_time,
            publish_time,
            sequence: sequence as u32,
            data,
        };
        let sent = if wait {
            tx.send(e).is_ok()
        } else {
            tx.try_send(e).is_ok()
        };
        if !sent {
            self.dropped_full[channel] += 1;
        }
    }

    /// Ends the record: waits for the writer, writes the summary, returns what happened.
    pub fn finish(mut self) -> RecordStats {
        self.tx = None;
        let out = self
            .thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or(WriterOutcome {
                written: vec![0; self.topics.len()],
                dropped_failed: vec![0; self.topics.len()],
                error: Some("the writer thread panicked".into()),
                complete: false,
                cpu_s: 0.0,
            });
        let channels = self
            .topics
            .iter()
            .enumerate()
            .map(|(i, t)| {
                (
                    t.clone(),
                    ChannelStats {
                        offered: self.offered[i],
                        written: out.written.get(i).copied().unwrap_or(0),
                        dropped_queue_full: self.dropped_full[i],
                        dropped_write_failed: out.dropped_failed.get(i).copied().unwrap_or(0),
                    },
                )
            })
            .collect();
        RecordStats {
            bytes: std::fs::metadata(&self.path).map_or(0, |m| m.len()),
            path: self.path.clone(),
            channels,
            error: out.error,
            complete: out.complete,
            writer_cpu_s: out.cpu_s,
            recorder_cpu_s: 0.0,
        }
    }
}

impl Drop for FlightRecord {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// CPU time of the calling thread (s).
pub fn thread_cpu_s() -> f64 {
    let mut ts = libc_timespec();
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn libc_timespec() -> libc::timespec {
    libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    }
}

fn write_all<W: Write + Seek>(
    w: mcap::Writer<W>,
    rx: Receiver<Entry>,
    ids: Vec<u16>,
) -> WriterOutcome {
    let n = ids.len();
    let mut out = WriterOutcome {
        written: vec![0; n],
        dropped_failed: vec![0; n],
        error: None,
        complete: false,
        cpu_s: 0.0,
    };
    let mut w = Some(w);
    for e in rx {
        let Some(writer) = w.as_mut() else {
            out.dropped_failed[e.channel] += 1;
            continue;
        };
        let header = mcap::records::MessageHeader {
            channel_id: ids[e.channel],
            sequence: e.sequence,
            log_time: e.log_time,
            publish_time: e.publish_time,
        };
        match writer.write_to_known_channel(&header, &e.data) {
            Ok(()) => out.written[e.channel] += 1,
            Err(err) => {
                out.error = Some(describe(&err));
                out.dropped_failed[e.channel] += 1;
                abandon(&mut w);
            }
        }
    }
    if let Some(mut writer) = w.take() {
        match writer.finish() {
            Ok(_) => out.complete = true,
            Err(err) => {
                out.error = Some(format!("summary: {}", describe(&err)));
                abandon(&mut Some(writer));
            }
        }
    }
    out.cpu_s = thread_cpu_s();
    out
}

/// The error with its causes (mcap's own message does not name the I/O error).
fn describe(e: &mcap::McapError) -> String {
    let mut s = e.to_string();
    let mut cause = std::error::Error::source(e);
    while let Some(c) = cause {
        s += &format!(": {c}");
        cause = c.source();
    }
    s
}

/// Drops a writer that failed without running its destructor: mcap 0.24 loses its inner
/// writer when a chunk cannot be started, and any later call, its `Drop` included, panics
/// ("self.writer should never be None"). The buffer and the descriptor stay until the
/// process ends (one per failed record).
fn abandon<W: Write + Seek>(w: &mut Option<mcap::Writer<W>>) {
    if let Some(w) = w.take() {
        std::mem::forget(w);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode::{json_schema, message_json};
    use msgs::{Header, ImuSample};

    fn imu(seq: u64) -> ImuSample {
        ImuSample {
            header: Header::new(1, seq, 10 + seq, 20 + seq),
            gyro: [0.1 * seq as f64, 0.0, 0.0],
            ..Default::default()
        }
    }

    fn spec() -> Vec<ChannelSpec> {
        vec![ChannelSpec {
            topic: "/quad/imu".into(),
            schema_name: "quad.ImuSample".into(),
            schema: json_schema::<ImuSample>("quad.ImuSample"),
        }]
    }

    #[test]
    fn every_offered_message_is_in_the_file_in_order() {
        let d = tempfile::tempdir().expect("tempdir");
        let path = d.path().join("run.mcap");
        let mut r = FlightRecord::create(&path, &spec()).expect("create");
        for seq in 0..500 {
            let m = imu(seq);
            r.offer(
                0,
                1000 + seq,
                m.header.publish_ns,
                seq,
                message_json(&m).expect("json"),
            );
        }
        let stats = r.finish();
        let c = stats.channels["/quad/imu"];
        assert!(stats.complete && stats.error.is_none(), "{stats:?}");
        assert_eq!((c.offered, c.written, c.dropped_queue_full), (500, 500, 0));
        let bytes = std::fs::read(&path).expect("read");
        let mut seqs = Vec::new();
        for m in mcap::MessageStream::new(&bytes).expect("mcap") {
            let m = m.expect("message");
            assert_eq!(m.channel.topic, "/quad/imu");
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
            seqs.push(v["header"]["seq"].as_u64().expect("seq"));
        }
        assert_eq!(seqs, (0..500).collect::<Vec<_>>());
    }

    /// A disk that takes `room` bytes, then fails every write (ENOSPC).
    struct FillingDisk {
        buf: std::io::Cursor<Vec<u8>>,
        room: u64,
    }

    impl Write for FillingDisk {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            if self.buf.position() + b.len() as u64 > self.room {
                return Err(std::io::Error::from_raw_os_error(libc::ENOSPC));
            }
            self.buf.write(b)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Seek for FillingDisk {
        fn seek(&mut self, p: std::io::SeekFrom) -> std::io::Result<u64> {
            self.buf.seek(p)
        }
    }

    #[test]
    fn a_full_disk_cuts_the_record_and_counts_what_was_lost() {
        let disk = FillingDisk {
            buf: std::io::Cursor::new(Vec::new()),
            room: 100_000,
        };
        let path = Path::new("filling-disk");
        let mut r = FlightRecord::with_sink(disk, path, &spec()).expect("create");
        for seq in 0..5_000 {
            // Readings that differ like a sensor's, so the compressed chunks fill the disk.
            let mut m = imu(seq);
            m.accel = [(seq as f64 * 0.37).sin(), (seq as f64 * 1.3).cos(), 9.81];
            r.offer(0, seq, seq, seq, message_json(&m).expect("json"));
        }
        let stats = r.finish();
        let c = stats.channels["/quad/imu"];
        assert!(!stats.complete, "{stats:?}");
        assert!(
            stats.error.as_deref().unwrap_or("").contains("space"),
            "{stats:?}"
        );
        assert_eq!(c.offered, 5_000);
        assert_eq!(
            c.written + c.dropped_queue_full + c.dropped_write_failed,
            5_000
        );
        assert!(c.dropped_write_failed > 0 && c.written > 0, "{c:?}");
    }

    #[test]
    fn a_disk_full_from_the_start_is_a_clear_error() {
        let disk = FillingDisk {
            buf: std::io::Cursor::new(Vec::new()),
            room: 10,
        };
        let e = FlightRecord::with_sink(disk, Path::new("full"), &spec())
            .err()
            .expect("refused");
        assert!(e.to_string().starts_with("full: "), "{e}");
    }
}
