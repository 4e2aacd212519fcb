//! `newton-krylov` (the default): Newton–Krylov on `e(w) = 0` with object-aware local
//! problems, GMRES on `(dF/dw - I) d = -e` with Jacobian-vector products that the arms
//! compute (implicit differentiation of their local solves), a trust radius and
//! backtracking on `|S e|` (the step of [`Newton`]); where Newton's last step cut the
//! error by less than a fifth, the Anderson step competes with Newton's (one more solve
//! round).

use subsystem_node::local::LocalKind;

use super::newton::{Newton, DEFAULT_KRYLOV};
use super::{trial_error, CoordinationMethod, Iterate, Registration, Step};
use crate::coordination::linalg::{scaled_norm, sq, Anderson};
use crate::coordination::method::Setting;
use crate::coordination::rounds::Rounds;
use crate::error::Result;

pub(crate) static REGISTRATION: Registration = Registration {
    name: "newton-krylov",
    help: "Newton–Krylov on the object-aware map (GMRES on tangent rounds, 40 Krylov \
           vectors by default); where Newton's last step cut the error by less than a \
           fifth, an Anderson step competes",
    kind: LocalKind::ObjectAware,
    prices: true,
    uses: &[Setting::Krylov, Setting::Continuation],
    start: |settings, _| {
        Box::new(NewtonKrylov::new(
            settings.krylov.unwrap_or(DEFAULT_KRYLOV),
        ))
    },
};

/// In an iteration whose error is more than this fraction of the previous one,
/// Newton–Krylov's Anderson step competes with its Newton step (measured with an
/// Anderson step taken outright: 0.5 and 0.8 both converge on dual-arm and ring-4/8/16,
/// 0.8 in fewer iterations; 0.9 lets ring-8 crawl for 50 iterations).
const ANDERSON_SWITCH: f64 = 0.8;

/// Where the two compete, Newton's step is taken only if its error is below this
/// fraction of the Anderson step's (measured at the first competition: Newton's error
/// 0.54 of Anderson's on ring-4, where Newton is the better step, and 0.98 on ring-8,
/// where taking it costs 4 more outer iterations).
const NEWTON_MARGIN: f64 = 0.75;

/// Depth of the Anderson history (of every iterate, Newton's included).
const DEPTH: usize = 10;

/// Newton's state, the Anderson history of this continuation stage and the last
/// iteration's error.
pub(crate) struct NewtonKrylov {
    newton: Newton,
    anderson: Anderson,
    last_residual: Option<f64>,
}

impl NewtonKrylov {
    /// At the starting trust radius, with at most `krylov` Krylov vectors per update.
    pub(crate) fn new(krylov: usize) -> Self {
        Self {
            newton: Newton::new(krylov),
            anderson: Anderson::new(DEPTH),
            last_residual: None,
        }
    }
}

impl CoordinationMethod for NewtonKrylov {
    fn step(&mut self, at: &Iterate<'_>, rounds: &mut Rounds<'_>) -> Result<Step> {
        let residual = scaled_norm(at.e, at.scale);
        // Newton's last step cut the error by less than a fifth: the Anderson step (whose
        // history holds every iterate, Newton's included) competes with this
        // iteration's Newton step.
        let compete = !at.error_met
            && self
                .last_residual
                .is_some_and(|last| residual > ANDERSON_SWITCH * last);
        let arms = rounds.layout().arms;
        let damped: Vec<f64> = at.e.iter().map(|v| v / arms as f64).collect();
        let candidate = if compete {
            Some(self.anderson.next(at.w, &damped, at.scale))
        } else {
            self.anderson.remember(at.w, &damped);
            None
        };
        self.last_residual = Some(residual);
        // The trust radius holds for the Anderson step too.
        let cap = self.newton.radius() * sq(at.w).sqrt().max(1.0);
        let newton = self.newton.update(at, residual, rounds)?;
        match candidate {
            Some(candidate) => against_newton(rounds, at, candidate, cap, newton, residual),
            None => Ok(newton),
        }
    }

    fn new_stage(&mut self) {
        self.newton.new_stage();
        self.anderson = Anderson::new(DEPTH);
        self.last_residual = None;
    }
}

/// The Anderson step `candidate` (held to the trust radius `cap` around `at.w`) against
/// Newton's `newton`: one solve round at the candidate, and Newton's step is kept only if
/// its error is below [`NEWTON_MARGIN`] of Anderson's. A Newton step whose line search
/// found no decrease (the damped fixed-point step, not evaluated) counts as the current
/// error `residual` over the margin: it loses only to an Anderson step that lowers it.
fn against_newton(
    rounds: &mut Rounds<'_>,
    at: &Iterate<'_>,
    mut candidate: Vec<f64>,
    cap: f64,
    newton: Step,
    residual: f64,
) -> Result<Step> {
    let w = at.w;
    let d = sq(&candidate
        .iter()
        .zip(w)
        .map(|(a, b)| a - b)
        .collect::<Vec<_>>())
    .sqrt();
    if d > cap {
        for (n, o) in candidate.iter_mut().zip(w) {
            *n = o + (*n - o) * cap / d;
        }
    }
    let (responses, n_anderson) = trial_error(rounds, &candidate, at.scale)?;
    let n_newton = newton.error.unwrap_or(residual / NEWTON_MARGIN);
    tracing::debug!(
        n_anderson,
        n_newton,
        "the Anderson step competes with Newton's"
    );
    Ok(if n_anderson * NEWTON_MARGIN < n_newton {
        Step::evaluated(candidate, responses, n_anderson)
    } else if newton.responses.is_some() {
        // The subsystems last solved at the candidate, and tangents linearise at a
        // subsystem's last solution: solve at Newton's point again, or the next
        // iteration's Krylov solve differentiates the map at the losing candidate (on
        // ring-3 that gave directions along which the error grew from the first
        // halving to the eighth).
        let (responses, error) = trial_error(rounds, &newton.w, at.scale)?;
        Step::evaluated(newton.w, responses, error)
    } else {
        newton
    })
}
