//! Measures what a compression codec would cost and save on a real record: rewrites a run's
//! `run.mcap` with no codec, lz4 and zstd chunks, and prints each file's size and the
//! writing thread's CPU time. `cargo run --release -p flight-record --features codecs
//! --example recompress -- RUN/run.mcap` (docs/records.md, "Compression").

use std::collections::BTreeMap;
use std::io::BufWriter;

fn cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: recompress RUN/run.mcap")?;
    let bytes = std::fs::read(&path)?;
    let messages: Vec<mcap::Message> =
        mcap::MessageStream::new(&bytes)?.collect::<Result<_, _>>()?;
    let wall = |m: &[mcap::Message]| {
        m.last().map_or(0.0, |l| {
            l.log_time.saturating_sub(m[0].log_time) as f64 * 1e-9
        })
    };
    println!(
        "{path}: {} messages over {:.1} s, {} bytes",
        messages.len(),
        wall(&messages),
        bytes.len()
    );
    let codecs: [(&str, Option<mcap::Compression>); 3] = [
        ("none", None),
        ("lz4", Some(mcap::Compression::Lz4)),
        ("zstd", Some(mcap::Compression::Zstd)),
    ];
    for (name, codec) in codecs {
        let out = std::env::temp_dir().join(format!("recompress-{name}.mcap"));
        let t0 = cpu_s();
        {
            let mut w = mcap::WriteOptions::new()
                .compression(codec)
                .create(BufWriter::new(std::fs::File::create(&out)?))?;
            let mut ids = BTreeMap::new();
            for m in &messages {
                let id = match ids.get(&m.channel.id) {
                    Some(id) => *id,
                    None => {
                        let s = m.channel.schema.as_ref().ok_or("schema")?;
                        let sid = w.add_schema(&s.name, &s.encoding, &s.data)?;
                        let id = w.add_channel(sid, &m.channel.topic, "json", &BTreeMap::new())?;
                        ids.insert(m.channel.id, id);
                        id
                    }
                };
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: id,
                        sequence: m.sequence,
                        log_time: m.log_time,
                        publish_time: m.publish_time,
                    },
                    &m.data,
                )?;
            }
            w.finish()?;
        }
        let cpu = cpu_s() - t0;
        let size = std::fs::metadata(&out)?.len();
        println!(
            "{name:>5}: {size:>10} bytes ({:.1} % of none-codec input), writer CPU {cpu:.3} s ({:.2} % of the record's duration)",
            100.0 * size as f64 / bytes.len() as f64,
            100.0 * cpu / wall(&messages).max(1e-9)
        );
        let _ = std::fs::remove_file(&out);
    }
    Ok(())
}
