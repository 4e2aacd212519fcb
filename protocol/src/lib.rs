//! The wire of armada, and only the wire: service names, hot-path headers, control-plane
//! messages and a thin iceoryx2 layer ([`ipc`]) shared by the coordinator and node binaries.
//!
//! * [`naming`]: [`RunId`], [`SubsystemId`], [`Channel`], [`service_name`], [`run_config`].
//! * [`coordinator_to_node`]: predictions ([`PredictionHeader`] + `[f64]`) and the control
//!   messages `Setup` / `Shutdown`.
//! * [`node_to_coordinator`]: responses ([`ResponseHeader`] + `[f64]`) and `Register`.
//! * [`ipc`]: [`ipc::CoordinatorLink`], [`ipc::NodeLink`], [`ipc::remove_run_leftovers`].
//!
//! Hot-path payload layout (both directions): `n_sequences` consecutive sequences, each of
//! `samples` two-vectors stored as `[x0, y0, x1, y1, ...]`, i.e. `2 * samples` `f64` per
//! sequence and `2 * n_sequences * samples` in all.

pub mod control;
pub mod coordinator_to_node;
mod error;
pub mod ipc;
pub mod naming;
pub mod node_to_coordinator;
pub mod plant;

pub use coordinator_to_node::{
    ControlToNode, Prediction, PredictionHeader, PredictionKind, Setup, Shutdown, ToNode,
};
pub use error::{IpcKind, LinkError, ProtocolError, WireError};
pub use naming::{
    plant_service_name, run_config, service_name, Channel, PlantChannel, RunId, SubsystemId,
};
pub use node_to_coordinator::{
    Answer, ControlToCoordinator, Ready, Register, Response, ResponseHeader, SolveStatus,
    SolveSummary,
};

/// Version of this protocol; bump on any change of a header, a control message, a name
/// or of who is notified when (5: `Setup` also notifies the node's predictions event, the
/// one event a node waits on; 6: predictions carry the continuation stage and its
/// proximal weight; 7: responses carry the CPU time of the node's computation; 8: the
/// closed loop: requests carry their step, the `Step` and `Commit` messages, the plant's
/// services).
pub const PROTOCOL_VERSION: u32 = 8;

/// The `kind` field of both hot-path headers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum MessageKind {
    /// Coordinator -> node: predictions for a round; the node solves and answers.
    Predict = 1,
    /// Coordinator -> node: stop now (empty payload); the hot-path twin of the control
    /// `Shutdown`, for a node that only watches its prediction channel.
    Shutdown = 2,
    /// Node -> coordinator: the answer to a `Predict`, `Tangent`, `Adjoint` or
    /// `Simulate` of the same round.
    Response = 3,
    /// Coordinator -> node: prediction tangents for a round (same layout as `Predict`); the
    /// node answers with the directional derivative of its last response along them
    /// (Newton–Krylov's Jacobian-vector products). Added in protocol version 2.
    Tangent = 4,
    /// Coordinator -> node: weights on the node's last response (same layout as
    /// `Predict`); the node answers with the transposed derivative of that response: the
    /// weights on its predictions (the vector-Jacobian products of the `gradient` and
    /// `paper` coordination, `P^T e`). Added in protocol version 3.
    Adjoint = 5,
    /// Coordinator -> node: predictions (same layout as `Predict`); the node answers as
    /// to a `Predict` but with its torques held where they are: a simulation and adjoint
    /// sweep of its local model, no solve (the exchanges of the consistent start).
    /// Added in protocol version 3.
    Simulate = 6,
    /// Coordinator -> node: a closed-loop step begins (see `ToNode::Step`). Added in
    /// protocol version 8.
    Step = 7,
    /// Coordinator -> node: the step's plan is committed (see `ToNode::Commit`). Added in
    /// protocol version 8.
    Commit = 8,
}

impl MessageKind {
    /// The wire value.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// Parses a wire value; `None` for unknown values.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(MessageKind::Predict),
            2 => Some(MessageKind::Shutdown),
            3 => Some(MessageKind::Response),
            4 => Some(MessageKind::Tangent),
            5 => Some(MessageKind::Adjoint),
            6 => Some(MessageKind::Simulate),
            7 => Some(MessageKind::Step),
            8 => Some(MessageKind::Commit),
            _ => None,
        }
    }
}

/// The shape of a hot-path payload: `n_sequences` sequences of `samples` two-vectors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Shape {
    /// Number of sequences.
    pub n_sequences: u32,
    /// Two-vectors per sequence.
    pub samples: u32,
}

impl Shape {
    /// A shape.
    pub fn new(n_sequences: u32, samples: u32) -> Self {
        Self {
            n_sequences,
            samples,
        }
    }

    /// `2 * n_sequences * samples`, the payload length in `f64`; `None` on overflow.
    pub fn payload_len(self) -> Option<usize> {
        (self.n_sequences as usize)
            .checked_mul(self.samples as usize)?
            .checked_mul(2)
    }
}

/// Which rounds a receiver accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoundRule {
    /// Exactly this round (the coordinator waiting for the answers of its round).
    Exactly(u64),
    /// This round or a later one (a node that has answered up to `n - 1`).
    AtLeast(u64),
}

impl RoundRule {
    pub(crate) fn check(self, got: u64) -> Result<(), WireError> {
        let (ok, expected) = match self {
            RoundRule::Exactly(r) => (got == r, r),
            RoundRule::AtLeast(r) => (got >= r, r),
        };
        if ok {
            Ok(())
        } else {
            Err(WireError::RoundMismatch { expected, got })
        }
    }
}

/// What a receiver expects of a hot-path message; passed to the decoders.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Expected {
    /// The session nonce from `Setup`.
    pub nonce: u64,
    /// The subsystem of the channel.
    pub subsystem: SubsystemId,
    /// Accepted rounds.
    pub round: RoundRule,
    /// The shape the payload must have.
    pub shape: Shape,
}

/// Checks the header fields common to both directions, in a fixed order: version, nonce,
/// subsystem, round, shape, payload length.
/// `Err(VersionMismatch)` unless `theirs` is [`PROTOCOL_VERSION`].
pub(crate) fn check_version(theirs: u32) -> Result<(), WireError> {
    if theirs != PROTOCOL_VERSION {
        return Err(WireError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs,
        });
    }
    Ok(())
}

/// The fields every hot-path header carries, as [`check_common`] reads them.
pub(crate) struct Stamp {
    pub protocol_version: u32,
    pub nonce: u64,
    pub round: u64,
    pub subsystem: u32,
    pub shape: Shape,
}

/// The [`Stamp`] of a hot-path header (both have the same field names).
macro_rules! stamp {
    ($header:expr) => {
        $crate::Stamp {
            protocol_version: $header.protocol_version,
            nonce: $header.nonce,
            round: $header.round,
            subsystem: $header.subsystem,
            shape: $crate::Shape::new($header.n_sequences, $header.samples),
        }
    };
}
pub(crate) use stamp;

pub(crate) fn check_common(
    stamp: Stamp,
    payload_len: usize,
    expected: &Expected,
    check_shape: bool,
) -> Result<(), WireError> {
    let Stamp {
        protocol_version,
        nonce,
        round,
        subsystem,
        shape,
    } = stamp;
    check_version(protocol_version)?;
    if nonce != expected.nonce {
        return Err(WireError::NonceMismatch {
            expected: expected.nonce,
            got: nonce,
        });
    }
    let got = SubsystemId::from_code(subsystem);
    if got != expected.subsystem {
        return Err(WireError::SubsystemMismatch {
            expected: expected.subsystem,
            got,
        });
    }
    expected.round.check(round)?;
    if !check_shape {
        return Ok(());
    }
    if shape != expected.shape {
        return Err(WireError::ShapeMismatch {
            subsystem: got,
            expected_sequences: expected.shape.n_sequences,
            expected_samples: expected.shape.samples,
            got_sequences: shape.n_sequences,
            got_samples: shape.samples,
        });
    }
    let want = shape.payload_len().unwrap_or(usize::MAX);
    if payload_len != want {
        return Err(WireError::PayloadLength {
            expected: want,
            got: payload_len,
        });
    }
    Ok(())
}

/// Checks that `data` has the length `shape` promises (used before sending).
pub(crate) fn check_len(shape: Shape, data: &[f64]) -> Result<(), WireError> {
    let want = shape.payload_len().unwrap_or(usize::MAX);
    if data.len() != want {
        return Err(WireError::PayloadLength {
            expected: want,
            got: data.len(),
        });
    }
    Ok(())
}
