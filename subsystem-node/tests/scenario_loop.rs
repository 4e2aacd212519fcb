//! The closed loop's scenario fields (docs/model.md "Receding horizon"): `[mpc] steps`, `[plant] object_mass`,
//! `[[plant.push]]` and `[plant.noise]`: defaults, built-ins, printing, and every bad
//! value refused with its TOML path.

use subsystem_node::scenario::{
    builtin, parse_scenario, NoiseSpec, PushSpec, Scenario, MAX_GRID_POINTS, MAX_STEPS,
};
use subsystem_node::Error;

mod common;
use common::{check_mutations, Want};

fn scenario(name: &str) -> Scenario {
    builtin(name).unwrap_or_else(|err| panic!("built-in {name}: {err}"))
}

fn toml_of(s: &Scenario) -> String {
    s.to_toml().expect("a valid scenario writes TOML")
}

#[test]
fn every_builtin_states_the_loop_and_a_plant_equal_to_the_model() {
    for name in [
        "dual-arm",
        "dual-arm-paper",
        "dual-arm-push",
        "ring-2",
        "ring-5",
    ] {
        let s = scenario(name);
        assert_eq!(s.mpc.steps, 20, "{name}");
        assert_eq!(s.plant.object_mass, s.object.mass, "{name}: no mismatch");
        assert_eq!(s.plant.noise, NoiseSpec::default(), "{name}: no noise");
        let text = toml_of(&s);
        assert!(text.contains("\n[mpc]\nsteps = 20\n"), "{name}:\n{text}");
        assert!(
            text.contains("\n[plant]\nobject_mass = 0.25\n"),
            "{name}:\n{text}"
        );
        assert!(
            text.contains(
                "\n[plant.noise]\nseed = 0\narm_angles = 0.0\narm_velocities = 0.0\n\
                 object_position = 0.0\nobject_velocity = 0.0\n"
            ),
            "{name}:\n{text}"
        );
        assert_eq!(
            text.contains("[[plant.push]]"),
            name == "dual-arm-push",
            "{name}: only dual-arm-push pushes"
        );
    }
}

#[test]
fn dual_arm_push_is_dual_arm_with_one_push() {
    let push = scenario("dual-arm-push");
    assert_eq!(
        push.plant.pushes,
        vec![PushSpec {
            start: 0.5,
            duration: 0.1,
            force: [1.0, 0.0],
        }]
    );
    let mut dual = scenario("dual-arm");
    assert!(dual.plant.pushes.is_empty());
    dual.name = "dual-arm-push".into();
    dual.plant.pushes = push.plant.pushes.clone();
    assert_eq!(dual, push);
    let text = toml_of(&push);
    assert!(
        text.contains("\n[[plant.push]]\nstart = 0.5\nduration = 0.1\nforce = [1.0, 0.0]\n"),
        "{text}"
    );
}

/// A file without the loop's sections: 20 steps, the model's mass, no push, no noise.
#[test]
fn a_file_without_the_loop_sections_gets_the_defaults() {
    let dual = scenario("dual-arm");
    let text = toml_of(&dual);
    let start = text.find("\n[mpc]").expect("has [mpc]");
    let end = text.find("\n[[arm]]").expect("has arms");
    let bare = format!("{}{}", &text[..start], &text[end..]);
    assert!(!bare.contains("plant") && !bare.contains("mpc"));
    let s = parse_scenario(&bare).expect("parses");
    assert_eq!(s, dual);

    // The plant's mass defaults to the model's, also when the model's is not 0.25.
    let heavy = bare.replacen("mass = 0.25", "mass = 0.5", 1);
    let s = parse_scenario(&heavy).expect("parses");
    assert_eq!((s.object.mass, s.plant.object_mass), (0.5, 0.5));

    // Partial sections: the rest defaults.
    let partial = format!(
        "{}\n[mpc]\n\n[plant]\nobject_mass = 0.3\n[plant.noise]\nseed = 7\narm_angles = 0.01\n{}",
        &text[..start],
        &text[end..]
    );
    let s = parse_scenario(&partial).unwrap_or_else(|err| panic!("{err}\n{partial}"));
    assert_eq!(s.mpc.steps, 20);
    assert_eq!(s.plant.object_mass, 0.3);
    assert_eq!(
        s.plant.noise,
        NoiseSpec {
            seed: 7,
            arm_angles: 0.01,
            ..NoiseSpec::default()
        }
    );
    assert_eq!(parse_scenario(&toml_of(&s)).expect("round trip"), s);
}

#[test]
fn several_pushes_and_noise_round_trip() {
    let mut s = scenario("dual-arm-push");
    s.plant.pushes.push(PushSpec {
        start: 0.0,
        duration: 1e-2,
        force: [-0.25, 3.5],
    });
    s.plant.object_mass = 0.3;
    s.plant.noise = NoiseSpec {
        seed: 12345,
        arm_angles: 1e-3,
        arm_velocities: 2e-3,
        object_position: 1e-4,
        object_velocity: 5e-4,
    };
    s.mpc.steps = 50;
    s.validate().expect("valid");
    let text = toml_of(&s);
    assert_eq!(text.matches("[[plant.push]]").count(), 2);
    assert_eq!(parse_scenario(&text).expect("parses"), s);
}

#[test]
fn push_fine_steps_round_start_and_end() {
    let h = 0.005;
    let push = |start, duration| PushSpec {
        start,
        duration,
        force: [1.0, 0.0],
    };
    // 0.5 s for 0.1 s: steps 100 .. 120 of 5 ms.
    assert_eq!(push(0.5, 0.1).fine_steps(h), 100..120);
    // Between grid points: 0.5012 s / 5 ms = 100.24 -> 100; 0.5012 + 0.0126 = 0.5138 s
    // -> 102.76 -> 103.
    assert_eq!(push(0.5012, 0.0126).fine_steps(h), 100..103);
    // Half a step rounds away from zero: 0.0025 s -> 0.5 -> 1; 0.0075 s -> 1.5 -> 2.
    assert_eq!(push(0.0025, 0.005).fine_steps(h), 1..2);
    assert_eq!(push(0.0, 0.001).fine_steps(h), 0..0);
}

// ---------------------------------------------------------------------------
// Validation
// ---------------------------------------------------------------------------

/// The loop's length in a printed scenario (`substeps = 20` also ends in `steps = 20`).
const STEPS: &str = "[mpc]\nsteps = 20";

fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(
        text.matches(from).count(),
        1,
        "test table: {from:?} must occur exactly once"
    );
    text.replacen(from, to, 1)
}

#[test]
fn bad_loop_values_name_the_field() {
    use Want::{Field, Parse};
    let base = toml_of(&scenario("dual-arm-push"));
    assert!(parse_scenario(&base).is_ok(), "the unmutated text is valid");
    let with = |from: &str, to: &str| replace_once(&base, from, to);
    let second_push = |body: &str| {
        with(
            "[plant.noise]",
            &format!("[[plant.push]]\n{body}\n\n[plant.noise]"),
        )
    };
    let too_many = format!("[mpc]\nsteps = {}", MAX_STEPS + 1);
    let too_long = format!("[mpc]\nsteps = {}", MAX_GRID_POINTS / 20 + 1);
    let cases: Vec<(&str, String, Want)> = vec![
        (
            "zero steps",
            with(STEPS, "[mpc]\nsteps = 0"),
            Field("mpc.steps"),
        ),
        (
            "steps past the limit",
            with(STEPS, &too_many),
            Field("mpc.steps"),
        ),
        (
            "steps past the grid",
            with(STEPS, &too_long),
            Field("mpc.steps"),
        ),
        (
            "negative steps",
            with(STEPS, "[mpc]\nsteps = -1"),
            Parse("steps"),
        ),
        (
            "fractional steps",
            with(STEPS, "[mpc]\nsteps = 2.5"),
            Parse("steps"),
        ),
        (
            "unknown key in mpc",
            with(STEPS, "[mpc]\nsteps = 20\nhorizon = 3"),
            Parse("horizon"),
        ),
        (
            "zero plant mass",
            with("object_mass = 0.25", "object_mass = 0.0"),
            Field("plant.object_mass"),
        ),
        (
            "negative plant mass",
            with("object_mass = 0.25", "object_mass = -0.25"),
            Field("plant.object_mass"),
        ),
        (
            "NaN plant mass",
            with("object_mass = 0.25", "object_mass = nan"),
            Field("plant.object_mass"),
        ),
        (
            "infinite plant mass",
            with("object_mass = 0.25", "object_mass = inf"),
            Field("plant.object_mass"),
        ),
        (
            "unknown key in plant",
            with("object_mass = 0.25", "object_mass = 0.25\nfriction = 1.0"),
            Parse("friction"),
        ),
        (
            "negative push start",
            with("start = 0.5", "start = -0.5"),
            Field("plant.push[0].start"),
        ),
        (
            "NaN push start",
            with("start = 0.5", "start = nan"),
            Field("plant.push[0].start"),
        ),
        (
            "zero duration",
            with("duration = 0.1", "duration = 0.0"),
            Field("plant.push[0].duration"),
        ),
        (
            "negative duration",
            with("duration = 0.1", "duration = -0.1"),
            Field("plant.push[0].duration"),
        ),
        (
            "NaN duration",
            with("duration = 0.1", "duration = nan"),
            Field("plant.push[0].duration"),
        ),
        (
            "infinite duration",
            with("duration = 0.1", "duration = inf"),
            Field("plant.push[0].duration"),
        ),
        (
            "duration shorter than a fine step",
            with("duration = 0.1", "duration = 0.002"),
            Field("plant.push[0].duration"),
        ),
        (
            "infinite force",
            with("force = [1.0, 0.0]", "force = [inf, 0.0]"),
            Field("plant.push[0].force"),
        ),
        (
            "NaN force",
            with("force = [1.0, 0.0]", "force = [1.0, nan]"),
            Field("plant.push[0].force"),
        ),
        (
            "missing force",
            with("force = [1.0, 0.0]\n", ""),
            Parse("force"),
        ),
        (
            "unknown key in push",
            with("duration = 0.1", "duration = 0.1\nstrength = 2.0"),
            Parse("strength"),
        ),
        (
            "bad second push",
            second_push("start = 0.7\nduration = -1.0\nforce = [0.0, 1.0]"),
            Field("plant.push[1].duration"),
        ),
        (
            "negative angle noise",
            with("arm_angles = 0.0", "arm_angles = -1e-3"),
            Field("plant.noise.arm_angles"),
        ),
        (
            "NaN rate noise",
            with("arm_velocities = 0.0", "arm_velocities = nan"),
            Field("plant.noise.arm_velocities"),
        ),
        (
            "negative position noise",
            with("object_position = 0.0", "object_position = -1.0"),
            Field("plant.noise.object_position"),
        ),
        (
            "infinite velocity noise",
            with("object_velocity = 0.0", "object_velocity = inf"),
            Field("plant.noise.object_velocity"),
        ),
        (
            "negative seed",
            with("seed = 0", "seed = -1"),
            Parse("seed"),
        ),
        (
            "unknown key in noise",
            with("seed = 0", "seed = 0\ntorques = 0.1"),
            Parse("torques"),
        ),
    ];
    check_mutations(&base, &cases);
}

#[test]
fn loop_errors_say_what_is_wrong() {
    let base = toml_of(&scenario("dual-arm-push"));
    let message = |from: &str, to: &str| {
        parse_scenario(&replace_once(&base, from, to))
            .expect_err("refused")
            .to_string()
    };
    let m = message("duration = 0.1", "duration = 0.002");
    assert!(
        m.contains("plant.push[0].duration") && m.contains("covers no fine step"),
        "{m}"
    );
    let m = message(STEPS, "[mpc]\nsteps = 0");
    assert!(m.contains("mpc.steps") && m.contains("positive"), "{m}");
    let m = message("arm_angles = 0.0", "arm_angles = -0.5");
    assert!(
        m.contains("plant.noise.arm_angles") && m.contains("-0.5"),
        "{m}"
    );
}

#[test]
fn a_seed_beyond_toml_integers_cannot_be_written() {
    let mut s = scenario("dual-arm");
    s.plant.noise.seed = u64::MAX;
    s.validate().expect("any seed is valid");
    match s.to_toml() {
        Err(Error::Scenario { field, .. }) => assert_eq!(field, "plant.noise.seed"),
        other => panic!("expected a `plant.noise.seed` error, got {other:?}"),
    }
}
