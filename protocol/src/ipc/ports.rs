//! Ports: one sending half ([`Tx`]: publisher and notifier) and one receiving half ([`Rx`]:
//! subscriber and listener) per channel, the service builders both sides share, and how
//! each side obtains its ports (the coordinator creates the services, a node opens them).

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::event::EventCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeCreateError;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2_bb_posix::signal::SignalHandler;

use super::{logging, Svc, EVENT_NOTIFIER_DEAD, EVENT_SENT};
use crate::coordinator_to_node::PredictionHeader;
use crate::naming::{run_config, RunId};
use crate::node_to_coordinator::ResponseHeader;
use crate::{IpcKind, LinkError};

/// Receive buffer per subscriber: one round sends one message per channel, so 2 never
/// overflows in normal operation (safe overflow drops the oldest otherwise, never blocks).
const BUFFER: usize = 2;
/// Samples a subscriber may hold: the one the user processes, one queued, one arriving.
const BORROWED: usize = 3;
/// Nodes per service: coordinator + node, plus room for a dead one not yet cleaned up.
const MAX_NODES: usize = 4;

/// Payload element types of our services.
pub(super) trait Elem: core::fmt::Debug + Copy + ZeroCopySend + 'static {}
impl Elem for f64 {}
impl Elem for u8 {}

/// User header types of our services.
pub(super) trait Hdr: core::fmt::Debug + Copy + Default + ZeroCopySend + 'static {}
impl Hdr for () {}
impl Hdr for PredictionHeader {}
impl Hdr for ResponseHeader {}
impl Hdr for crate::plant::PlantHeader {}

/// The sending half of a channel.
#[derive(Debug)]
pub(super) struct Tx<T: Elem, H: Hdr> {
    pub(super) name: String,
    /// `None` only while [`super::NodeLink::set_response_capacity`] replaces it (services
    /// allow one publisher, so the old one goes before the new one is created).
    pub(super) publisher: Option<Publisher<Svc, [T], H>>,
    notifier: Notifier<Svc>,
    pub(super) capacity: usize,
}

/// The receiving half of a channel.
#[derive(Debug)]
pub(super) struct Rx<T: Elem, H: Hdr> {
    pub(super) name: String,
    subscriber: Subscriber<Svc, [T], H>,
    pub(super) listener: Listener<Svc>,
}

impl<T: Elem, H: Hdr> Tx<T, H> {
    /// Sends `data` under `header`, then wakes the receiver.
    pub(super) fn send(&self, header: H, data: &[T]) -> Result<(), LinkError> {
        if data.len() > self.capacity {
            return Err(LinkError::PayloadTooLarge {
                service: self.name.clone(),
                len: data.len(),
                capacity: self.capacity,
            });
        }
        let publisher = self
            .publisher
            .as_ref()
            .ok_or_else(|| LinkError::NoPublisher {
                service: self.name.clone(),
            })?;
        let mut sample = publisher
            .loan_slice_uninit(data.len())
            .map_err(|e| LinkError::ipc(format!("loan on {}", self.name), e))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(data);
        sample
            .send()
            .map_err(|e| LinkError::ipc(format!("send on {}", self.name), e))?;
        self.wake()
    }

    /// Notifies the event service without sending a sample (wakes the receiver).
    pub(super) fn wake(&self) -> Result<(), LinkError> {
        self.notifier
            .notify_with_custom_event_id(EVENT_SENT)
            .map(|_| ())
            .map_err(|e| LinkError::ipc(format!("notify on {}", self.name), e))
    }
}

impl<T: Elem, H: Hdr> Rx<T, H> {
    /// Hands every queued sample to `each`, oldest first, until none is left.
    pub(super) fn drain(&self, mut each: impl FnMut(Sample<Svc, [T], H>)) -> Result<(), LinkError> {
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => each(sample),
                Ok(None) => return Ok(()),
                Err(e) => return Err(LinkError::ipc(format!("receive on {}", self.name), e)),
            }
        }
    }
}

/// Consumes the pending notifications of `listener`; true if one reports a dead notifier.
pub(super) fn consume(listener: &Listener<Svc>, name: &str) -> Result<bool, LinkError> {
    let mut dead = false;
    listener
        .try_wait(|activation| dead |= activation.id == EVENT_NOTIFIER_DEAD)
        .map_err(|e| LinkError::ipc(format!("try_wait on {name}"), e))?;
    Ok(dead)
}

// Service settings live in one place per kind, used by both sides (create and open), so that
// the services the two sides see are identical.

pub(super) fn pubsub_builder<T: Elem, H: Hdr>(
    node: &Node<Svc>,
    name: &ServiceName,
) -> iceoryx2::service::builder::publish_subscribe::Builder<[T], H, Svc> {
    node.service_builder(name)
        .publish_subscribe::<[T]>()
        .user_header::<H>()
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(MAX_NODES)
        .history_size(0)
        .subscriber_max_buffer_size(BUFFER)
        .subscriber_max_borrowed_samples(BORROWED)
        .enable_safe_overflow(true)
}

pub(super) fn event_builder(
    node: &Node<Svc>,
    name: &ServiceName,
) -> iceoryx2::service::builder::event::Builder<Svc> {
    node.service_builder(name)
        .event()
        .max_notifiers(2)
        .max_listeners(2)
        .max_nodes(MAX_NODES)
        .notifier_dead_event(EVENT_NOTIFIER_DEAD)
}

pub(super) fn iox_name(name: &str) -> Result<ServiceName, LinkError> {
    ServiceName::new(name).map_err(|e| LinkError::ipc(format!("service name {name}"), e))
}

/// The iceoryx2 node `name` of `run`, with the run's config.
///
/// Installs iceoryx2's SIGINT/SIGTERM handler first (iceoryx2 itself does so only in its
/// first wait): a signal from then on is a termination request that the process's waits
/// see, so it ends through its cleanup instead of being killed half-way through creating
/// its node (which left an empty node folder in iceoryx2's root). A request that came
/// before or during the creation gives `Err(Interrupted)`, the node removed again.
pub(super) fn make_node(run: &RunId, name: &str) -> Result<Node<Svc>, LinkError> {
    logging::install(Some(name));
    if SignalHandler::termination_requested() {
        return Err(LinkError::Interrupted);
    }
    let node_name =
        NodeName::new(name).map_err(|e| LinkError::ipc(format!("node name {name}"), e))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&run_config(run))
        .create::<Svc>()
        .map_err(|e| LinkError::ipc(format!("create node {name} of run {run}"), e))?;
    check_termination(&node)?;
    Ok(node)
}

/// Installs iceoryx2's SIGINT/SIGTERM handler (and its log bridge) now. A process that
/// also handles the signals itself (with `signal-hook`, which calls the handler that was
/// there before its own) installs this one first, so that both see every signal.
pub fn install_signal_handler() {
    logging::install(None);
    let _ = SignalHandler::termination_requested();
}

/// Whether SIGINT or SIGTERM arrived since [`install_signal_handler`].
pub fn termination_requested() -> bool {
    SignalHandler::termination_requested()
}

/// `Err(Interrupted)` if a termination request is pending: iceoryx2 calls that a signal
/// interrupted fail with an error of their own.
pub(super) fn check_termination(node: &Node<Svc>) -> Result<(), LinkError> {
    match node.wait(Duration::ZERO) {
        Ok(()) => Ok(()),
        Err(_) => Err(LinkError::Interrupted),
    }
}

fn pubsub_created(name: &str, e: PublishSubscribeCreateError) -> LinkError {
    let kind = match e {
        PublishSubscribeCreateError::AlreadyExists => IpcKind::AlreadyExists,
        _ => IpcKind::Other,
    };
    LinkError::ipc_kind(format!("create service {name}"), kind, e)
}

fn event_created(name: &str, e: EventCreateError) -> LinkError {
    let kind = match e {
        EventCreateError::AlreadyExists => IpcKind::AlreadyExists,
        _ => IpcKind::Other,
    };
    LinkError::ipc_kind(format!("create event service {name}"), kind, e)
}

/// How the coordinator side obtains a sending service: create it (it must not exist yet).
pub(super) fn create_tx<T: Elem, H: Hdr>(
    node: &Node<Svc>,
    name: &str,
    capacity: usize,
) -> Result<Tx<T, H>, LinkError> {
    let iox = iox_name(name)?;
    let pubsub = pubsub_builder::<T, H>(node, &iox)
        .create()
        .map_err(|e| pubsub_created(name, e))?;
    let event = event_builder(node, &iox)
        .create()
        .map_err(|e| event_created(name, e))?;
    tx_ports(name, &pubsub, &event, capacity)
}

/// How the coordinator side obtains a receiving service: create it, its subscriber first.
pub(super) fn create_rx<T: Elem, H: Hdr>(
    node: &Node<Svc>,
    name: &str,
) -> Result<Rx<T, H>, LinkError> {
    // The subscriber exists before the event service does: a peer that can open the
    // event service (it opens it last) never publishes into a service without our
    // subscriber, so its first message cannot be lost. Its first notification can still
    // come before our listener exists; the waits therefore also drain without one.
    let iox = iox_name(name)?;
    let pubsub = pubsub_builder::<T, H>(node, &iox)
        .create()
        .map_err(|e| pubsub_created(name, e))?;
    let subscriber = subscriber(name, &pubsub)?;
    let event = event_builder(node, &iox)
        .create()
        .map_err(|e| event_created(name, e))?;
    Ok(Rx {
        name: name.to_owned(),
        subscriber,
        listener: listener(name, &event)?,
    })
}

/// The sending half on services already obtained, its publisher sized for `capacity`.
pub(super) fn tx_ports<T: Elem, H: Hdr>(
    name: &str,
    pubsub: &PubSubFactory<Svc, [T], H>,
    event: &EventFactory<Svc>,
    capacity: usize,
) -> Result<Tx<T, H>, LinkError> {
    // A zero-length slice cannot be sized; a capacity of 1 costs nothing.
    let capacity = capacity.max(1);
    let publisher = sized_publisher(name, pubsub, capacity)?;
    let notifier = event
        .notifier_builder()
        .default_event_id(EVENT_SENT)
        .create()
        .map_err(|e| LinkError::ipc(format!("create notifier on {name}"), e))?;
    Ok(Tx {
        name: name.to_owned(),
        publisher: Some(publisher),
        notifier,
        capacity,
    })
}

/// A publisher with room for `capacity` elements per sample.
pub(super) fn sized_publisher<T: Elem, H: Hdr>(
    name: &str,
    pubsub: &PubSubFactory<Svc, [T], H>,
    capacity: usize,
) -> Result<Publisher<Svc, [T], H>, LinkError> {
    pubsub
        .publisher_builder()
        .initial_max_slice_len(capacity)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(1)
        .create()
        .map_err(|e| LinkError::ipc(format!("create publisher on {name}"), e))
}

/// The receiving half on services already obtained.
pub(super) fn rx_ports<T: Elem, H: Hdr>(
    name: &str,
    pubsub: &PubSubFactory<Svc, [T], H>,
    event: &EventFactory<Svc>,
) -> Result<Rx<T, H>, LinkError> {
    Ok(Rx {
        name: name.to_owned(),
        subscriber: subscriber(name, pubsub)?,
        listener: listener(name, event)?,
    })
}

fn subscriber<T: Elem, H: Hdr>(
    name: &str,
    pubsub: &PubSubFactory<Svc, [T], H>,
) -> Result<Subscriber<Svc, [T], H>, LinkError> {
    pubsub
        .subscriber_builder()
        .buffer_size(BUFFER)
        .create()
        .map_err(|e| LinkError::ipc(format!("create subscriber on {name}"), e))
}

fn listener(name: &str, event: &EventFactory<Svc>) -> Result<Listener<Svc>, LinkError> {
    event
        .listener_builder()
        .create()
        .map_err(|e| LinkError::ipc(format!("create listener on {name}"), e))
}
