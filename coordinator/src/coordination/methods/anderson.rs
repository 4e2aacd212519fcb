//! `anderson`: Anderson acceleration (depth 10 by default) of the damped fixed-point map
//! `G(w) = w + omega e(w)` (`omega = 1/n` by default), object-aware local problems; one
//! solve round per iteration.

use super::{CoordinationMethod, Iterate, Step};
use crate::coordination::linalg::Anderson;
use crate::coordination::rounds::Rounds;
use crate::error::Result;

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
