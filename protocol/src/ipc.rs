//! The iceoryx2 layer: services, ports, waits with deadlines, liveness, cleanup.
//!
//! Per subsystem `s` of a run there are four channels ([`Channel`]); each is a
//! publish-subscribe service plus an event service of the same name
//! ([`service_name`]). A sender loans a slice, writes header and payload, sends, then
//! notifies the event service; a receiver waits in a [`WaitSet`] on the listener, consumes
//! the notification (`try_wait`) and then drains `receive()` until `None`.
//!
//! Start order: the coordinator ([`CoordinatorLink::create`]) creates every service and all
//! of its own ports; the `control_to_coordinator` event service of a subsystem is created
//! last. A node ([`NodeLink::open`]) opens its services in the same order, retrying a missing
//! service every `retry_period` (default 50 ms) until its deadline. The coordinator creates
//! each receiving service's subscriber before its event service, and a node opens the event
//! service last, so a node's `Register` always finds the subscriber (its notification may
//! come before the listener exists: the registration wait drains every port on each wake-up
//! and once before waiting). Either process may start first; nobody spins.
//!
//! Liveness is per process: the coordinator remembers the pid each node registered with,
//! so a replacement of a dead node (restart) is never taken for the dead one, and a death
//! is noticed whoever reaped the dead node first.
//!
//! Liveness: every wait also wakes every `liveness_period` (default 200 ms) to list the
//! run's iceoryx2 nodes; a dead node (its process is gone) is reported by name (iceoryx2 node
//! names are the subsystem names and `coordinator`) and its stale resources are removed. If
//! another process cleans it first, the event services' `notifier_dead_event` tells us.
//!
//! Ports of `ipc::Service` are not `Send`: build a link in the thread that uses it.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::waitset::WaitSetRunResult;
use tracing::{debug, info, warn};

use crate::coordinator_to_node::{
    self, ControlToNode, Prediction, PredictionHeader, Setup, ToNode,
};
use crate::naming::{run_config, service_name, Channel, RunId, SubsystemId};
use crate::node_to_coordinator::{
    self, ControlToCoordinator, Register, Response, ResponseHeader, SolveSummary,
};
use crate::{Expected, ProtocolError, RoundRule, Shape};

type Svc = ipc::Service;

/// Event id notified after every sent message.
const EVENT_SENT: EventId = EventId::new(1);
/// Event id iceoryx2 emits after it cleaned up a dead notifier of the service.
const EVENT_NOTIFIER_DEAD: EventId = EventId::new(2);
/// Name of the coordinator's iceoryx2 node (nodes use their subsystem name).
const COORDINATOR_NODE_NAME: &str = "coordinator";
/// Capacity of a node's control publisher: `Register` is a few bytes.
const NODE_CONTROL_MAX_BYTES: usize = 1024;

/// Receive buffer per subscriber: one round sends one message per channel, so 2 never
/// overflows in normal operation (safe overflow drops the oldest otherwise, never blocks).
const BUFFER: usize = 2;
/// Samples a subscriber may hold: the one the user processes, one queued, one arriving.
const BORROWED: usize = 3;
/// Nodes per service: coordinator + node, plus room for a dead one not yet cleaned up.
const MAX_NODES: usize = 4;

/// What a coordinator must know per node when it creates the services of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeSpec {
    /// The subsystem.
    pub subsystem: SubsystemId,
    /// Shape of the predictions sent to it (sizes its prediction publisher).
    pub prediction: Shape,
    /// Shape of its responses (checked on receipt).
    pub response: Shape,
}

/// Tunables of [`CoordinatorLink::create`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CoordinatorOptions {
    /// Largest encoded `Setup`/`Shutdown` (the scenario text dominates).
    pub control_max_bytes: usize,
    /// How often a wait checks for dead nodes.
    pub liveness_period: Duration,
}

impl Default for CoordinatorOptions {
    fn default() -> Self {
        Self {
            control_max_bytes: 256 * 1024,
            liveness_period: Duration::from_millis(200),
        }
    }
}

/// Tunables of [`NodeLink::open`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeOptions {
    /// How long to wait for the coordinator's services.
    pub open_timeout: Duration,
    /// Pause between attempts to open a missing service.
    pub retry_period: Duration,
    /// How often a wait checks whether the coordinator died.
    pub liveness_period: Duration,
}

impl Default for NodeOptions {
    fn default() -> Self {
        Self {
            open_timeout: Duration::from_secs(10),
            retry_period: Duration::from_millis(50),
            liveness_period: Duration::from_millis(200),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Ports: one sending and one receiving half per channel.

/// Payload element types of our services.
trait Elem: core::fmt::Debug + Copy + ZeroCopySend + 'static {}
impl Elem for f64 {}
impl Elem for u8 {}

/// User header types of our services.
trait Hdr: core::fmt::Debug + Copy + Default + ZeroCopySend + 'static {}
impl Hdr for () {}
impl Hdr for PredictionHeader {}
impl Hdr for ResponseHeader {}

#[derive(Debug)]
struct Tx<T: Elem, H: Hdr> {
    name: String,
    /// `None` only while [`NodeLink::set_response_capacity`] replaces it (services allow one
    /// publisher, so the old one goes before the new one is created).
    publisher: Option<Publisher<Svc, [T], H>>,
    notifier: Notifier<Svc>,
    capacity: usize,
}

#[derive(Debug)]
struct Rx<T: Elem, H: Hdr> {
    name: String,
    subscriber: Subscriber<Svc, [T], H>,
    listener: Listener<Svc>,
}

impl<T, H> Tx<T, H>
where
    T: Elem,
    H: Hdr,
{
    fn send(&self, header: H, data: &[T]) -> Result<(), ProtocolError> {
        if data.len() > self.capacity {
            return Err(ProtocolError::PayloadTooLarge {
                service: self.name.clone(),
                len: data.len(),
                capacity: self.capacity,
            });
        }
        let publisher = self.publisher.as_ref().ok_or_else(|| ProtocolError::Ipc {
            what: format!("loan on {}", self.name),
            message: "no publisher (a capacity change failed)".to_owned(),
        })?;
        let mut sample = publisher
            .loan_slice_uninit(data.len())
            .map_err(|e| ProtocolError::ipc(format!("loan on {}", self.name), e))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(data);
        sample
            .send()
            .map_err(|e| ProtocolError::ipc(format!("send on {}", self.name), e))?;
        self.wake()
    }

    /// Notifies the event service without sending a sample (wakes the receiver).
    fn wake(&self) -> Result<(), ProtocolError> {
        self.notifier
            .notify_with_custom_event_id(EVENT_SENT)
            .map(|_| ())
            .map_err(|e| ProtocolError::ipc(format!("notify on {}", self.name), e))
    }
}

impl<T, H> Rx<T, H>
where
    T: Elem,
    H: Hdr,
{
    /// Consumes pending notifications; true if one of them reports a dead notifier.
    fn consume_notifications(&self) -> Result<bool, ProtocolError> {
        let mut dead = false;
        self.listener
            .try_wait(|activation| dead |= activation.id == EVENT_NOTIFIER_DEAD)
            .map_err(|e| ProtocolError::ipc(format!("try_wait on {}", self.name), e))?;
        Ok(dead)
    }

    fn receive(&self) -> Result<Option<Sample<Svc, [T], H>>, ProtocolError> {
        self.subscriber
            .receive()
            .map_err(|e| ProtocolError::ipc(format!("receive on {}", self.name), e))
    }
}

// Service settings live in one place per kind, used by both sides (create and open), so that
// the services the two sides see are identical.

fn pubsub_builder<T, H>(
    node: &Node<Svc>,
    name: &ServiceName,
) -> iceoryx2::service::builder::publish_subscribe::Builder<[T], H, Svc>
where
    T: Elem,
    H: Hdr,
{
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

fn event_builder(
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

fn iox_name(name: &str) -> Result<ServiceName, ProtocolError> {
    ServiceName::new(name).map_err(|e| ProtocolError::ipc(format!("service name {name}"), e))
}

fn make_node(run: &RunId, name: &str) -> Result<Node<Svc>, ProtocolError> {
    let node_name =
        NodeName::new(name).map_err(|e| ProtocolError::ipc(format!("node name {name}"), e))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&run_config(run))
        .create::<Svc>()
        .map_err(|e| ProtocolError::ipc(format!("create node {name} of run {run}"), e))
}

/// How the coordinator side obtains a service: create it (it must not exist yet).
fn create_tx<T, H>(node: &Node<Svc>, name: &str, capacity: usize) -> Result<Tx<T, H>, ProtocolError>
where
    T: Elem,
    H: Hdr,
{
    let iox = iox_name(name)?;
    let pubsub = pubsub_builder::<T, H>(node, &iox)
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create service {name}"), e))?;
    let event = event_builder(node, &iox)
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create event service {name}"), e))?;
    tx_ports(name, &pubsub, &event, capacity)
}

fn create_rx<T, H>(node: &Node<Svc>, name: &str) -> Result<Rx<T, H>, ProtocolError>
where
    T: Elem,
    H: Hdr,
{
    // The subscriber exists before the event service does: a peer that can open the
    // event service (it opens it last) never publishes into a service without our
    // subscriber, so its first message cannot be lost. Its first notification can still
    // come before our listener exists; the waits therefore also drain without one.
    let iox = iox_name(name)?;
    let pubsub = pubsub_builder::<T, H>(node, &iox)
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create service {name}"), e))?;
    let subscriber = pubsub
        .subscriber_builder()
        .buffer_size(BUFFER)
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create subscriber on {name}"), e))?;
    let event = event_builder(node, &iox)
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create event service {name}"), e))?;
    let listener = event
        .listener_builder()
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create listener on {name}"), e))?;
    Ok(Rx {
        name: name.to_owned(),
        subscriber,
        listener,
    })
}

fn tx_ports<T, H>(
    name: &str,
    pubsub: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [T], H>,
    event: &iceoryx2::service::port_factory::event::PortFactory<Svc>,
    capacity: usize,
) -> Result<Tx<T, H>, ProtocolError>
where
    T: Elem,
    H: Hdr,
{
    // A zero-length slice cannot be sized; a capacity of 1 costs nothing.
    let capacity = capacity.max(1);
    let publisher = sized_publisher(name, pubsub, capacity)?;
    let notifier = event
        .notifier_builder()
        .default_event_id(EVENT_SENT)
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create notifier on {name}"), e))?;
    Ok(Tx {
        name: name.to_owned(),
        publisher: Some(publisher),
        notifier,
        capacity,
    })
}

fn sized_publisher<T, H>(
    name: &str,
    pubsub: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [T], H>,
    capacity: usize,
) -> Result<Publisher<Svc, [T], H>, ProtocolError>
where
    T: Elem,
    H: Hdr,
{
    pubsub
        .publisher_builder()
        .initial_max_slice_len(capacity)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(1)
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create publisher on {name}"), e))
}

fn rx_ports<T, H>(
    name: &str,
    pubsub: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [T], H>,
    event: &iceoryx2::service::port_factory::event::PortFactory<Svc>,
) -> Result<Rx<T, H>, ProtocolError>
where
    T: Elem,
    H: Hdr,
{
    let subscriber = pubsub
        .subscriber_builder()
        .buffer_size(BUFFER)
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create subscriber on {name}"), e))?;
    let listener = event
        .listener_builder()
        .create()
        .map_err(|e| ProtocolError::ipc(format!("create listener on {name}"), e))?;
    Ok(Rx {
        name: name.to_owned(),
        subscriber,
        listener,
    })
}

/// Retries `attempt` while the service does not exist yet, sleeping `retry` between tries.
fn open_retrying<F, E>(
    name: &str,
    deadline: Instant,
    started: Instant,
    retry: Duration,
    mut attempt: impl FnMut() -> Result<F, E>,
    is_missing: impl Fn(&E) -> bool,
) -> Result<F, ProtocolError>
where
    E: core::fmt::Debug,
{
    let mut tries = 0u32;
    loop {
        match attempt() {
            Ok(factory) => {
                if tries > 0 {
                    debug!(service = name, tries, "service appeared");
                }
                return Ok(factory);
            }
            Err(e) if is_missing(&e) => {
                let now = Instant::now();
                if now >= deadline {
                    return Err(ProtocolError::OpenTimeout {
                        service: name.to_owned(),
                        waited_ms: now.duration_since(started).as_millis(),
                    });
                }
                tries += 1;
                // A low-rate retry, not a spin: the coordinator creates services once.
                std::thread::sleep(retry.min(deadline - now));
            }
            Err(e) => return Err(ProtocolError::ipc(format!("open service {name}"), e)),
        }
    }
}

fn pubsub_missing(e: &PublishSubscribeOpenError) -> bool {
    matches!(
        e,
        PublishSubscribeOpenError::DoesNotExist | PublishSubscribeOpenError::IsMarkedForDestruction
    )
}

fn event_missing(e: &EventOpenError) -> bool {
    matches!(e, EventOpenError::DoesNotExist)
}

struct Opener<'a> {
    node: &'a Node<Svc>,
    deadline: Instant,
    started: Instant,
    retry: Duration,
}

impl Opener<'_> {
    fn pubsub<T, H>(
        &self,
        name: &str,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [T], H>,
        ProtocolError,
    >
    where
        T: Elem,
        H: Hdr,
    {
        let iox = iox_name(name)?;
        open_retrying(
            name,
            self.deadline,
            self.started,
            self.retry,
            || pubsub_builder::<T, H>(self.node, &iox).open(),
            pubsub_missing,
        )
    }

    fn event(
        &self,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, ProtocolError> {
        let iox = iox_name(name)?;
        open_retrying(
            name,
            self.deadline,
            self.started,
            self.retry,
            || event_builder(self.node, &iox).open(),
            event_missing,
        )
    }
}

// ---------------------------------------------------------------------------------------
// Liveness.

/// An iceoryx2 node of the run: its name and the pid of its process (0 if unknown).
type NodeEntry = (String, u32);

/// What one listing of the run's iceoryx2 nodes found.
#[derive(Debug, Default)]
struct Scan {
    /// Dead nodes (their stale resources now removed).
    dead: Vec<NodeEntry>,
    /// Nodes whose process is alive.
    alive: Vec<NodeEntry>,
}

impl Scan {
    /// Whether the process `pid` registered as `name` is gone. Without a pid (not
    /// registered yet): whether a dead node of that name was found and none is alive.
    fn is_gone(&self, name: &str, pid: Option<u32>) -> bool {
        match pid {
            // The pid alone: it names the process even if its node details are unreadable.
            Some(pid) => !self.alive.iter().any(|(_, p)| *p == pid),
            None => {
                self.dead.iter().any(|(n, _)| n == name)
                    && !self.alive.iter().any(|(n, _)| n == name)
            }
        }
    }
}

fn node_pid(view: &impl NodeView) -> u32 {
    view.id()
        .pid::<Svc>()
        .map(|p| u32::try_from(p.value()).unwrap_or(0))
        .unwrap_or(0)
}

/// Whether a process with this pid exists on this host.
fn process_alive(pid: u32) -> bool {
    std::path::Path::new(&format!("/proc/{pid}")).exists()
}

/// Lists the run's iceoryx2 nodes and removes the stale resources of dead ones.
fn scan_nodes(config: &Config) -> Scan {
    let mut scan = Scan::default();
    let listed = Node::<Svc>::list(config, |state| {
        match state {
            NodeState::Dead(view) => {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_owned())
                    .unwrap_or_default();
                let pid = node_pid(&view);
                // A node that another process is still creating is listed as dead while
                // its process lives (seen when the 66 processes of ring-64 start at once:
                // live arms of the same run, with and without their details written): not
                // stale, so not removed. (A dead node whose pid was reused meanwhile waits
                // for a later scan or `launch clean`.)
                if pid != 0 && process_alive(pid) {
                    debug!(pid, "iceoryx2 node still being created, skipped");
                    return CallbackProgression::Continue;
                }
                warn!(node = %name, pid, "found dead iceoryx2 node, removing its stale resources");
                if let Err(e) = view.try_remove_stale_resources() {
                    warn!(node = %name, error = ?e, "could not remove stale resources");
                }
                scan.dead.push((name, pid));
            }
            NodeState::Alive(view) => {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_owned())
                    .unwrap_or_default();
                scan.alive.push((name, node_pid(&view)));
            }
            _ => {}
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        warn!(error = ?e, "could not list iceoryx2 nodes");
    }
    scan
}

/// Lists the run's iceoryx2 nodes, removes the stale resources of dead ones and returns the
/// names of the dead ones.
fn reap_dead_nodes(config: &Config) -> Vec<String> {
    scan_nodes(config)
        .dead
        .into_iter()
        .map(|(n, _)| n)
        .collect()
}

/// The iceoryx2 node names of the run that belong to live processes (`coordinator`,
/// `arm-1`, ..., `object`). Dead ones are reaped first. A coordinator uses it to refuse a
/// run id that is already in use.
pub fn live_nodes(run: &RunId) -> Vec<String> {
    scan_nodes(&run_config(run))
        .alive
        .into_iter()
        .map(|(n, _)| n)
        .collect()
}

// ---------------------------------------------------------------------------------------
// Received messages (zero-copy: they hold the shared-memory sample).

/// A prediction as received: header and payload in shared memory until dropped.
#[derive(Debug)]
pub struct ReceivedPrediction {
    sample: Sample<Svc, [f64], PredictionHeader>,
}

impl ReceivedPrediction {
    /// The raw header.
    pub fn header(&self) -> &PredictionHeader {
        self.sample.user_header()
    }

    /// The raw payload.
    pub fn payload(&self) -> &[f64] {
        self.sample.payload()
    }

    /// Checks and decodes (see [`coordinator_to_node::decode`]).
    pub fn decode(&self, expected: &Expected) -> Result<ToNode<'_>, ProtocolError> {
        coordinator_to_node::decode(self.header(), self.payload(), expected)
    }
}

/// A response as received and already checked against the round, nonce and shape.
#[derive(Debug)]
pub struct ReceivedResponse {
    subsystem: SubsystemId,
    sample: Sample<Svc, [f64], ResponseHeader>,
}

impl ReceivedResponse {
    /// The sender.
    pub fn subsystem(&self) -> SubsystemId {
        self.subsystem
    }

    /// The raw header.
    pub fn header(&self) -> &ResponseHeader {
        self.sample.user_header()
    }

    /// The payload (`2 * n_sequences * samples` values, already checked).
    pub fn payload(&self) -> &[f64] {
        self.sample.payload()
    }

    /// The decoded response. Cannot fail for a `ReceivedResponse` returned by
    /// [`CoordinatorLink::wait_responses`], which decoded it before.
    pub fn response(&self, expected: &Expected) -> Result<Response<'_>, ProtocolError> {
        node_to_coordinator::decode(self.header(), self.payload(), expected)
    }
}

/// How [`CoordinatorLink::wait_responses`] ended.
#[derive(Debug)]
pub enum RoundOutcome {
    /// One valid response per subsystem, in the order of the [`NodeSpec`]s.
    Complete(Vec<ReceivedResponse>),
    /// The deadline passed first.
    TimedOut {
        /// Responses that did arrive.
        received: Vec<ReceivedResponse>,
        /// Subsystems that did not answer.
        missing: Vec<SubsystemId>,
    },
    /// Node processes died while we waited (returned as soon as that is known).
    NodesDied {
        /// The dead subsystems.
        dead: Vec<SubsystemId>,
        /// Subsystems that have not answered (including the dead ones).
        missing: Vec<SubsystemId>,
        /// Valid responses that did arrive (a restarting coordinator keeps them).
        received: Vec<ReceivedResponse>,
    },
    /// SIGINT or SIGTERM arrived.
    Interrupted,
}

/// What a wait for registrations does when a node process of the run dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnDeath {
    /// Return `Err(NodeDied)` at once.
    Fail,
    /// Forget the dead process and wait for a replacement (a supervisor restarts it).
    Wait,
}

// ---------------------------------------------------------------------------------------
// Coordinator side.

#[derive(Debug)]
struct CoordinatorPorts {
    spec: NodeSpec,
    predictions: Tx<f64, PredictionHeader>,
    responses: Rx<f64, ResponseHeader>,
    control_out: Tx<u8, ()>,
    control_in: Rx<u8, ()>,
}

/// The coordinator's end of a run: creates every service; one publisher per node-bound
/// channel, one subscriber and listener per coordinator-bound channel.
#[derive(Debug)]
pub struct CoordinatorLink {
    run: RunId,
    nonce: u64,
    options: CoordinatorOptions,
    ports: Vec<CoordinatorPorts>,
    /// The pid each subsystem registered with (liveness is checked per process, so a
    /// replacement of a dead node is not mistaken for it).
    pids: std::cell::RefCell<Vec<Option<u32>>>,
    /// The continuation stage and proximal weight every prediction carries (see
    /// [`CoordinatorLink::set_stage`]).
    stage: std::cell::Cell<(u32, f64)>,
    // Dropped last: ports before the node that owns them.
    node: Node<Svc>,
}

impl CoordinatorLink {
    /// Creates all services of `run` for `nodes`. Fails if a service of the same name exists
    /// (a live coordinator of the same run, or leftovers of a crashed one: see
    /// [`remove_run_leftovers`]).
    pub fn create(
        run: &RunId,
        nodes: &[NodeSpec],
        options: &CoordinatorOptions,
    ) -> Result<Self, ProtocolError> {
        for (i, a) in nodes.iter().enumerate() {
            if nodes[..i].iter().any(|b| b.subsystem == a.subsystem) {
                return Err(ProtocolError::DuplicateSubsystem(a.subsystem));
            }
        }
        let node = make_node(run, COORDINATOR_NODE_NAME)?;
        let mut ports = Vec::with_capacity(nodes.len());
        for spec in nodes {
            let s = &spec.subsystem;
            let capacity = spec.prediction.payload_len().unwrap_or(usize::MAX);
            let predictions = create_tx(
                &node,
                &service_name(run, Channel::CoordinatorToNode, s),
                capacity,
            )?;
            let responses = create_rx(&node, &service_name(run, Channel::NodeToCoordinator, s))?;
            let control_out = create_tx(
                &node,
                &service_name(run, Channel::ControlToNode, s),
                options.control_max_bytes,
            )?;
            // Created last: a node that could open it finds every other port in place.
            let control_in =
                create_rx(&node, &service_name(run, Channel::ControlToCoordinator, s))?;
            ports.push(CoordinatorPorts {
                spec: *spec,
                predictions,
                responses,
                control_out,
                control_in,
            });
        }
        let nonce = random_u64();
        info!(run = %run, nodes = nodes.len(), nonce, "coordinator link created");
        Ok(Self {
            run: run.clone(),
            nonce,
            options: *options,
            pids: std::cell::RefCell::new(vec![None; ports.len()]),
            stage: std::cell::Cell::new((0, 0.0)),
            ports,
            node,
        })
    }

    /// The run.
    pub fn run(&self) -> &RunId {
        &self.run
    }

    /// The session nonce (sent in `Setup`, carried by every hot-path message).
    pub fn nonce(&self) -> u64 {
        self.nonce
    }

    /// The subsystems, in the order given to [`CoordinatorLink::create`].
    pub fn subsystems(&self) -> Vec<SubsystemId> {
        self.ports.iter().map(|p| p.spec.subsystem).collect()
    }

    /// What a response of `subsystem` for `round` must look like.
    pub fn expected_response(
        &self,
        subsystem: SubsystemId,
        round: u64,
    ) -> Result<Expected, ProtocolError> {
        let p = self.port(subsystem)?;
        Ok(Expected {
            nonce: self.nonce,
            subsystem,
            round: RoundRule::Exactly(round),
            shape: p.spec.response,
        })
    }

    fn port(&self, subsystem: SubsystemId) -> Result<&CoordinatorPorts, ProtocolError> {
        self.ports
            .iter()
            .find(|p| p.spec.subsystem == subsystem)
            .ok_or(ProtocolError::UnknownSubsystem(subsystem))
    }

    /// Waits until every node has sent a valid `Register`, checking its protocol version
    /// and subsystem. `Err(RegistrationTimeout)` names the missing ones; a dead node gives
    /// `Err(NodeDied)`, a signal `Err(Interrupted)`.
    pub fn wait_registrations(&self, deadline: Instant) -> Result<Vec<Register>, ProtocolError> {
        self.wait_registrations_of(&self.subsystems(), deadline, OnDeath::Fail)
    }

    /// Waits for a valid `Register` of each of `subsystems` (returned in that order).
    /// With [`OnDeath::Wait`] a node process that dies before the deadline is forgotten
    /// (its registration, if any, dropped) and the wait goes on for a replacement: the
    /// supervisor restarts it. Stale registrations queued before the call are consumed
    /// like any other (the last valid one counts).
    pub fn wait_registrations_of(
        &self,
        subsystems: &[SubsystemId],
        deadline: Instant,
        on_death: OnDeath,
    ) -> Result<Vec<Register>, ProtocolError> {
        let accept = |i: usize, s: SubsystemId, msg: ControlToCoordinator| match msg {
            ControlToCoordinator::Register(r) => r.validate(s).map(|()| {
                info!(subsystem = %s, pid = r.pid, "node registered");
                self.pids.borrow_mut()[i] = Some(r.pid);
                Some(r)
            }),
            // The word of a process that was set up before (a restart's predecessor, or
            // a replacement whose Ready nobody waited for): not a registration.
            ControlToCoordinator::Ready(_) => Ok(None),
        };
        let timeout = |missing| ProtocolError::RegistrationTimeout { missing };
        self.wait_control_of(subsystems, deadline, on_death, &accept, &timeout)
    }

    /// Waits for a `Ready` (the answer to this session's `Setup`) of each of
    /// `subsystems`, returned in that order. A node that dies first gives
    /// `Err(NodeDied)`, one that does not answer by the deadline
    /// `Err(SetupTimeout)`; a `Register` meanwhile (a replacement process) is an error
    /// too, since it would need `Setup` again.
    pub fn wait_ready_of(
        &self,
        subsystems: &[SubsystemId],
        deadline: Instant,
    ) -> Result<Vec<node_to_coordinator::Ready>, ProtocolError> {
        let accept = |_: usize, s: SubsystemId, msg: ControlToCoordinator| match msg {
            ControlToCoordinator::Ready(r) if r.subsystem != s => {
                Err(ProtocolError::RegistrationMismatch {
                    channel: s,
                    claimed: r.subsystem,
                })
            }
            ControlToCoordinator::Ready(r) if r.nonce != self.nonce => {
                Err(ProtocolError::NonceMismatch {
                    expected: self.nonce,
                    got: r.nonce,
                })
            }
            ControlToCoordinator::Ready(r) => {
                info!(subsystem = %s, setup_ms = r.setup_micros as f64 / 1e3, "node set up");
                Ok(Some(r))
            }
            ControlToCoordinator::Register(_) => Err(ProtocolError::NodeDied(s)),
        };
        let timeout = |missing| ProtocolError::SetupTimeout { missing };
        self.wait_control_of(subsystems, deadline, OnDeath::Fail, &accept, &timeout)
    }

    /// The wait of [`Self::wait_registrations_of`] and [`Self::wait_ready_of`]: drains
    /// the control channels of `subsystems` until `accept` took a message of each
    /// (`Ok(None)`: skip it), with the dead-node scans and the deadline.
    fn wait_control_of<T>(
        &self,
        subsystems: &[SubsystemId],
        deadline: Instant,
        on_death: OnDeath,
        accept: &dyn Fn(
            usize,
            SubsystemId,
            ControlToCoordinator,
        ) -> Result<Option<T>, ProtocolError>,
        timeout: &dyn Fn(Vec<SubsystemId>) -> ProtocolError,
    ) -> Result<Vec<T>, ProtocolError> {
        let mut indices = Vec::with_capacity(subsystems.len());
        for s in subsystems {
            let i = self
                .ports
                .iter()
                .position(|p| p.spec.subsystem == *s)
                .ok_or(ProtocolError::UnknownSubsystem(*s))?;
            indices.push(i);
        }
        let mut got: Vec<Option<T>> = indices.iter().map(|_| None).collect();
        let mut failure: Option<ProtocolError> = None;
        let waitset = new_waitset()?;
        let mut guards = Vec::with_capacity(indices.len());
        for &i in &indices {
            let p = &self.ports[i];
            guards.push(attach(
                &waitset,
                &p.control_in.listener,
                &p.control_in.name,
            )?);
        }
        let tick = waitset
            .attach_interval(self.options.liveness_period)
            .map_err(|e| ProtocolError::ipc("attach liveness interval", e))?;
        let mut first_pass = true;
        loop {
            if got.iter().all(Option::is_some) && !first_pass {
                return Ok(got.into_iter().flatten().collect());
            }
            let now = Instant::now();
            if now >= deadline {
                let missing = subsystems
                    .iter()
                    .zip(&got)
                    .filter(|(_, r)| r.is_none())
                    .map(|(s, _)| *s)
                    .collect();
                return Err(timeout(missing));
            }
            let mut reap = false;
            let mut died: Vec<usize> = Vec::new();
            let mut notified = vec![false; indices.len()];
            let result = if first_pass {
                // Drain once before any wait: a registration whose notification came before
                // our listener existed is already in the subscriber.
                first_pass = false;
                None
            } else {
                Some(
                    waitset
                        .wait_and_process_once_with_timeout(
                            |id| {
                                if id.has_event_from(&tick) {
                                    reap = true;
                                }
                                for (k, g) in guards.iter().enumerate() {
                                    if id.has_event_from(g) {
                                        notified[k] = true;
                                    }
                                }
                                CallbackProgression::Continue
                            },
                            deadline.saturating_duration_since(now),
                        )
                        .map_err(|e| ProtocolError::ipc("wait for registrations", e))?,
                )
            };
            for (k, &i) in indices.iter().enumerate() {
                let p = &self.ports[i];
                let s = p.spec.subsystem;
                if notified[k] {
                    // Consume the notification first, then drain: otherwise the WaitSet
                    // fires again at once, forever.
                    match p.control_in.consume_notifications() {
                        Ok(true) => died.push(k),
                        Ok(false) => {}
                        Err(e) => {
                            failure.get_or_insert(e);
                        }
                    }
                }
                // Every port, notified or not (cheap; see `create_rx`).
                loop {
                    match p.control_in.receive() {
                        Ok(Some(sample)) => {
                            let msg = ControlToCoordinator::decode(sample.payload())
                                .and_then(|m| accept(i, s, m));
                            match msg {
                                Ok(Some(r)) => got[k] = Some(r),
                                Ok(None) => {}
                                Err(e) => {
                                    warn!(subsystem = %s, error = %e, "bad control message");
                                    failure.get_or_insert(ProtocolError::InvalidFrom {
                                        subsystem: s,
                                        source: Box::new(e),
                                    });
                                }
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            failure.get_or_insert(e);
                            break;
                        }
                    }
                }
            }
            if let Some(e) = failure.take() {
                return Err(e);
            }
            if matches!(
                result,
                Some(WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest)
            ) {
                return Err(ProtocolError::Interrupted);
            }
            // A dead-notifier event may be late news about a process already replaced: the
            // scan decides, per registered process.
            let mut dead: Vec<usize> = Vec::new();
            if reap || !died.is_empty() {
                for s in self.dead_subsystems() {
                    if let Some(k) = subsystems.iter().position(|x| *x == s) {
                        dead.push(k);
                    }
                }
            }
            for k in dead {
                match on_death {
                    OnDeath::Fail => return Err(ProtocolError::NodeDied(subsystems[k])),
                    OnDeath::Wait => {
                        got[k] = None;
                        self.pids.borrow_mut()[indices[k]] = None;
                        warn!(subsystem = %subsystems[k], "node process died; waiting for its replacement to register");
                    }
                }
            }
        }
    }

    /// Sends `Setup` (with this link's nonce) to `subsystem`.
    pub fn send_setup(
        &self,
        subsystem: SubsystemId,
        scenario_toml: &str,
        settings: &[u8],
    ) -> Result<(), ProtocolError> {
        let bytes = ControlToNode::Setup(Setup {
            nonce: self.nonce,
            subsystem,
            scenario_toml: scenario_toml.to_owned(),
            settings: settings.to_vec(),
        })
        .encode()?;
        let p = self.port(subsystem)?;
        p.control_out.send((), &bytes)?;
        // A node waits on its predictions event alone (see `NodeLink::wait`).
        p.predictions.wake()
    }

    /// Sends the predictions of `round` to `subsystem`; `data` must have the length of the
    /// subsystem's prediction shape.
    pub fn send_prediction(
        &self,
        subsystem: SubsystemId,
        round: u64,
        data: &[f64],
    ) -> Result<(), ProtocolError> {
        self.send_shaped(ToNode::Predict, subsystem, round, data)
    }

    /// Sends the prediction tangents of `round` to `subsystem` (a Newton–Krylov
    /// Jacobian-vector product); same length rule as [`CoordinatorLink::send_prediction`].
    pub fn send_tangent(
        &self,
        subsystem: SubsystemId,
        round: u64,
        data: &[f64],
    ) -> Result<(), ProtocolError> {
        self.send_shaped(ToNode::Tangent, subsystem, round, data)
    }

    /// Sends weights on the last response of `subsystem` (a vector-Jacobian product of
    /// the `gradient` coordination); same length rule as
    /// [`CoordinatorLink::send_prediction`].
    pub fn send_adjoint(
        &self,
        subsystem: SubsystemId,
        round: u64,
        data: &[f64],
    ) -> Result<(), ProtocolError> {
        self.send_shaped(ToNode::Adjoint, subsystem, round, data)
    }

    /// Sends the predictions of a start exchange (answered with the torques held); same
    /// length rule as [`CoordinatorLink::send_prediction`].
    pub fn send_simulate(
        &self,
        subsystem: SubsystemId,
        round: u64,
        data: &[f64],
    ) -> Result<(), ProtocolError> {
        self.send_shaped(ToNode::Simulate, subsystem, round, data)
    }

    /// Sets the continuation stage and its proximal weight that every later prediction,
    /// tangent, adjoint and start exchange carries (stage 0, weight 0 until then).
    pub fn set_stage(&self, stage: u32, proximal_weight: f64) {
        self.stage.set((stage, proximal_weight));
    }

    fn send_shaped<'a>(
        &self,
        kind: fn(Prediction<'a>) -> ToNode<'a>,
        subsystem: SubsystemId,
        round: u64,
        data: &'a [f64],
    ) -> Result<(), ProtocolError> {
        let p = self.port(subsystem)?;
        let (stage, proximal_weight) = self.stage.get();
        let msg = kind(Prediction {
            nonce: self.nonce,
            round,
            subsystem,
            shape: p.spec.prediction,
            data,
            stage,
            proximal_weight,
        });
        p.predictions.send(msg.header()?, msg.payload())
    }

    /// Tells every node to stop: a control-plane `Shutdown` and a hot-path `Shutdown`.
    /// Keeps going past failures and returns the first.
    pub fn send_shutdown(&self, round: u64, reason: &str) -> Result<(), ProtocolError> {
        let bytes = ControlToNode::Shutdown(crate::Shutdown {
            reason: reason.to_owned(),
        })
        .encode()?;
        let mut first = None;
        for p in &self.ports {
            let hot = ToNode::Shutdown {
                nonce: self.nonce,
                round,
                subsystem: p.spec.subsystem,
            };
            let r = p
                .control_out
                .send((), &bytes)
                .and_then(|()| p.predictions.send(hot.header()?, hot.payload()));
            if let Err(e) = r {
                warn!(subsystem = %p.spec.subsystem, error = %e, "could not send shutdown");
                first.get_or_insert(e);
            }
        }
        first.map_or(Ok(()), Err)
    }

    /// Collects one valid response per subsystem for `round`. Stale rounds and foreign
    /// nonces are logged and dropped; any other invalid response is an `Err`. Returns early
    /// when a node dies.
    pub fn wait_responses(
        &self,
        round: u64,
        deadline: Instant,
    ) -> Result<RoundOutcome, ProtocolError> {
        self.wait_responses_from(round, &self.subsystems(), deadline)
    }

    /// Like [`CoordinatorLink::wait_responses`], for a round sent to `subsystems` only (e.g.
    /// tangent rounds that skip the object, or the replay to a restarted node). `Complete`
    /// holds their responses in link order. Only the channels of `subsystems` are read:
    /// what the others sent stays queued for the next wait. A node of the run that dies is
    /// reported whether it was asked or not; `NodesDied` hands back what did arrive.
    pub fn wait_responses_from(
        &self,
        round: u64,
        subsystems: &[SubsystemId],
        deadline: Instant,
    ) -> Result<RoundOutcome, ProtocolError> {
        for s in subsystems {
            self.port(*s)?;
        }
        let wanted: Vec<bool> = self
            .ports
            .iter()
            .map(|p| subsystems.contains(&p.spec.subsystem))
            .collect();
        let n = self.ports.len();
        let mut slots: Vec<Option<ReceivedResponse>> = (0..n).map(|_| None).collect();
        let mut dead: Vec<SubsystemId> = Vec::new();
        let mut failure: Option<ProtocolError> = None;
        let expected: Vec<Expected> = self
            .ports
            .iter()
            .map(|p| Expected {
                nonce: self.nonce,
                subsystem: p.spec.subsystem,
                round: RoundRule::Exactly(round),
                shape: p.spec.response,
            })
            .collect();

        let waitset = new_waitset()?;
        let mut guards = Vec::with_capacity(n);
        for (p, w) in self.ports.iter().zip(&wanted) {
            guards.push(if *w {
                Some(attach(&waitset, &p.responses.listener, &p.responses.name)?)
            } else {
                None
            });
        }
        let tick = waitset
            .attach_interval(self.options.liveness_period)
            .map_err(|e| ProtocolError::ipc("attach liveness interval", e))?;

        let missing = |slots: &[Option<ReceivedResponse>]| -> Vec<SubsystemId> {
            self.ports
                .iter()
                .zip(slots)
                .zip(&wanted)
                .filter(|((_, s), w)| **w && s.is_none())
                .map(|((p, _), _)| p.spec.subsystem)
                .collect()
        };

        loop {
            if slots.iter().zip(&wanted).all(|(s, w)| s.is_some() || !w) {
                return Ok(RoundOutcome::Complete(
                    slots.into_iter().flatten().collect(),
                ));
            }
            if !dead.is_empty() {
                let missing = missing(&slots);
                return Ok(RoundOutcome::NodesDied {
                    dead,
                    missing,
                    received: slots.into_iter().flatten().collect(),
                });
            }
            let now = Instant::now();
            if now >= deadline {
                let missing = missing(&slots);
                warn!(round, ?missing, "round timed out");
                return Ok(RoundOutcome::TimedOut {
                    received: slots.into_iter().flatten().collect(),
                    missing,
                });
            }
            let mut reap = false;
            let mut notified_dead: Vec<SubsystemId> = Vec::new();
            let result = waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_event_from(&tick) {
                            reap = true;
                        }
                        for (i, p) in self.ports.iter().enumerate() {
                            if !guards[i].as_ref().is_some_and(|g| id.has_event_from(g)) {
                                continue;
                            }
                            let s = p.spec.subsystem;
                            // Consume the notification first, then drain: otherwise the
                            // WaitSet fires again at once, forever.
                            match p.responses.consume_notifications() {
                                Ok(true) => notified_dead.push(s),
                                Ok(false) => {}
                                Err(e) => {
                                    failure.get_or_insert(e);
                                }
                            }
                            loop {
                                let sample = match p.responses.receive() {
                                    Ok(Some(sample)) => sample,
                                    Ok(None) => break,
                                    Err(e) => {
                                        failure.get_or_insert(e);
                                        break;
                                    }
                                };
                                let checked = node_to_coordinator::decode(
                                    sample.user_header(),
                                    sample.payload(),
                                    &expected[i],
                                )
                                .map(|_| ());
                                match checked {
                                    Ok(()) if !wanted[i] => {
                                        warn!(subsystem = %s, round, "response to a round it was not sent dropped");
                                    }
                                    Ok(()) => {
                                        if slots[i].is_some() {
                                            warn!(subsystem = %s, round, "duplicate response dropped");
                                        } else {
                                            slots[i] = Some(ReceivedResponse { subsystem: s, sample });
                                        }
                                    }
                                    Err(ProtocolError::RoundMismatch { got, .. }) if got < round => {
                                        debug!(subsystem = %s, round, got, "stale response dropped");
                                    }
                                    Err(e @ ProtocolError::NonceMismatch { .. }) => {
                                        warn!(subsystem = %s, round, error = %e, "response of another session dropped");
                                    }
                                    Err(e) => {
                                        warn!(subsystem = %s, round, error = %e, "invalid response");
                                        failure.get_or_insert(ProtocolError::InvalidFrom {
                                            subsystem: s,
                                            source: Box::new(e),
                                        });
                                    }
                                }
                            }
                        }
                        CallbackProgression::Continue
                    },
                    deadline.saturating_duration_since(now),
                )
                .map_err(|e| ProtocolError::ipc("wait for responses", e))?;
            if let Some(e) = failure.take() {
                return Err(e);
            }
            if matches!(
                result,
                WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest
            ) {
                return Ok(RoundOutcome::Interrupted);
            }
            // A dead-notifier event may be late news about a process already replaced: the
            // scan decides, per registered process.
            if reap || !notified_dead.is_empty() {
                for s in self.dead_subsystems() {
                    if !dead.contains(&s) {
                        dead.push(s);
                    }
                }
            }
        }
    }

    /// Reaps dead iceoryx2 nodes of the run and returns the subsystems whose registered
    /// process is gone (or, not registered yet, whose node was found dead), whoever
    /// reaped them.
    pub fn dead_subsystems(&self) -> Vec<SubsystemId> {
        let scan = scan_nodes(self.node.config());
        let pids = self.pids.borrow();
        self.ports
            .iter()
            .zip(pids.iter())
            .filter(|(p, pid)| scan.is_gone(&p.spec.subsystem.to_string(), **pid))
            .map(|(p, _)| p.spec.subsystem)
            .collect()
    }
}

// ---------------------------------------------------------------------------------------
// Node side.

/// What a node's wait produced; `P` is the received request (shared memory here, other
/// links hold their own).
#[derive(Debug)]
pub enum NodeEvent<P = ReceivedPrediction> {
    /// A control message. The link remembers the nonce of a `Setup` for its own subsystem.
    Control(ControlToNode),
    /// A prediction (still to be checked with [`NodeLink::decode`]).
    Prediction(P),
    /// The coordinator's process died.
    CoordinatorDied,
    /// SIGINT or SIGTERM arrived.
    TerminationRequested,
}

/// A node's end of a run: opens the services of its subsystem (created by the coordinator)
/// and registers.
#[derive(Debug)]
pub struct NodeLink {
    subsystem: SubsystemId,
    options: NodeOptions,
    nonce: Option<u64>,
    pending: VecDeque<NodeEvent>,
    predictions: Rx<f64, PredictionHeader>,
    responses: Tx<f64, ResponseHeader>,
    control_in: Rx<u8, ()>,
    control_out: Tx<u8, ()>,
    // Dropped last.
    node: Node<Svc>,
}

impl NodeLink {
    /// Opens the services of `subsystem` in `run` (waiting for the coordinator to create
    /// them, up to `options.open_timeout`) and sends `Register`. `response_capacity` is the
    /// largest response payload in `f64` (`2 * n_sequences * samples`); a node that learns it
    /// only from `Setup` opens with 1 and calls [`NodeLink::set_response_capacity`].
    pub fn open(
        run: &RunId,
        subsystem: SubsystemId,
        response_capacity: usize,
        options: &NodeOptions,
    ) -> Result<Self, ProtocolError> {
        let node = make_node(run, &subsystem.to_string())?;
        let started = Instant::now();
        let opener = Opener {
            node: &node,
            deadline: started + options.open_timeout,
            started,
            retry: options.retry_period,
        };
        let s = &subsystem;

        // Same order as the coordinator creates them; receivers before senders.
        let name = service_name(run, Channel::CoordinatorToNode, s);
        let predictions = rx_ports(&name, &opener.pubsub(&name)?, &opener.event(&name)?)?;
        let name = service_name(run, Channel::NodeToCoordinator, s);
        let responses = tx_ports(
            &name,
            &opener.pubsub(&name)?,
            &opener.event(&name)?,
            response_capacity,
        )?;
        let name = service_name(run, Channel::ControlToNode, s);
        let control_in = rx_ports(&name, &opener.pubsub(&name)?, &opener.event(&name)?)?;
        let name = service_name(run, Channel::ControlToCoordinator, s);
        let control_out = tx_ports(
            &name,
            &opener.pubsub(&name)?,
            &opener.event(&name)?,
            NODE_CONTROL_MAX_BYTES,
        )?;

        let link = Self {
            subsystem,
            options: *options,
            nonce: None,
            pending: VecDeque::new(),
            predictions,
            responses,
            control_in,
            control_out,
            node,
        };
        let register = ControlToCoordinator::Register(Register::new(subsystem)).encode()?;
        link.control_out.send((), &register)?;
        info!(run = %run, subsystem = %subsystem, "node link open, registered");
        Ok(link)
    }

    /// Tells the coordinator that this node has done what `Setup` asked, `setup` after
    /// receiving it (a `Ready` with the session's nonce). Call it once, after
    /// [`NodeLink::set_response_capacity`].
    pub fn send_ready(&self, setup: Duration) -> Result<(), ProtocolError> {
        let nonce = self.nonce.ok_or_else(|| {
            ProtocolError::Decode("Ready before Setup: no session nonce yet".into())
        })?;
        let ready = ControlToCoordinator::Ready(node_to_coordinator::Ready {
            subsystem: self.subsystem,
            nonce,
            setup_micros: u64::try_from(setup.as_micros()).unwrap_or(u64::MAX),
        })
        .encode()?;
        self.control_out.send((), &ready)
    }

    /// Re-creates the response publisher with room for `capacity` `f64` (a node learns its
    /// response shape only from `Setup`, after [`NodeLink::open`]). Call it before the first
    /// [`NodeLink::send_response`]; a no-op if the capacity is unchanged. Reopens the
    /// response service once (a dead-node scan), so do not call it per round.
    pub fn set_response_capacity(&mut self, capacity: usize) -> Result<(), ProtocolError> {
        let capacity = capacity.max(1);
        if capacity == self.responses.capacity && self.responses.publisher.is_some() {
            return Ok(());
        }
        let name = self.responses.name.clone();
        let iox = iox_name(&name)?;
        let factory = pubsub_builder::<f64, ResponseHeader>(&self.node, &iox)
            .open()
            .map_err(|e| ProtocolError::ipc(format!("reopen service {name}"), e))?;
        // The service allows one publisher: drop the old one first.
        self.responses.publisher = None;
        self.responses.publisher = Some(sized_publisher(&name, &factory, capacity)?);
        self.responses.capacity = capacity;
        debug!(subsystem = %self.subsystem, capacity, "response publisher resized");
        Ok(())
    }

    /// The node's subsystem.
    pub fn subsystem(&self) -> SubsystemId {
        self.subsystem
    }

    /// The session nonce, once a `Setup` arrived.
    pub fn nonce(&self) -> Option<u64> {
        self.nonce
    }

    /// Checks and decodes a prediction against the session nonce, `round` and `shape`.
    /// `Err(NonceMismatch)` with expected 0 before any `Setup`.
    pub fn decode<'p>(
        &self,
        prediction: &'p ReceivedPrediction,
        round: RoundRule,
        shape: Shape,
    ) -> Result<ToNode<'p>, ProtocolError> {
        prediction.decode(&Expected {
            nonce: self.nonce.unwrap_or(0),
            subsystem: self.subsystem,
            round,
            shape,
        })
    }

    /// Sends the response of `round` (with the session nonce from `Setup`; before any
    /// `Setup` the nonce is 0 and the coordinator drops the response as foreign).
    pub fn send_response(
        &self,
        round: u64,
        shape: Shape,
        summary: SolveSummary,
        data: &[f64],
    ) -> Result<(), ProtocolError> {
        let response = Response {
            nonce: self.nonce.unwrap_or(0),
            round,
            subsystem: self.subsystem,
            shape,
            summary,
            data,
        };
        self.responses.send(response.header()?, data)
    }

    /// Sends `data` under `header` exactly as given: no check, no nonce filled in.
    ///
    /// Test hook only: fault-injection tests use it to play a node that sends garbage, a
    /// foreign nonce or another protocol version, and check that the coordinator refuses
    /// it. Production code sends with [`NodeLink::send_response`].
    #[doc(hidden)]
    pub fn send_raw_response(
        &self,
        header: ResponseHeader,
        data: &[f64],
    ) -> Result<(), ProtocolError> {
        self.responses.send(header, data)
    }

    /// The next event, or `Ok(None)` when `deadline` passes first. Control messages come
    /// before predictions; of several queued predictions only the newest is kept.
    pub fn wait(&mut self, deadline: Instant) -> Result<Option<NodeEvent>, ProtocolError> {
        loop {
            if let Some(event) = self.pending.pop_front() {
                return Ok(Some(event));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.wait_once(deadline.saturating_duration_since(now))?;
        }
    }

    fn wait_once(&mut self, timeout: Duration) -> Result<(), ProtocolError> {
        // One listener, no WaitSet: the coordinator notifies the predictions event after
        // every message to this node, `Setup` included (see `CoordinatorLink::send_setup`),
        // so waking on it and then draining both channels misses nothing. A WaitSet built
        // per wait, with its two attachments and the liveness interval, cost ~16 us and ~20
        // system calls per wait (each attachment reads `/proc/sys/fs/epoll/max_user_watches`).
        // As a WaitSet's interval would: the run's nodes are listed when one wait lasted a
        // liveness period (listing them every period whatever the traffic cost ring-64
        // eight times its wall time: 65 nodes each scanning 66 every 200 ms).
        let mut terminate = false;
        let mut coordinator_died = false;
        let started = Instant::now();
        if self.node.wait(Duration::ZERO).is_err() {
            // A termination request (SIGTERM or SIGINT) arrived while this node computed.
            terminate = true;
        } else {
            let wait = timeout
                .min(self.options.liveness_period)
                .max(Duration::from_micros(1));
            match self
                .predictions
                .listener
                .timed_wait(|a| coordinator_died |= a.id == EVENT_NOTIFIER_DEAD, wait)
            {
                Ok(_) => {}
                Err(ListenerWaitError::InterruptSignal) => terminate = true,
                Err(e) => return Err(ProtocolError::ipc("node wait", e)),
            }
        }
        let reap = started.elapsed() >= self.options.liveness_period;

        let mut failure = None;
        let mut controls = Vec::new();
        let mut newest: Option<ReceivedPrediction> = None;
        // Control messages: their own notifications are never waited on; consume them.
        match self.control_in.consume_notifications() {
            Ok(dead) => coordinator_died |= dead,
            Err(e) => {
                failure.get_or_insert(e);
            }
        }
        loop {
            match self.control_in.receive() {
                Ok(Some(sample)) => match ControlToNode::decode(sample.payload()) {
                    Ok(msg) => controls.push(msg),
                    Err(e) => {
                        failure.get_or_insert(e);
                    }
                },
                Ok(None) => break,
                Err(e) => {
                    failure.get_or_insert(e);
                    break;
                }
            }
        }
        loop {
            // Release the older one before receiving the next.
            let older = newest.take();
            match self.predictions.receive() {
                Ok(Some(sample)) => {
                    if older.is_some() {
                        debug!(subsystem = %self.subsystem, "superseded prediction dropped");
                    }
                    drop(older);
                    newest = Some(ReceivedPrediction { sample });
                }
                Ok(None) => {
                    newest = older;
                    break;
                }
                Err(e) => {
                    newest = older;
                    failure.get_or_insert(e);
                    break;
                }
            }
        }

        for msg in controls {
            if let ControlToNode::Setup(setup) = &msg {
                if setup.subsystem != self.subsystem {
                    return Err(ProtocolError::SubsystemMismatch {
                        expected: self.subsystem,
                        got: setup.subsystem,
                    });
                }
                self.nonce = Some(setup.nonce);
            }
            self.pending.push_back(NodeEvent::Control(msg));
        }
        if let Some(p) = newest {
            self.pending
                .retain(|e| !matches!(e, NodeEvent::Prediction(_)));
            self.pending.push_back(NodeEvent::Prediction(p));
        }
        if let Some(e) = failure {
            return Err(e);
        }
        if reap
            && reap_dead_nodes(self.node.config())
                .iter()
                .any(|n| n == COORDINATOR_NODE_NAME)
        {
            coordinator_died = true;
        }
        if coordinator_died {
            warn!(subsystem = %self.subsystem, "coordinator died");
            self.pending.push_back(NodeEvent::CoordinatorDied);
        }
        if terminate {
            self.pending.push_back(NodeEvent::TerminationRequested);
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Helpers and cleanup.

fn new_waitset() -> Result<WaitSet<Svc>, ProtocolError> {
    WaitSetBuilder::new()
        .create::<Svc>()
        .map_err(|e| ProtocolError::ipc("create waitset", e))
}

fn attach<'w, 'a>(
    waitset: &'w WaitSet<Svc>,
    listener: &'a Listener<Svc>,
    name: &str,
) -> Result<WaitSetGuard<'w, 'a, Svc>, ProtocolError> {
    waitset
        .attach_notification(listener)
        .map_err(|e| ProtocolError::ipc(format!("attach listener of {name}"), e))
}

fn random_u64() -> u64 {
    use std::collections::hash_map::RandomState;
    use std::hash::{BuildHasher, Hasher};
    let mut h = RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0),
    );
    h.write_u32(std::process::id());
    h.finish()
}

/// The shared-memory directory iceoryx2 uses on this platform.
pub const SHM_DIR: &str = "/dev/shm";

/// Every file and directory a run has in `/dev/shm` and in iceoryx2's root folder
/// (`/tmp/iceoryx2` by default): the entries whose name starts with the run's prefix.
pub fn run_leftovers(run: &RunId) -> Result<Vec<PathBuf>, ProtocolError> {
    let config = run_config(run);
    let prefix = run.prefix();
    let root = PathBuf::from(config.global.root_path().to_string());
    let mut found = Vec::new();
    collect_prefixed(Path::new(SHM_DIR), &prefix, false, &mut found)?;
    collect_prefixed(&root, &prefix, true, &mut found)?;
    Ok(found)
}

fn collect_prefixed(
    dir: &Path,
    prefix: &str,
    recurse: bool,
    found: &mut Vec<PathBuf>,
) -> Result<(), ProtocolError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => {
            return Err(ProtocolError::Cleanup {
                path: dir.display().to_string(),
                message: e.to_string(),
            })
        }
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let matches = entry
            .file_name()
            .to_str()
            .is_some_and(|n| n.starts_with(prefix));
        if matches {
            found.push(path);
        } else if recurse && entry.file_type().is_ok_and(|t| t.is_dir()) {
            collect_prefixed(&path, prefix, recurse, found)?;
        }
    }
    Ok(())
}

/// Removes what a finished run leaves behind (iceoryx2 keeps one `..._global_mgmt` segment
/// per prefix after a clean exit; a crash leaves more). First reaps dead nodes of the run;
/// refuses with `Err(RunStillAlive)` if a node of the run is still alive. Returns the removed
/// paths.
pub fn remove_run_leftovers(run: &RunId) -> Result<Vec<PathBuf>, ProtocolError> {
    let config = run_config(run);
    reap_dead_nodes(&config);
    let mut alive = 0usize;
    Node::<Svc>::list(&config, |state| {
        if matches!(state, NodeState::Alive(_)) {
            alive += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ProtocolError::ipc(format!("list nodes of run {run}"), e))?;
    if alive > 0 {
        return Err(ProtocolError::RunStillAlive {
            run: run.to_string(),
            alive,
        });
    }
    let found = run_leftovers(run)?;
    for path in &found {
        let removed = if path.is_dir() {
            std::fs::remove_dir_all(path)
        } else {
            std::fs::remove_file(path)
        };
        match removed {
            Ok(()) => debug!(path = %path.display(), "removed run leftover"),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(ProtocolError::Cleanup {
                    path: path.display().to_string(),
                    message: e.to_string(),
                })
            }
        }
    }
    if !found.is_empty() {
        info!(run = %run, removed = found.len(), "removed run leftovers");
    }
    Ok(found)
}

/// The run a shared-memory or iceoryx2 file belongs to, from its name: `armada<len>_<id>_…`
/// gives `id` (the length makes the parse unambiguous). `None` for anything else.
pub fn run_of_file_name(name: &str) -> Option<RunId> {
    let rest = name.strip_prefix("armada")?;
    let digits = rest.bytes().take_while(u8::is_ascii_digit).count();
    if digits == 0 || digits > 2 {
        return None;
    }
    let len: usize = rest[..digits].parse().ok()?;
    let rest = rest[digits..].strip_prefix('_')?;
    let id = rest.get(..len)?;
    rest[len..].strip_prefix('_')?;
    let run = RunId::new(id).ok()?;
    // Round trip: the name must start with exactly this run's prefix.
    name.starts_with(&run.prefix()).then_some(run)
}

/// What one run has left in `/dev/shm` and iceoryx2's root folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Leftovers {
    /// The run.
    pub run: RunId,
    /// Its files and directories.
    pub paths: Vec<PathBuf>,
    /// Time since the newest of them was modified (zero if unknown).
    pub age: Duration,
}

/// Every run that has files in `/dev/shm` or iceoryx2's root folder, live or dead, sorted
/// by run id. `launch clean` removes those without a live process
/// ([`remove_run_leftovers`] checks).
pub fn all_leftovers() -> Result<Vec<Leftovers>, ProtocolError> {
    let root = PathBuf::from(Config::default().global.root_path().to_string());
    let mut found = Vec::new();
    collect_prefixed(Path::new(SHM_DIR), "armada", false, &mut found)?;
    collect_prefixed(&root, "armada", true, &mut found)?;
    let mut runs: std::collections::BTreeMap<RunId, Leftovers> = Default::default();
    let now = std::time::SystemTime::now();
    for path in found {
        let Some(run) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(run_of_file_name)
        else {
            continue;
        };
        let age = std::fs::symlink_metadata(&path)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| now.duration_since(t).ok())
            .unwrap_or_default();
        let entry = runs.entry(run.clone()).or_insert_with(|| Leftovers {
            run,
            paths: Vec::new(),
            age: Duration::MAX,
        });
        entry.paths.push(path);
        entry.age = entry.age.min(age);
    }
    Ok(runs.into_values().collect())
}
