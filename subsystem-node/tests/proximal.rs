//! The proximal term of the continuation stages: what it adds to a cluster's
//! objective, gradient and Hessian (and nothing else), and the order rules of the stages
//! a local problem goes through.

mod common;

use common::{problem, rel_err, torques, Rng};
use nalgebra::DMatrix;
use subsystem_node::local::{default_options, LocalKind, LocalProblem, Stage, Subsystem};
use subsystem_node::ocp::{Ocp, Proximal};
use subsystem_node::solver::{Objective, OcpObjective};
use subsystem_node::sweep::Cluster;

/// `w/2 |tau - c|^2` adds `w (tau - c)` to the gradient and `w I` to the Hessian, and
/// leaves the model's cost and every sweep output alone.
#[test]
fn proximal_term_adds_to_gradient_and_hessian_only() {
    let p = problem("dual-arm");
    let mut rng = Rng(11);
    let tau = torques(&p, &mut rng, 0.5);
    let centre = torques(&p, &mut rng, 0.5);
    let weight = 0.7;
    let mut plain = Ocp::new(&p, Cluster::coupled(&p));
    let mut held = plain.clone();
    held.set_proximal(Some(Proximal {
        weight,
        centre: centre.clone(),
    }))
    .unwrap();

    let (v0, v1) = {
        let mut a = OcpObjective {
            problem: &p,
            ocp: &mut plain,
        };
        let mut b = OcpObjective {
            problem: &p,
            ocp: &mut held,
        };
        (a.value_gradient(&tau), b.value_gradient(&tau))
    };
    let term: f64 = tau
        .iter()
        .zip(&centre)
        .map(|(x, c)| 0.5 * weight * (x - c) * (x - c))
        .sum();
    assert!((v1 - v0 - term).abs() <= 1e-12 * v1.abs());
    let expected: Vec<f64> = plain
        .objective_gradient()
        .iter()
        .zip(tau.iter().zip(&centre))
        .map(|(g, (x, c))| g + weight * (x - c))
        .collect();
    assert!(rel_err(held.objective_gradient(), &expected, 1e-12) <= 1e-14);
    // The sweep (trajectories, prices, the model cost) does not see the term.
    assert_eq!(plain.sweep().gradient(), held.sweep().gradient());
    assert_eq!(
        plain.sweep().arm_positions(0),
        held.sweep().arm_positions(0)
    );
    assert_eq!(plain.sweep().cost(), held.sweep().cost());

    let (mut h0, mut h1) = (DMatrix::zeros(0, 0), DMatrix::zeros(0, 0));
    plain.hessian(&p, &tau, &mut h0);
    held.hessian(&p, &tau, &mut h1);
    let shifted = &h0 + DMatrix::identity(tau.len(), tau.len()) * weight;
    assert!((h1 - &shifted).abs().max() <= 1e-12 * shifted.abs().max());
    // The Hessian-vector product of the objective agrees.
    let v: Vec<f64> = (0..tau.len()).map(|_| rng.sym()).collect();
    let mut hv = vec![0.0; tau.len()];
    OcpObjective {
        problem: &p,
        ocp: &mut held,
    }
    .hessian_vector(&tau, &v, &mut hv);
    let expected = &shifted * nalgebra::DVector::from_column_slice(&v);
    assert!(rel_err(&hv, expected.as_slice(), 1e-12) <= 1e-10);

    // A centre of the wrong length or a weight that is not positive is refused.
    assert!(held
        .set_proximal(Some(Proximal {
            weight,
            centre: vec![0.0; 3],
        }))
        .is_err());
    for bad in [0.0, -1.0, f64::NAN] {
        assert!(held
            .set_proximal(Some(Proximal {
                weight: bad,
                centre: centre.clone(),
            }))
            .is_err());
    }
}

/// Stages only go up; the same stage again changes nothing; a derivative must be asked
/// at the stage of the last solve; the term is centred where the arm stood when its
/// stage began, so a solve at a centre that is already the plain solution stays there.
#[test]
fn stages_go_up_and_centre_at_the_last_answer() {
    let p = problem("dual-arm");
    let kind = LocalKind::ObjectAware;
    let mut local = LocalProblem::new(&p, Subsystem::Arm(0), kind, default_options(kind)).unwrap();
    let seq = 2 * p.samples();
    let r0 = p.object.r0;
    let first: Vec<f64> = (0..p.samples()).flat_map(|_| r0).collect();
    let second = vec![0.0; seq];
    // The plain problem's answer for these predictions.
    let plain = local.respond(&first, &second).unwrap();
    let one = Stage {
        index: 1,
        weight: 0.5,
    };
    local.enter_stage(one).unwrap();
    local.enter_stage(one).unwrap();
    // Centred at the plain answer, the proximal problem has the same minimiser.
    let held = local.respond(&first, &second).unwrap();
    let moved = rel_err(&held.torques, &plain.torques, 1.0);
    assert!(moved <= 1e-8, "moved by {moved:e}");
    let c = held
        .min_curvature
        .expect("a proximal stage reports the plain curvature");
    assert!(c.is_finite());
    assert!(plain.min_curvature.is_none());
    // Out of order.
    assert!(local
        .enter_stage(Stage {
            index: 1,
            weight: 0.25
        })
        .is_err());
    assert!(local.enter_stage(Stage::default()).is_err());
    assert!(local.check_stage(Stage::default()).is_err());
    local.check_stage(one).unwrap();
    // A derivative at another stage than the last solve's is refused by the round
    // logic; the plain stage that follows removes the term.
    local
        .enter_stage(Stage {
            index: 2,
            weight: 0.0,
        })
        .unwrap();
    assert!(local.ocp().proximal().is_none());
    assert!(local.check_stage(one).is_err());
}
