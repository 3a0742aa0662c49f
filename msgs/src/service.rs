//! The one place services and ports are built, so every process asks for the same QoS.
//!
//! On open iceoryx2 treats the requested values as minimums and requires an exact match of
//! `enable_safe_overflow`: a process asking for more than the creator did would fail to open.
//! Building every service from [`open_service`] makes the request identical everywhere.

use crate::header::Message;
use crate::names::{ServiceNames, Topic};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use thiserror::Error;

/// Service-level QoS of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a subscriber can hold unread: sized for the longest reader stall at the
    /// publisher's rate (the VM stalls up to ~200 ms).
    pub subscriber_max_buffer_size: usize,
    /// A late subscriber gets the newest sample at once.
    pub history_size: usize,
    pub subscriber_max_borrowed_samples: usize,
    /// 2 where one is expected: a restarted publisher can appear before the dead one is
    /// cleaned up.
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    /// A full buffer overwrites the oldest sample instead of blocking the publisher (an RT
    /// loop must never block on a slow reader); `seq` shows the loss.
    pub safe_overflow: bool,
}

impl Topic {
    pub fn qos(self) -> Qos {
        let base = Qos {
            subscriber_max_buffer_size: 64,
            history_size: 1,
            subscriber_max_borrowed_samples: 2,
            max_publishers: 2,
            max_subscribers: 8,
            max_nodes: 16,
            safe_overflow: true,
        };
        match self {
            // 1 kHz: 256 samples = 256 ms of reader stall.
            Topic::Truth => Qos {
                subscriber_max_buffer_size: 256,
                ..base
            },
            Topic::Motor => base,
            // The controller's inputs keep their whole buffer as history: a restarted
            // controller receives the samples its dead predecessor missed (0.64 s of a
            // 100 Hz IMU), so the resumed estimator integrates the restart gap instead of
            // guessing across it (a vehicle the rotor cut set tumbling turned 0.5-2 rad).
            Topic::Imu | Topic::Measured => Qos {
                history_size: base.subscriber_max_buffer_size,
                ..base
            },
            // 50 Hz: 64 samples = 1.3 s of reader stall.
            Topic::Baro => Qos {
                history_size: base.subscriber_max_buffer_size,
                ..base
            },
            Topic::Gps => Qos {
                subscriber_max_buffer_size: 16,
                history_size: 16,
                ..base
            },
            // 100 Hz into the recorder, which may stall on file I/O.
            Topic::Telemetry => Qos {
                subscriber_max_buffer_size: 256,
                ..base
            },
            // One publisher per process.
            Topic::Health => Qos {
                max_publishers: 8,
                ..base
            },
            Topic::Control => Qos {
                subscriber_max_buffer_size: 8,
                ..base
            },
            // 100 Hz (more parts after a stall) into the recorder, which may stall on file I/O.
            Topic::Cycle => Qos {
                subscriber_max_buffer_size: 512,
                ..base
            },
            // A few a second; a process started later gets the newest at once (history).
            Topic::RunClock => Qos {
                subscriber_max_buffer_size: 4,
                max_subscribers: 16,
                ..base
            },
            // 32 KiB each: only the newest matters (a restarted controller's history sample).
            Topic::Checkpoint => Qos {
                subscriber_max_buffer_size: 2,
                max_subscribers: 4,
                ..base
            },
        }
    }
}

#[derive(Debug, Error, Clone, PartialEq, Eq)]
#[error("{what} for service {service:?}: {detail}")]
pub struct ServiceError {
    pub what: &'static str,
    pub service: String,
    pub detail: String,
}

fn err(what: &'static str, service: &str, detail: impl core::fmt::Display) -> ServiceError {
    ServiceError {
        what,
        service: service.to_string(),
        detail: detail.to_string(),
    }
}

/// Opens (or creates) the publish-subscribe service of `M`'s topic with the topic's QoS.
pub fn open_service<S: iceoryx2::service::Service, M: Message>(
    node: &Node<S>,
    names: &ServiceNames,
) -> Result<PubSubFactory<S, M, ()>, ServiceError> {
    let name = names.get(M::TOPIC);
    let q = M::TOPIC.qos();
    let service_name = ServiceName::new(name).map_err(|e| err("invalid name", name, e))?;
    node.service_builder(&service_name)
        .publish_subscribe::<M>()
        .subscriber_max_buffer_size(q.subscriber_max_buffer_size)
        .history_size(q.history_size)
        .subscriber_max_borrowed_samples(q.subscriber_max_borrowed_samples)
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .enable_safe_overflow(q.safe_overflow)
        .open_or_create()
        .map_err(|e| err("open_or_create", name, format!("{e:?}")))
}

/// Samples a publisher can have on loan at once: one being written while one is in flight.
pub const MAX_LOANS: usize = 2;

/// A publisher on `svc` with [`MAX_LOANS`] loans, its thread's handle pool already filled for
/// them ([`crate::prefill_publisher`]): with [`crate::Transport`] publishing on this thread
/// then never allocates. Create it on the thread that publishes, before the RT loop.
pub fn publisher<S: iceoryx2::service::Service, M: Message>(
    svc: &PubSubFactory<S, M, ()>,
) -> Result<Publisher<S, M, ()>, ServiceError> {
    let p = svc
        .publisher_builder()
        .max_loaned_samples(MAX_LOANS)
        .create()
        .map_err(|e| err("publisher", svc.name().as_str(), format!("{e:?}")))?;
    crate::transport::prefill_publisher(&p, MAX_LOANS)
        .map_err(|e| err("prefill", svc.name().as_str(), format!("{e:?}")))?;
    Ok(p)
}

/// A subscriber on `svc` with the topic's full buffer.
pub fn subscriber<S: iceoryx2::service::Service, M: Message>(
    svc: &PubSubFactory<S, M, ()>,
) -> Result<Subscriber<S, M, ()>, ServiceError> {
    svc.subscriber_builder()
        .buffer_size(M::TOPIC.qos().subscriber_max_buffer_size)
        .create()
        .map_err(|e| err("subscriber", svc.name().as_str(), format!("{e:?}")))
}

/// The event id a publisher notifies after sending data (the only one used).
pub const DATA_EVENT: usize = 1;

/// The event service beside `topic`'s publish-subscribe service (the same name, another
/// messaging pattern): the topic's publisher notifies after each send, so a reader can sleep
/// until data arrives (data-triggered cycles). Lifecycle events are off: a reader wakes for data
/// only.
pub fn open_event<S: iceoryx2::service::Service>(
    node: &Node<S>,
    names: &ServiceNames,
    topic: Topic,
) -> Result<EventFactory<S>, ServiceError> {
    let name = names.get(topic);
    let q = topic.qos();
    let service_name = ServiceName::new(name).map_err(|e| err("invalid name", name, e))?;
    node.service_builder(&service_name)
        .event()
        .max_notifiers(q.max_publishers)
        .max_listeners(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .open_or_create()
        .map_err(|e| err("open_or_create event", name, format!("{e:?}")))
}

/// The notifier a topic's publisher wakes its readers with.
pub fn notifier<S: iceoryx2::service::Service>(
    svc: &EventFactory<S>,
) -> Result<Notifier<S>, ServiceError> {
    svc.notifier_builder()
        .default_event_id(EventId::new(DATA_EVENT))
        .create()
        .map_err(|e| err("notifier", svc.name().as_str(), format!("{e:?}")))
}

/// The listener a data-triggered reader sleeps on.
pub fn listener<S: iceoryx2::service::Service>(
    svc: &EventFactory<S>,
) -> Result<Listener<S>, ServiceError> {
    svc.listener_builder()
        .create()
        .map_err(|e| err("listener", svc.name().as_str(), format!("{e:?}")))
}
