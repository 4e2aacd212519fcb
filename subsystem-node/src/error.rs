//! The one error type of the numerical core.

/// Everything that can stop the numerical core from running. A solve that ran but did
/// not converge is not an error: it returns a report with a status.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A scenario number or structure is invalid; `field` is the TOML path of the
    /// offending entry (for example `arm[1].links[0].mass`).
    #[error("scenario field `{field}`: {reason}")]
    Scenario {
        /// TOML path of the field at fault.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The scenario text is not valid TOML for the scenario schema (unknown keys, wrong
    /// types, missing fields); the message names the key and the line.
    #[error("scenario file: {0}")]
    ScenarioParse(String),
    /// No built-in scenario has this name.
    #[error("unknown scenario `{0}` (built-in: dual-arm, dual-arm-paper, dual-arm-push, ring-N with N >= 2)")]
    UnknownScenario(String),
    /// An input sequence or vector has the wrong length.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    Dimension {
        /// Which input.
        what: String,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A request of the proximal continuation out of order: a derivative asked at another
    /// stage than the last solve's, or one stage announced with two weights.
    #[error("continuation stage: {0}")]
    Stage(String),
    /// A closed-loop step (docs/model.md "Receding horizon") a local problem cannot take: a measurement it needs
    /// is missing, or the step goes back.
    #[error("closed-loop step: {0}")]
    Step(String),
    /// An input holds NaN or an infinite number.
    #[error("non-finite number in {0}")]
    NonFinite(String),
    /// The node's link to the coordinator failed while it `what` (waited, received or
    /// sent): the source says how.
    #[cfg(feature = "node")]
    #[error("{what}")]
    Link {
        /// What the node was doing.
        what: String,
        /// The transport's error (boxed: it is large, and this type travels in every
        /// result of the core).
        source: Box<protocol::ProtocolError>,
    },
    /// `Setup` cannot be used: its settings or scenario do not decode, or the scenario
    /// has no such subsystem.
    #[cfg(feature = "node")]
    #[error("Setup: {0}")]
    Setup(String),
    /// The coordinator is gone: its process died, or it sent nothing for the idle time.
    #[cfg(feature = "node")]
    #[error("{0}")]
    CoordinatorGone(String),
    /// The local computation of a round failed (the coordinator was told).
    #[cfg(feature = "node")]
    #[error("local computation of round {round}")]
    Round {
        /// The round.
        round: u64,
        /// What the local problem said.
        source: Box<Error>,
    },
}

/// Result alias of the numerical core.
pub type Result<T, E = Error> = std::result::Result<T, E>;
