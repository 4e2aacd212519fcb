//! The centralised reference solver: the whole problem of docs/model.md "The optimal control
//! problem" in one process, single shooting over all feed-forward torques, from the initial guess
//! of docs/model.md "Scenarios".
//!
//! Newton's method with the exact Hessian (dual-number derivative of the adjoint
//! gradient), Levenberg-shifted where it is not positive definite, with an Armijo line
//! search; it stops on the Newton decrement or on the relative step (docs/model.md "The optimal
//! control problem": an absolute gradient test cannot work at these condition numbers). The paper's
//! fixed-step gradient method is available through [`LocalMethod::Gradient`].

use std::time::Instant;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use subsystem_node::model::Problem;
use subsystem_node::ocp::Ocp;
use subsystem_node::solver::{solve, LocalMethod, SolveReport, SolveStatus, SolverOptions};
use subsystem_node::sweep::{Cluster, CostParts};
use subsystem_node::trajectory::{coupled_trajectory, Trajectory};

/// Eigenvalue range of the Hessian at the solution, the measure of conditioning.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Conditioning {
    /// Smallest eigenvalue.
    pub min_eigenvalue: f64,
    /// Largest eigenvalue.
    pub max_eigenvalue: f64,
}

impl Conditioning {
    /// `max / min` (infinite if `min <= 0`).
    pub fn condition_number(&self) -> f64 {
        if self.min_eigenvalue > 0.0 {
            self.max_eigenvalue / self.min_eigenvalue
        } else {
            f64::INFINITY
        }
    }

    /// Whether the Hessian is positive definite (a strict local minimum).
    pub fn positive_definite(&self) -> bool {
        self.min_eigenvalue > 0.0
    }
}

/// The centralised solution.
#[derive(Debug, Clone)]
pub struct CentralizedSolution {
    /// Feed-forward torques, per arm `2N` (`[tau1, tau2]` per interval), concatenated.
    pub torques: Vec<f64>,
    /// How the solve ended.
    pub report: SolveReport,
    /// `J` and its split.
    pub cost: CostParts<f64>,
    /// Coupled trajectories at the solution.
    pub trajectory: Trajectory,
    /// Hessian eigenvalues at the solution (when it was formed: up to
    /// [`CONDITIONING_LIMIT`] decisions).
    pub conditioning: Option<Conditioning>,
    /// Whether the Hessian at the solution is positive definite (a strict local minimum):
    /// from its eigenvalues up to [`CONDITIONING_LIMIT`] decisions, by a Cholesky
    /// factorisation above (see [`second_order`]); `None` where the solve ended on
    /// non-finite numbers.
    pub positive_definite: Option<bool>,
    /// Wall time of the whole call (s).
    pub seconds: f64,
}

/// Largest number of decisions for which the solution's Hessian eigenvalues are
/// computed: `ring-64`'s 1280, so that its strict local minima are certified, not
/// assumed (measured there on one thread: forming the Hessian 6.5 s, its eigenvalues
/// 0.7 s, against about 5 s for the solve itself).
pub const CONDITIONING_LIMIT: usize = 1280;

/// Options of the centralised solve: trust-region Newton by default, with a cautious
/// first radius (0.5 N m per decision, in the Euclidean norm) so that the solve follows
/// the nearest basin of the initial guess. The problem is nonconvex: on `ring-8` a bold
/// first step (radius 5) lands in another strict local minimum (J = 305.46) than the
/// one nearest the guess (J = 344.37), which every cautious method, hierarchical or
/// centralised, reaches.
pub fn default_options() -> SolverOptions {
    SolverOptions {
        max_iterations: 5000,
        max_seconds: 600.0,
        trust_radius: 0.5,
        ..SolverOptions::default()
    }
}

/// The paper's centralised gradient method, for comparison.
pub fn gradient_options(step_size: f64, threshold: f64, max_iterations: usize) -> SolverOptions {
    SolverOptions {
        method: LocalMethod::Gradient {
            step_size,
            threshold,
        },
        max_iterations,
        ..default_options()
    }
}

/// The initial guess of docs/model.md "Scenarios": each arm's holding torque on every interval.
pub fn initial_guess(problem: &Problem) -> Vec<f64> {
    problem
        .scenario
        .initial_guess()
        .iter()
        .flat_map(|g| (0..problem.intervals).flat_map(move |_| *g))
        .collect()
}

/// Hessian eigenvalue range of the coupled problem at `tau` (the Hessian formed on up
/// to two threads: at ring-64, 1280 decisions, it is most of a run's centralised time).
pub fn conditioning(problem: &Problem, ocp: &mut Ocp, tau: &[f64]) -> Conditioning {
    let eig = coupled_hessian(problem, ocp, tau).symmetric_eigenvalues();
    Conditioning {
        min_eigenvalue: eig.min(),
        max_eigenvalue: eig.max(),
    }
}

/// The exact Hessian of the coupled problem at `tau` (on up to two threads).
fn coupled_hessian(problem: &Problem, ocp: &mut Ocp, tau: &[f64]) -> DMatrix<f64> {
    let mut h = DMatrix::zeros(0, 0);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    ocp.hessian_parallel(problem, tau, &mut h, threads);
    h
}

/// The second-order check at `tau`, at every size: up to [`CONDITIONING_LIMIT`]
/// decisions the Hessian's eigenvalue range (positive definite when the smallest is
/// positive); above, whether a Cholesky factorisation of it exists (no eigenvalues, no
/// copy of the matrix). A Hessian with a non-finite entry is not positive definite.
pub fn second_order(problem: &Problem, ocp: &mut Ocp, tau: &[f64]) -> (Option<Conditioning>, bool) {
    if tau.len() <= CONDITIONING_LIMIT {
        let c = conditioning(problem, ocp, tau);
        (Some(c), c.positive_definite())
    } else {
        (None, positive_definite_by_cholesky(problem, ocp, tau))
    }
}

/// Whether the coupled problem's Hessian at `tau` has a Cholesky factorisation (and
/// only finite entries): the check of [`second_order`] above [`CONDITIONING_LIMIT`].
pub fn positive_definite_by_cholesky(problem: &Problem, ocp: &mut Ocp, tau: &[f64]) -> bool {
    let h = coupled_hessian(problem, ocp, tau);
    h.iter().all(|v| v.is_finite()) && h.cholesky().is_some()
}

/// Solves the centralised problem from `start` (the initial guess of docs/model.md "Scenarios" if `None`).
pub fn solve_centralized(
    problem: &Problem,
    start: Option<&[f64]>,
    options: &SolverOptions,
) -> subsystem_node::Result<CentralizedSolution> {
    let t0 = Instant::now();
    let mut tau = match start {
        Some(s) => s.to_vec(),
        None => initial_guess(problem),
    };
    let mut ocp = Ocp::new(problem, Cluster::coupled(problem));
    ocp.check(&tau)?;
    let report = solve(problem, &mut ocp, &mut tau, options);
    let (conditioning, positive_definite) = if report.cost.is_finite() {
        let (c, pd) = second_order(problem, &mut ocp, &tau);
        (c, Some(pd))
    } else {
        (None, None)
    };
    let (cost, trajectory) = coupled_trajectory(problem, &tau)?;
    Ok(CentralizedSolution {
        torques: tau,
        report,
        cost,
        trajectory,
        conditioning,
        positive_definite,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// What the centralised solver says of given torques (for example a hierarchical
/// answer): started there, how far it moves and what it reaches.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Verification {
    /// How the centralised solve from the given torques ended.
    pub status: SolveStatus,
    /// Its Newton iterations (0 or 1 at a strict local minimum).
    pub iterations: usize,
    /// `J` where it ended.
    pub cost: f64,
    /// Largest torque change from the given torques (N m).
    pub max_torque_change: f64,
    /// Hessian eigenvalues where it ended (up to [`CONDITIONING_LIMIT`] decisions).
    pub conditioning: Option<Conditioning>,
    /// Whether the Hessian where it ended is positive definite, at every size (see
    /// [`second_order`]; `None`: not checked, written by an older version).
    #[serde(default)]
    pub positive_definite: Option<bool>,
}

impl Verification {
    /// Whether the given torques are a strict local minimum of the centralised problem
    /// to `tolerance` (N m): the solve converged without moving them, and the Hessian
    /// there is positive definite (checked at every size; unchecked is no minimum).
    pub fn is_local_minimum(&self, tolerance: f64) -> bool {
        self.status == SolveStatus::Converged
            && self.max_torque_change <= tolerance
            && self.positive_definite == Some(true)
    }
}

/// Starts the centralised solve at `torques` and reports what it does there: at a
/// strict local minimum it stops at once. This is how a hierarchical answer is checked
/// when the nonconvex problem has several minima and the centralised solve from the
/// initial guess reaches another one.
pub fn verify(problem: &Problem, torques: &[f64]) -> subsystem_node::Result<Verification> {
    let s = solve_centralized(problem, Some(torques), &default_options())?;
    let max_torque_change = s
        .torques
        .iter()
        .zip(torques)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    Ok(Verification {
        status: s.report.status,
        iterations: s.report.iterations,
        cost: s.cost.total(),
        max_torque_change,
        conditioning: s.conditioning,
        positive_definite: s.positive_definite,
    })
}
