//! The TOML file form of a scenario (docs/model.md "Scenarios") and its resolution into a
//! [`Scenario`].
//!
//! A file is a [`ScenarioFile`]: the same keys as [`Scenario`], one `[[arm]]` table per
//! arm, with some numbers the loader may derive:
//!
//! - per arm, **either** `angles = [q1, q2]` **or** `end_effector = [x, y]` (plus an
//!   optional `elbow = "positive" | "negative"`, default `"positive"`, meaning `q2 > q1`);
//!   the angles then follow by inverse kinematics (docs/model.md "The arm");
//! - `object.position`: if absent, the start at which the springs carry the object's
//!   weight, `r0 = (sum_i K_i)^{-1} (sum_i K_i p_ei - (0, M_o g))` (docs/model.md "Scenarios");
//! - `cost.position_reference.offset`: if absent, `r0`;
//! - `[mpc]`: if absent, `steps = 20`; `[plant]`: if absent, the model's object mass, no
//!   push, no noise (`plant.object_mass` defaults to `object.mass`, every noise figure
//!   to 0).
//!
//! Unknown keys are errors everywhere. [`Scenario::to_toml`] writes the fully resolved
//! form, which parses back to the identical scenario.

use serde::{Deserialize, Serialize};

use super::kinematics::{inverse_kinematics, weight_carrying_position};
use super::types::{
    ArmSpec, CostSpec, Elbow, HorizonSpec, LinkSpec, MpcSpec, NoiseSpec, ObjectSpec, PlantSpec,
    PushSpec, ReferenceSpec, Scenario, ServoSpec,
};
use super::validate::{
    invalid, validate_arm_count, validate_arm_parameters, validate_object_parameters,
};
use crate::error::{Error, Result};

fn default_gravity() -> f64 {
    9.81
}

fn default_period() -> f64 {
    1.0
}

/// A scenario as a TOML file holds it (docs/model.md "Scenarios"); see the module docs for what may
/// be left out. [`ScenarioFile::resolve`] turns it into a validated [`Scenario`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// A name for reports.
    pub name: String,
    /// Gravity `g` (m/s^2) along -y; default 9.81.
    #[serde(default = "default_gravity")]
    pub gravity: f64,
    /// Horizon and discretisation (docs/model.md "Discretisation").
    pub horizon: HorizonSpec,
    /// Cost (docs/model.md "The optimal control problem").
    pub cost: CostFile,
    /// The object (docs/model.md "The object").
    pub object: ObjectFile,
    /// The receding-horizon loop (docs/model.md "Receding horizon"); default `steps = 20`.
    #[serde(default)]
    pub mpc: MpcSpec,
    /// The plant of the loop (docs/model.md "Receding horizon"); default the model itself.
    #[serde(default)]
    pub plant: PlantFile,
    /// The arms (docs/model.md "The arm"), one `[[arm]]` table each. Missing means none, which
    /// validation rejects with a clear message.
    #[serde(rename = "arm", default)]
    pub arms: Vec<ArmFile>,
}

/// Cost weights and references of a file (docs/model.md "The optimal control problem"):
/// [`CostSpec`] with the position reference's offset optional.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostFile {
    /// `w_u`, weight of the motor torques.
    pub torque_weight: f64,
    /// `w_f`, weight of the force error.
    pub force_weight: f64,
    /// `w_r`, weight of the load position error.
    pub position_weight: f64,
    /// `f_m(t)`, the reference force on the object (N).
    pub force_reference: ReferenceSpec,
    /// `r_ref(t)`; its offset defaults to the object's start.
    pub position_reference: PositionReferenceFile,
}

/// `r_ref(t) = offset + amplitude sin(2 pi t / period)` with an optional offset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionReferenceFile {
    /// Constant part; if absent, the object's start `r0`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset: Option<[f64; 2]>,
    /// Amplitude of the sine; default 0.
    #[serde(default)]
    pub amplitude: [f64; 2],
    /// Period of the sine (s); default 1.
    #[serde(default = "default_period")]
    pub period: f64,
}

/// The object of a file (docs/model.md "The object"): [`ObjectSpec`] with the position optional.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectFile {
    /// Mass `M_o` (kg).
    pub mass: f64,
    /// Viscous friction `mu_o` (N s / m); default 0.
    #[serde(default)]
    pub friction: f64,
    /// Initial position `r0` (m); if absent, where the springs carry the weight.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<[f64; 2]>,
    /// Initial velocity (m/s); default 0.
    #[serde(default)]
    pub velocity: [f64; 2],
}

/// The plant of a file (docs/model.md "Receding horizon"): [`PlantSpec`] with the object mass optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct PlantFile {
    /// The plant's object mass (kg); if absent, `object.mass` (no mismatch).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_mass: Option<f64>,
    /// Pushes on the object (`[[plant.push]]`); none if absent.
    #[serde(default, rename = "push", skip_serializing_if = "Vec::is_empty")]
    pub pushes: Vec<PushSpec>,
    /// Measurement noise; none if absent.
    #[serde(default)]
    pub noise: NoiseSpec,
}

/// One arm of a file (docs/model.md "The arm"): [`ArmSpec`] with the initial angles given either
/// directly or through the end effector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmFile {
    /// Base position `b` (m).
    pub base: [f64; 2],
    /// Mirror sign `sigma`, +1 or -1.
    pub mirror: f64,
    /// Mounting angle `alpha` (rad); default 0.
    #[serde(default)]
    pub mounting_angle: f64,
    /// The two links, shoulder first.
    pub links: [LinkSpec; 2],
    /// Viscous friction on the absolute link rates; default 0.
    #[serde(default)]
    pub friction: [f64; 2],
    /// Spring stiffness `K` (N/m), rows.
    pub stiffness: [[f64; 2]; 2],
    /// Initial absolute link angles `q0` (rad); exclusive with `end_effector`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angles: Option<[f64; 2]>,
    /// Initial end-effector position (m), solved for the angles; exclusive with `angles`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_effector: Option<[f64; 2]>,
    /// Elbow solution for `end_effector`; default `positive` (`q2 > q1`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elbow: Option<Elbow>,
    /// Initial absolute link rates (rad/s); default 0.
    #[serde(default)]
    pub velocities: [f64; 2],
    /// Joint servo; default off.
    #[serde(default)]
    pub servo: ServoSpec,
}

/// Parses a scenario from TOML text, derives what was left out and validates it
/// (docs/model.md "Scenarios").
///
/// Errors: [`Error::ScenarioParse`] with toml's message (naming the key and line) for
/// invalid TOML, unknown keys, wrong types or missing keys; [`Error::Scenario`] naming
/// the field for every broken rule (see [`Scenario::validate`]) and for
/// `angles`/`end_effector` given both or neither, or an end effector out of reach.
pub fn parse_scenario(text: &str) -> Result<Scenario> {
    let file: ScenarioFile =
        toml::from_str(text).map_err(|err| Error::ScenarioParse(err.to_string()))?;
    file.resolve()
}

impl ScenarioFile {
    /// Derives the numbers left out (angles by inverse kinematics, the object's start,
    /// the position reference's offset) and validates the result (docs/model.md "Scenarios").
    pub fn resolve(&self) -> Result<Scenario> {
        validate_arm_count(self.arms.len())?;
        let arms = self
            .arms
            .iter()
            .enumerate()
            .map(|(index, arm)| resolve_arm(index, arm))
            .collect::<Result<Vec<_>>>()?;

        let object = &self.object;
        let position = match object.position {
            Some(position) => position,
            None => {
                validate_object_parameters(object.mass, object.friction, object.velocity)?;
                if !self.gravity.is_finite() {
                    return Err(invalid(
                        "gravity",
                        format!("must be a finite number, got {}", self.gravity),
                    ));
                }
                weight_carrying_position(&arms, object.mass, self.gravity).ok_or_else(|| {
                    invalid(
                        "object.position",
                        "cannot be derived: the arms' summed stiffness is singular",
                    )
                })?
            }
        };

        let reference = self.cost.position_reference;
        let scenario = Scenario {
            name: self.name.clone(),
            gravity: self.gravity,
            horizon: self.horizon,
            cost: CostSpec {
                torque_weight: self.cost.torque_weight,
                force_weight: self.cost.force_weight,
                position_weight: self.cost.position_weight,
                force_reference: self.cost.force_reference,
                position_reference: ReferenceSpec {
                    offset: reference.offset.unwrap_or(position),
                    amplitude: reference.amplitude,
                    period: reference.period,
                },
            },
            object: ObjectSpec {
                mass: object.mass,
                friction: object.friction,
                position,
                velocity: object.velocity,
            },
            mpc: self.mpc,
            plant: PlantSpec {
                object_mass: self.plant.object_mass.unwrap_or(object.mass),
                pushes: self.plant.pushes.clone(),
                noise: self.plant.noise,
            },
            arms,
        };
        scenario.validate()?;
        Ok(scenario)
    }
}

fn resolve_arm(index: usize, arm: &ArmFile) -> Result<ArmSpec> {
    let field = |name: &str| format!("arm[{index}].{name}");
    let mut spec = ArmSpec {
        base: arm.base,
        mirror: arm.mirror,
        mounting_angle: arm.mounting_angle,
        links: arm.links,
        friction: arm.friction,
        stiffness: arm.stiffness,
        // Provisional until the end effector has been solved for.
        angles: arm.angles.unwrap_or([0.0, 0.0]),
        velocities: arm.velocities,
        servo: arm.servo,
    };
    match (arm.angles, arm.end_effector) {
        (Some(_), Some(_)) => Err(invalid(
            field("end_effector"),
            "give either `angles` or `end_effector`, not both",
        )),
        (None, None) => Err(invalid(
            field("angles"),
            "missing: give either `angles` or `end_effector`",
        )),
        (Some(_), None) => {
            if arm.elbow.is_some() {
                return Err(invalid(
                    field("elbow"),
                    "only meaningful with `end_effector`, not with `angles`",
                ));
            }
            Ok(spec)
        }
        (None, Some(target)) => {
            validate_arm_parameters(index, &spec)?;
            if !target.iter().all(|x| x.is_finite()) {
                return Err(invalid(
                    field("end_effector"),
                    format!(
                        "must hold finite numbers, got [{}, {}]",
                        target[0], target[1]
                    ),
                ));
            }
            spec.angles = inverse_kinematics(&spec, target, arm.elbow.unwrap_or_default())
                .map_err(|reason| invalid(field("end_effector"), reason))?;
            Ok(spec)
        }
    }
}

impl Scenario {
    /// Writes the fully resolved form as TOML (docs/model.md "Scenarios"): every number explicit,
    /// arms in the `angles` form, floats with full precision, so that
    /// `parse_scenario(&s.to_toml()?) == Ok(s)` for every valid `s`.
    ///
    /// Errors: [`Error::Scenario`] if `horizon.intervals`, `horizon.substeps`,
    /// `mpc.steps` or `plant.noise.seed` does not fit TOML's 64-bit signed integers (a
    /// valid scenario's counts always fit; a seed above `i64::MAX` can only be set in code).
    pub fn to_toml(&self) -> Result<String> {
        for (name, value) in [
            ("horizon.intervals", self.horizon.intervals as u64),
            ("horizon.substeps", self.horizon.substeps as u64),
            ("mpc.steps", self.mpc.steps as u64),
            ("plant.noise.seed", self.plant.noise.seed),
        ] {
            if i64::try_from(value).is_err() {
                return Err(invalid(
                    name,
                    format!("{value} does not fit a TOML integer"),
                ));
            }
        }
        toml::to_string(self).map_err(|err| invalid("", format!("cannot write TOML: {err}")))
    }
}
