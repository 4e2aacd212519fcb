//! Scenarios (docs/model.md "Scenarios"): types, built-ins, TOML loading and validation.
//!
//! - `types.rs`: the resolved [`Scenario`], the only form the numerical core accepts;
//! - [`ScenarioFile`]: what a TOML file holds, with derivable numbers optional;
//!   [`parse_scenario`] parses, resolves and validates text, [`Scenario::to_toml`]
//!   writes the fully resolved form back;
//! - [`builtin`]: `dual-arm`, `dual-arm-paper`, `dual-arm-push`, `ring-N` (docs/model.md "Scenarios", "Receding horizon");
//! - [`Scenario::validate`]: every rule, errors naming the TOML path of the field;
//! - [`kinematics`]: plain `f64` kinematics and statics of docs/model.md "The arm" used to resolve
//!   and check scenarios (end effector, inverse kinematics, holding torque).
//!
//! No I/O: scenarios are parsed from `&str`; reading files is the binaries' job.

mod builtin;
mod file;
pub mod kinematics;
mod types;
mod validate;

pub use builtin::{builtin, dual_arm, dual_arm_paper, dual_arm_push, ring};
pub use file::{
    parse_scenario, ArmFile, CostFile, ObjectFile, PlantFile, PositionReferenceFile, ScenarioFile,
};
pub use kinematics::{end_effector, holding_torque, inverse_kinematics};
pub use types::*;
pub use validate::{MAX_ARMS, MAX_GRID_POINTS, MAX_STEPS, SYMMETRY_TOLERANCE};

impl Scenario {
    /// The initial guess of docs/model.md "Scenarios": per arm, the holding torque
    /// `tau_ff = B^{-1} (G(q0) - Jac(q0)^T K (r0 - p_e(q0)))` at the initial state, the
    /// same for every control interval (callers repeat it `horizon.intervals` times).
    pub fn initial_guess(&self) -> Vec<[f64; 2]> {
        self.arms
            .iter()
            .map(|arm| holding_torque(arm, self.object.position, self.gravity))
            .collect()
    }
}
