//! Solvers for one cluster problem over its feed-forward torques.
//!
//! - [`LocalMethod::Newton`]: minimisation by a trust-region Newton method with the
//!   exact Hessian: the Newton step where the Hessian is positive definite and the step
//!   fits the region, otherwise the exact trust-region step `(H + lambda I) d = -g`,
//!   `|d| = radius`, from the Hessian's eigen-decomposition (Moré–Sorensen), which
//!   follows negative curvature out of saddles and across the 12 orders of magnitude of
//!   the open-loop scenarios.
//! - [`LocalMethod::Stationary`]: the stationary point nearest the warm start (docs/model.md
//!   "Decomposition and prices", price-only local problems, whose Lagrangian is in general a
//!   saddle): Newton on `dL/dtau = 0` with the exact, possibly indefinite Hessian and a
//!   backtracking line search on `|dL/dtau|`, steps capped by a trust radius.
//! - [`LocalMethod::Gradient`]: the paper's first-level algorithm (§4.2, steps 1–6):
//!   `tau <- tau - eta dL/dtau` until `sum |dL/dtau|^2 < eps`.
//!
//! Stopping is scale-aware (docs/model.md "The optimal control problem"): a Newton-type solve
//! converges when a full Newton step is below `step_tolerance` relative to the torques, or when the
//! Newton decrement is below `decrement_tolerance` relative to the objective. The solve always ends
//! with the sweep evaluated at the returned torques, so trajectories, gradient and prices in
//! the workspace belong to them.

use std::time::Instant;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::model::Problem;
use crate::ocp::Ocp;

mod newton;
mod truncated;
mod trust_region;

use newton::{gradient, newton};
use truncated::truncated_newton;
use trust_region::trust_region;

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// The stopping test was met.
    Converged,
    /// The iteration budget ran out.
    MaxIterations,
    /// The wall-clock budget ran out.
    MaxTime,
    /// No further progress was possible (line search failed at rounding level).
    Stalled,
    /// A non-finite number appeared.
    Diverged,
}

/// Which first-level algorithm solves a cluster problem.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LocalMethod {
    /// Newton minimisation with the exact Hessian and a line search.
    Newton,
    /// Trust-region Newton with Hessian-vector products (truncated CG); what `Newton`
    /// does by itself above [`DENSE_LIMIT`] decisions.
    TruncatedNewton,
    /// Newton on the stationarity conditions (saddle points allowed).
    Stationary,
    /// The paper's fixed-step gradient method with step size `eta` and threshold `eps`
    /// on `sum |dL/dtau|^2`.
    Gradient {
        /// Step size `eta`.
        step_size: f64,
        /// Threshold `eps` on `sum |dL/dtau|^2`.
        threshold: f64,
    },
}

/// Budgets and tolerances of a solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolverOptions {
    /// The algorithm.
    pub method: LocalMethod,
    /// Iteration budget.
    pub max_iterations: usize,
    /// Wall-clock budget (s).
    pub max_seconds: f64,
    /// Converged when a full Newton step is at most this, relative to `max(1, |tau|)`.
    pub step_tolerance: f64,
    /// Converged when the Newton decrement `-g.d` is at most this times `max(1, |L|)`.
    pub decrement_tolerance: f64,
    /// Largest step (max-norm, N m) of the stationary-point method.
    pub trust_radius: f64,
    /// Where a step with a reused Hessian model did not cut the gradient tenfold, the
    /// dense trust-region method corrects the model by a BFGS update up to this many
    /// times in a row before it forms an exact Hessian again (0: always the exact one).
    /// Convergence is still declared only with an exact Hessian.
    #[serde(default)]
    pub quasi_newton_updates: usize,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            method: LocalMethod::Newton,
            max_iterations: 100,
            max_seconds: 60.0,
            step_tolerance: 1e-9,
            decrement_tolerance: 1e-26,
            trust_radius: 5.0,
            quasi_newton_updates: 0,
        }
    }
}

/// What a solve did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolveReport {
    /// How it ended.
    pub status: SolveStatus,
    /// Iterations (Newton steps or gradient steps) taken.
    pub iterations: usize,
    /// Objective at the returned torques.
    pub cost: f64,
    /// Euclidean norm of the gradient at the returned torques.
    pub gradient_norm: f64,
    /// Max-norm of the last Newton step (or gradient step), relative to `max(1, |tau|)`.
    pub last_step: f64,
    /// Last Newton decrement `-g.d` (NaN for the gradient method).
    pub decrement: f64,
    /// Sweeps (f64 and dual) used.
    pub evaluations: usize,
    /// Wall time (s).
    pub seconds: f64,
    /// CPU time of the thread that solved (s): the wall time less what it waited for a
    /// core while other processes ran on it.
    pub cpu_seconds: f64,
}

/// The two clocks of a subsystem's computation for a round, started together: the wall
/// clock and the calling thread's CPU clock (which does not run while the thread waits
/// for a core).
#[derive(Debug, Clone, Copy)]
pub struct Stopwatch {
    /// When the wall clock started.
    pub start: Instant,
    cpu: f64,
}

impl Stopwatch {
    /// Both clocks from now.
    pub fn start() -> Self {
        Self {
            start: Instant::now(),
            cpu: thread_cpu_seconds(),
        }
    }

    /// `(wall, CPU)` seconds since [`Self::start`], on the thread that started it.
    pub fn read(&self) -> (f64, f64) {
        (
            self.start.elapsed().as_secs_f64(),
            thread_cpu_seconds() - self.cpu,
        )
    }
}

/// CPU time consumed so far by the calling thread (s).
fn thread_cpu_seconds() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

impl SolveReport {
    /// The report of a solve that starts at objective `cost` with gradient norm
    /// `gradient_norm` (status `MaxIterations` until something else ends it).
    fn started(cost: f64, gradient_norm: f64) -> Self {
        Self {
            status: SolveStatus::MaxIterations,
            iterations: 0,
            cost,
            gradient_norm,
            last_step: f64::NAN,
            decrement: f64::NAN,
            evaluations: 0,
            seconds: 0.0,
            cpu_seconds: 0.0,
        }
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Above this many decisions the Newton method works with Hessian-vector products
/// (Steihaug's truncated conjugate gradients in the trust region) instead of forming
/// and factorising the Hessian.
pub const DENSE_LIMIT: usize = 400;

/// What a solver needs of a problem: value, gradient and Hessian at a point.
pub trait Objective {
    /// Objective at `x`; the gradient at `x` is then [`Self::last_gradient`], and the
    /// problem's workspace holds the evaluation at `x`.
    fn value_gradient(&mut self, x: &[f64]) -> f64;
    /// Gradient of the last [`Self::value_gradient`].
    fn last_gradient(&self) -> &[f64];
    /// The Hessian at `x`, into `h` (resized if needed).
    fn hessian(&mut self, x: &[f64], h: &mut DMatrix<f64>);
    /// Evaluations so far (any unit the problem counts in).
    fn evaluations(&self) -> usize;
    /// The Hessian at `x` times `v`, into `out`. The default forms the whole Hessian;
    /// problems that can do better (a directional derivative of the gradient) should.
    fn hessian_vector(&mut self, x: &[f64], v: &[f64], out: &mut [f64]) {
        let mut h = DMatrix::zeros(x.len(), x.len());
        self.hessian(x, &mut h);
        let hv = h * DVector::from_column_slice(v);
        out.copy_from_slice(hv.as_slice());
    }
}

/// A cluster problem as an [`Objective`] over its feed-forward torques.
#[derive(Debug)]
pub struct OcpObjective<'a> {
    /// The problem the cluster belongs to.
    pub problem: &'a Problem,
    /// The cluster problem.
    pub ocp: &'a mut Ocp,
}

impl Objective for OcpObjective<'_> {
    fn value_gradient(&mut self, x: &[f64]) -> f64 {
        self.ocp.gradient(x).total() + self.ocp.proximal_value(x)
    }
    fn last_gradient(&self) -> &[f64] {
        self.ocp.objective_gradient()
    }
    fn hessian(&mut self, x: &[f64], h: &mut DMatrix<f64>) {
        self.ocp.hessian(self.problem, x, h);
    }
    fn evaluations(&self) -> usize {
        self.ocp.evaluations()
    }
    fn hessian_vector(&mut self, x: &[f64], v: &[f64], out: &mut [f64]) {
        let sweep = self
            .ocp
            .directional(self.problem, x, v, &crate::ocp::Exogenous::default());
        for (o, g) in out.iter_mut().zip(sweep.gradient()) {
            *o = g.d[0];
        }
        if let Some(p) = self.ocp.proximal() {
            for (o, vi) in out.iter_mut().zip(v) {
                *o += p.weight * vi;
            }
        }
    }
}

/// An exact Hessian kept across solves (the dense trust-region method): a warm-started
/// solve takes it as its first quadratic model instead of forming a new one, and keeps
/// it while its steps cut the gradient fast; convergence is only ever declared with a
/// Hessian that is exact at the current point. Afterwards it holds the last exact
/// Hessian and where it was formed, so that a caller (the tangents of a local problem)
/// can reuse it when that is the solution.
#[derive(Debug, Clone, Default)]
pub struct Curvature {
    /// The last exact Hessian (0 x 0 before the first).
    pub matrix: DMatrix<f64>,
    /// The point at which `matrix` was formed.
    pub at: Vec<f64>,
    /// Hessians formed over this workspace's life.
    pub formed: usize,
}

impl Curvature {
    /// Whether `matrix` is the exact Hessian at `x`.
    pub fn exact_at(&self, x: &[f64]) -> bool {
        self.matrix.nrows() == x.len() && !x.is_empty() && self.at == x
    }

    fn fits(&self, n: usize) -> bool {
        n > 0 && self.matrix.nrows() == n && self.matrix.iter().all(|v| v.is_finite())
    }

    pub(crate) fn form(&mut self, obj: &mut dyn Objective, x: &[f64]) {
        obj.hessian(x, &mut self.matrix);
        self.at.clear();
        self.at.extend_from_slice(x);
        self.formed += 1;
    }
}

/// A step taken with a reused Hessian keeps it only if it cut the gradient norm by at
/// least this factor; otherwise the next iteration forms a fresh one.
const REUSE_CONTRACTION: f64 = 0.1;

/// Solves `ocp` over `tau` (warm start in, solution out).
pub fn solve(
    problem: &Problem,
    ocp: &mut Ocp,
    tau: &mut [f64],
    options: &SolverOptions,
) -> SolveReport {
    solve_objective(&mut OcpObjective { problem, ocp }, tau, options)
}

/// As [`solve`], reusing (and updating) `curvature` as described there.
pub fn solve_with(
    problem: &Problem,
    ocp: &mut Ocp,
    tau: &mut [f64],
    options: &SolverOptions,
    curvature: &mut Curvature,
) -> SolveReport {
    solve_objective_with(&mut OcpObjective { problem, ocp }, tau, options, curvature)
}

/// Solves any [`Objective`] over `x` (warm start in, solution out).
pub fn solve_objective(
    obj: &mut dyn Objective,
    tau: &mut [f64],
    options: &SolverOptions,
) -> SolveReport {
    solve_objective_with(obj, tau, options, &mut Curvature::default())
}

/// As [`solve_objective`], reusing (and updating) `curvature` (see [`Curvature`]).
pub fn solve_objective_with(
    obj: &mut dyn Objective,
    tau: &mut [f64],
    options: &SolverOptions,
    curvature: &mut Curvature,
) -> SolveReport {
    let clock = Stopwatch::start();
    let start = clock.start;
    let evals0 = obj.evaluations();
    let mut report = match options.method {
        LocalMethod::TruncatedNewton => truncated_newton(obj, tau, options, start),
        LocalMethod::Newton if tau.len() > DENSE_LIMIT => {
            truncated_newton(obj, tau, options, start)
        }
        LocalMethod::Newton => trust_region(obj, tau, options, start, curvature),
        LocalMethod::Stationary => newton(obj, tau, options, true, start),
        LocalMethod::Gradient {
            step_size,
            threshold,
        } => gradient(obj, tau, options, step_size, threshold, start),
    };
    report.evaluations = obj.evaluations() - evals0;
    (report.seconds, report.cpu_seconds) = clock.read();
    report
}

/// Actual over predicted decrease of a trust-region step; 1 when both are at the
/// rounding level of the objective (the model is then as good as can be told).
fn reduction_ratio(cost: f64, c_new: f64, predicted: f64) -> f64 {
    let actual = cost - c_new;
    let floor = 1e-13 * cost.abs().max(1.0);
    if predicted.abs() <= floor && actual.abs() <= 10.0 * floor {
        1.0
    } else {
        actual / predicted
    }
}

/// The trust radius after a step of length `step` with reduction ratio `ratio`: a
/// quarter of the step after a poor (or non-finite) one, doubled after a good step that
/// reached the boundary.
fn next_radius(radius: f64, ratio: f64, step: f64, finite: bool) -> f64 {
    if !finite || ratio < 0.25 {
        0.25 * step
    } else if ratio > 0.75 && step >= 0.99 * radius {
        2.0 * radius
    } else {
        radius
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Ends a solve at `cost` with gradient `g`: the report's cost and gradient norm, and
/// `Diverged` where either is not finite.
fn finish(mut report: SolveReport, cost: f64, g: &[f64]) -> SolveReport {
    report.cost = cost;
    report.gradient_norm = norm(g);
    if !cost.is_finite() || !report.gradient_norm.is_finite() {
        report.status = SolveStatus::Diverged;
    }
    report
}

/// Why the next iteration must not start: `Diverged` at a non-finite point, `MaxTime`
/// once the solve has run past `options.max_seconds`.
fn interrupted(
    cost: f64,
    g: &[f64],
    start: Instant,
    options: &SolverOptions,
) -> Option<SolveStatus> {
    if !cost.is_finite() || g.iter().any(|v| !v.is_finite()) {
        Some(SolveStatus::Diverged)
    } else if start.elapsed().as_secs_f64() > options.max_seconds {
        Some(SolveStatus::MaxTime)
    } else {
        None
    }
}

/// The start of a solve at `tau`: its cost, gradient and report (`Converged` at once
/// where there is nothing to solve for).
fn begin(obj: &mut dyn Objective, tau: &[f64]) -> (f64, Vec<f64>, SolveReport) {
    let cost = obj.value_gradient(tau);
    let g = obj.last_gradient().to_vec();
    let mut report = SolveReport::started(cost, norm(&g));
    if tau.is_empty() {
        report.status = SolveStatus::Converged;
    }
    (cost, g, report)
}
