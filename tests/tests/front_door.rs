//! The front door: `launch` alone runs a whole run as processes (nothing else needs to be
//! built beside it), its help shows an example for every subcommand, Ctrl-C stops every
//! process of a run and exits 130, and an output folder that cannot be written is refused
//! before any work.

mod util;

use std::process::Command;
use std::time::{Duration, Instant};

use util::{alive, bin, logged_run, Fixture, Proc};

const LONG: Duration = Duration::from_secs(120);

fn finished(mut p: Proc, timeout: Duration) -> (Option<i32>, String) {
    let status = p.wait_timeout(timeout);
    let out = p.output();
    if status.is_none() {
        p.kill();
        panic!("{} did not finish within {timeout:?}:\n{out}", p.name);
    }
    (status.and_then(|s| s.code()), out)
}

#[test]
fn launch_alone_runs_a_run_as_processes() {
    let mut fx = Fixture::new();
    // A folder holding nothing but the launch executable, as after `cargo run -p launch`
    // on a fresh clone (which builds no other binary).
    let lone = fx.temp_dir("lone-launch");
    let exe = lone.join("launch");
    std::fs::copy(bin("launch"), &exe).expect("copy launch");
    let out = lone.join("out");
    let mut c = Command::new(&exe);
    c.args(["run", "dual-arm", "--out"])
        .arg(&out)
        .env("RUST_LOG", "info,launch=debug")
        .env_remove("ARMADA_NODE_PROGRAM");
    let i = fx.spawn("launch", c);
    let status = fx.proc(i).wait_timeout(LONG).expect("launch finishes");
    let output = fx.proc(i).output();
    assert_eq!(status.code(), Some(0), "{output}");
    let run = logged_run(&output).expect("launch logs its run id");
    fx.track_run(&run);
    // Every process of the run was this executable in a role.
    let spawned: Vec<&str> = output
        .lines()
        .filter(|l| l.contains("spawned process="))
        .collect();
    assert_eq!(
        spawned.len(),
        4,
        "coordinator, arm-1, arm-2, object:\n{output}"
    );
    let result = util::result(&out);
    assert_eq!(result["status"], "converged");
    assert_eq!(result["processes"].as_array().map(Vec::len), Some(4));
}

#[test]
fn help_shows_an_example_for_every_subcommand() {
    let (code, help) = finished(
        Proc::spawn("launch --help", {
            let mut c = Command::new(bin("launch"));
            c.arg("--help");
            c
        }),
        Duration::from_secs(20),
    );
    assert_eq!(code, Some(0));
    let commands: Vec<String> = help
        .split("Commands:")
        .nth(1)
        .and_then(|s| s.split("Arguments:").next())
        .expect("a Commands: section")
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .filter(|c| c != "help")
        .collect();
    for expected in [
        "run",
        "centralized",
        "mpc",
        "bench",
        "compare",
        "clean",
        "scenario",
        "coordinator",
        "node",
        "plant",
        "host",
    ] {
        assert!(
            commands.iter().any(|c| c == expected),
            "{expected} missing from {commands:?}"
        );
    }
    let examples = help
        .split("Examples:")
        .nth(1)
        .expect("an Examples: section");
    for c in &commands {
        assert!(
            examples
                .lines()
                .any(|l| l.trim_start().starts_with(&format!("launch {c} "))),
            "no example of `launch {c}` in launch --help:\n{help}"
        );
        let (code, sub) = finished(
            Proc::spawn(&format!("launch {c} --help"), {
                let mut cmd = Command::new(bin("launch"));
                cmd.args([c.as_str(), "--help"]);
                cmd
            }),
            Duration::from_secs(20),
        );
        assert_eq!(code, Some(0));
        assert!(
            sub.contains("Example") && sub.contains(&format!("launch {c}")),
            "launch {c} --help has no example:\n{sub}"
        );
    }
}

#[test]
fn ctrl_c_stops_every_process_of_a_run_and_exits_130() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("ctrl-c");
    // ring-8 takes seconds: long enough to be interrupted mid-way.
    let i = fx.launch_run(
        "launch",
        &["ring-8"],
        &out,
        &[("RUST_LOG", "info,launch=debug")],
    );
    assert!(
        fx.proc(i)
            .wait_for_line("coordination iteration", Duration::from_secs(60)),
        "the run is coordinating:\n{}",
        fx.proc(i).output()
    );
    let output = fx.proc(i).output();
    let run = logged_run(&output).expect("launch logs its run id");
    fx.track_run(&run);
    let pids = util::spawned_pids(&output);
    assert_eq!(pids.len(), 10, "coordinator and 9 nodes:\n{output}");
    let launch_pid = fx.proc(i).pid();
    let interrupted = Instant::now();
    assert!(Command::new("kill")
        .args(["-INT", &launch_pid.to_string()])
        .status()
        .expect("kill")
        .success());
    let status = fx
        .proc(i)
        .wait_timeout(Duration::from_secs(30))
        .expect("launch stops");
    let output = fx.proc(i).output();
    assert_eq!(status.code(), Some(130), "{output}");
    assert!(
        interrupted.elapsed() < Duration::from_secs(10),
        "stopping took {:?}",
        interrupted.elapsed()
    );
    assert!(output.contains("interrupted by signal 2; stopped every process of run"));
    for pid in pids {
        assert!(
            !alive(pid),
            "process {pid} of the run outlived launch:\n{output}"
        );
    }
    let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn an_output_folder_that_cannot_be_written_is_refused_before_any_work() {
    let mut fx = Fixture::new();
    let dir = fx.temp_dir("bad-out");
    let file = dir.join("a-file");
    std::fs::write(&file, "not a folder").unwrap();
    let locked = dir.join("locked");
    std::fs::create_dir(&locked).unwrap();
    // Root writes through permissions: an immutable folder refuses it too.
    let root = Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false);
    let locked_ok = if root {
        Command::new("chattr")
            .arg("+i")
            .arg(&locked)
            .status()
            .is_ok_and(|s| s.success())
    } else {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o555)).is_ok()
    };
    if !armada_tests::prerequisite(
        "an unwritable folder",
        locked_ok,
        "chattr (e2fsprogs) as root",
    ) {
        return;
    }
    let cases = [
        (file.clone(), "is not a folder"),
        (locked.join("out"), "cannot create output folder"),
        (locked.clone(), "is not writable"),
        ("/proc/x".into(), "cannot create output folder /proc/x"),
    ];
    for sub in [
        &["run"][..],
        &["run", "--transport", "in-process"],
        &["centralized"],
    ] {
        for (out, needle) in &cases {
            let started = Instant::now();
            let mut c = Command::new(bin("launch"));
            c.args(sub).arg("ring-16").arg("--out").arg(out);
            let (code, output) = finished(Proc::spawn("launch", c), Duration::from_secs(30));
            assert_eq!(
                code,
                Some(1),
                "launch {sub:?} --out {}: {output}",
                out.display()
            );
            assert!(
                output.contains(needle),
                "launch {sub:?} --out {}: {output}",
                out.display()
            );
            assert!(
                started.elapsed() < Duration::from_secs(1),
                "refused after {:?}",
                started.elapsed()
            );
            assert!(!output.contains("spawned"), "{output}");
        }
    }
    if root {
        let _ = Command::new("chattr").arg("-i").arg(&locked).status();
    }
}
