//! Trajectories of the coupled model (docs/model.md "Discretisation") for given feed-forward
//! torques: what results report and plots show.

use serde::{Deserialize, Serialize};

use crate::model::Problem;
use crate::sweep::{Cluster, CostParts, Inputs, Sweep};

/// Grid trajectories of the coupled model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// Grid times `t_j = j h`, `j = 0 .. Nf`.
    pub times: Vec<f64>,
    /// Per arm, `[q1, q2]` at every grid point `j = 0 .. Nf`.
    pub arm_angles: Vec<Vec<[f64; 2]>>,
    /// Per arm, `[w1, w2]` at every grid point.
    pub arm_rates: Vec<Vec<[f64; 2]>>,
    /// Per arm, motor torque (feed-forward plus servo) at grid points `j = 0 .. Nf-1`.
    pub motor_torques: Vec<Vec<[f64; 2]>>,
    /// Per arm, end effector at every grid point.
    pub end_effectors: Vec<Vec<[f64; 2]>>,
    /// Object position at every grid point.
    pub object_positions: Vec<[f64; 2]>,
    /// Object velocity at every grid point.
    pub object_velocities: Vec<[f64; 2]>,
    /// Force error `f_ext - f_m` at every grid point.
    pub force_error: Vec<[f64; 2]>,
}

/// Simulates the coupled model under `tau_ff` (per arm `2N`, concatenated) and returns
/// its cost split and trajectories.
pub fn coupled_trajectory(
    problem: &Problem,
    tau_ff: &[f64],
) -> crate::Result<(CostParts<f64>, Trajectory)> {
    let mut sweep = Sweep::<f64>::new(problem, Cluster::coupled(problem));
    let inputs: Inputs<'_, f64> = Inputs {
        tau_ff,
        exo_position: &[],
        exo_force: &[],
        arm_price: &[],
        object_price: &[],
    };
    sweep.check(&inputs)?;
    if tau_ff.iter().any(|v| !v.is_finite()) {
        return Err(crate::Error::NonFinite("tau_ff".into()));
    }
    let cost = sweep.forward(&inputs);
    let na = problem.arm_count();
    let nf = problem.fine_steps();
    let nx = sweep.state_dim();
    let x = sweep.states();
    let grid = |j: usize, r: usize| x[j * nx + r];
    let pair = |j: usize, r: usize| [grid(j, r), grid(j, r + 1)];
    let spring = sweep.spring_force();
    let traj = Trajectory {
        times: (0..=nf).map(|j| j as f64 * problem.step).collect(),
        arm_angles: (0..na)
            .map(|a| (0..=nf).map(|j| pair(j, 4 * a)).collect())
            .collect(),
        arm_rates: (0..na)
            .map(|a| (0..=nf).map(|j| pair(j, 4 * a + 2)).collect())
            .collect(),
        motor_torques: (0..na)
            .map(|a| (0..nf).map(|j| sweep.motor_torque(&inputs, a, j)).collect())
            .collect(),
        end_effectors: (0..na)
            .map(|a| {
                let p = sweep.arm_positions(a);
                (0..=nf).map(|j| [p[8 * j], p[8 * j + 1]]).collect()
            })
            .collect(),
        object_positions: (0..=nf).map(|j| pair(j, 4 * na)).collect(),
        object_velocities: (0..=nf).map(|j| pair(j, 4 * na + 2)).collect(),
        force_error: (0..=nf)
            .map(|j| {
                let f = problem.force_reference[j];
                [spring[8 * j] - f[0], spring[8 * j + 1] - f[1]]
            })
            .collect(),
    };
    Ok((cost, traj))
}
