//! Bad input, table-driven (issue 5): malformed or inconsistent scenario files (every
//! validation rule), scenario arguments that are folders or symlinks, runs the resource
//! guard refuses, and bad command-line values (`--options-json` with wrong fields among
//! them), fed to the real binaries. Each case checks the exit code, that the output holds
//! the case's needle (the field or value at fault together with what is wrong with it),
//! and that nothing panicked; and no needle matches the output of any other case, so that
//! none passes on words every error shares (the temporary path, "scenario file").
//! Every process has a deadline.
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

/// `--options-json` as `launch` passes it, with one field too many.
const OPTIONS_WITH_COLOUR: &str = r#"{"method":{"newton-krylov":{"krylov":40}},"tolerance":1e-12,"max_iterations":500,"max_seconds":600.0,"stall_iterations":60,"colour":3}"#;
/// ... with a field of the wrong type.
const OPTIONS_WITH_WORDY_DEPTH: &str = r#"{"method":{"anderson":{"depth":"ten","omega":null}},"tolerance":1e-12,"max_iterations":500,"max_seconds":600.0,"stall_iterations":60}"#;
/// ... well formed, with a value the options' own check refuses.
const OPTIONS_WITH_NEGATIVE_TOLERANCE: &str = r#"{"method":{"newton-krylov":{"krylov":40}},"tolerance":-1.0,"max_iterations":500,"max_seconds":600.0,"stall_iterations":60}"#;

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
            "`horizon.intervals`: must be positive, got 0",
        ),
        (
            "negative interval",
            Nth("interval = 0.1", "interval = -0.1", 1),
            "`horizon.interval`: must be positive, got -0.1",
        ),
        (
            "NaN interval",
            Nth("interval = 0.1", "interval = nan", 1),
            "`horizon.interval`: must be a finite number, got NaN",
        ),
        (
            "too many grid points",
            Nth("substeps = 20", "substeps = 100000000", 1),
            "`horizon.substeps`: intervals * substeps = 10 * 100000000 exceeds",
        ),
        (
            "negative intervals",
            Nth("intervals = 10", "intervals = -3", 1),
            "invalid value: integer `-3`, expected usize",
        ),
        (
            "NaN torque weight",
            Nth("torque_weight = 1.0", "torque_weight = nan", 1),
            "`cost.torque_weight`: must be a finite number, got NaN",
        ),
        (
            "negative force weight",
            Nth("force_weight = 1.0", "force_weight = -2.0", 1),
            "`cost.force_weight`: must be >= 0, got -2",
        ),
        (
            "negative position weight",
            Nth("position_weight = 30000.0", "position_weight = -1.0", 1),
            "`cost.position_weight`: must be >= 0, got -1",
        ),
        (
            "zero force period",
            Nth("period = 1.0", "period = 0.0", 1),
            "`cost.force_reference.period`: must be positive, got 0",
        ),
        (
            "negative position period",
            Nth("period = 1.0", "period = -1.0", 2),
            "`cost.position_reference.period`: must be positive, got -1",
        ),
        (
            "NaN force offset",
            Nth("offset = [0.0, 2.4525]", "offset = [nan, 2.4525]", 1),
            "`cost.force_reference.offset`: must hold finite numbers, got [NaN, 2.4525]",
        ),
        (
            "infinite position amplitude",
            Nth("amplitude = [0.0, 0.0]", "amplitude = [inf, 0.0]", 2),
            "`cost.position_reference.amplitude`: must hold finite numbers, got [inf, 0]",
        ),
        (
            "zero object mass",
            Nth("mass = 0.25", "mass = 0.0", 1),
            "`object.mass`: must be positive, got 0",
        ),
        (
            "negative object friction",
            Nth("friction = 0.0\n", "friction = -0.1\n", 1),
            "`object.friction`: must be >= 0, got -0.1",
        ),
        (
            "NaN object velocity",
            Nth("velocity = [0.0, 0.0]", "velocity = [nan, 0.0]", 1),
            "`object.velocity`: must hold finite numbers, got [NaN, 0]",
        ),
        (
            "infinite object position",
            Nth(
                "position = [0.35, 0.30007633677861584]\nvelocity",
                "position = [inf, 0.3]\nvelocity",
                1,
            ),
            "`object.position`: must hold finite numbers, got [inf, 0.3]",
        ),
        (
            "NaN base",
            Nth("base = [0.0, 0.0]", "base = [nan, 0.0]", 1),
            "`arm[0].base`: must hold finite numbers, got [NaN, 0]",
        ),
        (
            "mirror 2",
            Nth("mirror = -1.0", "mirror = 2.0", 1),
            "`arm[1].mirror`: must be exactly 1 or -1, got 2",
        ),
        (
            "infinite mounting angle",
            Nth("mounting_angle = 0.0", "mounting_angle = inf", 1),
            "`arm[0].mounting_angle`: must be a finite number, got inf",
        ),
        (
            "negative joint friction",
            Nth("friction = [0.0, 0.0]", "friction = [-1.0, 0.0]", 1),
            "`arm[0].friction`: must be >= 0, got [-1, 0]",
        ),
        (
            "NaN stiffness",
            Nth(
                "stiffness = [[100.0, 0.0], [0.0, 100.0]]",
                "stiffness = [[nan, 0.0], [0.0, 100.0]]",
                1,
            ),
            "`arm[0].stiffness`: must hold finite numbers",
        ),
        (
            "asymmetric stiffness, second arm",
            Nth(
                "stiffness = [[100.0, 0.0], [0.0, 100.0]]",
                "stiffness = [[100.0, 3.0], [0.0, 100.0]]",
                2,
            ),
            "`arm[1].stiffness`: must be symmetric, got K12 = 3 and K21 = 0",
        ),
        (
            "singular stiffness",
            Nth(
                "stiffness = [[100.0, 0.0], [0.0, 100.0]]",
                "stiffness = [[100.0, 100.0], [100.0, 100.0]]",
                1,
            ),
            "`arm[0].stiffness`: must be positive definite",
        ),
        (
            "NaN angle",
            Nth("angles = [0.488, 1.196]", "angles = [nan, 1.196]", 1),
            "`arm[0].angles`: must hold finite numbers, got [NaN, 1.196]",
        ),
        (
            "infinite velocity",
            Nth("velocities = [0.0, 0.0]", "velocities = [inf, 0.0]", 1),
            "`arm[0].velocities`: must hold finite numbers, got [inf, 0]",
        ),
        (
            "zero link length",
            Nth("length = 0.25", "length = 0.0", 1),
            "`arm[0].links[0].length`: must be positive, got 0",
        ),
        (
            "negative inertia",
            Nth("inertia = 0.005", "inertia = -1.0", 2),
            "`arm[0].links[1].inertia`: must be positive, got -1",
        ),
        (
            "com beyond the link",
            Nth("com = 0.125", "com = 0.5", 1),
            "`arm[0].links[0].com`: must lie on the link",
        ),
        (
            "zero com",
            Nth("com = 0.125", "com = 0.0", 3),
            "`arm[1].links[0].com`: must be positive, got 0",
        ),
        (
            "NaN link mass, second arm",
            Nth("mass = 1.0", "mass = nan", 3),
            "`arm[1].links[0].mass`: must be a finite number, got NaN",
        ),
        (
            "negative kp",
            Nth("kp = 20.0", "kp = -1.0", 1),
            "`arm[0].servo.kp`: must be >= 0, got -1",
        ),
        (
            "NaN kd, second arm",
            Nth("kd = 1.5", "kd = nan", 2),
            "`arm[1].servo.kd`: must be a finite number, got NaN",
        ),
        (
            "no arms",
            CutFrom("[[arm]]"),
            "`arm`: a scenario needs at least one [[arm]]",
        ),
        (
            "gravity a string",
            Nth("gravity = 9.81", "gravity = \"strong\"", 1),
            "invalid type: string \"strong\", expected f64",
        ),
        (
            "no horizon",
            Nth(
                "[horizon]\nintervals = 10\ninterval = 0.1\nsubsteps = 20\n",
                "",
                1,
            ),
            "missing field `horizon`",
        ),
        (
            "duplicate key",
            Nth("gravity = 9.81", "gravity = 9.81\ngravity = 1.0", 1),
            "duplicate key",
        ),
        (
            "unknown key in an arm",
            Nth("mirror = 1.0", "mirror = 1.0\ncolour = 3", 1),
            "unknown field `colour`, expected one of `base`",
        ),
        (
            "second arm out of reach",
            Nth("angles = [0.488, 1.196]", "end_effector = [5.0, 5.0]", 2),
            "`arm[1].end_effector`: out of reach: 6.59",
        ),
        ("empty file", Whole(b""), "missing field `name`"),
        (
            "not UTF-8",
            Whole(b"\xff\xfe\x00garbage"),
            "stream did not contain valid UTF-8",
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
    // The scenario argument as a directory, a symlink to one, a dangling symlink and a
    // symlink to a bad file (followed: the file's own error); a horizon too long for the
    // machine (the resource guard).
    let folder = dir.join("scenario-folder");
    std::fs::create_dir_all(&folder).unwrap();
    let folder_link = dir.join("folder-link");
    let dangling = dir.join("dangling.toml");
    let linked = dir.join("linked.toml");
    let target = dir.join("negative-mass.toml");
    std::fs::write(&target, nth(&base, "mass = 0.25", "mass = -5.0", 1)).unwrap();
    std::os::unix::fs::symlink(&folder, &folder_link).unwrap();
    std::os::unix::fs::symlink(dir.join("nowhere.toml"), &dangling).unwrap();
    std::os::unix::fs::symlink(&target, &linked).unwrap();
    let long = dir.join("long-horizon.toml");
    let text = nth(&base, "intervals = 10", "intervals = 100000", 1);
    std::fs::write(&long, nth(&text, "substeps = 20", "substeps = 10", 1)).unwrap();
    let shown = |p: &Path| p.to_str().unwrap().to_owned();
    let folder_arg = format!("{}/", shown(&folder));
    for (what, program, arg, needle) in [
        (
            "a directory as the scenario",
            "launch",
            folder_arg.clone(),
            format!("scenario {folder_arg} is a folder, not a TOML file"),
        ),
        (
            "a symlink to a directory as the scenario",
            "coordinator",
            shown(&folder_link),
            format!(
                "scenario {} is a folder, not a TOML file",
                shown(&folder_link)
            ),
        ),
        (
            "a dangling symlink as the scenario",
            "launch",
            shown(&dangling),
            format!(
                "cannot read scenario file {}: No such file",
                shown(&dangling)
            ),
        ),
        (
            "a symlink to a bad scenario",
            "launch",
            shown(&linked),
            "linked.toml: scenario field `object.mass`: must be positive, got -5".into(),
        ),
        (
            "a horizon too long for the machine",
            "launch-run",
            shown(&long),
            "horizon.intervals = 100000, horizon.substeps = 10, 2 arms); nothing was started"
                .into(),
        ),
    ] {
        let (program, mut args) = match program {
            "coordinator" => (
                "coordinator",
                vec!["--run".to_string(), "badtable-link".into()],
            ),
            "launch-run" => ("launch", vec!["run".to_string()]),
            _ => ("launch", vec!["centralized".to_string()]),
        };
        args.extend([arg, "--out".into(), out.clone()]);
        cases.push((
            format!("{program}: {what}"),
            program,
            args,
            vec![],
            1,
            needle,
        ));
    }
    let cli: Vec<(&str, &[&str], &[(&str, &str)], i32, &str)> = vec![
        (
            "launch",
            &["run", "--method", "newton-x"],
            &[],
            2,
            "invalid value 'newton-x' for '--method",
        ),
        (
            "launch",
            &["run", "--transport", "carrier-pigeon"],
            &[],
            2,
            "invalid value 'carrier-pigeon' for '--transport",
        ),
        (
            "launch",
            &["run", "ring-0", "--transport", "in-process"],
            &[],
            1,
            "unknown scenario `ring-0`",
        ),
        (
            "launch",
            &["run", "ring-abc", "--transport", "in-process"],
            &[],
            1,
            "unknown scenario `ring-abc`",
        ),
        (
            "launch",
            &["run", "--tolerance", "nan", "--transport", "in-process"],
            &[],
            1,
            "launch: error: coordination setting `tolerance`: must be a positive number",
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
            "setting `omega`: must be in (0, 2]",
        ),
        (
            "launch",
            &["run", "--krylov", "0", "--transport", "in-process"],
            &[],
            1,
            "setting `krylov`: must be between 1 and 500",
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
            "setting `continuation_weight`: must be a positive number",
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
            "setting `continuation_factor`: must be in (0, 1)",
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
            "setting `continuation_stages`: must be between 1 and 100",
        ),
        // Infinity is no deadline, and JSON cannot carry it to the coordinator.
        (
            "launch",
            &["run", "--max-seconds", "inf"],
            &[],
            1,
            "launch: error: coordination setting `max_seconds`: must be a positive, finite",
        ),
        (
            "coordinator",
            &["--run", "r1", "--max-seconds", "inf"],
            &[],
            1,
            "coordinator: error: coordination setting `max_seconds`: must be a positive, finite",
        ),
        (
            "launch",
            &["run", "--restart", "many"],
            &[],
            2,
            "invalid value 'many' for '--restart",
        ),
        (
            "launch",
            &["run", "--max-processes", "few"],
            &[],
            2,
            "invalid value 'few' for '--max-processes",
        ),
        // The resource guard, as processes: 1000 of them, and a horizon too long.
        (
            "launch",
            &["run", "ring-999"],
            &[],
            1,
            "1000 subsystem processes, more than the 128 one machine may run",
        ),
        ("launch", &["scenario", "bogus"], &[], 1, "unknown scenario `bogus`"),
        (
            "launch",
            &["compare", "no-such-scenario"],
            &[],
            1,
            "unknown scenario `no-such-scenario`",
        ),
        (
            "launch",
            &["clean", "bad id!"],
            &[],
            2,
            "invalid run id \"bad id!\": only ASCII letters",
        ),
        (
            "launch",
            &["clean", "--min-age-seconds=-5"],
            &[],
            1,
            "--min-age-seconds must be a non-negative number, got -5",
        ),
        (
            "coordinator",
            &["--run", "r1", "--wait-seconds", "0"],
            &[],
            1,
            "coordinator: error: --wait-seconds must be a positive number of seconds, got 0",
        ),
        (
            "coordinator",
            &["--run", "r1", "--round-seconds", "nan"],
            &[],
            1,
            "--round-seconds must be a positive number of seconds, got NaN",
        ),
        (
            "coordinator",
            &["--run", "r1", "--options-json", "{"],
            &[],
            1,
            "--options-json: EOF while parsing an object",
        ),
        // Valid JSON, wrong fields: none of the options, an unknown one, a wrong type,
        // and a value the options' own check refuses.
        (
            "coordinator",
            &["--run", "r1", "--options-json", r#"{"tolerance": 1e-9}"#],
            &[],
            1,
            "--options-json: missing field `method`",
        ),
        (
            "coordinator",
            &["--run", "r1", "--options-json", OPTIONS_WITH_COLOUR],
            &[],
            1,
            "--options-json: unknown field `colour`",
        ),
        (
            "coordinator",
            &["--run", "r1", "--options-json", OPTIONS_WITH_WORDY_DEPTH],
            &[],
            1,
            "--options-json: invalid type: string \"ten\", expected usize",
        ),
        (
            "coordinator",
            &["--run", "r1", "--options-json", OPTIONS_WITH_NEGATIVE_TOLERANCE],
            &[],
            1,
            "coordinator: error: coordination setting `tolerance`: must be a positive number",
        ),
        (
            "coordinator",
            &["--run", ""],
            &[],
            1,
            "invalid run id \"\": empty",
        ),
        (
            "coordinator",
            &["--run", "a-very-long-run-id-of-more-than-32-bytes"],
            &[],
            1,
            "\"a-very-long-run-id-of-more-than-32-bytes\": longer than 32 bytes",
        ),
        (
            "coordinator",
            &[],
            &[],
            1,
            "not provided:\n  --run <RUN>",
        ),
        (
            "coordinator",
            &["--run", "r1", "no/such.toml"],
            &[],
            1,
            "cannot read scenario file no/such.toml: No such file",
        ),
        (
            "coordinator",
            &["--run", "r1", "--method", "steepest"],
            &[],
            1,
            "invalid value 'steepest' for '--method",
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
            "subsystem-node object: error: --wait-seconds must be a positive number of seconds, got 0",
        ),
        (
            "subsystem-node",
            &["--run", "r1", "--subsystem", "robot"],
            &[],
            1,
            "invalid subsystem \"robot\"",
        ),
        (
            "subsystem-node",
            &["--run", "r1", "--subsystem", "arm-01"],
            &[],
            1,
            "invalid subsystem \"arm-01\"",
        ),
        (
            "subsystem-node",
            &["--run", "r1", "--subsystem", "object", "--idle-seconds=-1"],
            &[],
            1,
            "--idle-seconds must be a positive number of seconds, got -1",
        ),
        (
            "subsystem-node",
            &["--run", "r1"],
            &[],
            1,
            "not provided:\n  --subsystem <SUBSYSTEM>",
        ),
        (
            "armada-fault-node",
            &["--run", "r1", "--subsystem", "arm-1"],
            &[("ARMADA_FAULT", "arm-1=explode")],
            1,
            "ARMADA_FAULT: unknown fault \"explode\"",
        ),
        // A node for a subsystem no coordinator serves never finds its services.
        (
            "subsystem-node",
            &["--subsystem", "arm-3", "--wait-seconds", "0.3"],
            &[("ARMADA_RUN", "no-coordinator-here")],
            1,
            "arm-3 cannot join run no-coordinator-here",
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
    let mut messages = Vec::new();
    for (what, program, args, env, code, needle) in &cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (got, out) = run(program, &args, env);
        messages.push((what.clone(), needle.clone(), out.clone()));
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
    failures.extend(util::needles_shared(&messages));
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
