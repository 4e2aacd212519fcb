//! The plant of the closed loop (docs/model.md "Receding horizon"): the coupled discrete model itself (all arms
//! and the object stacked, one classical RK4 step per fine step `h`, docs/model.md "Discretisation"), with the
//! scenario's plant changes, which the controller's model does not know:
//!
//! - **pushes**: on the plant's fine steps `round(t_push/h) <= j < round((t_push +
//!   duration)/h)` ([`PushSpec::fine_steps`](crate::scenario::PushSpec::fine_steps),
//!   `j` counted from the loop's start) the force `d` is added to the object's force
//!   balance, `M r'' = S - mu v - M g e_y + d`, in all four RK4 stages; several add;
//! - **mass mismatch**: the plant's object mass `plant.object_mass` (gravity and the push
//!   act on it);
//! - **measurement noise**: [`Plant::measure`] adds zero-mean Gaussian noise of the given
//!   deviations to the measured `q`, `w`, `r`, `v`; the plant's own state never changes.
//!
//! It applies each arm's feed-forward torque for one control interval (`s` fine steps,
//! the servo acting on the plant's own state) and adds up the closed-loop cost
//!
//! ```text
//! J_cl = sum_{j=0}^{K s - 1} sum_i (w_u/s) |tau_i(t_j)|^2
//!      + sum_{j=1}^{K s} (w_f/s) |f_ext(t_j) - f_m(t_j)|^2 + (w_r/s) |r(t_j) - r_ref(t_j)|^2
//! ```
//!
//! with `tau_i` the motor torque applied (feed-forward plus servo) and `f_ext` the
//! springs' force on the object (a push is not part of it). Without pushes and
//! mismatch, every operation is the one the sweep does in the same order: an interval
//! of the plant ends bit for bit where a plan's prediction does, and `J_cl` along a
//! horizon is the OCP's `J`.
//!
//! **Noise** is drawn from a generator written here, so that the sequence never
//! changes with a crate's version: draw `n` of a run is output `n` (from 0) of
//! SplitMix64 (Steele, Lea and Flood 2014; Vigna's constants) seeded with
//! `plant.noise.seed`. With `C = 4 (m - 1) + 4` channels per step (per arm `q1, q2, w1,
//! w2`, then the object's `r_x, r_y, v_x, v_y`), channel `c` of step `k` is number `i =
//! k C + c` and takes draws `2i` and `2i + 1`: `u1 = ((x_2i >> 11) + 1) 2^-53` in (0, 1],
//! `u2 = (x_(2i+1) >> 11) 2^-53` in [0, 1), and the standard normal `sqrt(-2 ln u1)
//! cos(2 pi u2)` (Box and Muller). A step's noise is a function of the seed and the step
//! alone.

use crate::error::{Error, Result};
use crate::model::{reference_at, ArmModel, ObjectModel, Problem};
use crate::receding::SystemState;
use crate::scalar::v2;
use crate::scenario::{NoiseSpec, Scenario};
use crate::sweep::CostParts;
use crate::trajectory::Trajectory;

/// The plant: the true state, the closed-loop cost so far, and what it did on the fine
/// grid.
#[derive(Debug, Clone)]
pub struct Plant {
    /// The scenario's problem: arms, weights, references, grid.
    problem: Problem,
    /// The plant's object (its own mass).
    object: ObjectModel,
    /// Each push's fine steps and force.
    pushes: Vec<(std::ops::Range<usize>, [f64; 2])>,
    noise: NoiseSpec,
    /// The stacked state: per arm `(q, w)`, then the object's `(r, v)`.
    state: Vec<f64>,
    /// Fine steps taken, `j` of the current grid point.
    fine: usize,
    /// Control intervals taken, `k` of the current step.
    steps: usize,
    cost: CostParts<f64>,
    record: Trajectory,
    /// The push force at every fine step taken.
    push_record: Vec<[f64; 2]>,
    stage_points: Vec<f64>,
    stage_derivs: Vec<f64>,
    positions: Vec<[f64; 2]>,
}

impl Plant {
    /// The plant of a validated scenario, at its initial state at `t = 0`.
    ///
    /// Errors: [`Error::Scenario`] naming the field of an invalid scenario.
    pub fn new(scenario: &Scenario) -> Result<Self> {
        scenario.validate()?;
        let problem = Problem::new(scenario);
        let mut object = problem.object.clone();
        object.mass = scenario.plant.object_mass;
        let pushes = scenario
            .plant
            .pushes
            .iter()
            .map(|p| (p.fine_steps(problem.step), p.force))
            .collect();
        let state: Vec<f64> = problem
            .arms
            .iter()
            .flat_map(|a| a.initial_state())
            .chain(problem.object.initial_state())
            .collect();
        let na = problem.arm_count();
        let nx = state.len();
        let mut plant = Self {
            object,
            pushes,
            noise: scenario.plant.noise,
            state,
            fine: 0,
            steps: 0,
            cost: CostParts::default(),
            record: Trajectory {
                times: Vec::new(),
                arm_angles: vec![Vec::new(); na],
                arm_rates: vec![Vec::new(); na],
                motor_torques: vec![Vec::new(); na],
                end_effectors: vec![Vec::new(); na],
                object_positions: Vec::new(),
                object_velocities: Vec::new(),
                force_error: Vec::new(),
            },
            push_record: Vec::new(),
            stage_points: vec![0.0; 4 * nx],
            stage_derivs: vec![0.0; 4 * nx],
            positions: vec![[0.0; 2]; na],
            problem,
        };
        plant.record_point();
        Ok(plant)
    }

    /// The scenario's (nominal) problem.
    pub fn problem(&self) -> &Problem {
        &self.problem
    }

    /// Control intervals applied so far: the step `k` whose measurement is next.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Fine steps taken so far.
    pub fn fine_steps(&self) -> usize {
        self.fine
    }

    /// The plant's time `t = j h` (s).
    pub fn time(&self) -> f64 {
        self.fine as f64 * self.problem.step
    }

    /// The true state (no noise).
    pub fn state(&self) -> SystemState {
        let na = self.problem.arm_count();
        let x = &self.state;
        SystemState {
            arms: (0..na)
                .map(|a| std::array::from_fn(|r| x[4 * a + r]))
                .collect(),
            object: std::array::from_fn(|r| x[4 * na + r]),
        }
    }

    /// The measured state of the current step (docs/model.md "Receding horizon" step 1): the true state plus the
    /// step's noise (see the module docs); channels whose deviation is 0 are exact. The
    /// same step measures the same numbers however often it is asked.
    pub fn measure(&self) -> SystemState {
        let mut measured = self.state();
        let na = self.problem.arm_count();
        let channels = 4 * na + 4;
        let noise = &self.noise;
        let deviation = |r: usize| match r {
            0 | 1 => [noise.arm_angles, noise.object_position],
            _ => [noise.arm_velocities, noise.object_velocity],
        };
        let first = (self.steps as u64).wrapping_mul(channels as u64);
        let perturb = |x: &mut f64, c: usize, std: f64| {
            if std != 0.0 {
                *x += std * standard_normal(noise.seed, first.wrapping_add(c as u64));
            }
        };
        for (a, arm) in measured.arms.iter_mut().enumerate() {
            for (r, x) in arm.iter_mut().enumerate() {
                perturb(x, 4 * a + r, deviation(r)[0]);
            }
        }
        for (r, x) in measured.object.iter_mut().enumerate() {
            perturb(x, 4 * na + r, deviation(r)[1]);
        }
        measured
    }

    /// Applies one control interval (docs/model.md "Receding horizon" step 3): arm `i`'s feed-forward torque
    /// `tau_ff[i]` held for `s` fine steps, the servo acting on the plant's state.
    ///
    /// Errors: [`Error::Dimension`] for another number of arms, [`Error::NonFinite`]
    /// for a non-finite torque (naming the arm). Nothing is applied then.
    pub fn advance(&mut self, tau_ff: &[[f64; 2]]) -> Result<()> {
        let na = self.problem.arm_count();
        if tau_ff.len() != na {
            return Err(Error::Dimension {
                what: "arms of the applied torques".into(),
                expected: na,
                got: tau_ff.len(),
            });
        }
        if let Some(a) = tau_ff.iter().position(|t| !t.iter().all(|v| v.is_finite())) {
            return Err(Error::NonFinite(format!(
                "arm-{} applied torque {:?}",
                a + 1,
                tau_ff[a]
            )));
        }
        for _ in 0..self.problem.substeps {
            self.fine_step(tau_ff);
        }
        self.steps += 1;
        Ok(())
    }

    /// The closed-loop cost `J_cl` so far, split as docs/model.md "Decomposition and prices": `arms` the torque terms,
    /// `object` the force and position terms.
    pub fn cost(&self) -> CostParts<f64> {
        self.cost
    }

    /// What the plant did on its fine grid: states at `j = 0 ..` [`Self::fine_steps`],
    /// the motor torques applied at `j = 0 .. fine_steps - 1`, end effectors, the force
    /// error `f_ext - f_m` (the push not part of `f_ext`).
    pub fn trajectory(&self) -> &Trajectory {
        &self.record
    }

    /// The push force on the object at every fine step taken (zero outside pushes).
    pub fn push_forces(&self) -> &[[f64; 2]] {
        &self.push_record
    }

    /// The sum of the pushes acting on fine step `j`, if any does.
    fn push_at(&self, j: usize) -> Option<[f64; 2]> {
        self.pushes
            .iter()
            .filter(|(steps, _)| steps.contains(&j))
            .map(|(_, force)| *force)
            .reduce(v2::add)
    }

    /// End effectors of the stacked state `x` into `positions`; returns the springs'
    /// force on the object, formed as the sweep forms it.
    fn spring_force(
        arms: &[ArmModel],
        object: &ObjectModel,
        x: &[f64],
        positions: &mut [[f64; 2]],
    ) -> [f64; 2] {
        let na = arms.len();
        for (a, arm) in arms.iter().enumerate() {
            positions[a] = arm.position([x[4 * a], x[4 * a + 1]]);
        }
        let r = [x[4 * na], x[4 * na + 1]];
        // `0 - K r` is the sweep's `-(K r) + 0` (no exogenous anchor), zeros included.
        let mut s = v2::sub([0.0, 0.0], v2::mat(&object.total_stiffness, r));
        for (arm, p) in arms.iter().zip(positions.iter()) {
            s = v2::add(s, v2::mat(&arm.stiffness, *p));
        }
        s
    }

    /// One fine step: classical RK4 of the stacked system, each stage with its own
    /// spring force and the push of this step (docs/model.md "Discretisation", "Receding horizon"), then the cost terms.
    fn fine_step(&mut self, tau_ff: &[[f64; 2]]) {
        let arms = &self.problem.arms;
        let na = arms.len();
        let nx = self.state.len();
        let h = self.problem.step;
        let coeff = [0.0, 0.5 * h, 0.5 * h, h];
        let push = self.push_at(self.fine);
        // Torque terms at the grid point the step starts from.
        for (a, arm) in arms.iter().enumerate() {
            let x: [f64; 4] = std::array::from_fn(|r| self.state[4 * a + r]);
            let t = arm.motor_torque(&x, tau_ff[a]);
            self.cost.arms += v2::dot(t, t) * self.problem.torque_weight;
            self.record.motor_torques[a].push(t);
        }
        for c in 0..4 {
            let base = c * nx;
            for r in 0..nx {
                let x = self.state[r];
                self.stage_points[base + r] = if c == 0 {
                    x
                } else {
                    x + self.stage_derivs[base - nx + r] * coeff[c]
                };
            }
            let xs = &self.stage_points[base..base + nx];
            let s = Self::spring_force(arms, &self.object, xs, &mut self.positions);
            let r = [xs[4 * na], xs[4 * na + 1]];
            for (a, arm) in arms.iter().enumerate() {
                let xa: [f64; 4] = std::array::from_fn(|i| xs[4 * a + i]);
                let d = arm.derivative(&xa, tau_ff[a], r);
                self.stage_derivs[base + 4 * a..base + 4 * a + 4].copy_from_slice(&d);
            }
            let xo: [f64; 4] = std::array::from_fn(|i| xs[4 * na + i]);
            let force = push.map_or(s, |d| v2::add(s, d));
            let d = self.object.derivative(&xo, force);
            self.stage_derivs[base + 4 * na..base + 4 * na + 4].copy_from_slice(&d);
        }
        for r in 0..nx {
            let kd = |c: usize| self.stage_derivs[c * nx + r];
            let inc = (kd(0) + kd(1) * 2.0 + kd(2) * 2.0 + kd(3)) * (h / 6.0);
            self.state[r] += inc;
        }
        self.push_record.push(push.unwrap_or_default());
        self.fine += 1;
        let (e, er) = self.record_point();
        self.cost.object += v2::dot(e, e) * self.problem.force_weight
            + v2::dot(er, er) * self.problem.position_weight;
    }

    /// Records the current grid point; returns its force error `f_ext - f_m` and
    /// position error `r - r_ref`.
    fn record_point(&mut self) -> ([f64; 2], [f64; 2]) {
        let arms = &self.problem.arms;
        let na = arms.len();
        let x = &self.state;
        let s = Self::spring_force(arms, &self.object, x, &mut self.positions);
        let t = self.fine as f64 * self.problem.step;
        let cost = &self.problem.scenario.cost;
        let e = v2::sub(s, reference_at(&cost.force_reference, t));
        let r = [x[4 * na], x[4 * na + 1]];
        let er = v2::sub(r, reference_at(&cost.position_reference, t));
        let record = &mut self.record;
        record.times.push(t);
        for a in 0..na {
            record.arm_angles[a].push([x[4 * a], x[4 * a + 1]]);
            record.arm_rates[a].push([x[4 * a + 2], x[4 * a + 3]]);
            record.end_effectors[a].push(self.positions[a]);
        }
        record.object_positions.push(r);
        record
            .object_velocities
            .push([x[4 * na + 2], x[4 * na + 3]]);
        record.force_error.push(e);
        (e, er)
    }
}

/// Output `n` (from 0) of SplitMix64 seeded with `seed`.
fn splitmix64(seed: u64, n: u64) -> u64 {
    let mut z = seed.wrapping_add(n.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The standard normal of noise channel `channel` (counted over the whole run: `k C +
/// c`): Box–Muller on draws `2 channel` and `2 channel + 1` (see the module docs).
fn standard_normal(seed: u64, channel: u64) -> f64 {
    const UNIT: f64 = 1.0 / (1u64 << 53) as f64;
    let n = channel.wrapping_mul(2);
    let u1 = ((splitmix64(seed, n) >> 11) + 1) as f64 * UNIT;
    let u2 = (splitmix64(seed, n.wrapping_add(1)) >> 11) as f64 * UNIT;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64's first outputs for seed 0 (the reference implementation's).
    #[test]
    fn splitmix64_matches_its_reference_outputs() {
        assert_eq!(splitmix64(0, 0), 0xE220_A839_7B1D_CDAF);
        assert_eq!(splitmix64(0, 1), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(splitmix64(0, 2), 0x06C4_5D18_8009_454F);
    }

    /// Mean, variance and a tail of many draws: a standard normal, not a constant.
    #[test]
    fn standard_normal_has_unit_variance() {
        let n = 200_000u64;
        let draws: Vec<f64> = (0..n).map(|c| standard_normal(7, c)).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let tail = draws.iter().filter(|x| x.abs() > 1.96).count() as f64 / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
        assert!((tail - 0.05).abs() < 0.004, "P(|z| > 1.96) = {tail}");
        assert!(draws.iter().all(|x| x.is_finite()));
    }
}
