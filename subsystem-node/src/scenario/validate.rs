//! Scenario validation (docs/model.md: "The arm", "The object", "Discretisation", "The optimal
//! control problem", "Scenarios"): every rule returns [`Error::Scenario`] whose `field` is the TOML
//! path of the offending entry, for example `arm[1].links[0].mass`, `horizon.substeps`,
//! `object.mass`.
//!
//! Arm and link indices in these paths are **0-based** (`arm[0]` is the first `[[arm]]`
//! table of the file, docs/model.md's arm `i = 1`).

use super::types::{
    ArmSpec, CostSpec, HorizonSpec, LinkSpec, MpcSpec, NoiseSpec, ObjectSpec, PlantSpec, PushSpec,
    ReferenceSpec, Scenario, ServoSpec,
};
use crate::error::{Error, Result};

/// Most arms a scenario may have: what a scenario can describe. Whether a run of it fits
/// is the resource guard's to say, before any work: its processes against the machine's
/// available memory ([`crate::memory`]) and, over processes, one process per arm against
/// the launcher's process limit (128 by default).
pub const MAX_ARMS: usize = 1000;

/// Most integration grid points per subsystem, `intervals * substeps`: a bound on what
/// loading a scenario allocates before the resource guard runs (the problem's two
/// references, 32 bytes per sample, at most 128 MiB here), so that the guard's estimate
/// ([`crate::memory`]) is what refuses, with the estimate and the field, a valid scenario
/// too large for the machine: at this limit one arm's sweeps alone need about 19 GB, and
/// its dense matrices grow with `intervals^2` on top.
pub const MAX_GRID_POINTS: usize = 1_000_000;

/// Most closed-loop steps a scenario may ask for (docs/model.md "Receding horizon"; with the default `T = 0.1 s`,
/// a loop of 10 000 s).
pub const MAX_STEPS: usize = 100_000;

/// Relative tolerance of the stiffness symmetry check: `|K12 - K21| <= tol * |K|`, with
/// `|K|` the largest absolute entry.
pub const SYMMETRY_TOLERANCE: f64 = 1e-12;

pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Error {
    Error::Scenario {
        field: field.into(),
        reason: reason.into(),
    }
}

fn finite(field: &str, x: f64) -> Result<()> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, format!("must be a finite number, got {x}")))
    }
}

fn finite2(field: &str, v: [f64; 2]) -> Result<()> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must hold finite numbers, got [{}, {}]", v[0], v[1]),
        ))
    }
}

fn positive(field: &str, x: f64) -> Result<()> {
    finite(field, x)?;
    if x > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, format!("must be positive, got {x}")))
    }
}

fn non_negative(field: &str, x: f64) -> Result<()> {
    finite(field, x)?;
    if x >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, format!("must be >= 0, got {x}")))
    }
}

fn non_negative2(field: &str, v: [f64; 2]) -> Result<()> {
    finite2(field, v)?;
    if v.iter().all(|&x| x >= 0.0) {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be >= 0, got [{}, {}]", v[0], v[1]),
        ))
    }
}

impl Scenario {
    /// Checks every rule of a resolved scenario (docs/model.md "The arm" .. "The optimal control
    /// problem", "Scenarios"); the error's `field` is the TOML path of the first offending entry
    /// (arm indices 0-based).
    ///
    /// Rules: a non-empty name; finite gravity (0 allowed); 1 to [`MAX_ARMS`] arms; every
    /// number finite; masses, lengths, inertias, interval count and length, substeps and
    /// reference periods positive; `0 < com <= length`; mirror exactly `+1` or `-1`;
    /// friction, servo gains and weights `>= 0`; stiffness symmetric and positive
    /// definite; `intervals * substeps <= MAX_GRID_POINTS`; the closed loop's rules
    /// (docs/model.md "Receding horizon"): 1 to [`MAX_STEPS`] steps with `steps * substeps <= MAX_GRID_POINTS`, a
    /// positive plant object mass, pushes with a start `>= 0`, a positive duration that
    /// covers at least one fine step and a finite force, noise deviations `>= 0`.
    pub fn validate(&self) -> Result<()> {
        if self.name.trim().is_empty() {
            return Err(invalid("name", "must not be empty"));
        }
        finite("gravity", self.gravity)?;
        validate_horizon(&self.horizon)?;
        validate_cost(&self.cost)?;
        validate_object(&self.object)?;
        validate_arm_count(self.arms.len())?;
        for (index, arm) in self.arms.iter().enumerate() {
            validate_arm(index, arm)?;
        }
        validate_mpc(&self.mpc, &self.horizon)?;
        validate_plant(&self.plant, &self.horizon)
    }
}

pub(crate) fn validate_arm_count(count: usize) -> Result<()> {
    if count == 0 {
        return Err(invalid("arm", "a scenario needs at least one [[arm]]"));
    }
    if count > MAX_ARMS {
        return Err(invalid(
            "arm",
            format!("{count} arms; at most {MAX_ARMS} are supported"),
        ));
    }
    Ok(())
}

pub(crate) fn validate_horizon(horizon: &HorizonSpec) -> Result<()> {
    if horizon.intervals == 0 {
        return Err(invalid("horizon.intervals", "must be positive, got 0"));
    }
    positive("horizon.interval", horizon.interval)?;
    if horizon.substeps == 0 {
        return Err(invalid("horizon.substeps", "must be positive, got 0"));
    }
    match horizon.intervals.checked_mul(horizon.substeps) {
        Some(points) if points <= MAX_GRID_POINTS => Ok(()),
        _ => Err(invalid(
            "horizon.substeps",
            format!(
                "intervals * substeps = {} * {} exceeds {MAX_GRID_POINTS} grid points",
                horizon.intervals, horizon.substeps
            ),
        )),
    }
}

pub(crate) fn validate_reference(field: &str, reference: &ReferenceSpec) -> Result<()> {
    finite2(&format!("{field}.offset"), reference.offset)?;
    finite2(&format!("{field}.amplitude"), reference.amplitude)?;
    positive(&format!("{field}.period"), reference.period)
}

pub(crate) fn validate_cost(cost: &CostSpec) -> Result<()> {
    non_negative("cost.torque_weight", cost.torque_weight)?;
    non_negative("cost.force_weight", cost.force_weight)?;
    non_negative("cost.position_weight", cost.position_weight)?;
    validate_reference("cost.force_reference", &cost.force_reference)?;
    validate_reference("cost.position_reference", &cost.position_reference)
}

/// The object's mass and friction (what the loader needs before deriving its start).
pub(crate) fn validate_object_parameters(
    mass: f64,
    friction: f64,
    velocity: [f64; 2],
) -> Result<()> {
    positive("object.mass", mass)?;
    non_negative("object.friction", friction)?;
    finite2("object.velocity", velocity)
}

pub(crate) fn validate_object(object: &ObjectSpec) -> Result<()> {
    validate_object_parameters(object.mass, object.friction, object.velocity)?;
    finite2("object.position", object.position)
}

fn validate_link(prefix: &str, link: &LinkSpec) -> Result<()> {
    positive(&format!("{prefix}.mass"), link.mass)?;
    positive(&format!("{prefix}.length"), link.length)?;
    positive(&format!("{prefix}.inertia"), link.inertia)?;
    let com = format!("{prefix}.com");
    positive(&com, link.com)?;
    if link.com > link.length {
        return Err(invalid(
            com,
            format!(
                "must lie on the link, 0 < com <= length = {}, got {}",
                link.length, link.com
            ),
        ));
    }
    Ok(())
}

fn validate_stiffness(field: &str, k: [[f64; 2]; 2]) -> Result<()> {
    if !k.iter().flatten().all(|x| x.is_finite()) {
        return Err(invalid(
            field,
            format!("must hold finite numbers, got {k:?}"),
        ));
    }
    let scale = k.iter().flatten().fold(0.0_f64, |m, x| m.max(x.abs()));
    if (k[0][1] - k[1][0]).abs() > SYMMETRY_TOLERANCE * scale {
        return Err(invalid(
            field,
            format!(
                "must be symmetric, got K12 = {} and K21 = {}",
                k[0][1], k[1][0]
            ),
        ));
    }
    let det = k[0][0] * k[1][1] - k[0][1] * k[1][0];
    if !(k[0][0] > 0.0 && det > 0.0) {
        return Err(invalid(
            field,
            format!(
                "must be positive definite, got {k:?} (K11 = {}, det = {det})",
                k[0][0]
            ),
        ));
    }
    Ok(())
}

fn validate_servo(prefix: &str, servo: &ServoSpec) -> Result<()> {
    non_negative(&format!("{prefix}.kp"), servo.kp)?;
    non_negative(&format!("{prefix}.kd"), servo.kd)
}

/// Every rule for arm `index` (0-based) except its angles: what inverse kinematics and
/// the statics need to be meaningful.
pub(crate) fn validate_arm_parameters(index: usize, arm: &ArmSpec) -> Result<()> {
    let prefix = format!("arm[{index}]");
    finite2(&format!("{prefix}.base"), arm.base)?;
    if arm.mirror != 1.0 && arm.mirror != -1.0 {
        return Err(invalid(
            format!("{prefix}.mirror"),
            format!("must be exactly 1 or -1, got {}", arm.mirror),
        ));
    }
    finite(&format!("{prefix}.mounting_angle"), arm.mounting_angle)?;
    for (j, link) in arm.links.iter().enumerate() {
        validate_link(&format!("{prefix}.links[{j}]"), link)?;
    }
    non_negative2(&format!("{prefix}.friction"), arm.friction)?;
    validate_stiffness(&format!("{prefix}.stiffness"), arm.stiffness)?;
    finite2(&format!("{prefix}.velocities"), arm.velocities)?;
    validate_servo(&format!("{prefix}.servo"), &arm.servo)
}

pub(crate) fn validate_arm(index: usize, arm: &ArmSpec) -> Result<()> {
    validate_arm_parameters(index, arm)?;
    finite2(&format!("arm[{index}].angles"), arm.angles)
}

/// The loop's length (docs/model.md "Receding horizon"): `1 <= steps <= MAX_STEPS`, and the plant's fine grid,
/// `steps * substeps` points that the loop records, at most [`MAX_GRID_POINTS`].
pub(crate) fn validate_mpc(mpc: &MpcSpec, horizon: &HorizonSpec) -> Result<()> {
    let field = "mpc.steps";
    if mpc.steps == 0 {
        return Err(invalid(field, "must be positive, got 0"));
    }
    if mpc.steps > MAX_STEPS {
        return Err(invalid(
            field,
            format!("{} steps; at most {MAX_STEPS} are supported", mpc.steps),
        ));
    }
    match mpc.steps.checked_mul(horizon.substeps) {
        Some(points) if points <= MAX_GRID_POINTS => Ok(()),
        _ => Err(invalid(
            field,
            format!(
                "steps * substeps = {} * {} plant fine steps exceed {MAX_GRID_POINTS}",
                mpc.steps, horizon.substeps
            ),
        )),
    }
}

/// The plant's changes (docs/model.md "Receding horizon"): mass, pushes, noise. `horizon` must be valid (the
/// pushes are checked against its fine step).
pub(crate) fn validate_plant(plant: &PlantSpec, horizon: &HorizonSpec) -> Result<()> {
    positive("plant.object_mass", plant.object_mass)?;
    let step = horizon.interval / horizon.substeps as f64;
    for (index, push) in plant.pushes.iter().enumerate() {
        validate_push(&format!("plant.push[{index}]"), push, step)?;
    }
    validate_noise(&plant.noise)
}

fn validate_push(prefix: &str, push: &PushSpec, step: f64) -> Result<()> {
    non_negative(&format!("{prefix}.start"), push.start)?;
    let duration = format!("{prefix}.duration");
    positive(&duration, push.duration)?;
    finite2(&format!("{prefix}.force"), push.force)?;
    if push.fine_steps(step).is_empty() {
        return Err(invalid(
            duration,
            format!(
                "a push from {} s for {} s covers no fine step of h = {step} s (it acts on \
                 the steps round(start/h) <= j < round((start + duration)/h))",
                push.start, push.duration
            ),
        ));
    }
    Ok(())
}

fn validate_noise(noise: &NoiseSpec) -> Result<()> {
    non_negative("plant.noise.arm_angles", noise.arm_angles)?;
    non_negative("plant.noise.arm_velocities", noise.arm_velocities)?;
    non_negative("plant.noise.object_position", noise.object_position)?;
    non_negative("plant.noise.object_velocity", noise.object_velocity)
}
