//! An in-memory [`Link`]: the node's round loop driven by a test (or a replay of recorded
//! requests) in one process, through the same encoders and decoders the wire uses.
//!
//! [`pair`] gives the node's end ([`MemoryLink`]) and the coordinator's end
//! ([`CoordinatorEnd`]), joined by channels. The coordinator's end builds every message with
//! the protocol's own encoders, so the server sees what it would see over iceoryx2.

use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use protocol::ipc::NodeEvent;
use protocol::{
    Answer, ControlToNode, LinkError, MessageKind, Prediction, PredictionHeader, ProtocolError,
    ResponseHeader, Setup, Shape, Shutdown, SubsystemId, ToNode, WireError,
};

use super::codec;
use super::server::Link;

/// A request as the node receives it: header and payload.
#[derive(Debug, Clone)]
pub struct MemoryMessage {
    /// The header, as the coordinator encoded it.
    pub header: PredictionHeader,
    /// The payload.
    pub data: Vec<f64>,
}

/// What the node sends back.
#[derive(Debug, Clone, PartialEq)]
pub enum FromNode {
    /// `Ready` after `Setup`, with the setup time.
    Ready(Duration),
    /// A response: its header and payload.
    Response(ResponseHeader, Vec<f64>),
}

/// The node's end of an in-memory link.
#[derive(Debug)]
pub struct MemoryLink {
    subsystem: SubsystemId,
    nonce: Option<u64>,
    incoming: Receiver<NodeEvent<MemoryMessage>>,
    outgoing: Sender<FromNode>,
}

/// The coordinator's end of an in-memory link.
#[derive(Debug)]
pub struct CoordinatorEnd {
    subsystem: SubsystemId,
    nonce: u64,
    outgoing: Sender<NodeEvent<MemoryMessage>>,
    incoming: Receiver<FromNode>,
}

/// A link for `subsystem`: the node's end and the coordinator's.
pub fn pair(subsystem: SubsystemId) -> (MemoryLink, CoordinatorEnd) {
    let (to_node, from_coordinator) = channel();
    let (to_coordinator, from_node) = channel();
    (
        MemoryLink {
            subsystem,
            nonce: None,
            incoming: from_coordinator,
            outgoing: to_coordinator,
        },
        CoordinatorEnd {
            subsystem,
            nonce: 0x5e55_10a0_0000_0001,
            outgoing: to_node,
            incoming: from_node,
        },
    )
}

/// The other end is gone.
fn closed() -> ProtocolError {
    LinkError::Closed("the in-memory link's other end dropped".into()).into()
}

impl Link for MemoryLink {
    type Message = MemoryMessage;

    fn subsystem(&self) -> SubsystemId {
        self.subsystem
    }

    fn nonce(&self) -> Option<u64> {
        self.nonce
    }

    fn wait(
        &mut self,
        deadline: Instant,
    ) -> Result<Option<NodeEvent<MemoryMessage>>, ProtocolError> {
        let event = match self
            .incoming
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            Ok(event) => event,
            Err(RecvTimeoutError::Timeout) => return Ok(None),
            Err(RecvTimeoutError::Disconnected) => NodeEvent::CoordinatorDied,
        };
        if let NodeEvent::Control(ControlToNode::Setup(setup)) = &event {
            // The same rule as the iceoryx2 link: a Setup for another subsystem is an error.
            if setup.subsystem != self.subsystem {
                return Err(WireError::SubsystemMismatch {
                    expected: self.subsystem,
                    got: setup.subsystem,
                }
                .into());
            }
            self.nonce = Some(setup.nonce);
        }
        Ok(Some(event))
    }

    fn parts<'m>(&self, message: &'m MemoryMessage) -> (&'m PredictionHeader, &'m [f64]) {
        (&message.header, &message.data)
    }

    fn set_response_capacity(&mut self, _capacity: usize) -> Result<(), ProtocolError> {
        Ok(())
    }

    fn send_ready(&self, setup: Duration) -> Result<(), ProtocolError> {
        self.outgoing
            .send(FromNode::Ready(setup))
            .map_err(|_| closed())
    }

    fn send_response(&self, answer: Answer<'_>) -> Result<(), ProtocolError> {
        let header = answer
            .response(self.nonce.unwrap_or(0), self.subsystem)
            .header()?;
        self.outgoing
            .send(FromNode::Response(header, answer.data.to_vec()))
            .map_err(|_| closed())
    }
}

impl CoordinatorEnd {
    /// The session nonce this end puts in `Setup` and every request.
    pub fn nonce(&self) -> u64 {
        self.nonce
    }

    fn send(&self, event: NodeEvent<MemoryMessage>) -> Result<(), ProtocolError> {
        self.outgoing.send(event).map_err(|_| closed())
    }

    /// Sends `Setup` with `scenario_toml` and `settings` (see
    /// [`NodeSettings`](crate::settings::NodeSettings)).
    pub fn setup(&self, scenario_toml: &str, settings: &[u8]) -> Result<(), ProtocolError> {
        self.send(NodeEvent::Control(ControlToNode::Setup(Setup {
            nonce: self.nonce,
            subsystem: self.subsystem,
            scenario_toml: scenario_toml.to_owned(),
            settings: settings.to_vec(),
        })))
    }

    /// Sends the request `kind` (`Predict`, `Tangent`, `Adjoint`, `Simulate`, `Step` or
    /// `Commit`; any other kind is sent as `Predict`) of `round` with the two sequences `first` and
    /// `second` of two-vectors, at continuation `stage` with its proximal `weight`.
    pub fn request(
        &self,
        kind: MessageKind,
        round: u64,
        first: &[f64],
        second: &[f64],
        stage: u32,
        weight: f64,
    ) -> Result<(), ProtocolError> {
        let mut data = Vec::new();
        codec::write_request(&mut data, first, second);
        let samples = u32::try_from(first.len() / 2).unwrap_or(u32::MAX);
        let prediction = Prediction {
            nonce: self.nonce,
            round,
            subsystem: self.subsystem,
            shape: Shape::new(codec::REQUEST_SEQUENCES, samples),
            data: &data,
            stage,
            step: 0,
            proximal_weight: weight,
        };
        let message = match kind {
            MessageKind::Tangent => ToNode::Tangent(prediction),
            MessageKind::Adjoint => ToNode::Adjoint(prediction),
            MessageKind::Simulate => ToNode::Simulate(prediction),
            MessageKind::Step => ToNode::Step(prediction),
            MessageKind::Commit => ToNode::Commit(prediction),
            _ => ToNode::Predict(prediction),
        };
        let header = message.header()?;
        self.send(NodeEvent::Prediction(MemoryMessage { header, data }))
    }

    /// Sends a raw message exactly as given (to test how the server treats bad ones).
    pub fn raw(&self, header: PredictionHeader, data: Vec<f64>) -> Result<(), ProtocolError> {
        self.send(NodeEvent::Prediction(MemoryMessage { header, data }))
    }

    /// Tells the node to stop.
    pub fn shutdown(&self, reason: &str) -> Result<(), ProtocolError> {
        self.send(NodeEvent::Control(ControlToNode::Shutdown(Shutdown {
            reason: reason.to_owned(),
        })))
    }

    /// Plays a signal reaching the node.
    pub fn terminate(&self) -> Result<(), ProtocolError> {
        self.send(NodeEvent::TerminationRequested)
    }

    /// What the node sent next, waiting up to `timeout`.
    pub fn receive(&self, timeout: Duration) -> Option<FromNode> {
        self.incoming.recv_timeout(timeout).ok()
    }
}
