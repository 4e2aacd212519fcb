//! The built-in scenarios of docs/model.md "Scenarios": `dual-arm`, `dual-arm-paper` and `ring-N`; and
//! `dual-arm-push`, `dual-arm` with a push on the load for the closed loop (docs/model.md "Receding horizon").
//! Every one states the loop's `[mpc] steps` and its plant (the model itself, but for
//! `dual-arm-push`'s push).

use std::f64::consts::PI;

use super::kinematics::{end_effector, inverse_kinematics, solve2};
use super::types::{
    ArmSpec, CostSpec, Elbow, HorizonSpec, LinkSpec, MpcSpec, NoiseSpec, ObjectSpec, PlantSpec,
    PushSpec, ReferenceSpec, Scenario, ServoSpec, DEFAULT_STEPS,
};
use super::validate::{invalid, MAX_ARMS};
use crate::error::{Error, Result};

/// Gravity (m/s^2), docs/model.md "Conventions".
const GRAVITY: f64 = 9.81;
/// Spring constant `k_s` (N/m): `K = k_s I`, docs/model.md "Scenarios".
const SPRING: f64 = 100.0;
/// Object mass `M_o` (kg), docs/model.md "Scenarios".
const OBJECT_MASS: f64 = 0.25;
/// Distance `d1` between the dual-arm bases (m), docs/model.md "Scenarios".
const BASE_DISTANCE: f64 = 0.7;
/// Initial angles of both dual-arm arms (rad), docs/model.md "Scenarios".
const DUAL_ARM_ANGLES: [f64; 2] = [0.4880, 1.1960];
/// Radius of the ring of bases (m), docs/model.md "Scenarios".
const RING_RADIUS: f64 = 0.45;
/// Joint servo of `dual-arm` and `ring-n`, docs/model.md "Scenarios".
const SERVO: ServoSpec = ServoSpec { kp: 20.0, kd: 1.5 };
/// `w_r` of `dual-arm` and `ring-n`, docs/model.md "Scenarios".
const POSITION_WEIGHT: f64 = 3e4;
/// The push of `dual-arm-push`: (1.0, 0.0) N on the load at 0.5 s for 0.1 s.
const PUSH: PushSpec = PushSpec {
    start: 0.5,
    duration: 0.1,
    force: [1.0, 0.0],
};

/// The paper's Table 1 link (docs/model.md "Scenarios"): `m = 1 kg`, `l = 0.25 m`, `k = 0.125 m`,
/// `I = 0.005 kg m^2`.
const LINK: LinkSpec = LinkSpec {
    mass: 1.0,
    length: 0.25,
    com: 0.125,
    inertia: 0.005,
};

/// The built-in scenario `name` (docs/model.md "Scenarios"): `dual-arm`, `dual-arm-paper`, `dual-arm-push`, or `ring-N`
/// for any `N >= 2` written in decimal without leading zeros (at most
/// [`MAX_ARMS`](super::MAX_ARMS) arms).
///
/// Errors: [`Error::UnknownScenario`] for any other name (including `ring-0`,
/// `ring-1`, `ring-x`); [`Error::Scenario`] (field `arm`) for a ring with too many arms.
pub fn builtin(name: &str) -> Result<Scenario> {
    match name {
        "dual-arm" => dual_arm(),
        "dual-arm-paper" => dual_arm_paper(),
        "dual-arm-push" => dual_arm_push(),
        _ => {
            let unknown = || Error::UnknownScenario(name.to_string());
            let digits = name.strip_prefix("ring-").ok_or_else(unknown)?;
            if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
                return Err(unknown());
            }
            if digits.len() > 1 && digits.starts_with('0') {
                return Err(unknown());
            }
            match digits.parse::<usize>() {
                Ok(n) if n >= 2 => ring(n),
                Ok(_) => Err(unknown()),
                // All digits but too large for usize: certainly too many arms.
                Err(_) => ring(usize::MAX),
            }
        }
    }
}

fn common(name: String, position_weight: f64, position: [f64; 2], arms: Vec<ArmSpec>) -> Scenario {
    Scenario {
        name,
        gravity: GRAVITY,
        horizon: HorizonSpec {
            intervals: 10,
            interval: 0.1,
            substeps: 20,
        },
        cost: CostSpec {
            torque_weight: 1.0,
            force_weight: 1.0,
            position_weight,
            force_reference: ReferenceSpec {
                offset: [0.0, OBJECT_MASS * GRAVITY],
                amplitude: [0.0, 0.0],
                period: 1.0,
            },
            position_reference: ReferenceSpec {
                offset: position,
                amplitude: [0.0, 0.0],
                period: 1.0,
            },
        },
        object: ObjectSpec {
            mass: OBJECT_MASS,
            friction: 0.0,
            position,
            velocity: [0.0, 0.0],
        },
        mpc: MpcSpec {
            steps: DEFAULT_STEPS,
        },
        plant: PlantSpec {
            object_mass: OBJECT_MASS,
            pushes: Vec::new(),
            noise: NoiseSpec::default(),
        },
        arms,
    }
}

fn arm(
    base: [f64; 2],
    mirror: f64,
    mounting_angle: f64,
    angles: [f64; 2],
    servo: ServoSpec,
) -> ArmSpec {
    ArmSpec {
        base,
        mirror,
        mounting_angle,
        links: [LINK, LINK],
        friction: [0.0, 0.0],
        stiffness: [[SPRING, 0.0], [0.0, SPRING]],
        angles,
        velocities: [0.0, 0.0],
        servo,
    }
}

fn dual_arm_with(name: &str, servo: ServoSpec, position_weight: f64) -> Result<Scenario> {
    let arms = vec![
        arm([0.0, 0.0], 1.0, 0.0, DUAL_ARM_ANGLES, servo),
        arm([BASE_DISTANCE, 0.0], -1.0, 0.0, DUAL_ARM_ANGLES, servo),
    ];
    let p1 = end_effector(&arms[0], arms[0].angles);
    let p2 = end_effector(&arms[1], arms[1].angles);
    // r0 = (p_e1 + p_e2)/2 - (0, M_o g / (2 k_s)): the two springs carry the weight.
    let position = [
        0.5 * (p1[0] + p2[0]),
        0.5 * (p1[1] + p2[1]) - OBJECT_MASS * GRAVITY / (2.0 * SPRING),
    ];
    let scenario = common(name.to_string(), position_weight, position, arms);
    scenario.validate()?;
    Ok(scenario)
}

/// `dual-arm` (docs/model.md "Scenarios", the default): two mirrored upright arms 0.7 m apart
/// holding the load, with joint servo (`kp = 20`, `kd = 1.5`) and `w_r = 3e4` holding it at `r0`.
pub fn dual_arm() -> Result<Scenario> {
    dual_arm_with("dual-arm", SERVO, POSITION_WEIGHT)
}

/// `dual-arm-paper` (docs/model.md "Scenarios"): `dual-arm` without servo and with `w_r = 0`, the
/// paper's literal problem (`r_ref`'s offset stays `r0`).
pub fn dual_arm_paper() -> Result<Scenario> {
    dual_arm_with("dual-arm-paper", ServoSpec { kp: 0.0, kd: 0.0 }, 0.0)
}

/// `dual-arm-push` (docs/model.md "Receding horizon"): `dual-arm` whose plant gets one push of (1.0, 0.0) N on
/// the load at 0.5 s for 0.1 s, the default scenario of the closed loop.
pub fn dual_arm_push() -> Result<Scenario> {
    let mut scenario = dual_arm_with("dual-arm-push", SERVO, POSITION_WEIGHT)?;
    scenario.plant.pushes.push(PUSH);
    scenario.validate()?;
    Ok(scenario)
}

/// `ring-n` (docs/model.md "Scenarios"): `n >= 2` arms on a circle of radius 0.45 m around `r0 = (0, 0)`,
/// base `i` at `phi_i = -pi/2 + 2 pi (i - 1/2)/n`, mounted with
/// `alpha_i = atan2(cos phi_i, -sin phi_i)` so that their "up" axis points at `r0`,
/// `sigma = +1`, elbow `q2 > q1`, end effectors at `r0 + K_i^{-1} (0, M_o g / n)`.
///
/// Errors: [`Error::UnknownScenario`] for `n < 2`; [`Error::Scenario`] (field `arm`)
/// for `n >` [`MAX_ARMS`](super::MAX_ARMS).
pub fn ring(n: usize) -> Result<Scenario> {
    if n < 2 {
        return Err(Error::UnknownScenario(format!("ring-{n}")));
    }
    if n > MAX_ARMS {
        return Err(invalid(
            "arm",
            format!("ring-{n} has {n} arms; at most {MAX_ARMS} are supported"),
        ));
    }
    let center = [0.0, 0.0];
    let share = OBJECT_MASS * GRAVITY / n as f64;
    let arms = (1..=n)
        .map(|i| {
            let phi = -PI / 2.0 + 2.0 * PI * (i as f64 - 0.5) / n as f64;
            let (sin_phi, cos_phi) = phi.sin_cos();
            let base = [
                center[0] + RING_RADIUS * cos_phi,
                center[1] + RING_RADIUS * sin_phi,
            ];
            let mounting_angle = cos_phi.atan2(-sin_phi);
            let mut spec = arm(base, 1.0, mounting_angle, [0.0, 0.0], SERVO);
            let stretch = solve2(spec.stiffness, [0.0, share])
                .ok_or_else(|| invalid(format!("arm[{}].stiffness", i - 1), "singular"))?;
            let target = [center[0] + stretch[0], center[1] + stretch[1]];
            spec.angles = inverse_kinematics(&spec, target, Elbow::Positive)
                .map_err(|reason| invalid(format!("arm[{}].end_effector", i - 1), reason))?;
            Ok(spec)
        })
        .collect::<Result<Vec<_>>>()?;
    let scenario = common(format!("ring-{n}"), POSITION_WEIGHT, center, arms);
    scenario.validate()?;
    Ok(scenario)
}
