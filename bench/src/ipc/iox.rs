//! iceoryx2 roles: next-cycle read, event (WaitSet) wake-up and busy-poll subscribers; one
//! periodic publisher (which also notifies for the event variant).

use super::payload::Stamped;
use super::{apply_rt, iox_err, IpcError, IpcParams, PubOutcome, SubOutcome, Tally, Variant};
use crate::stats::{new_hist, Buckets};
use iceoryx2::node::Node;
use iceoryx2::prelude::*;
// The product's service type, so the bench measures what the processes use.
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use msgs::Transport;
use rt_runtime::{now_ns, PeriodicTimer};
use std::time::Duration;

/// Subscriber buffer: 64 samples, the product's IMU / motor topic QoS.
const BUFFER: usize = 64;

fn node(p: &IpcParams, role: &str) -> Result<Node<Transport>, IpcError> {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(p.iox_prefix.as_bytes()).map_err(|e| iox_err("prefix", e))?;
    if let Some(root) = &p.iox_root {
        let path = Path::new(root.as_bytes()).map_err(|e| iox_err("root path", e))?;
        cfg.global.set_root_path(&path);
    }
    let name = NodeName::new(role).map_err(|e| iox_err("node name", e))?;
    NodeBuilder::new()
        .name(&name)
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Transport>()
        .map_err(|e| iox_err("node", e))
}

fn service<T: Stamped>(
    node: &Node<Transport>,
    p: &IpcParams,
) -> Result<PubSubFactory<Transport, T, ()>, IpcError> {
    let name = ServiceName::new(&p.service).map_err(|e| iox_err("service name", e))?;
    node.service_builder(&name)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(BUFFER)
        .history_size(0)
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(4)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| iox_err("publish_subscribe service", e))
}

fn event_service(
    node: &Node<Transport>,
    p: &IpcParams,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Transport>, IpcError> {
    let name = ServiceName::new(&p.service).map_err(|e| iox_err("service name", e))?;
    node.service_builder(&name)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .open_or_create()
        .map_err(|e| iox_err("event service", e))
}

pub fn run_subscriber(p: &IpcParams, ready: &mut dyn FnMut(&str)) -> Result<SubOutcome, IpcError> {
    crate::with_payload_type!(p.payload, subscriber, p, ready)
}

pub fn run_publisher(p: &IpcParams, linger: &mut dyn FnMut()) -> Result<PubOutcome, IpcError> {
    crate::with_payload_type!(p.payload, publisher, p, linger)
}

type Sub<T> = iceoryx2::port::subscriber::Subscriber<Transport, T, ()>;

/// The product's way: wake half a period after the publisher and drain. Returns (timed out,
/// empty cycles, cycles with more than one sample).
fn next_cycle_loop<T: Stamped>(
    p: &IpcParams,
    sub: &Sub<T>,
    tally: &mut Tally,
    deadline: u64,
) -> Result<(bool, u64, u64), IpcError> {
    let (mut timed_out, mut empty, mut multi) = (false, 0u64, 0u64);
    let mut timer = PeriodicTimer::starting_at(p.start_ns + p.period_ns / 2, p.period_ns)?;
    while !tally.done() {
        let w = timer.wait_next();
        let mut got = 0u32;
        while let Some(s) = sub.receive().map_err(|e| iox_err("receive", e))? {
            let t1 = now_ns();
            let (seq, t0) = s.payload().read();
            drop(s);
            tally.observe(seq, t0, t1, Some(w.woke_ns));
            got += 1;
        }
        match got {
            0 => empty += 1,
            1 => {}
            _ => multi += 1,
        }
        if now_ns() > deadline {
            timed_out = !tally.done();
            break;
        }
    }
    Ok((timed_out, empty, multi))
}

/// Sleep in a WaitSet on the event the publisher notifies after each send. Returns whether
/// it timed out.
fn event_loop<T: Stamped>(
    sub: &Sub<T>,
    listener: &iceoryx2::port::listener::Listener<Transport>,
    tally: &mut Tally,
    deadline: u64,
) -> Result<bool, IpcError> {
    let mut timed_out = false;
    let ws = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Transport>()
        .map_err(|e| iox_err("waitset", e))?;
    let guard = ws
        .attach_notification(listener)
        .map_err(|e| iox_err("attach", e))?;
    let mut failure = None;
    while !tally.done() {
        let now = now_ns();
        if now > deadline {
            timed_out = true;
            break;
        }
        let wait = Duration::from_nanos((deadline - now).min(100_000_000));
        ws.wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&guard) {
                    let _ = listener.try_wait(|_| {});
                    loop {
                        match sub.receive() {
                            Ok(Some(s)) => {
                                let t1 = now_ns();
                                let (seq, t0) = s.payload().read();
                                drop(s);
                                tally.observe(seq, t0, t1, None);
                            }
                            Ok(None) => break,
                            Err(e) => {
                                failure = Some(iox_err("receive", e));
                                return CallbackProgression::Stop;
                            }
                        }
                    }
                }
                CallbackProgression::Continue
            },
            wait,
        )
        .map_err(|e| iox_err("wait", e))?;
        if let Some(e) = failure.take() {
            return Err(e);
        }
    }
    Ok(timed_out)
}

/// Spin on `receive` (SCHED_OTHER). Returns whether it timed out.
fn busy_poll_loop<T: Stamped>(
    p: &IpcParams,
    sub: &Sub<T>,
    tally: &mut Tally,
    deadline: u64,
) -> Result<bool, IpcError> {
    let mut timed_out = false;
    // Nothing is sent before `start_ns`: sleep until one period before it, so that the
    // spinning (nice -20) does not take the CPU time the publisher needs to start —
    // with autogroup scheduling it would starve the whole session, publisher included,
    // which an emulated (qemu-user) publisher then cannot start in time.
    rt_runtime::timer::sleep_until_ns(p.start_ns.saturating_sub(p.period_ns));
    let mut spins = 0u32;
    while !tally.done() {
        match sub.receive().map_err(|e| iox_err("receive", e))? {
            Some(s) => {
                let t1 = now_ns();
                let (seq, t0) = s.payload().read();
                drop(s);
                tally.observe(seq, t0, t1, None);
            }
            None => {
                std::hint::spin_loop();
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(4096) && now_ns() > deadline {
                    timed_out = true;
                    break;
                }
            }
        }
    }
    Ok(timed_out)
}

fn subscriber<T: Stamped>(
    p: &IpcParams,
    ready: &mut dyn FnMut(&str),
) -> Result<SubOutcome, IpcError> {
    let node = node(p, "quad-bench-sub")?;
    let svc = service::<T>(&node, p)?;
    let sub = svc
        .subscriber_builder()
        .buffer_size(BUFFER)
        .create()
        .map_err(|e| iox_err("subscriber", e))?;
    let events = if p.variant == Variant::IoxEvent {
        let ev = event_service(&node, p)?;
        Some(
            ev.listener_builder()
                .create()
                .map_err(|e| iox_err("listener", e))?,
        )
    } else {
        None
    };
    let rt = apply_rt(p, p.variant.busy_poll())?;
    let mut notes = Vec::new();
    if p.variant.busy_poll() {
        notes.push("busy-poll subscriber runs SCHED_OTHER (spinning under SCHED_FIFO would trip RT throttling)".into());
    }
    ready("");
    let mut tally = Tally::new(p);
    let deadline = p.sub_deadline_ns();
    let (timed_out, empty, multi) = match (p.variant, events) {
        (Variant::IoxNextCycle, _) => next_cycle_loop(p, &sub, &mut tally, deadline)?,
        (Variant::IoxEvent, Some(listener)) => {
            (event_loop(&sub, &listener, &mut tally, deadline)?, 0, 0)
        }
        (Variant::IoxBusyPoll, _) => (busy_poll_loop(p, &sub, &mut tally, deadline)?, 0, 0),
        (v, _) => {
            return Err(IpcError::Params(format!(
                "{} is not an iceoryx2 variant",
                v.name()
            )))
        }
    };
    let mut out = tally.outcome(rt, p.variant == Variant::IoxNextCycle, timed_out);
    out.empty_cycles = empty;
    out.multi_cycles = multi;
    out.notes = notes;
    Ok(out)
}

fn publisher<T: Stamped>(p: &IpcParams, linger: &mut dyn FnMut()) -> Result<PubOutcome, IpcError> {
    let node = node(p, "quad-bench-pub")?;
    let svc = service::<T>(&node, p)?;
    let publisher = svc
        .publisher_builder()
        .max_loaned_samples(2)
        .create()
        .map_err(|e| iox_err("publisher", e))?;
    let notifier = if p.variant == Variant::IoxEvent {
        let ev = event_service(&node, p)?;
        Some(
            ev.notifier_builder()
                .create()
                .map_err(|e| iox_err("notifier", e))?,
        )
    } else {
        None
    };
    // The subscriber is created before it reports ready; wait a little in case of a race.
    let wait_until = now_ns() + 2_000_000_000;
    while svc.dynamic_config().number_of_subscribers() == 0 {
        if now_ns() > wait_until {
            return Err(IpcError::Params(format!(
                "no subscriber on {} after 2 s",
                p.service
            )));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let rt = apply_rt(p, false)?;
    let mut send = new_hist();
    let mut timer = PeriodicTimer::starting_at(p.start_ns, p.period_ns)?;
    let mut msg = T::blank();
    let mut undelivered = 0;
    let mut skipped = 0;
    for k in 0..p.total() {
        let w = timer.wait_next();
        skipped += w.skipped;
        let t0 = now_ns();
        msg.stamp(k, t0);
        let sample = publisher
            .loan_uninit()
            .map_err(|e| iox_err("loan", e))?
            .write_payload(msg);
        let delivered = sample.send().map_err(|e| iox_err("send", e))?;
        if let Some(n) = &notifier {
            n.notify().map_err(|e| iox_err("notify", e))?;
        }
        let t1 = now_ns();
        if k >= p.warmup {
            send.saturating_record(t1.saturating_sub(t0).max(1));
            if delivered == 0 {
                undelivered += 1;
            }
        }
    }
    linger();
    Ok(PubOutcome {
        rt,
        send: Buckets::of(&send),
        sent: p.count,
        undelivered,
        skipped_periods: skipped,
    })
}
