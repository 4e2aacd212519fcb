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

/// Solves `(H + mu I) d = -g`; for a minimisation `mu >= 0` grows until the Cholesky
/// factorisation succeeds; for a stationary point an LU solve of `H` itself.
fn newton_direction(h: &DMatrix<f64>, g: &[f64], stationary: bool) -> Option<DVector<f64>> {
    let n = g.len();
    let rhs = DVector::from_iterator(n, g.iter().map(|v| -v));
    if stationary {
        return h
            .clone()
            .lu()
            .solve(&rhs)
            .filter(|d| d.iter().all(|v| v.is_finite()));
    }
    let scale = (0..n)
        .fold(0.0f64, |m, i| m.max(h[(i, i)].abs()))
        .max(1e-300);
    let mut mu = 0.0;
    for _ in 0..40 {
        let mut shifted = h.clone();
        for i in 0..n {
            shifted[(i, i)] += mu;
        }
        if let Some(ch) = shifted.cholesky() {
            let d = ch.solve(&rhs);
            if d.iter().all(|v| v.is_finite()) {
                return Some(d);
            }
        }
        mu = if mu == 0.0 { 1e-10 * scale } else { mu * 10.0 };
    }
    None
}

fn newton(
    obj: &mut dyn Objective,
    tau: &mut [f64],
    options: &SolverOptions,
    stationary: bool,
    start: Instant,
) -> SolveReport {
    let n = tau.len();
    let mut h = DMatrix::zeros(n, n);
    let mut trial = vec![0.0; n];
    let mut cost = obj.value_gradient(tau);
    let mut g: Vec<f64> = obj.last_gradient().to_vec();
    let mut report = SolveReport::started(cost, norm(&g));
    if n == 0 {
        report.status = SolveStatus::Converged;
        return report;
    }
    while report.iterations < options.max_iterations {
        if !cost.is_finite() || g.iter().any(|v| !v.is_finite()) {
            report.status = SolveStatus::Diverged;
            break;
        }
        if start.elapsed().as_secs_f64() > options.max_seconds {
            report.status = SolveStatus::MaxTime;
            break;
        }
        obj.hessian(tau, &mut h);
        let Some(mut d) = newton_direction(&h, &g, stationary) else {
            report.status = if h.iter().all(|v| v.is_finite()) {
                SolveStatus::Stalled
            } else {
                SolveStatus::Diverged
            };
            break;
        };
        let decrement = -g.iter().zip(d.iter()).map(|(a, b)| a * b).sum::<f64>();
        report.decrement = decrement;
        let scale = max_abs(tau).max(1.0);
        let mut step_rel = d.amax() / scale;
        if !stationary && decrement <= options.decrement_tolerance * cost.abs().max(1.0) {
            report.last_step = step_rel;
            report.status = SolveStatus::Converged;
            break;
        }
        if stationary && d.amax() > options.trust_radius {
            d *= options.trust_radius / d.amax();
            step_rel = d.amax() / scale;
        }
        // Line search: Armijo on the objective, or sufficient decrease of |g|^2.
        let g2 = g.iter().map(|v| v * v).sum::<f64>();
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..40 {
            for i in 0..n {
                trial[i] = tau[i] + t * d[i];
            }
            let c_new = obj.value_gradient(&trial);
            let ok = if stationary {
                let g2_new = obj.last_gradient().iter().map(|v| v * v).sum::<f64>();
                g2_new.is_finite() && g2_new <= (1.0 - 1e-4 * t) * g2
            } else {
                c_new.is_finite() && c_new <= cost - 1e-4 * t * decrement
            };
            // At rounding level a full step may not decrease the merit measurably.
            let tiny = step_rel * t <= options.step_tolerance;
            if ok
                || (tiny
                    && c_new.is_finite()
                    && (stationary || c_new <= cost + 1e-14 * cost.abs().max(1.0)))
            {
                tau.copy_from_slice(&trial);
                cost = c_new;
                g.copy_from_slice(obj.last_gradient());
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        report.iterations += 1;
        report.last_step = step_rel * t;
        if !accepted {
            // Restore the sweep at the current torques.
            cost = obj.value_gradient(tau);
            g.copy_from_slice(obj.last_gradient());
            report.status = SolveStatus::Stalled;
            break;
        }
        if t == 1.0 && step_rel <= options.step_tolerance {
            report.status = SolveStatus::Converged;
            break;
        }
    }
    report.cost = cost;
    report.gradient_norm = norm(&g);
    if !cost.is_finite() || !report.gradient_norm.is_finite() {
        report.status = SolveStatus::Diverged;
    }
    report
}

fn gradient(
    obj: &mut dyn Objective,
    tau: &mut [f64],
    options: &SolverOptions,
    step_size: f64,
    threshold: f64,
    start: Instant,
) -> SolveReport {
    let mut cost = obj.value_gradient(tau);
    let mut report = SolveReport::started(cost, norm(obj.last_gradient()));
    loop {
        let g = obj.last_gradient();
        let g2: f64 = g.iter().map(|v| v * v).sum();
        report.gradient_norm = g2.sqrt();
        report.cost = cost;
        if !g2.is_finite() || !cost.is_finite() {
            report.status = SolveStatus::Diverged;
            break;
        }
        if g2 < threshold {
            report.status = SolveStatus::Converged;
            break;
        }
        if report.iterations >= options.max_iterations {
            break;
        }
        if start.elapsed().as_secs_f64() > options.max_seconds {
            report.status = SolveStatus::MaxTime;
            break;
        }
        let scale = max_abs(tau).max(1.0);
        for (t, gi) in tau.iter_mut().zip(g.iter()) {
            *t -= step_size * gi;
        }
        report.last_step = step_size * max_abs(g) / scale;
        report.iterations += 1;
        cost = obj.value_gradient(tau);
    }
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

/// `-(g.d + d.H d / 2)`: the decrease that the quadratic model predicts for step `d`.
fn predicted_decrease(h: &DMatrix<f64>, g: &[f64], d: &DVector<f64>) -> f64 {
    let hd = h * d;
    -(g.iter().zip(d.iter()).map(|(a, b)| a * b).sum::<f64>() + 0.5 * d.dot(&hd))
}

/// The exact trust-region step of radius `radius` from the eigen-decomposition of `h`.
fn trust_region_step(h: &DMatrix<f64>, g: &[f64], radius: f64) -> Option<DVector<f64>> {
    let n = g.len();
    let eig = h.clone().symmetric_eigen();
    let v = &eig.eigenvectors;
    let e = &eig.eigenvalues;
    let gv = DVector::from_column_slice(g);
    let gt = v.transpose() * &gv;
    let e_min = e.min();
    let step_len = |lambda: f64| -> f64 {
        (0..n)
            .map(|i| (gt[i] / (e[i] + lambda)).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    // lambda in (max(0, -e_min), inf): |d| decreases monotonically from +inf (or from the
    // Newton step's length) to 0; bisection on a log scale.
    let scale = e.amax().max(gv.norm() / radius).max(1e-300);
    let mut lo = (-e_min).max(0.0);
    let mut hi = lo + scale + gv.norm() / radius;
    if step_len(lo + 1e-300) <= radius && e_min > 0.0 {
        hi = 0.0;
    } else {
        for _ in 0..200 {
            let mid = if lo > 0.0 { (lo * hi).sqrt() } else { 0.5 * hi };
            let mid = if mid <= lo || mid >= hi {
                0.5 * (lo + hi)
            } else {
                mid
            };
            if step_len(mid) > radius {
                lo = mid;
            } else {
                hi = mid;
            }
            if hi - lo <= 1e-15 * hi {
                break;
            }
        }
    }
    let lambda = hi;
    let mut dt = DVector::zeros(n);
    for i in 0..n {
        let den = e[i] + lambda;
        dt[i] = if den > 0.0 { -gt[i] / den } else { 0.0 };
    }
    // Hard case: the gradient has no component along the lowest eigenvector; add it.
    let len = dt.norm();
    if e_min < 0.0 && len < 0.999 * radius {
        let k = (0..n).min_by(|&a, &b| e[a].total_cmp(&e[b])).unwrap_or(0);
        dt[k] += (radius * radius - len * len).max(0.0).sqrt();
    }
    let d = v * dt;
    d.iter().all(|x| x.is_finite()).then_some(d)
}

fn trust_region(
    obj: &mut dyn Objective,
    tau: &mut [f64],
    options: &SolverOptions,
    start: Instant,
    curvature: &mut Curvature,
) -> SolveReport {
    let n = tau.len();
    let mut trial = vec![0.0; n];
    let mut cost = obj.value_gradient(tau);
    let mut g: Vec<f64> = obj.last_gradient().to_vec();
    let mut report = SolveReport::started(cost, norm(&g));
    if n == 0 {
        report.status = SolveStatus::Converged;
        return report;
    }
    let mut radius = options.trust_radius.max(1e-3) * (n as f64).sqrt();
    // A Hessian from an earlier solve is a model to start with, not a fresh one.
    let mut need_hessian = !curvature.fits(n);
    let mut updates = 0usize;
    while report.iterations < options.max_iterations {
        if !cost.is_finite() || g.iter().any(|v| !v.is_finite()) {
            report.status = SolveStatus::Diverged;
            break;
        }
        if start.elapsed().as_secs_f64() > options.max_seconds {
            report.status = SolveStatus::MaxTime;
            break;
        }
        if need_hessian {
            updates = 0;
            curvature.form(obj, tau);
            if curvature.matrix.iter().any(|v| !v.is_finite()) {
                report.status = SolveStatus::Diverged;
                break;
            }
        }
        let exact = curvature.exact_at(tau);
        let h = &curvature.matrix;
        let rhs = DVector::from_iterator(n, g.iter().map(|v| -v));
        let newton_step = h
            .clone()
            .cholesky()
            .map(|ch| ch.solve(&rhs))
            .filter(|d| d.iter().all(|v| v.is_finite()));
        let scale = max_abs(tau).max(1.0);
        let (d, is_newton) = match newton_step {
            Some(d) => {
                let decrement = -g.iter().zip(d.iter()).map(|(a, b)| a * b).sum::<f64>();
                report.decrement = decrement;
                if decrement <= options.decrement_tolerance * cost.abs().max(1.0) {
                    if !exact {
                        // Only the exact Hessian here may declare convergence.
                        need_hessian = true;
                        continue;
                    }
                    report.last_step = d.amax() / scale;
                    report.status = SolveStatus::Converged;
                    break;
                }
                if d.norm() <= radius {
                    (d, true)
                } else {
                    match trust_region_step(h, &g, radius) {
                        Some(d) => (d, false),
                        None => {
                            report.status = SolveStatus::Stalled;
                            break;
                        }
                    }
                }
            }
            None if !exact => {
                // A reused Hessian that is no longer positive definite: form the
                // exact one here.
                need_hessian = true;
                continue;
            }
            None => match trust_region_step(h, &g, radius) {
                Some(d) => (d, false),
                None => {
                    report.status = SolveStatus::Stalled;
                    break;
                }
            },
        };
        let predicted = predicted_decrease(h, &g, &d);
        for i in 0..n {
            trial[i] = tau[i] + d[i];
        }
        let c_new = obj.value_gradient(&trial);
        let ratio = reduction_ratio(cost, c_new, predicted);
        let step_rel = d.amax() / scale;
        report.iterations += 1;
        report.last_step = step_rel;
        let dn = d.norm();
        tracing::trace!(
            iteration = report.iterations,
            cost,
            c_new,
            predicted,
            ratio,
            radius,
            step = dn,
            is_newton,
            exact,
            "trust-region step"
        );
        radius = next_radius(radius, ratio, dn, c_new.is_finite());
        if c_new.is_finite() && ratio > 1e-4 {
            let g_old = norm(&g);
            tau.copy_from_slice(&trial);
            cost = c_new;
            let y: Vec<f64> = obj
                .last_gradient()
                .iter()
                .zip(&g)
                .map(|(a, b)| a - b)
                .collect();
            g.copy_from_slice(obj.last_gradient());
            // A Hessian from the point just left (exact there) keeps serving while
            // its steps cut the gradient fast; otherwise form one here.
            need_hessian = !(ratio > 0.25 && norm(&g) <= REUSE_CONTRACTION * g_old);
            // Or a secant correction of the model, a few times between exact ones.
            if need_hessian
                && updates < options.quasi_newton_updates
                && bfgs_update(&mut curvature.matrix, &d, &y)
            {
                curvature.at.clear();
                need_hessian = false;
                updates += 1;
            }
            if is_newton && exact && step_rel <= options.step_tolerance {
                report.status = SolveStatus::Converged;
                break;
            }
            if is_newton && !exact && step_rel <= options.step_tolerance {
                need_hessian = true;
            }
        } else {
            // A rejected step: with a reused model the model is the suspect.
            need_hessian = !exact;
            if radius <= 1e-14 * scale {
                // Restore the sweep at the current torques.
                cost = obj.value_gradient(tau);
                g.copy_from_slice(obj.last_gradient());
                report.status = SolveStatus::Stalled;
                break;
            }
        }
    }
    if report.status != SolveStatus::Converged || obj.last_gradient().len() != n {
        // Make sure the workspace holds the returned point.
        cost = obj.value_gradient(tau);
        g.copy_from_slice(obj.last_gradient());
    }
    report.cost = cost;
    report.gradient_norm = norm(&g);
    if !cost.is_finite() || !report.gradient_norm.is_finite() {
        report.status = SolveStatus::Diverged;
    }
    report
}

/// The BFGS update of the model `h` for the step `s` and the gradient change `y`;
/// `false` (and `h` unchanged) where the curvature `y.s` is not clearly positive.
fn bfgs_update(h: &mut DMatrix<f64>, s: &DVector<f64>, y: &[f64]) -> bool {
    let y = DVector::from_column_slice(y);
    let ys = y.dot(s);
    let hs = &*h * s;
    let shs = s.dot(&hs);
    if !(ys > 1e-12 * y.norm() * s.norm() && shs > 0.0) {
        return false;
    }
    *h -= &hs * hs.transpose() / shs;
    *h += &y * y.transpose() / ys;
    true
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Where `|z + t p| = radius`, `t >= 0`.
fn to_boundary(z: &[f64], p: &[f64], radius: f64) -> f64 {
    let (a, b, c) = (dot(p, p), 2.0 * dot(z, p), dot(z, z) - radius * radius);
    if a <= 0.0 {
        return 0.0;
    }
    (-b + (b * b - 4.0 * a * c).max(0.0).sqrt()) / (2.0 * a)
}

/// Steihaug–Toint conjugate gradients on the trust-region subproblem: returns the step,
/// `H d`, and whether it stopped inside the region (an inexact Newton step).
fn steihaug(
    obj: &mut dyn Objective,
    x: &[f64],
    g: &[f64],
    radius: f64,
    tolerance: f64,
    max_iterations: usize,
) -> (Vec<f64>, Vec<f64>, bool) {
    let n = g.len();
    let mut z = vec![0.0; n];
    let mut hz = vec![0.0; n];
    let mut r = g.to_vec();
    let mut p: Vec<f64> = g.iter().map(|v| -v).collect();
    let mut hp = vec![0.0; n];
    let g_norm = norm(g);
    let mut rr = dot(&r, &r);
    for _ in 0..max_iterations {
        obj.hessian_vector(x, &p, &mut hp);
        let curvature = dot(&p, &hp);
        if curvature <= 0.0 || !curvature.is_finite() {
            let t = to_boundary(&z, &p, radius);
            for i in 0..n {
                z[i] += t * p[i];
                hz[i] += t * hp[i];
            }
            return (z, hz, false);
        }
        let alpha = rr / curvature;
        let next: Vec<f64> = z.iter().zip(&p).map(|(a, b)| a + alpha * b).collect();
        if norm(&next) >= radius {
            let t = to_boundary(&z, &p, radius);
            for i in 0..n {
                z[i] += t * p[i];
                hz[i] += t * hp[i];
            }
            return (z, hz, false);
        }
        z = next;
        for i in 0..n {
            hz[i] += alpha * hp[i];
            r[i] += alpha * hp[i];
        }
        let rr_new = dot(&r, &r);
        if rr_new.sqrt() <= tolerance * g_norm {
            return (z, hz, true);
        }
        let beta = rr_new / rr;
        rr = rr_new;
        for i in 0..n {
            p[i] = -r[i] + beta * p[i];
        }
    }
    (z, hz, true)
}

/// Trust-region Newton with Hessian-vector products (truncated CG), for problems too
/// large to form the Hessian; the same acceptance and stopping rules as
/// [`trust_region`], the CG forcing term tightening as the gradient falls.
fn truncated_newton(
    obj: &mut dyn Objective,
    tau: &mut [f64],
    options: &SolverOptions,
    start: Instant,
) -> SolveReport {
    let n = tau.len();
    let mut cost = obj.value_gradient(tau);
    let mut g: Vec<f64> = obj.last_gradient().to_vec();
    let g0 = norm(&g).max(1e-300);
    let mut report = SolveReport::started(cost, norm(&g));
    let mut radius = options.trust_radius.max(1e-3) * (n as f64).sqrt();
    let mut trial = vec![0.0; n];
    while report.iterations < options.max_iterations {
        if !cost.is_finite() || g.iter().any(|v| !v.is_finite()) {
            report.status = SolveStatus::Diverged;
            break;
        }
        if start.elapsed().as_secs_f64() > options.max_seconds {
            report.status = SolveStatus::MaxTime;
            break;
        }
        let forcing = (norm(&g) / g0).sqrt().clamp(1e-12, 0.1);
        let (d, hd, interior) = steihaug(obj, tau, &g, radius, forcing, 4 * n.min(250));
        let predicted = -(dot(&g, &d) + 0.5 * dot(&d, &hd));
        let decrement = -dot(&g, &d);
        report.decrement = decrement;
        let scale = max_abs(tau).max(1.0);
        let step_rel = max_abs(&d) / scale;
        if interior && decrement <= options.decrement_tolerance * cost.abs().max(1.0) {
            report.last_step = step_rel;
            report.status = SolveStatus::Converged;
            break;
        }
        for i in 0..n {
            trial[i] = tau[i] + d[i];
        }
        let c_new = obj.value_gradient(&trial);
        let ratio = reduction_ratio(cost, c_new, predicted);
        report.iterations += 1;
        report.last_step = step_rel;
        let dn = norm(&d);
        tracing::trace!(
            iteration = report.iterations,
            cost,
            c_new,
            ratio,
            radius,
            step = dn,
            interior,
            "truncated-Newton step"
        );
        radius = next_radius(radius, ratio, dn, c_new.is_finite());
        if c_new.is_finite() && ratio > 1e-4 {
            tau.copy_from_slice(&trial);
            cost = c_new;
            g.copy_from_slice(obj.last_gradient());
            if interior && step_rel <= options.step_tolerance {
                report.status = SolveStatus::Converged;
                break;
            }
        } else if radius <= 1e-14 * scale {
            report.status = SolveStatus::Stalled;
            break;
        }
    }
    // The workspace holds the returned point.
    cost = obj.value_gradient(tau);
    g.copy_from_slice(obj.last_gradient());
    report.cost = cost;
    report.gradient_norm = norm(&g);
    if !cost.is_finite() || !report.gradient_norm.is_finite() {
        report.status = SolveStatus::Diverged;
    }
    report
}
