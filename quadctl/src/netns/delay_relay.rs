//! A UDP relay inside a namespace that holds every datagram for `base ± jitter` (uniform, each
//! datagram its own draw), in order, as a link whose queueing delay varies does: the delay
//! this kernel's missing netem would add. The delay can change while it runs (the split soak's
//! `delayed` link faults; 0 forwards at once). Each way has a receiving thread and a sending
//! one that sleeps until each datagram is due (the kernel's high-resolution sleep; a socket
//! timeout would be rounded to ticks, milliseconds on this VM). Not real-time code: it stands
//! for the network.

use hdrhistogram::Histogram;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the relay did one way.
#[derive(Debug, Clone)]
pub struct RelayStats {
    pub datagrams: u64,
    /// Held (receive to send, ns), every datagram: the delay the link added.
    pub held_ns: Histogram<u64>,
}

impl Default for RelayStats {
    fn default() -> Self {
        Self {
            datagrams: 0,
            held_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("static histogram bounds are valid"),
        }
    }
}

impl RelayStats {
    /// The `q` quantile of the hold (ms); NaN before the first datagram.
    pub fn held_quantile_ms(&self, q: f64) -> f64 {
        if self.held_ns.is_empty() {
            return f64::NAN;
        }
        self.held_ns.value_at_quantile(q) as f64 * 1e-6
    }

    /// These statistics, and counting again from nothing.
    pub fn take(&mut self) -> RelayStats {
        std::mem::take(self)
    }
}

/// The delay every datagram gets, changeable while the relay runs.
#[derive(Default)]
struct Delay {
    base_ns: AtomicU64,
    jitter_ns: AtomicU64,
}

pub struct DelayRelay {
    stop: Arc<AtomicBool>,
    delay: Arc<Delay>,
    threads: Vec<std::thread::JoinHandle<()>>,
    pub to_upstream: Arc<Mutex<RelayStats>>,
    pub to_client: Arc<Mutex<RelayStats>>,
}

/// xorshift64*: the relay's draws (seeded: a rerun draws the same delays).
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
}

type Due = (Instant, Instant, Vec<u8>);

fn lock(m: &Mutex<RelayStats>) -> std::sync::MutexGuard<'_, RelayStats> {
    // A panicked holder leaves counters, which stay usable.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl DelayRelay {
    /// Listens on `listen` in namespace `ns` and relays to `upstream` (reached from `ns`);
    /// what comes back goes to the last client heard from. Every datagram is held
    /// `base ± jitter` until [`DelayRelay::set_delay`] says otherwise.
    pub fn start(
        ns: &str,
        listen: SocketAddr,
        upstream: SocketAddr,
        base: Duration,
        jitter: Duration,
        seed: u64,
    ) -> std::io::Result<Self> {
        // The sockets are made in the namespace, by a thread that entered it; a socket stays
        // in its namespace whichever thread then uses it.
        let ns = ns.to_string();
        let (client, up) = std::thread::spawn(move || -> std::io::Result<_> {
            super::enter(&ns)?;
            let client = UdpSocket::bind(listen)?;
            let up = UdpSocket::bind("0.0.0.0:0")?;
            up.connect(upstream)?;
            Ok((client, up))
        })
        .join()
        .map_err(|_| std::io::Error::other("the set-up thread panicked"))??;
        for s in [&client, &up] {
            s.set_read_timeout(Some(Duration::from_millis(50)))?;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let delay = Arc::new(Delay::default());
        let peer: Arc<Mutex<Option<SocketAddr>>> = Arc::default();
        let (to_upstream, to_client): (Arc<Mutex<RelayStats>>, Arc<Mutex<RelayStats>>) =
            (Arc::default(), Arc::default());
        let mut threads = Vec::new();
        let (client, up) = (Arc::new(client), Arc::new(up));
        for (dir, (rx_sock, tx_sock, stats)) in [
            (client.clone(), up.clone(), to_upstream.clone()),
            (up.clone(), client.clone(), to_client.clone()),
        ]
        .into_iter()
        .enumerate()
        {
            let (tx, rx) = mpsc::channel::<Due>();
            let (stop_r, peer_r, delay_r) = (stop.clone(), peer.clone(), delay.clone());
            let mut rng = Rng((seed ^ 0x9e37_79b9_7f4a_7c15_u64.wrapping_mul(dir as u64 + 1)) | 1);
            threads.push(std::thread::spawn(move || {
                let mut buf = vec![0u8; 65_536];
                let mut last_due = Instant::now();
                while !stop_r.load(Ordering::Relaxed) {
                    let (n, from) = match rx_sock.recv_from(&mut buf) {
                        Ok(v) => v,
                        Err(_) => continue,
                    };
                    let now = Instant::now();
                    if dir == 0 {
                        *peer_r.lock().unwrap_or_else(|p| p.into_inner()) = Some(from);
                    }
                    let base = delay_r.base_ns.load(Ordering::Relaxed) as f64 * 1e-9;
                    let jitter = delay_r.jitter_ns.load(Ordering::Relaxed) as f64 * 1e-9;
                    let d = base + jitter * (2.0 * rng.unit() - 1.0);
                    // In order: never before the one received before it.
                    let due = (now + Duration::from_secs_f64(d.max(0.0))).max(last_due);
                    last_due = due;
                    if tx.send((now, due, buf[..n].to_vec())).is_err() {
                        break;
                    }
                }
            }));
            let (stop_s, peer_s) = (stop.clone(), peer.clone());
            threads.push(std::thread::spawn(move || {
                while !stop_s.load(Ordering::Relaxed) {
                    let Ok((got, due, bytes)) = rx.recv_timeout(Duration::from_millis(50)) else {
                        continue;
                    };
                    let now = Instant::now();
                    if due > now {
                        std::thread::sleep(due - now);
                    }
                    let sent = if dir == 0 {
                        tx_sock.send(&bytes).is_ok()
                    } else {
                        let to = *peer_s.lock().unwrap_or_else(|p| p.into_inner());
                        to.is_some_and(|to| tx_sock.send_to(&bytes, to).is_ok())
                    };
                    if sent {
                        let mut s = lock(&stats);
                        s.datagrams += 1;
                        s.held_ns
                            .saturating_record((got.elapsed().as_nanos() as u64).max(1));
                    }
                }
            }));
        }
        let r = Self {
            stop,
            delay,
            threads,
            to_upstream,
            to_client,
        };
        r.set_delay(base, jitter);
        Ok(r)
    }

    /// Every datagram received from now on is held `base ± jitter`.
    pub fn set_delay(&self, base: Duration, jitter: Duration) {
        self.delay
            .jitter_ns
            .store(jitter.as_nanos() as u64, Ordering::Relaxed);
        self.delay
            .base_ns
            .store(base.as_nanos() as u64, Ordering::Relaxed);
    }

    /// Both ways' statistics since the last call (to the upstream, to the client).
    pub fn take_stats(&self) -> (RelayStats, RelayStats) {
        (lock(&self.to_upstream).take(), lock(&self.to_client).take())
    }
}

impl Drop for DelayRelay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
