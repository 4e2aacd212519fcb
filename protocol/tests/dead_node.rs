//! A node process that dies (SIGKILL) is reported to a waiting coordinator before the
//! round's deadline. The node is this test binary re-run as a child (`child_node`), which
//! does nothing unless `ARMADA_CHILD_RUN` is set.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use protocol::ipc::{
    remove_run_leftovers, run_leftovers, CoordinatorLink, CoordinatorOptions, NodeLink,
    NodeOptions, NodeSpec, RoundOutcome,
};
use protocol::{PredictionKind, RunId, Shape, SubsystemId};

const CHILD_ENV: &str = "ARMADA_CHILD_RUN";

/// Kills the child on drop, so a failing test leaves no process behind.
struct ChildGuard(std::process::Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn child_node() {
    let Ok(run) = std::env::var(CHILD_ENV) else {
        return; // Only meaningful as the child of `dead_node_is_reported`.
    };
    let run = RunId::new(&run).unwrap();
    let link = NodeLink::open(
        &run,
        SubsystemId::arm(1).unwrap(),
        16,
        &NodeOptions::default(),
    )
    .unwrap();
    // Registered; now sit here until the parent kills us (bounded anyway).
    std::thread::sleep(Duration::from_secs(20));
    drop(link);
}

#[test]
fn dead_node_is_reported() {
    let run = RunId::fresh();
    let arm1 = SubsystemId::arm(1).unwrap();
    let specs = [NodeSpec {
        subsystem: arm1,
        prediction: Shape::new(2, 8),
        response: Shape::new(4, 8),
    }];
    let link = CoordinatorLink::create(&run, &specs, &CoordinatorOptions::default()).unwrap();
    let child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_node", "--nocapture"])
        .env(CHILD_ENV, run.as_str())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut child = ChildGuard(child);
    link.wait_registrations(Instant::now() + Duration::from_secs(20))
        .unwrap();
    link.send_request(PredictionKind::Predict, arm1, 1, &[0.0; 32])
        .unwrap();

    child.0.kill().unwrap(); // SIGKILL: no cleanup by the node.
    child.0.wait().unwrap();

    let started = Instant::now();
    let deadline = started + Duration::from_secs(10);
    match link.wait_responses(1, deadline).unwrap() {
        RoundOutcome::NodesDied { dead, missing, .. } => {
            assert_eq!(dead, vec![arm1]);
            assert_eq!(missing, vec![arm1]);
        }
        other => panic!("{other:?}"),
    }
    assert!(
        started.elapsed() < Duration::from_secs(2),
        "took {:?}",
        started.elapsed()
    );
    drop(link);
    remove_run_leftovers(&run).unwrap();
    assert!(run_leftovers(&run).unwrap().is_empty());
}
