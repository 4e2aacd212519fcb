//! Bad input, table-driven (issue 5): malformed or inconsistent scenario files (every
//! validation rule) and bad command-line values, fed to the real binaries. Each case checks
//! the exit code, that the output names the field, value or process at fault, and that
//! nothing panicked. Every process has a deadline.
//!
//! `bad_input.rs` holds the first cases; this table adds the rest (more than 50 here).

mod util;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use util::{bin, temp_dir, Proc};

/// Runs `program args` with `env`, at most 30 s; returns (exit code, all output).
fn run(program: &str, args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String) {
    let mut c = Command::new(bin(program));
    c.args(args)
        .env_remove("ARMADA_RUN")
        .env_remove("ARMADA_FAULT");
    for (k, v) in env {
        c.env(k, v);
    }
    let mut p = Proc::spawn(program, c);
    let status = p.wait_timeout(Duration::from_secs(30));
    let out = p.output();
    if status.is_none() {
        p.kill();
    }
    assert!(
        status.is_some(),
        "{program} {args:?} did not finish within 30 s:\n{out}"
    );
    (status.and_then(|s| s.code()), out)
}

fn dual_arm_text() -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/dual-arm.toml"),
    )
    .expect("scenarios/dual-arm.toml")
}

/// `text` with the `n`-th (1-based) occurrence of `from` replaced by `to`.
fn nth(text: &str, from: &str, to: &str, n: usize) -> String {
    let mut start = 0;
    for _ in 1..n {
        start += text[start..].find(from).expect("occurrence") + from.len();
    }
    let at = start + text[start..].find(from).expect("occurrence");
    format!("{}{to}{}", &text[..at], &text[at + from.len()..])
}

/// What the scenario-file cases do to `scenarios/dual-arm.toml`.
enum Edit {
    /// Replace the n-th occurrence.
    Nth(&'static str, &'static str, usize),
    /// Cut everything from the first occurrence on.
    CutFrom(&'static str),
    /// Replace the whole file.
    Whole(&'static [u8]),
}

fn apply(base: &str, edit: &Edit) -> Vec<u8> {
    match edit {
        Edit::Nth(from, to, n) => nth(base, from, to, *n).into_bytes(),
        Edit::CutFrom(from) => base.as_bytes()[..base.find(from).expect("cut point")].to_vec(),
        Edit::Whole(bytes) => bytes.to_vec(),
    }
}

#[test]
#[allow(clippy::type_complexity)]
fn fifty_bad_scenario_files_and_command_lines() {
    use Edit::*;
    let base = dual_arm_text();
    // (what, edit, the text the error must contain)
    let files: Vec<(&str, Edit, &str)> = vec![
        (
            "zero intervals",
            Nth("intervals = 10", "intervals = 0", 1),
            "horizon.intervals",
        ),
        (
            "negative interval",
            Nth("interval = 0.1", "interval = -0.1", 1),
            "horizon.interval",
        ),
        (
            "NaN interval",
            Nth("interval = 0.1", "interval = nan", 1),
            "horizon.interval",
        ),
        (
            "too many grid points",
            Nth("substeps = 20", "substeps = 100000000", 1),
            "horizon.substeps",
        ),
        (
            "negative intervals",
            Nth("intervals = 10", "intervals = -3", 1),
            "intervals",
        ),
        (
            "NaN torque weight",
            Nth("torque_weight = 1.0", "torque_weight = nan", 1),
            "cost.torque_weight",
        ),
        (
            "negative force weight",
            Nth("force_weight = 1.0", "force_weight = -2.0", 1),
            "cost.force_weight",
        ),
        (
            "negative position weight",
            Nth("position_weight = 30000.0", "position_weight = -1.0", 1),
            "cost.position_weight",
        ),
        (
            "zero force period",
            Nth("period = 1.0", "period = 0.0", 1),
            "cost.force_reference.period",
        ),
        (
            "negative position period",
            Nth("period = 1.0", "period = -1.0", 2),
            "cost.position_reference.period",
        ),
        (
            "NaN force offset",
            Nth("offset = [0.0, 2.4525]", "offset = [nan, 2.4525]", 1),
            "cost.force_reference.offset",
        ),
        (
            "infinite position amplitude",
            Nth("amplitude = [0.0, 0.0]", "amplitude = [inf, 0.0]", 2),
            "cost.position_reference.amplitude",
        ),
        (
            "zero object mass",
            Nth("mass = 0.25", "mass = 0.0", 1),
            "object.mass",
        ),
        (
            "negative object friction",
            Nth("friction = 0.0\n", "friction = -0.1\n", 1),
            "object.friction",
        ),
        (
            "NaN object velocity",
            Nth("velocity = [0.0, 0.0]", "velocity = [nan, 0.0]", 1),
            "object.velocity",
        ),
        (
            "infinite object position",
            Nth(
                "position = [0.35, 0.30007633677861584]\nvelocity",
                "position = [inf, 0.3]\nvelocity",
                1,
            ),
            "object.position",
        ),
        (
            "NaN base",
            Nth("base = [0.0, 0.0]", "base = [nan, 0.0]", 1),
            "arm[0].base",
        ),
        (
            "mirror 2",
            Nth("mirror = -1.0", "mirror = 2.0", 1),
            "arm[1].mirror",
        ),
        (
            "infinite mounting angle",
            Nth("mounting_angle = 0.0", "mounting_angle = inf", 1),
            "arm[0].mounting_angle",
        ),
        (
            "negative joint friction",
            Nth("friction = [0.0, 0.0]", "friction = [-1.0, 0.0]", 1),
            "arm[0].friction",
        ),
        (
            "NaN stiffness",
            Nth(
                "stiffness = [[100.0, 0.0], [0.0, 100.0]]",
                "stiffness = [[nan, 0.0], [0.0, 100.0]]",
                1,
            ),
            "arm[0].stiffness",
        ),
        (
            "asymmetric stiffness, second arm",
            Nth(
                "stiffness = [[100.0, 0.0], [0.0, 100.0]]",
                "stiffness = [[100.0, 3.0], [0.0, 100.0]]",
                2,
            ),
            "arm[1].stiffness",
        ),
        (
            "singular stiffness",
            Nth(
                "stiffness = [[100.0, 0.0], [0.0, 100.0]]",
                "stiffness = [[100.0, 100.0], [100.0, 100.0]]",
                1,
            ),
            "arm[0].stiffness",
        ),
        (
            "NaN angle",
            Nth("angles = [0.488, 1.196]", "angles = [nan, 1.196]", 1),
            "arm[0].angles",
        ),
        (
            "infinite velocity",
            Nth("velocities = [0.0, 0.0]", "velocities = [inf, 0.0]", 1),
            "arm[0].velocities",
        ),
        (
            "zero link length",
            Nth("length = 0.25", "length = 0.0", 1),
            "arm[0].links[0].length",
        ),
        (
            "negative inertia",
            Nth("inertia = 0.005", "inertia = -1.0", 2),
            "arm[0].links[1].inertia",
        ),
        (
            "com beyond the link",
            Nth("com = 0.125", "com = 0.5", 1),
            "arm[0].links[0].com",
        ),
        (
            "zero com",
            Nth("com = 0.125", "com = 0.0", 3),
            "arm[1].links[0].com",
        ),
        (
            "NaN link mass, second arm",
            Nth("mass = 1.0", "mass = nan", 3),
            "arm[1].links[0].mass",
        ),
        (
            "negative kp",
            Nth("kp = 20.0", "kp = -1.0", 1),
            "arm[0].servo.kp",
        ),
        (
            "NaN kd, second arm",
            Nth("kd = 1.5", "kd = nan", 2),
            "arm[1].servo.kd",
        ),
        ("no arms", CutFrom("[[arm]]"), "arm"),
        (
            "gravity a string",
            Nth("gravity = 9.81", "gravity = \"strong\"", 1),
            "gravity",
        ),
        (
            "no horizon",
            Nth(
                "[horizon]\nintervals = 10\ninterval = 0.1\nsubsteps = 20\n",
                "",
                1,
            ),
            "horizon",
        ),
        (
            "duplicate key",
            Nth("gravity = 9.81", "gravity = 9.81\ngravity = 1.0", 1),
            "gravity",
        ),
        (
            "unknown key in an arm",
            Nth("mirror = 1.0", "mirror = 1.0\ncolour = 3", 1),
            "colour",
        ),
        (
            "second arm out of reach",
            Nth("angles = [0.488, 1.196]", "end_effector = [5.0, 5.0]", 2),
            "arm[1].end_effector",
        ),
        ("empty file", Whole(b""), "scenario file"),
        (
            "not UTF-8",
            Whole(b"\xff\xfe\x00garbage"),
            "cannot read scenario file",
        ),
    ];
    let dir = temp_dir("bad-table");
    let out_dir = dir.join("out");
    let out = out_dir.to_str().unwrap().to_owned();
    let mut cases: Vec<(String, &str, Vec<String>, Vec<(&str, &str)>, i32, String)> = Vec::new();
    for (k, (what, edit, field)) in files.iter().enumerate() {
        let text = apply(&base, edit);
        assert_ne!(text, base.as_bytes(), "{what}: the edit did not apply");
        let path = dir.join(format!("case-{k}.toml"));
        std::fs::write(&path, &text).unwrap();
        let path = path.to_str().unwrap().to_owned();
        // Most go to `launch centralized`; every fifth to the coordinator, which must refuse
        // the file before it creates any service.
        if k % 5 == 4 {
            cases.push((
                format!("coordinator: {what}"),
                "coordinator",
                vec![
                    "--run".into(),
                    format!("badtable{k}"),
                    path,
                    "--out".into(),
                    out.clone(),
                ],
                vec![],
                1,
                field.to_string(),
            ));
        } else {
            cases.push((
                format!("launch: {what}"),
                "launch",
                vec!["centralized".into(), path, "--out".into(), out.clone()],
                vec![],
                1,
                field.to_string(),
            ));
        }
    }
    let cli: Vec<(&str, &[&str], &[(&str, &str)], i32, &str)> = vec![
        (
            "launch",
            &["run", "--method", "newton-x"],
            &[],
            2,
            "newton-x",
        ),
        (
            "launch",
            &["run", "--transport", "carrier-pigeon"],
            &[],
            2,
            "carrier-pigeon",
        ),
        (
            "launch",
            &["run", "ring-0", "--transport", "in-process"],
            &[],
            1,
            "ring-0",
        ),
        (
            "launch",
            &["run", "ring-abc", "--transport", "in-process"],
            &[],
            1,
            "ring-abc",
        ),
        (
            "launch",
            &["run", "--tolerance", "nan", "--transport", "in-process"],
            &[],
            1,
            "tolerance",
        ),
        (
            "launch",
            &[
                "run",
                "--omega=0",
                "--method",
                "relaxation",
                "--transport",
                "in-process",
            ],
            &[],
            1,
            "omega",
        ),
        (
            "launch",
            &["run", "--krylov", "0", "--transport", "in-process"],
            &[],
            1,
            "krylov",
        ),
        (
            "launch",
            &[
                "run",
                "--continuation-weight=-1",
                "--transport",
                "in-process",
            ],
            &[],
            1,
            "continuation_weight",
        ),
        (
            "launch",
            &[
                "run",
                "--continuation-factor",
                "1.5",
                "--transport",
                "in-process",
            ],
            &[],
            1,
            "continuation_factor",
        ),
        (
            "launch",
            &[
                "run",
                "--continuation-stages",
                "0",
                "--transport",
                "in-process",
            ],
            &[],
            1,
            "continuation_stages",
        ),
        ("launch", &["run", "--restart", "many"], &[], 2, "--restart"),
        ("launch", &["scenario", "bogus"], &[], 1, "bogus"),
        (
            "launch",
            &["compare", "no-such-scenario"],
            &[],
            1,
            "no-such-scenario",
        ),
        ("launch", &["clean", "bad id!"], &[], 2, "bad id!"),
        (
            "launch",
            &["clean", "--min-age-seconds=-5"],
            &[],
            1,
            "min-age-seconds",
        ),
        (
            "coordinator",
            &["--run", "r1", "--wait-seconds", "0"],
            &[],
            1,
            "wait-seconds",
        ),
        (
            "coordinator",
            &["--run", "r1", "--round-seconds", "nan"],
            &[],
            1,
            "round-seconds",
        ),
        (
            "coordinator",
            &["--run", "r1", "--options-json", "{"],
            &[],
            1,
            "options-json",
        ),
        ("coordinator", &["--run", ""], &[], 1, "invalid run id"),
        (
            "coordinator",
            &["--run", "a-very-long-run-id-of-more-than-32-bytes"],
            &[],
            1,
            "longer than 32",
        ),
        ("coordinator", &[], &[], 1, "--run"),
        (
            "coordinator",
            &["--run", "r1", "no/such.toml"],
            &[],
            1,
            "no/such.toml",
        ),
        (
            "coordinator",
            &["--run", "r1", "--method", "steepest"],
            &[],
            1,
            "steepest",
        ),
        (
            "subsystem-node",
            &[
                "--run",
                "r1",
                "--subsystem",
                "object",
                "--wait-seconds",
                "0",
            ],
            &[],
            1,
            "wait-seconds",
        ),
        (
            "subsystem-node",
            &["--run", "r1", "--subsystem", "robot"],
            &[],
            1,
            "robot",
        ),
        (
            "subsystem-node",
            &["--run", "r1", "--subsystem", "arm-01"],
            &[],
            1,
            "arm-01",
        ),
        (
            "subsystem-node",
            &["--run", "r1", "--subsystem", "object", "--idle-seconds=-1"],
            &[],
            1,
            "idle-seconds",
        ),
        ("subsystem-node", &["--run", "r1"], &[], 1, "--subsystem"),
        (
            "armada-fault-node",
            &["--run", "r1", "--subsystem", "arm-1"],
            &[("ARMADA_FAULT", "arm-1=explode")],
            1,
            "ARMADA_FAULT",
        ),
        // A node for a subsystem no coordinator serves never finds its services.
        (
            "subsystem-node",
            &["--subsystem", "arm-3", "--wait-seconds", "0.3"],
            &[("ARMADA_RUN", "no-coordinator-here")],
            1,
            "arm-3",
        ),
    ];
    for (program, args, env, code, needle) in cli {
        cases.push((
            format!("{program} {args:?}"),
            program,
            args.iter().map(|s| s.to_string()).collect(),
            env.to_vec(),
            code,
            needle.to_string(),
        ));
    }
    assert!(cases.len() >= 50, "only {} cases", cases.len());

    let mut failures = Vec::new();
    for (what, program, args, env, code, needle) in &cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (got, out) = run(program, &args, env);
        if got != Some(*code) {
            failures.push(format!("{what}: exit code {got:?}, expected {code}\n{out}"));
        } else if !out.contains(needle.as_str()) {
            failures.push(format!(
                "{what}: the error does not name `{needle}`:\n{out}"
            ));
        } else if out.contains("panicked at") {
            failures.push(format!("{what}: panicked:\n{out}"));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n\n")
    );
    eprintln!("{} bad inputs refused", cases.len());
    let _ = std::fs::remove_dir_all(&dir);
}
