//! The stage-coupled RK4 of docs/model.md "Discretisation" against a closed form: the object alone
//! on its springs (anchored at a fixed point) is a linear oscillator, and one classical RK4 step
//! of `x' = F x + b` is exactly `x_e + T (x - x_e)` with `T = I + hF + (hF)^2/2 +
//! (hF)^3/6 + (hF)^4/24` and `x_e` the equilibrium.

mod common;

use common::problem;
use nalgebra::{Matrix4, Vector4};
use subsystem_node::ocp::{Exogenous, Ocp};
use subsystem_node::sweep::Cluster;

#[test]
fn object_on_fixed_springs_follows_the_rk4_propagator() {
    let mut p = problem("ring-4");
    p.object.friction = 0.3;
    p.object.v0 = [0.2, -0.1];
    let k = p.object.total_stiffness;
    let (m, g, mu) = (p.object.mass, p.object.gravity, p.object.friction);
    let anchor = [0.01, -0.02];
    let a = [
        k[0][0] * anchor[0] + k[0][1] * anchor[1],
        k[1][0] * anchor[0] + k[1][1] * anchor[1],
    ];
    let mut ocp = Ocp::new(
        &p,
        Cluster {
            arms: vec![],
            object: true,
        },
    );
    ocp.exogenous = Exogenous {
        force: (0..p.samples()).flat_map(|_| a).collect(),
        ..Default::default()
    };
    ocp.cost(&[]);
    let r = ocp.sweep().object_positions().to_vec();
    // x = (r, v): r' = v, v' = (A - K r - mu v)/m - g e_y.
    let f = Matrix4::new(
        0.0,
        0.0,
        1.0,
        0.0, //
        0.0,
        0.0,
        0.0,
        1.0, //
        -k[0][0] / m,
        -k[0][1] / m,
        -mu / m,
        0.0, //
        -k[1][0] / m,
        -k[1][1] / m,
        0.0,
        -mu / m,
    );
    let b = Vector4::new(0.0, 0.0, a[0] / m, a[1] / m - g);
    let xe = -f.try_inverse().unwrap() * b;
    let hf = f * p.step;
    let hf2 = hf * hf;
    let t = Matrix4::identity() + hf + hf2 / 2.0 + hf2 * hf / 6.0 + hf2 * hf2 / 24.0;
    let mut x = Vector4::new(
        p.object.r0[0],
        p.object.r0[1],
        p.object.v0[0],
        p.object.v0[1],
    );
    let mut worst = 0.0f64;
    for j in 0..=p.fine_steps() {
        let n = 4 * j;
        worst = worst
            .max((r[2 * n] - x[0]).abs())
            .max((r[2 * n + 1] - x[1]).abs());
        x = xe + t * (x - xe);
    }
    assert!(
        worst <= 1e-14,
        "RK4 grid positions differ from the closed-form propagator by {worst:e}"
    );
}

/// The coupled sweep against a plain, independent RK4 of the stacked continuous model
/// built from the model functions alone (`ArmModel::derivative`, `ObjectModel::derivative`
/// with the interactions equal to the actual positions at every stage).
#[test]
fn coupled_sweep_matches_a_plain_rk4_of_the_stacked_model() {
    use subsystem_node::model::Problem;
    for name in ["dual-arm", "ring-4", "dual-arm-paper"] {
        let p: Problem = problem(name);
        let mut rng = common::Rng(99);
        let tau = common::torques(&p, &mut rng, 2.0);
        let mut ocp = Ocp::new(&p, Cluster::coupled(&p));
        ocp.cost(&tau);
        let states = ocp.sweep().states().to_vec();
        let na = p.arm_count();
        let nx = 4 * na + 4;
        let f = |x: &[f64], k: usize| -> Vec<f64> {
            let r = [x[4 * na], x[4 * na + 1]];
            let mut out = vec![0.0; nx];
            let mut spring = [0.0; 2];
            for (a, arm) in p.arms.iter().enumerate() {
                let xa = [x[4 * a], x[4 * a + 1], x[4 * a + 2], x[4 * a + 3]];
                let t = [
                    tau[a * 2 * p.intervals + 2 * k],
                    tau[a * 2 * p.intervals + 2 * k + 1],
                ];
                out[4 * a..4 * a + 4].copy_from_slice(&arm.derivative(&xa, t, r));
                let pe = arm.position([xa[0], xa[1]]);
                let kk = arm.stiffness;
                let d = [pe[0] - r[0], pe[1] - r[1]];
                spring[0] += kk[0][0] * d[0] + kk[0][1] * d[1];
                spring[1] += kk[1][0] * d[0] + kk[1][1] * d[1];
            }
            let xo = [x[4 * na], x[4 * na + 1], x[4 * na + 2], x[4 * na + 3]];
            out[4 * na..].copy_from_slice(&p.object.derivative(&xo, spring));
            out
        };
        let mut x: Vec<f64> = p
            .arms
            .iter()
            .flat_map(|a| a.initial_state())
            .chain(p.object.initial_state())
            .collect();
        let h = p.step;
        let mut worst = 0.0f64;
        for j in 0..p.fine_steps() {
            let k = j / p.substeps;
            let axpy = |a: &[f64], s: f64, b: &[f64]| -> Vec<f64> {
                a.iter().zip(b).map(|(u, v)| u + s * v).collect()
            };
            let k1 = f(&x, k);
            let k2 = f(&axpy(&x, h / 2.0, &k1), k);
            let k3 = f(&axpy(&x, h / 2.0, &k2), k);
            let k4 = f(&axpy(&x, h, &k3), k);
            for i in 0..nx {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            for i in 0..nx {
                let scale = x[i].abs().max(1.0);
                worst = worst.max((states[(j + 1) * nx + i] - x[i]).abs() / scale);
            }
        }
        assert!(
            worst <= 1e-11,
            "{name}: the sweep departs from a plain RK4 of the model by {worst:e}"
        );
    }
}
