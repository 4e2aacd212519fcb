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
    /// A coordination setting is invalid.
    #[error("coordination setting `{field}`: {reason}")]
    Setting {
        /// The setting at fault.
        field: String,
        /// Why.
        reason: String,
    },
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
        }
    }
}

/// Result alias of the coordinator library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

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
