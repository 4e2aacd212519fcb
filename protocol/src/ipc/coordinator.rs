//! The coordinator's end of a run: creates every service; one publisher per node-bound
//! channel, one subscriber and listener per coordinator-bound channel. Its waits are in
//! `coordinator_wait`.

use std::cell::{Cell, RefCell};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use tracing::{info, warn};

use super::coordinator_wait::{ControlWait, ResponseWait};
use super::liveness::{scan_nodes, Scan};
use super::ports::{check_termination, create_rx, create_tx, make_node, Rx, Tx};
use super::wait::{Waiter, Watched};
use super::{Svc, COORDINATOR_NODE_NAME};
use crate::coordinator_to_node::{ControlToNode, Prediction, PredictionHeader, Setup, ToNode};
use crate::naming::{service_name, Channel, RunId, SubsystemId};
use crate::node_to_coordinator::{self, ControlToCoordinator, Register, ResponseHeader};
use crate::{Expected, LinkError, PredictionKind, ProtocolError, RoundRule, Shape, WireError};

pub use super::coordinator_wait::{ReceivedResponse, RoundOutcome};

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
    /// How long a wait goes without checking for dead nodes.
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

/// What a wait for registrations does when a node process of the run dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnDeath {
    /// Return `Err(NodeDied)` at once.
    Fail,
    /// Forget the dead process and wait for a replacement (a supervisor restarts it).
    Wait,
}

/// The ports of one node's four channels.
#[derive(Debug)]
pub(super) struct CoordinatorPorts {
    pub(super) spec: NodeSpec,
    predictions: Tx<f64, PredictionHeader>,
    pub(super) responses: Rx<f64, ResponseHeader>,
    control_out: Tx<u8, ()>,
    pub(super) control_in: Rx<u8, ()>,
}

/// The coordinator's end of a run: creates every service; one publisher per node-bound
/// channel, one subscriber and listener per coordinator-bound channel.
#[derive(Debug)]
pub struct CoordinatorLink {
    run: RunId,
    pub(super) nonce: u64,
    options: CoordinatorOptions,
    pub(super) ports: Vec<CoordinatorPorts>,
    /// The pid each subsystem registered with (liveness is checked per process, so a
    /// replacement of a dead node is not mistaken for it).
    pub(super) pids: RefCell<Vec<Option<u32>>>,
    /// The continuation stage and proximal weight every prediction carries (see
    /// [`CoordinatorLink::set_stage`]).
    stage: Cell<(u32, f64)>,
    /// The closed-loop step every request carries (see [`CoordinatorLink::set_step`]).
    step: Cell<u64>,
    // Dropped last: ports before the node that owns them.
    node: Node<Svc>,
}

impl CoordinatorLink {
    /// Creates all services of `run` for `nodes`. Fails if a service of the same name exists
    /// (a live coordinator of the same run, or leftovers of a crashed one: see
    /// [`super::remove_run_leftovers`]) with an error of kind
    /// [`crate::IpcKind::AlreadyExists`].
    pub fn create(
        run: &RunId,
        nodes: &[NodeSpec],
        options: &CoordinatorOptions,
    ) -> Result<Self, ProtocolError> {
        for (i, a) in nodes.iter().enumerate() {
            if nodes[..i].iter().any(|b| b.subsystem == a.subsystem) {
                return Err(LinkError::DuplicateSubsystem(a.subsystem).into());
            }
        }
        let node = make_node(run, COORDINATOR_NODE_NAME)?;
        let mut ports = Vec::with_capacity(nodes.len());
        for spec in nodes {
            // A signal ends a long creation (hundreds of services) early.
            check_termination(&node)?;
            let ports_of = Self::create_ports(run, &node, spec, options)
                .map_err(|e| check_termination(&node).err().unwrap_or(e))?;
            ports.push(ports_of);
        }
        let nonce = random_u64();
        info!(run = %run, nodes = nodes.len(), nonce, "coordinator link created");
        Ok(Self {
            run: run.clone(),
            nonce,
            options: *options,
            pids: RefCell::new(vec![None; ports.len()]),
            stage: Cell::new((0, 0.0)),
            step: Cell::new(0),
            ports,
            node,
        })
    }

    /// Creates the four services of the node `spec` and this end's ports on them.
    fn create_ports(
        run: &RunId,
        node: &Node<Svc>,
        spec: &NodeSpec,
        options: &CoordinatorOptions,
    ) -> Result<CoordinatorPorts, LinkError> {
        let s = &spec.subsystem;
        let capacity = spec.prediction.payload_len().unwrap_or(usize::MAX);
        let predictions = create_tx(
            node,
            &service_name(run, Channel::CoordinatorToNode, s),
            capacity,
        )?;
        let responses = create_rx(node, &service_name(run, Channel::NodeToCoordinator, s))?;
        let control_out = create_tx(
            node,
            &service_name(run, Channel::ControlToNode, s),
            options.control_max_bytes,
        )?;
        // Created last: a node that could open it finds every other port in place.
        let control_in = create_rx(node, &service_name(run, Channel::ControlToCoordinator, s))?;
        Ok(CoordinatorPorts {
            spec: *spec,
            predictions,
            responses,
            control_out,
            control_in,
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

    fn port(&self, subsystem: SubsystemId) -> Result<&CoordinatorPorts, LinkError> {
        self.index(subsystem).map(|i| &self.ports[i])
    }

    pub(super) fn index(&self, subsystem: SubsystemId) -> Result<usize, LinkError> {
        self.ports
            .iter()
            .position(|p| p.spec.subsystem == subsystem)
            .ok_or(LinkError::UnknownSubsystem(subsystem))
    }

    /// The waiter over `listeners` with this link's liveness period.
    fn waiter<'a>(&'a self, listeners: &'a [Watched<'a>], drain_first: bool) -> Waiter<'a> {
        Waiter {
            node: &self.node,
            listeners,
            consumed: &[],
            liveness: self.options.liveness_period,
            drain_first,
        }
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
            ControlToCoordinator::Register(r) => {
                r.validate(s)?;
                info!(subsystem = %s, pid = r.pid, "node registered");
                self.pids.borrow_mut()[i] = Some(r.pid);
                Ok(Some(r))
            }
            // The word of a process that was set up before (a restart's predecessor, or
            // a replacement whose Ready nobody waited for): not a registration.
            ControlToCoordinator::Ready(_) => Ok(None),
        };
        let timeout = |missing| LinkError::RegistrationTimeout { missing };
        self.wait_control_of(subsystems, deadline, on_death, &accept, &timeout)
    }

    /// Waits for a `Ready` (the answer to the `Setup` of this nonce) of each of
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
                Err(WireError::RegistrationMismatch {
                    channel: s,
                    claimed: r.subsystem,
                }
                .into())
            }
            ControlToCoordinator::Ready(r) if r.nonce != self.nonce => {
                Err(WireError::NonceMismatch {
                    expected: self.nonce,
                    got: r.nonce,
                }
                .into())
            }
            ControlToCoordinator::Ready(r) => {
                info!(subsystem = %s, setup_ms = r.setup_micros as f64 / 1e3, "node set up");
                Ok(Some(r))
            }
            ControlToCoordinator::Register(_) => Err(LinkError::NodeDied(s).into()),
        };
        let timeout = |missing| LinkError::SetupTimeout { missing };
        self.wait_control_of(subsystems, deadline, OnDeath::Fail, &accept, &timeout)
    }

    /// The wait of [`Self::wait_registrations_of`] and [`Self::wait_ready_of`]: drains
    /// the control channels of `subsystems` until `accept` took a message of each
    /// (`Ok(None)`: skip it). Every channel is drained on every wake-up, and once before
    /// the first: a node's first notification may come before our listener exists.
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
        timeout: &dyn Fn(Vec<SubsystemId>) -> LinkError,
    ) -> Result<Vec<T>, ProtocolError> {
        let indices = subsystems
            .iter()
            .map(|s| self.index(*s))
            .collect::<Result<Vec<_>, _>>()?;
        let listeners: Vec<Watched<'_>> = indices
            .iter()
            .map(|&i| {
                let rx = &self.ports[i].control_in;
                (&rx.listener, rx.name.as_str())
            })
            .collect();
        let mut wait = ControlWait::new(self, subsystems, indices, on_death, accept, timeout);
        self.waiter(&listeners, true).run(deadline, &mut wait)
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
        Ok(p.predictions.wake()?)
    }

    /// Sends the request `kind` of `round` to `subsystem` (predictions to solve against,
    /// tangents, adjoint weights, or the predictions of a start exchange), at the stage of
    /// [`CoordinatorLink::set_stage`]; `data` must have the length of the subsystem's
    /// prediction shape.
    pub fn send_request(
        &self,
        kind: PredictionKind,
        subsystem: SubsystemId,
        round: u64,
        data: &[f64],
    ) -> Result<(), ProtocolError> {
        let p = self.port(subsystem)?;
        let (stage, proximal_weight) = self.stage.get();
        let msg = kind.message(Prediction {
            nonce: self.nonce,
            round,
            subsystem,
            shape: p.spec.prediction,
            data,
            stage,
            proximal_weight,
            step: self.step.get(),
        });
        Ok(p.predictions.send(msg.header()?, msg.payload())?)
    }

    /// Sets the continuation stage and its proximal weight that every later request
    /// carries (stage 0, weight 0 until then).
    pub fn set_stage(&self, stage: u32, proximal_weight: f64) {
        self.stage.set((stage, proximal_weight));
    }

    /// Sets the closed-loop step that every later request carries (0 until then).
    pub fn set_step(&self, step: u64) {
        self.step.set(step);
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
            let sent = p.control_out.send((), &bytes).map_err(ProtocolError::from);
            let r = sent.and_then(|()| Ok(p.predictions.send(hot.header()?, hot.payload())?));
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
            self.index(*s)?;
        }
        let mut wait = ResponseWait::new(self, round, subsystems);
        let listeners: Vec<Watched<'_>> = wait
            .watched()
            .iter()
            .map(|&i| {
                let rx = &self.ports[i].responses;
                (&rx.listener, rx.name.as_str())
            })
            .collect();
        self.waiter(&listeners, false).run(deadline, &mut wait)
    }

    /// Reaps dead iceoryx2 nodes of the run and returns the subsystems whose registered
    /// process is gone (or, not registered yet, whose node was found dead), whoever
    /// reaped them.
    pub fn dead_subsystems(&self) -> Vec<SubsystemId> {
        self.gone(&scan_nodes(self.node.config()))
    }

    /// The subsystems whose registered process `scan` did not find alive (see
    /// [`Self::dead_subsystems`]).
    pub(super) fn gone(&self, scan: &Scan) -> Vec<SubsystemId> {
        let pids = self.pids.borrow();
        self.ports
            .iter()
            .zip(pids.iter())
            .filter(|(p, pid)| scan.is_gone(&p.spec.subsystem.to_string(), **pid))
            .map(|(p, _)| p.spec.subsystem)
            .collect()
    }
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
