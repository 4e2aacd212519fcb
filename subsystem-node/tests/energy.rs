//! The energy identity of docs/model.md "The object" on the continuous model, at random states:
//! with no torque, servo or friction `dE/dt = grad(E) . f(x) = 0`; with torques, a servo and
//! friction `dE/dt` equals the motor power minus the friction losses.

mod common;

use common::{scenario, Rng};
use subsystem_node::model::{ArmModel, ObjectModel, Problem};
use subsystem_node::scalar::{Dual, Real};
use subsystem_node::scenario::Scenario;

const LANES: usize = 20;
type D = Dual<LANES>;

/// Total energy of arms, object and springs at the stacked state `x`.
fn energy<T: Real>(arms: &[ArmModel], object: &ObjectModel, x: &[T]) -> T {
    let na = arms.len();
    let r = [x[4 * na], x[4 * na + 1]];
    let v = [x[4 * na + 2], x[4 * na + 3]];
    let mut e =
        (v[0] * v[0] + v[1] * v[1]) * (0.5 * object.mass) + r[1] * (object.mass * object.gravity);
    for (a, arm) in arms.iter().enumerate() {
        let xa = [x[4 * a], x[4 * a + 1], x[4 * a + 2], x[4 * a + 3]];
        e += arm.energy(&xa);
        let p = arm.position([xa[0], xa[1]]);
        let d = [r[0] - p[0], r[1] - p[1]];
        let k = arm.stiffness;
        let kd = [
            d[0] * k[0][0] + d[1] * k[0][1],
            d[0] * k[1][0] + d[1] * k[1][1],
        ];
        e += (d[0] * kd[0] + d[1] * kd[1]) * 0.5;
    }
    e
}

/// `f(x)` of the coupled continuous model with interactions equal to the actual
/// positions.
fn dynamics(arms: &[ArmModel], object: &ObjectModel, x: &[f64], tau: &[[f64; 2]]) -> Vec<f64> {
    let na = arms.len();
    let r = [x[4 * na], x[4 * na + 1]];
    let mut out = vec![0.0; x.len()];
    let mut s = [0.0; 2];
    for (a, arm) in arms.iter().enumerate() {
        let xa = [x[4 * a], x[4 * a + 1], x[4 * a + 2], x[4 * a + 3]];
        out[4 * a..4 * a + 4].copy_from_slice(&arm.derivative(&xa, tau[a], r));
        let p = arm.position([xa[0], xa[1]]);
        let k = arm.stiffness;
        let d = [p[0] - r[0], p[1] - r[1]];
        s[0] += k[0][0] * d[0] + k[0][1] * d[1];
        s[1] += k[1][0] * d[0] + k[1][1] * d[1];
    }
    let xo = [x[4 * na], x[4 * na + 1], x[4 * na + 2], x[4 * na + 3]];
    out[4 * na..].copy_from_slice(&object.derivative(&xo, s));
    out
}

/// `dE/dt` along `f` (exact, one dual lane per state) and the sum of the magnitudes of
/// its terms (the scale that the residual is relative to).
fn energy_rate(arms: &[ArmModel], object: &ObjectModel, x: &[f64], f: &[f64]) -> (f64, f64) {
    assert!(x.len() <= LANES);
    let xd: Vec<D> = x
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            let mut d = D::cst(v);
            d.d[i] = f[i];
            d
        })
        .collect();
    let e = energy(arms, object, &xd);
    (e.d.iter().sum(), e.d.iter().map(|v| v.abs()).sum())
}

fn random_state(problem: &Problem, rng: &mut Rng) -> Vec<f64> {
    let mut x = Vec::new();
    for arm in &problem.arms {
        x.extend([
            arm.q0[0] + 0.6 * rng.sym(),
            arm.q0[1] + 0.6 * rng.sym(),
            4.0 * rng.sym(),
            4.0 * rng.sym(),
        ]);
    }
    let r0 = problem.object.r0;
    x.extend([
        r0[0] + 0.05 * rng.sym(),
        r0[1] + 0.05 * rng.sym(),
        2.0 * rng.sym(),
        2.0 * rng.sym(),
    ]);
    x
}

fn unpowered(mut s: Scenario) -> Scenario {
    for arm in &mut s.arms {
        arm.servo.kp = 0.0;
        arm.servo.kd = 0.0;
        arm.friction = [0.0, 0.0];
    }
    s.object.friction = 0.0;
    s
}

#[test]
fn energy_is_conserved_without_torque() {
    let mut rng = Rng(7);
    for name in ["dual-arm", "ring-4"] {
        let p = Problem::new(&unpowered(scenario(name)));
        let zero = vec![[0.0, 0.0]; p.arm_count()];
        let mut worst = 0.0f64;
        for _ in 0..300 {
            let x = random_state(&p, &mut rng);
            let f = dynamics(&p.arms, &p.object, &x, &zero);
            let (rate, scale) = energy_rate(&p.arms, &p.object, &x, &f);
            let rel = rate.abs() / scale;
            worst = worst.max(rel);
            assert!(
                rel <= 1e-12,
                "{name}: dE/dt = {rate:e} (relative {rel:e}) at {x:?}"
            );
        }
        eprintln!("{name}: worst relative dE/dt {worst:e}");
    }
}

#[test]
fn energy_rate_is_motor_power_minus_friction() {
    let mut rng = Rng(8);
    let mut s = scenario("ring-4");
    for arm in &mut s.arms {
        arm.friction = [0.3, 0.1];
    }
    s.object.friction = 0.2;
    let p = Problem::new(&s);
    for _ in 0..300 {
        let x = random_state(&p, &mut rng);
        let tau: Vec<[f64; 2]> = (0..p.arm_count())
            .map(|_| [5.0 * rng.sym(), 5.0 * rng.sym()])
            .collect();
        let f = dynamics(&p.arms, &p.object, &x, &tau);
        let (rate, scale) = energy_rate(&p.arms, &p.object, &x, &f);
        let mut expected = 0.0;
        for (a, arm) in p.arms.iter().enumerate() {
            let xa = [x[4 * a], x[4 * a + 1], x[4 * a + 2], x[4 * a + 3]];
            let (motor, friction) = arm.power(&xa, tau[a]);
            expected += motor - friction;
        }
        let na = p.arm_count();
        let v = [x[4 * na + 2], x[4 * na + 3]];
        expected -= p.object.friction * (v[0] * v[0] + v[1] * v[1]);
        let rel = (rate - expected).abs() / scale.max(expected.abs());
        assert!(
            rel <= 1e-12,
            "dE/dt = {rate} but power - losses = {expected} (relative {rel:e})"
        );
    }
}
