//! The consistent start of docs/model.md "Coordination": the interactions and prices of the coupled model at
//! the initial torques, computed by the subsystems' own exchanges or by one coupled
//! sweep in the coordinator; and the scaling of `w` that the methods measure it with.

use subsystem_node::local::LocalKind;
use subsystem_node::model::Problem;
use subsystem_node::ocp::Ocp;
use subsystem_node::sweep::Cluster;

use super::layout::Layout;
use super::linalg::sq;
use super::record::CoordinationStatus;
use super::rounds::Rounds;
use crate::error::Result;

/// Start exchanges give up after this many rounds.
pub(crate) const MAX_START_ROUNDS: usize = 400;

/// The start's predictions, from a coupled sweep at `torques` or, without, from the
/// subsystems' exchanges at the initial guess; or how the run ended before its first
/// iteration: the exchanges did not settle, or (a non-finite answer) diverged.
pub(crate) fn predictions(
    problem: &Problem,
    rounds: &mut Rounds<'_>,
    z0: &[f64],
    torques: Option<&[f64]>,
) -> Result<std::result::Result<Vec<f64>, (CoordinationStatus, String)>> {
    let layout = rounds.layout().clone();
    Ok(match torques {
        Some(torques) => Ok(coupled(problem, &layout, torques)?),
        None => match by_exchanges(rounds, z0) {
            Ok(Some(w)) => Ok(w),
            Ok(None) => Err((
                CoordinationStatus::StartUnsettled,
                format!("the start exchanges did not settle in {MAX_START_ROUNDS} rounds"),
            )),
            Err(e) => Err((
                CoordinationStatus::Diverged,
                format!("during the start exchanges: {}", e.into_divergence()?),
            )),
        },
    })
}

/// Every subsystem at rest at its initial position, prices zero: the horizon's initial
/// angles (in a closed-loop step the measured ones, not the servo's set point `q0`; in
/// an open-loop run the two are the same numbers).
pub(crate) fn at_rest(problem: &Problem, layout: &Layout) -> Vec<f64> {
    let mut z0 = vec![0.0; layout.len()];
    for a in 0..layout.arms {
        let arm = &problem.arms[a];
        let p0 = arm.position([arm.initial[0], arm.initial[1]]);
        for c in z0[layout.z(a)].chunks_exact_mut(2) {
            c.copy_from_slice(&p0);
        }
    }
    if layout.kind == LocalKind::PriceOnly {
        for c in z0[layout.r()].chunks_exact_mut(2) {
            c.copy_from_slice(&problem.object.r0);
        }
    }
    z0
}

/// The start computed by the subsystems: with every subsystem at its initial torque
/// guess, exchange predictions with the torques held ([`Rounds::simulate`]) and feed
/// each round's reports back as the next predictions until they stop changing. The
/// simulation is causal and the price recursion anti-causal, so the iteration settles
/// sample by sample; starting from every subsystem at rest at its initial position
/// (`z0`) with zero prices, it ends at the coupled model's interactions and prices at
/// the guess. `None` when they did not settle in [`MAX_START_ROUNDS`].
fn by_exchanges(rounds: &mut Rounds<'_>, z0: &[f64]) -> Result<Option<Vec<f64>>> {
    let layout = rounds.layout().clone();
    let ranges: Vec<_> = layout
        .position_ranges()
        .into_iter()
        .chain(layout.price_ranges())
        .collect();
    let mut w = z0.to_vec();
    let mut f = vec![0.0; layout.len()];
    for _ in 0..MAX_START_ROUNDS {
        let responses = rounds.simulate(&w)?;
        layout.response_vector(&responses, &mut f);
        let settled = ranges.iter().all(|r| {
            let size = f[r.clone()].iter().fold(0.0f64, |m, v| m.max(v.abs()));
            f[r.clone()]
                .iter()
                .zip(&w[r.clone()])
                .all(|(a, b)| (a - b).abs() <= 1e-14 * size.max(1e-300))
        });
        std::mem::swap(&mut w, &mut f);
        if settled {
            return Ok(Some(w));
        }
    }
    Ok(None)
}

/// The start computed by the coordinator: the coupled model's interactions and prices at
/// `torques` (per arm `2N`, concatenated), from one coupled sweep.
pub(crate) fn coupled(problem: &Problem, layout: &Layout, torques: &[f64]) -> Result<Vec<f64>> {
    let mut coupled = Ocp::new(problem, Cluster::coupled(problem));
    coupled.check(torques)?;
    coupled.gradient(torques);
    let mut w = vec![0.0; layout.len()];
    let sw = coupled.sweep();
    for a in 0..layout.arms {
        w[layout.z(a)].copy_from_slice(sw.arm_positions(a));
        if layout.prices {
            for (d, s) in w[layout.beta(a)].iter_mut().zip(sw.input_sensitivity(a)) {
                *d = -s;
            }
        }
    }
    if layout.kind == LocalKind::PriceOnly {
        w[layout.r()].copy_from_slice(sw.object_positions());
        if layout.prices {
            for (d, s) in w[layout.sigma()].iter_mut().zip(sw.anchor_sensitivity()) {
                *d = -s;
            }
        }
    }
    Ok(w)
}

/// The scaling `S` that weighs positions and prices by their typical size at the start
/// `w` (positions by their distance from rest `z0`), so that Anderson's least squares
/// and the methods' error norms `|S e|` compare them in like units.
pub(crate) fn scale(layout: &Layout, w: &[f64], z0: &[f64]) -> Vec<f64> {
    let position_ranges = layout.position_ranges();
    let price_ranges = layout.price_ranges();
    let rms = |ranges: &[std::ops::Range<usize>], v: &[f64]| -> f64 {
        let (s, n) = ranges.iter().fold((0.0, 0usize), |(s, n), r| {
            (s + sq(&v[r.clone()]), n + r.len())
        });
        if n == 0 {
            1.0
        } else {
            (s / n as f64).sqrt().max(1e-12)
        }
    };
    let mut scale = vec![1.0; layout.len()];
    let dz: Vec<f64> = w.iter().zip(z0).map(|(a, b)| a - b).collect();
    let zs = rms(&position_ranges, &dz).max(1e-6);
    let bs = rms(&price_ranges, w).max(1e-9);
    for r in &position_ranges {
        scale[r.clone()].iter_mut().for_each(|s| *s = 1.0 / zs);
    }
    for r in &price_ranges {
        scale[r.clone()].iter_mut().for_each(|s| *s = 1.0 / bs);
    }
    scale
}

#[cfg(test)]
mod tests {
    use subsystem_node::receding::SystemState;
    use subsystem_node::scenario::builtin;

    use super::*;

    /// Rest is where the horizon starts: the measured angles of a closed-loop step (not
    /// the servo's set point), the scenario's own in an open-loop run.
    #[test]
    fn rest_is_the_horizon_s_initial_position() {
        let scenario = builtin("dual-arm").unwrap();
        let open = Problem::new(&scenario);
        let layout = Layout::new(&open, LocalKind::ObjectAware, true);
        let z = at_rest(&open, &layout);
        assert_eq!(z[layout.z(0)][..2], open.arms[0].position(open.arms[0].q0));
        let mut measured = SystemState::initial(&open);
        measured.arms[0][0] += 0.1;
        let step = Problem::at_step(&scenario, 3, &measured).unwrap();
        let z = at_rest(&step, &layout);
        let moved = step.arms[0].position([measured.arms[0][0], measured.arms[0][1]]);
        assert_ne!(moved, step.arms[0].position(step.arms[0].q0));
        for sample in z[layout.z(0)].chunks_exact(2) {
            assert_eq!(sample, moved);
        }
    }
}
