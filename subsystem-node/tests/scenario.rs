//! Scenario module tests (docs/model.md "The arm", "The object", "Scenarios"): round trips, inverse
//! kinematics, the springs carrying the load, ring geometry, the holding torque's static
//! equilibrium, validation errors naming the field, and the committed `scenarios/*.toml` files.
//!
//! The statics are checked against formulas written out here (and finite differences
//! of the potential energy), not against the library's own kinematics.

use std::path::PathBuf;

use subsystem_node::scenario::{
    builtin, end_effector, holding_torque, inverse_kinematics, kinematics, parse_scenario, ArmSpec,
    Elbow, LinkSpec, Scenario, ServoSpec,
};
use subsystem_node::Error;

mod common;
use common::scenario;

// ---------------------------------------------------------------------------
// Independent formulas (docs/model.md "The arm")
// ---------------------------------------------------------------------------

/// `u(t) = R(alpha) (sigma sin t, cos t)`, written out.
fn u(arm: &ArmSpec, t: f64) -> [f64; 2] {
    let (s, c) = (arm.mirror * t.sin(), t.cos());
    let a = arm.mounting_angle;
    [a.cos() * s - a.sin() * c, a.sin() * s + a.cos() * c]
}

fn tip(arm: &ArmSpec, q: [f64; 2]) -> [f64; 2] {
    let (u1, u2) = (u(arm, q[0]), u(arm, q[1]));
    let (l1, l2) = (arm.links[0].length, arm.links[1].length);
    [
        arm.base[0] + l1 * u1[0] + l2 * u2[0],
        arm.base[1] + l1 * u1[1] + l2 * u2[1],
    ]
}

/// Potential energy of the links, `g (m1 c1_y + m2 c2_y)`.
fn potential(arm: &ArmSpec, q: [f64; 2], g: f64) -> f64 {
    let (u1, u2) = (u(arm, q[0]), u(arm, q[1]));
    let [a, b] = arm.links;
    let c1y = arm.base[1] + a.com * u1[1];
    let c2y = arm.base[1] + a.length * u1[1] + b.com * u2[1];
    g * (a.mass * c1y + b.mass * c2y)
}

const H: f64 = 1e-6;

fn with(q: [f64; 2], j: usize, dq: f64) -> [f64; 2] {
    let mut q = q;
    q[j] += dq;
    q
}

/// `G = dV/dq` by central differences.
fn gravity_fd(arm: &ArmSpec, q: [f64; 2], g: f64) -> [f64; 2] {
    let d = |j| (potential(arm, with(q, j, H), g) - potential(arm, with(q, j, -H), g)) / (2.0 * H);
    [d(0), d(1)]
}

/// `Jac = d p_e / d q` by central differences, rows.
fn jacobian_fd(arm: &ArmSpec, q: [f64; 2]) -> [[f64; 2]; 2] {
    let col = |j| {
        let (p, m) = (tip(arm, with(q, j, H)), tip(arm, with(q, j, -H)));
        [(p[0] - m[0]) / (2.0 * H), (p[1] - m[1]) / (2.0 * H)]
    };
    let (c0, c1) = (col(0), col(1));
    [[c0[0], c1[0]], [c0[1], c1[1]]]
}

fn mat_vec(k: [[f64; 2]; 2], v: [f64; 2]) -> [f64; 2] {
    [
        k[0][0] * v[0] + k[0][1] * v[1],
        k[1][0] * v[0] + k[1][1] * v[1],
    ]
}

fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
    (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
}

fn toml_of(s: &Scenario) -> String {
    s.to_toml().expect("a valid scenario writes TOML")
}

/// Sum over arms of `K_i (p_ei - r0)`, with `p_ei` from the independent formula.
fn spring_force(s: &Scenario) -> [f64; 2] {
    let r0 = s.object.position;
    s.arms.iter().fold([0.0, 0.0], |acc, arm| {
        let p = tip(arm, arm.angles);
        let f = mat_vec(arm.stiffness, [p[0] - r0[0], p[1] - r0[1]]);
        [acc[0] + f[0], acc[1] + f[1]]
    })
}

// ---------------------------------------------------------------------------
// Round trips and built-ins
// ---------------------------------------------------------------------------

const ROUND_TRIP: [&str; 7] = [
    "dual-arm",
    "dual-arm-paper",
    "dual-arm-push",
    "ring-2",
    "ring-3",
    "ring-4",
    "ring-7",
];

#[test]
fn round_trip_of_builtins_is_exact() {
    for name in ROUND_TRIP {
        let s = scenario(name);
        let text = toml_of(&s);
        let back = parse_scenario(&text).unwrap_or_else(|err| panic!("{name}: {err}\n{text}"));
        assert_eq!(back, s, "{name}: parse(to_toml(s)) != s");
        assert_eq!(toml_of(&back), text, "{name}: to_toml is not stable");
        assert!(
            text.contains("angles = ["),
            "{name}: resolved form uses angles"
        );
        assert!(
            !text.contains("end_effector"),
            "{name}: no end_effector in resolved form"
        );
    }
}

#[test]
fn round_trip_keeps_awkward_floats() {
    let mut s = scenario("dual-arm");
    s.arms[0].angles = [0.1 + 0.2, std::f64::consts::PI / 3.0];
    s.arms[1].links[0].inertia = 1.234_567_890_123_456_7e-9;
    s.arms[1].stiffness = [[123.456_789_012_345_6, 1e-3], [1e-3, 1e20]];
    s.object.velocity = [-0.0, 5e-324];
    s.validate().expect("still valid");
    let back = parse_scenario(&toml_of(&s)).expect("parses");
    assert_eq!(back, s);
    assert_eq!(back.object.velocity[1].to_bits(), 5e-324_f64.to_bits());
}

#[test]
fn builtin_names() {
    for bad in [
        "", "ring", "ring-", "ring-0", "ring-1", "ring-x", "ring-04", "ring-+4", "ring-4 ",
        "Dual-arm", "dual_arm",
    ] {
        match builtin(bad) {
            Err(Error::UnknownScenario(name)) => assert_eq!(name, bad),
            other => panic!("{bad:?}: expected UnknownScenario, got {other:?}"),
        }
    }
    for huge in ["ring-1001", "ring-99999999999999999999999"] {
        match builtin(huge) {
            Err(Error::Scenario { field, .. }) => assert_eq!(field, "arm", "{huge}"),
            other => panic!("{huge}: expected a Scenario error on `arm`, got {other:?}"),
        }
    }
    for (name, arms) in [
        ("dual-arm", 2),
        ("dual-arm-paper", 2),
        ("dual-arm-push", 2),
        ("ring-2", 2),
        ("ring-9", 9),
        ("ring-1000", 1000),
    ] {
        let s = scenario(name);
        assert_eq!(s.name, name);
        assert_eq!(s.arms.len(), arms, "{name}");
        s.validate().expect("built-ins are valid");
    }
}

#[test]
fn builtins_have_the_spec_numbers() {
    let link = LinkSpec {
        mass: 1.0,
        length: 0.25,
        com: 0.125,
        inertia: 0.005,
    };
    for name in ["dual-arm", "dual-arm-paper", "ring-5"] {
        let s = scenario(name);
        assert_eq!(s.gravity, 9.81);
        assert_eq!(
            (s.horizon.intervals, s.horizon.interval, s.horizon.substeps),
            (10, 0.1, 20)
        );
        assert_eq!((s.cost.torque_weight, s.cost.force_weight), (1.0, 1.0));
        assert_eq!(s.cost.force_reference.offset, [0.0, 0.25 * 9.81]);
        assert_eq!(s.cost.force_reference.amplitude, [0.0, 0.0]);
        assert_eq!(s.cost.position_reference.offset, s.object.position);
        assert_eq!(s.cost.position_reference.amplitude, [0.0, 0.0]);
        assert_eq!(
            (s.object.mass, s.object.friction, s.object.velocity),
            (0.25, 0.0, [0.0, 0.0])
        );
        for arm in &s.arms {
            assert_eq!(arm.links, [link, link]);
            assert_eq!(arm.stiffness, [[100.0, 0.0], [0.0, 100.0]]);
            assert_eq!((arm.friction, arm.velocities), ([0.0, 0.0], [0.0, 0.0]));
        }
    }
    let servo = ServoSpec { kp: 20.0, kd: 1.5 };
    let dual = scenario("dual-arm");
    assert_eq!(dual.cost.position_weight, 3e4);
    assert_eq!(
        (dual.arms[0].base, dual.arms[1].base),
        ([0.0, 0.0], [0.7, 0.0])
    );
    assert_eq!((dual.arms[0].mirror, dual.arms[1].mirror), (1.0, -1.0));
    for arm in &dual.arms {
        assert_eq!(
            (arm.angles, arm.mounting_angle, arm.servo),
            ([0.4880, 1.1960], 0.0, servo)
        );
    }
    let paper = scenario("dual-arm-paper");
    assert_eq!(paper.cost.position_weight, 0.0);
    assert!(paper
        .arms
        .iter()
        .all(|a| a.servo == ServoSpec { kp: 0.0, kd: 0.0 }));
    assert_eq!(paper.object, dual.object);
    let ring = scenario("ring-5");
    assert_eq!(
        (ring.cost.position_weight, ring.object.position),
        (3e4, [0.0, 0.0])
    );
    assert!(ring
        .arms
        .iter()
        .all(|a| a.servo == servo && a.mirror == 1.0));
}

// ---------------------------------------------------------------------------
// Geometry and statics
// ---------------------------------------------------------------------------

#[test]
fn ring_end_effectors_sit_where_the_springs_carry_their_share() {
    for n in [2, 3, 4, 7] {
        let s = scenario(&format!("ring-{n}"));
        let share = 0.25 * 9.81 / n as f64;
        for (i, arm) in s.arms.iter().enumerate() {
            // K = 100 I, so K^{-1} (0, share) = (0, share / 100).
            let want = [0.0, share / 100.0];
            let got = tip(arm, arm.angles);
            assert!(
                close(got, want, 1e-12),
                "ring-{n} arm {i}: p_e = {got:?}, want {want:?}"
            );
            assert!(
                arm.angles[1] > arm.angles[0],
                "ring-{n} arm {i}: elbow q2 > q1"
            );
        }
        let f = spring_force(&s);
        assert!(
            close(f, [0.0, 0.25 * 9.81], 1e-12),
            "ring-{n}: f_ext = {f:?}"
        );
    }
}

#[test]
fn dual_arm_springs_carry_the_weight_exactly() {
    for name in ["dual-arm", "dual-arm-paper"] {
        let s = scenario(name);
        let f = spring_force(&s);
        assert!(
            close(f, [0.0, s.object.mass * s.gravity], 1e-12),
            "{name}: f_ext = {f:?}"
        );
        // Arm 2 is arm 1's mirror image about x = 0.35.
        let (p1, p2) = (
            tip(&s.arms[0], s.arms[0].angles),
            tip(&s.arms[1], s.arms[1].angles),
        );
        assert!((p1[0] + p2[0] - 0.7).abs() < 1e-15 && (p1[1] - p2[1]).abs() < 1e-15);
    }
}

#[test]
fn ring_arms_point_at_the_object() {
    for n in [2, 4, 7] {
        let s = scenario(&format!("ring-{n}"));
        let r0 = s.object.position;
        for (i, arm) in s.arms.iter().enumerate() {
            let a = arm.mounting_angle;
            let up = [-a.sin(), a.cos()]; // R(alpha) (0, 1)
            let d = [r0[0] - arm.base[0], r0[1] - arm.base[1]];
            let dist = d[0].hypot(d[1]);
            assert!(
                (dist - 0.45).abs() < 1e-15,
                "ring-{n} arm {i}: base radius {dist}"
            );
            assert!(
                close(up, [d[0] / dist, d[1] / dist], 1e-15),
                "ring-{n} arm {i}"
            );
            let phi = -std::f64::consts::PI / 2.0
                + 2.0 * std::f64::consts::PI * (i as f64 + 0.5) / n as f64;
            assert!(close(arm.base, [0.45 * phi.cos(), 0.45 * phi.sin()], 1e-15));
        }
    }
}

fn tilted_arm() -> ArmSpec {
    let mut arm = scenario("dual-arm").arms[1];
    arm.mounting_angle = 0.7;
    arm.base = [0.3, -0.2];
    arm.links[1] = LinkSpec {
        mass: 0.7,
        length: 0.3,
        com: 0.2,
        inertia: 0.004,
    };
    arm.stiffness = [[120.0, 15.0], [15.0, 80.0]];
    arm.angles = [0.3, 1.4];
    arm
}

#[test]
fn holding_torque_gives_static_equilibrium() {
    let mut cases: Vec<(String, ArmSpec, [f64; 2], f64)> = Vec::new();
    for name in ["dual-arm", "dual-arm-paper", "ring-5"] {
        let s = scenario(name);
        for (i, arm) in s.arms.iter().enumerate() {
            cases.push((
                format!("{name} arm {i}"),
                *arm,
                s.object.position,
                s.gravity,
            ));
        }
    }
    cases.push(("tilted".into(), tilted_arm(), [0.25, 0.15], 9.81));
    cases.push(("tilted, g = 3".into(), tilted_arm(), [0.2, 0.1], 3.0));
    for (label, arm, r0, g) in cases {
        let q0 = arm.angles;
        let tau = holding_torque(&arm, r0, g);
        let gq = gravity_fd(&arm, q0, g);
        let jac = jacobian_fd(&arm, q0);
        let p = tip(&arm, q0);
        let f = mat_vec(arm.stiffness, [r0[0] - p[0], r0[1] - p[1]]);
        let jt_f = [
            jac[0][0] * f[0] + jac[1][0] * f[1],
            jac[0][1] * f[0] + jac[1][1] * f[1],
        ];
        let b_tau = [tau[0] - tau[1], tau[1]]; // B = [[1, -1], [0, 1]]
        let residual = [gq[0] - jt_f[0] - b_tau[0], gq[1] - jt_f[1] - b_tau[1]];
        assert!(
            close(residual, [0.0, 0.0], 1e-7),
            "{label}: residual {residual:?}, tau {tau:?}"
        );
        // The library's closed forms agree with the finite differences.
        let g_lib = kinematics::gravity_torque(&arm, q0, g);
        assert!(close(g_lib, gq, 1e-7), "{label}: G {g_lib:?} vs {gq:?}");
        let j_lib = kinematics::jacobian(&arm, q0);
        assert!(
            close(j_lib[0], jac[0], 1e-8) && close(j_lib[1], jac[1], 1e-8),
            "{label}: Jac"
        );
        assert!(close(end_effector(&arm, q0), p, 1e-15), "{label}: p_e");
    }
}

#[test]
fn initial_guess_is_the_holding_torque_per_arm() {
    for name in ["dual-arm", "ring-3"] {
        let s = scenario(name);
        let guess = s.initial_guess();
        assert_eq!(guess.len(), s.arms.len());
        for (arm, tau) in s.arms.iter().zip(&guess) {
            assert_eq!(*tau, holding_torque(arm, s.object.position, s.gravity));
            assert!(
                tau.iter().all(|t| t.is_finite() && *t != 0.0),
                "{name}: {tau:?}"
            );
        }
    }
    // The angles are mirrored with the arm, so mirror images hold with the same torques;
    // both links lean outward, so gravity needs negative torques (the signs of docs/model.md "The
    // arm").
    let g = scenario("dual-arm").initial_guess();
    assert!(close(g[0], g[1], 1e-12), "{g:?}");
    assert!(g[0][0] < 0.0 && g[0][1] < 0.0, "{g:?}");
}

#[test]
fn inverse_kinematics_inverts_the_end_effector() {
    let mut arm = tilted_arm();
    for mirror in [1.0, -1.0] {
        for alpha in [0.0, 0.7, -2.5, std::f64::consts::PI] {
            for q in [
                [0.3, 1.4],
                [-1.0, 0.2],
                [2.0, 2.9],
                [0.5, -0.4],
                [-0.2, -2.8],
            ] {
                arm.mirror = mirror;
                arm.mounting_angle = alpha;
                let target = tip(&arm, q);
                let elbow = if q[1] > q[0] {
                    Elbow::Positive
                } else {
                    Elbow::Negative
                };
                let got = inverse_kinematics(&arm, target, elbow).expect("reachable");
                assert!(
                    close(tip(&arm, got), target, 1e-12),
                    "{mirror} {alpha} {q:?}: {got:?}"
                );
                assert_eq!(got[1] > got[0], q[1] > q[0], "elbow of {q:?}: {got:?}");
                // Same configuration up to whole turns of both links together.
                let turns = ((got[0] - q[0]) / std::f64::consts::TAU).round();
                let shift = turns * std::f64::consts::TAU;
                assert!(
                    close([got[0] - shift, got[1] - shift], q, 1e-9),
                    "{q:?}: {got:?}"
                );
            }
        }
    }
    let reach = arm.links[0].length + arm.links[1].length;
    for target in [
        [arm.base[0] + reach + 1e-9, arm.base[1]],
        [arm.base[0] + 0.01, arm.base[1]],
        arm.base,
        [f64::NAN, 0.0],
    ] {
        assert!(
            inverse_kinematics(&arm, target, Elbow::Positive).is_err(),
            "{target:?}"
        );
    }
}

// ---------------------------------------------------------------------------
// The file form: derived numbers
// ---------------------------------------------------------------------------

const DERIVED: &str = r#"
name = "derived"

[horizon]
intervals = 5
interval = 0.1
substeps = 4

[cost]
torque_weight = 1.0
force_weight = 0.5
position_weight = 10.0
force_reference = { offset = [0.0, 2.4525] }
position_reference = { amplitude = [0.01, 0.0], period = 2.0 }

[object]
mass = 0.25

[[arm]]
base = [0.0, 0.0]
mirror = 1.0
links = [
  { mass = 1.0, length = 0.25, com = 0.125, inertia = 0.005 },
  { mass = 1.0, length = 0.3, com = 0.1, inertia = 0.005 },
]
stiffness = [[120.0, 15.0], [15.0, 80.0]]
end_effector = [0.2, 0.35]

[[arm]]
base = [0.7, 0.0]
mirror = -1.0
mounting_angle = 0.1
stiffness = [[100.0, 0.0], [0.0, 100.0]]
links = [
  { mass = 1.0, length = 0.25, com = 0.125, inertia = 0.005 },
  { mass = 1.0, length = 0.25, com = 0.125, inertia = 0.005 },
]
end_effector = [0.5, 0.3]
elbow = "negative"
"#;

#[test]
fn file_derives_angles_object_start_and_reference() {
    let s = parse_scenario(DERIVED).unwrap_or_else(|err| panic!("{err}"));
    assert_eq!(s.gravity, 9.81, "default gravity");
    assert!(close(tip(&s.arms[0], s.arms[0].angles), [0.2, 0.35], 1e-12));
    assert!(close(tip(&s.arms[1], s.arms[1].angles), [0.5, 0.3], 1e-12));
    assert!(
        s.arms[0].angles[1] > s.arms[0].angles[0],
        "default elbow is positive"
    );
    assert!(
        s.arms[1].angles[1] < s.arms[1].angles[0],
        "elbow = negative"
    );
    let f = spring_force(&s);
    assert!(
        close(f, [0.0, 0.25 * 9.81], 1e-12),
        "springs carry the weight: {f:?}"
    );
    assert_eq!(s.cost.position_reference.offset, s.object.position);
    assert_eq!(s.cost.position_reference.amplitude, [0.01, 0.0]);
    assert_eq!(s.cost.force_reference.period, 1.0, "default period");
    assert_eq!(
        s.arms[0].servo,
        ServoSpec { kp: 0.0, kd: 0.0 },
        "default servo off"
    );
    // The resolved form round-trips too.
    assert_eq!(parse_scenario(&toml_of(&s)).expect("parses"), s);
}

// ---------------------------------------------------------------------------
// The committed scenario files
// ---------------------------------------------------------------------------

/// The committed files and the header each one starts with.
const FILES: [(&str, &str); 4] = [
    ("dual-arm", "# `dual-arm`: docs/model.md \"Scenarios\", the default (the paper's section 5 set-up with\n# a joint servo and a load-position term). Model: \"The arm\" and \"The object\" there.\n"),
    ("dual-arm-paper", "# `dual-arm-paper`: docs/model.md \"Scenarios\", the paper's literal problem (no servo, w_r = 0).\n# Model: \"The arm\" and \"The object\" there.\n"),
    ("ring-4", "# `ring-4`: docs/model.md \"Scenarios\", `ring-n` with n = 4 (four arms around the load).\n# Model: \"The arm\" and \"The object\" there.\n"),
    ("dual-arm-push", "# `dual-arm-push`: `dual-arm` (docs/model.md \"Scenarios\") with a push on the load for the\n# closed loop (\"Receding horizon\"): (1.0, 0.0) N at 0.5 s for 0.1 s. Model: \"The arm\" and\n# \"The object\" there.\n"),
];

fn scenarios_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("scenarios")
}

fn file_text(name: &str, header: &str) -> String {
    format!(
        "{header}#\n# The numbers below are `launch scenario {name}` (the built-in, every number \
         explicit:\n# angles, object start, references); regenerate them with it and keep this header.\n\n{}",
        toml_of(&scenario(name))
    )
}

#[test]
fn builtin_files_match() {
    for (name, header) in FILES {
        let path = scenarios_dir().join(format!("{name}.toml"));
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|err| panic!("{}: {err}", path.display()));
        let parsed =
            parse_scenario(&text).unwrap_or_else(|err| panic!("{}: {err}", path.display()));
        assert_eq!(
            parsed,
            scenario(name),
            "{} is stale: regenerate it",
            path.display()
        );
        assert_eq!(
            text,
            file_text(name, header),
            "{}: regenerate it with `launch scenario {name}`",
            path.display()
        );
    }
}
