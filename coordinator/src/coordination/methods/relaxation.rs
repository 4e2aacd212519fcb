//! `relaxation`: the damped fixed-point iteration `w <- w + omega e` with object-aware
//! local problems (`omega = 1/n` by default).

use super::{CoordinationMethod, Iterate, Step};
use crate::coordination::rounds::Rounds;
use crate::error::Result;

/// The damping `omega`.
pub(crate) struct Relaxation {
    pub omega: f64,
}

impl CoordinationMethod for Relaxation {
    fn step(&mut self, at: &Iterate<'_>, _: &mut Rounds<'_>) -> Result<Step> {
        Ok(Step::to(damped(at.w, at.e, self.omega)))
    }
}

/// `w + omega e`.
pub(crate) fn damped(w: &[f64], e: &[f64], omega: f64) -> Vec<f64> {
    let g: Vec<f64> = e.iter().map(|v| omega * v).collect();
    w.iter().zip(&g).map(|(a, b)| a + b).collect()
}
