//! `paper`: the paper's scheme, prices held at zero, price-only local problems. Without
//! `omega`, its printed rule `w <- w - eta P^T e` (as `gradient`, without prices); with
//! `omega`, the interaction-prediction iteration `w <- w + omega e`, which reaches the
//! consistent point (not the optimum).

use subsystem_node::local::LocalKind;

use super::{gradient, relaxation, CoordinationMethod, Iterate, Registration, Step};
use crate::coordination::method::Setting;
use crate::coordination::rounds::Rounds;
use crate::error::Result;

pub(crate) static REGISTRATION: Registration = Registration {
    name: "paper",
    help: "The paper's scheme: prices fixed at zero, the printed rule `w <- w - eta P^T e` \
           (with `--omega`: the fixed point `w <- w + omega e`, consistent, not optimal)",
    kind: LocalKind::PriceOnly,
    prices: false,
    uses: &[Setting::Omega],
    start: |settings, _| {
        Box::new(match settings.omega {
            None => Paper::Transposed,
            Some(omega) => Paper::FixedPoint { omega },
        })
    },
};

/// Which of the two rules.
pub(crate) enum Paper {
    /// `w <- w - eta P^T e`.
    Transposed,
    /// `w <- w + omega e`.
    FixedPoint {
        /// `omega`.
        omega: f64,
    },
}

impl CoordinationMethod for Paper {
    fn step(&mut self, at: &Iterate<'_>, rounds: &mut Rounds<'_>) -> Result<Step> {
        match *self {
            Self::Transposed => gradient::transposed_step(at, rounds),
            Self::FixedPoint { omega } => Ok(Step::to(relaxation::damped(at.w, at.e, omega))),
        }
    }
}
