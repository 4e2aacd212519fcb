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
use super::record::{CoordinationResult, CoordinationStatus, IterationRecord};
use super::rounds::Rounds;
use super::start;
use crate::centralized::initial_guess;
use crate::error::{Error, Result};
use crate::transport::Transport;

/// How a run ended, and why.
type End = (CoordinationStatus, String);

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
    let z0 = start::at_rest(problem, &layout);
    let mut rounds = Rounds::new(problem, layout.clone(), transport);
    if let Some(c) = options.continuation {
        rounds.set_stage(Stage {
            index: 1,
            weight: c.weight(0),
        });
    }
    let mut run = Iterations::new(options, problem, layout, z0);
    let w = match start {
        Some(torques) => {
            run.torques = torques.to_vec();
            start::coupled(problem, &run.layout, torques)?
        }
        None => match start::by_exchanges(&mut rounds, &run.z0) {
            Ok(Some(w)) => w,
            Ok(None) => {
                return Err(Error::Transport {
                    subsystem: "all".into(),
                    reason: format!(
                        "the start exchanges did not settle in {} rounds",
                        start::MAX_START_ROUNDS
                    ),
                })
            }
            // A non-finite answer ends the run as diverged, as in the iterations.
            Err(e) => {
                let reason = format!("during the start exchanges: {}", divergence(e)?);
                let ran = run.ended((CoordinationStatus::Diverged, reason), rounds.count());
                return ran.report(problem, options, rounds, t0);
            }
        },
    };
    let start_rounds = rounds.count();
    run.scale = start::scale(&run.layout, &w, &run.z0);
    run.w = w;
    let mut update = (method.registration().start)(&method.settings, run.layout.arms);
    let end = run.iterate(&mut rounds, update.as_mut(), t0)?;
    run.ended(end, start_rounds)
        .report(problem, options, rounds, t0)
}

/// The state of the loop between iterations.
struct Iterations<'a> {
    options: &'a CoordinationOptions,
    problem: &'a Problem,
    layout: Layout,
    /// Every subsystem at rest (the origin of `NSSE_z`).
    z0: Vec<f64>,
    scale: Vec<f64>,
    w: Vec<f64>,
    /// The torques of the last solve round.
    torques: Vec<f64>,
    history: Vec<IterationRecord>,
    /// Per iteration, the round trips before its update (the start's included).
    rounds_at: Vec<usize>,
    /// The solve round at `w` that the last update made.
    pending: Option<Vec<Response>>,
    first_error: Option<f64>,
    /// The smallest `max(error, step)` of this stage, and when.
    best: f64,
    best_at: usize,
}

impl<'a> Iterations<'a> {
    fn new(
        options: &'a CoordinationOptions,
        problem: &'a Problem,
        layout: Layout,
        z0: Vec<f64>,
    ) -> Self {
        Self {
            options,
            problem,
            layout,
            z0,
            scale: Vec::new(),
            w: Vec::new(),
            torques: initial_guess(problem),
            history: Vec::new(),
            rounds_at: Vec::new(),
            pending: None,
            first_error: None,
            best: f64::INFINITY,
            best_at: 0,
        }
    }

    /// The outer iterations to the end of the run.
    fn iterate(
        &mut self,
        rounds: &mut Rounds<'_>,
        method: &mut dyn CoordinationMethod,
        t0: Instant,
    ) -> Result<End> {
        let (max_iterations, max_seconds) = (self.options.max_iterations, self.options.max_seconds);
        for iteration in 1..=max_iterations {
            if t0.elapsed().as_secs_f64() > max_seconds {
                let reason = format!("wall-clock budget of {max_seconds} s spent");
                return Ok((CoordinationStatus::MaxTime, reason));
            }
            if let Some(end) = self.iteration(iteration, rounds, method, t0)? {
                return Ok(end);
            }
        }
        let reason = format!("iteration budget of {max_iterations} spent");
        Ok((CoordinationStatus::MaxIterations, reason))
    }

    /// One outer iteration; `Some` where the run ends with it.
    fn iteration(
        &mut self,
        iteration: usize,
        rounds: &mut Rounds<'_>,
        method: &mut dyn CoordinationMethod,
        t0: Instant,
    ) -> Result<Option<End>> {
        let ti = Instant::now();
        let before = rounds.count();
        let responses = match self.pending.take() {
            Some(r) => r,
            None => match rounds.solve(&self.w) {
                Ok(r) => r,
                Err(e) => return diverged(e),
            },
        };
        let mut f_w = vec![0.0; self.layout.len()];
        self.layout.response_vector(&responses, &mut f_w);
        let two_n = 2 * self.problem.intervals;
        for (a, r) in responses[..self.layout.arms].iter().enumerate() {
            self.torques[a * two_n..(a + 1) * two_n].copy_from_slice(&r.torques);
        }
        let e: Vec<f64> = f_w.iter().zip(&self.w).map(|(a, b)| a - b).collect();
        let (nsse_z, nsse_beta) = self.layout.nsse(&e, &f_w, &self.z0);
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
            tolerance,
        };
        let update = match method.step(&at, rounds) {
            Ok(update) => update,
            Err(e) => return diverged(e),
        };
        let dw: Vec<f64> = update.w.iter().zip(&self.w).map(|(a, b)| a - b).collect();
        let step = sq(&dw).sqrt() / sq(&self.w).sqrt().max(1.0);
        let cost = match coupled_trajectory(self.problem, &self.torques) {
            Ok((cost, _)) => cost.total(),
            Err(e) => return diverged(Error::Core(e)),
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
        let verdict = self.verdict(iteration, error, step, cost, update.stalled);
        if let Some(end) = verdict.or_else(|| self.converged(error, step, local_ok, stage)) {
            return Ok(Some(end));
        }
        self.pending = update.responses;
        self.w = update.w;
        if stage.weight > 0.0 && local_ok {
            self.next_stage(rounds, &responses, iteration);
            method.new_stage();
            return Ok(None);
        }
        Ok(self.stalled(iteration, error.max(step)))
    }

    /// The run has diverged (a figure non-finite, or the error grown 1e6-fold), or the
    /// method's update `stalled`.
    fn verdict(
        &mut self,
        iteration: usize,
        error: f64,
        step: f64,
        cost: f64,
        stalled: Option<String>,
    ) -> Option<End> {
        let start_error = *self.first_error.get_or_insert(error.max(1e-300));
        let diverged = if !error.is_finite() || !step.is_finite() {
            Some(format!(
                "prediction error or step became non-finite at iteration {iteration}"
            ))
        } else if !cost.is_finite() {
            Some(format!(
                "the coupled model's cost became non-finite at iteration {iteration}"
            ))
        } else if error > 1e6 * start_error.max(1e-12) {
            Some(format!(
                "prediction error grew to {error:e} (started at {start_error:e})"
            ))
        } else {
            None
        };
        diverged
            .map(|why| (CoordinationStatus::Diverged, why))
            .or(stalled.map(|why| (CoordinationStatus::Stalled, why)))
    }

    /// Converged: the plain problem's error and step at most the tolerance, every local
    /// solve converged.
    fn converged(&self, error: f64, step: f64, local_ok: bool, stage: Stage) -> Option<End> {
        let tolerance = self.options.tolerance;
        (stage.weight == 0.0 && error <= tolerance && step <= tolerance && local_ok).then(|| {
            let reason = format!("NSSE and step at most {tolerance:e}");
            (CoordinationStatus::Converged, reason)
        })
    }

    /// The next continuation stage, after `iteration` solved the proximal problem with
    /// `responses`: every arm centres its proximal term at its last solve's torques (this
    /// iteration's, or a trial point's of its line search within the step), and the map
    /// changes, so nothing measured on this one carries over but the predictions (and
    /// what the method keeps, such as a trust radius). Once every arm's plain local
    /// problem is convex at its answer by more than the stage's weight (without the term,
    /// its curvature would still be at least what the term gave it), the term has nothing
    /// left to guard: the plain problem follows at once. Measured: requiring only
    /// convexity (> 0) sent ring-40 to another minimum; half the weight made it crawl (79
    /// iterations).
    fn next_stage(&mut self, rounds: &mut Rounds<'_>, responses: &[Response], iteration: usize) {
        let stage = rounds.stage();
        let convex = responses[..self.layout.arms]
            .iter()
            .all(|r| r.min_curvature.is_some_and(|c| c > stage.weight));
        let c = self.options.continuation.unwrap_or_default();
        let next = stage.index; // stage k + 1 has weight(k)
        rounds.set_stage(Stage {
            index: next + 1,
            weight: if next < c.stages && !convex {
                c.weight(next)
            } else {
                0.0
            },
        });
        self.pending = None;
        self.best = f64::INFINITY;
        self.best_at = iteration;
    }

    /// Stalled: the best `max(error, step)` of the stage has not improved for the
    /// options' `stall_iterations`.
    fn stalled(&mut self, iteration: usize, measure: f64) -> Option<End> {
        if measure < self.best {
            self.best = measure;
            self.best_at = iteration;
            None
        } else if iteration - self.best_at >= self.options.stall_iterations {
            let reason = format!(
                "no progress for {} iterations (best {:e})",
                self.options.stall_iterations, self.best
            );
            Some((CoordinationStatus::Stalled, reason))
        } else {
            None
        }
    }

    /// What the run did, ended by `end`.
    fn ended(self, end: End, start_rounds: usize) -> Ran {
        Ran {
            end,
            torques: self.torques,
            history: self.history,
            rounds_at: self.rounds_at,
            start_rounds,
        }
    }
}

/// What a run did, to be reported.
struct Ran {
    end: End,
    torques: Vec<f64>,
    history: Vec<IterationRecord>,
    rounds_at: Vec<usize>,
    start_rounds: usize,
}

impl Ran {
    /// The result, with the coupled model's cost and trajectories at the last torques.
    fn report(
        self,
        problem: &Problem,
        options: &CoordinationOptions,
        rounds: Rounds<'_>,
        t0: Instant,
    ) -> Result<CoordinationResult> {
        let (cost, trajectory) = coupled_trajectory(problem, &self.torques)?;
        let tolerance = options.tolerance;
        let error_met = self.history.iter().position(|r| {
            r.proximal_weight == 0.0
                && r.nsse_z <= tolerance
                && r.nsse_beta.unwrap_or(0.0) <= tolerance
        });
        let (status, reason) = self.end;
        let result = CoordinationResult {
            method: options.method,
            status,
            reason,
            iterations: self.history.len(),
            rounds: rounds.count(),
            start_rounds: self.start_rounds,
            torques: self.torques,
            cost,
            trajectory,
            seconds: t0.elapsed().as_secs_f64(),
            error_met_seconds: error_met.map(|k| self.history[k].elapsed_seconds),
            error_met_rounds: error_met.and_then(|k| self.rounds_at.get(k).copied()),
            history: self.history,
            round_times: Vec::new(),
        };
        Ok(result.with_round_times(rounds.into_times()))
    }
}

/// The run diverged with `e`, if `e` says so.
fn diverged(e: Error) -> Result<Option<End>> {
    Ok(Some((CoordinationStatus::Diverged, divergence(e)?)))
}

/// A subsystem answered with non-finite numbers (or its local solve diverged): the run
/// has diverged, which is an outcome, not an error; anything else stays an error.
fn divergence(e: Error) -> Result<String> {
    match e {
        Error::NonFinite { .. } | Error::Core(subsystem_node::Error::NonFinite(_)) => {
            Ok(e.to_string())
        }
        Error::Local {
            source: subsystem_node::Error::NonFinite(_),
            ..
        } => Ok(e.to_string()),
        other => Err(other),
    }
}
