//! The second level (docs/model.md "Coordination"): the coordinator predicts interactions and prices `w`,
//! the subsystems answer `F(w)`, and the update drives the interaction prediction error
//! `e(w) = F(w) - w` to zero. At `e = 0` the hierarchical solution is the centralised
//! optimum (docs/model.md "Decomposition and prices").
//!
//! Each method is a file in `methods/` behind one trait, listed in its registry (the
//! file's doc says what it does); `Rounds` makes every round trip, numbered, timed and
//! checked; the driver runs the start, the outer iterations, the stopping tests and the
//! continuation. Object-aware methods predict `(z^_oi, beta^_i)` per arm, price-only
//! ones also the object's `(r^, sigma^)`, and `paper` no prices (`layout`).
//!
//! Sequence layout: see `subsystem_node::local`. The loop is written once against
//! [`Transport`]: the same code runs in-process and across processes.

mod driver;
mod layout;
mod linalg;
mod method;
mod methods;
mod options;
mod record;
mod rounds;
mod start;

use subsystem_node::model::Problem;

use crate::centralized::initial_guess;
use crate::error::Result;
use crate::transport::Transport;

pub use method::{Method, MethodSettings, Setting};
pub use options::{Continuation, CoordinationOptions};
pub use record::{
    CoordinationResult, CoordinationStatus, IterationRecord, RoundStats, RoundTime, TimeSplit,
};

/// Runs the coordination of `problem` over `transport` from the consistent start of
/// docs/model.md "Coordination" (interactions and prices of the coupled model at the initial guess).
pub fn coordinate(
    problem: &Problem,
    transport: &mut dyn Transport,
    options: &CoordinationOptions,
) -> Result<CoordinationResult> {
    if options.coupled_start {
        driver::run(problem, transport, options, Some(&initial_guess(problem)))
    } else {
        driver::run(problem, transport, options, None)
    }
}

/// As [`coordinate`], with the start's consistent predictions taken at the torques
/// `start` (per arm `2N`, concatenated) instead of the initial guess.
pub fn coordinate_from(
    problem: &Problem,
    transport: &mut dyn Transport,
    options: &CoordinationOptions,
    start: &[f64],
) -> Result<CoordinationResult> {
    driver::run(problem, transport, options, Some(start))
}
