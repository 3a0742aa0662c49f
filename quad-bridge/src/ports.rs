//! The bridge's local side: iceoryx2 subscribers of the topics this side sends, publishers of
//! the topics it receives, and the newest-sample-wins slots between Zenoh's threads and the
//! local publisher.

use crate::clock::{self, SharedClock};
use anyhow::{Context, Result};
use bridge::frame::{self, FrameError, Refusals};
use bridge::latest::Latest;
use bridge::restamp::{peer_to_local, Restamp};
use hdrhistogram::Histogram;
use msgs::iceoryx2::node::Node;
use msgs::iceoryx2::port::listener::Listener;
use msgs::iceoryx2::port::notifier::Notifier;
use msgs::iceoryx2::port::publisher::Publisher;
use msgs::iceoryx2::port::subscriber::Subscriber;
use msgs::iceoryx2::prelude::FileDescriptorBased;
use msgs::{
    listener, notifier, open_event, open_service, publisher, subscriber, BaroSample,
    ControllerTelemetry, CycleRecord, GpsSample, ImuSample, Message, MotorCommand, RunClockOffset,
    RunEnv, RunOffset, ServiceNames, StateMeasurement, Topic, Transport, TruthState,
};
use rt_runtime::process::StopFlag;
use rt_runtime::HistogramSummary;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Mutex;
use std::time::Duration;

/// Counts of one topic on one side.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct TopicCounts {
    /// Frames handed to Zenoh (outgoing: one that congestion then drops still counts; the
    /// receiver's `gaps` show it) or accepted into the queue (incoming).
    pub frames: u64,
    /// Published on this host (incoming).
    pub published: u64,
    /// Incoming frames replaced in their slot before they were published.
    pub overwritten: u64,
    /// Frames the link lost (gaps in the sending bridge's sequence, on arrival).
    pub gaps: u64,
    pub refused: Refusals,
    /// Sends that failed (iceoryx2 or Zenoh).
    pub send_errors: u64,
    /// Incoming frames dropped because no clock offset was known yet to map their stamps.
    pub unsynced: u64,
    /// Incoming frames dropped because they spent longer than the transit limit on the way
    /// (the backlog a link outage leaves in the network's buffers).
    pub expired: u64,
    /// The longest transit of a frame that was accepted, and of any frame (ns).
    pub max_transit_ns: i64,
    pub max_transit_seen_ns: i64,
    /// The newest frame's one-way age on arrival (ns): relay stamp to arrival, the relay
    /// stamp mapped onto this host's clock with the offset (raw when none is known yet).
    pub last_transit_ns: i64,
    #[serde(skip)]
    last_seq: Option<u64>,
}

/// Frames each incoming topic keeps for the local publisher, newest first out of the door last:
/// 8 IMU periods ride out a hiccup of the publisher thread; older ones are stale anyway.
const QUEUE: usize = 8;

/// Topics whose publishers notify an event: the bridge notifies after publishing them, as the
/// local publisher would, and the sending side sleeps on them (rt-controller notifies after
/// each motor command).
fn notifies(topic: Topic) -> bool {
    matches!(
        topic,
        Topic::Imu | Topic::Measured | Topic::Truth | Topic::Motor
    )
}

/// The incoming side's shared state (Zenoh's threads offer, the publisher thread takes).
pub struct Incoming {
    topics: Vec<Topic>,
    slots: Vec<Latest<Vec<u8>>>,
    counts: Mutex<HashMap<Topic, TopicCounts>>,
    wake: SyncSender<()>,
    woken: Mutex<Option<Receiver<()>>>,
    clock: SharedClock,
    /// Both sides read one clock (one host): stamps cross unmapped.
    same_clock: bool,
    /// Stamps are mapped with this offset (peer − this clock, ns), not the live estimate: the
    /// joining side's, the one its t0 was mapped with (see [`Incoming::new`]).
    fixed_offset_ns: Option<f64>,
    /// A frame longer than this on the way is dropped (ns).
    max_transit_ns: i64,
    /// Transit of every accepted frame per topic (relay stamp to arrival, ns; a negative
    /// one, the clock estimate's error, as 0).
    transit: Mutex<HashMap<Topic, Histogram<u64>>>,
}

/// 1 µs .. 60 s, 3 significant figures: a link's transit from loopback to a stalled VM.
fn transit_histogram() -> Histogram<u64> {
    // Constant bounds, valid (low >= 1, high >= 2 low, sigfig <= 5): no input reaches this.
    Histogram::new_with_bounds(1_000, 60_000_000_000, 3).expect("valid constant bounds")
}

impl Incoming {
    pub fn new(
        topics: impl Iterator<Item = Topic>,
        clock: SharedClock,
        same_clock: bool,
        fixed_offset_ns: Option<f64>,
        max_transit_ns: i64,
    ) -> Self {
        let topics: Vec<Topic> = topics.collect();
        let (wake, woken) = sync_channel(1);
        Self {
            slots: topics.iter().map(|_| Latest::new(QUEUE)).collect(),
            counts: Mutex::new(
                topics
                    .iter()
                    .map(|t| (*t, TopicCounts::default()))
                    .collect(),
            ),
            transit: Mutex::new(topics.iter().map(|t| (*t, transit_histogram())).collect()),
            topics,
            wake,
            woken: Mutex::new(Some(woken)),
            clock,
            same_clock,
            fixed_offset_ns,
            max_transit_ns,
        }
    }

    /// The transit of the accepted frames, per topic.
    pub fn transit(&self) -> BTreeMap<&'static str, HistogramSummary> {
        let h = self.transit.lock().unwrap_or_else(|e| e.into_inner());
        self.topics
            .iter()
            .map(|t| {
                (
                    t.suffix(),
                    h.get(t).map(HistogramSummary::of).unwrap_or_default(),
                )
            })
            .collect()
    }

    /// The offset (peer − this run clock, ns) incoming stamps are mapped with now: 0 on one
    /// clock, the join's on the joining side, the steered run clock's reference on a plant
    /// side that steers (the offset it holds), else the live estimate (None until the first).
    fn map_offset_now(&self) -> Option<f64> {
        if self.same_clock {
            return Some(0.0);
        }
        if let Some(o) = self.fixed_offset_ns {
            return Some(o);
        }
        let c = clock::lock(&self.clock);
        c.discipline
            .map(|d| d.reference_offset_ns)
            .or_else(|| c.run_offset_now())
    }

    /// The live estimate of the run clocks' offset (what a frame's transit is judged with: a
    /// fixed offset drifts away from the true one when the plant side runs free).
    fn live_offset_now(&self) -> Option<f64> {
        if self.same_clock {
            return Some(0.0);
        }
        clock::lock(&self.clock)
            .run_offset_now()
            .or(self.fixed_offset_ns)
    }

    pub fn wants(&self, topic: Topic) -> bool {
        self.topics.contains(&topic)
    }

    fn counts(&self) -> std::sync::MutexGuard<'_, HashMap<Topic, TopicCounts>> {
        self.counts.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A frame from the link (on a Zenoh thread): its header checked, then into the slot.
    pub fn offer(&self, topic: Topic, bytes: &[u8], run_id: u64) {
        let Some(i) = self.topics.iter().position(|t| *t == topic) else {
            return;
        };
        let checked = frame::header(bytes, run_id).and_then(|h| {
            if frame::topic_of(&h) == Some(topic) {
                Ok(h)
            } else {
                Err(FrameError::Topic {
                    got: h.topic,
                    want: topic.suffix(),
                    want_index: frame::topic_index(topic),
                })
            }
        });
        // Before the first estimate the transit is the raw stamp difference.
        let offset = self.live_offset_now().unwrap_or(0.0);
        let mut counts = self.counts();
        let c = counts.entry(topic).or_default();
        match checked {
            Ok(h) => {
                c.frames += 1;
                // Gaps in the sender's sequence: frames the link lost.
                if let Some(prev) = c.last_seq {
                    c.gaps += h.relay_seq.saturating_sub(prev + 1);
                }
                c.last_seq = Some(h.relay_seq);
                let transit =
                    (rt_runtime::now_ns() as f64 - (h.relay_ns as f64 - offset)).round() as i64;
                c.last_transit_ns = transit;
                c.max_transit_seen_ns = c.max_transit_seen_ns.max(transit);
                // What sat in the network's buffers through an outage describes the past:
                // published, it would be judged late (a data-triggered cycle measures its
                // lateness from the sample's publication) and crowd out the fresh samples.
                if transit > self.max_transit_ns {
                    c.expired += 1;
                    return;
                }
                c.max_transit_ns = c.max_transit_ns.max(transit);
                drop(counts);
                if let Some(h) = self
                    .transit
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .get_mut(&topic)
                {
                    h.saturating_record(transit.max(0) as u64);
                }
                self.slots[i].put(bytes.to_vec());
                // Full: the publisher is already due to wake.
                let _ = self.wake.try_send(());
            }
            Err(e) => c.refused.count(&e),
        }
    }
}

/// One local publisher of an incoming topic.
trait LocalPublish {
    /// Publishes the frame's message, its stamps moved by `map` when given; true when its
    /// readers are to be woken.
    fn publish(
        &mut self,
        frame: &[u8],
        run_id: u64,
        map: Option<&dyn Fn(u64) -> u64>,
        c: &mut TopicCounts,
    ) -> bool;
    /// Wakes the topic's data-triggered readers (after the whole pass was published).
    fn notify(&self);
}

struct Pub<M: Message> {
    port: Publisher<Transport, M, ()>,
    notify: Option<Notifier<Transport>>,
}

impl<M: Message + bytemuck::Pod + Restamp> LocalPublish for Pub<M> {
    fn publish(
        &mut self,
        bytes: &[u8],
        run_id: u64,
        map: Option<&dyn Fn(u64) -> u64>,
        c: &mut TopicCounts,
    ) -> bool {
        match frame::decode::<M>(bytes, run_id) {
            Ok((_, mut m)) => {
                if let Some(map) = map {
                    m.restamp(map);
                }
                // Published on this host now: a data-triggered reader's lateness (and its
                // deadline) is its own wake-up after the sample reached its bus, as with a
                // local publisher; the link's transit is the bridge's to report. The stamp
                // (the instant the sample describes) is the sender's, mapped.
                m.header_mut().publish_ns = rt_runtime::now_ns();
                if self.port.send_copy(m).is_ok() {
                    c.published += 1;
                    return self.notify.is_some();
                }
                c.send_errors += 1;
            }
            Err(e) => c.refused.count(&e),
        }
        false
    }

    fn notify(&self) {
        if let Some(n) = &self.notify {
            let _ = n.notify();
        }
    }
}

fn local_pub<M: Message + bytemuck::Pod + Restamp>(
    node: &Node<Transport>,
    names: &ServiceNames,
) -> Result<Box<dyn LocalPublish>> {
    let port = publisher(&open_service::<_, M>(node, names)?)?;
    let notify = if notifies(M::TOPIC) {
        Some(notifier(&open_event(node, names, M::TOPIC)?)?)
    } else {
        None
    };
    Ok(Box::new(Pub::<M> { port, notify }))
}

/// `$f::<M>(args)` with `M` the message type of `$topic`, for every relayed topic.
macro_rules! by_topic {
    ($topic:expr, $f:ident ( $($a:expr),* )) => {
        match $topic {
            Topic::Truth => $f::<TruthState>($($a),*),
            Topic::Imu => $f::<ImuSample>($($a),*),
            Topic::Gps => $f::<GpsSample>($($a),*),
            Topic::Measured => $f::<StateMeasurement>($($a),*),
            Topic::Baro => $f::<BaroSample>($($a),*),
            Topic::Motor => $f::<MotorCommand>($($a),*),
            Topic::Telemetry => $f::<ControllerTelemetry>($($a),*),
            Topic::Cycle => $f::<CycleRecord>($($a),*),
            t => anyhow::bail!("topic {t:?} is not relayed"),
        }
    };
}

fn local_pub_of(
    topic: Topic,
    node: &Node<Transport>,
    names: &ServiceNames,
) -> Result<Box<dyn LocalPublish>> {
    by_topic!(topic, local_pub(node, names))
}

/// The incoming thread: waits for frames, publishes the newest of each topic locally, and at
/// the stop returns the counts.
/// `ready` is told once the local ports exist (so no frame waits on their set-up).
pub fn publish_incoming(
    env: &RunEnv,
    incoming: &Incoming,
    stop: &StopFlag,
    ready: SyncSender<()>,
) -> Result<BTreeMap<&'static str, TopicCounts>> {
    let woken = incoming
        .woken
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .take()
        .context("the incoming thread started twice")?;
    let node = env
        .node("quad-bridge-in", msgs::Role::Child)
        .context("iceoryx2 node")?;
    let mut ports = incoming
        .topics
        .iter()
        .map(|t| local_pub_of(*t, &node, env.names()))
        .collect::<Result<Vec<_>>>()?;
    // This host's run clock, for its processes (only a steering plant side changes it).
    let mut run_clock = RunClockPublisher::new(&node, env.names(), env.run_id())?;
    let _ = ready.send(());
    let run_id = env.run_id();
    let mut wake = vec![false; ports.len()];
    let mut pass: Vec<(u64, usize, Vec<u8>)> = Vec::with_capacity(64);
    let mut c = vec![TopicCounts::default(); ports.len()];
    while !stop.is_set() {
        // The timeout only bounds how late the stop is seen (and a new run-clock line).
        let _ = woken.recv_timeout(Duration::from_millis(50));
        run_clock.publish_if_changed();
        // Everything pending is published before any reader is woken: the sensors publish a
        // GPS fix before the IMU sample of the same instant, and a data-triggered controller
        // woken by the IMU must find the fix there, as on one host.
        // One offset for the pass; none known yet across hosts: the frames cannot be judged
        // on this clock and are dropped (counted).
        let offset = incoming.map_offset_now();
        // One clock: the stamps cross as they are.
        let map = offset.filter(|_| !incoming.same_clock).map(peer_to_local);
        c.fill(TopicCounts::default());
        // Every topic's pending frames, published in the order their sender published them
        // (the message's own publish_ns): each gets this host's publication instant, and the
        // controller's estimator merges GPS, IMU and barometer by it.
        pass.clear();
        for (i, cs) in c.iter_mut().enumerate() {
            while let Some(bytes) = incoming.slots[i].take() {
                if offset.is_none() {
                    cs.unsynced += 1;
                    continue;
                }
                pass.push((frame::message_publish_ns(&bytes).unwrap_or(0), i, bytes));
            }
        }
        // Stable: a topic's own frames keep their arrival order.
        pass.sort_by_key(|(p, _, _)| *p);
        for (_, i, bytes) in pass.drain(..) {
            wake[i] |= ports[i].publish(
                &bytes,
                run_id,
                map.as_ref().map(|m| m as &dyn Fn(u64) -> u64),
                &mut c[i],
            );
        }
        // Merged after publishing: a Zenoh callback never waits on a local publish.
        let mut counts = incoming.counts();
        for (i, cs) in c.iter().enumerate() {
            let t = counts.entry(incoming.topics[i]).or_default();
            t.published += cs.published;
            t.send_errors += cs.send_errors;
            t.unsynced += cs.unsynced;
            t.refused.add(&cs.refused);
        }
        drop(counts);
        for (i, port) in ports.iter().enumerate() {
            if std::mem::take(&mut wake[i]) {
                port.notify();
            }
        }
    }
    let counts = incoming.counts();
    Ok(incoming
        .topics
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let mut c = counts.get(t).copied().unwrap_or_default();
            c.overwritten = incoming.slots[i].counts().overwritten;
            (t.suffix(), c)
        })
        .collect())
}

/// Publishes this host's run-clock line on `run_clock` when it changes.
struct RunClockPublisher {
    port: Publisher<Transport, RunClockOffset, ()>,
    run_id: u64,
    seq: u64,
    last: RunOffset,
}

impl RunClockPublisher {
    fn new(node: &Node<Transport>, names: &ServiceNames, run_id: u64) -> Result<Self> {
        Ok(Self {
            port: publisher(&open_service::<_, RunClockOffset>(node, names)?)?,
            run_id,
            seq: 0,
            last: RunOffset::default(),
        })
    }

    fn publish_if_changed(&mut self) {
        let line = rt_runtime::clock::run_offset();
        if line == self.last || line.anchor_host_ns == 0 {
            return;
        }
        let now = rt_runtime::now_ns();
        let m = RunClockOffset {
            header: msgs::Header::new(self.run_id, self.seq, now, now),
            line,
        };
        if self.port.send_copy(m).is_ok() {
            self.seq += 1;
            self.last = line;
        }
    }
}

/// One local subscriber of an outgoing topic.
trait LocalDrain {
    fn drain(
        &mut self,
        run_id: u64,
        buf: &mut Vec<u8>,
        send: &mut dyn FnMut(Topic, Vec<u8>) -> bool,
    );
    fn counts(&self) -> TopicCounts;
    fn topic(&self) -> Topic;
}

struct Sub<M: Message> {
    port: Subscriber<Transport, M, ()>,
    seq: u64,
    counts: TopicCounts,
}

impl<M: Message + bytemuck::Pod> LocalDrain for Sub<M> {
    fn drain(
        &mut self,
        run_id: u64,
        buf: &mut Vec<u8>,
        send: &mut dyn FnMut(Topic, Vec<u8>) -> bool,
    ) {
        while let Ok(Some(s)) = self.port.receive() {
            frame::encode(s.payload(), run_id, self.seq, rt_runtime::now_ns(), buf);
            self.seq += 1;
            if send(M::TOPIC, buf.clone()) {
                self.counts.frames += 1;
            } else {
                self.counts.send_errors += 1;
            }
        }
    }

    fn counts(&self) -> TopicCounts {
        self.counts
    }

    fn topic(&self) -> Topic {
        M::TOPIC
    }
}

fn local_sub<M: Message + bytemuck::Pod>(
    node: &Node<Transport>,
    names: &ServiceNames,
) -> Result<Box<dyn LocalDrain>> {
    Ok(Box::new(Sub::<M> {
        port: subscriber(&open_service::<_, M>(node, names)?)?,
        seq: 0,
        counts: TopicCounts::default(),
    }))
}

/// The outgoing side: this side's topics, drained on the main thread.
pub struct Outgoing {
    subs: Vec<Box<dyn LocalDrain>>,
    buf: Vec<u8>,
    /// The events of the sent topics whose publishers notify: the bridge sleeps on them (an
    /// IMU sample leaves when it is published, not at the next poll).
    listeners: Vec<Listener<Transport>>,
    fds: Vec<libc::pollfd>,
}

impl Outgoing {
    pub fn new(
        node: &Node<Transport>,
        names: &ServiceNames,
        topics: impl Iterator<Item = Topic>,
    ) -> Result<Self> {
        let topics: Vec<Topic> = topics.collect();
        let subs = topics
            .iter()
            .map(|&t| -> Result<Box<dyn LocalDrain>> { by_topic!(t, local_sub(node, names)) })
            .collect::<Result<Vec<_>>>()?;
        let listeners = topics
            .iter()
            .filter(|t| notifies(**t))
            .map(|&t| Ok(listener(&open_event(node, names, t)?)?))
            .collect::<Result<Vec<_>>>()?;
        let fds = listeners
            .iter()
            .map(|l| libc::pollfd {
                // SAFETY: the listener's own descriptor, alive as long as the listener (both
                // are this struct's).
                fd: unsafe { l.file_descriptor().native_handle() },
                events: libc::POLLIN,
                revents: 0,
            })
            .collect();
        Ok(Self {
            subs,
            buf: Vec::with_capacity(1024),
            listeners,
            fds,
        })
    }

    /// Sleeps until a notifying topic is published or `timeout` has passed (the topics that
    /// do not notify are polled at that rate), and consumes the events.
    pub fn wait(&mut self, timeout: Duration) {
        if self.fds.is_empty() {
            std::thread::sleep(timeout);
            return;
        }
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: `fds` is a valid array of pollfd of its length, ts a valid timespec, no
        // signal mask change. A signal or an error ends the wait early: the caller drains and
        // waits again.
        unsafe {
            libc::ppoll(
                self.fds.as_mut_ptr(),
                self.fds.len() as libc::nfds_t,
                &ts,
                std::ptr::null(),
            )
        };
        for l in &self.listeners {
            let _ = l.try_wait(|_| {});
        }
    }

    /// Sends every sample received since the last call; `send(topic, frame)` says whether it
    /// went out.
    pub fn drain(&mut self, run_id: u64, mut send: impl FnMut(Topic, Vec<u8>) -> bool) {
        for s in &mut self.subs {
            s.drain(run_id, &mut self.buf, &mut send);
        }
    }

    pub fn counts(&self) -> BTreeMap<&'static str, TopicCounts> {
        self.subs
            .iter()
            .map(|s| (s.topic().suffix(), s.counts()))
            .collect()
    }
}
