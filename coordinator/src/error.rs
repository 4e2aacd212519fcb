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
    /// A step of the closed loop (docs/model.md "Receding horizon") could not run; `source` names the subsystem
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
    /// The resource guard: a run over processes would start more subsystem processes (one
    /// per arm and one for the object) than one machine may run.
    #[error(
        "scenario field `arm`: {arms} arms need {count} subsystem processes, more than the {limit} one machine may run (raise the limit with --max-processes, or run with --transport in-process); nothing was started"
    )]
    TooManyProcesses {
        /// Subsystem processes the run would start.
        count: usize,
        /// Arms of the scenario.
        arms: usize,
        /// The limit.
        limit: usize,
    },
    /// The resource guard: what the run's processes would hold at once exceeds the
    /// machine's available memory.
    #[error("{0}")]
    OutOfMemory(Box<MemoryShortfall>),
}

/// Result alias of the coordinator library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What [`Error::OutOfMemory`] says: the run's estimate against the machine, the largest
/// process and its largest part, and the scenario fields that part grows with.
#[derive(Debug, Clone, PartialEq)]
pub struct MemoryShortfall {
    /// The estimate of the whole run, for a person (`49.5 TiB`).
    pub needed: String,
    /// The machine's available memory, for a person.
    pub available: String,
    /// The process that needs the most.
    pub process: String,
    /// Its estimate.
    pub process_needs: String,
    /// Its largest part.
    pub part: String,
    /// That part's estimate.
    pub part_needs: String,
    /// The scenario fields the part grows with.
    pub fields: String,
    /// The scenario's sizes (`horizon.intervals = 10, horizon.substeps = 20, 2 arms`).
    pub sizes: String,
}

impl std::fmt::Display for MemoryShortfall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the run needs an estimated {} of memory at once but the machine has {} available (MemAvailable); its largest process, {}, needs {}, most of it for {} ({}, growing with {}; {}); nothing was started",
            self.needed,
            self.available,
            self.process,
            self.process_needs,
            self.part,
            self.part_needs,
            self.fields,
            self.sizes
        )
    }
}
