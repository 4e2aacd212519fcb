//! Newton on a stationary point with a backtracking search, and the paper's fixed-step
//! gradient method.

use nalgebra::{DMatrix, DVector};
use std::time::Instant;

use super::{
    begin, finish, interrupted, max_abs, norm, Objective, SolveReport, SolveStatus, SolverOptions,
};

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

pub(super) fn newton(
    obj: &mut dyn Objective,
    tau: &mut [f64],
    options: &SolverOptions,
    stationary: bool,
    start: Instant,
) -> SolveReport {
    let n = tau.len();
    let mut h = DMatrix::zeros(n, n);
    let mut trial = vec![0.0; n];
    let (mut cost, mut g, mut report) = begin(obj, tau);
    if n == 0 {
        return report;
    }
    while report.iterations < options.max_iterations {
        if let Some(status) = interrupted(cost, &g, start, options) {
            report.status = status;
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
    finish(report, cost, &g)
}

pub(super) fn gradient(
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
