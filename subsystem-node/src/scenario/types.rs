//! Scenario types: every number of docs/model.md "Scenarios", as read from (and written to) TOML.
//!
//! A [`ScenarioFile`] is what a TOML file holds; some numbers may be left for the
//! loader to derive (an arm's angles from its end effector by inverse kinematics, the
//! object's start from the springs carrying its weight, the position reference from the
//! object's start). [`Scenario`] is the validated, fully resolved form: every number is
//! there and has been checked, and it is the only form the numerical core accepts.

use serde::{Deserialize, Serialize};

/// One link of a two-link arm (docs/model.md "The arm").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSpec {
    /// Mass `m_j` (kg).
    pub mass: f64,
    /// Length `l_j` (m).
    pub length: f64,
    /// Distance `k_j` from the proximal joint to the centre of mass (m).
    pub com: f64,
    /// Moment of inertia `I_j` about the centre of mass (kg m^2).
    pub inertia: f64,
}

/// Joint PD servo around the initial angles (docs/model.md "The arm"); `kp = kd = 0` is the
/// open-loop arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ServoSpec {
    /// Proportional gain `kp` (N m / rad).
    pub kp: f64,
    /// Derivative gain `kd` (N m s / rad).
    pub kd: f64,
}

/// Which elbow solution the inverse kinematics picks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Elbow {
    /// `q2 > q1` (the ring arms of docs/model.md "Scenarios").
    #[default]
    Positive,
    /// `q2 < q1`.
    Negative,
}

/// A sinusoidal reference `offset + amplitude * sin(2 pi t / period)`, componentwise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSpec {
    /// Constant part (2-vector).
    pub offset: [f64; 2],
    /// Amplitude of the sine (2-vector).
    #[serde(default)]
    pub amplitude: [f64; 2],
    /// Period of the sine (s).
    #[serde(default = "one")]
    pub period: f64,
}

fn one() -> f64 {
    1.0
}

fn gravity() -> f64 {
    9.81
}

/// Horizon and discretisation (docs/model.md "Discretisation").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HorizonSpec {
    /// Number of control intervals `N`.
    pub intervals: usize,
    /// Length `T` of one control interval (s).
    pub interval: f64,
    /// RK4 substeps `s` per control interval.
    pub substeps: usize,
}

/// Cost weights and references (docs/model.md "The optimal control problem").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostSpec {
    /// `w_u`, weight of the motor torques.
    pub torque_weight: f64,
    /// `w_f`, weight of the force error `f_ext - f_m`.
    pub force_weight: f64,
    /// `w_r`, weight of the load position error `r - r_ref`.
    pub position_weight: f64,
    /// `f_m(t)`, the reference force on the object (N).
    pub force_reference: ReferenceSpec,
    /// `r_ref(t)`; in a file its `offset` may be left out and then is the object's start.
    pub position_reference: ReferenceSpec,
}

/// The object (docs/model.md "The object"), resolved.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Mass `M_o` (kg).
    pub mass: f64,
    /// Viscous friction `mu_o` (N s / m).
    #[serde(default)]
    pub friction: f64,
    /// Initial position `r0` (m).
    pub position: [f64; 2],
    /// Initial velocity (m/s).
    #[serde(default)]
    pub velocity: [f64; 2],
}

/// One arm (docs/model.md "The arm"), resolved.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSpec {
    /// Base position `b` (m).
    pub base: [f64; 2],
    /// Mirror sign `sigma`, +1 or -1.
    pub mirror: f64,
    /// Mounting angle `alpha` (rad).
    #[serde(default)]
    pub mounting_angle: f64,
    /// The two links, shoulder first.
    pub links: [LinkSpec; 2],
    /// Viscous friction `mu_1, mu_2` on the absolute link rates (N m s / rad).
    #[serde(default)]
    pub friction: [f64; 2],
    /// Spring stiffness `K` (N/m), symmetric positive definite, rows.
    pub stiffness: [[f64; 2]; 2],
    /// Initial absolute link angles `q0` (rad).
    pub angles: [f64; 2],
    /// Initial absolute link rates (rad/s).
    #[serde(default)]
    pub velocities: [f64; 2],
    /// Joint servo.
    #[serde(default)]
    pub servo: ServoSpec,
}

/// A validated, fully resolved scenario: the only form the numerical core accepts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// A name for reports.
    pub name: String,
    /// Gravity `g` (m/s^2), acting along -y.
    #[serde(default = "gravity")]
    pub gravity: f64,
    /// Horizon and discretisation.
    pub horizon: HorizonSpec,
    /// Cost.
    pub cost: CostSpec,
    /// The object.
    pub object: ObjectSpec,
    /// The arms, `m - 1 >= 1` of them.
    #[serde(rename = "arm")]
    pub arms: Vec<ArmSpec>,
}
