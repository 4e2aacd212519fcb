//! The errors of the protocol crate, in two kinds: [`WireError`], what a decoder, an encoder
//! or a name parser can say about bytes and names (pure, no I/O), and [`LinkError`], what
//! goes wrong at run time on an iceoryx2 link (its calls, liveness, deadlines, cleanup).
//! [`ProtocolError`], the crate's error, is one of the two.
//!
//! Every variant that a caller decides on is typed: an iceoryx2 failure carries an
//! [`IpcKind`] besides its rendered detail, so that nobody matches on a message.

use crate::naming::SubsystemId;

/// The error of the protocol crate: a wire error or a link error.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ProtocolError {
    /// Bad bytes or a bad name (see [`WireError`]).
    #[error(transparent)]
    Wire(#[from] WireError),
    /// A failure of an iceoryx2 link at run time (see [`LinkError`]).
    #[error(transparent)]
    Link(#[from] LinkError),
}

impl ProtocolError {
    /// The subsystem the error is about, when it names one.
    pub fn subsystem(&self) -> Option<SubsystemId> {
        match self {
            ProtocolError::Wire(e) => e.subsystem(),
            ProtocolError::Link(e) => e.subsystem(),
        }
    }
}

/// What a decoder, an encoder or a name parser can say: a message or a name is not what the
/// receiver accepts. Decoders return these instead of panicking; each variant says when it
/// happens.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum WireError {
    /// A run id was empty, too long or contained a character other than an ASCII
    /// letter, digit, `-` or `_`.
    #[error("invalid run id {text:?}: {reason}")]
    InvalidRunId {
        /// The rejected text.
        text: String,
        /// What is wrong with it.
        reason: &'static str,
    },

    /// A subsystem name was neither `object` nor `arm-<i>` with `i >= 1`.
    #[error("invalid subsystem {text:?}: expected \"object\" or \"arm-<i>\" with i >= 1")]
    InvalidSubsystem {
        /// The rejected text.
        text: String,
    },

    /// A header carried a subsystem code that does not fit in the encoding (never happens for
    /// codes produced by [`SubsystemId::code`]).
    #[error("invalid subsystem code {code}")]
    InvalidSubsystemCode {
        /// The code found in the header.
        code: u32,
    },

    /// The peer speaks another protocol version (checked in every header, in every control
    /// message and at registration).
    #[error("protocol version mismatch: this process speaks version {ours}, the peer sent version {theirs}")]
    VersionMismatch {
        /// `crate::PROTOCOL_VERSION` of this process.
        ours: u32,
        /// The version found in the message.
        theirs: u32,
    },

    /// A header's `kind` field is not a known [`crate::MessageKind`] or is not allowed on
    /// this channel (e.g. a `Response` on the coordinator-to-node channel).
    #[error("unexpected message kind {kind} on channel {channel}")]
    UnexpectedKind {
        /// The raw kind found in the header.
        kind: u32,
        /// The channel the message arrived on.
        channel: &'static str,
    },

    /// A response carried a solve status code that is not a known [`crate::SolveStatus`].
    #[error("unknown solve status code {code}")]
    UnknownStatus {
        /// The raw status found in the header.
        code: u32,
    },

    /// The message belongs to another session: its nonce is not the one given in `Setup`.
    #[error("nonce mismatch: expected {expected:#018x}, got {got:#018x}")]
    NonceMismatch {
        /// The session nonce the receiver knows.
        expected: u64,
        /// The nonce found in the message.
        got: u64,
    },

    /// The message is for another round than the one the receiver waits for (a late answer
    /// from an earlier round is the usual cause).
    #[error("round mismatch: expected {expected}, got {got}")]
    RoundMismatch {
        /// The round the receiver accepts (exact, or the lowest acceptable).
        expected: u64,
        /// The round found in the message.
        got: u64,
    },

    /// The message names another subsystem than the channel it arrived on.
    #[error("subsystem mismatch: expected {expected}, got {got}")]
    SubsystemMismatch {
        /// The subsystem of the channel.
        expected: SubsystemId,
        /// The subsystem found in the header.
        got: SubsystemId,
    },

    /// The header's `n_sequences`/`samples` are not the counts the receiver expects.
    #[error("shape mismatch from {subsystem}: expected {expected_sequences} sequences x {expected_samples} samples, header says {got_sequences} x {got_samples}")]
    ShapeMismatch {
        /// The sender.
        subsystem: SubsystemId,
        /// Expected number of sequences.
        expected_sequences: u32,
        /// Expected samples per sequence.
        expected_samples: u32,
        /// `n_sequences` of the header.
        got_sequences: u32,
        /// `samples` of the header.
        got_samples: u32,
    },

    /// A prediction's proximal weight (continuation stage) is negative or not finite.
    #[error("{subsystem}: invalid proximal weight {weight} in stage {stage}")]
    InvalidProximalWeight {
        /// The receiver.
        subsystem: SubsystemId,
        /// The header's stage.
        stage: u32,
        /// The header's weight.
        weight: f64,
    },

    /// The payload length is not `2 * n_sequences * samples` (or that product overflows).
    #[error("payload length mismatch: header promises {expected} f64 values, payload has {got}")]
    PayloadLength {
        /// `2 * n_sequences * samples` from the header (saturated on overflow).
        expected: usize,
        /// The actual slice length.
        got: usize,
    },

    /// A control message could not be bincode-encoded (should not happen for our types).
    #[error("cannot encode control message: {0}")]
    Encode(String),

    /// Control-plane bytes could not be decoded: truncated, garbage, trailing bytes, or an
    /// unknown variant.
    #[error("cannot decode control message: {0}")]
    Decode(String),

    /// A `Register` or `Ready` arrived on the channel of another subsystem.
    #[error("registration on the channel of {channel} claims to be {claimed}")]
    RegistrationMismatch {
        /// The subsystem whose channel carried the message.
        channel: SubsystemId,
        /// The subsystem named in the message.
        claimed: SubsystemId,
    },
}

impl WireError {
    /// The subsystem the error is about, when it names one: the sender or the channel.
    pub fn subsystem(&self) -> Option<SubsystemId> {
        match self {
            WireError::ShapeMismatch { subsystem, .. }
            | WireError::InvalidProximalWeight { subsystem, .. } => Some(*subsystem),
            WireError::SubsystemMismatch { expected, .. } => Some(*expected),
            WireError::RegistrationMismatch { channel, .. } => Some(*channel),
            _ => None,
        }
    }
}

/// What kind of iceoryx2 failure a [`LinkError::Ipc`] is, for the callers that decide on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IpcKind {
    /// A service of that name exists already: a live coordinator of the same run, or the
    /// services of a dead one that are still being removed.
    AlreadyExists,
    /// Any other failure (the error's detail says which).
    Other,
}

/// A failure of an iceoryx2 link at run time: an iceoryx2 call, a deadline, a dead process,
/// a signal, or the cleanup of a run's files.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum LinkError {
    /// An iceoryx2 call failed; `what` names the operation and the service.
    #[error("iceoryx2: {what}: {detail}")]
    Ipc {
        /// The operation and the service, e.g. `create publisher on armada/r1/node_to_coordinator/arm-1`.
        what: String,
        /// The kind of failure, where a caller decides on it.
        kind: IpcKind,
        /// iceoryx2's error, rendered (for people, never matched).
        detail: String,
    },

    /// A message to send is larger than the slice capacity fixed when the port was created.
    #[error("message of {len} values exceeds the capacity {capacity} of service {service}")]
    PayloadTooLarge {
        /// The service the message was for.
        service: String,
        /// The message length.
        len: usize,
        /// `initial_max_slice_len` of the publisher.
        capacity: usize,
    },

    /// A send found no publisher: an earlier change of the response capacity failed.
    #[error("no publisher on service {service} (a capacity change failed)")]
    NoPublisher {
        /// The service.
        service: String,
    },

    /// A node could not open the services of its run before its deadline: the coordinator
    /// is not up (or uses another run id).
    #[error("service {service} did not appear within {waited_ms} ms (is the coordinator of this run up?)")]
    OpenTimeout {
        /// The service that was not there.
        service: String,
        /// How long the node tried.
        waited_ms: u128,
    },

    /// The coordinator did not receive all registrations before its deadline.
    #[error("registration timed out; missing: {missing:?}")]
    RegistrationTimeout {
        /// Subsystems that did not register.
        missing: Vec<SubsystemId>,
    },

    /// Registered nodes did not report their setup done (`Ready`) before the deadline.
    #[error("setup timed out; not ready: {missing:?}")]
    SetupTimeout {
        /// Subsystems that did not send `Ready`.
        missing: Vec<SubsystemId>,
    },

    /// A node process of the run died (found dead by the liveness scan), or was replaced
    /// while the coordinator waited for its `Ready`.
    #[error("node process of {0} died")]
    NodeDied(SubsystemId),

    /// SIGINT or SIGTERM arrived while waiting.
    #[error("termination requested by signal while waiting")]
    Interrupted,

    /// The plant process of the closed loop died (found dead by the liveness scan).
    #[error("the plant process died")]
    PlantDied,

    /// The coordinator process died while the plant waited for it.
    #[error("the coordinator process died")]
    CoordinatorDied,

    /// No report came from the plant (or command from the coordinator) in time.
    #[error("nothing from the {peer} within {waited_ms} ms ({what})")]
    PeerSilent {
        /// `plant` or `coordinator`.
        peer: &'static str,
        /// What was waited for.
        what: String,
        /// How long.
        waited_ms: u128,
    },

    /// A message on a plant channel failed a check; `source` says which.
    #[error("invalid message on {service}: {source}")]
    InvalidPlantMessage {
        /// The service.
        service: String,
        /// The failed check.
        source: WireError,
    },

    /// A node found no measurement of its step from the plant.
    #[error("no measurement of step {step} for {subsystem} from the plant")]
    NoMeasurement {
        /// The subsystem.
        subsystem: SubsystemId,
        /// The step.
        step: u64,
    },

    /// A message from `subsystem` failed a check (version, kind, shape, length, status,
    /// registration); `source` says which. The coordinator's waits return it, so that the
    /// error names the sender.
    #[error("invalid message from {subsystem}: {source}")]
    InvalidFrom {
        /// The sender (the channel the message came on).
        subsystem: SubsystemId,
        /// The failed check.
        source: WireError,
    },

    /// A link was asked about a subsystem it was not created for.
    #[error("subsystem {0} is not part of this run")]
    UnknownSubsystem(SubsystemId),

    /// A subsystem appears twice in the list given to the coordinator link.
    #[error("subsystem {0} listed twice")]
    DuplicateSubsystem(SubsystemId),

    /// A node was asked to report `Ready` before any `Setup` gave it a session nonce.
    #[error("Ready before Setup: no session nonce yet")]
    NotSetUp,

    /// The other end of a link is gone (an in-memory link whose peer dropped).
    #[error("link closed: {0}")]
    Closed(String),

    /// A relay between hosts got a frame that does not belong on its side.
    #[error("relay of {subsystem}: {what}")]
    Relay {
        /// The subsystem whose services the frame came for.
        subsystem: SubsystemId,
        /// What was wrong.
        what: String,
    },

    /// Cleanup was asked for a run that still has live iceoryx2 nodes.
    #[error("run {run} still has {alive} live iceoryx2 node(s); refusing to remove its files")]
    RunStillAlive {
        /// The run id.
        run: String,
        /// Live nodes found.
        alive: usize,
    },

    /// A file of the run could not be listed or removed during cleanup.
    #[error("cleanup of {path}: {message}")]
    Cleanup {
        /// The file or directory.
        path: String,
        /// The I/O error, rendered.
        message: String,
    },
}

impl LinkError {
    /// Wraps an iceoryx2 error (of no kind a caller decides on) with the operation that
    /// failed.
    pub(crate) fn ipc(what: impl Into<String>, err: impl core::fmt::Debug) -> Self {
        Self::ipc_kind(what, IpcKind::Other, err)
    }

    /// Wraps an iceoryx2 error of a known kind.
    pub(crate) fn ipc_kind(
        what: impl Into<String>,
        kind: IpcKind,
        err: impl core::fmt::Debug,
    ) -> Self {
        LinkError::Ipc {
            what: what.into(),
            kind,
            detail: format!("{err:?}"),
        }
    }

    /// The subsystem the error is about, when it names one.
    pub fn subsystem(&self) -> Option<SubsystemId> {
        match self {
            LinkError::InvalidFrom { subsystem, .. } => Some(*subsystem),
            LinkError::NodeDied(s)
            | LinkError::UnknownSubsystem(s)
            | LinkError::DuplicateSubsystem(s) => Some(*s),
            _ => None,
        }
    }
}
