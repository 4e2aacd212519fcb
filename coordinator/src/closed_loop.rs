//! The closed loop of docs/model.md "Receding horizon" in one process: each step `k` the plant's state is
//! measured, a [`Controller`] plans the step's OCP from it (warm-started from the last
//! plan shifted by one interval), and the plant applies every arm's first interval.
//!
//! The loop is lockstep: the plant waits for each plan (zero computation delay), and each
//! step's report says whether its solve took at most `T` (`deadline_met`). Paced by a
//! wall clock, which plan the plant applies is [`select_plan`], a pure function of the
//! plans' arrival times.
//!
//! Two controllers: [`Centralized`] (the reference: the whole problem solved in one
//! process, [`solve_centralized`]) and [`Hierarchical`] (the coordination of docs/model.md "Coordination"
//! over any [`StepTransport`], [`coordinate_from`]); both converge to the same step
//! optimum, so the two loops agree to rounding. A controller may stop each step after a
//! fixed number of outer iterations ([`ClosedLoopOptions::iterations_per_step`], the
//! real-time iteration) and then applies the plan it has.
//!
//! [`select_plan`]: subsystem_node::receding::select_plan

use std::time::Instant;

use serde::{Deserialize, Serialize};
use subsystem_node::model::Problem;
use subsystem_node::plant::Plant;
use subsystem_node::receding::{shift_torques, SystemState};
use subsystem_node::scenario::{Scenario, MAX_GRID_POINTS, MAX_STEPS};
use subsystem_node::solver::{SolveStatus, SolverOptions};
use subsystem_node::trajectory::Trajectory;

use crate::centralized::{self, initial_guess, solve_centralized};
use crate::coordination::{
    coordinate_from, CoordinationOptions, CoordinationResult, CoordinationStatus,
};
use crate::error::{Error, Result};
use crate::transport::{InProcess, Transport};

/// What a controller is given at step `k` (docs/model.md "Receding horizon" step 2).
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    /// The step `k`, from 0.
    pub step: usize,
    /// The step's OCP: the scenario's problem from the measured state, with the
    /// references at absolute time ([`Problem::at_step`]).
    pub problem: &'a Problem,
    /// The measured state `x(t_k)`, for controllers whose subsystems need it.
    pub measured: &'a SystemState,
    /// The warm start: the last plan shifted by one interval (the guess of docs/model.md "Scenarios" at
    /// `k = 0`), per arm `2N`, concatenated.
    pub warm_start: &'a [f64],
    /// Stop after this many outer iterations (the real-time iteration); `None`: solve
    /// to the controller's tolerance.
    pub max_iterations: Option<usize>,
}

/// A controller's plan for one step and how its solve ended.
#[derive(Debug, Clone, PartialEq)]
pub struct StepPlan {
    /// The whole plan: every arm's feed-forward torques over `N` intervals (per arm
    /// `2N`, concatenated). The plant applies the first interval.
    pub torques: Vec<f64>,
    /// How the solve ended (a step that did not converge still applies its plan).
    pub status: SolveStatus,
    /// Outer iterations (docs/model.md "Receding horizon": the coordination iterations after the start,
    /// continuation stages included; the centralised Newton iterations).
    pub iterations: usize,
    /// Rounds with the subsystems (0 for a centralised solve).
    pub rounds: usize,
    /// The step's OCP cost `J_k` at the plan.
    pub cost: f64,
}

/// The solver of one step of the loop.
pub trait Controller {
    /// A name for reports (`centralized`, or the coordination method's).
    fn name(&self) -> String;

    /// Plans step `input.step`. An error ends the loop; a solve that ran and did not
    /// converge is a plan with its status.
    fn solve_step(&mut self, input: &StepInput<'_>) -> Result<StepPlan>;

    /// The loop applies `plan` of step `step` (after its checks, before the plant
    /// advances); nothing by default.
    fn commit(&mut self, _step: usize, _plan: &[f64]) -> Result<()> {
        Ok(())
    }
}

/// The centralised controller: [`solve_centralized`] of each step's OCP from the warm
/// start, the loop's reference.
#[derive(Debug, Clone)]
pub struct Centralized {
    /// The solver options ([`centralized::default_options`] by default).
    pub options: SolverOptions,
}

impl Default for Centralized {
    fn default() -> Self {
        Self {
            options: centralized::default_options(),
        }
    }
}

impl Controller for Centralized {
    fn name(&self) -> String {
        "centralized".into()
    }

    fn solve_step(&mut self, input: &StepInput<'_>) -> Result<StepPlan> {
        let mut options = self.options;
        if let Some(limit) = input.max_iterations {
            options.max_iterations = limit;
        }
        let s = solve_centralized(input.problem, Some(input.warm_start), &options)?;
        Ok(StepPlan {
            torques: s.torques,
            status: s.report.status,
            iterations: s.report.iterations,
            rounds: 0,
            cost: s.cost.total(),
        })
    }
}

/// A transport whose subsystems can be told that a closed-loop step begins.
pub trait StepTransport: Transport {
    /// Step `step` begins from `measured`: every subsystem takes its part of the
    /// measured state and its warm start, `warm_start` (per arm `2N`, concatenated: the
    /// last plan shifted, which a subsystem that keeps its own plan may compute itself).
    fn begin_step(&mut self, step: usize, measured: &SystemState, warm_start: &[f64])
        -> Result<()>;

    /// Step `step`'s `plan` (per arm `2N`, concatenated) is committed: subsystems that
    /// drive the plant hand it over (the arm nodes of a loop over processes); nothing
    /// by default.
    fn commit_step(&mut self, _step: usize, _plan: &[f64]) -> Result<()> {
        Ok(())
    }
}

impl StepTransport for InProcess {
    fn begin_step(
        &mut self,
        step: usize,
        measured: &SystemState,
        warm_start: &[f64],
    ) -> Result<()> {
        InProcess::begin_step(self, step, measured)?;
        self.set_torques(warm_start)
    }
}

/// The hierarchical controller: each step, the subsystems take the measured state
/// ([`StepTransport::begin_step`], their solver state kept across steps) and the
/// coordination of docs/model.md "Coordination" ([`coordinate_from`]) starts from the consistent predictions
/// of the warm start (one coupled sweep of the step's problem: docs/model.md "Receding horizon"'s "recompute").
#[derive(Debug)]
pub struct Hierarchical<T> {
    /// The subsystems.
    pub transport: T,
    /// The coordination of step 0 (from the guess).
    pub first_step: CoordinationOptions,
    /// The coordination of every later, warm-started step.
    pub warm_steps: CoordinationOptions,
    /// The last step's coordination, with its history.
    pub last: Option<CoordinationResult>,
}

impl<T: StepTransport> Hierarchical<T> {
    /// Both kinds of step with `options`.
    pub fn new(transport: T, options: CoordinationOptions) -> Self {
        Self {
            transport,
            first_step: options,
            warm_steps: options,
            last: None,
        }
    }
}

impl<T: StepTransport> Controller for Hierarchical<T> {
    fn name(&self) -> String {
        self.first_step.method.name().into()
    }

    fn solve_step(&mut self, input: &StepInput<'_>) -> Result<StepPlan> {
        let mut options = if input.step == 0 {
            self.first_step
        } else {
            self.warm_steps
        };
        if let Some(limit) = input.max_iterations {
            options.max_iterations = limit;
        }
        self.transport
            .begin_step(input.step, input.measured, input.warm_start)?;
        let r = coordinate_from(
            input.problem,
            &mut self.transport,
            &options,
            input.warm_start,
        )?;
        let plan = StepPlan {
            torques: r.torques.clone(),
            status: match r.status {
                CoordinationStatus::Converged => SolveStatus::Converged,
                CoordinationStatus::MaxIterations => SolveStatus::MaxIterations,
                CoordinationStatus::MaxTime => SolveStatus::MaxTime,
                CoordinationStatus::Diverged => SolveStatus::Diverged,
                CoordinationStatus::Stalled | CoordinationStatus::StartUnsettled => {
                    SolveStatus::Stalled
                }
            },
            iterations: r.iterations,
            rounds: r.rounds,
            cost: r.cost.total(),
        };
        self.last = Some(r);
        Ok(plan)
    }

    fn commit(&mut self, step: usize, plan: &[f64]) -> Result<()> {
        self.transport.commit_step(step, plan)
    }
}

/// Settings of a closed-loop run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopOptions {
    /// Steps `K` (the scenario's `[mpc] steps` by default).
    pub steps: usize,
    /// The real-time iteration: stop each step after this many outer iterations.
    pub iterations_per_step: Option<usize>,
    /// Per step, also solve the step's OCP centrally from the same measured state and
    /// warm start (outside the timed solve) and report the relative gap of `J_k`.
    pub compare_centralized: bool,
}

impl ClosedLoopOptions {
    /// The scenario's steps, solved to tolerance, no comparison.
    pub fn for_scenario(scenario: &Scenario) -> Self {
        Self {
            steps: scenario.mpc.steps,
            iterations_per_step: None,
            compare_centralized: false,
        }
    }

    /// Checks the settings against `scenario`; errors name the setting.
    pub fn validate(&self, scenario: &Scenario) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(Error::Setting {
                field: field.into(),
                reason,
            })
        };
        let points = self.steps.checked_mul(scenario.horizon.substeps);
        if self.steps == 0 || self.steps > MAX_STEPS {
            return bad("steps", format!("must be between 1 and {MAX_STEPS}"));
        }
        if points.is_none_or(|p| p > MAX_GRID_POINTS) {
            return bad(
                "steps",
                format!(
                    "{} steps of {} fine steps exceed {MAX_GRID_POINTS} plant grid points",
                    self.steps, scenario.horizon.substeps
                ),
            );
        }
        if self.iterations_per_step == Some(0) {
            return bad("iterations_per_step", "must be at least 1".into());
        }
        Ok(())
    }
}

/// One step of the loop (docs/model.md "Receding horizon", "per step, report").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    /// The step `k`.
    pub k: usize,
    /// Its time `t_k = k T` (s).
    pub t: f64,
    /// Outer iterations of the step's solve.
    pub iterations: usize,
    /// Rounds with the subsystems.
    pub rounds: usize,
    /// Wall time of the solve (s), the subsystems' step set-up included.
    pub solve_seconds: f64,
    /// How the solve ended.
    pub status: SolveStatus,
    /// The step's OCP cost `J_k` at its plan.
    pub step_cost: f64,
    /// `|J_k - J_k,centralised| / |J_k,centralised|` from the same measured state and
    /// warm start, when asked for.
    pub gap_to_centralized: Option<f64>,
    /// The solve took at most `T`.
    pub deadline_met: bool,
    /// Per arm, the feed-forward torque the plant applied: the plan's first interval.
    pub applied_torques: Vec<[f64; 2]>,
}

/// A closed-loop run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopResult {
    /// The controller's name.
    pub controller: String,
    /// Every step.
    pub steps: Vec<StepReport>,
    /// `J_cl` of docs/model.md "Receding horizon".
    pub closed_loop_cost: f64,
    /// The torque terms of `J_cl`.
    pub torque_cost: f64,
    /// The force and position terms of `J_cl`.
    pub object_cost: f64,
    /// The plant on its fine grid: states, the motor torques applied (feed-forward plus
    /// servo), end effectors, force errors.
    pub trajectory: Trajectory,
    /// The pushes' force on the object at every fine step.
    pub push_forces: Vec<[f64; 2]>,
}

impl ClosedLoopResult {
    /// Steps whose solve did not converge.
    pub fn unconverged_steps(&self) -> Vec<usize> {
        self.steps
            .iter()
            .filter(|s| s.status != SolveStatus::Converged)
            .map(|s| s.k)
            .collect()
    }

    /// The largest difference between two runs' applied feed-forward torques (N m).
    pub fn max_applied_torque_difference(&self, other: &Self) -> f64 {
        max_torque_difference(
            self.steps.iter().map(|s| s.applied_torques.as_slice()),
            other.steps.iter().map(|s| s.applied_torques.as_slice()),
        )
    }
}

/// The largest difference (N m) between two loops' applied torques, step by step (per
/// step, per arm).
pub fn max_torque_difference<'a>(
    a: impl Iterator<Item = &'a [[f64; 2]]>,
    b: impl Iterator<Item = &'a [[f64; 2]]>,
) -> f64 {
    a.zip(b)
        .flat_map(|(a, b)| a.iter().zip(b))
        .flat_map(|(a, b)| [(a[0] - b[0]).abs(), (a[1] - b[1]).abs()])
        .fold(0.0, f64::max)
}

/// Checks that `plan` holds a whole plan of `expected` finite numbers.
pub(crate) fn check_plan(
    controller: &dyn Controller,
    plan: &StepPlan,
    expected: usize,
) -> Result<()> {
    if plan.torques.len() != expected || plan.torques.iter().any(|v| !v.is_finite()) {
        return Err(Error::Invariant(format!(
            "the {} controller's plan has {} numbers (expected {expected}) or a non-finite one",
            controller.name(),
            plan.torques.len()
        )));
    }
    Ok(())
}

/// The plant of a loop as its controller sees it: in this process ([`Plant`]), or a
/// plant process (`crate::plant_client`, over iceoryx2).
pub trait PlantSide {
    /// The measured state `x(t_k)` of step `step`.
    fn measure(&mut self, step: usize) -> Result<SystemState>;

    /// Applies step `step`'s first interval, `applied` per arm, and advances one
    /// control interval.
    fn apply(&mut self, step: usize, applied: &[[f64; 2]]) -> Result<()>;
}

impl PlantSide for Plant {
    fn measure(&mut self, _step: usize) -> Result<SystemState> {
        Ok(Plant::measure(self))
    }

    fn apply(&mut self, _step: usize, applied: &[[f64; 2]]) -> Result<()> {
        Ok(self.advance(applied)?)
    }
}

/// The steps a loop ran, and the error that stopped it early, if one did.
#[derive(Debug)]
pub struct LoopSteps {
    /// Every step that ran to its end (its plan applied).
    pub steps: Vec<StepReport>,
    /// [`Error::Step`] naming the step (and inside it the subsystem) that could not run.
    pub error: Option<Error>,
}

/// Runs the closed loop of docs/model.md "Receding horizon" with `controller` on the
/// scenario's plant in this process for `options.steps` steps, lockstep.
///
/// Errors: [`Error::Setting`] for bad options, [`Error::Core`] for a bad scenario,
/// [`Error::Step`] naming the step (and inside it the subsystem) where a step could not
/// run; the loop stops there.
pub fn run_closed_loop(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    options: &ClosedLoopOptions,
) -> Result<ClosedLoopResult> {
    options.validate(scenario)?;
    let mut plant = Plant::new(scenario)?;
    let ran = run_steps(scenario, controller, options, &mut plant)?;
    if let Some(e) = ran.error {
        return Err(e);
    }
    let cost = plant.cost();
    Ok(ClosedLoopResult {
        controller: controller.name(),
        steps: ran.steps,
        closed_loop_cost: cost.total(),
        torque_cost: cost.arms,
        object_cost: cost.object,
        trajectory: plant.trajectory().clone(),
        push_forces: plant.push_forces().to_vec(),
    })
}

/// The steps of the loop with `controller` on `plant`, lockstep, until the last or the
/// first that fails ([`LoopSteps::error`]). `Err` only for bad options, before any step.
pub fn run_steps(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    options: &ClosedLoopOptions,
    plant: &mut dyn PlantSide,
) -> Result<LoopSteps> {
    options.validate(scenario)?;
    let intervals = scenario.horizon.intervals;
    let mut warm = initial_guess(&Problem::new(scenario));
    let mut steps = Vec::with_capacity(options.steps);
    for k in 0..options.steps {
        let report = match loop_step(
            scenario, controller, options, plant, &mut warm, k, intervals,
        ) {
            Ok(r) => r,
            Err(source) => {
                return Ok(LoopSteps {
                    steps,
                    error: Some(Error::Step {
                        step: k,
                        source: Box::new(source),
                    }),
                })
            }
        };
        tracing::info!(
            step = k,
            iterations = report.iterations,
            rounds = report.rounds,
            seconds = report.solve_seconds,
            cost = report.step_cost,
            status = ?report.status,
            "closed-loop step"
        );
        steps.push(report);
    }
    Ok(LoopSteps { steps, error: None })
}

/// Step `k`: measure, plan (timed), compare, apply the first interval, shift the plan
/// into the next warm start.
fn loop_step(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    options: &ClosedLoopOptions,
    plant: &mut dyn PlantSide,
    warm: &mut Vec<f64>,
    k: usize,
    intervals: usize,
) -> Result<StepReport> {
    let measured = plant.measure(k)?;
    let problem = Problem::at_step(scenario, k, &measured)?;
    let clock = Instant::now();
    let plan = controller.solve_step(&StepInput {
        step: k,
        problem: &problem,
        measured: &measured,
        warm_start: warm,
        max_iterations: options.iterations_per_step,
    })?;
    let solve_seconds = clock.elapsed().as_secs_f64();
    let arms = problem.arm_count();
    check_plan(controller, &plan, arms * 2 * intervals)?;
    let gap_to_centralized = if options.compare_centralized {
        let c = solve_centralized(&problem, Some(warm), &centralized::default_options())?;
        let reference = c.cost.total();
        Some((plan.cost - reference).abs() / reference.abs().max(f64::MIN_POSITIVE))
    } else {
        None
    };
    let applied: Vec<[f64; 2]> = (0..arms)
        .map(|a| {
            let first = a * 2 * intervals;
            [plan.torques[first], plan.torques[first + 1]]
        })
        .collect();
    controller.commit(k, &plan.torques)?;
    plant.apply(k, &applied)?;
    warm.clone_from(&plan.torques);
    shift_torques(warm, intervals)?;
    Ok(StepReport {
        k,
        t: k as f64 * scenario.horizon.interval,
        iterations: plan.iterations,
        rounds: plan.rounds,
        solve_seconds,
        status: plan.status,
        step_cost: plan.cost,
        gap_to_centralized,
        deadline_met: solve_seconds <= scenario.horizon.interval,
        applied_torques: applied,
    })
}
