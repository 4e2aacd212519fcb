//! `relaxation`: the damped fixed-point iteration `w <- w + omega e` with object-aware
//! local problems (`omega = 1/n` by default).

use subsystem_node::local::LocalKind;

use super::{CoordinationMethod, Iterate, Registration, Step};
use crate::coordination::method::Setting;
use crate::coordination::rounds::Rounds;
use crate::error::Result;

pub(crate) static REGISTRATION: Registration = Registration {
    name: "relaxation",
    help: "Damped fixed-point iteration `w <- w + omega e` (omega 1/n by default), \
           object-aware local problems",
    kind: LocalKind::ObjectAware,
    prices: true,
    uses: &[Setting::Omega, Setting::Continuation],
    start: |settings, arms| {
        Box::new(Relaxation {
            omega: settings.omega.unwrap_or(1.0 / arms as f64),
        })
    },
};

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
