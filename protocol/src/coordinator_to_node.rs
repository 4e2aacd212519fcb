//! Coordinator -> node: predictions (hot path) and `Setup` / `Shutdown` (control plane).

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::{
    check_common, check_len, check_version, control, stamp, Expected, MessageKind, Shape,
    SubsystemId, WireError, PROTOCOL_VERSION,
};

/// User header of the prediction service; the payload is `[f64]` in the crate's layout.
#[repr(C)]
#[derive(
    Debug, Default, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
pub struct PredictionHeader {
    /// [`PROTOCOL_VERSION`] of the sender.
    pub protocol_version: u32,
    /// [`MessageKind`] code: `Predict`, `Tangent`, `Adjoint`, `Simulate`, `Step`, `Commit`
    /// or `Shutdown`.
    pub kind: u32,
    /// Session nonce, from `Setup`.
    pub nonce: u64,
    /// Coordination round, increasing from 0 or 1.
    pub round: u64,
    /// [`SubsystemId::code`] of the receiver.
    pub subsystem: u32,
    /// Sequences in the payload.
    pub n_sequences: u32,
    /// Two-vectors per sequence.
    pub samples: u32,
    /// Continuation stage (0 without continuation; see [`Prediction::stage`]).
    pub stage: u32,
    /// Proximal weight of the stage (0: none).
    pub proximal_weight: f64,
    /// The closed-loop step the request belongs to (0 in an open-loop run).
    pub step: u64,
}

/// The predictions for one subsystem and round (borrowing its payload).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction<'a> {
    /// Session nonce.
    pub nonce: u64,
    /// Round.
    pub round: u64,
    /// Receiver.
    pub subsystem: SubsystemId,
    /// Shape of `data`.
    pub shape: Shape,
    /// `2 * n_sequences * samples` values.
    pub data: &'a [f64],
    /// The continuation stage: an arm that receives a new stage with a solve (or a start
    /// exchange) adds `proximal_weight/2 |tau - tau_now|^2` to its local objective,
    /// centred at its torques then; 0 (weight 0) without continuation.
    pub stage: u32,
    /// The stage's proximal weight (finite, at least 0).
    pub proximal_weight: f64,
    /// The closed-loop step (0 in an open-loop run). A `Step` message starts it; a
    /// `Commit` hands its plan to the plant.
    pub step: u64,
}

/// A decoded coordinator -> node hot-path message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ToNode<'a> {
    /// Solve against these predictions.
    Predict(Prediction<'a>),
    /// Answer the directional derivative of the last response along these prediction
    /// tangents (same layout as the predictions).
    Tangent(Prediction<'a>),
    /// Answer the transposed derivative of the last response for these weights on it
    /// (same layout as the predictions).
    Adjoint(Prediction<'a>),
    /// Report as to a prediction, with the torques held (no solve).
    Simulate(Prediction<'a>),
    /// Closed loop: step `step` begins. The node takes its part of the measured state from
    /// the plant's measurement service and the warm start in the payload (an arm's `2N`
    /// torques at the start of the first sequence, zero-padded), and answers at once.
    Step(Prediction<'a>),
    /// Closed loop: the step's plan is committed. An arm hands the plan in the payload
    /// (its `2N` torques, placed as in `Step`) to the plant's plan service; every node
    /// answers at once.
    Commit(Prediction<'a>),
    /// Stop (sent with an empty payload).
    Shutdown {
        /// Session nonce.
        nonce: u64,
        /// Round at which the coordinator stopped.
        round: u64,
        /// Receiver.
        subsystem: SubsystemId,
    },
}

impl<'a> ToNode<'a> {
    /// The header to send with [`ToNode::payload`]; `Err(PayloadLength)` if `data` does not
    /// have the length its shape promises.
    pub fn header(&self) -> Result<PredictionHeader, WireError> {
        Ok(match *self {
            ToNode::Predict(p)
            | ToNode::Tangent(p)
            | ToNode::Adjoint(p)
            | ToNode::Simulate(p)
            | ToNode::Step(p)
            | ToNode::Commit(p) => {
                check_len(p.shape, p.data)?;
                let kind = match self {
                    ToNode::Tangent(_) => MessageKind::Tangent,
                    ToNode::Adjoint(_) => MessageKind::Adjoint,
                    ToNode::Simulate(_) => MessageKind::Simulate,
                    ToNode::Step(_) => MessageKind::Step,
                    ToNode::Commit(_) => MessageKind::Commit,
                    _ => MessageKind::Predict,
                };
                PredictionHeader {
                    protocol_version: PROTOCOL_VERSION,
                    kind: kind.code(),
                    nonce: p.nonce,
                    round: p.round,
                    subsystem: p.subsystem.code(),
                    n_sequences: p.shape.n_sequences,
                    samples: p.shape.samples,
                    stage: p.stage,
                    proximal_weight: p.proximal_weight,
                    step: p.step,
                }
            }
            ToNode::Shutdown {
                nonce,
                round,
                subsystem,
            } => PredictionHeader {
                protocol_version: PROTOCOL_VERSION,
                kind: MessageKind::Shutdown.code(),
                nonce,
                round,
                subsystem: subsystem.code(),
                ..PredictionHeader::default()
            },
        })
    }

    /// The payload to send (empty for `Shutdown`).
    pub fn payload(&self) -> &'a [f64] {
        match *self {
            ToNode::Predict(p)
            | ToNode::Tangent(p)
            | ToNode::Adjoint(p)
            | ToNode::Simulate(p)
            | ToNode::Step(p)
            | ToNode::Commit(p) => p.data,
            ToNode::Shutdown { .. } => &[],
        }
    }

    /// The receiver.
    pub fn subsystem(&self) -> SubsystemId {
        match *self {
            ToNode::Predict(p)
            | ToNode::Tangent(p)
            | ToNode::Adjoint(p)
            | ToNode::Simulate(p)
            | ToNode::Step(p)
            | ToNode::Commit(p) => p.subsystem,
            ToNode::Shutdown { subsystem, .. } => subsystem,
        }
    }
}

/// Which of the four requests a prediction-shaped message is: what the one send path of
/// the coordinator's link takes (see `ipc::CoordinatorLink::send_request`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PredictionKind {
    /// [`ToNode::Predict`]: solve against these predictions.
    Predict,
    /// [`ToNode::Tangent`]: the directional derivative along these tangents.
    Tangent,
    /// [`ToNode::Adjoint`]: the transposed derivative for these weights.
    Adjoint,
    /// [`ToNode::Simulate`]: report with the torques held.
    Simulate,
    /// [`ToNode::Step`]: a closed-loop step begins.
    Step,
    /// [`ToNode::Commit`]: hand the step's plan to the plant.
    Commit,
}

impl PredictionKind {
    /// The message of this kind carrying `prediction`.
    pub fn message(self, prediction: Prediction<'_>) -> ToNode<'_> {
        match self {
            PredictionKind::Predict => ToNode::Predict(prediction),
            PredictionKind::Tangent => ToNode::Tangent(prediction),
            PredictionKind::Adjoint => ToNode::Adjoint(prediction),
            PredictionKind::Simulate => ToNode::Simulate(prediction),
            PredictionKind::Step => ToNode::Step(prediction),
            PredictionKind::Commit => ToNode::Commit(prediction),
        }
    }
}

/// Decodes a received prediction or tangent; checks version, kind, nonce, subsystem, round,
/// shape, payload length and proximal weight (a `Shutdown` skips the shape checks). Never panics.
pub fn decode<'a>(
    header: &PredictionHeader,
    payload: &'a [f64],
    expected: &Expected,
) -> Result<ToNode<'a>, WireError> {
    let kind = MessageKind::from_code(header.kind);
    // Version first: a peer of another version may use other kind codes.
    check_version(header.protocol_version)?;
    let is_predict = match kind {
        Some(MessageKind::Predict)
        | Some(MessageKind::Tangent)
        | Some(MessageKind::Adjoint)
        | Some(MessageKind::Simulate)
        | Some(MessageKind::Step)
        | Some(MessageKind::Commit) => true,
        Some(MessageKind::Shutdown) => false,
        _ => {
            return Err(WireError::UnexpectedKind {
                kind: header.kind,
                channel: "coordinator_to_node",
            })
        }
    };
    let shape = Shape::new(header.n_sequences, header.samples);
    check_common(stamp!(header), payload.len(), expected, is_predict)?;
    let subsystem = SubsystemId::from_code(header.subsystem);
    if is_predict && !(header.proximal_weight.is_finite() && header.proximal_weight >= 0.0) {
        return Err(WireError::InvalidProximalWeight {
            subsystem,
            stage: header.stage,
            weight: header.proximal_weight,
        });
    }
    Ok(if is_predict {
        let p = Prediction {
            nonce: header.nonce,
            round: header.round,
            subsystem,
            shape,
            data: payload,
            stage: header.stage,
            proximal_weight: header.proximal_weight,
            step: header.step,
        };
        match kind {
            Some(MessageKind::Step) => ToNode::Step(p),
            Some(MessageKind::Commit) => ToNode::Commit(p),
            Some(MessageKind::Tangent) => ToNode::Tangent(p),
            Some(MessageKind::Adjoint) => ToNode::Adjoint(p),
            Some(MessageKind::Simulate) => ToNode::Simulate(p),
            _ => ToNode::Predict(p),
        }
    } else {
        ToNode::Shutdown {
            nonce: header.nonce,
            round: header.round,
            subsystem,
        }
    })
}

/// Coordinator -> node, sent once after the node registered: everything the node needs to
/// build its local problem.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Setup {
    /// Session nonce; every hot-path message of the session carries it.
    pub nonce: u64,
    /// The receiver (checked by the node against its own id).
    pub subsystem: SubsystemId,
    /// The scenario file, verbatim.
    pub scenario_toml: String,
    /// Solver settings (local-problem kind, tolerances, ...), opaque to the protocol; the
    /// node crate defines and decodes them.
    pub settings: Vec<u8>,
}

/// Coordinator -> node: stop and exit cleanly.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shutdown {
    /// Why, for the node's log.
    pub reason: String,
}

/// A control-plane message to a node.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlToNode {
    /// See [`Setup`].
    Setup(Setup),
    /// See [`Shutdown`].
    Shutdown(Shutdown),
}

impl ControlToNode {
    /// Encodes with the version prefix (see [`crate::control`]).
    pub fn encode(&self) -> Result<Vec<u8>, WireError> {
        control::encode(self)
    }

    /// Decodes bytes from the wire; `Err` (never a panic) on garbage, trailing bytes or
    /// another protocol version.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        control::decode(bytes)
    }
}
