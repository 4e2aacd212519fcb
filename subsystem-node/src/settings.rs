//! The node settings the coordinator ships in `Setup.settings` (opaque bytes to the
//! protocol): which local problem the arms solve and the local solver's budgets.
//!
//! Encoded as JSON so that a field added on one side and missing on the other is a named
//! decode error, not a silent misread. Both binaries use this one type, so the two sides
//! cannot drift.

use crate::local::LocalKind;
use crate::solver::SolverOptions;
use serde::{Deserialize, Serialize};

/// What a node needs beyond the scenario to build its local problem.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSettings {
    /// Object-aware or price-only local problems (from the coordination method).
    pub local_kind: LocalKind,
    /// Budgets and tolerances of the local solve.
    pub solver: SolverOptions,
    /// Benchmarking only: answer every request at once with zeros of the right shape,
    /// without solving (the floor of a round: transport and wake-ups alone).
    #[serde(default)]
    pub trivial: bool,
    /// A closed loop: the node opens the plant's services after `Setup` and serves the
    /// `Step` and `Commit` requests.
    #[serde(default)]
    pub closed_loop: bool,
}

impl NodeSettings {
    /// The settings of a method whose arms solve `kind` problems, with the core's default
    /// local solver options.
    pub fn for_kind(kind: LocalKind) -> Self {
        Self {
            local_kind: kind,
            solver: crate::local::default_options(kind),
            trivial: false,
            closed_loop: false,
        }
    }

    /// The bytes for `Setup.settings`.
    pub fn encode(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("node settings always serialise")
    }

    /// Parses `Setup.settings`.
    #[allow(dead_code)] // used by the nodes only
    pub fn decode(bytes: &[u8]) -> Result<Self, serde_json::Error> {
        serde_json::from_slice(bytes)
    }
}
