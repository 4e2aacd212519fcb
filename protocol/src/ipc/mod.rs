//! The iceoryx2 layer: services, ports, waits with deadlines, liveness, cleanup.
//!
//! Per subsystem `s` of a run there are four channels ([`Channel`]); each is a
//! publish-subscribe service plus an event service of the same name
//! ([`service_name`]). A sender loans a slice, writes header and payload, sends, then
//! notifies the event service; a receiver waits on the listener, consumes the notification
//! and then drains `receive()` until `None` (the one waiter of every wait: `wait`).
//!
//! Start order: the coordinator ([`CoordinatorLink::create`]) creates every service and all
//! of its own ports; the `control_to_coordinator` event service of a subsystem is created
//! last. A node ([`NodeLink::open`]) opens its services in the same order, retrying a missing
//! service every `retry_period` (default 50 ms) until its deadline or a termination signal.
//! The coordinator creates each receiving service's subscriber before its event service, and
//! a node opens the event service last, so a node's `Register` always finds the subscriber
//! (its notification may come before the listener exists: the registration wait drains every
//! port on each wake-up and once before waiting). Either process may start first; nobody
//! spins.
//!
//! Liveness is per process: the coordinator remembers the pid each node registered with,
//! so a replacement of a dead node (restart) is never taken for the dead one, and a death
//! is noticed whoever reaped the dead node first. A wait lists the run's iceoryx2 nodes
//! each time it has waited a liveness period (default 200 ms) without finishing; a dead
//! node (its process is gone) is reported by name (iceoryx2 node names are the subsystem
//! names and `coordinator`) and its stale resources are removed. If another process
//! cleans it first, the event services' `notifier_dead_event` tells us.
//!
//! Every iceoryx2 call of a run gets the run's config ([`run_config`]); iceoryx2's own log
//! goes through `logging`, one short line per message.
//!
//! Files: `ports` (the sending and receiving halves, their builders and sizes), `opening`
//! (a node's retrying open), `wait` (the waiter), `liveness` (node scans), `cleanup` (a
//! run's files), `coordinator` and `coordinator_wait` (the coordinator's end and its two
//! waits), `node` (a node's end and its wait), `relay` (a subsystem's services relayed
//! between hosts), `plant` (the closed loop's plant: its end, the
//! coordinator's and a node's), `logging` (iceoryx2's own log).
//!
//! Ports of `ipc::Service` are not `Send`: build a link in the thread that uses it.

mod cleanup;
mod coordinator;
mod coordinator_wait;
mod liveness;
mod logging;
mod node;
mod opening;
mod plant;
mod ports;
mod relay;
mod wait;

pub use cleanup::{
    all_leftovers, remove_run_leftovers, run_leftovers, run_of_file_name, Leftovers, SHM_DIR,
};
pub use coordinator::{
    CoordinatorLink, CoordinatorOptions, NodeSpec, OnDeath, ReceivedResponse, RoundOutcome,
};
pub use liveness::{count_live_nodes, live_nodes};
pub use node::{NodeEvent, NodeLink, NodeOptions, ReceivedPrediction};
pub use plant::{ArmPlan, NodePlantPorts, PlantClient, PlantEvent, PlantLink, PLANT_NODE_NAME};
pub use ports::{install_signal_handler, termination_requested};
pub use relay::{
    Delivered, Frame, RelayIn, RelayOut, RelaySide, RelayState, Relayed, RELAY_NODE_NAME,
};

#[cfg(doc)]
use crate::naming::{run_config, service_name, Channel};

use iceoryx2::prelude::EventId;

type Svc = iceoryx2::prelude::ipc::Service;

/// Event id notified after every sent message.
const EVENT_SENT: EventId = EventId::new(1);
/// Event id iceoryx2 emits after it cleaned up a dead notifier of the service.
const EVENT_NOTIFIER_DEAD: EventId = EventId::new(2);
/// Name of the coordinator's iceoryx2 node (nodes use their subsystem name).
const COORDINATOR_NODE_NAME: &str = "coordinator";
