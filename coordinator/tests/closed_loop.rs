//! The closed loop of docs/model.md "Receding horizon" in one process: the hierarchical loop (coordination over
//! the in-process transport, the subsystems' state kept across steps) against the
//! centralised loop on the same plant, across a push; the asymmetric response to a
//! sideways push; the real-time iteration; settings and failures named by step.

use coordinator::closed_loop::{
    run_closed_loop, Centralized, ClosedLoopOptions, ClosedLoopResult, Controller, Hierarchical,
    StepInput, StepPlan,
};
use coordinator::coordination::CoordinationOptions;
use coordinator::transport::InProcess;
use coordinator::Error;
use subsystem_node::local::default_options;
use subsystem_node::model::Problem;
use subsystem_node::scenario::{builtin, Scenario};
use subsystem_node::solver::SolveStatus;

fn scenario(name: &str) -> Scenario {
    builtin(name).expect("built-in")
}

fn options(steps: usize) -> ClosedLoopOptions {
    ClosedLoopOptions {
        steps,
        iterations_per_step: None,
        compare_centralized: false,
    }
}

fn hierarchical(s: &Scenario) -> Hierarchical<InProcess> {
    let coordination = CoordinationOptions::default();
    let kind = coordination.method.local_kind();
    let transport =
        InProcess::new(&Problem::new(s), kind, default_options(kind)).expect("local problems");
    Hierarchical::new(transport, coordination)
}

fn centralised(s: &Scenario, o: &ClosedLoopOptions) -> ClosedLoopResult {
    run_closed_loop(s, &mut Centralized::default(), o).expect("centralised loop")
}

fn torque_gap(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).abs().max((a[1] - b[1]).abs())
}

/// `dual-arm-push` over 8 steps (0 .. 0.8 s, the push on step 5's interval): every step
/// of both loops converges, the applied torques agree to 1e-9 N m, `J_cl` to 1e-12.
#[test]
fn the_hierarchical_loop_is_the_centralised_loop_across_a_push() {
    let s = scenario("dual-arm-push");
    let mut o = options(8);
    let central = centralised(&s, &o);
    o.compare_centralized = true;
    let hier = run_closed_loop(&s, &mut hierarchical(&s), &o).expect("hierarchical loop");
    assert_eq!(hier.steps.len(), 8);
    assert!(
        central.unconverged_steps().is_empty(),
        "{:?}",
        central.steps
    );
    assert!(hier.unconverged_steps().is_empty(), "{:?}", hier.steps);
    let difference = central.max_applied_torque_difference(&hier);
    assert!(
        difference <= 1e-9,
        "applied torques {difference:e} N m apart"
    );
    let gap = (hier.closed_loop_cost - central.closed_loop_cost).abs() / central.closed_loop_cost;
    assert!(gap <= 1e-12, "J_cl gap {gap:e}");
    for step in &hier.steps {
        let g = step.gap_to_centralized.expect("asked for");
        assert!(g <= 1e-12, "step {}: J_k gap {g:e}", step.k);
        assert!(step.iterations >= 1 && step.rounds > step.iterations);
        assert_eq!(step.deadline_met, step.solve_seconds <= 0.1);
    }
    assert_eq!(hier.controller, "newton-krylov");
    assert_eq!(central.controller, "centralized");
    // The plant recorded 8 intervals; the push acted on fine steps 100 .. 120.
    assert_eq!(hier.trajectory.times.len(), 161);
    let pushed: Vec<usize> = (0..160)
        .filter(|&j| hier.push_forces[j] != [0.0, 0.0])
        .collect();
    assert_eq!(pushed, (100..120).collect::<Vec<_>>());
    // The push changed the loop: the same loop without it applies other torques after.
    let quiet = centralised(&scenario("dual-arm"), &options(8));
    let before = central.steps[5].applied_torques[0];
    assert_eq!(
        before, quiet.steps[5].applied_torques[0],
        "nothing before the push"
    );
    let after = torque_gap(
        central.steps[7].applied_torques[0],
        quiet.steps[7].applied_torques[0],
    );
    assert!(
        after > 0.1,
        "the push moved arm 1's torque only {after} N m"
    );
}

/// A sideways push on the symmetric `dual-arm`: before it the mirrored arms apply the
/// same torques, after it they do not (the coupling is asymmetric).
#[test]
fn after_a_sideways_push_the_arms_torques_differ() {
    let r = centralised(&scenario("dual-arm-push"), &options(8));
    for step in &r.steps[..=5] {
        let [a, b] = [step.applied_torques[0], step.applied_torques[1]];
        assert!(torque_gap(a, b) <= 1e-9, "step {}: {a:?} {b:?}", step.k);
    }
    let largest = r.steps[6..]
        .iter()
        .map(|s| torque_gap(s.applied_torques[0], s.applied_torques[1]))
        .fold(0.0, f64::max);
    assert!(
        largest > 0.1,
        "the arms' torques differ by only {largest} N m"
    );
}

/// Step 0 of the loop is the open-loop problem, solved from the guess.
#[test]
fn the_first_step_is_the_open_loop_optimum() {
    let s = scenario("dual-arm");
    let r = centralised(&s, &options(1));
    let open = coordinator::centralized::solve_centralized(
        &Problem::new(&s),
        None,
        &coordinator::centralized::default_options(),
    )
    .expect("solves");
    assert_eq!(r.steps[0].step_cost, open.cost.total());
    assert_eq!(
        r.steps[0].applied_torques,
        vec![
            [open.torques[0], open.torques[1]],
            [open.torques[20], open.torques[21]]
        ]
    );
}

/// The same plant for both loops: with noise and a mass mismatch too, they agree.
#[test]
fn noise_and_mismatch_reach_both_loops_alike() {
    let mut s = scenario("dual-arm-push");
    s.plant.object_mass = 0.3;
    let noise = &mut s.plant.noise;
    (noise.seed, noise.arm_angles, noise.arm_velocities) = (3, 1e-3, 1e-2);
    (noise.object_position, noise.object_velocity) = (5e-4, 5e-3);
    s.validate().expect("valid");
    let o = options(3);
    let central = centralised(&s, &o);
    let hier = run_closed_loop(&s, &mut hierarchical(&s), &o).expect("hierarchical loop");
    assert!(hier.unconverged_steps().is_empty());
    assert!(central.max_applied_torque_difference(&hier) <= 1e-9);
    // Not the nominal loop.
    let nominal = centralised(&scenario("dual-arm-push"), &o);
    assert!(nominal.max_applied_torque_difference(&central) > 1e-3);
}

/// The real-time iteration: each step stops after one outer iteration and applies what
/// it has; its closed loop differs from the converged one.
#[test]
fn the_real_time_iteration_applies_one_iteration_per_step() {
    let s = scenario("dual-arm-push");
    let converged = centralised(&s, &options(6));
    let mut o = options(6);
    o.iterations_per_step = Some(1);
    for mut controller in [
        Box::new(hierarchical(&s)) as Box<dyn Controller>,
        Box::new(Centralized::default()),
    ] {
        let r = run_closed_loop(&s, controller.as_mut(), &o).expect("runs");
        for step in &r.steps {
            assert_eq!(step.iterations, 1, "{}", r.controller);
            assert_eq!(step.status, SolveStatus::MaxIterations, "{}", r.controller);
        }
        let gap = (r.closed_loop_cost - converged.closed_loop_cost).abs();
        assert!(
            gap > 1e-6,
            "{}: one iteration per step is the converged loop",
            r.controller
        );
        assert!(r.closed_loop_cost.is_finite());
    }
}

#[test]
fn bad_settings_name_the_setting() {
    let s = scenario("dual-arm");
    let cases = [
        (options(0), "steps"),
        (options(100_001), "steps"),
        (options(50_001), "steps"),
        (
            ClosedLoopOptions {
                iterations_per_step: Some(0),
                ..options(2)
            },
            "iterations_per_step",
        ),
    ];
    for (o, name) in cases {
        match run_closed_loop(&s, &mut Centralized::default(), &o) {
            Err(Error::Setting { field, .. }) => assert_eq!(field, name, "{o:?}"),
            other => panic!("{o:?}: expected a setting error, got {other:?}"),
        }
    }
}

/// A controller that plans with `plan` until step `fail_at`.
struct Scripted {
    fail_at: usize,
    plan: fn(&StepInput<'_>) -> coordinator::Result<StepPlan>,
}

impl Controller for Scripted {
    fn name(&self) -> String {
        "scripted".into()
    }

    fn solve_step(&mut self, input: &StepInput<'_>) -> coordinator::Result<StepPlan> {
        if input.step == self.fail_at {
            return Err(Error::Transport {
                party: subsystem_node::local::Subsystem::Arm(1).into(),
                reason: "gone".into(),
            });
        }
        (self.plan)(input)
    }
}

fn hold(input: &StepInput<'_>) -> coordinator::Result<StepPlan> {
    Ok(StepPlan {
        torques: input.warm_start.to_vec(),
        status: SolveStatus::Converged,
        iterations: 0,
        rounds: 0,
        cost: 0.0,
    })
}

fn nan_plan(input: &StepInput<'_>) -> coordinator::Result<StepPlan> {
    let mut plan = hold(input)?;
    plan.torques[3] = f64::NAN;
    Ok(plan)
}

#[test]
fn a_failed_step_stops_the_loop_naming_the_step_and_subsystem() {
    let s = scenario("dual-arm");
    let mut c = Scripted {
        fail_at: 3,
        plan: hold,
    };
    let err = run_closed_loop(&s, &mut c, &options(5)).expect_err("fails");
    match &err {
        Error::Step { step, source } => {
            assert_eq!(*step, 3);
            assert!(matches!(**source, Error::Transport { .. }));
        }
        other => panic!("expected a step error, got {other:?}"),
    }
    let message = err.to_string();
    assert!(
        message.contains("step 3") && message.contains("arm-2"),
        "{message}"
    );
    // The guess held on every step is what the warm start shifts: constant.
    let r = run_closed_loop(
        &s,
        &mut Scripted {
            fail_at: usize::MAX,
            plan: hold,
        },
        &options(3),
    )
    .expect("runs");
    let guess = s.initial_guess();
    assert!(r.steps.iter().all(|step| step.applied_torques == guess));
    let mut c = Scripted {
        fail_at: usize::MAX,
        plan: nan_plan,
    };
    match run_closed_loop(&s, &mut c, &options(2)) {
        Err(Error::Step { step: 0, source }) => {
            assert!(matches!(*source, Error::Invariant(_)), "{source}")
        }
        other => panic!("expected a step error, got {other:?}"),
    }
}
