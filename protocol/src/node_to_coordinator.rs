//! Node -> coordinator: responses (hot path) and `Register` (control plane).

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::{
    check_common, check_len, check_version, control, stamp, Expected, MessageKind, Shape,
    SubsystemId, WireError, PROTOCOL_VERSION,
};

/// User header of the response service; the payload is `[f64]` in the crate's layout.
#[repr(C)]
#[derive(
    Debug, Default, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
pub struct ResponseHeader {
    /// [`PROTOCOL_VERSION`] of the sender.
    pub protocol_version: u32,
    /// [`MessageKind::Response`].
    pub kind: u32,
    /// Session nonce, echoed.
    pub nonce: u64,
    /// Round answered.
    pub round: u64,
    /// [`SubsystemId::code`] of the sender.
    pub subsystem: u32,
    /// Sequences in the payload.
    pub n_sequences: u32,
    /// Two-vectors per sequence.
    pub samples: u32,
    /// Zero; makes the padding explicit.
    pub reserved: u32,
    /// Local cost at the returned solution.
    pub local_cost: f64,
    /// Local solver iterations.
    pub iterations: u32,
    /// [`SolveStatus`] code.
    pub status: u32,
    /// Norm of the local gradient at the returned solution.
    pub gradient_norm: f64,
    /// Wall-clock time of the node's computation for the round: the local solve, the
    /// tangent, the adjoint or the simulation.
    pub solve_seconds: f64,
    /// In a continuation stage, the smallest eigenvalue of an arm's local Hessian
    /// without the proximal term at its answer; NaN when there is none.
    pub min_curvature: f64,
    /// CPU time of the node's computation for the round (its thread's, so without the
    /// time it waited for a core).
    pub cpu_seconds: f64,
}

/// How a local solve ended (wire codes; the solver's own status maps onto these).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum SolveStatus {
    /// Tolerances met.
    Converged = 1,
    /// Iteration budget used up.
    MaxIterations = 2,
    /// Time budget used up.
    MaxTime = 3,
    /// No more progress.
    Stalled = 4,
    /// The solve produced no usable answer (non-finite values, ...).
    Failed = 5,
}

impl SolveStatus {
    /// The wire value.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// Parses a wire value.
    pub fn from_code(code: u32) -> Result<Self, WireError> {
        Ok(match code {
            1 => SolveStatus::Converged,
            2 => SolveStatus::MaxIterations,
            3 => SolveStatus::MaxTime,
            4 => SolveStatus::Stalled,
            5 => SolveStatus::Failed,
            _ => return Err(WireError::UnknownStatus { code }),
        })
    }
}

/// The scalar report of a local solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveSummary {
    /// Local cost.
    pub local_cost: f64,
    /// Iterations.
    pub iterations: u32,
    /// Outcome.
    pub status: SolveStatus,
    /// Gradient norm.
    pub gradient_norm: f64,
    /// Wall-clock seconds.
    pub solve_seconds: f64,
    /// CPU seconds of the computing thread.
    pub cpu_seconds: f64,
    /// See [`ResponseHeader::min_curvature`] (`None` travels as NaN).
    pub min_curvature: Option<f64>,
}

/// One subsystem's answer for one round (borrowing its payload).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Response<'a> {
    /// Session nonce.
    pub nonce: u64,
    /// Round answered.
    pub round: u64,
    /// Sender.
    pub subsystem: SubsystemId,
    /// Shape of `data`.
    pub shape: Shape,
    /// Solve report.
    pub summary: SolveSummary,
    /// `2 * n_sequences * samples` values.
    pub data: &'a [f64],
}

/// What a node answers for one round, before the link adds the session nonce and the
/// sender: a [`Response`] without them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Answer<'a> {
    /// Round answered.
    pub round: u64,
    /// Shape of `data`.
    pub shape: Shape,
    /// Solve report.
    pub summary: SolveSummary,
    /// `2 * n_sequences * samples` values.
    pub data: &'a [f64],
}

impl<'a> Answer<'a> {
    /// The response of `subsystem` in the session `nonce`.
    pub fn response(self, nonce: u64, subsystem: SubsystemId) -> Response<'a> {
        Response {
            nonce,
            round: self.round,
            subsystem,
            shape: self.shape,
            summary: self.summary,
            data: self.data,
        }
    }
}

impl<'a> Response<'a> {
    /// The header to send with `data`; `Err(PayloadLength)` if `data` does not have the
    /// length its shape promises.
    pub fn header(&self) -> Result<ResponseHeader, WireError> {
        check_len(self.shape, self.data)?;
        Ok(ResponseHeader {
            protocol_version: PROTOCOL_VERSION,
            kind: MessageKind::Response.code(),
            nonce: self.nonce,
            round: self.round,
            subsystem: self.subsystem.code(),
            n_sequences: self.shape.n_sequences,
            samples: self.shape.samples,
            reserved: 0,
            local_cost: self.summary.local_cost,
            iterations: self.summary.iterations,
            status: self.summary.status.code(),
            gradient_norm: self.summary.gradient_norm,
            solve_seconds: self.summary.solve_seconds,
            min_curvature: self.summary.min_curvature.unwrap_or(f64::NAN),
            cpu_seconds: self.summary.cpu_seconds,
        })
    }
}

/// Decodes a received response; checks version, kind, nonce, subsystem, round, shape,
/// payload length and status. Never panics.
pub fn decode<'a>(
    header: &ResponseHeader,
    payload: &'a [f64],
    expected: &Expected,
) -> Result<Response<'a>, WireError> {
    check_version(header.protocol_version)?;
    if MessageKind::from_code(header.kind) != Some(MessageKind::Response) {
        return Err(WireError::UnexpectedKind {
            kind: header.kind,
            channel: "node_to_coordinator",
        });
    }
    let shape = Shape::new(header.n_sequences, header.samples);
    check_common(stamp!(header), payload.len(), expected, true)?;
    Ok(Response {
        nonce: header.nonce,
        round: header.round,
        subsystem: SubsystemId::from_code(header.subsystem),
        shape,
        summary: SolveSummary {
            local_cost: header.local_cost,
            iterations: header.iterations,
            status: SolveStatus::from_code(header.status)?,
            gradient_norm: header.gradient_norm,
            solve_seconds: header.solve_seconds,
            cpu_seconds: header.cpu_seconds,
            min_curvature: (!header.min_curvature.is_nan()).then_some(header.min_curvature),
        },
        data: payload,
    })
}

/// Node -> coordinator, first message of a node: who it is and which protocol it speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Register {
    /// [`PROTOCOL_VERSION`] of the node.
    pub protocol_version: u32,
    /// The node's subsystem.
    pub subsystem: SubsystemId,
    /// The node's process id (for the coordinator's log and supervision).
    pub pid: u32,
}

impl Register {
    /// A registration of this process for `subsystem`.
    pub fn new(subsystem: SubsystemId) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            subsystem,
            pid: std::process::id(),
        }
    }

    /// The coordinator's check at registration: same protocol version, right channel.
    pub fn validate(&self, channel: SubsystemId) -> Result<(), WireError> {
        check_version(self.protocol_version)?;
        if self.subsystem != channel {
            return Err(WireError::RegistrationMismatch {
                channel,
                claimed: self.subsystem,
            });
        }
        Ok(())
    }
}

/// A node's word that it has done what `Setup` asked: its local problem is built and
/// warmed up, and the next thing it waits for is a round. The coordinator starts the
/// coordination (and its clock) only when every node said so.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ready {
    /// The node's subsystem.
    pub subsystem: SubsystemId,
    /// The session nonce of the `Setup` it answers.
    pub nonce: u64,
    /// How long the setup took (µs): parsing the scenario, building and warming up the
    /// local problem, sizing the response publisher.
    pub setup_micros: u64,
}

/// A control-plane message to the coordinator.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlToCoordinator {
    /// See [`Register`].
    Register(Register),
    /// See [`Ready`].
    Ready(Ready),
}

impl ControlToCoordinator {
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
