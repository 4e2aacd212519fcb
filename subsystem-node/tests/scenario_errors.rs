//! Scenario validation (docs/model.md "Scenarios"): mutations of the `dual-arm` text are
//! refused with the field at fault named, in the error and in its message.

use subsystem_node::scenario::{parse_scenario, Scenario};
use subsystem_node::Error;

mod common;
use common::{check_mutations, scenario, Want};

fn toml_of(s: &Scenario) -> String {
    s.to_toml().expect("a valid scenario writes TOML")
}

// ---------------------------------------------------------------------------
// Validation: mutations of the dual-arm text
// ---------------------------------------------------------------------------

/// Replaces occurrence `n` (0-based) of `from` in `text`; panics (a broken test table)
/// if there is no such occurrence.
fn replace_nth(text: &str, from: &str, to: &str, n: usize) -> String {
    let (at, _) = text
        .match_indices(from)
        .nth(n)
        .unwrap_or_else(|| panic!("test table: no occurrence {n} of {from:?}"));
    format!("{}{}{}", &text[..at], to, &text[at + from.len()..])
}

#[test]
fn bad_scenarios_name_the_field() {
    use Want::{Field, Parse};
    let base = toml_of(&scenario("dual-arm"));
    assert!(parse_scenario(&base).is_ok(), "the unmutated text is valid");
    let angles = format!("angles = [{:?}, {:?}]", 0.4880_f64, 1.1960_f64);
    let arms_at = base.find("[[arm]]").expect("has arms");
    let stiffness = "stiffness = [[100.0, 0.0], [0.0, 100.0]]";
    let nth = |from: &str, to: &str, n: usize| replace_nth(&base, from, to, n);

    let cases: Vec<(&str, String, Want)> = vec![
        (
            "negative link mass",
            nth("mass = 1.0", "mass = -1.0", 0),
            Field("arm[0].links[0].mass"),
        ),
        (
            "zero mass, arm 2",
            nth("mass = 1.0", "mass = 0.0", 2),
            Field("arm[1].links[0].mass"),
        ),
        (
            "zero length",
            nth("length = 0.25", "length = 0.0", 1),
            Field("arm[0].links[1].length"),
        ),
        (
            "com > length",
            nth("com = 0.125", "com = 0.3", 3),
            Field("arm[1].links[1].com"),
        ),
        (
            "zero com",
            nth("com = 0.125", "com = 0.0", 0),
            Field("arm[0].links[0].com"),
        ),
        (
            "zero inertia",
            nth("inertia = 0.005", "inertia = 0.0", 2),
            Field("arm[1].links[0].inertia"),
        ),
        (
            "zero substeps",
            nth("substeps = 20", "substeps = 0", 0),
            Field("horizon.substeps"),
        ),
        (
            "zero intervals",
            nth("intervals = 10", "intervals = 0", 0),
            Field("horizon.intervals"),
        ),
        (
            "negative interval",
            nth("interval = 0.1", "interval = -0.1", 0),
            Field("horizon.interval"),
        ),
        (
            "too many grid points",
            nth("substeps = 20", "substeps = 200000", 0),
            Field("horizon.substeps"),
        ),
        (
            "non-SPD stiffness",
            nth(stiffness, "stiffness = [[100.0, 0.0], [0.0, -100.0]]", 1),
            Field("arm[1].stiffness"),
        ),
        (
            "indefinite stiffness",
            nth(stiffness, "stiffness = [[100.0, 200.0], [200.0, 100.0]]", 0),
            Field("arm[0].stiffness"),
        ),
        (
            "asymmetric stiffness",
            nth(stiffness, "stiffness = [[100.0, 1.0], [0.0, 100.0]]", 0),
            Field("arm[0].stiffness"),
        ),
        (
            "NaN mass",
            nth("mass = 1.0", "mass = nan", 0),
            Field("arm[0].links[0].mass"),
        ),
        (
            "inf object mass",
            nth("mass = 0.25", "mass = inf", 0),
            Field("object.mass"),
        ),
        (
            "zero object mass",
            nth("mass = 0.25", "mass = 0.0", 0),
            Field("object.mass"),
        ),
        (
            "-inf gravity",
            nth("gravity = 9.81", "gravity = -inf", 0),
            Field("gravity"),
        ),
        (
            "NaN base",
            nth("base = [0.0, 0.0]", "base = [nan, 0.0]", 0),
            Field("arm[0].base"),
        ),
        (
            "inf angle",
            nth(&angles, "angles = [inf, 1.0]", 1),
            Field("arm[1].angles"),
        ),
        (
            "NaN amplitude",
            nth("amplitude = [0.0, 0.0]", "amplitude = [nan, 0.0]", 0),
            Field("cost.force_reference.amplitude"),
        ),
        (
            "NaN object velocity",
            nth("velocity = [0.0, 0.0]", "velocity = [0.0, nan]", 0),
            Field("object.velocity"),
        ),
        (
            "inf mounting angle",
            nth("mounting_angle = 0.0", "mounting_angle = inf", 1),
            Field("arm[1].mounting_angle"),
        ),
        (
            "mirror = 0.5",
            nth("mirror = 1.0", "mirror = 0.5", 0),
            Field("arm[0].mirror"),
        ),
        (
            "mirror = 0",
            nth("mirror = -1.0", "mirror = 0.0", 0),
            Field("arm[1].mirror"),
        ),
        (
            "end effector out of reach",
            nth(&angles, "end_effector = [0.0, 0.6]", 0),
            Field("arm[0].end_effector"),
        ),
        (
            "end effector too close",
            nth(&angles, "end_effector = [0.7, 0.0]", 1),
            Field("arm[1].end_effector"),
        ),
        (
            "end effector NaN",
            nth(&angles, "end_effector = [nan, 0.3]", 0),
            Field("arm[0].end_effector"),
        ),
        (
            "angles and end_effector",
            nth(&angles, &format!("{angles}\nend_effector = [0.2, 0.4]"), 0),
            Field("arm[0].end_effector"),
        ),
        (
            "neither angles nor end_effector",
            nth(&angles, "", 1),
            Field("arm[1].angles"),
        ),
        (
            "elbow with angles",
            nth(&angles, &format!("{angles}\nelbow = \"negative\""), 0),
            Field("arm[0].elbow"),
        ),
        ("no arms", base[..arms_at].to_string(), Field("arm")),
        (
            "empty name",
            nth("name = \"dual-arm\"", "name = \"  \"", 0),
            Field("name"),
        ),
        (
            "negative torque weight",
            nth("torque_weight = 1.0", "torque_weight = -1.0", 0),
            Field("cost.torque_weight"),
        ),
        (
            "negative position weight",
            nth("position_weight = 30000.0", "position_weight = -1.0", 0),
            Field("cost.position_weight"),
        ),
        (
            "zero period",
            nth("period = 1.0", "period = 0.0", 1),
            Field("cost.position_reference.period"),
        ),
        (
            "negative arm friction",
            nth("friction = [0.0, 0.0]", "friction = [0.0, -0.1]", 1),
            Field("arm[1].friction"),
        ),
        (
            "negative object friction",
            nth("friction = 0.0", "friction = -1.0", 0),
            Field("object.friction"),
        ),
        (
            "negative servo gain",
            nth("kp = 20.0", "kp = -20.0", 1),
            Field("arm[1].servo.kp"),
        ),
        (
            "NaN servo gain",
            nth("kd = 1.5", "kd = nan", 0),
            Field("arm[0].servo.kd"),
        ),
        (
            "unknown top-level key",
            format!("colour = 1\n{base}"),
            Parse("colour"),
        ),
        (
            "unknown key in arm",
            nth("mirror = 1.0", "mirror = 1.0\nwheels = 4", 0),
            Parse("wheels"),
        ),
        (
            "unknown key in links",
            nth("inertia = 0.005", "inertia = 0.005\ndensity = 3.0", 3),
            Parse("density"),
        ),
        (
            "unknown key in horizon",
            nth("substeps = 20", "substeps = 20\nsolver = \"rk4\"", 0),
            Parse("solver"),
        ),
        (
            "wrong type",
            nth("substeps = 20", "substeps = \"twenty\"", 0),
            Parse("substeps"),
        ),
        (
            "negative count",
            nth("intervals = 10", "intervals = -10", 0),
            Parse("intervals"),
        ),
        (
            "bad elbow",
            nth(&angles, "end_effector = [0.2, 0.4]\nelbow = \"up\"", 0),
            Parse("elbow"),
        ),
        (
            "missing horizon key",
            nth("interval = 0.1\n", "", 0),
            Parse("interval"),
        ),
        ("not TOML", "name = ".to_string(), Parse("line 1")),
    ];
    assert!(cases.len() >= 25);
    check_mutations(&base, &cases);
}

#[test]
fn too_many_arms_is_a_clear_error() {
    let s = scenario("dual-arm");
    let mut big = s.clone();
    big.arms = vec![s.arms[0]; 1001];
    match big.validate() {
        Err(Error::Scenario { field, .. }) => assert_eq!(field, "arm"),
        other => panic!("expected an `arm` error, got {other:?}"),
    }
    let text = toml_of(&big);
    assert!(matches!(parse_scenario(&text), Err(Error::Scenario { field, .. }) if field == "arm"));
}

#[test]
fn errors_name_the_field_in_their_message() {
    let text = replace_nth(
        &toml_of(&scenario("dual-arm")),
        "mass = 1.0",
        "mass = -1.0",
        3,
    );
    let err = parse_scenario(&text).expect_err("negative mass");
    let message = err.to_string();
    assert!(
        message.contains("arm[1].links[1].mass") && message.contains("-1"),
        "{message}"
    );
}
