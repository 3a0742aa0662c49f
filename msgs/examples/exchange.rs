//! A two-process iceoryx2 exchange that proves every message is delivered: the smoke test of a
//! cross-built target (`scripts/test-aarch64.sh` runs both roles under `qemu-aarch64-static`,
//! each process started by hand).
//!
//! ```text
//! exchange --role sub --count 2000 --prefix t123 --iox-root /tmp/x/ &
//! exchange --role pub --count 2000 --prefix t123 --iox-root /tmp/x/
//! ```
//!
//! The publisher sends `count` [`TruthState`] samples with `seq` 0.. and a payload derived from
//! `seq`, over the real topic service ([`msgs::open_service`], the stack's QoS). The subscriber
//! checks each sample (run id, validation, `seq` in order, payload intact) and answers on the
//! health topic with the number received so far. The publisher never runs more than one window
//! ahead of that answer, so a stalled (emulated) reader cannot be overrun: a lost sample is a
//! real delivery failure, not a full buffer. The subscriber exits 0 only when it got every sample
//! exactly once, in order and intact; the publisher exits 0 when its last sample was
//! acknowledged. Both give up with exit 1 after `--timeout-s`; bad arguments exit 2.
//!
//! `--prefix` names the services and, followed by `_`, prefixes every iceoryx2 file in
//! `/dev/shm`; `--iox-root` (a directory path ending in `/`) holds iceoryx2's other files. A
//! unique pair per run keeps parallel runs apart and makes cleanup a plain `rm`.

use msgs::iceoryx2::prelude::{
    set_log_level_from_env_or, Config, FileName, LogLevel, Node, NodeBuilder, NodeName,
    Path as IoxPath, PortFactory, SemanticString,
};
use msgs::{open_service, publisher, subscriber, Header, HealthStats, Message, ServiceNames};
use msgs::{ProcessKind, TruthState};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Run id stamped on every sample; the receiver refuses any other.
const RUN_ID: u64 = 0x0e8c_4a2e;
/// Samples in flight at most: well below the truth topic's 256-sample subscriber buffer.
const WINDOW: u64 = 64;
const IDLE: Duration = Duration::from_millis(1);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Pub,
    Sub,
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Role::Pub => "pub",
            Role::Sub => "sub",
        }
    }
}

#[derive(Debug)]
struct Args {
    role: Role,
    count: u64,
    prefix: String,
    iox_root: Option<String>,
    timeout: Duration,
}

const USAGE: &str = "usage: exchange --role pub|sub --count N --prefix P [--iox-root DIR/] \
                     [--timeout-s S]";

fn parse_args(mut it: impl Iterator<Item = String>) -> Result<Args, String> {
    let (mut role, mut count, mut prefix, mut iox_root) = (None, None, None, None);
    let mut timeout_s = 60.0f64;
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--role" => {
                role = Some(match value()?.as_str() {
                    "pub" => Role::Pub,
                    "sub" => Role::Sub,
                    other => return Err(format!("--role = {other:?}: allowed: pub, sub")),
                })
            }
            "--count" => {
                let v = value()?;
                let n: u64 = v
                    .parse()
                    .map_err(|_| format!("--count = {v:?}: allowed: an integer 1..=10000000"))?;
                if !(1..=10_000_000).contains(&n) {
                    return Err(format!("--count = {n}: allowed: 1..=10000000"));
                }
                count = Some(n);
            }
            "--prefix" => prefix = Some(value()?),
            "--iox-root" => iox_root = Some(value()?),
            "--timeout-s" => {
                let v = value()?;
                timeout_s = v
                    .parse()
                    .ok()
                    .filter(|t: &f64| t.is_finite() && *t > 0.0 && *t <= 3600.0)
                    .ok_or_else(|| format!("--timeout-s = {v:?}: allowed: 0 < S <= 3600"))?;
            }
            "-h" | "--help" => return Err(USAGE.to_string()),
            other => return Err(format!("unknown argument {other:?}\n{USAGE}")),
        }
    }
    let iox_root = match iox_root {
        Some(r) if !(r.starts_with('/') && r.ends_with('/')) => {
            return Err(format!(
                "--iox-root = {r:?}: allowed: an absolute directory path ending in '/'"
            ))
        }
        r => r,
    };
    Ok(Args {
        role: role.ok_or(format!("--role is required\n{USAGE}"))?,
        count: count.ok_or(format!("--count is required\n{USAGE}"))?,
        prefix: prefix.ok_or(format!("--prefix is required\n{USAGE}"))?,
        iox_root,
        timeout: Duration::from_secs_f64(timeout_s),
    })
}

/// The payload of sample `seq`: every field a distinct function of `seq`, inside the message's
/// validation ranges.
fn sample(seq: u64) -> TruthState {
    let base = (seq % 10_000) as f64 * 1e-3;
    let mut state = [0.0; 12];
    for (i, s) in state.iter_mut().enumerate() {
        *s = base + i as f64 * 0.125;
    }
    TruthState {
        header: Header::new(RUN_ID, seq, seq + 1, seq + 2),
        t: seq as f64 * 1e-3,
        state,
        accel_ned: [base, -base, 0.5 * base],
    }
}

fn config(args: &Args) -> Result<Config, String> {
    let mut cfg = Config::default();
    let file_prefix = format!("{}_", args.prefix);
    cfg.global.prefix = FileName::new(file_prefix.as_bytes())
        .map_err(|e| format!("--prefix {:?} is no file-name prefix: {e:?}", args.prefix))?;
    if let Some(root) = &args.iox_root {
        let path = IoxPath::new(root.as_bytes())
            .map_err(|e| format!("--iox-root {root:?} is no path: {e:?}"))?;
        cfg.global.set_root_path(&path);
    }
    Ok(cfg)
}

fn node(args: &Args, cfg: &Config) -> Result<Node<msgs::Transport>, String> {
    let name = NodeName::new(&format!("exchange-{}", args.role.name()))
        .map_err(|e| format!("node name: {e:?}"))?;
    NodeBuilder::new()
        .name(&name)
        .config(cfg)
        .create::<msgs::Transport>()
        .map_err(|e| format!("creating the iceoryx2 node: {e:?}"))
}

/// Sleeps one idle period; `Err` on SIGINT/SIGTERM (the node then cleans up on drop).
fn idle(node: &Node<msgs::Transport>) -> Result<(), String> {
    node.wait(IDLE).map_err(|e| format!("interrupted: {e:?}"))
}

fn run_pub(args: &Args, node: &Node<msgs::Transport>, names: &ServiceNames) -> Result<(), String> {
    let data = open_service::<_, TruthState>(node, names).map_err(|e| e.to_string())?;
    let tx = publisher(&data).map_err(|e| e.to_string())?;
    let acks = open_service::<_, HealthStats>(node, names).map_err(|e| e.to_string())?;
    let rx = subscriber(&acks).map_err(|e| e.to_string())?;
    let deadline = Instant::now() + args.timeout;

    // Samples sent before a subscriber exists are not delivered to it.
    while data.dynamic_config().number_of_subscribers() == 0 {
        if Instant::now() > deadline {
            return Err(format!(
                "no subscriber on {} within {:?}",
                names.truth(),
                args.timeout
            ));
        }
        idle(node)?;
    }

    let mut acked = 0u64;
    let read_acks = |acked: &mut u64| -> Result<(), String> {
        while let Some(s) = rx.receive().map_err(|e| format!("receive ack: {e:?}"))? {
            let a: &HealthStats = s.payload();
            if a.validate(RUN_ID).is_ok() {
                *acked = (*acked).max(a.cycles);
            }
        }
        Ok(())
    };
    let mut undelivered = 0u64;
    for seq in 0..args.count {
        while seq >= acked + WINDOW {
            read_acks(&mut acked)?;
            if seq < acked + WINDOW {
                break;
            }
            if Instant::now() > deadline {
                return Err(format!(
                    "stalled: {seq} sent, {acked} acknowledged after {:?}",
                    args.timeout
                ));
            }
            idle(node)?;
        }
        let delivered = tx
            .send_copy(sample(seq))
            .map_err(|e| format!("send seq {seq}: {e:?}"))?;
        if delivered == 0 {
            undelivered += 1;
        }
    }
    while acked < args.count {
        read_acks(&mut acked)?;
        if acked >= args.count {
            break;
        }
        if Instant::now() > deadline {
            return Err(format!(
                "{} sent, only {acked} acknowledged after {:?}",
                args.count, args.timeout
            ));
        }
        idle(node)?;
    }
    println!(
        "pub: sent {} samples, {acked} acknowledged, {undelivered} sends reached no subscriber",
        args.count
    );
    if undelivered > 0 {
        return Err(format!("{undelivered} sends reached no subscriber"));
    }
    Ok(())
}

/// What the subscriber saw.
#[derive(Debug, Default, PartialEq, Eq)]
struct Tally {
    received: u64,
    gaps: u64,
    duplicates: u64,
    corrupt: u64,
    rejected: u64,
}

impl Tally {
    /// Accounts one sample; `next` is the seq expected next.
    fn observe(&mut self, msg: &TruthState, next: &mut u64) {
        if msg.validate(RUN_ID).is_err() {
            self.rejected += 1;
            return;
        }
        let seq = msg.header.seq;
        if seq < *next {
            self.duplicates += 1;
            return;
        }
        if seq > *next {
            self.gaps += seq - *next;
        }
        if *msg != sample(seq) {
            self.corrupt += 1;
        }
        self.received += 1;
        *next = seq + 1;
    }

    fn perfect(&self, count: u64) -> bool {
        *self
            == Tally {
                received: count,
                ..Tally::default()
            }
    }
}

fn run_sub(args: &Args, node: &Node<msgs::Transport>, names: &ServiceNames) -> Result<(), String> {
    let data = open_service::<_, TruthState>(node, names).map_err(|e| e.to_string())?;
    let rx = subscriber(&data).map_err(|e| e.to_string())?;
    let acks = open_service::<_, HealthStats>(node, names).map_err(|e| e.to_string())?;
    let tx = publisher(&acks).map_err(|e| e.to_string())?;
    let deadline = Instant::now() + args.timeout;
    let mut tally = Tally::default();
    let mut next = 0u64;
    let mut ack_seq = 0u64;
    let mut last_acked = u64::MAX;
    while next < args.count {
        while let Some(s) = rx.receive().map_err(|e| format!("receive: {e:?}"))? {
            tally.observe(s.payload(), &mut next);
        }
        if tally.received != last_acked {
            let ack = HealthStats {
                header: Header::new(RUN_ID, ack_seq, ack_seq + 1, ack_seq + 1),
                cycles: tally.received,
                seq_gaps: tally.gaps,
                rejected: tally.rejected,
                process: ProcessKind::Supervisor as u8,
                ..HealthStats::default()
            };
            tx.send_copy(ack).map_err(|e| format!("send ack: {e:?}"))?;
            ack_seq += 1;
            last_acked = tally.received;
        }
        if next >= args.count {
            break;
        }
        if Instant::now() > deadline {
            return Err(format!(
                "timed out after {:?}: {tally:?}, expected {} samples",
                args.timeout, args.count
            ));
        }
        idle(node)?;
    }
    // Keep the last answer readable until the publisher has read it and left.
    let linger = Instant::now() + Duration::from_secs(10).min(args.timeout);
    while data.dynamic_config().number_of_publishers() > 0 && Instant::now() < linger {
        idle(node)?;
    }
    println!(
        "sub: delivered {}/{} (gaps {}, duplicates {}, corrupt {}, rejected {})",
        tally.received, args.count, tally.gaps, tally.duplicates, tally.corrupt, tally.rejected
    );
    if tally.perfect(args.count) {
        Ok(())
    } else {
        Err(format!("not every sample arrived intact once: {tally:?}"))
    }
}

fn main() -> ExitCode {
    let args = match parse_args(std::env::args().skip(1)) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("exchange: {e}");
            return ExitCode::from(2);
        }
    };
    set_log_level_from_env_or(LogLevel::Error);
    let result = (|| {
        let names = ServiceNames::new(&args.prefix).map_err(|e| e.to_string())?;
        let cfg = config(&args)?;
        let node = node(&args, &cfg)?;
        match args.role {
            Role::Pub => run_pub(&args, &node, &names),
            Role::Sub => run_sub(&args, &node, &names),
        }
    })();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("exchange --role {}: {e}", args.role.name());
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(s: &str) -> Result<Args, String> {
        parse_args(s.split_whitespace().map(String::from))
    }

    #[test]
    fn parses_and_refuses_arguments() {
        let a = args("--role sub --count 5 --prefix p1 --iox-root /tmp/x/ --timeout-s 3").unwrap();
        assert_eq!(a.role, Role::Sub);
        assert_eq!(a.count, 5);
        assert_eq!(a.timeout, Duration::from_secs(3));
        assert!(args("--role both --count 5 --prefix p").is_err());
        assert!(args("--role pub --count 0 --prefix p").is_err());
        assert!(args("--role pub --prefix p").is_err());
        assert!(args("--role pub --count 5 --prefix p --iox-root tmp/x").is_err());
        assert!(args("--role pub --count 5 --prefix p --timeout-s -1").is_err());
    }

    #[test]
    fn samples_are_valid_and_distinct() {
        for seq in [0, 1, 9_999, 10_000, 123_456] {
            assert_eq!(sample(seq).validate(RUN_ID), Ok(()));
        }
        assert_ne!(sample(1), sample(2));
    }

    #[test]
    fn tally_counts_gaps_duplicates_and_corruption() {
        let mut t = Tally::default();
        let mut next = 0;
        for seq in 0..3 {
            t.observe(&sample(seq), &mut next);
        }
        assert!(t.perfect(3));
        t.observe(&sample(1), &mut next);
        t.observe(&sample(5), &mut next);
        let mut bad = sample(6);
        bad.state[3] += 1.0;
        t.observe(&bad, &mut next);
        let mut foreign = sample(7);
        foreign.header.run_id = 1;
        t.observe(&foreign, &mut next);
        assert_eq!(
            t,
            Tally {
                received: 5,
                gaps: 2,
                duplicates: 1,
                corrupt: 1,
                rejected: 1
            }
        );
        assert!(!t.perfect(5));
    }
}
