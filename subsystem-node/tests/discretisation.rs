//! The stage-coupled RK4 of SPEC §4 against a closed form: the object alone on its
//! springs (anchored at a fixed point) is a linear oscillator, and one classical RK4 step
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
