//! The receding horizon's pieces without a plant (docs/model.md "Receding horizon"): the step-`k` problem
//! (measured initial state, references at absolute time, servo set points at the
//! scenario's `q0`), the warm start shifted by one interval, and the plan a paced plant
//! applies.

mod common;

use common::{problem, scenario};
use subsystem_node::model::Problem;
use subsystem_node::receding::{
    select_plan, shift_sequence, shift_torques, AppliedPlan, PlanArrival, PlanChoice, SystemState,
};
use subsystem_node::Error;

fn measured(p: &Problem) -> SystemState {
    let mut x = SystemState::initial(p);
    x.arms[0] = [0.51, 1.17, 0.3, -0.2];
    x.arms[1][3] = 0.05;
    x.object = [0.352, 0.297, 0.01, -0.04];
    x
}

#[test]
fn step_zero_from_the_initial_state_is_the_scenarios_problem() {
    let s = scenario("dual-arm");
    let p = Problem::new(&s);
    let q = Problem::at_step(&s, 0, &SystemState::initial(&p)).expect("fits");
    assert_eq!(q.force_reference, p.force_reference);
    assert_eq!(q.position_reference, p.position_reference);
    for (a, b) in q.arms.iter().zip(&p.arms) {
        assert_eq!((a.initial, a.q0), (b.initial, b.q0));
    }
    assert_eq!(q.object.initial_state(), p.object.initial_state());
}

#[test]
fn a_step_starts_from_the_measurement_with_the_servo_at_q0() {
    let s = scenario("dual-arm");
    let p = Problem::new(&s);
    let x = measured(&p);
    let q = Problem::at_step(&s, 3, &x).expect("fits");
    assert_eq!(SystemState::initial(&q), x);
    for (a, arm) in q.arms.iter().enumerate() {
        assert_eq!(
            arm.q0, s.arms[a].angles,
            "set point stays the scenario's q0"
        );
    }
    // The servo pulls toward q0, not toward the measured angles: at the measured state
    // the feedback is B^{-1} (kp (q0 - q) - kd w).
    let xa = x.arms[0];
    let tau = q.arms[0].motor_torque(&xa, [0.0, 0.0]);
    let q0 = s.arms[0].angles;
    let fb = [
        20.0 * (q0[0] - xa[0]) - 1.5 * xa[2],
        20.0 * (q0[1] - xa[1]) - 1.5 * xa[3],
    ];
    assert_eq!(tau, [fb[0] + fb[1], fb[1]]);
}

#[test]
fn references_move_on_with_the_loop() {
    let mut s = scenario("dual-arm");
    s.cost.force_reference.amplitude = [0.2, 0.1];
    s.cost.position_reference.amplitude = [0.0, 0.01];
    s.cost.position_reference.period = 0.45;
    // A horizon 7 intervals longer: its sample k s + j is step k's sample j.
    let mut long = s.clone();
    long.horizon.intervals += 7;
    let pl = Problem::new(&long);
    let x = SystemState::initial(&pl);
    for k in [1, 4, 7] {
        let q = Problem::at_step(&s, k, &x).expect("fits");
        let first = k * q.substeps;
        let n = q.force_reference.len();
        assert_eq!(q.force_reference[..], pl.force_reference[first..first + n]);
        assert_eq!(
            q.position_reference[..],
            pl.position_reference[first..first + n]
        );
        assert_ne!(q.force_reference[0], pl.force_reference[0]);
    }
}

#[test]
fn bad_measurements_name_the_subsystem() {
    let s = scenario("dual-arm");
    let p = Problem::new(&s);
    let mut x = measured(&p);
    x.arms[1][2] = f64::NAN;
    match Problem::at_step(&s, 1, &x) {
        Err(Error::NonFinite(what)) => assert!(what.contains("arm-2 measured"), "{what}"),
        other => panic!("expected a non-finite error, got {other:?}"),
    }
    let mut x = measured(&p);
    x.object[0] = f64::INFINITY;
    match Problem::at_step(&s, 1, &x) {
        Err(Error::NonFinite(what)) => assert!(what.contains("object measured"), "{what}"),
        other => panic!("expected a non-finite error, got {other:?}"),
    }
    let mut x = measured(&p);
    x.arms.pop();
    match Problem::at_step(&s, 1, &x) {
        Err(Error::Dimension { expected, got, .. }) => assert_eq!((expected, got), (2, 1)),
        other => panic!("expected a dimension error, got {other:?}"),
    }
    let mut q = problem("dual-arm");
    assert!(matches!(
        q.set_arm_state(2, [0.0; 4]),
        Err(Error::Dimension { .. })
    ));
}

#[test]
fn torques_shift_by_one_interval_per_arm() {
    // Two arms, N = 3: [a0 a1 a2 | b0 b1 b2], each a pair.
    let mut tau = vec![1., 2., 3., 4., 5., 6., 11., 12., 13., 14., 15., 16.];
    shift_torques(&mut tau, 3).expect("whole plans");
    assert_eq!(
        tau,
        vec![3., 4., 5., 6., 5., 6., 13., 14., 15., 16., 15., 16.]
    );
    assert!(matches!(
        shift_torques(&mut tau[..10], 3),
        Err(Error::Dimension { .. })
    ));
}

#[test]
fn sequences_shift_by_one_interval() {
    // Nf = 6, s = 2: 25 samples, sample n holds (n, -n).
    let (nf, s) = (6, 2);
    let samples = 4 * nf + 1;
    let mut seq: Vec<f64> = (0..samples).flat_map(|n| [n as f64, -(n as f64)]).collect();
    shift_sequence(&mut seq, nf, s).expect("fits");
    for i in 0..samples {
        // i <= 4 (Nf - s) = 16 takes old i + 8; the last 8 take old 24.
        let old = if i <= 4 * (nf - s) { i + 4 * s } else { 4 * nf };
        assert_eq!(
            [seq[2 * i], seq[2 * i + 1]],
            [old as f64, -(old as f64)],
            "{i}"
        );
    }
    assert!(matches!(
        shift_sequence(&mut seq[..48], nf, s),
        Err(Error::Dimension { .. })
    ));
    assert!(matches!(
        shift_sequence(&mut seq, nf, 7),
        Err(Error::Dimension { .. })
    ));
}

fn arrived(step: usize, arrival: f64) -> PlanArrival {
    PlanArrival { step, arrival }
}

fn plan(step: usize, interval: usize, missed: bool) -> PlanChoice {
    PlanChoice {
        applied: AppliedPlan::Plan { step, interval },
        missed,
    }
}

#[test]
fn a_paced_plant_applies_the_most_recent_plan_in_time() {
    let (period, n) = (0.1, 10);
    // Nothing yet: the guess, a miss.
    let guess = PlanChoice {
        applied: AppliedPlan::Guess,
        missed: true,
    };
    assert_eq!(select_plan(0, period, n, &[]), guess);
    // Step 0's plan too late for step 0 (deadline 0.1 s): the guess.
    let late = [arrived(0, 0.13)];
    assert_eq!(select_plan(0, period, n, &late), guess);
    // ... but in time to serve step 1, shifted by one interval.
    assert_eq!(select_plan(1, period, n, &late), plan(0, 1, true));
    // In time, the deadline itself included: its first interval, no miss.
    assert_eq!(
        select_plan(0, period, n, &[arrived(0, 0.1)]),
        plan(0, 0, false)
    );
    let arrivals = [arrived(0, 0.02), arrived(1, 0.15), arrived(2, 0.35)];
    assert_eq!(select_plan(1, period, n, &arrivals), plan(1, 0, false));
    // Step 2's plan missed (0.35 > 0.3): step 1's, its second interval.
    assert_eq!(select_plan(2, period, n, &arrivals), plan(1, 1, true));
    // The most recent plan wins over an earlier one, whatever the order of arrival.
    let shuffled = [arrived(2, 0.35), arrived(1, 0.15), arrived(0, 0.02)];
    assert_eq!(select_plan(3, period, n, &shuffled), plan(2, 1, true));
    // A plan that has run out serves with its last interval.
    assert_eq!(select_plan(14, period, n, &arrivals), plan(2, 9, true));
    // A plan made after the step is not applied to it.
    assert_eq!(select_plan(1, period, n, &[arrived(2, 0.05)]), guess);
    // A shorter pacing period moves every deadline.
    assert_eq!(select_plan(1, 0.05, n, &arrivals), plan(0, 1, true));
}
