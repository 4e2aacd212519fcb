//! The one error type of the coordinator library, and whom an error is about.

use subsystem_node::local::Subsystem;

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
        /// The subsystem at fault.
        subsystem: Subsystem,
        /// What it said.
        source: subsystem_node::Error,
    },
    /// The transport failed for a subsystem (dead, hung, garbage, wrong round), for
    /// several, for a round as a whole, or in the coordinator.
    #[error("{party}: {reason}")]
    Transport {
        /// Whom it is about.
        party: Party,
        /// What happened.
        reason: String,
    },
    /// A subsystem answered with NaN or infinite numbers.
    #[error("subsystem {subsystem} answered round {round} with non-finite numbers in its {what}")]
    NonFinite {
        /// The subsystem at fault.
        subsystem: Subsystem,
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

impl Error {
    /// What the error says where a subsystem answered non-finite numbers (or its local
    /// solve diverged): the run has diverged, which is an outcome, not an error; any other
    /// error stays one.
    pub(crate) fn into_divergence(self) -> Result<String> {
        match self {
            Error::NonFinite { .. }
            | Error::Core(subsystem_node::Error::NonFinite(_))
            | Error::Local {
                source: subsystem_node::Error::NonFinite(_),
                ..
            } => Ok(self.to_string()),
            other => Err(other),
        }
    }
}

/// Whom an error is about.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Party {
    /// One subsystem (`subsystem arm-1`).
    Subsystem(Subsystem),
    /// Some of the subsystems, in the order they were asked (`subsystems arm-1, object`).
    Subsystems(Vec<Subsystem>),
    /// Every subsystem of a round at once: the round as a whole failed.
    Every,
    /// The coordinator itself (interrupted by a signal, or asking what it must not).
    Coordinator,
    /// The closed loop's plant process.
    Plant,
}

impl Party {
    /// `subsystems` as one party: one subsystem, or several.
    pub fn of(subsystems: &[Subsystem]) -> Self {
        match subsystems {
            [one] => Party::Subsystem(*one),
            many => Party::Subsystems(many.to_vec()),
        }
    }
}

impl From<Subsystem> for Party {
    fn from(subsystem: Subsystem) -> Self {
        Party::Subsystem(subsystem)
    }
}

impl std::fmt::Display for Party {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Party::Subsystem(s) => write!(f, "subsystem {s}"),
            Party::Subsystems(list) => {
                let names: Vec<String> = list.iter().map(ToString::to_string).collect();
                write!(f, "subsystems {}", names.join(", "))
            }
            Party::Every => write!(f, "every subsystem"),
            Party::Coordinator => write!(f, "the coordinator"),
            Party::Plant => write!(f, "the plant"),
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_party_names_whom_an_error_is_about() {
        let arm = Subsystem::Arm(1);
        let e = Error::Transport {
            party: arm.into(),
            reason: "no response in round 3".into(),
        };
        assert_eq!(e.to_string(), "subsystem arm-2: no response in round 3");
        assert_eq!(Party::of(&[arm]), Party::Subsystem(arm));
        let two = Party::of(&[Subsystem::Arm(0), Subsystem::Object]);
        assert_eq!(two.to_string(), "subsystems arm-1, object");
        assert_eq!(Party::Every.to_string(), "every subsystem");
        assert_eq!(Party::Coordinator.to_string(), "the coordinator");
    }
}
