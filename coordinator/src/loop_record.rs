//! The records of a closed loop run as processes (docs/processes.md "The plant"): what
//! the plant process writes (`plant.json`: the true trajectory and `J_cl`, which only the
//! plant knows) and what the coordinator writes (`loop.json`: every step's solve), and
//! their union, the [`ClosedLoopResult`] an in-process loop returns.

use serde::{Deserialize, Serialize};
use subsystem_node::plant::Plant;
use subsystem_node::receding::{PlanArrival, SystemState};
use subsystem_node::trajectory::Trajectory;

use crate::closed_loop::{ClosedLoopResult, StepReport};
use crate::paced::{PacedResult, PacedStep, PlanRecord};
use crate::report::ProcessInfo;

/// What the plant process records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantRecord {
    /// Control intervals applied.
    pub steps_applied: usize,
    /// `J_cl` so far.
    pub closed_loop_cost: f64,
    /// Its torque terms.
    pub torque_cost: f64,
    /// Its force and position terms.
    pub object_cost: f64,
    /// The plant on its fine grid.
    pub trajectory: Trajectory,
    /// The pushes' force on the object at every fine step.
    pub push_forces: Vec<[f64; 2]>,
    /// Per step, per arm, the feed-forward torque applied.
    pub applied_torques: Vec<Vec<[f64; 2]>>,
    /// Why the plant stopped, if not at the coordinator's word after the last step.
    pub error: Option<String>,
    /// Paced by the wall clock: every step's choice and every plan's arrival.
    #[serde(default)]
    pub paced: Option<PacedPlantRecord>,
}

/// What a plant paced by the wall clock records beside its trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PacedPlantRecord {
    /// The pacing period (s).
    pub period: f64,
    /// Every step: the plan applied (or the guess), whether the step's own plan missed
    /// its deadline, the torques applied.
    pub steps: Vec<PacedStep>,
    /// Every whole plan (all arms') that arrived while the loop ran.
    pub arrivals: Vec<PlanArrival>,
}

impl PlantRecord {
    /// The record a plant of `scenario` makes when it applies `applied` (per step, per
    /// arm): what a plant process that died before writing its own record had done (the
    /// plant is deterministic: the same pushes, the same seeded noise).
    pub fn replay(
        scenario: &subsystem_node::scenario::Scenario,
        applied: &[Vec<[f64; 2]>],
        error: Option<String>,
    ) -> crate::Result<Self> {
        let mut plant = Plant::new(scenario)?;
        for tau in applied {
            plant.advance(tau)?;
        }
        Ok(Self::of(&plant, applied.to_vec(), error))
    }

    /// The record of `plant` after the steps `applied`.
    pub fn of(plant: &Plant, applied: Vec<Vec<[f64; 2]>>, error: Option<String>) -> Self {
        let cost = plant.cost();
        Self {
            steps_applied: applied.len(),
            closed_loop_cost: cost.total(),
            torque_cost: cost.arms,
            object_cost: cost.object,
            trajectory: plant.trajectory().clone(),
            push_forces: plant.push_forces().to_vec(),
            applied_torques: applied,
            error,
            paced: None,
        }
    }
}

/// What the coordinator of a loop over processes records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopRecord {
    /// The controller's name.
    pub controller: String,
    /// Every step that ran to its end.
    pub steps: Vec<StepReport>,
    /// The error that stopped the loop, naming the step and the party.
    pub error: Option<String>,
    /// The coordinator and the nodes.
    pub processes: Vec<ProcessInfo>,
    /// Paced by the wall clock: every plan the coordinator committed, with its arrival
    /// on the coordinator's clock (s from its first measurement; the plant's clock
    /// replaces it in [`LoopRecord::paced_with_plant`]).
    #[serde(default)]
    pub plans: Vec<PlanRecord>,
}

impl LoopRecord {
    /// The loop's result: the coordinator's steps, the plant's trajectory and cost. The
    /// applied torques are the plant's (what it did apply), step by step.
    pub fn with_plant(&self, plant: &PlantRecord) -> ClosedLoopResult {
        let mut steps = self.steps.clone();
        steps.truncate(plant.steps_applied);
        for (s, applied) in steps.iter_mut().zip(&plant.applied_torques) {
            s.applied_torques.clone_from(applied);
        }
        ClosedLoopResult {
            controller: self.controller.clone(),
            steps,
            closed_loop_cost: plant.closed_loop_cost,
            torque_cost: plant.torque_cost,
            object_cost: plant.object_cost,
            trajectory: plant.trajectory.clone(),
            push_forces: plant.push_forces.clone(),
        }
    }

    /// A paced loop's result: the plant's steps, trajectory and cost, the coordinator's
    /// plans that arrived while the loop ran, at the plant's arrival times. `None`
    /// unless the plant was paced.
    pub fn paced_with_plant(&self, plant: &PlantRecord) -> Option<PacedResult> {
        let paced = plant.paced.as_ref()?;
        let plans = self
            .plans
            .iter()
            .filter_map(|p| {
                let arrival = paced.arrivals.iter().find(|a| a.step == p.step)?;
                Some(PlanRecord {
                    arrival_seconds: arrival.arrival,
                    ..p.clone()
                })
            })
            .collect();
        Some(PacedResult {
            controller: self.controller.clone(),
            period: paced.period,
            misses: paced.steps.iter().filter(|s| s.missed).count(),
            steps: paced.steps.clone(),
            plans,
            closed_loop_cost: plant.closed_loop_cost,
            torque_cost: plant.torque_cost,
            object_cost: plant.object_cost,
            trajectory: plant.trajectory.clone(),
            push_forces: plant.push_forces.clone(),
        })
    }
}

/// The measured state as the plant reports it whole: per arm `(q1, q2, w1, w2)`, then the
/// object's `(r_x, r_y, v_x, v_y)`.
pub fn pack_state(state: &SystemState) -> Vec<f64> {
    state
        .arms
        .iter()
        .flatten()
        .chain(state.object.iter())
        .copied()
        .collect()
}

/// The inverse of [`pack_state`] for `arms` arms; `None` for another length.
pub fn unpack_state(packed: &[f64], arms: usize) -> Option<SystemState> {
    if packed.len() != 4 * arms + 4 {
        return None;
    }
    let four = |k: usize| -> [f64; 4] { [packed[k], packed[k + 1], packed[k + 2], packed[k + 3]] };
    Some(SystemState {
        arms: (0..arms).map(|a| four(4 * a)).collect(),
        object: four(4 * arms),
    })
}

/// What subsystem `arm` (0-based; `None`: the object) receives of `state` from the plant
/// (see `protocol::plant::measurement_len`): an arm its own four then the object's four.
pub fn measurement_of(state: &SystemState, arm: Option<usize>) -> Vec<f64> {
    match arm {
        Some(a) => state.arms[a]
            .iter()
            .chain(state.object.iter())
            .copied()
            .collect(),
        None => state.object.to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_round_trips_and_refuses_another_length() {
        let state = SystemState {
            arms: vec![[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]],
            object: [9.0, 10.0, 11.0, 12.0],
        };
        let packed = pack_state(&state);
        assert_eq!(packed.len(), 12);
        assert_eq!(unpack_state(&packed, 2), Some(state.clone()));
        assert_eq!(unpack_state(&packed, 3), None);
        assert_eq!(
            measurement_of(&state, Some(1)),
            vec![5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0]
        );
        assert_eq!(measurement_of(&state, None), vec![9.0, 10.0, 11.0, 12.0]);
    }
}
