//! One event, one short log line; nothing left in `/dev/shm` or iceoryx2's root folder:
//! a coordinator killed mid-run or mid-setup, a dead node that never wrote its details
//! (iceoryx2 must never fall back to its global config, the "No config file was loaded"
//! warning), a standalone node stopped by SIGTERM, a run stopped while its nodes start.
//!
//! Node folders of iceoryx2 (`/tmp/iceoryx2/nodes/<node id>/`) are named by the node's id,
//! not by the run; the id holds the pid of the process that created it (iceoryx2 0.10's
//! `UniqueSystemId`: seconds, nanoseconds, pid, counter, 32 bits each from the lowest),
//! which is how these tests find the folders of their own processes.

mod util;

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use protocol::RunId;
use util::{bin, fresh_run, logged_run, spawned_pids, Fixture};

const LONG: Duration = Duration::from_secs(60);
/// Longer than any line of armada's own; iceoryx2's origin dumps were about 6 kB.
const MAX_LINE: usize = 500;
/// iceoryx2's folder of node folders (its default root).
const NODES: &str = "/tmp/iceoryx2/nodes";
const NO_CONFIG: &str = "No config file was loaded";

/// The node folders under [`NODES`] created by one of `pids`.
fn node_folders_of(pids: &[u32]) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(NODES) else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .filter(|e| {
            e.file_name()
                .to_str()
                .and_then(|n| n.parse::<u128>().ok())
                .is_some_and(|id| pids.contains(&(((id >> 64) & 0xffff_ffff) as u32)))
        })
        .map(|e| e.path())
        .collect()
}

/// The pid `launch` logged for its child `process` (`spawned process="NAME" pid=N`).
fn spawned_pid(output: &str, process: &str) -> u32 {
    let tag = format!("spawned process=\"{process}\"");
    let line = output
        .lines()
        .find(|l| l.contains(&tag))
        .unwrap_or_else(|| panic!("launch logs the pid of {process}"));
    line.split("pid=")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no pid in {line}"))
}

fn signal(pid: u32, sig: &str) {
    let status = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .expect("run kill");
    assert!(status.success(), "kill {sig} {pid}");
}

fn count(output: &str, needle: &str) -> usize {
    output.lines().filter(|l| l.contains(needle)).count()
}

fn assert_short_lines(output: &str) {
    for line in output.lines() {
        assert!(
            line.len() <= MAX_LINE,
            "a log line of {} bytes: {}…",
            line.len(),
            &line[..line.len().min(300)]
        );
    }
}

/// Nothing of `run`, and no node folder of `pids`, is left.
fn assert_nothing_left(run: &RunId, pids: &[u32]) {
    let left = protocol::ipc::run_leftovers(run).expect("list leftovers");
    assert!(left.is_empty(), "files of run {run} left: {left:?}");
    let folders = node_folders_of(pids);
    assert!(folders.is_empty(), "node folders left: {folders:?}");
}

/// `launch run <scenario>` with launch's debug lines (the pids of its children) and
/// `env`, once a line with `needle` appeared.
fn launch_until(fx: &mut Fixture, scenario: &str, env: &[(&str, &str)], needle: &str) -> usize {
    let out = fx.temp_dir("log-hygiene");
    let mut all = vec![("RUST_LOG", "info,launch=debug")];
    all.extend_from_slice(env);
    let i = fx.launch_run("launch", &[scenario], &out, &all);
    assert!(
        fx.proc(i).wait_for_line(needle, LONG),
        "no line with {needle:?}:\n{}",
        fx.proc(i).output()
    );
    i
}

/// SIGKILLs the coordinator of the `launch` child `i`; its output and run once it failed.
fn kill_coordinator(fx: &mut Fixture, i: usize) -> (String, RunId) {
    let output = fx.proc(i).output();
    signal(spawned_pid(&output, "coordinator"), "-KILL");
    let status = fx.proc(i).wait_timeout(LONG).expect("launch finishes");
    assert_eq!(status.code(), Some(1));
    let output = fx.proc(i).output();
    let run = logged_run(&output).expect("launch logs its run id");
    fx.track_run(&run);
    (output, run)
}

/// Waits until `needle` is in `count` lines of child `i`.
fn wait_for_lines(fx: &mut Fixture, i: usize, needle: &str, n: usize) {
    let deadline = Instant::now() + LONG;
    while count(&fx.proc(i).output(), needle) < n {
        assert!(Instant::now() < deadline, "{n} lines with {needle:?}");
        // Waits for the child's next line, 50 ms at most (no line has a NUL).
        fx.proc(i).wait_for_line("\u{0}", Duration::from_millis(50));
    }
}

/// A coordinator killed mid-run: one process removes its stale resources and says so in
/// one line; each node says once that its coordinator died; nothing is left.
#[test]
fn a_killed_coordinator_is_one_line_per_process() {
    let mut fx = Fixture::new();
    let i = launch_until(&mut fx, "ring-4", &[], "all nodes registered; coordinating");
    let (output, run) = kill_coordinator(&mut fx, i);
    assert_eq!(
        count(&output, "stale resources"),
        1,
        "one line for the dead coordinator's resources:\n{output}"
    );
    assert_eq!(
        count(&output, "AnotherInstanceIsCleaningUpTheNode"),
        0,
        "{output}"
    );
    // arm-1 .. arm-4 and the object.
    assert_eq!(count(&output, "coordinator died"), 5, "{output}");
    assert_eq!(count(&output, NO_CONFIG), 0, "{output}");
    assert_short_lines(&output);
    assert_nothing_left(&run, &spawned_pids(&output));
}

/// A coordinator killed while its nodes set up: the nodes meet it dead in the services
/// they reopen, and iceoryx2 says so in short lines that name the process, not in a dump
/// of its whole config.
#[test]
fn iceoryx2_lines_are_short_and_name_the_process() {
    let mut fx = Fixture::new();
    let fault = "arm-1=pause-in-setup:3000,arm-2=pause-in-setup:3000,object=pause-in-setup:3000";
    let env = [
        ("RUST_LOG", "info,launch=debug,iceoryx2=debug"),
        ("ARMADA_FAULT", fault),
    ];
    let pausing = "fault injection: pausing in setup";
    let i = launch_until(&mut fx, "dual-arm", &env, pausing);
    wait_for_lines(&mut fx, i, pausing, 3);
    let (output, run) = kill_coordinator(&mut fx, i);
    assert_short_lines(&output);
    let met = output
        .lines()
        .find(|l| l.contains("Detected dead node"))
        .unwrap_or_else(|| panic!("a node met the dead coordinator in a service:\n{output}"));
    assert!(
        [
            "process=\"arm-1\"",
            "process=\"arm-2\"",
            "process=\"object\""
        ]
        .iter()
        .any(|p| met.contains(p)),
        "{met}"
    );
    assert_nothing_left(&run, &spawned_pids(&output));
}

/// A node process of `run` killed after it created its iceoryx2 node, its details file
/// removed: what a process killed half-way through creating its node leaves. Returns its
/// pid.
fn half_created_dead_node(fx: &mut Fixture, run: &RunId) -> u32 {
    let i = fx.node_with(run, "arm-1", &[("ARMADA_WAIT_SECONDS", "30")]);
    assert!(fx
        .proc(i)
        .wait_for_line("waiting for the coordinator's services", LONG));
    std::thread::sleep(Duration::from_millis(300));
    let pid = fx.proc(i).pid();
    fx.proc(i).kill();
    let folders = node_folders_of(&[pid]);
    assert_eq!(folders.len(), 1, "the node folder of pid {pid}");
    let details: Vec<PathBuf> = std::fs::read_dir(&folders[0])
        .expect("read the node folder")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with("node.details"))
        .collect();
    assert_eq!(details.len(), 1, "{details:?}");
    std::fs::remove_file(&details[0]).expect("remove the node details");
    pid
}

fn finished_output(fx: &mut Fixture, i: usize) -> (Option<i32>, String) {
    let status = fx.proc(i).wait_timeout(LONG).expect("the process finishes");
    (status.code(), fx.proc(i).output())
}

/// A node that starts while a half-created dead node of its run is listed, and gives up,
/// uses the run's config for every iceoryx2 call, and its cleanup removes the dead node's
/// folder too.
#[test]
fn a_node_never_falls_back_to_iceoryx2s_global_config() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let dead = half_created_dead_node(&mut fx, &run);
    let i = fx.node_with(
        &run,
        "arm-2",
        &[("ARMADA_WAIT_SECONDS", "0.3"), ("RUST_LOG", "debug")],
    );
    let (code, output) = finished_output(&mut fx, i);
    assert_eq!(code, Some(1), "{output}");
    assert_eq!(count(&output, NO_CONFIG), 0, "{output}");
    assert!(
        output.contains("dead iceoryx2 node without details"),
        "{output}"
    );
    assert_nothing_left(&run, &[dead, fx.proc(i).pid()]);
}

/// `launch clean` of a run with a half-created dead node uses the run's config and leaves
/// nothing.
#[test]
fn launch_clean_never_falls_back_to_iceoryx2s_global_config() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let dead = half_created_dead_node(&mut fx, &run);
    let mut c = Command::new(bin("launch"));
    c.args(["clean", run.as_str()]).env("RUST_LOG", "debug");
    let i = fx.spawn("launch clean", c);
    let (code, output) = finished_output(&mut fx, i);
    assert_eq!(code, Some(0), "{output}");
    assert_eq!(count(&output, NO_CONFIG), 0, "{output}");
    assert!(output.contains(&format!("run {run}: removed")), "{output}");
    assert_nothing_left(&run, &[dead]);
}

/// A node without a coordinator (waiting for its services) stopped by SIGTERM ends
/// cleanly and leaves nothing, not even the run's management segment.
#[test]
fn a_standalone_node_stopped_by_sigterm_leaves_nothing() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let i = fx.node_with(&run, "arm-1", &[("ARMADA_WAIT_SECONDS", "30")]);
    assert!(fx
        .proc(i)
        .wait_for_line("waiting for the coordinator's services", LONG));
    std::thread::sleep(Duration::from_millis(300));
    let pid = fx.proc(i).pid();
    assert!(
        !protocol::ipc::run_leftovers(&run).unwrap().is_empty(),
        "the waiting node has its files"
    );
    signal(pid, "-TERM");
    let status = fx
        .proc(i)
        .wait_timeout(Duration::from_secs(5))
        .expect("the node stops within 5 s");
    let output = fx.proc(i).output();
    assert_eq!(status.code(), Some(0), "{output}");
    assert!(output.contains("termination requested"), "{output}");
    assert_nothing_left(&run, &[pid]);
}

/// A run stopped by SIGTERM while its nodes start leaves no node folders (nor files).
#[test]
fn a_run_stopped_while_its_nodes_start_leaves_no_node_folders() {
    let mut fx = Fixture::new();
    let i = launch_until(&mut fx, "ring-32", &[], "spawned process=\"arm-20\"");
    let launch_pid = fx.proc(i).pid();
    signal(launch_pid, "-TERM");
    let status = fx.proc(i).wait_timeout(LONG).expect("launch stops");
    let output = fx.proc(i).output();
    assert_eq!(status.code(), Some(143), "{output}");
    let run = logged_run(&output).expect("launch logs its run id");
    fx.track_run(&run);
    let pids = spawned_pids(&output);
    assert!(pids.len() > 20, "{pids:?}");
    assert_nothing_left(&run, &pids);
}
