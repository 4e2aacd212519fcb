//! Reliability with the real binaries: nodes that crash (also before they create their
//! iceoryx2 node), hang, ignore SIGTERM, send garbage or a foreign nonce (`ARMADA_FAULT`,
//! read by the test build of the node, `armada-fault-node`, see `armada_tests::fault`), a
//! dead coordinator, a run id already in use, a run SIGKILLed as a whole and `launch clean`.
//! Restarts are in `restarts.rs`, isolation and access in `isolation.rs`.
//!
//! Every wait has a deadline; the [`Fixture`] kills children on drop and removes the runs'
//! shared memory.

mod util;

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::Value;
use util::runs::{
    assert_clean, assert_line, assert_undisturbed_cost, error_line, faulty_launch,
    kill_a_run_mid_way, start_a_run_held_mid_way, LONG,
};
use util::{fresh_run, result, Fixture};

/// What a user is promised: a dead node is noticed within this.
const DETECTION: Duration = Duration::from_secs(1);
/// What the test of a dead coordinator allows its nodes (measured 0.03-0.22 s).
const COORDINATOR_DETECTION: Duration = Duration::from_secs(3);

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
    // The error names the subsystem and what it was doing.
    assert_line(
        &mut fx,
        i,
        "coordinator: error:",
        &["arm-1", "died during round 3"],
    );
    assert_line(&mut fx, i, "launch: error:", &["arm-1 ended with signal"]);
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
fn a_node_dying_before_it_creates_its_iceoryx2_node_ends_the_run() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("crash-before-node");
    let started = Instant::now();
    // No iceoryx2 node, so no liveness scan can see it: only its closed pipes tell launch.
    let (i, code) = faulty_launch(&mut fx, &out, "arm-2=crash-before-node", &[], &[]);
    let took = started.elapsed();
    assert_eq!(code, Some(1));
    assert!(
        fx.proc(i)
            .output()
            .contains("fault injection: crashing before creating its iceoryx2 node"),
        "the node died where it should"
    );
    assert_line(&mut fx, i, "launch: error:", &["arm-2 ended with signal 6"]);
    // Far below the coordinator's 60 s wait for the registrations.
    assert!(
        took < Duration::from_secs(15),
        "the run ended after {took:?}"
    );
    assert_clean(&mut fx, i);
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
    let out = fx.temp_dir("nonce");
    let (i, code) = faulty_launch(&mut fx, &out, "arm-1=wrong-nonce", &[], &[]);
    assert_eq!(code, Some(0), "the forged responses change nothing");
    let line = error_line(&mut fx, i, "response of another session dropped");
    assert!(
        line.contains("arm-1") && line.contains("nonce mismatch"),
        "{line}"
    );
    assert_undisturbed_cost(&out, "forged responses");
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
    let output = launch_clean(&mut fx, &[run.as_str()]);
    let left = protocol::ipc::run_leftovers(&run).unwrap();
    assert!(left.is_empty(), "launch clean left {left:?}");
    assert!(output.contains(&format!("run {run}: removed")), "{output}");
}

/// `launch clean <args>`, which must succeed; its output.
fn launch_clean(fx: &mut Fixture, args: &[&str]) -> String {
    let mut cmd = std::process::Command::new(util::bin("launch"));
    cmd.arg("clean").args(args);
    let clean = fx.spawn("launch-clean", cmd);
    let status = fx
        .proc(clean)
        .wait_timeout(Duration::from_secs(20))
        .expect("clean finishes");
    assert_eq!(status.code(), Some(0), "launch clean {args:?}");
    fx.proc(clean).output()
}

fn sorted_leftovers(run: &protocol::RunId) -> Vec<std::path::PathBuf> {
    let mut left = protocol::ipc::run_leftovers(run).expect("list leftovers");
    left.sort();
    left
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
    let before = sorted_leftovers(&run);
    let dry = launch_clean(&mut fx, &["--dry-run", run.as_str()]);
    assert!(
        dry.contains(&format!(
            "run {run}: 1 process(es) still alive, would be left alone"
        )) && !dry.contains(&format!("(run {run})")),
        "a dry run names the live run and lists none of its files:\n{dry}"
    );
    let output = launch_clean(&mut fx, &[run.as_str()]);
    assert!(
        output.contains(&format!("run {run}: 1 process(es) still alive, left alone")),
        "{output}"
    );
    assert_eq!(sorted_leftovers(&run), before);
    assert!(fx.proc(c).running());
}

#[test]
fn launch_clean_without_run_ids_skips_young_runs_and_a_dry_run_removes_nothing() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    kill_a_run_mid_way(&mut fx, &run);
    let left = sorted_leftovers(&run);
    assert!(!left.is_empty(), "a SIGKILLed run leaves files");
    let listed = format!("(run {run})");
    let removed = format!("run {run}: removed");

    // Seconds old: younger than the default 10 s and than --min-age-seconds.
    let dry = launch_clean(&mut fx, &["--dry-run"]);
    assert!(!dry.contains(&listed), "a young run is skipped:\n{dry}");
    let output = launch_clean(&mut fx, &["--min-age-seconds", "3600"]);
    assert!(
        !output.contains(&removed),
        "a young run is skipped:\n{output}"
    );
    assert_eq!(
        sorted_leftovers(&run),
        left,
        "nothing of the young run went"
    );

    // Two hours old (its files' times set back): listed by a dry run, which removes nothing.
    let touched = std::process::Command::new("touch")
        .args(["-c", "-h", "-d", "2 hours ago"])
        .args(&left)
        .status()
        .expect("run touch");
    assert!(touched.success(), "touch set the files' times back");
    let dry = launch_clean(&mut fx, &["--dry-run", "--min-age-seconds", "3600"]);
    for path in &left {
        let line = format!("would remove {} {listed}", path.display());
        assert!(dry.contains(&line), "the dry run lists {line:?}:\n{dry}");
    }
    assert_eq!(sorted_leftovers(&run), left, "a dry run removes nothing");

    // Without --dry-run and without run ids, it goes.
    let output = launch_clean(&mut fx, &["--min-age-seconds", "3600"]);
    assert!(output.contains(&removed), "{output}");
    assert!(
        sorted_leftovers(&run).is_empty(),
        "launch clean removed the run"
    );
}

#[test]
fn a_dead_coordinator_that_nobody_reaped_yet_is_noticed_by_its_nodes() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let (c, [arm_1, arm_2, _]) = start_a_run_held_mid_way(&mut fx, &run);
    // SIGKILL without reaping: this test is the coordinator's parent and does not wait for
    // it, so it stays a zombie (its /proc entry remains) until the fixture drops.
    let pid = fx.proc(c).pid();
    let killed = std::process::Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .expect("kill");
    assert!(killed.success());
    for arm in [arm_1, arm_2] {
        assert!(
            fx.proc(arm)
                .wait_for_line("the coordinator died", Duration::from_secs(3)),
            "{}: notices the dead coordinator",
            fx.proc(arm).name
        );
    }
    assert!(
        !util::alive(pid) && Path::new(&format!("/proc/{pid}")).exists(),
        "the coordinator was a zombie all along"
    );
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
        "the first node noticed the coordinator's death after {:.0} ms",
        took.as_secs_f64() * 1e3
    );
    // The first node's next liveness scan (a node lists the run's nodes after 200 ms of
    // waiting) finds it: 0.03-0.22 s measured in release builds (docs/failure.md); the
    // bound is generous for a loaded CI machine running the whole suite.
    assert!(took < COORDINATOR_DETECTION, "took {took:?}");
    let status = fx.proc(i).wait_timeout(LONG).expect("launch finishes");
    assert_eq!(status.code(), Some(1));
    let error = error_line(&mut fx, i, "launch: error:");
    assert!(
        error.contains("the coordinator ended with signal 9"),
        "{error}"
    );
    assert_clean(&mut fx, i);
}
