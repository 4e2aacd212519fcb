//! The plant of the closed loop (docs/model.md "Receding horizon") against the model: with no push and no
//! mismatch an interval of the plant ends bit for bit where a plan predicts, and the
//! closed-loop cost along a horizon is the OCP's `J`; pushes act on exactly the fine
//! steps docs/model.md "Receding horizon" names and add; a heavier plant load sags; the noise is reproducible
//! from its seed and never touches the plant's own state.

mod common;

use common::{scenario, torques, Rng};
use subsystem_node::model::Problem;
use subsystem_node::plant::Plant;
use subsystem_node::receding::SystemState;
use subsystem_node::scenario::{NoiseSpec, PushSpec, Scenario};
use subsystem_node::sweep::{Cluster, Inputs, Sweep};
use subsystem_node::Error;

/// Interval `k` of every arm's plan (`2N` per arm, concatenated).
fn interval(plan: &[f64], arms: usize, k: usize) -> Vec<[f64; 2]> {
    let n = plan.len() / arms;
    (0..arms)
        .map(|a| [plan[a * n + 2 * k], plan[a * n + 2 * k + 1]])
        .collect()
}

fn inputs(tau: &[f64]) -> Inputs<'_, f64> {
    Inputs {
        tau_ff: tau,
        exo_position: &[],
        exo_force: &[],
        arm_price: &[],
        object_price: &[],
    }
}

/// The coupled sweep's grid state `j` as a [`SystemState`].
fn grid_state(sweep: &Sweep<f64>, arms: usize, j: usize) -> SystemState {
    let nx = sweep.state_dim();
    let x = &sweep.states()[j * nx..(j + 1) * nx];
    SystemState {
        arms: (0..arms)
            .map(|a| std::array::from_fn(|r| x[4 * a + r]))
            .collect(),
        object: std::array::from_fn(|r| x[4 * arms + r]),
    }
}

fn bits(s: &SystemState) -> Vec<u64> {
    s.arms
        .iter()
        .flatten()
        .chain(&s.object)
        .map(|v| v.to_bits())
        .collect()
}

/// `dual-arm` with a sinusoidal force and position reference, so that a horizon's
/// absolute time matters.
fn moving_reference(name: &str) -> Scenario {
    let mut s = scenario(name);
    s.cost.force_reference.amplitude = [0.3, -0.2];
    s.cost.force_reference.period = 0.7;
    s.cost.position_reference.amplitude = [0.01, 0.005];
    s.cost.position_reference.period = 1.3;
    s.validate().expect("valid");
    s
}

/// A plant advanced `steps` intervals with perturbed holding torques, somewhere away
/// from the scenario's initial state.
fn plant_after(s: &Scenario, steps: usize, rng: &mut Rng) -> Plant {
    let mut plant = Plant::new(s).expect("valid scenario");
    let p = Problem::new(s);
    for _ in 0..steps {
        let tau = torques(&p, rng, 0.3);
        plant
            .advance(&interval(&tau, p.arm_count(), 0))
            .expect("finite torques");
    }
    plant
}

#[test]
fn an_interval_of_the_plant_is_the_plans_prediction_bit_for_bit() {
    let mut rng = Rng(11);
    for (name, steps) in [("dual-arm", 0), ("dual-arm", 3), ("ring-3", 2)] {
        let s = moving_reference(name);
        let mut plant = plant_after(&s, steps, &mut rng);
        let measured = plant.measure();
        assert_eq!(measured, plant.state(), "no noise: measured = true state");
        let p = Problem::at_step(&s, steps, &measured).expect("step problem");
        let plan = torques(&p, &mut rng, 0.5);
        let mut sweep = Sweep::<f64>::new(&p, Cluster::coupled(&p));
        sweep.forward(&inputs(&plan));
        plant
            .advance(&interval(&plan, p.arm_count(), 0))
            .expect("finite torques");
        let predicted = grid_state(&sweep, p.arm_count(), p.substeps);
        assert_eq!(
            bits(&plant.state()),
            bits(&predicted),
            "{name} step {steps}: plant {:?} against plan {predicted:?}",
            plant.state()
        );
    }
}

#[test]
fn closed_loop_cost_along_a_horizon_is_the_ocp_cost() {
    let mut rng = Rng(5);
    for (name, steps) in [("dual-arm", 0), ("dual-arm", 4), ("ring-3", 3)] {
        let s = moving_reference(name);
        let mut plant = plant_after(&s, steps, &mut rng);
        let before = plant.cost();
        let p = Problem::at_step(&s, steps, &plant.measure()).expect("step problem");
        let plan = torques(&p, &mut rng, 0.5);
        let mut sweep = Sweep::<f64>::new(&p, Cluster::coupled(&p));
        let j = sweep.forward(&inputs(&plan));
        for k in 0..p.intervals {
            plant
                .advance(&interval(&plan, p.arm_count(), k))
                .expect("finite torques");
        }
        // The whole horizon, bit for bit.
        let na = p.arm_count();
        let t = plant.trajectory();
        let first = steps * p.substeps;
        for j in 0..=p.fine_steps() {
            let x = grid_state(&sweep, na, j);
            assert_eq!(t.object_positions[first + j], [x.object[0], x.object[1]]);
            for a in 0..na {
                assert_eq!(t.arm_rates[a][first + j], [x.arms[a][2], x.arms[a][3]]);
            }
        }
        let after = plant.cost();
        // The increments of running sums of 200 terms: their rounding is relative to the
        // sums (eps sqrt(200) |J_cl| typically), not to J.
        let rel = |a: f64, b: f64| (a - b).abs() / after.total();
        let (arms, object) = (after.arms - before.arms, after.object - before.object);
        assert!(rel(arms, j.arms) <= 1e-14, "{name}: {arms} vs {}", j.arms);
        assert!(
            rel(object, j.object) <= 1e-14,
            "{name}: {object} vs {}",
            j.object
        );
        if steps == 0 {
            // The same sums in the same order.
            assert_eq!(after, j, "{name}: J_cl of the first horizon is J exactly");
        }
        // References at absolute time matter: the step's problem built with the
        // references of t = 0 costs something else.
        let mut early = p.clone();
        early.set_step(0);
        let mut sweep0 = Sweep::<f64>::new(&early, Cluster::coupled(&early));
        let j0 = sweep0.forward(&inputs(&plan));
        if steps > 0 {
            assert!(
                (j0.object - j.object).abs() > 1e-6 * j.object,
                "{name}: the test has teeth"
            );
        }
    }
}

#[test]
fn the_plant_records_its_fine_grid() {
    let s = scenario("ring-3");
    let mut rng = Rng(2);
    let plant = plant_after(&s, 3, &mut rng);
    let t = plant.trajectory();
    assert_eq!(plant.fine_steps(), 60);
    assert_eq!(t.times.len(), 61);
    assert_eq!(t.motor_torques.len(), 3);
    assert!(t.motor_torques.iter().all(|m| m.len() == 60));
    assert!(t.arm_angles.iter().all(|m| m.len() == 61));
    assert_eq!(t.object_positions.len(), 61);
    assert_eq!(*t.times.last().unwrap(), 60.0 * 0.005);
    let last = plant.state();
    assert_eq!(t.arm_angles[2][60], [last.arms[2][0], last.arms[2][1]]);
    assert_eq!(t.object_velocities[60], [last.object[2], last.object[3]]);
    assert_eq!(plant.push_forces(), vec![[0.0, 0.0]; 60]);
}

fn with_pushes(pushes: &[PushSpec]) -> Scenario {
    let mut s = scenario("dual-arm");
    s.plant.pushes = pushes.to_vec();
    s.validate().expect("valid pushes");
    s
}

fn push(start: f64, duration: f64, force: [f64; 2]) -> PushSpec {
    PushSpec {
        start,
        duration,
        force,
    }
}

/// A plant of `s` run `steps` intervals at the holding torques.
fn run_holding(s: &Scenario, steps: usize) -> Plant {
    let mut plant = Plant::new(s).expect("valid");
    let hold = s.initial_guess();
    for _ in 0..steps {
        plant.advance(&hold).expect("finite");
    }
    plant
}

#[test]
fn pushes_act_on_the_fine_steps_of_spec_10() {
    // 0.0512 s / 5 ms = 10.24 -> 10; (0.0512 + 0.0321) / 5 ms = 16.66 -> 17.
    let one = run_holding(&with_pushes(&[push(0.0512, 0.0321, [0.8, -0.3])]), 2);
    let forces = one.push_forces();
    for (j, f) in forces.iter().enumerate() {
        let want = if (10..17).contains(&j) {
            [0.8, -0.3]
        } else {
            [0.0, 0.0]
        };
        assert_eq!(*f, want, "fine step {j}");
    }
    // Before the first pushed step the trajectory is the unpushed one, bit for bit;
    // from the step after it, it is not.
    let none = run_holding(&scenario("dual-arm"), 2);
    let (a, b) = (one.trajectory(), none.trajectory());
    assert_eq!(a.object_velocities[..=10], b.object_velocities[..=10]);
    assert_ne!(a.object_velocities[11], b.object_velocities[11]);
    // The push accelerates the load by d / M over the step (to first order in h).
    let h = 0.005;
    let dv = [
        a.object_velocities[11][0] - b.object_velocities[11][0],
        a.object_velocities[11][1] - b.object_velocities[11][1],
    ];
    let want = [0.8 / 0.25 * h, -0.3 / 0.25 * h];
    for c in 0..2 {
        assert!(
            (dv[c] - want[c]).abs() <= 0.02 * want[c].abs(),
            "dv {dv:?} against d h / M = {want:?}"
        );
    }
    // The push is not part of f_ext: the force error at the first pushed grid point is
    // the unpushed one (the state there is the same).
    assert_eq!(a.force_error[10], b.force_error[10]);
}

#[test]
fn several_pushes_add() {
    let a = [0.5, 0.25];
    let b = [-0.125, 1.0];
    let sum = [a[0] + b[0], a[1] + b[1]];
    // Steps 10..20 with a, 15..25 with b ...
    let overlapping = with_pushes(&[push(0.05, 0.05, a), push(0.075, 0.05, b)]);
    // ... is a on 10..15, a + b on 15..20, b on 20..25.
    let pieces = with_pushes(&[
        push(0.05, 0.025, a),
        push(0.075, 0.025, sum),
        push(0.1, 0.025, b),
    ]);
    let (x, y) = (run_holding(&overlapping, 2), run_holding(&pieces, 2));
    assert_eq!(x.push_forces(), y.push_forces());
    assert_eq!(x.push_forces()[17], sum);
    assert_eq!(x.push_forces()[22], b);
    assert_eq!(bits(&x.state()), bits(&y.state()));
    assert_eq!(x.cost(), y.cost());
}

#[test]
fn a_heavier_plant_load_sags() {
    let nominal = scenario("dual-arm");
    let mut heavy = nominal.clone();
    heavy.plant.object_mass = 0.5;
    heavy.validate().expect("valid");
    let (n, h) = (run_holding(&nominal, 1), run_holding(&heavy, 1));
    // At the start the springs carry 0.25 kg: the plant's 0.5 kg accelerates down at
    // g (1 - 0.25/0.5) (gravity acts on the plant's mass).
    let dt = 0.005;
    let v1 = h.trajectory().object_velocities[1][1];
    let want = -9.81 * 0.5 * dt;
    assert!((v1 - want).abs() <= 0.02 * want.abs(), "{v1} vs {want}");
    // The nominal plant barely moves; the heavy load sinks centimetres in 0.1 s.
    let y0 = nominal.object.position[1];
    let (dn, dh) = (n.state().object[1] - y0, h.state().object[1] - y0);
    assert!(dn.abs() < 1e-3, "nominal moves {dn}");
    assert!(dh < -0.01, "heavy load sags only {dh}");
    // The controller's model is not the plant: the problem keeps the model's mass.
    assert_eq!(h.problem().object.mass, 0.25);
}

fn noisy(seed: u64) -> Scenario {
    let mut s = scenario("dual-arm");
    s.plant.noise = NoiseSpec {
        seed,
        arm_angles: 1e-3,
        arm_velocities: 2e-2,
        object_position: 0.0,
        object_velocity: 5e-3,
    };
    s.validate().expect("valid");
    s
}

#[test]
fn noise_is_reproducible_from_its_seed_and_leaves_the_state_alone() {
    let steps = 300;
    let mut quiet = Plant::new(&scenario("dual-arm")).expect("valid");
    let mut one = Plant::new(&noisy(1)).expect("valid");
    let mut again = Plant::new(&noisy(1)).expect("valid");
    let mut other = Plant::new(&noisy(2)).expect("valid");
    let hold = scenario("dual-arm").initial_guess();
    let mut errors: [Vec<f64>; 3] = Default::default();
    for _ in 0..steps {
        let m = one.measure();
        assert_eq!(bits(&m), bits(&one.measure()), "a step measures once");
        assert_eq!(bits(&m), bits(&again.measure()), "same seed, same noise");
        assert_ne!(m, other.measure(), "another seed, other noise");
        let truth = one.state();
        assert_eq!(
            bits(&truth),
            bits(&quiet.state()),
            "noise never moves the plant"
        );
        assert_eq!(
            [m.object[0], m.object[1]],
            [truth.object[0], truth.object[1]]
        );
        for (a, x) in m.arms.iter().enumerate() {
            for r in 0..4 {
                errors[r / 2].push(x[r] - truth.arms[a][r]);
            }
        }
        errors[2].extend([m.object[2] - truth.object[2], m.object[3] - truth.object[3]]);
        for plant in [&mut quiet, &mut one, &mut again, &mut other] {
            plant.advance(&hold).expect("finite");
        }
    }
    for (e, std) in errors.iter().zip([1e-3, 2e-2, 5e-3]) {
        let n = e.len() as f64;
        let mean = e.iter().sum::<f64>() / n;
        let sd = (e.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
        assert!(mean.abs() < 4.0 * std / n.sqrt(), "mean {mean} of {std}");
        assert!((sd / std - 1.0).abs() < 0.1, "deviation {sd} of {std}");
    }
}

#[test]
fn bad_torques_are_refused_and_nothing_is_applied() {
    let mut plant = Plant::new(&scenario("dual-arm")).expect("valid");
    let start = plant.state();
    match plant.advance(&[[0.0, 0.0]]) {
        Err(Error::Dimension { expected, got, .. }) => assert_eq!((expected, got), (2, 1)),
        other => panic!("expected a dimension error, got {other:?}"),
    }
    match plant.advance(&[[0.0, 0.0], [f64::NAN, 0.0]]) {
        Err(Error::NonFinite(what)) => assert!(what.contains("arm-2"), "{what}"),
        other => panic!("expected a non-finite error, got {other:?}"),
    }
    assert_eq!(plant.state(), start);
    assert_eq!((plant.steps(), plant.fine_steps()), (0, 0));
    let mut bad = scenario("dual-arm");
    bad.plant.object_mass = -1.0;
    match Plant::new(&bad) {
        Err(Error::Scenario { field, .. }) => assert_eq!(field, "plant.object_mass"),
        other => panic!("expected a scenario error, got {other:?}"),
    }
}
