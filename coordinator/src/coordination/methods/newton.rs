//! `newton`: Newton–Krylov on `e(w) = 0` with price-only local problems (docs/model.md "Coordination"): GMRES
//! with tangent rounds to every subsystem, a trust radius and backtracking on `|S e|`.
//! The globalised step here is also `newton-krylov`'s.

use subsystem_node::local::LocalKind;

use super::{trial_error, CoordinationMethod, Iterate, Registration, Step};
use crate::coordination::linalg::{gmres, scaled_norm, sq};
use crate::coordination::method::Setting;
use crate::coordination::rounds::Rounds;
use crate::error::Result;

pub(crate) static REGISTRATION: Registration = Registration {
    name: "newton",
    help: "Newton–Krylov with price-only local problems (stationary points; may land on \
           a saddle of the centralised problem)",
    kind: LocalKind::PriceOnly,
    prices: true,
    uses: &[Setting::Krylov],
    start: |settings, _| Box::new(Newton::new(settings.krylov.unwrap_or(DEFAULT_KRYLOV))),
};

/// Largest Krylov subspace per outer iteration unless told otherwise.
pub(crate) const DEFAULT_KRYLOV: usize = 40;

/// Starting trust radius on the relative step `|d| / max(|w|, 1)`.
const START_RADIUS: f64 = 0.1;
const MIN_RADIUS: f64 = 1e-3;
const MAX_RADIUS: f64 = 1.0;
/// Growth of the radius after a full, capped step that paid off (measured over dual-arm
/// and ring-2..64: 4 saves 1-3 outer iterations against 2 and stays in the guess's
/// basin; 6 and a later Anderson switch send ring-2 to another KKT point, J +28%).
const GROWTH: f64 = 4.0;
/// Growth of the radius after a full, capped step that cut the error by less than a
/// tenth but by at least half what the linear model promised (measured: outer
/// iterations ring-10 13 -> 9, ring-3 15 -> 14, ring-40 15 -> 9, no other scenario's
/// changed; growing by [`GROWTH`] here sent `dual-arm-paper` wandering, stalled at
/// NSSE 0.5 instead of at a consistent point).
const MODEL_GROWTH: f64 = 2.0;

/// The loosest relative tolerance of GMRES once the error test is met. Far below it
/// (both `NSSE` figures under the tolerance squared) the step is computed only for the
/// step test: the part of it that GMRES leaves unresolved is at most `|P^-1| 1e-4 |e|`,
/// with `|e|` already below the tolerance, so below the tolerance for `|P^-1|` up to `1e4`.
const FLOOR_FORCING: f64 = 1e-4;

/// The forcing term of GMRES at `at`, whose error is `rho` times the stage's first:
/// Eisenstat–Walker-like, the relative error itself (measured: the square root cost
/// ring-4 two more outer iterations at the end). Once the error test is met, no tighter
/// than what brings the next error to a hundredth of the tolerance (a linear residual of
/// `eta |e|`, `|e|` about `sqrt(NSSE)`), and than [`FLOOR_FORCING`]. Measured in-process
/// (2026-12-25) on dual-arm and ring-2/3/4/5/6/8/10/16/40/64: the same iterations and `J`
/// (gaps to the centralised solve at most 3.2e-15), rounds 88 -> 77 on dual-arm,
/// 188 -> 150 on ring-16, 160 -> 145 on ring-64; the closed loop's warm steps on
/// dual-arm-push 43-59 rounds instead of 54-66, `J_cl` and the applied torques unchanged.
fn forcing_term(rho: f64, at: &Iterate<'_>) -> f64 {
    let forcing = rho.clamp(1e-10, 0.1);
    if at.error_met {
        forcing.max(FLOOR_FORCING.min(0.01 * at.tolerance / at.nsse.sqrt()))
    } else {
        forcing
    }
}

/// The Krylov budget, the trust radius (kept across continuation stages) and the error
/// of the stage's first iteration (the forcing term is relative to it).
pub(crate) struct Newton {
    krylov: usize,
    radius: f64,
    first_residual: Option<f64>,
}

impl CoordinationMethod for Newton {
    fn step(&mut self, at: &Iterate<'_>, rounds: &mut Rounds<'_>) -> Result<Step> {
        let residual = scaled_norm(at.e, at.scale);
        self.update(at, residual, rounds)
    }

    fn new_stage(&mut self) {
        self.first_residual = None;
    }
}

impl Newton {
    /// At the starting trust radius, with at most `krylov` Krylov vectors per update.
    pub(crate) fn new(krylov: usize) -> Self {
        Self {
            krylov,
            radius: START_RADIUS,
            first_residual: None,
        }
    }

    /// The trust radius on the relative step.
    pub(crate) fn radius(&self) -> f64 {
        self.radius
    }

    /// One globalised update from `at`, whose error is `residual = |S e|`.
    pub(crate) fn update(
        &mut self,
        at: &Iterate<'_>,
        residual: f64,
        rounds: &mut Rounds<'_>,
    ) -> Result<Step> {
        let rho = residual / *self.first_residual.get_or_insert(residual.max(1e-300));
        let forcing = forcing_term(rho, at);
        // The error test already met: what is left is the step test, and the error sits
        // at its rounding floor, where no step can lower it.
        let floor = at.error_met.then_some(at.tolerance);
        self.globalised(rounds, at.w, at.e, at.scale, forcing, floor)
    }

    /// GMRES on the scaled system `S (dF/dw - I) S^-1 d~ = -S e` to relative accuracy
    /// `forcing`, then backtracking on `|S e|` (each trial is a solve round).
    fn globalised(
        &mut self,
        rounds: &mut Rounds<'_>,
        w: &[f64],
        e: &[f64],
        scale: &[f64],
        forcing: f64,
        floor: Option<f64>,
    ) -> Result<Step> {
        rounds.check_solved_at(w)?;
        let max_step = self.radius;
        let b: Vec<f64> = e.iter().zip(scale).map(|(v, s)| -v * s).collect();
        let mut matvec = |vs: &[f64]| -> Result<Vec<f64>> {
            let v: Vec<f64> = vs.iter().zip(scale).map(|(x, s)| x / s).collect();
            let jv = rounds.tangent(&v)?;
            Ok(jv
                .iter()
                .zip(&v)
                .zip(scale)
                .map(|((a, b), s)| (a - b) * s)
                .collect())
        };
        let (ds, iterations, linear_residual) = gmres(&mut matvec, &b, forcing, self.krylov)?;
        let mut d: Vec<f64> = ds.iter().zip(scale).map(|(x, s)| x / s).collect();
        // Stay near the current predictions: the map is strongly nonlinear far out, and
        // other fixed points (other KKT points of the nonconvex problem) lie there.
        let cap = max_step * sq(w).sqrt().max(1.0);
        let d_norm = sq(&d).sqrt();
        let capped = d_norm > cap;
        if capped {
            d.iter_mut().for_each(|v| *v *= cap / d_norm);
        }
        let e_norm = scaled_norm(e, scale);
        // The decrease of |S e| that the linear model promises for the step taken: a
        // fraction `cap / |d|` of the GMRES step, whose own residual is `linear_residual`.
        let fraction = if capped { cap / d_norm } else { 1.0 };
        let promised = fraction * (1.0 - linear_residual).max(0.0) * e_norm;
        if let Some(tolerance) = floor {
            // At the error's rounding floor the Newton step is taken as it is: a step
            // within the tolerance ends the run (the driver's test) without another round,
            // a larger one is evaluated once, whatever that round's error (a line search
            // there would only halve the step against rounding noise).
            let trial: Vec<f64> = w.iter().zip(&d).map(|(a, b)| a + b).collect();
            if (sq(&d).sqrt() / sq(w).sqrt().max(1.0)) <= tolerance {
                return Ok(Step::to(trial));
            }
            let (responses, n_trial) = trial_error(rounds, &trial, scale)?;
            if n_trial.is_finite() {
                return Ok(Step::evaluated(trial, responses, n_trial));
            }
        }
        let mut t = 1.0;
        for _ in 0..8 {
            let trial: Vec<f64> = w.iter().zip(&d).map(|(a, b)| a + t * b).collect();
            let (responses, n_trial) = trial_error(rounds, &trial, scale)?;
            tracing::debug!(
                t,
                e_norm,
                n_trial,
                iterations,
                forcing,
                "newton-krylov line search"
            );
            if n_trial.is_finite() && (n_trial <= (1.0 - 1e-4 * t) * e_norm || e_norm <= 1e-300) {
                self.adapt_radius(t, capped, n_trial, e_norm, promised);
                return Ok(Step::evaluated(trial, responses, n_trial));
            }
            t *= 0.5;
        }
        self.radius = (self.radius * 0.25).max(MIN_RADIUS);
        // No decrease along the Newton direction: take the damped fixed-point step instead.
        let n = rounds.layout().arms as f64;
        Ok(Step::to(w.iter().zip(e).map(|(a, b)| a + b / n).collect()))
    }

    /// The trust radius on the relative step grows after full, capped steps that paid
    /// off (cut the error by a tenth, or by half what the linear model promised: a step
    /// held to a tenth of Newton's can promise only a tenth) and halves after
    /// backtracking to `t < 1`.
    fn adapt_radius(&mut self, t: f64, capped: bool, n_trial: f64, e_norm: f64, promised: f64) {
        if t == 1.0 && capped && n_trial <= 0.9 * e_norm {
            self.radius = (self.radius * GROWTH).min(MAX_RADIUS);
        } else if t == 1.0 && capped && e_norm - n_trial >= 0.5 * promised {
            self.radius = (self.radius * MODEL_GROWTH).min(MAX_RADIUS);
        } else if t < 1.0 {
            self.radius = (self.radius * 0.5).max(MIN_RADIUS);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at<'a>(error_met: bool, nsse: f64) -> Iterate<'a> {
        Iterate {
            iteration: 1,
            w: &[],
            e: &[],
            scale: &[],
            responses: &[],
            error_met,
            nsse,
            tolerance: 1e-12,
        }
    }

    #[test]
    fn gmres_is_held_tight_until_only_the_step_test_is_left() {
        // Far from the solution, and on the way down: the relative error, clamped.
        assert_eq!(forcing_term(0.5, &at(false, 1e-2)), 0.1);
        assert_eq!(forcing_term(3e-6, &at(false, 1e-9)), 3e-6);
        assert_eq!(forcing_term(1e-14, &at(false, 1e-20)), 1e-10);
        // The error test met: what brings the next error to a hundredth of the
        // tolerance, never tighter than before.
        let eta = forcing_term(1e-14, &at(true, 1e-14));
        assert!((eta - 1e-7).abs() <= 1e-21, "{eta}");
        assert_eq!(forcing_term(1e-6, &at(true, 1e-14)), 1e-6);
        let eta = forcing_term(1e-14, &at(true, 1e-20));
        assert!((eta - 1e-4).abs() <= 1e-18, "{eta}");
        let eta = forcing_term(1e-14, &at(true, 1e-18));
        assert!((eta - 1e-5).abs() <= 1e-19, "{eta}");
        // Far below it the step only has to show its size.
        assert_eq!(forcing_term(1e-14, &at(true, 1e-25)), FLOOR_FORCING);
        assert_eq!(forcing_term(1e-14, &at(true, 0.0)), FLOOR_FORCING);
        assert_eq!(forcing_term(1e-2, &at(true, 1e-25)), 1e-2);
    }
}
