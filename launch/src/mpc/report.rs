//! `mpc.json`: a closed loop (docs/model.md "Receding horizon") and the centralised loop
//! beside it on the same plant.

use coordinator::closed_loop::{ClosedLoopResult, StepReport};
use coordinator::report::ProcessInfo;
use serde::Serialize;
use subsystem_node::scenario::{PushSpec, Scenario};
use subsystem_node::solver::SolveStatus;
use subsystem_node::trajectory::Trajectory;

/// Median, 95th percentile and largest of some values (nearest rank).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// The median.
    pub median: f64,
    /// The 95th percentile.
    pub p95: f64,
    /// The largest.
    pub max: f64,
}

impl Spread {
    /// The spread of `values`; `None` for none.
    pub fn of(values: impl Iterator<Item = f64>) -> Option<Self> {
        let mut v: Vec<f64> = values.collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let pick = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Some(Self {
            median: pick(0.5),
            p95: pick(0.95),
            max: v[v.len() - 1],
        })
    }
}

/// The plant of a loop on its fine grid (`j = 0 .. K s`): its true states, the motor
/// torques it applied (feed-forward plus servo, `j = 0 .. K s - 1`), the springs' force
/// error and the pushes' force.
#[derive(Debug, Serialize)]
pub struct PlantRecord<'a> {
    /// Times `t_j = j h` (s).
    pub times: &'a [f64],
    /// Per arm, `[q1, q2]` (rad).
    pub arm_angles: &'a [Vec<[f64; 2]>],
    /// Per arm, `[w1, w2]` (rad/s).
    pub arm_rates: &'a [Vec<[f64; 2]>],
    /// Per arm, the motor torque applied (N m).
    pub motor_torques: &'a [Vec<[f64; 2]>],
    /// The object's position (m).
    pub object_positions: &'a [[f64; 2]],
    /// The object's velocity (m/s).
    pub object_velocities: &'a [[f64; 2]],
    /// `f_ext - f_m` (N).
    pub force_error: &'a [[f64; 2]],
    /// The pushes' force on the object at `j = 0 .. K s - 1` (N).
    pub push_forces: &'a [[f64; 2]],
}

impl<'a> PlantRecord<'a> {
    fn of(r: &'a ClosedLoopResult) -> Self {
        let t: &Trajectory = &r.trajectory;
        Self {
            times: &t.times,
            arm_angles: &t.arm_angles,
            arm_rates: &t.arm_rates,
            motor_torques: &t.motor_torques,
            object_positions: &t.object_positions,
            object_velocities: &t.object_velocities,
            force_error: &t.force_error,
            push_forces: &r.push_forces,
        }
    }
}

/// Figures over the warm steps (`k >= 1`) of a loop.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct WarmSteps {
    /// Solve time per warm step (s).
    pub solve_seconds: Option<Spread>,
    /// Outer iterations per warm step: mean and largest.
    pub mean_iterations: Option<f64>,
    /// The largest.
    pub max_iterations: Option<usize>,
}

impl WarmSteps {
    /// The warm steps of `steps`.
    pub fn of(steps: &[StepReport]) -> Self {
        let warm = steps.get(1..).unwrap_or(&[]);
        Self {
            solve_seconds: Spread::of(warm.iter().map(|s| s.solve_seconds)),
            mean_iterations: (!warm.is_empty()).then(|| {
                warm.iter().map(|s| s.iterations).sum::<usize>() as f64 / warm.len() as f64
            }),
            max_iterations: warm.iter().map(|s| s.iterations).max(),
        }
    }
}

/// The contents of `mpc.json`.
#[derive(Debug, Serialize)]
pub struct MpcReport<'a> {
    /// The scenario's name.
    pub scenario: &'a str,
    /// The coordination method (its command line).
    pub method: String,
    /// `in-process` or `iceoryx2`.
    pub transport: &'static str,
    /// The control interval `T`, each step's deadline (s).
    pub interval: f64,
    /// The real-time iteration's budget of outer iterations per step, if any.
    pub iterations_per_step: Option<usize>,
    /// The plant's pushes.
    pub pushes: &'a [PushSpec],
    /// The hierarchical loop, step by step.
    pub steps: &'a [StepReport],
    /// `J_cl` of the hierarchical loop.
    pub closed_loop_cost: f64,
    /// Its torque terms and its force and position terms.
    pub torque_cost: f64,
    /// The force and position terms.
    pub object_cost: f64,
    /// `J_cl` of the centralised loop beside it (same plant, pushes and noise).
    pub centralized_closed_loop_cost: f64,
    /// `|J_cl - J_cl,centralised| / |J_cl,centralised|`.
    pub closed_loop_cost_gap: f64,
    /// The largest difference of the two loops' applied feed-forward torques (N m).
    pub max_applied_torque_difference: f64,
    /// Steps of the hierarchical loop whose solve did not converge.
    pub unconverged_steps: Vec<usize>,
    /// Steps whose solve took longer than `T`.
    pub deadline_misses: usize,
    /// The hierarchical loop's warm steps.
    pub warm_steps: WarmSteps,
    /// The centralised loop's warm steps.
    pub centralized_warm_steps: WarmSteps,
    /// The hierarchical loop's plant.
    pub plant: PlantRecord<'a>,
    /// The centralised loop, step by step.
    pub centralized_steps: &'a [StepReport],
    /// The processes of the run.
    pub processes: Vec<ProcessInfo>,
    /// Wall time of both loops (s).
    pub wall_seconds: f64,
}

impl<'a> MpcReport<'a> {
    /// The report of `hierarchical` beside `centralized`.
    pub fn new(
        scenario: &'a Scenario,
        method: String,
        transport: &'static str,
        iterations_per_step: Option<usize>,
        hierarchical: &'a ClosedLoopResult,
        centralized: &'a ClosedLoopResult,
    ) -> Self {
        let reference = centralized.closed_loop_cost;
        Self {
            scenario: &scenario.name,
            method,
            transport,
            interval: scenario.horizon.interval,
            iterations_per_step,
            pushes: &scenario.plant.pushes,
            steps: &hierarchical.steps,
            closed_loop_cost: hierarchical.closed_loop_cost,
            torque_cost: hierarchical.torque_cost,
            object_cost: hierarchical.object_cost,
            centralized_closed_loop_cost: reference,
            closed_loop_cost_gap: (hierarchical.closed_loop_cost - reference).abs()
                / reference.abs().max(f64::MIN_POSITIVE),
            max_applied_torque_difference: hierarchical.max_applied_torque_difference(centralized),
            unconverged_steps: hierarchical.unconverged_steps(),
            deadline_misses: hierarchical
                .steps
                .iter()
                .filter(|s| !s.deadline_met)
                .count(),
            warm_steps: WarmSteps::of(&hierarchical.steps),
            centralized_warm_steps: WarmSteps::of(&centralized.steps),
            plant: PlantRecord::of(hierarchical),
            centralized_steps: &centralized.steps,
            processes: Vec::new(),
            wall_seconds: 0.0,
        }
    }

    /// Whether every step converged, or stopped at the real-time iteration's budget.
    pub fn every_step_as_asked(&self) -> bool {
        self.steps.iter().all(|s| {
            s.status == SolveStatus::Converged
                || (self.iterations_per_step.is_some() && s.status == SolveStatus::MaxIterations)
        })
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a report serialises")
    }
}
