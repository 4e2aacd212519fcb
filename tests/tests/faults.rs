//! Reliability with the real binaries: nodes that crash, hang, ignore SIGTERM, send garbage
//! or a foreign nonce (`ARMADA_FAULT`, read by the test build of the node,
//! `armada-fault-node`, see `armada_tests::fault`), a run id already in use, a run SIGKILLed as a whole, `launch clean`, and
//! `launch run --restart`.
//!
//! Every wait has a deadline; the [`Fixture`] kills children on drop and removes the runs'
//! shared memory.

mod util;

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::Value;
use util::{fresh_run, logged_run, result, Fixture};

const LONG: Duration = Duration::from_secs(60);
/// What a user is promised: a dead node is noticed within this.
const DETECTION: Duration = Duration::from_secs(1);

/// `launch run dual-arm` with `ARMADA_FAULT=fault` (and `extra` environment); returns the
/// fixture index after it finished, with its exit code.
fn faulty_launch(
    fx: &mut Fixture,
    out: &Path,
    fault: &str,
    args: &[&str],
    extra: &[(&str, &str)],
) -> (usize, Option<i32>) {
    let mut env = vec![("ARMADA_FAULT", fault)];
    env.extend_from_slice(extra);
    let mut all = vec!["dual-arm"];
    all.extend_from_slice(args);
    let i = fx.launch_run("launch", &all, out, &env);
    let status = fx
        .proc(i)
        .wait_timeout(LONG)
        .unwrap_or_else(|| panic!("launch with {fault} did not finish within {LONG:?}"));
    (i, status.code())
}

/// The launcher removed everything of its run.
fn assert_clean(fx: &mut Fixture, i: usize) {
    let out = fx.proc(i).output();
    let run = logged_run(&out).expect("launch logs its run id");
    fx.track_run(&run);
    let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    assert!(!out.contains("panicked at"), "a process panicked:\n{out}");
}

fn error_line(fx: &mut Fixture, i: usize, needle: &str) -> String {
    fx.proc(i)
        .line(needle)
        .unwrap_or_else(|| panic!("no line with {needle:?}"))
}

fn cost(dir: &Path) -> f64 {
    result(dir)["cost"].as_f64().expect("cost")
}

/// J of the undisturbed run (in-process: same loop, same numbers).
fn reference_cost(fx: &mut Fixture) -> f64 {
    let out = fx.temp_dir("reference");
    let i = fx.launch_run(
        "reference",
        &["dual-arm", "--transport", "in-process"],
        &out,
        &[],
    );
    let status = fx
        .proc(i)
        .wait_timeout(LONG)
        .expect("reference run finishes");
    assert_eq!(status.code(), Some(0));
    cost(&out)
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1.0)
}

/// From a node's "fault injection: crashing" line to the coordinator's error in the
/// output of launch process `i`.
fn detection(fx: &mut Fixture, i: usize) -> Duration {
    let p = fx.proc(i);
    let crashed = p
        .line_time("fault injection: crashing")
        .expect("crash line");
    let noticed = p
        .line_time("coordinator: error:")
        .expect("coordinator error");
    noticed.saturating_duration_since(crashed)
}

#[test]
fn a_node_crashing_mid_round_is_detected_within_a_second() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("crash");
    let (i, code) = faulty_launch(&mut fx, &out, "arm-1=crash-at-round:3", &[], &[]);
    assert_eq!(code, Some(1), "launch fails");
    let took = detection(&mut fx, i);
    eprintln!(
        "crash mid-round detected after {:.0} ms",
        took.as_secs_f64() * 1e3
    );
    assert!(took < DETECTION, "detected after {took:?}");
    let error = error_line(&mut fx, i, "coordinator: error:");
    assert!(
        error.contains("arm-1") && error.contains("died during round 3"),
        "the error names the subsystem and what it was doing: {error}"
    );
    let launch_error = error_line(&mut fx, i, "launch: error:");
    assert!(
        launch_error.contains("arm-1 ended with signal"),
        "{launch_error}"
    );
    assert_clean(&mut fx, i);
}

#[test]
fn a_node_crashing_after_registering_or_in_its_setup_is_detected_within_a_second() {
    for fault in ["object=crash-after-register", "object=crash-in-setup"] {
        let mut fx = Fixture::new();
        let out = fx.temp_dir("crash-register");
        let (i, code) = faulty_launch(&mut fx, &out, fault, &[], &[]);
        assert_eq!(code, Some(1), "{fault}");
        let took = detection(&mut fx, i);
        eprintln!("{fault}: detected after {:.0} ms", took.as_secs_f64() * 1e3);
        assert!(took < DETECTION, "{fault}: detected after {took:?}");
        let error = error_line(&mut fx, i, "coordinator: error:");
        assert!(error.contains("object"), "{fault}: {error}");
        assert!(
            !fault.ends_with("in-setup") || error.contains("finish their setup"),
            "{fault}: names the activity: {error}"
        );
        assert_clean(&mut fx, i);
    }
}

#[test]
fn a_node_killed_while_the_coordinator_waits_for_registrations_is_named() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let out = fx.temp_dir("kill-register");
    let c = fx.coordinator(&run, &["dual-arm"], &out);
    let arm = fx.node(&run, "arm-1");
    assert!(
        fx.proc(c)
            .wait_for_line("node registered", Duration::from_secs(30)),
        "arm-1 registers"
    );
    fx.proc(arm).kill();
    let killed = Instant::now();
    let status = fx
        .proc(c)
        .wait_timeout(Duration::from_secs(10))
        .expect("coordinator stops");
    let took = killed.elapsed();
    eprintln!(
        "SIGKILL during registration detected after {:.0} ms",
        took.as_secs_f64() * 1e3
    );
    assert_eq!(status.code(), Some(1));
    assert!(
        took < DETECTION + Duration::from_millis(600),
        "took {took:?} (incl. cleanup)"
    );
    let error = error_line(&mut fx, c, "coordinator: error:");
    assert!(
        error.contains("arm-1") && error.contains("register"),
        "names the node and the activity: {error}"
    );
    let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn a_hung_node_is_caught_by_the_round_deadline() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("hang");
    let started = Instant::now();
    let (i, code) = faulty_launch(
        &mut fx,
        &out,
        "arm-2=hang-at-round:4",
        &[],
        &[("ARMADA_ROUND_SECONDS", "1")],
    );
    let took = started.elapsed();
    assert_eq!(code, Some(1));
    let error = error_line(&mut fx, i, "coordinator: error:");
    assert!(
        error.contains("arm-2") && error.contains("round 4") && error.contains("1.0 s"),
        "{error}"
    );
    assert!(
        took < Duration::from_secs(15),
        "the run ended after {took:?}"
    );
    assert_clean(&mut fx, i);
}

#[test]
fn a_node_ignoring_sigterm_is_killed_after_the_grace_period() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("sigterm");
    let (i, code) = faulty_launch(
        &mut fx,
        &out,
        "arm-1=hang-at-round:2,arm-1=ignore-sigterm",
        &[],
        &[("ARMADA_ROUND_SECONDS", "1")],
    );
    assert_eq!(code, Some(1));
    let p = fx.proc(i);
    let ignored = p
        .line_time("SIGTERM ignored")
        .expect("the node saw SIGTERM");
    let killed = p
        .line_time("did not stop after SIGTERM; killing it")
        .expect("launch killed it");
    let grace = killed.saturating_duration_since(ignored);
    eprintln!(
        "SIGTERM-ignoring node killed {:.2} s after SIGTERM",
        grace.as_secs_f64()
    );
    assert!(
        grace > Duration::from_secs(2) && grace < Duration::from_secs(5),
        "grace period {grace:?}"
    );
    assert!(error_line(&mut fx, i, "killing it").contains("arm-1"));
    assert_clean(&mut fx, i);
}

#[test]
fn bad_messages_stop_the_run_naming_the_sender_and_the_check() {
    let cases = [
        ("arm-1=garbage-at-round:3", "arm-1", "shape mismatch"),
        (
            "arm-2=version-at-round:2",
            "arm-2",
            "protocol version mismatch",
        ),
        (
            "object=short-at-round:1",
            "object",
            "payload length mismatch",
        ),
    ];
    for (fault, who, check) in cases {
        let mut fx = Fixture::new();
        let out = fx.temp_dir("bad-message");
        let (i, code) = faulty_launch(&mut fx, &out, fault, &[], &[]);
        assert_eq!(code, Some(1), "{fault}");
        let error = error_line(&mut fx, i, "coordinator: error:");
        assert!(
            error.contains(&format!("invalid message from {who}")) && error.contains(check),
            "{fault}: {error}"
        );
        assert_clean(&mut fx, i);
    }
}

#[test]
fn non_finite_answers_end_the_run_as_diverged_and_keep_what_it_had() {
    for (fault, what) in [
        ("arm-2=nan-at-round:3", "positions"),
        ("object=fail-at-round:1", "local solve"),
    ] {
        let mut fx = Fixture::new();
        let out = fx.temp_dir("nan");
        let (i, code) = faulty_launch(&mut fx, &out, fault, &[], &[]);
        assert_eq!(code, Some(3), "{fault}: ran, did not converge");
        let r: Value = result(&out);
        assert_eq!(r["status"], "diverged", "{fault}");
        let reason = r["reason"].as_str().expect("reason");
        let (who, round) = fault.split_once('=').unwrap();
        let round = round.rsplit(':').next().unwrap();
        assert!(
            reason.contains(who)
                && reason.contains(&format!("round {round}"))
                && reason.contains(what),
            "{fault}: {reason}"
        );
        assert_clean(&mut fx, i);
    }
}

#[test]
fn responses_without_the_run_nonce_are_rejected_and_logged() {
    let mut fx = Fixture::new();
    let reference = reference_cost(&mut fx);
    let out = fx.temp_dir("nonce");
    let (i, code) = faulty_launch(&mut fx, &out, "arm-1=wrong-nonce", &[], &[]);
    assert_eq!(code, Some(0), "the forged responses change nothing");
    let line = error_line(&mut fx, i, "response of another session dropped");
    assert!(
        line.contains("arm-1") && line.contains("nonce mismatch"),
        "{line}"
    );
    let j = cost(&out);
    assert!(
        relative(j, reference) <= 1e-12,
        "J {j} vs undisturbed {reference}"
    );
    assert_clean(&mut fx, i);
}

#[test]
fn a_run_id_already_in_use_is_refused() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let out = fx.temp_dir("in-use");
    let first = fx.coordinator(&run, &["dual-arm"], &out);
    assert!(
        fx.proc(first)
            .wait_for_line("waiting for the nodes to register", Duration::from_secs(30)),
        "the first coordinator is up"
    );
    let second = fx.coordinator(&run, &["dual-arm"], &out);
    let status = fx
        .proc(second)
        .wait_timeout(Duration::from_secs(20))
        .expect("the second coordinator stops");
    assert_eq!(status.code(), Some(1));
    let error = error_line(&mut fx, second, "coordinator: error:");
    assert!(
        error.contains(run.as_str()) && error.contains("already in use"),
        "{error}"
    );
    assert!(
        fx.proc(first).running(),
        "the first coordinator is untouched"
    );
}

/// Starts a whole run by hand (nodes hang at round 3 so that it is mid-run) and SIGKILLs
/// every process of it.
fn kill_a_run_mid_way(fx: &mut Fixture, run: &protocol::RunId) {
    let out = fx.temp_dir("killed-run");
    let c = fx.coordinator(run, &["dual-arm"], &out);
    let nodes: Vec<usize> = ["arm-1", "arm-2", "object"]
        .iter()
        .map(|n| fx.node_with(run, n, &[("ARMADA_FAULT", "object=hang-at-round:3")]))
        .collect();
    let object = nodes[2];
    assert!(
        fx.proc(object)
            .wait_for_line("fault injection: hanging", Duration::from_secs(30)),
        "the run is mid-way"
    );
    for i in [c, nodes[0], nodes[1], nodes[2]] {
        fx.proc(i).kill();
    }
}

#[test]
fn a_run_killed_as_a_whole_breaks_nothing_and_launch_clean_removes_it() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    kill_a_run_mid_way(&mut fx, &run);
    let left = protocol::ipc::run_leftovers(&run).expect("list");
    assert!(!left.is_empty(), "a SIGKILLed run leaves files");

    // The same run id again, by hand: the leftovers are in nobody's way.
    let out = fx.temp_dir("same-id");
    let c = fx.coordinator(&run, &["dual-arm"], &out);
    let nodes: Vec<usize> = ["arm-1", "arm-2", "object"]
        .iter()
        .map(|n| fx.node(&run, n))
        .collect();
    let status = fx.proc(c).wait_timeout(LONG).expect("coordinator finishes");
    assert_eq!(
        status.code(),
        Some(0),
        "the next run with the same id converges"
    );
    for n in nodes {
        assert!(fx.proc(n).wait_timeout(Duration::from_secs(10)).is_some());
    }

    // Killed again; `launch clean <id>` removes everything, including the management segment.
    kill_a_run_mid_way(&mut fx, &run);
    assert!(!protocol::ipc::run_leftovers(&run).unwrap().is_empty());
    let mut c = std::process::Command::new(util::bin("launch"));
    c.args(["clean", run.as_str()]);
    let clean = fx.spawn("launch-clean", c);
    let status = fx
        .proc(clean)
        .wait_timeout(Duration::from_secs(20))
        .expect("clean finishes");
    assert_eq!(status.code(), Some(0));
    let left = protocol::ipc::run_leftovers(&run).unwrap();
    assert!(left.is_empty(), "launch clean left {left:?}");
    assert!(fx
        .proc(clean)
        .output()
        .contains(&format!("run {run}: removed")));
}

#[test]
fn launch_clean_leaves_a_live_run_alone() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let out = fx.temp_dir("live");
    let c = fx.coordinator(&run, &["dual-arm"], &out);
    assert!(fx
        .proc(c)
        .wait_for_line("waiting for the nodes to register", Duration::from_secs(30)));
    let before = protocol::ipc::run_leftovers(&run).unwrap();
    let mut cmd = std::process::Command::new(util::bin("launch"));
    cmd.args(["clean", run.as_str()]);
    let clean = fx.spawn("launch-clean", cmd);
    let status = fx
        .proc(clean)
        .wait_timeout(Duration::from_secs(20))
        .expect("clean finishes");
    assert_eq!(status.code(), Some(0));
    assert!(fx.proc(clean).output().contains("still alive, left alone"));
    assert_eq!(protocol::ipc::run_leftovers(&run).unwrap(), before);
    assert!(fx.proc(c).running());
}

#[test]
fn a_killed_coordinator_is_noticed_by_the_nodes_and_reported_by_launch() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("coordinator-killed");
    let i = fx.launch_run(
        "launch",
        &["dual-arm"],
        &out,
        &[
            ("ARMADA_FAULT", "object=hang-at-round:3"),
            ("RUST_LOG", "info,launch=debug"),
        ],
    );
    assert!(
        fx.proc(i)
            .wait_for_line("fault injection: hanging", Duration::from_secs(30)),
        "the run is mid-way"
    );
    let line = fx
        .proc(i)
        .output()
        .lines()
        .find(|l| l.contains("spawned process=") && l.contains("coordinator"))
        .map(str::to_owned)
        .expect("launch logs the coordinator's pid");
    let pid: i32 = line
        .split("pid=")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no pid in {line}"));
    let killed = Instant::now();
    std::process::Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .expect("kill");
    assert!(
        fx.proc(i)
            .wait_for_line("coordinator died", Duration::from_secs(10)),
        "the nodes notice"
    );
    let noticed = fx.proc(i).line_time("coordinator died").unwrap();
    let took = noticed.saturating_duration_since(killed);
    eprintln!(
        "nodes noticed the coordinator's death after {:.0} ms",
        took.as_secs_f64() * 1e3
    );
    assert!(took < Duration::from_secs(3), "took {took:?}");
    let status = fx.proc(i).wait_timeout(LONG).expect("launch finishes");
    assert_eq!(status.code(), Some(1));
    let error = error_line(&mut fx, i, "launch: error:");
    assert!(
        error.contains("the coordinator ended with signal 9"),
        "{error}"
    );
    assert_clean(&mut fx, i);
}

#[test]
fn restart_recovers_a_dead_node_and_reaches_the_same_optimum() {
    let mut fx = Fixture::new();
    let reference = reference_cost(&mut fx);
    // Round 3 is a solve round; round 25 falls in the tangent rounds of Newton-Krylov
    // (the replacement first replays the last solve); the object skips tangent rounds and
    // dies at its next solve round.
    for fault in [
        "arm-1=crash-at-round:3",
        "arm-2=crash-at-round:25",
        "object=crash-at-round:25",
    ] {
        let out = fx.temp_dir("restart");
        let (i, code) = faulty_launch(&mut fx, &out, fault, &["--restart", "1"], &[]);
        assert_eq!(
            code,
            Some(0),
            "{fault}: the run converges after the restart"
        );
        let who = fault.split('=').next().unwrap();
        // The summary line of launch (stdout), not the coordinator's log.
        let line = fx
            .proc(i)
            .output()
            .lines()
            .find(|l| l.starts_with("restarted "))
            .map(str::to_owned)
            .unwrap_or_else(|| panic!("{fault}: no restart in the summary"));
        assert!(
            line.contains(who) && line.contains("restart 1 of 1"),
            "{fault}: {line}"
        );
        let j = cost(&out);
        let gap = relative(j, reference);
        eprintln!("{fault}: J {j} vs undisturbed {reference}, relative {gap:e}");
        assert!(gap <= 1e-12, "{fault}: J {j} vs undisturbed {reference}");
        assert_clean(&mut fx, i);
    }
}

#[test]
fn without_restart_budget_a_dead_node_ends_the_run() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("no-restart");
    let (i, code) = faulty_launch(
        &mut fx,
        &out,
        "arm-2=crash-at-round:2",
        &["--restart", "0"],
        &[],
    );
    assert_eq!(code, Some(1));
    assert!(error_line(&mut fx, i, "coordinator: error:").contains("arm-2"));
    assert_clean(&mut fx, i);
}
