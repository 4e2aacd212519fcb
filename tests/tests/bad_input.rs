//! Bad input gets a clear error that names the field or the value at fault and a
//! non-zero exit, never a panic or a hang: scenario files and command-line values, fed to
//! the real binaries. Each needle is the field or value together with what is wrong with
//! it, and matches no other case's output.

mod util;

use std::process::Command;
use std::time::Duration;

use util::{bin, temp_dir, Proc};

/// Runs `program args`, waits at most 60 s, returns (exit code, all output).
fn run(program: &str, args: &[&str]) -> (Option<i32>, String) {
    let mut c = Command::new(bin(program));
    c.args(args);
    let mut p = Proc::spawn(program, c);
    let status = p.wait_timeout(Duration::from_secs(60));
    let out = p.output();
    assert!(
        status.is_some(),
        "{program} {args:?} did not finish within 60 s:\n{out}"
    );
    (status.and_then(|s| s.code()), out)
}

fn dual_arm_text() -> String {
    std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/dual-arm.toml"),
    )
    .expect("scenarios/dual-arm.toml")
}

#[test]
fn bad_scenario_files_are_refused_with_the_field_named() {
    let base = dual_arm_text();
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "negative link mass",
            base.replacen("mass = 1.0", "mass = -1.0", 1),
            "`arm[0].links[0].mass`: must be positive, got -1",
        ),
        (
            "zero substeps",
            base.replace("substeps = 20", "substeps = 0"),
            "`horizon.substeps`: must be positive, got 0",
        ),
        (
            "NaN gravity",
            base.replace("gravity = 9.81", "gravity = nan"),
            "`gravity`: must be a finite number, got NaN",
        ),
        (
            "infinite object mass",
            base.replace("mass = 0.25", "mass = inf"),
            "`object.mass`: must be a finite number, got inf",
        ),
        (
            "asymmetric stiffness",
            base.replacen(
                "[[100.0, 0.0], [0.0, 100.0]]",
                "[[100.0, 5.0], [0.0, 100.0]]",
                1,
            ),
            "`arm[0].stiffness`: must be symmetric, got K12 = 5 and K21 = 0",
        ),
        (
            "indefinite stiffness",
            base.replacen(
                "[[100.0, 0.0], [0.0, 100.0]]",
                "[[100.0, 0.0], [0.0, -1.0]]",
                1,
            ),
            "`arm[0].stiffness`: must be positive definite",
        ),
        (
            "unknown key",
            base.replace("gravity = 9.81", "gravity = 9.81\nwheels = 4"),
            "unknown field `wheels`",
        ),
        (
            "mirror not a sign",
            base.replacen("mirror = 1.0", "mirror = 0.5", 1),
            "`arm[0].mirror`: must be exactly 1 or -1, got 0.5",
        ),
        (
            "negative weight",
            base.replace("torque_weight = 1.0", "torque_weight = -1.0"),
            "`cost.torque_weight`: must be >= 0, got -1",
        ),
        (
            "end effector out of reach",
            base.replacen("angles = [0.488, 1.196]", "end_effector = [3.0, 3.0]", 1),
            "`arm[0].end_effector`: out of reach",
        ),
        (
            "not TOML at all",
            "this is = not [toml".to_string(),
            "key with no value, expected `=`",
        ),
    ];
    let dir = temp_dir("bad-scenarios");
    let mut messages = Vec::new();
    for (what, text, field) in &cases {
        assert_ne!(text, &base, "{what}: the mutation did not apply");
        let path = dir.join(format!("{}.toml", what.replace(' ', "-")));
        std::fs::write(&path, text).unwrap();
        let out_dir = dir.join("out");
        let (code, out) = run(
            "launch",
            &[
                "centralized",
                path.to_str().unwrap(),
                "--out",
                out_dir.to_str().unwrap(),
            ],
        );
        assert_eq!(code, Some(1), "{what}: exit code {code:?}\n{out}");
        assert!(
            out.contains(field),
            "{what}: the error does not name `{field}`:\n{out}"
        );
        assert!(!out.contains("panicked at"), "{what}: panicked:\n{out}");
        messages.push((what.to_string(), field.to_string(), out));
    }
    let shared = util::needles_shared(&messages);
    assert!(shared.is_empty(), "{}", shared.join("\n\n"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_command_lines_are_refused_with_the_value_named() {
    let cases: Vec<(&str, Vec<&str>, &str)> = vec![
        (
            "launch",
            vec!["run", "--method", "bogus"],
            "invalid value 'bogus' for '--method",
        ),
        (
            "launch",
            vec!["run", "ring-1", "--transport", "in-process"],
            "unknown scenario `ring-1`",
        ),
        (
            "launch",
            vec!["centralized", "no/such/file.toml"],
            "cannot read scenario file no/such/file.toml: No such file",
        ),
        (
            "launch",
            vec!["run", "--tolerance=-1", "--transport", "in-process"],
            "setting `tolerance`: must be a positive number",
        ),
        (
            "launch",
            vec![
                "run",
                "--depth",
                "0",
                "--method",
                "anderson",
                "--transport",
                "in-process",
            ],
            "setting `depth`: must be between 1 and 100",
        ),
        (
            "subsystem-node",
            vec!["--run", "r1", "--subsystem", "arm-0"],
            "invalid subsystem \"arm-0\"",
        ),
        (
            "subsystem-node",
            vec!["--run", "bad id!", "--subsystem", "object"],
            "invalid run id \"bad id!\"",
        ),
        (
            "coordinator",
            vec!["--run", "r2", "ring-x"],
            "unknown scenario `ring-x`",
        ),
    ];
    let mut messages = Vec::new();
    for (program, args, needle) in cases {
        let (code, out) = run(program, &args);
        assert!(
            matches!(code, Some(c) if c != 0),
            "{program} {args:?}: exit code {code:?}\n{out}"
        );
        assert!(
            out.contains(needle),
            "{program} {args:?}: the error does not name `{needle}`:\n{out}"
        );
        assert!(
            !out.contains("panicked at"),
            "{program} {args:?}: panicked:\n{out}"
        );
        messages.push((format!("{program} {args:?}"), needle.to_string(), out));
    }
    let shared = util::needles_shared(&messages);
    assert!(shared.is_empty(), "{}", shared.join("\n\n"));
}
