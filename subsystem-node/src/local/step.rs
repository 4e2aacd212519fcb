//! A local problem across the steps of the closed loop (docs/model.md "Receding horizon"): each step it is told
//! its new measured initial state and moves its references on to the step's time, and
//! it keeps what serves the next solve: its torques, shifted by one interval (the warm
//! start of docs/model.md "Receding horizon" step 2), and its last exact Hessian as the first model of the next
//! solve (exact at no point of the new problem, so convergence still waits for a
//! Hessian formed there).

use super::{LocalKind, LocalProblem, Stage, Subsystem};
use crate::error::{Error, Result};
use crate::receding::{shift_torques, Measurement};

impl LocalProblem {
    /// The closed-loop step the local problem is at (0 before the first
    /// [`Self::begin_step`], and in every open-loop run).
    pub fn step(&self) -> usize {
        self.step
    }

    /// Starts closed-loop step `step` from `measurement` (what this subsystem receives
    /// of the measured state, [`Measurement::of`]): the local problem's horizon starts
    /// there, its references are those of the step's time, its servo keeps the
    /// scenario's set point, its torques are shifted by `step - self.step()` intervals
    /// (none for the same step again: a restarted node's guess, constant over the
    /// intervals, is unchanged by any shift), its continuation stage goes back to the
    /// plain problem's stage 0 (each step's coordination starts its own stages), and
    /// its kept Hessian stays the next solve's first model.
    ///
    /// Errors, with nothing changed: [`Error::Step`] for a missing part of the
    /// measurement or a step before the current one, [`Error::NonFinite`] for a
    /// non-finite measurement (both naming the subsystem).
    pub fn begin_step(&mut self, step: usize, measurement: &Measurement) -> Result<()> {
        let who = self.subsystem;
        if step < self.step {
            return Err(Error::Step(format!(
                "{who}: step {step} after step {}",
                self.step
            )));
        }
        let missing = |what: &str| Error::Step(format!("{who}: step {step} needs {what}"));
        let arm = match who {
            Subsystem::Arm(a) => Some((
                a,
                measurement
                    .arm
                    .ok_or_else(|| missing("its measured state"))?,
            )),
            Subsystem::Object => None,
        };
        let needs_object = who == Subsystem::Object || self.kind == LocalKind::ObjectAware;
        let object = if needs_object {
            Some(
                measurement
                    .object
                    .ok_or_else(|| missing("the object's measured state"))?,
            )
        } else {
            None
        };
        // Check on a copy, so that an error changes nothing.
        let mut problem = self.problem.clone();
        problem.set_step(step);
        if let Some((a, x)) = arm {
            problem.set_arm_state(a, x)?;
        }
        if let Some(x) = object {
            problem.set_object_state(x)?;
        }
        self.ocp.set_models(&problem)?;
        self.problem = problem;
        // After N - 1 shifts every interval holds the last one: more change nothing.
        let shifts = (step - self.step).min(self.problem.intervals);
        if !self.tau.is_empty() {
            for _ in 0..shifts {
                shift_torques(&mut self.tau, self.problem.intervals)?;
            }
        }
        self.set_proximal(None)?;
        self.stage = Stage::default();
        self.curvature.at.clear();
        self.factors = None;
        self.step = step;
        Ok(())
    }
}
