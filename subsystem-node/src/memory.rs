//! How much memory the numerical core's workspaces take, estimated from a scenario's
//! sizes before anything is allocated: what the binaries compare with the machine's
//! available memory before a run starts (the comparison itself is theirs; this module
//! only counts).
//!
//! The count follows the workspaces of [`crate::ocp::Ocp`] and [`crate::solver`]: a
//! cluster's sweep on `f64`, on the Hessian's dual numbers (`Dual<10>`) and on the
//! tangents' (`Dual<1>`), each `(Nf + 1) nx + 8 Nf nx` state and stage numbers plus
//! per-sample positions, trigonometric values and sensitivities (`Nf = N s` fine steps,
//! `4 Nf + 1` samples); the dense `n x n` Hessians with their factors and
//! eigen-decompositions (`n` decisions, `2N` per arm); and an arm's recorded output
//! Jacobians, two dense `2 samples x n` matrices. Each part is counted once at its
//! largest, so the sum is an upper bound of what one solve holds at a time; the
//! calibration against measured peak resident memory is in `tests/tests/resources.rs`.

use crate::local::{LocalKind, Subsystem};
use crate::ocp::HESSIAN_LANES;
use crate::scalar::Dual;
use crate::scenario::Scenario;
use crate::solver::DENSE_LIMIT;

/// One named part of an estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// What it is, for a message (`arm-1: 5 dense 20 x 20 matrices (...)`).
    pub what: String,
    /// The scenario fields its size grows with, for a message.
    pub fields: &'static str,
    /// Bytes (a float: the sizes of impossible scenarios overflow any integer).
    pub bytes: f64,
}

/// An estimate: named parts whose sum is an upper bound of what they hold at once.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Estimate {
    /// The parts, in no particular order.
    pub parts: Vec<Part>,
}

impl Estimate {
    /// Adds a part (parts of zero bytes are left out).
    pub fn add(&mut self, what: impl Into<String>, fields: &'static str, bytes: f64) {
        if bytes > 0.0 {
            self.parts.push(Part {
                what: what.into(),
                fields,
                bytes,
            });
        }
    }

    /// Adds every part of `other`.
    pub fn extend(&mut self, other: Estimate) {
        self.parts.extend(other.parts);
    }

    /// The sum of the parts (bytes).
    pub fn total(&self) -> f64 {
        self.parts.iter().map(|p| p.bytes).sum()
    }

    /// The largest part.
    pub fn largest(&self) -> Option<&Part> {
        self.parts.iter().max_by(|a, b| a.bytes.total_cmp(&b.bytes))
    }
}

/// The sizes an estimate depends on, read from a scenario without building anything.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sizes {
    /// Control intervals `N` (`horizon.intervals`).
    pub intervals: usize,
    /// RK4 substeps `s` per interval (`horizon.substeps`).
    pub substeps: usize,
    /// Arms `m - 1`.
    pub arms: usize,
}

impl Sizes {
    /// The sizes of `scenario`.
    pub fn of(scenario: &Scenario) -> Self {
        Self {
            intervals: scenario.horizon.intervals,
            substeps: scenario.horizon.substeps,
            arms: scenario.arms.len(),
        }
    }

    /// Fine steps `Nf = N s`.
    pub fn fine_steps(&self) -> f64 {
        self.intervals as f64 * self.substeps as f64
    }

    /// Samples `4 Nf + 1` (stage points of every fine step and the last grid point).
    pub fn samples(&self) -> f64 {
        4.0 * self.fine_steps() + 1.0
    }

    /// Numbers in one sequence of a message or a prediction: `2 samples`.
    pub fn sequence(&self) -> f64 {
        2.0 * self.samples()
    }
}

const F64: f64 = std::mem::size_of::<f64>() as f64;
const HESSIAN_DUAL: f64 = std::mem::size_of::<Dual<HESSIAN_LANES>>() as f64;
const TANGENT_DUAL: f64 = std::mem::size_of::<Dual<1>>() as f64;

/// The shape of a cluster (see [`crate::sweep::Cluster`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClusterShape {
    /// Arms in the cluster.
    pub arms: usize,
    /// Whether the object is in it.
    pub object: bool,
}

impl ClusterShape {
    /// Scalars of one [`crate::sweep::Sweep`] of this cluster.
    fn sweep_scalars(self, sizes: &Sizes) -> f64 {
        let na = self.arms as f64;
        let nx = 4.0 * na + if self.object { 4.0 } else { 0.0 };
        let subsystems = na + if self.object { 1.0 } else { 0.0 };
        let nf = sizes.fine_steps();
        let samples = sizes.samples();
        // Grid states, stage points and stage derivatives.
        let states = (nf + 1.0) * nx + 8.0 * nf * nx;
        // Positions, spring force, trigonometric values (6 per arm), sensitivities.
        let per_sample = 2.0 * subsystems + 2.0 + 6.0 * na + 2.0 * na + 2.0;
        states + per_sample * samples + 2.0 * na * sizes.intervals as f64 + 6.0 * nx
    }

    /// Decisions: `2N` per arm.
    pub fn decisions(self, sizes: &Sizes) -> f64 {
        2.0 * self.arms as f64 * sizes.intervals as f64
    }
}

/// The scenario fields a cluster's sweeps grow with.
const GRID: &str = "horizon.intervals * horizon.substeps";
/// ... and the centralised one's, over every arm.
const COUPLED_GRID: &str = "horizon.intervals * horizon.substeps * the number of arms";

/// What a cluster's workspaces hold at most: its [`crate::ocp::Ocp`] (three sweeps and
/// their inputs), `dense` dense `n x n` matrices where the solve or the tangents form
/// Hessians, and an arm's recorded output Jacobians.
struct ClusterParts<'a> {
    who: &'a str,
    shape: ClusterShape,
    dense: f64,
    dense_fields: &'static str,
    arm_jacobian: bool,
}

impl ClusterParts<'_> {
    fn estimate(&self, sizes: &Sizes) -> Estimate {
        let who = self.who;
        let grid = if self.shape.arms > 1 {
            COUPLED_GRID
        } else {
            GRID
        };
        let mut e = Estimate::default();
        let scalars = self.shape.sweep_scalars(sizes);
        let seq = sizes.sequence();
        let n = self.shape.decisions(sizes);
        e.add(format!("{who}: its sweep on f64"), grid, scalars * F64);
        if n > 0.0 {
            // Only a cluster with decisions forms Hessians.
            e.add(
                format!("{who}: its sweep on Dual<{HESSIAN_LANES}> (the Hessian's)"),
                grid,
                (scalars + 4.0 * seq + n) * HESSIAN_DUAL,
            );
        }
        e.add(
            format!("{who}: its sweep on Dual<1> (the tangents')"),
            grid,
            (scalars + 5.0 * seq + n) * TANGENT_DUAL,
        );
        // Exogenous inputs, the problem's references, gradients and responses.
        e.add(
            format!("{who}: its inputs, references and responses"),
            grid,
            (16.0 * seq + 8.0 * n) * F64,
        );
        if self.dense > 0.0 && n > 0.0 {
            e.add(
                format!(
                    "{who}: {} dense {n} x {n} matrices (the Hessian over its {n} torques, 2 per interval and arm, with its factors and eigen-decomposition)",
                    self.dense,
                    n = n as u64
                ),
                self.dense_fields,
                self.dense * n * n * F64,
            );
        }
        if self.arm_jacobian && n > 0.0 {
            e.add(
                format!(
                    "{who}: its output Jacobians, two dense {} x {} matrices (2 numbers per sample by 2 torques per interval)",
                    seq as u64, n as u64
                ),
                "horizon.intervals^2 * horizon.substeps",
                2.0 * seq * n * F64,
            );
        }
        e
    }
}

/// Dense `n x n` matrices an arm's local problem holds at once: the kept Hessian, its LU
/// factors, and a solve's copy with its eigen-decomposition (values and vectors).
pub const LOCAL_DENSE_MATRICES: f64 = 5.0;

/// The local problem of one subsystem ([`crate::local::LocalProblem`]): every round kind
/// (solve, tangent, adjoint, simulation) and the warm-up that runs them all.
pub fn subsystem(sizes: &Sizes, subsystem: Subsystem, kind: LocalKind) -> Estimate {
    let who = subsystem.to_string();
    let arm = matches!(subsystem, Subsystem::Arm(_));
    ClusterParts {
        who: &who,
        shape: ClusterShape {
            arms: usize::from(arm),
            object: !arm || kind == LocalKind::ObjectAware,
        },
        dense: if arm { LOCAL_DENSE_MATRICES } else { 0.0 },
        dense_fields: "horizon.intervals^2",
        arm_jacobian: arm,
    }
    .estimate(sizes)
}

/// The centralised solve over every torque (the coupled cluster), its second-order check
/// at the solution and the trajectories it reports. Up to [`DENSE_LIMIT`] decisions the
/// solve forms dense Hessians (with eigen-decompositions); above, it works with
/// Hessian-vector products, but the check at the solution still forms the Hessian, on two
/// threads, the second with a copy of the workspace.
pub fn centralized(sizes: &Sizes) -> Estimate {
    let shape = ClusterShape {
        arms: sizes.arms,
        object: true,
    };
    let n = shape.decisions(sizes);
    let who = "the centralised solve";
    let parts = |dense| ClusterParts {
        who,
        shape,
        dense,
        dense_fields: "(horizon.intervals * the number of arms)^2",
        arm_jacobian: false,
    };
    let mut e = parts(if n <= DENSE_LIMIT as f64 { 6.0 } else { 3.0 }).estimate(sizes);
    e.add(
        format!("{who}: the second Hessian thread's copy of its workspace"),
        COUPLED_GRID,
        parts(0.0).estimate(sizes).total(),
    );
    e.add(
        format!("{who}: its trajectories"),
        COUPLED_GRID,
        trajectory_pairs(sizes) * 16.0 * 2.0,
    );
    e
}

/// Two-vectors in a run's reported trajectories (`result.json`): per arm its motor torques
/// and angles on the grid, the load's positions, and the feed-forward torques twice.
pub fn trajectory_pairs(sizes: &Sizes) -> f64 {
    let grid = sizes.fine_steps() + 1.0;
    let arms = sizes.arms as f64;
    2.0 * arms * grid + grid + 2.0 * arms * sizes.intervals as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::MAX_GRID_POINTS;

    fn sizes(intervals: usize, substeps: usize, arms: usize) -> Sizes {
        Sizes {
            intervals,
            substeps,
            arms,
        }
    }

    #[test]
    fn the_grid_limit_is_what_the_guard_refuses_not_what_loading_allocates() {
        // At the validation limit the references a loaded problem holds (two per
        // sample, 16 bytes each) stay at 128 MiB, while one arm's sweeps alone need
        // about 19 GB: the guard's estimate, not the loader, meets the large scenario.
        let limit = sizes(1, MAX_GRID_POINTS, 1);
        let references = 2.0 * 16.0 * limit.samples();
        assert!(references <= 128.0 * 1024.0 * 1024.0, "{references}");
        let arm = subsystem(&limit, Subsystem::Arm(0), LocalKind::ObjectAware);
        let sweeps: f64 = arm
            .parts
            .iter()
            .filter(|p| p.what.contains("sweep"))
            .map(|p| p.bytes)
            .sum();
        assert!((17e9..20e9).contains(&sweeps), "{sweeps}");
        // Every size the validation lets through has a finite estimate.
        for s in [limit, sizes(MAX_GRID_POINTS, 1, 1000)] {
            let e = centralized(&s).total()
                + subsystem(&s, Subsystem::Arm(0), LocalKind::PriceOnly).total();
            assert!(e.is_finite() && e > 1e10, "{s:?}: {e}");
        }
    }

    #[test]
    fn dense_parts_grow_with_the_square_of_the_decisions() {
        let part = |n: usize, what: &str| {
            subsystem(&sizes(n, 20, 2), Subsystem::Arm(0), LocalKind::ObjectAware)
                .parts
                .into_iter()
                .find(|p| p.what.contains(what))
                .map(|p| p.bytes)
                .expect("part")
        };
        let ratio = part(200, "dense 400 x 400") / part(100, "dense 200 x 200");
        assert!((ratio - 4.0).abs() < 1e-12, "{ratio}");
        let ratio = part(200, "output Jacobians") / part(100, "output Jacobians");
        assert!((ratio - 4.0).abs() < 0.01, "{ratio}");
        // The object has no decisions: no Hessian, no dense matrix.
        let object = subsystem(
            &sizes(100, 20, 2),
            Subsystem::Object,
            LocalKind::ObjectAware,
        );
        assert!(object
            .parts
            .iter()
            .all(|p| !p.what.contains("dense") && !p.what.contains("Dual<10>")));
        assert!(object.largest().is_some());
    }
}
