//! `mpc.json`: a closed loop (docs/model.md "Receding horizon") and the centralised loop
//! beside it on the same plant.

use coordinator::closed_loop::{max_torque_difference, ClosedLoopResult, StepReport};
use coordinator::paced::{PacedResult, PlanRecord};
use coordinator::report::ProcessInfo;
use serde::Serialize;
use subsystem_node::receding::AppliedPlan;
use subsystem_node::scenario::{PushSpec, Scenario};
use subsystem_node::solver::SolveStatus;
use subsystem_node::trajectory::Trajectory;

/// One step of a loop as `mpc.json` and `mpc.csv` show it. In a paced loop a step whose
/// measurement the controller never planned (it was busy, and planned a newer one) has
/// no solve: its solve's fields are `null`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepRow {
    /// The step `k`.
    pub k: usize,
    /// Its time `t_k = k T` (s).
    pub t: f64,
    /// Outer iterations of the step's solve.
    pub iterations: Option<usize>,
    /// Rounds with the subsystems.
    pub rounds: Option<usize>,
    /// Wall time of the solve (s).
    pub solve_seconds: Option<f64>,
    /// How the solve ended.
    pub status: Option<SolveStatus>,
    /// The step's OCP cost `J_k` at its plan.
    pub step_cost: Option<f64>,
    /// The relative gap of `J_k` to a centralised solve from the same measured state.
    pub gap_to_centralized: Option<f64>,
    /// Lockstep: the solve took at most `T`; paced: the step's plan arrived by its
    /// deadline.
    pub deadline_met: bool,
    /// Per arm, the feed-forward torque the plant applied.
    pub applied_torques: Vec<[f64; 2]>,
    /// Paced: which plan's interval the plant applied (or the guess).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub applied_plan: Option<AppliedPlan>,
}

impl StepRow {
    fn lockstep(s: &StepReport) -> Self {
        Self {
            k: s.k,
            t: s.t,
            iterations: Some(s.iterations),
            rounds: Some(s.rounds),
            solve_seconds: Some(s.solve_seconds),
            status: Some(s.status),
            step_cost: Some(s.step_cost),
            gap_to_centralized: s.gap_to_centralized,
            deadline_met: s.deadline_met,
            applied_torques: s.applied_torques.clone(),
            applied_plan: None,
        }
    }
}

/// A loop's outcome, lockstep or paced, in the form the outputs draw.
#[derive(Debug)]
pub struct LoopRun<'a> {
    /// Every step.
    pub rows: Vec<StepRow>,
    /// `J_cl`, its torque terms, its force and position terms.
    pub cost: [f64; 3],
    /// The plant on its fine grid.
    pub trajectory: &'a Trajectory,
    /// The pushes' force at every fine step.
    pub push_forces: &'a [[f64; 2]],
    /// A paced loop's period and plans.
    pub paced: Option<(f64, &'a [PlanRecord])>,
}

impl<'a> LoopRun<'a> {
    /// A lockstep loop.
    pub fn lockstep(r: &'a ClosedLoopResult) -> Self {
        Self {
            rows: r.steps.iter().map(StepRow::lockstep).collect(),
            cost: [r.closed_loop_cost, r.torque_cost, r.object_cost],
            trajectory: &r.trajectory,
            push_forces: &r.push_forces,
            paced: None,
        }
    }

    /// A paced loop: each step with its own plan's solve, where the controller made one.
    pub fn paced(r: &'a PacedResult) -> Self {
        let rows = r
            .steps
            .iter()
            .map(|s| {
                let own = r.plans.iter().find(|p| p.step == s.k);
                StepRow {
                    k: s.k,
                    t: s.t,
                    iterations: own.map(|p| p.iterations),
                    rounds: own.map(|p| p.rounds),
                    solve_seconds: own.map(|p| p.solve_seconds),
                    status: own.map(|p| p.status),
                    step_cost: own.map(|p| p.step_cost),
                    gap_to_centralized: None,
                    deadline_met: !s.missed,
                    applied_torques: s.applied_torques.clone(),
                    applied_plan: Some(s.applied_plan),
                }
            })
            .collect();
        Self {
            rows,
            cost: [r.closed_loop_cost, r.torque_cost, r.object_cost],
            trajectory: &r.trajectory,
            push_forces: &r.push_forces,
            paced: Some((r.period, &r.plans)),
        }
    }

    /// The largest difference of two loops' applied feed-forward torques (N m).
    pub fn max_applied_torque_difference(&self, other: &Self) -> f64 {
        max_torque_difference(
            self.rows.iter().map(|s| s.applied_torques.as_slice()),
            other.rows.iter().map(|s| s.applied_torques.as_slice()),
        )
    }

    /// Steps whose solve ran and did not converge.
    pub fn unconverged_steps(&self) -> Vec<usize> {
        self.rows
            .iter()
            .filter(|s| s.status.is_some_and(|s| s != SolveStatus::Converged))
            .map(|s| s.k)
            .collect()
    }
}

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
    fn of(r: &LoopRun<'a>) -> Self {
        let t: &'a Trajectory = r.trajectory;
        Self {
            times: &t.times,
            arm_angles: &t.arm_angles,
            arm_rates: &t.arm_rates,
            motor_torques: &t.motor_torques,
            object_positions: &t.object_positions,
            object_velocities: &t.object_velocities,
            force_error: &t.force_error,
            push_forces: r.push_forces,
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
    /// The warm steps of `rows` that were solved.
    pub fn of(rows: &[StepRow]) -> Self {
        let warm: Vec<(f64, usize)> = rows
            .iter()
            .filter(|s| s.k >= 1)
            .filter_map(|s| Some((s.solve_seconds?, s.iterations?)))
            .collect();
        Self {
            solve_seconds: Spread::of(warm.iter().map(|w| w.0)),
            mean_iterations: (!warm.is_empty())
                .then(|| warm.iter().map(|w| w.1).sum::<usize>() as f64 / warm.len() as f64),
            max_iterations: warm.iter().map(|w| w.1).max(),
        }
    }
}

/// A paced loop's figures in `mpc.json`.
#[derive(Debug, Serialize)]
pub struct Realtime<'a> {
    /// The pacing period (s): `T`, or what `--pace-period` forced.
    pub period: f64,
    /// Every plan that arrived while the loop ran.
    pub plans: &'a [PlanRecord],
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
    pub steps: &'a [StepRow],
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
    /// Lockstep: steps whose solve took longer than `T`; paced: steps whose plan missed
    /// its deadline (the plant applied an older plan's interval or the guess).
    pub deadline_misses: usize,
    /// The hierarchical loop's warm steps.
    pub warm_steps: WarmSteps,
    /// The centralised loop's warm steps.
    pub centralized_warm_steps: WarmSteps,
    /// The hierarchical loop's plant.
    pub plant: PlantRecord<'a>,
    /// The centralised loop, step by step.
    pub centralized_steps: &'a [StepRow],
    /// Paced by the wall clock (`--realtime`): the period and the plans.
    pub realtime: Option<Realtime<'a>>,
    /// The processes of the run.
    pub processes: Vec<ProcessInfo>,
    /// Why the hierarchical loop stopped before its last step (naming the step and the
    /// process), if it did: the steps are those before it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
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
        hierarchical: &'a LoopRun<'a>,
        centralized: &'a LoopRun<'a>,
    ) -> Self {
        let [cost, torque_cost, object_cost] = hierarchical.cost;
        let reference = centralized.cost[0];
        Self {
            scenario: &scenario.name,
            method,
            transport,
            interval: scenario.horizon.interval,
            iterations_per_step,
            pushes: &scenario.plant.pushes,
            steps: &hierarchical.rows,
            closed_loop_cost: cost,
            torque_cost,
            object_cost,
            centralized_closed_loop_cost: reference,
            closed_loop_cost_gap: (cost - reference).abs() / reference.abs().max(f64::MIN_POSITIVE),
            max_applied_torque_difference: hierarchical.max_applied_torque_difference(centralized),
            unconverged_steps: hierarchical.unconverged_steps(),
            deadline_misses: hierarchical.rows.iter().filter(|s| !s.deadline_met).count(),
            warm_steps: WarmSteps::of(&hierarchical.rows),
            centralized_warm_steps: WarmSteps::of(&centralized.rows),
            plant: PlantRecord::of(hierarchical),
            centralized_steps: &centralized.rows,
            realtime: hierarchical
                .paced
                .map(|(period, plans)| Realtime { period, plans }),
            processes: Vec::new(),
            error: None,
            wall_seconds: 0.0,
        }
    }

    /// Whether every solve converged, or stopped at the real-time iteration's budget.
    pub fn every_step_as_asked(&self) -> bool {
        self.steps.iter().filter_map(|s| s.status).all(|s| {
            s == SolveStatus::Converged
                || (self.iterations_per_step.is_some() && s == SolveStatus::MaxIterations)
        })
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a report serialises")
    }
}
