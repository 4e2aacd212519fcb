//! `launch mpc` as processes (docs/processes.md "The plant"): the coordinator, a node per
//! subsystem and the plant, each its own OS process. The loop equals the centralised loop
//! in-process beside it; a node or the plant that dies mid-loop ends it with an error
//! naming the process and the step, `mpc.json` holds the steps before it, and nothing of
//! the run is left in shared memory. Every wait has a deadline.

mod util;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use util::mpc::{check_loops_agree, report};
use util::{bin, logged_run, with_fault_node, Fixture};

/// `launch mpc --out <out> <args>` with `env`, logging at info (the run id, the steps)
/// and launch's spawns at debug (the pids); the fixture index.
fn start(fx: &mut Fixture, args: &[&str], out: &Path, env: &[(&str, &str)]) -> usize {
    let mut c = Command::new(bin("launch"));
    c.arg("mpc")
        .args(args)
        .arg("--out")
        .arg(out)
        .env("RUST_LOG", "info,launch=debug");
    for (k, v) in env {
        c.env(k, v);
    }
    with_fault_node(&mut c, env);
    fx.spawn("launch mpc", c)
}

/// Waits for `launch` process `i` (at most 300 s); its exit code.
fn finish(fx: &mut Fixture, i: usize) -> Option<i32> {
    let status = fx.proc(i).wait_timeout(Duration::from_secs(300));
    assert!(
        status.is_some(),
        "launch mpc did not finish:\n{}",
        fx.proc(i).output()
    );
    status.and_then(|s| s.code())
}

/// Nothing of the run of `launch` process `i` is left in shared memory, and nothing
/// panicked.
fn assert_clean(fx: &mut Fixture, i: usize) {
    let output = fx.proc(i).output();
    let run = logged_run(&output).expect("launch logs its run id");
    fx.track_run(&run);
    let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    assert!(
        !output.contains("panicked at"),
        "a process panicked:\n{output}"
    );
}

/// The step the error of a stopped loop names (`closed-loop step K: ...`).
fn failed_step(output: &str) -> usize {
    let line = output
        .lines()
        .find(|l| l.starts_with("launch: error:"))
        .unwrap_or_else(|| panic!("no error line:\n{output}"));
    let at = line
        .find("closed-loop step ")
        .unwrap_or_else(|| panic!("the error names no step: {line}"));
    line[at + 17..]
        .split(':')
        .next()
        .and_then(|k| k.parse().ok())
        .unwrap_or_else(|| panic!("no step number in: {line}"))
}

#[test]
fn as_processes_the_loop_equals_the_centralised_loop() {
    let (_fx, r, output) = check_loops_agree("iceoryx2");
    let names: Vec<&str> = r["processes"]
        .as_array()
        .expect("processes")
        .iter()
        .map(|p| p["name"].as_str().expect("name"))
        .collect();
    assert_eq!(
        names,
        ["launch", "coordinator", "arm-1", "arm-2", "object", "plant"],
        "{output}"
    );
    let pids: Vec<u64> = r["processes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["pid"].as_u64().expect("pid"))
        .collect();
    for (k, p) in pids.iter().enumerate() {
        assert!(!pids[..k].contains(p), "one OS process per role: {pids:?}");
    }
}

#[test]
fn a_node_killed_mid_loop_ends_it_naming_the_subsystem_and_the_step() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc-node-killed");
    // Step 0 takes fewer than 100 rounds: arm-2 dies in a later step.
    let env = [("ARMADA_FAULT", "arm-2=crash-at-round:200")];
    let i = start(&mut fx, &["--steps", "10"], &out, &env);
    assert_eq!(finish(&mut fx, i), Some(1));
    let output = fx.proc(i).output();
    let step = failed_step(&output);
    assert!(step >= 1, "{output}");
    let line = output
        .lines()
        .find(|l| l.starts_with("launch: error:"))
        .unwrap();
    assert!(line.contains("subsystem arm-2"), "{line}");
    assert!(line.contains("node process died"), "{line}");
    assert!(
        line.contains(&format!("mpc.json holds the {step} steps before it")),
        "{line}"
    );
    let r = report(&out);
    assert_eq!(r["steps"].as_array().map(Vec::len), Some(step));
    assert_eq!(r["centralized_steps"].as_array().map(Vec::len), Some(step));
    let error = r["error"].as_str().expect("mpc.json says why it stopped");
    assert!(
        error.contains(&format!("closed-loop step {step}")),
        "{error}"
    );
    assert_clean(&mut fx, i);
}

#[test]
fn a_plant_killed_mid_loop_ends_it_naming_the_plant_and_the_step() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc-plant-killed");
    let i = start(&mut fx, &["--steps", "20"], &out, &[]);
    assert!(
        fx.proc(i)
            .wait_for_line("closed-loop step", Duration::from_secs(120)),
        "no step ran:\n{}",
        fx.proc(i).output()
    );
    let output = fx.proc(i).output();
    let plant = output
        .lines()
        .filter(|l| l.contains("spawned"))
        .find(|l| l.contains("process=\"plant\"") || l.contains("process=plant "))
        .and_then(|l| {
            l.split("pid=")
                .nth(1)?
                .split_whitespace()
                .next()?
                .parse::<u32>()
                .ok()
        })
        .unwrap_or_else(|| panic!("no plant pid logged:\n{output}"));
    let killed = Command::new("kill")
        .args(["-KILL", &plant.to_string()])
        .status()
        .expect("kill");
    assert!(killed.success(), "could not kill the plant {plant}");
    assert_eq!(finish(&mut fx, i), Some(1));
    let output = fx.proc(i).output();
    let step = failed_step(&output);
    let line = output
        .lines()
        .find(|l| l.starts_with("launch: error:"))
        .unwrap();
    assert!(line.contains("the plant"), "{line}");
    assert!(
        line.contains("plant process died") || line.contains("plant ended with"),
        "{line}"
    );
    let r = report(&out);
    assert_eq!(r["steps"].as_array().map(Vec::len), Some(step), "{line}");
    assert!(step < 20, "{line}");
    assert_clean(&mut fx, i);
}

#[test]
fn a_node_killed_mid_loop_with_a_restart_is_respawned_and_the_loop_is_the_same() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc-restart");
    // The first arm-2 dies in a later step; its replacement (incarnation 1) behaves.
    let env = [("ARMADA_FAULT", "arm-2=crash-at-round:200")];
    let i = start(&mut fx, &["--steps", "10", "--restart", "1"], &out, &env);
    let code = finish(&mut fx, i);
    let output = fx.proc(i).output();
    assert_eq!(code, Some(0), "{output}");
    assert!(
        output.contains("restarted       arm-2 (ended with"),
        "{output}"
    );
    assert!(output.contains("measurement published again"), "{output}");
    let r = report(&out);
    let steps = r["steps"].as_array().expect("steps");
    assert_eq!(steps.len(), 10);
    for s in steps {
        assert_eq!(s["status"], "converged", "{s}");
    }
    // The same closed loop as an undisturbed one: the centralised loop's, to rounding.
    let difference = r["max_applied_torque_difference"].as_f64().unwrap();
    assert!(difference <= 1e-9, "applied torques differ by {difference}");
    let (j, jc) = (
        r["closed_loop_cost"].as_f64().unwrap(),
        r["centralized_closed_loop_cost"].as_f64().unwrap(),
    );
    assert!((j - jc).abs() <= 1e-9 * jc, "J_cl {j} vs {jc}");
    assert_clean(&mut fx, i);
}

#[test]
fn restarts_are_of_node_processes() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc-restart-refused").join("never");
    let i = start(
        &mut fx,
        &["--transport", "in-process", "--restart", "1"],
        &out,
        &[],
    );
    assert_eq!(finish(&mut fx, i), Some(1));
    let output = fx.proc(i).output();
    assert!(
        output.contains("--restart: restarts are of node processes; drop --transport in-process"),
        "{output}"
    );
    assert!(!out.exists());
}

/// The miss path of `--realtime` with the plant its own process: paced by 5 ms, below
/// every solve, every step misses and the plant applies the fallback of docs/model.md
/// "Receding horizon".
#[test]
fn as_processes_a_paced_loop_below_every_solve_applies_the_fallback() {
    util::mpc::check_paced_misses("iceoryx2");
}
