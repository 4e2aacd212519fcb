//! A local problem across closed-loop steps (docs/model.md "Receding horizon"): after `begin_step` it answers
//! as a local problem built for the step's problem, with its torques shifted, its
//! continuation back at stage 0, its Hessian model kept; bad measurements and steps are
//! refused and change nothing.

mod common;

use common::{rel_err, scenario};
use subsystem_node::local::{default_options, LocalKind, LocalProblem, Response, Stage, Subsystem};
use subsystem_node::model::Problem;
use subsystem_node::receding::{shift_torques, Measurement, SystemState};
use subsystem_node::Error;

fn measured(p: &Problem) -> SystemState {
    let mut x = SystemState::initial(p);
    x.arms[0] = [0.50, 1.18, 0.2, -0.1];
    x.arms[1] = [0.47, 1.21, -0.1, 0.05];
    x.object = [0.353, 0.296, 0.02, -0.03];
    x
}

/// Predictions an arm or the object might receive: the scenario's positions with a
/// small wave, and small prices.
fn predictions(p: &Problem, subsystem: Subsystem) -> (Vec<f64>, Vec<f64>) {
    let samples = p.samples();
    let anchor = match subsystem {
        Subsystem::Arm(_) => p.object.r0,
        Subsystem::Object => {
            let k = p.object.total_stiffness;
            let z = p.arms[0].position(p.arms[0].q0);
            [k[0][0] * z[0], k[1][1] * z[1]]
        }
    };
    let first = (0..samples)
        .flat_map(|n| {
            let w = (n as f64 * 0.01).sin();
            [anchor[0] + 1e-3 * w, anchor[1] - 2e-3 * w]
        })
        .collect();
    let second = (0..samples)
        .flat_map(|n| [1e-3 * (n as f64 * 0.02).cos(), -2e-3])
        .collect();
    (first, second)
}

fn local(p: &Problem, subsystem: Subsystem, kind: LocalKind) -> LocalProblem {
    LocalProblem::new(p, subsystem, kind, default_options(kind)).expect("exists")
}

fn same_response(a: &Response, b: &Response) -> bool {
    a.positions == b.positions && a.price == b.price && a.torques == b.torques && a.cost == b.cost
}

#[test]
fn a_stepped_local_problem_answers_as_one_built_for_the_step() {
    let s = scenario("dual-arm-push");
    let p = Problem::new(&s);
    let x = measured(&p);
    let step = 4;
    let q = Problem::at_step(&s, step, &x).expect("fits");
    for (subsystem, kind) in [
        (Subsystem::Arm(0), LocalKind::ObjectAware),
        (Subsystem::Arm(1), LocalKind::ObjectAware),
        (Subsystem::Arm(1), LocalKind::PriceOnly),
        (Subsystem::Object, LocalKind::ObjectAware),
    ] {
        let (first, second) = predictions(&p, subsystem);
        // Solved once at step 0, then moved to the step.
        let mut stepped = local(&p, subsystem, kind);
        stepped.respond(&first, &second).expect("solves");
        let mut tau = stepped.torques().to_vec();
        stepped
            .begin_step(step, &Measurement::of(&x, subsystem, kind))
            .expect("takes the step");
        assert_eq!(stepped.step(), step);
        if !tau.is_empty() {
            for _ in 0..step {
                shift_torques(&mut tau, p.intervals).expect("a plan");
            }
        }
        assert_eq!(
            stepped.torques(),
            &tau[..],
            "{subsystem}: shifted {step} times"
        );
        // Built for the step with the same torques.
        let mut fresh = local(&q, subsystem, kind);
        fresh.set_torques(&tau).expect("same length");
        let (a, b) = (
            stepped.simulate(&first, &second).expect("simulates"),
            fresh.simulate(&first, &second).expect("simulates"),
        );
        assert!(
            same_response(&a, &b),
            "{subsystem} {kind:?}: simulate differs"
        );
        // Solves agree to the local tolerance (the stepped one starts from its kept
        // Hessian model, the fresh one from none).
        let (a, b) = (
            stepped.respond(&first, &second).expect("solves"),
            fresh.respond(&first, &second).expect("solves"),
        );
        assert!(
            rel_err(&a.torques, &b.torques, 1.0) <= 1e-9,
            "{subsystem} {kind:?}"
        );
        assert!(rel_err(&a.positions, &b.positions, 1.0) <= 1e-9);
    }
}

#[test]
fn a_step_starts_the_continuation_again_and_keeps_the_hessian_model() {
    let s = scenario("dual-arm-push");
    let p = Problem::new(&s);
    let kind = LocalKind::ObjectAware;
    let arm = Subsystem::Arm(0);
    let (first, second) = predictions(&p, arm);
    let mut l = local(&p, arm, kind);
    for (index, weight) in [(1, 0.5), (2, 0.25), (3, 0.0)] {
        l.enter_stage(Stage { index, weight }).expect("increasing");
        l.respond(&first, &second).expect("solves");
    }
    let formed = l.hessians_formed();
    let x = measured(&p);
    l.begin_step(1, &Measurement::of(&x, arm, kind))
        .expect("next step");
    assert_eq!(l.stage(), Stage::default());
    // The next step's coordination starts its stages from 1 again.
    l.enter_stage(Stage {
        index: 1,
        weight: 0.5,
    })
    .expect("stage 1 of the new step");
    let a = l.respond(&first, &second).expect("solves");
    assert!(a.min_curvature.is_some(), "in a proximal stage");
    assert!(l.hessians_formed() > formed);
    // The same step again changes nothing but the models (a restarted node).
    let tau = l.torques().to_vec();
    l.begin_step(1, &Measurement::of(&x, arm, kind))
        .expect("same step");
    assert_eq!(l.torques(), &tau[..]);
}

#[test]
fn bad_steps_are_refused_and_change_nothing() {
    let s = scenario("dual-arm");
    let p = Problem::new(&s);
    let x = measured(&p);
    let (first, second) = predictions(&p, Subsystem::Arm(0));
    let mut arm = local(&p, Subsystem::Arm(0), LocalKind::ObjectAware);
    let before = arm.simulate(&first, &second).expect("simulates");
    let no_object = Measurement {
        arm: Some(x.arms[0]),
        object: None,
    };
    match arm.begin_step(1, &no_object) {
        Err(Error::Step(what)) => assert!(
            what.contains("arm-1") && what.contains("object's measured state"),
            "{what}"
        ),
        other => panic!("expected a step error, got {other:?}"),
    }
    let mut nan = Measurement::of(&x, Subsystem::Arm(0), LocalKind::ObjectAware);
    nan.object = Some([f64::NAN, 0.0, 0.0, 0.0]);
    match arm.begin_step(1, &nan) {
        Err(Error::NonFinite(what)) => assert!(what.contains("object measured"), "{what}"),
        other => panic!("expected a non-finite error, got {other:?}"),
    }
    let object_only = Measurement {
        arm: None,
        object: Some(x.object),
    };
    assert!(matches!(
        arm.begin_step(1, &object_only),
        Err(Error::Step(_))
    ));
    assert_eq!(arm.step(), 0);
    let after = arm.simulate(&first, &second).expect("simulates");
    assert!(
        same_response(&before, &after),
        "a refused step changed the problem"
    );

    // A price-only arm needs no object state; the object needs one.
    let mut price_only = local(&p, Subsystem::Arm(1), LocalKind::PriceOnly);
    price_only
        .begin_step(
            2,
            &Measurement::of(&x, Subsystem::Arm(1), LocalKind::PriceOnly),
        )
        .expect("its own state suffices");
    match price_only.begin_step(
        1,
        &Measurement::of(&x, Subsystem::Arm(1), LocalKind::PriceOnly),
    ) {
        Err(Error::Step(what)) => assert!(what.contains("step 1 after step 2"), "{what}"),
        other => panic!("expected a step error, got {other:?}"),
    }
    let mut object = local(&p, Subsystem::Object, LocalKind::ObjectAware);
    assert!(matches!(
        object.begin_step(
            1,
            &Measurement {
                arm: None,
                object: None
            }
        ),
        Err(Error::Step(_))
    ));
}
