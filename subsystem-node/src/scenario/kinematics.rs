//! Arm kinematics and statics in plain `f64` (docs/model.md "The arm"), for building and checking
//! scenarios: end effector, Jacobian, gravity torque, holding torque, inverse kinematics,
//! and the object start where the springs carry its weight (docs/model.md "Scenarios").
//!
//! With `u(t) = R(alpha) (sigma sin t, cos t)` and `u'(t) = R(alpha) (sigma cos t, -sin t)`:
//!
//! ```text
//! p_e = b + l1 u(q1) + l2 u(q2)
//! Jac = [ l1 u'(q1) | l2 u'(q2) ]
//! G(q) = g ((m1 k1 + m2 l1) gy(q1), m2 k2 gy(q2)),  gy(t) = sigma sin(alpha) cos t - cos(alpha) sin t
//! ```
//!
//! The dynamics code has its own (generic) version of these formulas; these exist so
//! that scenarios can be resolved and checked without it.

use super::types::{ArmSpec, Elbow};

/// Counter-clockwise rotation of `v` by `angle` (docs/model.md "Conventions", `R(a)`).
pub fn rotate(angle: f64, v: [f64; 2]) -> [f64; 2] {
    let (sin, cos) = angle.sin_cos();
    [cos * v[0] - sin * v[1], sin * v[0] + cos * v[1]]
}

/// Unit vector of a link at absolute angle `t` (docs/model.md "The arm"):
/// `u(t) = R(alpha) (sigma sin t, cos t)`.
pub fn link_direction(arm: &ArmSpec, t: f64) -> [f64; 2] {
    rotate(arm.mounting_angle, [arm.mirror * t.sin(), t.cos()])
}

/// Derivative of [`link_direction`] (docs/model.md "The arm"):
/// `u'(t) = R(alpha) (sigma cos t, -sin t)`.
pub fn link_direction_derivative(arm: &ArmSpec, t: f64) -> [f64; 2] {
    rotate(arm.mounting_angle, [arm.mirror * t.cos(), -t.sin()])
}

/// End-effector position `p_e = b + l1 u(q1) + l2 u(q2)` at angles `q` (docs/model.md "The arm").
/// `arm.angles` is not used.
pub fn end_effector(arm: &ArmSpec, q: [f64; 2]) -> [f64; 2] {
    let u1 = link_direction(arm, q[0]);
    let u2 = link_direction(arm, q[1]);
    let (l1, l2) = (arm.links[0].length, arm.links[1].length);
    [
        arm.base[0] + l1 * u1[0] + l2 * u2[0],
        arm.base[1] + l1 * u1[1] + l2 * u2[1],
    ]
}

/// Jacobian `d p_e / d q = [ l1 u'(q1) | l2 u'(q2) ]` at angles `q` (docs/model.md "The arm"), as
/// rows: `jac[r][c]` is the derivative of coordinate `r` by angle `c`.
pub fn jacobian(arm: &ArmSpec, q: [f64; 2]) -> [[f64; 2]; 2] {
    let d1 = link_direction_derivative(arm, q[0]);
    let d2 = link_direction_derivative(arm, q[1]);
    let (l1, l2) = (arm.links[0].length, arm.links[1].length);
    [[l1 * d1[0], l2 * d2[0]], [l1 * d1[1], l2 * d2[1]]]
}

/// Gravity torque `G(q) = g ((m1 k1 + m2 l1) gy(q1), m2 k2 gy(q2))` (docs/model.md "The arm"), with
/// `gy(t) = sigma sin(alpha) cos t - cos(alpha) sin t`.
pub fn gravity_torque(arm: &ArmSpec, q: [f64; 2], gravity: f64) -> [f64; 2] {
    let (sin_a, cos_a) = arm.mounting_angle.sin_cos();
    let gy = |t: f64| arm.mirror * sin_a * t.cos() - cos_a * t.sin();
    let [link1, link2] = arm.links;
    [
        gravity * (link1.mass * link1.com + link2.mass * link1.length) * gy(q[0]),
        gravity * link2.mass * link2.com * gy(q[1]),
    ]
}

/// Holding torque at the arm's initial angles `q0 = arm.angles` with the object at `r0`
/// (docs/model.md "Scenarios"): `tau = B^{-1} (G(q0) - Jac(q0)^T K (r0 - p_e(q0)))`,
/// `B^{-1} = [[1, 1], [0, 1]]`. It makes `dw/dt = 0` at rest; the servo's feedback is zero there.
pub fn holding_torque(arm: &ArmSpec, r0: [f64; 2], gravity: f64) -> [f64; 2] {
    let q0 = arm.angles;
    let p_e = end_effector(arm, q0);
    let stretch = [r0[0] - p_e[0], r0[1] - p_e[1]];
    let k = arm.stiffness;
    let force = [
        k[0][0] * stretch[0] + k[0][1] * stretch[1],
        k[1][0] * stretch[0] + k[1][1] * stretch[1],
    ];
    let jac = jacobian(arm, q0);
    let g = gravity_torque(arm, q0, gravity);
    // Generalised force the motors must supply: U = G - Jac^T f.
    let u = [
        g[0] - (jac[0][0] * force[0] + jac[1][0] * force[1]),
        g[1] - (jac[0][1] * force[0] + jac[1][1] * force[1]),
    ];
    [u[0] + u[1], u[1]]
}

/// Absolute link angles that put the end effector at `target` (docs/model.md "The arm",
/// kinematics), picking the `elbow` solution (`Positive`: `q2 > q1`). Uses the arm's base, mirror,
/// mounting angle and link lengths; `arm.angles` is not used.
///
/// Errors (as a reason string) when the target is out of reach (`|d| > l1 + l2` or
/// `|d| < |l1 - l2|` for `d = target - b`), at the base itself, or not finite.
pub fn inverse_kinematics(
    arm: &ArmSpec,
    target: [f64; 2],
    elbow: Elbow,
) -> Result<[f64; 2], String> {
    let (l1, l2) = (arm.links[0].length, arm.links[1].length);
    let offset = [target[0] - arm.base[0], target[1] - arm.base[1]];
    // In the arm's own frame: p = R(-alpha) d = (sigma (l1 sin q1 + l2 sin q2), l1 cos q1 + l2 cos q2).
    let local = rotate(-arm.mounting_angle, offset);
    let x = arm.mirror * local[0];
    let y = local[1];
    let distance = x.hypot(y);
    if !distance.is_finite() || !l1.is_finite() || !l2.is_finite() {
        return Err("the target, base or link lengths are not finite".to_string());
    }
    if distance > l1 + l2 {
        return Err(format!(
            "out of reach: {distance} m from the base, the arm reaches at most l1 + l2 = {} m",
            l1 + l2
        ));
    }
    if distance < (l1 - l2).abs() {
        return Err(format!(
            "out of reach: {distance} m from the base, the arm reaches at least |l1 - l2| = {} m",
            (l1 - l2).abs()
        ));
    }
    if distance == 0.0 {
        return Err("at the base: the link angles are not determined".to_string());
    }
    // Angle of d measured from the arm's "up" axis toward its (mirrored) x axis, like q.
    let heading = x.atan2(y);
    let clamp = |c: f64| c.clamp(-1.0, 1.0);
    // Interior angles at the shoulder (between link 1 and d) and at the end effector.
    let shoulder = clamp((l1 * l1 + distance * distance - l2 * l2) / (2.0 * l1 * distance)).acos();
    let tip = clamp((l2 * l2 + distance * distance - l1 * l1) / (2.0 * l2 * distance)).acos();
    Ok(match elbow {
        Elbow::Positive => [heading - shoulder, heading + tip],
        Elbow::Negative => [heading + shoulder, heading - tip],
    })
}

/// Object start at which the springs carry its weight (docs/model.md "Scenarios"):
/// `r0 = (sum_i K_i)^{-1} (sum_i K_i p_ei - (0, M_o g))`, with `p_ei` the arms' end
/// effectors at their angles. `None` when `sum_i K_i` is singular (or there are no arms).
pub fn weight_carrying_position(
    arms: &[ArmSpec],
    object_mass: f64,
    gravity: f64,
) -> Option<[f64; 2]> {
    let mut k_sum = [[0.0; 2]; 2];
    let mut rhs = [0.0, -object_mass * gravity];
    for arm in arms {
        let p_e = end_effector(arm, arm.angles);
        let k = arm.stiffness;
        for r in 0..2 {
            for c in 0..2 {
                k_sum[r][c] += k[r][c];
            }
            rhs[r] += k[r][0] * p_e[0] + k[r][1] * p_e[1];
        }
    }
    solve2(k_sum, rhs)
}

/// Solves the 2x2 system `a x = b` by Cramer's rule; `None` if `a` is singular or the
/// answer is not finite.
pub fn solve2(a: [[f64; 2]; 2], b: [f64; 2]) -> Option<[f64; 2]> {
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let x = [
        (b[0] * a[1][1] - a[0][1] * b[1]) / det,
        (a[0][0] * b[1] - a[1][0] * b[0]) / det,
    ];
    (x[0].is_finite() && x[1].is_finite()).then_some(x)
}
