//! A node's end of a run: opens the services of its subsystem (created by the coordinator),
//! registers, and waits for control messages and predictions.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use tracing::{debug, info};

use super::opening::Opener;
use super::plant::NodePlantPorts;
use super::ports::{
    iox_name, make_node, pubsub_builder, rx_ports, sized_publisher, tx_ports, Rx, Tx,
};
use super::wait::{Wait, Waiter, Wake};
use super::{Svc, COORDINATOR_NODE_NAME};
use crate::coordinator_to_node::{self, ControlToNode, PredictionHeader, ToNode};
use crate::naming::{service_name, Channel, RunId, SubsystemId};
use crate::node_to_coordinator::{self, Answer, ControlToCoordinator, Register, ResponseHeader};
use crate::{Expected, LinkError, ProtocolError, RoundRule, Shape, WireError};

/// Capacity of a node's control publisher: `Register` is a few bytes.
const NODE_CONTROL_MAX_BYTES: usize = 1024;

/// Tunables of [`NodeLink::open`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeOptions {
    /// How long to wait for the coordinator's services.
    pub open_timeout: Duration,
    /// Pause between attempts to open a missing service.
    pub retry_period: Duration,
    /// How long a wait goes without checking whether the coordinator died.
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
    pub fn decode(&self, expected: &Expected) -> Result<ToNode<'_>, WireError> {
        coordinator_to_node::decode(self.header(), self.payload(), expected)
    }
}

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
    run: RunId,
    /// The plant's services, in a closed loop (see [`NodeLink::open_plant`]).
    plant: Option<NodePlantPorts>,
    // Dropped last.
    node: Node<Svc>,
}

impl NodeLink {
    /// Opens the services of `subsystem` in `run` (waiting for the coordinator to create
    /// them, up to `options.open_timeout`) and sends `Register`. `response_capacity` is the
    /// largest response payload in `f64` (`2 * n_sequences * samples`); a node that learns it
    /// only from `Setup` opens with 1 and calls [`NodeLink::set_response_capacity`].
    /// SIGINT or SIGTERM meanwhile gives `Err(Interrupted)`.
    pub fn open(
        run: &RunId,
        subsystem: SubsystemId,
        response_capacity: usize,
        options: &NodeOptions,
    ) -> Result<Self, ProtocolError> {
        let node = make_node(run, &subsystem.to_string())?;
        info!(run = %run, subsystem = %subsystem, "waiting for the coordinator's services");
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
            run: run.clone(),
            plant: None,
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
        let nonce = self.nonce.ok_or(LinkError::NotSetUp)?;
        let ready = ControlToCoordinator::Ready(node_to_coordinator::Ready {
            subsystem: self.subsystem,
            nonce,
            setup_micros: u64::try_from(setup.as_micros()).unwrap_or(u64::MAX),
        })
        .encode()?;
        Ok(self.control_out.send((), &ready)?)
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
            .map_err(|e| LinkError::ipc(format!("reopen service {name}"), e))?;
        // The service allows one publisher: drop the old one first.
        self.responses.publisher = None;
        self.responses.publisher = Some(sized_publisher(&name, &factory, capacity)?);
        self.responses.capacity = capacity;
        debug!(subsystem = %self.subsystem, capacity, "response publisher resized");
        Ok(())
    }

    /// Opens the plant's services of this node's subsystem (a closed loop), waiting up to
    /// the open timeout for the plant; an arm's plans hold `plan_len` numbers. Call it
    /// after `Setup`, before `Ready`.
    pub fn open_plant(&mut self, plan_len: usize) -> Result<(), ProtocolError> {
        let ports = NodePlantPorts::open(
            &self.node,
            &self.run,
            self.subsystem,
            plan_len,
            self.options.open_timeout,
        )?;
        self.plant = Some(ports);
        info!(subsystem = %self.subsystem, "plant services open");
        Ok(())
    }

    fn plant(&self) -> Result<&NodePlantPorts, ProtocolError> {
        self.plant.as_ref().ok_or_else(|| {
            LinkError::NoMeasurement {
                subsystem: self.subsystem,
                step: 0,
            }
            .into()
        })
    }

    /// The plant's measurement of `step` for this subsystem (published before the
    /// coordinator's `Step`, or again for a replacement node): waits for it up to the open
    /// timeout, `Err(NoMeasurement)` then.
    pub fn measurement(&self, step: u64) -> Result<Vec<f64>, ProtocolError> {
        let nonce = self.nonce.ok_or(LinkError::NotSetUp)?;
        let deadline = Instant::now() + self.options.open_timeout;
        self.plant()?.measurement(nonce, step, deadline)
    }

    /// Hands the arm's plan of `step` to the plant.
    pub fn send_plan(&self, step: u64, torques: &[f64]) -> Result<(), ProtocolError> {
        let nonce = self.nonce.ok_or(LinkError::NotSetUp)?;
        self.plant()?.send_plan(nonce, step, torques)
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
    ) -> Result<ToNode<'p>, WireError> {
        prediction.decode(&Expected {
            nonce: self.nonce.unwrap_or(0),
            subsystem: self.subsystem,
            round,
            shape,
        })
    }

    /// Sends the response of `round` (with the session nonce from `Setup`; before any
    /// `Setup` the nonce is 0 and the coordinator drops the response as foreign).
    pub fn send_response(&self, answer: Answer<'_>) -> Result<(), ProtocolError> {
        let response = answer.response(self.nonce.unwrap_or(0), self.subsystem);
        Ok(self.responses.send(response.header()?, answer.data)?)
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
        Ok(self.responses.send(header, data)?)
    }

    /// The next event, or `Ok(None)` when `deadline` passes first. Control messages come
    /// before predictions; of several queued predictions only the newest is kept.
    pub fn wait(&mut self, deadline: Instant) -> Result<Option<NodeEvent>, ProtocolError> {
        if self.pending.is_empty() {
            // The coordinator notifies the predictions event after every message to this
            // node, `Setup` included (see `CoordinatorLink::send_setup`), so waking on it
            // and then draining both channels misses nothing.
            let listeners = [(&self.predictions.listener, self.predictions.name.as_str())];
            let consumed = [(&self.control_in.listener, self.control_in.name.as_str())];
            let waiter = Waiter {
                node: &self.node,
                listeners: &listeners,
                consumed: &consumed,
                liveness: self.options.liveness_period,
                drain_first: false,
            };
            let mut wait = NodeWait {
                subsystem: self.subsystem,
                nonce: &mut self.nonce,
                pending: &mut self.pending,
                control_in: &self.control_in,
                predictions: &self.predictions,
            };
            waiter.run(deadline, &mut wait)?;
        }
        Ok(self.pending.pop_front())
    }
}

/// A node's wait: for any event (a control message, a prediction, the coordinator's death,
/// a signal), queued in `pending`.
struct NodeWait<'a> {
    subsystem: SubsystemId,
    nonce: &'a mut Option<u64>,
    pending: &'a mut VecDeque<NodeEvent>,
    control_in: &'a Rx<u8, ()>,
    predictions: &'a Rx<f64, PredictionHeader>,
}

impl Wait for NodeWait<'_> {
    type Output = ();

    fn done(&mut self) -> Option<()> {
        (!self.pending.is_empty()).then_some(())
    }

    fn drain(&mut self, _notified: &[bool]) -> Result<(), ProtocolError> {
        let mut failure: Option<ProtocolError> = None;
        let mut controls = Vec::new();
        let drained =
            self.control_in
                .drain(|sample| match ControlToNode::decode(sample.payload()) {
                    Ok(msg) => controls.push(msg),
                    Err(e) => {
                        failure.get_or_insert(e.into());
                    }
                });
        if let Err(e) = drained {
            failure.get_or_insert(e.into());
        }
        let id = self.subsystem;
        let mut newest: Option<ReceivedPrediction> = None;
        let drained = self.predictions.drain(|sample| {
            if newest.replace(ReceivedPrediction { sample }).is_some() {
                debug!(subsystem = %id, "superseded prediction dropped");
            }
        });
        if let Err(e) = drained {
            failure.get_or_insert(e.into());
        }
        for msg in controls {
            if let ControlToNode::Setup(setup) = &msg {
                if setup.subsystem != id {
                    return Err(WireError::SubsystemMismatch {
                        expected: id,
                        got: setup.subsystem,
                    }
                    .into());
                }
                *self.nonce = Some(setup.nonce);
            }
            self.pending.push_back(NodeEvent::Control(msg));
        }
        if let Some(p) = newest {
            self.pending
                .retain(|e| !matches!(e, NodeEvent::Prediction(_)));
            self.pending.push_back(NodeEvent::Prediction(p));
        }
        failure.map_or(Ok(()), Err)
    }

    fn woke(&mut self, wake: &Wake) -> Result<Option<()>, ProtocolError> {
        // A dead-notifier event is a hint, not proof: any process that can open the
        // service may send that event id. The scan it triggered decides: the coordinator
        // is dead if it is listed dead, or, after such an event (whoever reaped it first
        // sends one), if it is no longer listed alive.
        let died = wake.scan.as_ref().is_some_and(|scan| {
            scan.found_dead(COORDINATOR_NODE_NAME)
                || (wake.notifier_died && !scan.found_alive(COORDINATOR_NODE_NAME))
        });
        if died {
            // The node's process reports it (its service ends with that error).
            debug!(subsystem = %self.subsystem, "coordinator died");
            self.pending.push_back(NodeEvent::CoordinatorDied);
        }
        if wake.terminate {
            self.pending.push_back(NodeEvent::TerminationRequested);
        }
        Ok(None)
    }

    fn timed_out(&mut self) -> Result<(), ProtocolError> {
        Ok(())
    }
}
