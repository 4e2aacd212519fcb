//! The closed loop of docs/model.md "Receding horizon" paced by the wall clock ("Real
//! time"): step `k` starts at wall time `k P` after the loop's start (`P` the pacing
//! period, the control interval `T` unless a test shortens it); the plant measures
//! `x(t_k)` and hands it to the controller, then waits for the step's plan until its
//! deadline, `P` after the measurement, and advances the interval as soon as the plan
//! arrives or at the deadline. A plan that misses its deadline is not applied: the plant
//! applies the most recent plan it has, shifted to the current interval
//! ([`select_plan`]), and counts a miss.
//!
//! The controller runs on its own thread beside the plant. It plans the newest
//! measurement it has (a measurement superseded while it was busy is never planned),
//! warm-started from its own last plan shifted to the step (a late plan still serves as
//! the next warm start). With no misses the paced loop applies the plans the lockstep
//! loop ([`run_closed_loop`]) applies, so both end at the same closed loop.
//!
//! [`run_closed_loop`]: crate::closed_loop::run_closed_loop

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use subsystem_node::model::Problem;
use subsystem_node::plant::Plant;
use subsystem_node::receding::{select_plan, shift_torques, AppliedPlan, PlanArrival, SystemState};
use subsystem_node::scenario::Scenario;
use subsystem_node::solver::SolveStatus;
use subsystem_node::trajectory::Trajectory;

use crate::centralized::initial_guess;
use crate::closed_loop::{check_plan, ClosedLoopOptions, Controller, StepInput};
use crate::error::{Error, Result};

/// A plan the controller made in a paced loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanRecord {
    /// The step whose measurement it was made from.
    pub step: usize,
    /// Its arrival at the plant (s after the loop's start).
    pub arrival_seconds: f64,
    /// Wall time of its solve (s).
    pub solve_seconds: f64,
    /// Outer iterations of its solve.
    pub iterations: usize,
    /// Rounds with the subsystems.
    pub rounds: usize,
    /// How its solve ended.
    pub status: SolveStatus,
    /// The step's OCP cost `J_k` at the plan.
    pub step_cost: f64,
    /// Per arm, its feed-forward torques over `N` intervals (`2N` per arm,
    /// concatenated).
    pub torques: Vec<f64>,
}

impl PlanRecord {
    /// The record of `plan`, made from step `step`'s measurement in `solve_seconds`,
    /// arrived at `arrival_seconds`.
    pub fn of(
        step: usize,
        arrival_seconds: f64,
        solve_seconds: f64,
        plan: crate::closed_loop::StepPlan,
    ) -> Self {
        Self {
            step,
            arrival_seconds,
            solve_seconds,
            iterations: plan.iterations,
            rounds: plan.rounds,
            status: plan.status,
            step_cost: plan.cost,
            torques: plan.torques,
        }
    }
}

/// One step of a paced loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PacedStep {
    /// The step `k`.
    pub k: usize,
    /// Its time `t_k = k T` (s).
    pub t: f64,
    /// The torques applied: an interval of a plan, or the initial guess.
    pub applied_plan: AppliedPlan,
    /// The step's own plan did not arrive by the deadline.
    pub missed: bool,
    /// Per arm, the feed-forward torque applied.
    pub applied_torques: Vec<[f64; 2]>,
}

/// A paced closed-loop run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PacedResult {
    /// The controller's name.
    pub controller: String,
    /// The pacing period `P` (s).
    pub period: f64,
    /// Every step.
    pub steps: Vec<PacedStep>,
    /// Every plan the controller delivered while the loop ran, in order.
    pub plans: Vec<PlanRecord>,
    /// Steps whose own plan missed its deadline.
    pub misses: usize,
    /// `J_cl`.
    pub closed_loop_cost: f64,
    /// Its torque terms.
    pub torque_cost: f64,
    /// Its force and position terms.
    pub object_cost: f64,
    /// The plant on its fine grid.
    pub trajectory: Trajectory,
    /// The pushes' force at every fine step.
    pub push_forces: Vec<[f64; 2]>,
}

/// A measurement handed to the controller.
pub(crate) struct Measured {
    /// The step.
    pub(crate) step: usize,
    /// The measured state.
    pub(crate) state: SystemState,
}

/// What the controller thread sends back: a plan, or the error that ended it.
type Delivery = std::result::Result<PlanRecord, Error>;

/// Runs the loop paced by the wall clock with period `period` (s) for `options.steps`
/// steps, `controller` on a thread of its own.
///
/// Errors: [`Error::Setting`] for bad options or a period that is not positive and
/// finite, [`Error::Core`] for a bad scenario, [`Error::Step`] naming the step where
/// the controller or the plant failed; the loop stops there.
pub fn run_paced_loop(
    scenario: &Scenario,
    controller: &mut (dyn Controller + Send),
    options: &ClosedLoopOptions,
    period: f64,
) -> Result<PacedResult> {
    options.validate(scenario)?;
    let pace = Duration::try_from_secs_f64(period)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| Error::Setting {
            field: "period".into(),
            reason: format!("must be a positive number of seconds, got {period}"),
        })?;
    let mut plant = Plant::new(scenario)?;
    let name = controller.name();
    let (to_controller, measurements) = mpsc::channel::<Measured>();
    let (to_plant, deliveries) = mpsc::channel::<Delivery>();
    let start = Instant::now();
    let max_iterations = options.iterations_per_step;
    let outcome = std::thread::scope(|scope| {
        scope.spawn(move || {
            plan_newest(
                scenario,
                controller,
                max_iterations,
                start,
                measurements,
                to_plant,
            )
        });
        // When it returns, `to_controller` is gone: the controller ends after its
        // current solve, and the scope waits for it.
        PacedPlant {
            scenario,
            period,
            pace,
            start,
        }
        .run(
            &mut plant,
            options.steps,
            &mut Channels {
                to_controller,
                deliveries,
            },
        )
    })?;
    let cost = plant.cost();
    Ok(PacedResult {
        controller: name,
        period,
        misses: outcome.0.iter().filter(|s| s.missed).count(),
        steps: outcome.0,
        plans: outcome.1,
        closed_loop_cost: cost.total(),
        torque_cost: cost.arms,
        object_cost: cost.object,
        trajectory: plant.trajectory().clone(),
        push_forces: plant.push_forces().to_vec(),
    })
}

/// The controller's side: plans the newest measurement until the plant hangs up.
fn plan_newest(
    scenario: &Scenario,
    controller: &mut (dyn Controller + Send),
    max_iterations: Option<usize>,
    start: Instant,
    measurements: Receiver<Measured>,
    to_plant: Sender<Delivery>,
) {
    let intervals = scenario.horizon.intervals;
    let mut last: Option<(usize, Vec<f64>)> = None;
    while let Ok(mut m) = measurements.recv() {
        while let Ok(newer) = measurements.try_recv() {
            m = newer;
        }
        let planned = plan_one(
            scenario,
            controller,
            max_iterations,
            &m,
            last.as_ref(),
            intervals,
        )
        .map(|(plan, solve_seconds)| {
            last = Some((m.step, plan.torques.clone()));
            PlanRecord::of(m.step, start.elapsed().as_secs_f64(), solve_seconds, plan)
        })
        .map_err(|source| Error::Step {
            step: m.step,
            source: Box::new(source),
        });
        let failed = planned.is_err();
        if to_plant.send(planned).is_err() || failed {
            return;
        }
    }
}

/// One plan of step `m.step`, warm-started from `last` (made at an earlier step) shifted
/// to it, or from the guess; with its solve's wall time.
pub(crate) fn plan_one(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    max_iterations: Option<usize>,
    m: &Measured,
    last: Option<&(usize, Vec<f64>)>,
    intervals: usize,
) -> Result<(crate::closed_loop::StepPlan, f64)> {
    let problem = Problem::at_step(scenario, m.step, &m.state)?;
    let warm = match last {
        Some((made, torques)) => {
            let mut warm = torques.clone();
            for _ in 0..(m.step - made).min(intervals) {
                shift_torques(&mut warm, intervals)?;
            }
            warm
        }
        None => initial_guess(&problem),
    };
    let clock = Instant::now();
    let plan = controller.solve_step(&StepInput {
        step: m.step,
        problem: &problem,
        measured: &m.state,
        warm_start: &warm,
        max_iterations,
    })?;
    let seconds = clock.elapsed().as_secs_f64();
    check_plan(controller, &plan, problem.arm_count() * 2 * intervals)?;
    Ok((plan, seconds))
}

/// How a paced plant reaches its controller: the controller's thread in this process
/// ([`Channels`]), or the nodes and the coordinator of a loop over processes.
pub(crate) trait PacedLink {
    /// Hands the measurement of step `k` to the controller.
    fn measured(&mut self, k: usize, state: &SystemState) -> Result<()>;

    /// The next whole plan that arrives before `deadline` (`arrival_seconds` set from the
    /// loop's start), or `None` once the deadline passed.
    fn next_plan(&mut self, deadline: Instant) -> Result<Option<PlanRecord>>;
}

/// The channels to the controller's thread.
struct Channels {
    to_controller: Sender<Measured>,
    deliveries: Receiver<Delivery>,
}

impl PacedLink for Channels {
    fn measured(&mut self, k: usize, state: &SystemState) -> Result<()> {
        // A controller that ended has sent its error, which the next wait reads.
        let _ = self.to_controller.send(Measured {
            step: k,
            state: state.clone(),
        });
        Ok(())
    }

    fn next_plan(&mut self, deadline: Instant) -> Result<Option<PlanRecord>> {
        let left = deadline.saturating_duration_since(Instant::now());
        match self.deliveries.recv_timeout(left) {
            Ok(plan) => plan.map(Some),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(Error::Invariant(
                "the controller ended before the loop".into(),
            )),
        }
    }
}

/// The plant's side of a paced loop.
pub(crate) struct PacedPlant<'a> {
    /// The scenario.
    pub(crate) scenario: &'a Scenario,
    /// The pacing period (s).
    pub(crate) period: f64,
    /// The same, as a duration.
    pub(crate) pace: Duration,
    /// The loop's start.
    pub(crate) start: Instant,
}

impl PacedPlant<'_> {
    /// Runs `steps` paced steps; returns them and the plans that arrived.
    pub(crate) fn run(
        &self,
        plant: &mut Plant,
        steps: usize,
        link: &mut dyn PacedLink,
    ) -> Result<(Vec<PacedStep>, Vec<PlanRecord>)> {
        let intervals = self.scenario.horizon.intervals;
        let guess = initial_guess(plant.problem());
        let arms = plant.problem().arm_count();
        let mut plans: Vec<PlanRecord> = Vec::new();
        let mut record = Vec::with_capacity(steps);
        for k in 0..steps {
            let begins = self.start + self.pace * k as u32;
            std::thread::sleep(begins.saturating_duration_since(Instant::now()));
            let at = |source: Error| Error::Step {
                step: k,
                source: Box::new(source),
            };
            let state = plant.measure();
            link.measured(k, &state).map_err(at)?;
            let deadline = self.start + self.pace * (k as u32 + 1);
            while !plans.iter().any(|p| p.step == k) {
                match link.next_plan(deadline) {
                    Ok(Some(plan)) => plans.push(plan),
                    Ok(None) => break,
                    // A controller's own error names its step already.
                    Err(e @ Error::Step { .. }) => return Err(e),
                    Err(e) => return Err(at(e)),
                }
            }
            let arrivals: Vec<PlanArrival> = plans
                .iter()
                .map(|p| PlanArrival {
                    step: p.step,
                    arrival: p.arrival_seconds,
                })
                .collect();
            let choice = select_plan(k, self.period, intervals, &arrivals);
            let torques = match choice.applied {
                AppliedPlan::Plan { step, .. } => {
                    &plans
                        .iter()
                        .find(|p| p.step == step)
                        .expect("chosen")
                        .torques
                }
                AppliedPlan::Guess => &guess,
            };
            let interval = match choice.applied {
                AppliedPlan::Plan { interval, .. } => interval,
                AppliedPlan::Guess => 0,
            };
            let applied: Vec<[f64; 2]> = (0..arms)
                .map(|a| {
                    let first = a * 2 * intervals + 2 * interval;
                    [torques[first], torques[first + 1]]
                })
                .collect();
            plant.advance(&applied).map_err(|e| Error::Step {
                step: k,
                source: Box::new(e.into()),
            })?;
            tracing::info!(step = k, missed = choice.missed, applied = ?choice.applied, "paced step");
            record.push(PacedStep {
                k,
                t: k as f64 * self.scenario.horizon.interval,
                applied_plan: choice.applied,
                missed: choice.missed,
                applied_torques: applied,
            });
        }
        Ok((record, plans))
    }
}
