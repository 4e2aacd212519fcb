//! Restarts with the real binaries: `launch run --restart N` respawns a node that dies and
//! the run reaches the undisturbed optimum (the replacement replays the last solve when its
//! next request is a tangent round); a node out of restarts, and a death during setup even
//! with restarts left, end the run; `coordinator --restarts N` run by hand waits for a
//! replacement that someone else starts.
//!
//! Every wait has a deadline; the [`Fixture`] kills children on drop and removes the runs'
//! shared memory.

mod util;

use std::time::Duration;

use util::runs::{
    assert_clean, assert_line, assert_undisturbed_cost, error_line, faulty_launch, LONG,
};
use util::{fresh_run, Fixture};

/// What the coordinator logs when it replayed the last solve to a replacement.
const REPLAYED: &str = "last solve replayed to the replacement";

#[test]
fn restart_recovers_a_dead_node_and_reaches_the_same_optimum() {
    let mut fx = Fixture::new();
    // dual-arm with Newton-Krylov: rounds 1-15 simulate, 16 solves, 17-19 are tangent
    // rounds, 20 and 21 solve, 22-24 tangent, 25 solves. Round 3 comes before any solve
    // (nothing to replay); round 23 is a tangent round, so the replacement first replays
    // the last solve (of round 21); the object skips tangent rounds and dies at its next
    // solve round (25), which it is sent directly.
    for (fault, replays) in [
        ("arm-1=crash-at-round:3", false),
        ("arm-2=crash-at-round:23", true),
        ("object=crash-at-round:23", false),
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
        match fx.proc(i).line(REPLAYED) {
            Some(replay) if replays => assert!(
                replay.contains(&format!("subsystem={who}")) && replay.contains("round=23"),
                "{fault}: the replay names the node and the round: {replay}"
            ),
            None if replays => panic!("{fault}: the replacement got no replay of the last solve"),
            Some(replay) => panic!("{fault}: a replay where the next request is a solve: {replay}"),
            None => {}
        }
        assert_undisturbed_cost(&out, fault);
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

#[test]
fn a_node_out_of_restarts_ends_the_run_naming_it() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("out-of-restarts");
    // The first process dies at round 3, its replacement (incarnation 1) at its first request.
    let (i, code) = faulty_launch(
        &mut fx,
        &out,
        "arm-1=crash-at-round:3,arm-1@1=crash-at-round:1",
        &["--restart", "1"],
        &[],
    );
    assert_eq!(code, Some(1), "the second death ends the run");
    // Names the node and that its restarts are used up.
    let needles = ["subsystem arm-1", "restarts are exhausted (1 of 1 used)"];
    assert_line(&mut fx, i, "coordinator: error:", &needles);
    assert_line(&mut fx, i, "launch: error:", &["arm-1 ended with signal"]);
    assert_clean(&mut fx, i);
}

#[test]
fn a_death_during_setup_ends_the_run_even_with_restarts_left() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("setup-death");
    // A replacement (incarnation 1) would set up fine: only the first process dies.
    let (i, code) = faulty_launch(
        &mut fx,
        &out,
        "object=crash-in-setup",
        &["--restart", "2"],
        &[],
    );
    assert_eq!(code, Some(1), "the run ends although two restarts are left");
    let needles = ["finish their setup", "node process of object died"];
    assert_line(&mut fx, i, "coordinator: error:", &needles);
    assert_clean(&mut fx, i);
}

#[test]
fn coordinator_restarts_by_hand_waits_for_a_replacement() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let out = fx.temp_dir("coordinator-restarts");
    let c = fx.coordinator(&run, &["dual-arm", "--restarts", "1"], &out);
    let arm = fx.node_with(&run, "arm-1", &[("ARMADA_FAULT", "arm-1=crash-at-round:3")]);
    for n in ["arm-2", "object"] {
        fx.node(&run, n);
    }
    // This test is the supervisor: once arm-1 is gone, it starts a plain node for it.
    let status = fx
        .proc(arm)
        .wait_timeout(LONG)
        .expect("arm-1 crashes at round 3");
    assert!(!status.success(), "arm-1 crashed: {status:?}");
    let replacement = fx.node(&run, "arm-1");
    let status = fx.proc(c).wait_timeout(LONG).expect("coordinator finishes");
    assert_eq!(
        status.code(),
        Some(0),
        "the coordinator took the replacement"
    );
    let line = error_line(&mut fx, c, "node was restarted");
    assert!(
        line.contains("arm-1") && line.contains(&format!("pid={}", fx.proc(replacement).pid())),
        "names the node and its replacement's pid: {line}"
    );
    assert_undisturbed_cost(&out, "coordinator --restarts 1");
    assert!(fx
        .proc(replacement)
        .wait_timeout(Duration::from_secs(10))
        .is_some_and(|s| s.success()));
    let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}
