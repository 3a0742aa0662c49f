//! Socket baselines: a Unix datagram socket and UDP on loopback, blocking `recv` on the
//! subscriber, blocking `send` on the periodic publisher.

use super::payload::{read_bytes, stamp_bytes};
use super::{apply_rt, io_err, IpcError, IpcParams, PubOutcome, SubOutcome, Tally, Variant};
use crate::stats::{new_hist, Buckets};
use rt_runtime::{now_ns, PeriodicTimer};
use std::io::ErrorKind;
use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::time::Duration;

enum Sock {
    Uds(UnixDatagram),
    Udp(UdpSocket),
}

impl Sock {
    fn recv(&self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Sock::Uds(s) => s.recv(buf),
            Sock::Udp(s) => s.recv(buf),
        }
    }
    fn send(&self, buf: &[u8]) -> std::io::Result<usize> {
        match self {
            Sock::Uds(s) => s.send(buf),
            Sock::Udp(s) => s.send(buf),
        }
    }
}

fn uds_path(p: &IpcParams) -> Result<&str, IpcError> {
    p.uds_path
        .as_deref()
        .ok_or_else(|| IpcError::Params("uds needs uds_path".into()))
}

pub fn run_subscriber(p: &IpcParams, ready: &mut dyn FnMut(&str)) -> Result<SubOutcome, IpcError> {
    let (sock, detail) = match p.variant {
        Variant::Uds => {
            let path = uds_path(p)?;
            let _ = std::fs::remove_file(path);
            let s = UnixDatagram::bind(path).map_err(|e| io_err(format!("bind {path}"), e))?;
            (Sock::Uds(s), String::new())
        }
        Variant::Udp => {
            let s = UdpSocket::bind("127.0.0.1:0").map_err(|e| io_err("bind udp", e))?;
            let port = s
                .local_addr()
                .map_err(|e| io_err("udp local address", e))?
                .port();
            (Sock::Udp(s), format!("port={port}"))
        }
        v => {
            return Err(IpcError::Params(format!(
                "{} is not a socket variant",
                v.name()
            )))
        }
    };
    let timeout = Some(Duration::from_millis(100));
    match &sock {
        Sock::Uds(s) => s.set_read_timeout(timeout),
        Sock::Udp(s) => s.set_read_timeout(timeout),
    }
    .map_err(|e| io_err("set_read_timeout", e))?;
    let rt = apply_rt(p, false)?;
    ready(&detail);
    let mut tally = Tally::new(p);
    let deadline = p.sub_deadline_ns();
    let mut buf = vec![0u8; p.payload.bytes().max(16) + 64];
    let mut timed_out = false;
    let mut short = 0u64;
    while !tally.done() {
        match sock.recv(&mut buf) {
            Ok(n) => {
                let t1 = now_ns();
                match read_bytes(&buf[..n]) {
                    Some((seq, t0)) => tally.observe(seq, t0, t1, None),
                    None => short += 1,
                }
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(io_err("recv", e)),
        }
        if now_ns() > deadline && !tally.done() {
            timed_out = true;
            break;
        }
    }
    if let (Variant::Uds, Ok(path)) = (p.variant, uds_path(p)) {
        let _ = std::fs::remove_file(path);
    }
    let mut out = tally.outcome(rt, false, timed_out);
    if short > 0 {
        out.notes
            .push(format!("{short} datagrams shorter than a stamp"));
    }
    Ok(out)
}

pub fn run_publisher(p: &IpcParams, linger: &mut dyn FnMut()) -> Result<PubOutcome, IpcError> {
    let sock = match p.variant {
        Variant::Uds => {
            let path = uds_path(p)?;
            let s = UnixDatagram::unbound().map_err(|e| io_err("uds socket", e))?;
            s.connect(path)
                .map_err(|e| io_err(format!("connect {path}"), e))?;
            Sock::Uds(s)
        }
        Variant::Udp => {
            let port = p
                .udp_port
                .ok_or_else(|| IpcError::Params("udp needs udp_port".into()))?;
            let s = UdpSocket::bind("127.0.0.1:0").map_err(|e| io_err("bind udp", e))?;
            s.connect(("127.0.0.1", port))
                .map_err(|e| io_err(format!("connect udp {port}"), e))?;
            Sock::Udp(s)
        }
        v => {
            return Err(IpcError::Params(format!(
                "{} is not a socket variant",
                v.name()
            )))
        }
    };
    let rt = apply_rt(p, false)?;
    let mut buf = vec![0x5au8; p.payload.bytes().max(16)];
    let mut send = new_hist();
    let mut timer = PeriodicTimer::starting_at(p.start_ns, p.period_ns)?;
    let mut skipped = 0;
    let mut failed = 0;
    for k in 0..p.total() {
        let w = timer.wait_next();
        skipped += w.skipped;
        let t0 = now_ns();
        stamp_bytes(&mut buf, k, t0);
        let r = sock.send(&buf);
        let t1 = now_ns();
        match r {
            Ok(_) => {}
            // UDP on loopback may refuse while the receiver's queue is full.
            Err(e)
                if matches!(e.kind(), ErrorKind::WouldBlock)
                    || e.raw_os_error() == Some(libc::ENOBUFS) =>
            {
                failed += 1
            }
            Err(e) => return Err(io_err("send", e)),
        }
        if k >= p.warmup {
            send.saturating_record(t1.saturating_sub(t0).max(1));
        }
    }
    linger();
    Ok(PubOutcome {
        rt,
        send: Buckets::of(&send),
        sent: p.count,
        undelivered: failed,
        skipped_periods: skipped,
    })
}
