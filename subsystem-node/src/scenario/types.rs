//! Scenario types: every number of docs/model.md "Scenarios" and of the closed loop ("Receding horizon"), as read from
//! (and written to) TOML.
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

/// The receding-horizon loop (docs/model.md "Receding horizon").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MpcSpec {
    /// Closed-loop steps `K` (one control interval `T` each): what `launch mpc` runs
    /// unless told otherwise.
    #[serde(default = "default_steps")]
    pub steps: usize,
}

/// Closed-loop steps of a scenario that does not say (docs/model.md "Receding horizon": every built-in states 20).
pub const DEFAULT_STEPS: usize = 20;

fn default_steps() -> usize {
    DEFAULT_STEPS
}

impl Default for MpcSpec {
    fn default() -> Self {
        Self {
            steps: DEFAULT_STEPS,
        }
    }
}

/// A push on the object (docs/model.md "Receding horizon"): the force `force` (N) added to the plant object's
/// force balance on the plant's fine steps `j` with
/// `round(start/h) <= j < round((start + duration)/h)` (see [`PushSpec::fine_steps`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PushSpec {
    /// When the push begins (s, from the loop's start).
    pub start: f64,
    /// How long it lasts (s).
    pub duration: f64,
    /// The force on the object (N).
    pub force: [f64; 2],
}

impl PushSpec {
    /// The plant's fine steps the push acts on, `first .. end` (docs/model.md "Receding horizon"): `first =
    /// round(start/h)`, `end = round((start + duration)/h)`, rounding half away from
    /// zero, for the fine step `h` (s). Saturates at `usize::MAX` for pushes beyond any
    /// loop.
    pub fn fine_steps(&self, step: f64) -> std::ops::Range<usize> {
        // `as` saturates (and maps NaN to 0); validation has ruled out both.
        let first = (self.start / step).round() as usize;
        let end = ((self.start + self.duration) / step).round() as usize;
        first..end
    }
}

/// Standard deviations of the measurement noise (docs/model.md "Receding horizon"), zero-mean Gaussian on the
/// measured state, drawn by the plant from `seed`. Zero everywhere: no noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct NoiseSpec {
    /// Seed of the plant's noise generator.
    #[serde(default)]
    pub seed: u64,
    /// On every arm's measured angles `q1, q2` (rad).
    #[serde(default)]
    pub arm_angles: f64,
    /// On every arm's measured rates `w1, w2` (rad/s).
    #[serde(default)]
    pub arm_velocities: f64,
    /// On the object's measured position `r` (m).
    #[serde(default)]
    pub object_position: f64,
    /// On the object's measured velocity `v` (m/s).
    #[serde(default)]
    pub object_velocity: f64,
}

/// How the plant of the closed loop differs from the controller's model (docs/model.md "Receding horizon").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSpec {
    /// The plant's object mass (kg); the model's `object.mass` unless a file says
    /// otherwise (a mass mismatch).
    pub object_mass: f64,
    /// Pushes on the object, any number (`[[plant.push]]`); none by default.
    #[serde(default, rename = "push", skip_serializing_if = "Vec::is_empty")]
    pub pushes: Vec<PushSpec>,
    /// Measurement noise.
    #[serde(default)]
    pub noise: NoiseSpec,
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
    /// The receding-horizon loop (docs/model.md "Receding horizon").
    pub mpc: MpcSpec,
    /// The plant of the loop (docs/model.md "Receding horizon").
    pub plant: PlantSpec,
    /// The arms, `m - 1 >= 1` of them.
    #[serde(rename = "arm")]
    pub arms: Vec<ArmSpec>,
}
