//! The second level (SPEC §7): the coordinator predicts interactions and prices `w`,
//! the subsystems answer `F(w)`, and the update drives the interaction prediction error
//! `e(w) = F(w) - w` to zero. At `e = 0` the hierarchical solution is the centralised
//! optimum (SPEC §6).
//!
//! | method | local problems | `w` | update |
//! |---|---|---|---|
//! | `newton-krylov` (default) | object-aware | `(z^_oi, beta^_i)` per arm | GMRES on `(dF/dw - I) d = -e` with tangent rounds, trust radius, backtracking on `|e|`; where Newton's last step cut the error by less than a fifth, the Anderson step competes with Newton's (one more solve round) |
//! | `anderson` | object-aware | same | Anderson(depth) on `G(w) = w + omega e(w)`, `omega = 1/n` |
//! | `relaxation` | object-aware | same | `w <- w + omega e` |
//! | `paper` | price-only, prices 0 | `(r^, z^_oi)` | `w <- w + omega e` (the interaction-prediction iteration with prices fixed at zero) |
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
/// SPEC §7 (interactions and prices of the coupled model at the initial guess).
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
