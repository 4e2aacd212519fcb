//! The receding-horizon loop of docs/model.md "Receding horizon", the parts that need no plant and no
//! transport: the measured state, the step-`k` optimal control problem, the warm start
//! shifted by one interval, and which plan a paced plant applies.
//!
//! **Step `k`** (`t_k = k T`) solves the OCP of docs/model.md "The optimal control problem" with
//! - the initial state `x(t_k)`, measured (every arm's `q, w`, the object's `r, v`);
//! - the references at absolute time, `f_m(t_k + t)`, `r_ref(t_k + t)`: on the plant's
//!   fine grid, sample `j` of step `k` is at `(k s + j) h`, the time the plant's fine
//!   index `k s + j` stands for, so that the plant's closed-loop cost and a step's OCP
//!   cost add up the same numbers;
//! - the servo set points fixed at the scenario's `q0` ([`crate::model::ArmModel::q0`]);
//! - the same `N`, `T`, `s`, weights and springs.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::local::{LocalKind, Subsystem};
use crate::model::{reference_at, Problem};
use crate::scenario::Scenario;

/// The state of the whole system at one instant (docs/model.md "Receding horizon" step 1): what the plant
/// integrates and, with noise, what it measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SystemState {
    /// Per arm, `(q1, q2, w1, w2)` (rad, rad/s).
    pub arms: Vec<[f64; 4]>,
    /// The object's `(r_x, r_y, v_x, v_y)` (m, m/s).
    pub object: [f64; 4],
}

impl SystemState {
    /// The horizon's initial state of `problem` (for a scenario's problem, the scenario's
    /// initial state).
    pub fn initial(problem: &Problem) -> Self {
        Self {
            arms: problem.arms.iter().map(|a| a.initial_state()).collect(),
            object: problem.object.initial_state(),
        }
    }

    /// Checks that the state has `arms` arms and only finite numbers; the error names
    /// the subsystem.
    pub fn check(&self, arms: usize) -> Result<()> {
        if self.arms.len() != arms {
            return Err(Error::Dimension {
                what: "arms of a measured state".into(),
                expected: arms,
                got: self.arms.len(),
            });
        }
        for (a, x) in self.arms.iter().enumerate() {
            check_finite(Subsystem::Arm(a), x)?;
        }
        check_finite(Subsystem::Object, &self.object)
    }
}

fn check_finite(subsystem: Subsystem, x: &[f64; 4]) -> Result<()> {
    if x.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFinite(format!(
            "{subsystem} measured state {x:?}"
        )))
    }
}

/// What one subsystem receives of a measured state (docs/model.md "Receding horizon" step 1): arm `i` its own
/// `q_i, w_i`, and the object's `r, v` where its local problem carries a copy of the
/// object (the object-aware default); the object node its `r, v`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// The arm's own `(q1, q2, w1, w2)` (arms only).
    pub arm: Option<[f64; 4]>,
    /// The object's `(r_x, r_y, v_x, v_y)` (the object and object-aware arms).
    pub object: Option<[f64; 4]>,
}

impl Measurement {
    /// The part of `state` that `subsystem` (whose arms solve `kind` local problems)
    /// receives.
    pub fn of(state: &SystemState, subsystem: Subsystem, kind: LocalKind) -> Self {
        match subsystem {
            Subsystem::Arm(a) => Self {
                arm: state.arms.get(a).copied(),
                object: (kind == LocalKind::ObjectAware).then_some(state.object),
            },
            Subsystem::Object => Self {
                arm: None,
                object: Some(state.object),
            },
        }
    }
}

impl Problem {
    /// The OCP of closed-loop step `step` (docs/model.md "Receding horizon" step 2): the scenario's problem
    /// starting from the measured state `measured` at `t_k = step T`, with the
    /// references at absolute time and the servo set points at the scenario's `q0`.
    ///
    /// Errors: [`Error::Dimension`] or [`Error::NonFinite`] (naming the subsystem) for a
    /// state that does not fit the scenario.
    pub fn at_step(scenario: &Scenario, step: usize, measured: &SystemState) -> Result<Self> {
        let mut problem = Problem::new(scenario);
        measured.check(problem.arm_count())?;
        problem.set_step(step);
        for (a, x) in measured.arms.iter().enumerate() {
            problem.arms[a].initial = *x;
        }
        problem.set_object_state(measured.object)?;
        Ok(problem)
    }

    /// Evaluates the references of step `step`: sample `j` at time `(step s + j) h`
    /// (docs/model.md "Receding horizon"). Step 0 is the scenario's own problem, bit for bit.
    pub fn set_step(&mut self, step: usize) {
        let first = step.saturating_mul(self.substeps);
        let cost = &self.scenario.cost;
        let at = |j: usize| first.saturating_add(j) as f64 * self.step;
        for (j, f) in self.force_reference.iter_mut().enumerate() {
            *f = reference_at(&cost.force_reference, at(j));
        }
        for (j, r) in self.position_reference.iter_mut().enumerate() {
            *r = reference_at(&cost.position_reference, at(j));
        }
    }

    /// Sets arm `arm`'s initial state `(q1, q2, w1, w2)`; its servo's set point stays.
    pub fn set_arm_state(&mut self, arm: usize, state: [f64; 4]) -> Result<()> {
        check_finite(Subsystem::Arm(arm), &state)?;
        let count = self.arm_count();
        let model = self.arms.get_mut(arm).ok_or_else(|| Error::Dimension {
            what: format!("arm index of arm-{} (arms)", arm + 1),
            expected: count,
            got: arm + 1,
        })?;
        model.initial = state;
        Ok(())
    }

    /// Sets the object's initial state `(r_x, r_y, v_x, v_y)`.
    pub fn set_object_state(&mut self, state: [f64; 4]) -> Result<()> {
        check_finite(Subsystem::Object, &state)?;
        self.object.r0 = [state[0], state[1]];
        self.object.v0 = [state[2], state[3]];
        Ok(())
    }
}

/// The warm start of the next step (docs/model.md "Receding horizon" step 2), in place: every arm's plan (`2N`
/// numbers per arm, concatenated) shifted by one interval, `tau[j] = tau[j + 1]` for
/// `j = 0 .. N-2`, the last interval kept.
///
/// Errors: [`Error::Dimension`] unless `tau` holds whole plans of `intervals` intervals.
pub fn shift_torques(tau: &mut [f64], intervals: usize) -> Result<()> {
    let plan = 2 * intervals;
    if plan == 0 || !tau.len().is_multiple_of(plan) {
        return Err(Error::Dimension {
            what: format!("torques to shift (a whole number of plans of {plan})"),
            expected: plan,
            got: tau.len(),
        });
    }
    for arm in tau.chunks_exact_mut(plan) {
        arm.copy_within(2.., 0);
    }
    Ok(())
}

/// A predicted interaction or price sequence (`4 Nf + 1` two-vectors, docs/model.md "Discretisation") shifted
/// by one interval in place (docs/model.md "Receding horizon" step 2): new sample `i` = old sample `i + 4s` for
/// `i <= 4 (Nf - s)`, and the last `4s` samples equal to old sample `4 Nf`.
///
/// Errors: [`Error::Dimension`] for a sequence of another length, or `substeps` more
/// than `fine_steps`.
pub fn shift_sequence(sequence: &mut [f64], fine_steps: usize, substeps: usize) -> Result<()> {
    let samples = 4 * fine_steps + 1;
    if sequence.len() != 2 * samples {
        return Err(Error::Dimension {
            what: "sequence to shift".into(),
            expected: 2 * samples,
            got: sequence.len(),
        });
    }
    if substeps == 0 || substeps > fine_steps {
        return Err(Error::Dimension {
            what: "substeps of a sequence shift (at most the fine steps)".into(),
            expected: fine_steps,
            got: substeps,
        });
    }
    let shift = 4 * substeps;
    let last = [sequence[2 * samples - 2], sequence[2 * samples - 1]];
    sequence.copy_within(2 * shift.., 0);
    for sample in sequence[2 * (samples - shift)..].chunks_exact_mut(2) {
        sample.copy_from_slice(&last);
    }
    Ok(())
}

/// A plan the plant received in a paced loop: made at step `step`, arrived `arrival`
/// seconds after the loop's start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanArrival {
    /// The step whose measurement the plan was made from.
    pub step: usize,
    /// Wall time of its arrival at the plant (s from the loop's start).
    pub arrival: f64,
}

/// Which torques the plant applies at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AppliedPlan {
    /// Interval `interval` of the plan made at step `step`.
    Plan {
        /// The step the plan was made at.
        step: usize,
        /// Which of its intervals (0 = its first).
        interval: usize,
    },
    /// No plan yet: the initial guess of docs/model.md "Scenarios".
    Guess,
}

/// What a paced plant applies at a step and whether the step's own plan missed its
/// deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlanChoice {
    /// The torques applied.
    pub applied: AppliedPlan,
    /// The step's own plan did not arrive by its deadline (a miss).
    pub missed: bool,
}

/// The real-time rule of docs/model.md "Receding horizon": at step `step`, measured at wall time `step *
/// period`, the plant waits for the step's plan until its deadline, `period` after the
/// measurement. If that plan has arrived by then (at the deadline counts as in time) it
/// applies its first interval; otherwise it counts a miss and applies the most recent
/// plan it has by the deadline (the one made at the latest step), shifted to the
/// current interval: interval `step - k_plan` of the plan made at `k_plan`, its last
/// (`intervals - 1`) once those are used up, and the initial guess if it has none.
/// Plans made after `step` are ignored. A pure function of the arrivals, so that the
/// paced loop is testable without a clock.
pub fn select_plan(
    step: usize,
    period: f64,
    intervals: usize,
    arrivals: &[PlanArrival],
) -> PlanChoice {
    let deadline = (step as f64 + 1.0) * period;
    let latest = arrivals
        .iter()
        .filter(|p| p.step <= step && p.arrival <= deadline)
        .map(|p| p.step)
        .max();
    match latest {
        Some(made) => PlanChoice {
            applied: AppliedPlan::Plan {
                step: made,
                interval: (step - made).min(intervals.saturating_sub(1)),
            },
            missed: made != step,
        },
        None => PlanChoice {
            applied: AppliedPlan::Guess,
            missed: true,
        },
    }
}
