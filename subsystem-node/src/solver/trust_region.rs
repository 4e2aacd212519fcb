//! Trust-region Newton with the exact Hessian (the Moré–Sorensen step where the Newton
//! step does not do), its model carried by [`Curvature`] and BFGS corrections.

use nalgebra::{DMatrix, DVector};
use std::time::Instant;

use super::{
    begin, finish, interrupted, max_abs, next_radius, norm, reduction_ratio, Curvature, Objective,
    SolveReport, SolveStatus, SolverOptions, REUSE_CONTRACTION,
};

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

pub(super) fn trust_region(
    obj: &mut dyn Objective,
    tau: &mut [f64],
    options: &SolverOptions,
    start: Instant,
    curvature: &mut Curvature,
) -> SolveReport {
    let n = tau.len();
    let mut trial = vec![0.0; n];
    let (mut cost, mut g, mut report) = begin(obj, tau);
    if n == 0 {
        return report;
    }
    let mut radius = options.trust_radius.max(1e-3) * (n as f64).sqrt();
    // A Hessian from an earlier solve is a model to start with, not a fresh one.
    let mut need_hessian = !curvature.fits(n);
    let mut updates = 0usize;
    while report.iterations < options.max_iterations {
        if let Some(status) = interrupted(cost, &g, start, options) {
            report.status = status;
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
                } else if let Some(d) = trust_region_step(h, &g, radius) {
                    (d, false)
                } else {
                    report.status = SolveStatus::Stalled;
                    break;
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
            if is_newton && step_rel <= options.step_tolerance {
                if exact {
                    report.status = SolveStatus::Converged;
                    break;
                }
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
    finish(report, cost, &g)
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
