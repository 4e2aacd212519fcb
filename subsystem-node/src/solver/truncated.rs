//! Trust-region Newton with Hessian-vector products only (Steihaug–Toint CG), for
//! problems too large to form the Hessian.

use std::time::Instant;

use super::{
    dot, finish, interrupted, max_abs, next_radius, norm, reduction_ratio, Objective, SolveReport,
    SolveStatus, SolverOptions,
};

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
pub(super) fn truncated_newton(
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
        if let Some(status) = interrupted(cost, &g, start, options) {
            report.status = status;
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
    finish(report, cost, &g)
}
