//! The coordination methods (docs/model.md "Coordination"), one file each, behind [`CoordinationMethod`]:
//! from the predictions `w` and their error `e(w) = F(w) - w`, the next predictions. A
//! method owns the state it carries from one iteration to the next and makes whatever
//! rounds its update needs through [`Rounds`]; the driver owns the start, the budgets,
//! the stopping tests and the continuation.

use subsystem_node::local::{LocalKind, Response};

use super::linalg::scaled_norm;
use super::method::{MethodSettings, Setting};
use super::rounds::Rounds;
use crate::error::Result;

/// Declares each method's module and lists its [`Registration`] in [`REGISTRY`].
macro_rules! registry {
    ($($method:ident),* $(,)?) => {
        $(pub(crate) mod $method;)*

        /// Every coordination method, in the order `--help` lists them.
        pub(crate) static REGISTRY: &[&Registration] = &[$(&$method::REGISTRATION),*];
    };
}

// Adding a method: a file in this folder that defines `REGISTRATION` and implements
// `CoordinationMethod`, and its name here.
registry! {
    newton_krylov,
    anderson,
    relaxation,
    newton,
    gradient,
    paper,
}

/// The method a run uses unless told otherwise.
pub(crate) static DEFAULT: &Registration = &newton_krylov::REGISTRATION;

/// What a method is, for the options, the command line and the driver.
#[derive(Debug)]
pub(crate) struct Registration {
    /// Its name on the command line and in results.
    pub name: &'static str,
    /// What it does, in one line (`--method`'s help).
    pub help: &'static str,
    /// The local problem its arms solve.
    pub kind: LocalKind,
    /// Whether its `w` holds prices.
    pub prices: bool,
    /// The settings it reads; any other one given is refused.
    pub uses: &'static [Setting],
    /// Its state at the start of a run with `settings`, for `arms` arms.
    pub start: fn(&MethodSettings, usize) -> Box<dyn CoordinationMethod>,
}

/// What the driver knows when it asks for an update.
pub(crate) struct Iterate<'a> {
    /// Outer iteration, from 1.
    pub iteration: usize,
    /// The predictions.
    pub w: &'a [f64],
    /// Their error `F(w) - w`.
    pub e: &'a [f64],
    /// The scaling `S` of positions and prices (fixed at the start).
    pub scale: &'a [f64],
    /// The solve round at `w`.
    pub responses: &'a [Response],
    /// Whether `NSSE_z` and `NSSE_beta` already meet the tolerance (only the step test
    /// is left, and the error sits at its rounding floor).
    pub error_met: bool,
    /// The larger of `NSSE_z` and `NSSE_beta`.
    pub nsse: f64,
    /// The run's tolerance.
    pub tolerance: f64,
}

/// An update.
pub(crate) struct Step {
    /// The next predictions.
    pub w: Vec<f64>,
    /// The solve round at `w` if the update made one (a line search's accepted trial):
    /// the next iteration's round.
    pub responses: Option<Vec<Response>>,
    /// `|S e|` at `w`, where the update measured it.
    pub error: Option<f64>,
    /// Why the run must end (as stalled) once this iteration is recorded.
    pub stalled: Option<String>,
}

impl Step {
    /// To `w`, not evaluated there.
    pub(crate) fn to(w: Vec<f64>) -> Self {
        Self {
            w,
            responses: None,
            error: None,
            stalled: None,
        }
    }

    /// To `w`, where a solve round answered `responses` with the error `error`.
    pub(crate) fn evaluated(w: Vec<f64>, responses: Vec<Response>, error: f64) -> Self {
        Self {
            w,
            responses: Some(responses),
            error: Some(error),
            stalled: None,
        }
    }
}

/// A coordination method.
pub(crate) trait CoordinationMethod {
    /// The update from `at`, with any rounds it needs (the last solve round was at
    /// `at.w`). An error ends the run (as diverged where a subsystem answered non-finite
    /// numbers).
    fn step(&mut self, at: &Iterate<'_>, rounds: &mut Rounds<'_>) -> Result<Step>;

    /// A continuation stage ended: the map changes, so what was measured on the old one
    /// is forgotten (the predictions carry over).
    fn new_stage(&mut self) {}
}

/// A solve round at the trial predictions `w` and the scaled norm `|S e(w)|` of the error
/// it shows.
pub(crate) fn trial_error(
    rounds: &mut Rounds<'_>,
    w: &[f64],
    scale: &[f64],
) -> Result<(Vec<Response>, f64)> {
    let responses = rounds.solve(w)?;
    let layout = rounds.layout();
    let mut f = vec![0.0; layout.len()];
    layout.response_vector(&responses, &mut f);
    let e: Vec<f64> = f.iter().zip(w).map(|(a, b)| a - b).collect();
    Ok((responses, scaled_norm(&e, scale)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registered_names_are_distinct_command_line_words_and_the_default_is_registered() {
        let names: Vec<&str> = REGISTRY.iter().map(|r| r.name).collect();
        for (i, name) in names.iter().enumerate() {
            assert!(!names[..i].contains(name), "{name} registered twice");
            assert!(
                !name.is_empty() && name.chars().all(|c| c.is_ascii_lowercase() || c == '-'),
                "{name}"
            );
        }
        assert!(REGISTRY.iter().any(|r| std::ptr::eq(*r, DEFAULT)));
    }
}
