//! The one error type of the coordinator library.

/// Why coordination could not run. A run that ran and did not converge is not an
/// error: it returns a result with a status.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The numerical core refused an input (scenario, dimensions, non-finite numbers).
    #[error(transparent)]
    Core(#[from] subsystem_node::Error),
    /// A subsystem's local problem refused its predictions.
    #[error("subsystem {subsystem}: {source}")]
    Local {
        /// The subsystem at fault (`arm-1`, ..., `object`).
        subsystem: String,
        /// What it said.
        source: subsystem_node::Error,
    },
    /// The transport failed for a subsystem (dead, hung, garbage, wrong round).
    #[error("subsystem {subsystem}: {reason}")]
    Transport {
        /// The subsystem at fault.
        subsystem: String,
        /// What happened.
        reason: String,
    },
    /// A subsystem answered with NaN or infinite numbers.
    #[error("subsystem {subsystem} answered round {round} with non-finite numbers in its {what}")]
    NonFinite {
        /// The subsystem at fault.
        subsystem: String,
        /// Round.
        round: u64,
        /// Which part of the response.
        what: String,
    },
    /// The coordination loop broke one of its own invariants (a bug, reported instead
    /// of a wrong answer).
    #[error("coordination invariant broken: {0}")]
    Invariant(String),
    /// A step of the closed loop (SPEC §10) could not run; `source` names the subsystem
    /// or setting at fault.
    #[error("closed-loop step {step}: {source}")]
    Step {
        /// The step `k` (from 0).
        step: usize,
        /// What went wrong.
        source: Box<Error>,
    },
    /// A coordination setting is invalid.
    #[error("coordination setting `{field}`: {reason}")]
    Setting {
        /// The setting at fault.
        field: String,
        /// Why.
        reason: String,
    },
}

/// Result alias of the coordinator library.
pub type Result<T, E = Error> = std::result::Result<T, E>;
