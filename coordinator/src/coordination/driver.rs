//! The coordination loop: the consistent start, then per outer iteration a solve round
//! at `w` (unless the last update made it), the figures, the method's update, the
//! stopping tests and the continuation's stages.

use std::time::Instant;

use subsystem_node::local::{Response, Stage};
use subsystem_node::model::Problem;
use subsystem_node::solver::SolveStatus;
use subsystem_node::trajectory::coupled_trajectory;

use super::layout::Layout;
use super::linalg::sq;
use super::methods::{CoordinationMethod, Iterate};
use super::options::CoordinationOptions;
use super::record::{CoordinationResult, CoordinationStatus as Status, IterationRecord, Ran};
use super::rounds::Rounds;
use super::start;
use crate::centralized::initial_guess;
use crate::error::{Error, Result};
use crate::transport::Transport;

/// How a run ended, and why.
type End = (Status, String);

/// The coordination of `problem` over `transport`; `start`: `None` for the initial guess
/// with the start computed by the subsystems' exchanges, or torques at which the
/// coordinator computes it with one coupled sweep.
pub(crate) fn run(
    problem: &Problem,
    transport: &mut dyn Transport,
    options: &CoordinationOptions,
    start: Option<&[f64]>,
) -> Result<CoordinationResult> {
    options.validate()?;
    let t0 = Instant::now();
    let method = options.method;
    let layout = Layout::new(problem, method.local_kind(), method.has_prices());
    let mut rounds = Rounds::new(problem, layout.clone(), transport);
    if let Some(c) = options.continuation {
        rounds.set_stage(Stage {
            index: 1,
            weight: c.weight(0),
        });
    }
    let z0 = start::at_rest(problem, &layout);
    let started = start::predictions(problem, &mut rounds, &z0, start)?;
    let start_rounds = rounds.count();
    let mut run = Run {
        options,
        problem,
        scale: started
            .as_ref()
            .map_or_else(|_| Vec::new(), |w| start::scale(&layout, w, &z0)),
        layout,
        z0,
        t0,
        w: Vec::new(),
        torques: start.map_or_else(|| initial_guess(problem), <[f64]>::to_vec),
        history: Vec::new(),
        rounds_at: Vec::new(),
        pending: None,
        first_error: None,
        best: (f64::INFINITY, 0),
    };
    let (status, reason) = match started {
        Ok(w) => {
            run.w = w;
            let mut update = (method.registration().start)(&method.settings, run.layout.arms);
            run.iterate(&mut rounds, update.as_mut())?
        }
        Err(end) => end,
    };
    let ran = Ran {
        method,
        status,
        reason,
        torques: run.torques,
        history: run.history,
        rounds_at: run.rounds_at,
        start_rounds,
        rounds: rounds.count(),
    };
    CoordinationResult::of(problem, options.tolerance, ran, rounds.into_times(), t0)
}

/// The state of the loop between iterations.
struct Run<'a> {
    options: &'a CoordinationOptions,
    problem: &'a Problem,
    layout: Layout,
    /// Every subsystem at rest, and the scaling `S` of `w`.
    z0: Vec<f64>,
    scale: Vec<f64>,
    /// When the run started.
    t0: Instant,
    w: Vec<f64>,
    /// The torques of the last solve round.
    torques: Vec<f64>,
    history: Vec<IterationRecord>,
    /// Per iteration, the round trips before its update (the start's included).
    rounds_at: Vec<usize>,
    /// The solve round at `w` that the last update made.
    pending: Option<Vec<Response>>,
    first_error: Option<f64>,
    /// The smallest `max(error, step)` of this stage, and its iteration.
    best: (f64, usize),
}

impl Run<'_> {
    /// The outer iterations, from `w`, to the end of the run.
    fn iterate(
        &mut self,
        rounds: &mut Rounds<'_>,
        method: &mut dyn CoordinationMethod,
    ) -> Result<End> {
        let t0 = self.t0;
        let (max_iterations, max_seconds) = (self.options.max_iterations, self.options.max_seconds);
        for iteration in 1..=max_iterations {
            let ti = Instant::now();
            if t0.elapsed().as_secs_f64() > max_seconds {
                let why = format!("wall-clock budget of {max_seconds} s spent");
                return Ok((Status::MaxTime, why));
            }
            let before = rounds.count();
            let responses = match self.pending.take() {
                Some(r) => r,
                None => match rounds.solve(&self.w) {
                    Ok(r) => r,
                    Err(e) => return Ok((Status::Diverged, e.into_divergence()?)),
                },
            };
            let (e, nsse_z, nsse_beta) = self.layout.error(&responses, &self.w, &self.z0);
            let two_n = 2 * self.problem.intervals;
            for (a, r) in responses[..self.layout.arms].iter().enumerate() {
                self.torques[a * two_n..(a + 1) * two_n].copy_from_slice(&r.torques);
            }
            let elapsed_seconds = t0.elapsed().as_secs_f64();
            self.rounds_at.push(rounds.count());
            let tolerance = self.options.tolerance;
            let at = Iterate {
                iteration,
                w: &self.w,
                e: &e,
                scale: &self.scale,
                responses: &responses,
                error_met: nsse_z <= tolerance && nsse_beta.unwrap_or(0.0) <= tolerance,
                nsse: nsse_z.max(nsse_beta.unwrap_or(0.0)),
                tolerance,
            };
            let update = match method.step(&at, rounds) {
                Ok(update) => update,
                Err(e) => return Ok((Status::Diverged, e.into_divergence()?)),
            };
            let dw: Vec<f64> = update.w.iter().zip(&self.w).map(|(a, b)| a - b).collect();
            let step = sq(&dw).sqrt() / sq(&self.w).sqrt().max(1.0);
            let cost = match coupled_trajectory(self.problem, &self.torques) {
                Ok((cost, _)) => cost.total(),
                Err(e) => return Ok((Status::Diverged, Error::Core(e).into_divergence()?)),
            };
            let stage = rounds.stage();
            let record = IterationRecord {
                iteration,
                nsse_z,
                nsse_beta,
                step,
                cost,
                inner_rounds: rounds.count() - before,
                local_iterations: responses.iter().map(|r| r.report.iterations).collect(),
                slowest_local_seconds: responses.iter().fold(0.0, |m, r| m.max(r.report.seconds)),
                seconds: ti.elapsed().as_secs_f64(),
                elapsed_seconds,
                // Filled in from the timed round trips at the end.
                round_seconds: 0.0,
                proximal_weight: stage.weight,
            };
            record.trace();
            self.history.push(record);
            let local_ok = responses
                .iter()
                .all(|r| r.report.status == SolveStatus::Converged);
            let error = nsse_z.max(nsse_beta.unwrap_or(0.0));
            let start_error = *self.first_error.get_or_insert(error.max(1e-300));
            if let Some(why) = diverged(iteration, error, start_error, step, cost) {
                return Ok((Status::Diverged, why));
            }
            if let Some(why) = update.stalled {
                return Ok((Status::Stalled, why));
            }
            if stage.weight == 0.0 && error <= tolerance && step <= tolerance && local_ok {
                let why = format!("NSSE and step at most {tolerance:e}");
                return Ok((Status::Converged, why));
            }
            self.pending = update.responses;
            self.w = update.w;
            if stage.weight > 0.0 && local_ok {
                // The next stage (see `Continuation`): each arm centres its term at its
                // last solve's torques, and the map changes.
                let convex = responses[..self.layout.arms]
                    .iter()
                    .all(|r| r.min_curvature.is_some_and(|c| c > stage.weight));
                let continuation = self.options.continuation.unwrap_or_default();
                rounds.set_stage(continuation.next(stage, convex));
                method.new_stage();
                self.pending = None;
                self.best = (f64::INFINITY, iteration);
            } else if error.max(step) < self.best.0 {
                self.best = (error.max(step), iteration);
            } else if iteration - self.best.1 >= self.options.stall_iterations {
                let (n, best) = (self.options.stall_iterations, self.best.0);
                let why = format!("no progress for {n} iterations (best {best:e})");
                return Ok((Status::Stalled, why));
            }
        }
        let why = format!("iteration budget of {max_iterations} spent");
        Ok((Status::MaxIterations, why))
    }
}

/// Why the run diverged at `iteration`, if it did: a figure non-finite, or the error
/// grown a millionfold from `start_error`.
fn diverged(
    iteration: usize,
    error: f64,
    start_error: f64,
    step: f64,
    cost: f64,
) -> Option<String> {
    let non_finite = |what| format!("{what} became non-finite at iteration {iteration}");
    if !error.is_finite() || !step.is_finite() {
        Some(non_finite("prediction error or step"))
    } else if !cost.is_finite() {
        Some(non_finite("the coupled model's cost"))
    } else if error > 1e6 * start_error.max(1e-12) {
        Some(format!(
            "prediction error grew to {error:e} (started at {start_error:e})"
        ))
    } else {
        None
    }
}
