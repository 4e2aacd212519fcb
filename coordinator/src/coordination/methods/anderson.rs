//! `anderson`: Anderson acceleration (depth 10 by default) of the damped fixed-point map
//! `G(w) = w + omega e(w)` (`omega = 1/n` by default), object-aware local problems; one
//! solve round per iteration.

use subsystem_node::local::LocalKind;

use super::{CoordinationMethod, Iterate, Registration, Step};
use crate::coordination::linalg::Anderson;
use crate::coordination::method::Setting;
use crate::coordination::rounds::Rounds;
use crate::error::Result;

/// History depth unless told otherwise.
pub(crate) const DEFAULT_DEPTH: usize = 10;

pub(crate) static REGISTRATION: Registration = Registration {
    name: "anderson",
    help: "Anderson acceleration (depth 10 by default) of the damped map `w + omega e` \
           (omega 1/n by default), object-aware local problems",
    kind: LocalKind::ObjectAware,
    prices: true,
    uses: &[Setting::Depth, Setting::Omega, Setting::Continuation],
    start: |settings, arms| {
        Box::new(AndersonIteration::new(
            settings.depth.unwrap_or(DEFAULT_DEPTH),
            settings.omega.unwrap_or(1.0 / arms as f64),
        ))
    },
};

/// The history of the iterates of this continuation stage, and the damping.
pub(crate) struct AndersonIteration {
    history: Anderson,
    depth: usize,
    omega: f64,
}

impl AndersonIteration {
    /// No history yet.
    pub(crate) fn new(depth: usize, omega: f64) -> Self {
        Self {
            history: Anderson::new(depth),
            depth,
            omega,
        }
    }
}

impl CoordinationMethod for AndersonIteration {
    fn step(&mut self, at: &Iterate<'_>, _: &mut Rounds<'_>) -> Result<Step> {
        let g: Vec<f64> = at.e.iter().map(|v| self.omega * v).collect();
        Ok(Step::to(self.history.next(at.w, &g, at.scale)))
    }

    fn new_stage(&mut self) {
        self.history = Anderson::new(self.depth);
    }
}
