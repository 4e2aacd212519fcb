//! `gradient`: the paper's coordination rule with prices (docs/model.md "Coordination"), steepest descent on
//! `|S e|^2 / 2`, `w <- w - eta P^T S^2 e`, with price-only local problems. `P^T` times a
//! vector takes one adjoint round (every subsystem transposes its own response), `eta`
//! is the exact minimiser along the direction of the linearised error (one tangent
//! round), backtracking on `|S e|`.

use subsystem_node::local::{LocalKind, Response, Subsystem};
use subsystem_node::solver::SolveStatus;

use super::{trial_error, CoordinationMethod, Iterate, Registration, Step};
use crate::coordination::linalg::scaled_norm;
use crate::coordination::rounds::Rounds;
use crate::error::Result;

pub(crate) static REGISTRATION: Registration = Registration {
    name: "gradient",
    help: "The paper's coordination rule `w <- w - eta P^T e` with prices, price-only local \
           problems (exact line search; steepest descent: slow)",
    kind: LocalKind::PriceOnly,
    prices: true,
    uses: &[],
    start: |_, _| Box::new(Gradient),
};

/// Steepest descent carries nothing from one iteration to the next.
pub(crate) struct Gradient;

impl CoordinationMethod for Gradient {
    fn step(&mut self, at: &Iterate<'_>, rounds: &mut Rounds<'_>) -> Result<Step> {
        transposed_step(at, rounds)
    }
}

/// One update `w - eta P^T S^2 e` (see the module), or, where no trial decreased the
/// error, `w` itself and the end of the run.
pub(crate) fn transposed_step(at: &Iterate<'_>, rounds: &mut Rounds<'_>) -> Result<Step> {
    Ok(match descend(rounds, at.w, at.e, at.scale)? {
        Some(step) => step,
        None => Step {
            stalled: Some(format!(
                "no decrease of the prediction error along -P^T e at iteration {}{}",
                at.iteration,
                unconverged(at.responses, rounds.layout().arms)
            )),
            ..Step::to(at.w.to_vec())
        },
    })
}

/// `g = P^T S^2 e` (one adjoint round), `P g` (one tangent round), `w - eta g` with
/// `eta = (S e . S P g) / |S P g|^2` (the exact line search on the linearised error),
/// halved until `|S e|` decreases (each trial a solve round, the accepted one reused as
/// the next iteration's round). `None` when no trial decreased the error.
fn descend(rounds: &mut Rounds<'_>, w: &[f64], e: &[f64], scale: &[f64]) -> Result<Option<Step>> {
    rounds.check_solved_at(w)?;
    let s2e: Vec<f64> = e.iter().zip(scale).map(|(v, s)| v * s * s).collect();
    let ft = rounds.adjoint(&s2e)?;
    let g: Vec<f64> = ft.iter().zip(&s2e).map(|(a, b)| a - b).collect();
    let jg = rounds.tangent(&g)?;
    let pg: Vec<f64> = jg.iter().zip(&g).map(|(a, b)| a - b).collect();
    let spg2 = scaled_norm(&pg, scale).powi(2);
    let e_norm = scaled_norm(e, scale);
    let se_spg: f64 = e
        .iter()
        .zip(&pg)
        .zip(scale)
        .map(|((a, b), s)| a * b * s * s)
        .sum();
    let eta = if spg2 > 0.0 { se_spg / spg2 } else { 0.0 };
    tracing::debug!(
        eta,
        e_norm,
        "gradient step: exact line search on the linearised error"
    );
    let mut t = 1.0;
    for _ in 0..8 {
        let trial: Vec<f64> = w.iter().zip(&g).map(|(a, b)| a - t * eta * b).collect();
        let (responses, n_trial) = trial_error(rounds, &trial, scale)?;
        if n_trial.is_finite() && n_trial < e_norm {
            return Ok(Some(Step::evaluated(trial, responses, n_trial)));
        }
        t *= 0.5;
    }
    Ok(None)
}

/// `" (local solves not converged: arm-2, ...)"`, or nothing when all converged.
fn unconverged(responses: &[Response], arms: usize) -> String {
    let names: Vec<String> = responses
        .iter()
        .enumerate()
        .filter(|(_, r)| r.report.status != SolveStatus::Converged)
        .map(|(i, _)| {
            if i < arms {
                Subsystem::Arm(i).to_string()
            } else {
                Subsystem::Object.to_string()
            }
        })
        .collect();
    if names.is_empty() {
        String::new()
    } else {
        format!(" (local solves not converged: {})", names.join(", "))
    }
}
