//! Relaying a subsystem's four services between hosts (ARCHITECTURE.md "More than one
//! machine"): on each host the run's processes keep talking iceoryx2; a relay stands in for
//! the peer that is on the other host and turns every message into a [`Frame`] for the
//! network, and every frame from the network back into a message.
//!
//! * [`RelaySide::ForNodes`], on the coordinator's host, stands in for the nodes placed
//!   elsewhere: it opens their services (the coordinator created them) the way a node does.
//!   Per relayed subsystem it owns an iceoryx2 node of the subsystem's name, through which it
//!   sends to the coordinator, and rewrites the pid of the node's `Register` to its own: the
//!   coordinator's liveness check then watches that stand-in. When the subsystem is lost
//!   ([`Frame::Lost`]: its process died, or its host dropped off), the stand-in goes, and the
//!   coordinator reports the subsystem dead at its next liveness scan.
//! * [`RelaySide::ForCoordinator`], on a host with placed nodes, stands in for the
//!   coordinator: it creates the subsystems' services (iceoryx2 node `coordinator`), so a
//!   node started there opens them as it would on the coordinator's host. It watches the
//!   nodes' processes (the pid each registered with) and reports a dead one as
//!   [`Frame::Lost`]; [`Frame::End`] (the coordinator is gone) becomes a `Shutdown` to the
//!   nodes.
//!
//! Each side is two halves, because iceoryx2 ports are not `Send` and the halves wait on
//! different things: [`RelayOut`] (the receiving ports, waiting on their listeners) and
//! [`RelayIn`] (the sending ports, fed by whatever receives from the network). On the nodes'
//! host `RelayIn` is created before `RelayOut`, whose `control_to_coordinator` services
//! come last, as the coordinator creates them.
//!
//! Frames carry the headers and payloads unchanged, so the nonce and round checks of both
//! ends apply across hosts as they do on one; a frame is encoded like a control message
//! (protocol version first), so hosts of different versions refuse each other's frames.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use tracing::{debug, info};

use super::liveness::{scan_nodes, Scan};
use super::opening::Opener;
use super::ports::{create_rx, create_tx, make_node, rx_ports, tx_ports, Rx, Tx};
use super::wait::{Wait, Waiter, Wake, Watched};
use super::{Svc, COORDINATOR_NODE_NAME};
use crate::coordinator_to_node::{ControlToNode, PredictionHeader};
use crate::naming::{plant_service_name, service_name, Channel, PlantChannel, RunId, SubsystemId};
use crate::node_to_coordinator::{ControlToCoordinator, ResponseHeader};
use crate::plant::{measurement_len, PlantHeader};
use crate::{control, LinkError, ProtocolError, Shutdown, WireError};

/// Name of the iceoryx2 node through which a relay on the coordinator's host receives.
pub const RELAY_NODE_NAME: &str = "relay";
/// Largest control message to a node (the coordinator's default, `Setup` with its scenario).
const CONTROL_TO_NODE_MAX_BYTES: usize = 256 * 1024;
/// Largest control message to the coordinator (a node's `Register` and `Ready`).
const CONTROL_TO_COORDINATOR_MAX_BYTES: usize = 1024;

/// Which peer a relay stands in for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RelaySide {
    /// On the coordinator's host: stands in for nodes placed on other hosts.
    ForNodes,
    /// On a host with placed nodes: stands in for the coordinator.
    ForCoordinator,
}

/// A relayed subsystem and the largest hot-path payloads of its two directions (in `f64`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Relayed {
    /// The subsystem.
    pub subsystem: SubsystemId,
    /// Largest request payload (the coordinator's predictions, tangents, ...).
    pub request_len: usize,
    /// Largest response payload.
    pub response_len: usize,
    /// In a closed loop, an arm's plan length (`2N` torques; 0 for the object): the
    /// plant's services of the subsystem are relayed too. `None` in an open-loop run.
    pub plan_len: Option<usize>,
}

/// One message of a subsystem's services as it crosses between hosts.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Frame {
    /// A hot-path request to the node, header and payload unchanged.
    Request {
        /// The prediction header.
        header: PredictionHeader,
        /// The payload.
        data: Vec<f64>,
    },
    /// A hot-path response to the coordinator, header and payload unchanged.
    Response {
        /// The response header.
        header: ResponseHeader,
        /// The payload.
        data: Vec<f64>,
    },
    /// The plant's measurement for the node (closed loop), header and payload unchanged.
    Measurement {
        /// The plant header.
        header: PlantHeader,
        /// The payload.
        data: Vec<f64>,
    },
    /// An arm's plan for the plant (closed loop), header and payload unchanged.
    Plan {
        /// The plant header.
        header: PlantHeader,
        /// The payload.
        data: Vec<f64>,
    },
    /// An encoded control message to the node (`Setup`, `Shutdown`).
    ToNode(Vec<u8>),
    /// An encoded control message to the coordinator (`Register`, `Ready`).
    ToCoordinator(Vec<u8>),
    /// From the nodes' host: the subsystem is gone.
    Lost {
        /// Why, for the log and the error.
        reason: String,
    },
    /// From the coordinator's host: the coordinator is gone; the nodes stop.
    End {
        /// Why.
        reason: String,
    },
}

impl Frame {
    /// The frame's bytes: the protocol version, then the bincode of the frame.
    pub fn encode(&self) -> Result<Vec<u8>, WireError> {
        control::encode(self)
    }

    /// A frame from `bytes` (checks the protocol version and the size limit).
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        control::decode(bytes)
    }
}

/// The sending hot-path half: requests on the nodes' host, responses on the coordinator's.
#[derive(Debug)]
enum HotTx {
    Requests(Tx<f64, PredictionHeader>),
    Responses(Tx<f64, ResponseHeader>),
}

/// The receiving hot-path half: requests on the coordinator's host, responses on the nodes'.
#[derive(Debug)]
enum HotRx {
    Requests(Rx<f64, PredictionHeader>),
    Responses(Rx<f64, ResponseHeader>),
}

impl HotRx {
    fn listener(&self) -> Watched<'_> {
        match self {
            HotRx::Requests(rx) => (&rx.listener, rx.name.as_str()),
            HotRx::Responses(rx) => (&rx.listener, rx.name.as_str()),
        }
    }
}

/// The sending ports of one subsystem.
#[derive(Debug)]
struct InPorts {
    hot: HotTx,
    control: Tx<u8, ()>,
    /// Closed loop: the measurements to the node (nodes' host), an arm's plans to the
    /// plant (coordinator's host).
    plant: Option<Tx<f64, PlantHeader>>,
    /// On the coordinator's host, the stand-in node of the subsystem (dropped last).
    _stand_in: Option<Node<Svc>>,
}

/// The sending half of a relay: turns frames from the network into messages on this host.
#[derive(Debug)]
pub struct RelayIn {
    side: RelaySide,
    /// `None` once the subsystem was lost (its ports and stand-in dropped).
    ports: Vec<Option<InPorts>>,
    subsystems: Vec<SubsystemId>,
    // Dropped last: the `coordinator` node on the nodes' host.
    _node: Option<Node<Svc>>,
}

/// What [`RelayIn::deliver`] did with a frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Delivered {
    /// Passed on to the process it is for.
    Passed,
    /// The subsystem is lost; its stand-in is gone (on the coordinator's host).
    Lost(String),
    /// The coordinator is gone; the node was told to stop (on the nodes' host).
    Ended(String),
    /// The subsystem was lost before; the frame was dropped.
    Dropped,
}

impl RelayIn {
    /// The sending ports for `subsystems` of `run` on `side`: created (nodes' host) or
    /// opened, retried until `deadline` (coordinator's host).
    pub fn create(
        run: &RunId,
        side: RelaySide,
        subsystems: &[Relayed],
        deadline: Instant,
    ) -> Result<Self, ProtocolError> {
        let mut ports = Vec::with_capacity(subsystems.len());
        let node = match side {
            RelaySide::ForCoordinator => {
                let node = make_node(run, COORDINATOR_NODE_NAME)?;
                for r in subsystems {
                    let s = &r.subsystem;
                    let hot = create_tx(
                        &node,
                        &service_name(run, Channel::CoordinatorToNode, s),
                        r.request_len,
                    )?;
                    let control = create_tx(
                        &node,
                        &service_name(run, Channel::ControlToNode, s),
                        CONTROL_TO_NODE_MAX_BYTES,
                    )?;
                    // As the plant creates it, for the node to open after `Setup`.
                    let plant = match r.plan_len {
                        Some(_) => Some(create_tx(
                            &node,
                            &plant_service_name(run, PlantChannel::Measurement, Some(*s)),
                            measurement_len(*s),
                        )?),
                        None => None,
                    };
                    ports.push(Some(InPorts {
                        hot: HotTx::Requests(hot),
                        control,
                        plant,
                        _stand_in: None,
                    }));
                }
                Some(node)
            }
            RelaySide::ForNodes => {
                for r in subsystems {
                    ports.push(Some(Self::stand_in(run, r, deadline)?));
                }
                None
            }
        };
        Ok(Self {
            side,
            subsystems: subsystems.iter().map(|r| r.subsystem).collect(),
            ports,
            _node: node,
        })
    }

    /// The stand-in of `r` on the coordinator's host: its node and its sending ports.
    fn stand_in(run: &RunId, r: &Relayed, deadline: Instant) -> Result<InPorts, ProtocolError> {
        let s = &r.subsystem;
        let node = make_node(run, &s.to_string())?;
        let opener = Opener {
            node: &node,
            deadline,
            started: Instant::now(),
            retry: Duration::from_millis(50),
        };
        let name = service_name(run, Channel::NodeToCoordinator, s);
        let hot = tx_ports(
            &name,
            &opener.pubsub(&name)?,
            &opener.event(&name)?,
            r.response_len,
        )?;
        let name = service_name(run, Channel::ControlToCoordinator, s);
        let control = tx_ports(
            &name,
            &opener.pubsub(&name)?,
            &opener.event(&name)?,
            CONTROL_TO_COORDINATOR_MAX_BYTES,
        )?;
        let plant = match (r.plan_len, s) {
            (Some(len), SubsystemId::Arm(_)) => {
                let name = plant_service_name(run, PlantChannel::Plan, Some(*s));
                Some(tx_ports(
                    &name,
                    &opener.pubsub(&name)?,
                    &opener.event(&name)?,
                    len.max(1),
                )?)
            }
            _ => None,
        };
        Ok(InPorts {
            hot: HotTx::Responses(hot),
            control,
            plant,
            _stand_in: Some(node),
        })
    }

    /// The relayed subsystems.
    pub fn subsystems(&self) -> &[SubsystemId] {
        &self.subsystems
    }

    /// Passes `frame`, which came for `subsystem`, on to the process it is for.
    pub fn deliver(
        &mut self,
        subsystem: SubsystemId,
        frame: Frame,
    ) -> Result<Delivered, ProtocolError> {
        let i = self
            .subsystems
            .iter()
            .position(|s| *s == subsystem)
            .ok_or(LinkError::UnknownSubsystem(subsystem))?;
        let Some(p) = &self.ports[i] else {
            return Ok(Delivered::Dropped);
        };
        let wrong = |what: &str| -> ProtocolError {
            LinkError::Relay {
                subsystem,
                what: format!("{what} on the {:?} side", self.side),
            }
            .into()
        };
        let plant = |what: &str| {
            p.plant
                .as_ref()
                .ok_or_else(|| wrong(&format!("{what} in an open-loop run")))
        };
        match (&p.hot, frame) {
            (HotTx::Requests(tx), Frame::Request { header, data }) => tx.send(header, &data)?,
            (HotTx::Requests(_), Frame::Measurement { header, data }) => {
                plant("a measurement")?.send(header, &data)?
            }
            (HotTx::Responses(_), Frame::Plan { header, data }) => {
                plant("a plan")?.send(header, &data)?
            }
            (HotTx::Requests(tx), Frame::ToNode(bytes)) => {
                p.control.send((), &bytes)?;
                // A node waits on its requests' event alone.
                tx.wake()?;
            }
            (HotTx::Requests(tx), Frame::End { reason }) => {
                let bytes = ControlToNode::Shutdown(Shutdown {
                    reason: reason.clone(),
                })
                .encode()?;
                p.control.send((), &bytes)?;
                tx.wake()?;
                return Ok(Delivered::Ended(reason));
            }
            (HotTx::Responses(tx), Frame::Response { header, data }) => tx.send(header, &data)?,
            (HotTx::Responses(_), Frame::ToCoordinator(bytes)) => {
                let bytes = match ControlToCoordinator::decode(&bytes)? {
                    // The coordinator watches the stand-in, in this process.
                    ControlToCoordinator::Register(mut r) => {
                        info!(subsystem = %subsystem, remote_pid = r.pid, "relayed node registered");
                        r.pid = std::process::id();
                        ControlToCoordinator::Register(r).encode()?
                    }
                    ControlToCoordinator::Ready(_) => bytes,
                };
                p.control.send((), &bytes)?;
            }
            (HotTx::Responses(_), Frame::Lost { reason }) => {
                self.ports[i] = None;
                return Ok(Delivered::Lost(reason));
            }
            (HotTx::Requests(_), f) => return Err(wrong(frame_kind(&f))),
            (HotTx::Responses(_), f) => return Err(wrong(frame_kind(&f))),
        }
        Ok(Delivered::Passed)
    }

    /// Drops the stand-in of `subsystem` (coordinator's host; its host dropped off): the
    /// coordinator sees the subsystem gone. False if it was gone already.
    pub fn lose(&mut self, subsystem: SubsystemId) -> bool {
        match self.subsystems.iter().position(|s| *s == subsystem) {
            Some(i) => self.ports[i].take().is_some(),
            None => false,
        }
    }
}

fn frame_kind(frame: &Frame) -> &'static str {
    match frame {
        Frame::Request { .. } => "a request",
        Frame::Response { .. } => "a response",
        Frame::Measurement { .. } => "a measurement",
        Frame::Plan { .. } => "a plan",
        Frame::ToNode(_) => "a control message to a node",
        Frame::ToCoordinator(_) => "a control message to the coordinator",
        Frame::Lost { .. } => "a loss report",
        Frame::End { .. } => "an end of run",
    }
}

/// The receiving ports of one subsystem.
#[derive(Debug)]
struct OutPorts {
    subsystem: SubsystemId,
    hot: HotRx,
    control: Rx<u8, ()>,
    /// Closed loop: the plant's measurements (coordinator's host), an arm's plans
    /// (nodes' host).
    plant: Option<Rx<f64, PlantHeader>>,
}

/// How the run stands after [`RelayOut::relay`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RelayState {
    /// Still relaying.
    Open,
    /// Nothing left to relay: the coordinator is gone (its host), or every node is
    /// (nodes' host).
    Ended,
    /// SIGINT or SIGTERM arrived.
    Interrupted,
}

/// The receiving half of a relay: turns the messages of this host's processes into frames.
#[derive(Debug)]
pub struct RelayOut {
    side: RelaySide,
    ports: Vec<OutPorts>,
    /// Nodes' host: the pid each node registered with; `None` before, or once lost.
    pids: Vec<Option<u32>>,
    /// Nodes' host: the subsystems reported lost.
    lost: Vec<bool>,
    liveness: Duration,
    /// When the host's processes were last listed: at least every `liveness`, also while
    /// messages keep coming (a wait lists them only after a quiet `liveness`).
    last_scan: Instant,
    /// Coordinator's host: consecutive listings without a live coordinator (two end the
    /// run: one may catch a node whose details are not written yet).
    coordinator_missing: u32,
    // Dropped last.
    node: Node<Svc>,
}

impl RelayOut {
    /// The receiving ports for `subsystems` of `run` on `side` (on the nodes' host, after
    /// [`RelayIn::create`]); `liveness` is how often the host's processes are checked.
    pub fn create(
        run: &RunId,
        side: RelaySide,
        subsystems: &[Relayed],
        deadline: Instant,
        liveness: Duration,
    ) -> Result<Self, ProtocolError> {
        let name = match side {
            RelaySide::ForNodes => RELAY_NODE_NAME,
            RelaySide::ForCoordinator => COORDINATOR_NODE_NAME,
        };
        let node = make_node(run, name)?;
        let mut ports = Vec::with_capacity(subsystems.len());
        for r in subsystems {
            let s = &r.subsystem;
            let hot_name = service_name(run, Channel::CoordinatorToNode, s);
            let control_name = service_name(run, Channel::ControlToNode, s);
            ports.push(match side {
                RelaySide::ForCoordinator => OutPorts {
                    subsystem: *s,
                    hot: HotRx::Responses(create_rx(
                        &node,
                        &service_name(run, Channel::NodeToCoordinator, s),
                    )?),
                    plant: match (r.plan_len, s) {
                        (Some(_), SubsystemId::Arm(_)) => Some(create_rx(
                            &node,
                            &plant_service_name(run, PlantChannel::Plan, Some(*s)),
                        )?),
                        _ => None,
                    },
                    control: create_rx(
                        &node,
                        &service_name(run, Channel::ControlToCoordinator, s),
                    )?,
                },
                RelaySide::ForNodes => {
                    let opener = Opener {
                        node: &node,
                        deadline,
                        started: Instant::now(),
                        retry: Duration::from_millis(50),
                    };
                    OutPorts {
                        subsystem: *s,
                        hot: HotRx::Requests(rx_ports(
                            &hot_name,
                            &opener.pubsub(&hot_name)?,
                            &opener.event(&hot_name)?,
                        )?),
                        control: rx_ports(
                            &control_name,
                            &opener.pubsub(&control_name)?,
                            &opener.event(&control_name)?,
                        )?,
                        plant: match r.plan_len {
                            Some(_) => {
                                let name =
                                    plant_service_name(run, PlantChannel::Measurement, Some(*s));
                                Some(rx_ports(
                                    &name,
                                    &opener.pubsub(&name)?,
                                    &opener.event(&name)?,
                                )?)
                            }
                            None => None,
                        },
                    }
                }
            });
        }
        Ok(Self {
            side,
            pids: vec![None; ports.len()],
            lost: vec![false; ports.len()],
            ports,
            liveness,
            last_scan: Instant::now(),
            coordinator_missing: 0,
            node,
        })
    }

    /// Waits up to `timeout` for messages and hands each, as a frame for its subsystem, to
    /// `each`; what the liveness scan found comes as frames too: [`Frame::Lost`] for a node
    /// process gone (nodes' host), [`Frame::End`] to every subsystem once the coordinator is
    /// gone (coordinator's host).
    pub fn relay(
        &mut self,
        timeout: Duration,
        each: &mut dyn FnMut(SubsystemId, Frame),
    ) -> Result<RelayState, ProtocolError> {
        let listeners: Vec<Watched<'_>> = self
            .ports
            .iter()
            .flat_map(|p| {
                let plant = p.plant.as_ref().map(|rx| (&rx.listener, rx.name.as_str()));
                [
                    Some(p.hot.listener()),
                    Some((&p.control.listener, p.control.name.as_str())),
                    plant,
                ]
            })
            .flatten()
            .collect();
        let waiter = Waiter {
            node: &self.node,
            listeners: &listeners,
            consumed: &[],
            liveness: self.liveness,
            drain_first: true,
        };
        let mut wait = RelayWait {
            side: self.side,
            ports: &self.ports,
            pids: &mut self.pids,
            lost: &mut self.lost,
            coordinator_missing: &mut self.coordinator_missing,
            each,
            state: None,
            sent: false,
            scanned: false,
        };
        let state = waiter.run(Instant::now() + timeout, &mut wait)?;
        if wait.scanned {
            self.last_scan = Instant::now();
        } else if state == RelayState::Open && self.last_scan.elapsed() >= self.liveness {
            wait.check(&scan_nodes(self.node.config()));
            self.last_scan = Instant::now();
            return Ok(wait.state.unwrap_or(state));
        }
        Ok(state)
    }
}

/// One [`RelayOut::relay`]: done once something was handed on or the state changed.
struct RelayWait<'a, 'f> {
    side: RelaySide,
    ports: &'a [OutPorts],
    pids: &'a mut [Option<u32>],
    lost: &'a mut [bool],
    coordinator_missing: &'a mut u32,
    each: &'a mut (dyn FnMut(SubsystemId, Frame) + 'f),
    state: Option<RelayState>,
    sent: bool,
    /// The wait listed the host's processes.
    scanned: bool,
}

impl RelayWait<'_, '_> {
    /// What a listing of the host's processes means on this side.
    fn check(&mut self, scan: &Scan) {
        match self.side {
            RelaySide::ForCoordinator => self.check_nodes(scan),
            RelaySide::ForNodes => self.check_coordinator(scan),
        }
    }

    /// Nodes' host: reports each node whose process is gone (the one it registered with;
    /// before it registered, a dead node of its name and none alive).
    fn check_nodes(&mut self, scan: &Scan) {
        for (i, p) in self.ports.iter().enumerate() {
            let name = p.subsystem.to_string();
            if self.lost[i] || !scan.is_gone(&name, self.pids[i]) {
                continue;
            }
            self.lost[i] = true;
            let reason = match self.pids[i].take() {
                Some(pid) => format!("its node process (pid {pid}) is gone"),
                None => "its node process died before it registered".to_owned(),
            };
            debug!(subsystem = %p.subsystem, reason, "relayed node process is gone");
            (self.each)(p.subsystem, Frame::Lost { reason });
            self.sent = true;
        }
        if self.lost.iter().all(|l| *l) {
            self.state = Some(RelayState::Ended);
        }
    }

    /// Coordinator's host: ends the run on every host once the coordinator is gone.
    fn check_coordinator(&mut self, scan: &Scan) {
        if scan.found_alive(COORDINATOR_NODE_NAME) {
            *self.coordinator_missing = 0;
            return;
        }
        *self.coordinator_missing += 1;
        if *self.coordinator_missing < 2 {
            return;
        }
        for p in self.ports {
            (self.each)(
                p.subsystem,
                Frame::End {
                    reason: "the coordinator's process is gone".into(),
                },
            );
        }
        self.state = Some(RelayState::Ended);
    }
}

impl Wait for RelayWait<'_, '_> {
    type Output = RelayState;

    fn done(&mut self) -> Option<RelayState> {
        match self.state {
            Some(s) => Some(s),
            None if self.sent => Some(RelayState::Open),
            None => None,
        }
    }

    fn drain(&mut self, _notified: &[bool]) -> Result<(), ProtocolError> {
        // Every port on every wake-up (a message may come before its notification), hot
        // path first: a node reads its control channel when woken on its requests.
        for (i, p) in self.ports.iter().enumerate() {
            let s = p.subsystem;
            let each = &mut *self.each;
            let mut sent = false;
            // The plant's samples first: a measurement precedes the step's request.
            if let Some(rx) = &p.plant {
                let side = self.side;
                rx.drain(|m| {
                    sent = true;
                    let (header, data) = (*m.user_header(), m.payload().to_vec());
                    each(
                        s,
                        match side {
                            RelaySide::ForNodes => Frame::Measurement { header, data },
                            RelaySide::ForCoordinator => Frame::Plan { header, data },
                        },
                    );
                })?;
            }
            match &p.hot {
                HotRx::Requests(rx) => rx.drain(|m| {
                    sent = true;
                    let (header, data) = (*m.user_header(), m.payload().to_vec());
                    each(s, Frame::Request { header, data });
                })?,
                HotRx::Responses(rx) => rx.drain(|m| {
                    sent = true;
                    let (header, data) = (*m.user_header(), m.payload().to_vec());
                    each(s, Frame::Response { header, data });
                })?,
            }
            let pid = &mut self.pids[i];
            p.control.drain(|m| {
                sent = true;
                let bytes = m.payload().to_vec();
                match self.side {
                    RelaySide::ForNodes => each(s, Frame::ToNode(bytes)),
                    RelaySide::ForCoordinator => {
                        if let Ok(ControlToCoordinator::Register(r)) =
                            ControlToCoordinator::decode(&bytes)
                        {
                            *pid = Some(r.pid);
                        }
                        each(s, Frame::ToCoordinator(bytes))
                    }
                }
            })?;
            self.sent |= sent;
        }
        Ok(())
    }

    fn woke(&mut self, wake: &Wake) -> Result<Option<RelayState>, ProtocolError> {
        if wake.terminate {
            return Ok(Some(RelayState::Interrupted));
        }
        if let Some(scan) = &wake.scan {
            self.scanned = true;
            self.check(scan);
        }
        Ok(self.done())
    }

    fn timed_out(&mut self) -> Result<RelayState, ProtocolError> {
        Ok(self.state.unwrap_or(RelayState::Open))
    }
}
