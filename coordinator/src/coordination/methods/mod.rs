//! The coordination methods (SPEC §7), one file each, behind [`CoordinationMethod`]:
//! from the predictions `w` and their error `e(w) = F(w) - w`, the next predictions. A
//! method owns the state it carries from one iteration to the next and makes whatever
//! rounds its update needs through [`Rounds`]; the driver owns the start, the budgets,
//! the stopping tests and the continuation.

mod anderson;
mod gradient;
mod newton;
mod newton_krylov;
mod paper;
mod relaxation;

use subsystem_node::local::Response;

use super::linalg::scaled_norm;
use super::options::Method;
use super::rounds::Rounds;
use crate::error::Result;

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

/// The method `method` selects, for `arms` arms.
pub(crate) fn build(method: &Method, arms: usize) -> Box<dyn CoordinationMethod> {
    match *method {
        Method::NewtonKrylov { krylov } => Box::new(newton_krylov::NewtonKrylov::new(krylov)),
        Method::Newton { krylov } => Box::new(newton::Newton::new(krylov)),
        Method::Anderson { depth, omega } => Box::new(anderson::AndersonIteration::new(
            depth,
            omega.unwrap_or(1.0 / arms as f64),
        )),
        Method::Relaxation { omega } => Box::new(relaxation::Relaxation {
            omega: omega.unwrap_or(1.0 / arms as f64),
        }),
        Method::Gradient => Box::new(gradient::Gradient),
        Method::Paper { omega } => Box::new(match omega {
            None => paper::Paper::Transposed,
            Some(omega) => paper::Paper::FixedPoint { omega },
        }),
    }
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
