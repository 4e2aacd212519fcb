//! Real iceoryx2 tests: every run has a fresh run id (its own iceoryx2 prefix), every wait a
//! deadline, and every test removes what its run created.

use std::thread;
use std::time::{Duration, Instant};

use protocol::ipc::{
    remove_run_leftovers, run_leftovers, CoordinatorLink, CoordinatorOptions, NodeEvent, NodeLink,
    NodeOptions, NodeSpec, RoundOutcome,
};
use protocol::{
    Answer, ControlToNode, LinkError, PredictionKind, ProtocolError, RoundRule, RunId, Shape,
    SolveStatus, SolveSummary, SubsystemId, ToNode,
};

const WAIT: Duration = Duration::from_secs(10);
const SAMPLES: u32 = 801;

fn arm(i: u32) -> SubsystemId {
    SubsystemId::arm(i).unwrap()
}

/// Removes the run's files when the test ends, even on failure (links must be dropped first).
struct RunGuard(RunId);

impl Drop for RunGuard {
    fn drop(&mut self) {
        if let Err(e) = remove_run_leftovers(&self.0) {
            eprintln!("cleanup of run {}: {e}", self.0);
        }
    }
}

fn spec(subsystem: SubsystemId) -> NodeSpec {
    match subsystem {
        SubsystemId::Object => NodeSpec {
            subsystem,
            prediction: Shape::new(3, SAMPLES),
            response: Shape::new(65, SAMPLES),
        },
        SubsystemId::Arm(_) => NodeSpec {
            subsystem,
            prediction: Shape::new(2, SAMPLES),
            response: Shape::new(4, SAMPLES),
        },
    }
}

/// A node that answers every prediction with `round + first value` everywhere, until Shutdown.
fn node_main(run: RunId, subsystem: SubsystemId) -> Result<u64, ProtocolError> {
    let spec = spec(subsystem);
    let capacity = spec.response.payload_len().unwrap();
    let mut link = NodeLink::open(&run, subsystem, capacity, &NodeOptions::default())?;
    let mut answered = 0u64;
    let mut next_round = 0u64;
    let mut out = vec![0.0; capacity];
    loop {
        let event = link
            .wait(Instant::now() + WAIT)?
            .expect("node waited 10 s for the coordinator");
        match event {
            NodeEvent::Control(ControlToNode::Setup(setup)) => {
                assert_eq!(setup.subsystem, subsystem);
                assert_eq!(setup.scenario_toml, "samples = 801\n");
                link.send_ready(Duration::from_micros(1234))?;
            }
            NodeEvent::Control(ControlToNode::Shutdown(_)) => return Ok(answered),
            NodeEvent::Prediction(p) => {
                let (round, first) =
                    match link.decode(&p, RoundRule::AtLeast(next_round), spec.prediction)? {
                        ToNode::Predict(p)
                        | ToNode::Tangent(p)
                        | ToNode::Adjoint(p)
                        | ToNode::Simulate(p)
                        | ToNode::Step(p)
                        | ToNode::Commit(p) => (p.round, p.data[0]),
                        ToNode::Shutdown { .. } => return Ok(answered),
                    };
                drop(p);
                out.fill(round as f64 + first);
                let summary = SolveSummary {
                    local_cost: round as f64,
                    iterations: 7,
                    status: SolveStatus::Converged,
                    gradient_norm: 1e-9,
                    solve_seconds: 1e-3,
                    cpu_seconds: 5e-4,
                    min_curvature: None,
                };
                link.send_response(Answer {
                    round,
                    shape: spec.response,
                    summary,
                    data: &out,
                })?;
                answered += 1;
                next_round = round + 1;
            }
            other => panic!("unexpected node event {other:?}"),
        }
    }
}

fn coordinator_session(run: &RunId, subsystems: &[SubsystemId], rounds: u64) {
    let specs: Vec<NodeSpec> = subsystems.iter().map(|s| spec(*s)).collect();
    let link = CoordinatorLink::create(run, &specs, &CoordinatorOptions::default()).unwrap();
    let registered = link.wait_registrations(Instant::now() + WAIT).unwrap();
    assert_eq!(registered.len(), subsystems.len());
    for s in subsystems {
        link.send_setup(*s, "samples = 801\n", b"opaque").unwrap();
    }
    // Every node answers its Setup with Ready (this run's nonce, its own channel).
    let ready = link
        .wait_ready_of(subsystems, Instant::now() + WAIT)
        .unwrap();
    for (r, s) in ready.iter().zip(subsystems) {
        assert_eq!((r.subsystem, r.setup_micros), (*s, 1234));
    }
    for round in 1..=rounds {
        for spec in &specs {
            let data = vec![spec.subsystem.code() as f64; spec.prediction.payload_len().unwrap()];
            link.send_request(PredictionKind::Predict, spec.subsystem, round, &data)
                .unwrap();
        }
        match link.wait_responses(round, Instant::now() + WAIT).unwrap() {
            RoundOutcome::Complete(responses) => {
                assert_eq!(responses.len(), specs.len());
                for (r, spec) in responses.iter().zip(&specs) {
                    assert_eq!(r.subsystem(), spec.subsystem);
                    let decoded = r
                        .response(&link.expected_response(spec.subsystem, round).unwrap())
                        .unwrap();
                    assert_eq!(decoded.data.len(), spec.response.payload_len().unwrap());
                    let want = round as f64 + spec.subsystem.code() as f64;
                    assert!(decoded.data.iter().all(|v| *v == want));
                    assert_eq!(decoded.summary.local_cost, round as f64);
                    assert_eq!(decoded.summary.status, SolveStatus::Converged);
                }
            }
            other => panic!("round {round}: {other:?}"),
        }
    }
    link.send_shutdown(rounds, "test done").unwrap();
}

fn spawn_node(run: &RunId, s: SubsystemId) -> thread::JoinHandle<Result<u64, ProtocolError>> {
    let run = run.clone();
    thread::spawn(move || node_main(run, s))
}

#[test]
fn three_rounds_coordinator_first() {
    let run = RunId::fresh();
    let _guard = RunGuard(run.clone());
    let subsystems = [arm(1), SubsystemId::Object];
    let coordinator = {
        let run = run.clone();
        thread::spawn(move || coordinator_session(&run, &subsystems, 3))
    };
    thread::sleep(Duration::from_millis(100));
    let nodes: Vec<_> = subsystems.iter().map(|s| spawn_node(&run, *s)).collect();
    coordinator.join().unwrap();
    for n in nodes {
        assert_eq!(n.join().unwrap().unwrap(), 3);
    }
}

#[test]
fn three_rounds_nodes_first() {
    let run = RunId::fresh();
    let _guard = RunGuard(run.clone());
    let subsystems = [arm(1), arm(2)];
    let nodes: Vec<_> = subsystems.iter().map(|s| spawn_node(&run, *s)).collect();
    // Nodes retry opening every 50 ms; give them time to find nothing first.
    thread::sleep(Duration::from_millis(300));
    coordinator_session(&run, &subsystems, 3);
    for n in nodes {
        assert_eq!(n.join().unwrap().unwrap(), 3);
    }
}

#[test]
fn node_open_times_out_without_coordinator() {
    let run = RunId::fresh();
    let _guard = RunGuard(run.clone());
    let options = NodeOptions {
        open_timeout: Duration::from_millis(300),
        ..NodeOptions::default()
    };
    let started = Instant::now();
    let err = NodeLink::open(&run, arm(1), 16, &options).unwrap_err();
    assert!(
        matches!(err, ProtocolError::Link(LinkError::OpenTimeout { .. })),
        "{err}"
    );
    assert!(started.elapsed() < Duration::from_secs(3));
}

#[test]
fn round_times_out_and_names_the_missing() {
    let run = RunId::fresh();
    let _guard = RunGuard(run.clone());
    let specs = [spec(arm(1))];
    let link = CoordinatorLink::create(&run, &specs, &CoordinatorOptions::default()).unwrap();
    let started = Instant::now();
    match link
        .wait_responses(1, Instant::now() + Duration::from_millis(300))
        .unwrap()
    {
        RoundOutcome::TimedOut { received, missing } => {
            assert!(received.is_empty());
            assert_eq!(missing, vec![arm(1)]);
        }
        other => panic!("{other:?}"),
    }
    assert!(started.elapsed() >= Duration::from_millis(300));
    let err = link
        .wait_registrations(Instant::now() + Duration::from_millis(100))
        .unwrap_err();
    assert_eq!(
        err,
        ProtocolError::Link(LinkError::RegistrationTimeout {
            missing: vec![arm(1)]
        })
    );
}

#[test]
fn runs_with_different_ids_do_not_see_each_other() {
    let run_a = RunId::fresh();
    let run_b = RunId::fresh();
    let _guard_a = RunGuard(run_a.clone());
    let _guard_b = RunGuard(run_b.clone());
    let specs = [spec(arm(1))];
    // Same subsystem names in both runs: creation must not collide.
    let a = CoordinatorLink::create(&run_a, &specs, &CoordinatorOptions::default()).unwrap();
    let b = CoordinatorLink::create(&run_b, &specs, &CoordinatorOptions::default()).unwrap();
    let node = NodeLink::open(&run_a, arm(1), 16, &NodeOptions::default()).unwrap();
    a.wait_registrations(Instant::now() + WAIT).unwrap();
    let err = b
        .wait_registrations(Instant::now() + Duration::from_millis(300))
        .unwrap_err();
    assert_eq!(
        err,
        ProtocolError::Link(LinkError::RegistrationTimeout {
            missing: vec![arm(1)]
        })
    );
    drop(node);
}

#[test]
fn nothing_of_the_run_remains_after_cleanup() {
    let run = RunId::fresh();
    let guard = RunGuard(run.clone());
    {
        let node = spawn_node(&run, arm(1));
        coordinator_session(&run, &[arm(1)], 1);
        node.join().unwrap().unwrap();
    }
    let before = run_leftovers(&run).unwrap();
    eprintln!("left by a clean exit: {before:?}");
    let removed = remove_run_leftovers(&run).unwrap();
    assert_eq!(removed.len(), before.len());
    assert_eq!(
        run_leftovers(&run).unwrap(),
        Vec::<std::path::PathBuf>::new()
    );
    drop(guard);
}

#[test]
fn cleanup_refuses_while_the_run_is_alive() {
    let run = RunId::fresh();
    let _guard = RunGuard(run.clone());
    let link =
        CoordinatorLink::create(&run, &[spec(arm(1))], &CoordinatorOptions::default()).unwrap();
    let err = remove_run_leftovers(&run).unwrap_err();
    assert!(
        matches!(err, LinkError::RunStillAlive { alive: 1, .. }),
        "{err}"
    );
    drop(link);
}

/// CPU time (user + system) of the calling thread, from /proc (Linux).
fn thread_cpu() -> Duration {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap()
        .split_whitespace()
        .collect();
    // Fields after the command: state is [0]; utime is [11], stime is [12], in clock ticks.
    let ticks: u64 = fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap();
    Duration::from_millis(ticks * 10) // USER_HZ = 100 on Linux
}

/// A fresh run with one arm's services (the guard removes its files; bind it before the
/// link so that the link is dropped first).
fn one_arm_run() -> (RunId, RunGuard, NodeSpec, CoordinatorLink) {
    let run = RunId::fresh();
    let guard = RunGuard(run.clone());
    let s = spec(arm(1));
    let link = CoordinatorLink::create(&run, &[s], &CoordinatorOptions::default()).unwrap();
    (run, guard, s, link)
}

#[test]
fn stale_responses_are_dropped_and_waiting_does_not_spin() {
    let (run, _guard, s, link) = one_arm_run();
    let mut node = NodeLink::open(
        &run,
        arm(1),
        s.response.payload_len().unwrap(),
        &NodeOptions::default(),
    )
    .unwrap();
    link.wait_registrations(Instant::now() + WAIT).unwrap();
    link.send_setup(arm(1), "", &[]).unwrap();
    match node.wait(Instant::now() + WAIT).unwrap() {
        Some(NodeEvent::Control(ControlToNode::Setup(_))) => {}
        other => panic!("{other:?}"),
    }
    assert_eq!(node.nonce(), Some(link.nonce()));
    let summary = SolveSummary {
        local_cost: 0.0,
        iterations: 0,
        status: SolveStatus::Stalled,
        gradient_norm: 0.0,
        solve_seconds: 0.0,
        cpu_seconds: 0.0,
        min_curvature: None,
    };
    let data = vec![0.0; s.response.payload_len().unwrap()];
    let stale = Answer {
        round: 0,
        shape: s.response,
        summary,
        data: &data,
    };
    node.send_response(stale).unwrap(); // stale for round 1

    let cpu = thread_cpu();
    let started = Instant::now();
    match link
        .wait_responses(1, Instant::now() + Duration::from_secs(1))
        .unwrap()
    {
        RoundOutcome::TimedOut { received, missing } => {
            assert!(received.is_empty());
            assert_eq!(missing, vec![arm(1)]);
        }
        other => panic!("{other:?}"),
    }
    let used = thread_cpu() - cpu;
    assert!(started.elapsed() >= Duration::from_secs(1));
    assert!(
        used < Duration::from_millis(150),
        "waiting 1 s used {used:?} of CPU"
    );

    // The node's wait with nothing to do does not spin either, and times out.
    let cpu = thread_cpu();
    assert!(node
        .wait(Instant::now() + Duration::from_millis(500))
        .unwrap()
        .is_none());
    assert!(thread_cpu() - cpu < Duration::from_millis(100));

    // A hot-path Shutdown reaches the node and decodes as such.
    link.send_shutdown(1, "bye").unwrap();
    let mut saw_hot_shutdown = false;
    while let Some(event) = node
        .wait(Instant::now() + Duration::from_millis(500))
        .unwrap()
    {
        if let NodeEvent::Prediction(p) = event {
            let decoded = node
                .decode(&p, RoundRule::AtLeast(0), s.prediction)
                .unwrap();
            assert!(matches!(decoded, ToNode::Shutdown { round: 1, .. }));
            saw_hot_shutdown = true;
        }
    }
    assert!(saw_hot_shutdown);
}

/// A node blocks on one listener, its predictions event, and `Setup` (sent on the
/// control channel) wakes it there: with a liveness period and a deadline far longer
/// than the test, the waiting node gets `Setup` at once, not at a tick or the deadline.
#[test]
fn setup_wakes_a_waiting_node_at_once() {
    let (run, _guard, s, link) = one_arm_run();
    let node_run = run.clone();
    let node = thread::spawn(move || {
        let options = NodeOptions {
            liveness_period: Duration::from_secs(60),
            ..NodeOptions::default()
        };
        let mut node = NodeLink::open(
            &node_run,
            arm(1),
            s.response.payload_len().unwrap(),
            &options,
        )
        .unwrap();
        let waited = Instant::now();
        let event = node.wait(Instant::now() + Duration::from_secs(30)).unwrap();
        (
            event.map(|e| matches!(e, NodeEvent::Control(ControlToNode::Setup(_)))),
            waited.elapsed(),
        )
    });
    link.wait_registrations(Instant::now() + WAIT).unwrap();
    // Let the node block in its wait first.
    thread::sleep(Duration::from_millis(200));
    let sent = Instant::now();
    link.send_setup(arm(1), "", &[]).unwrap();
    let (got_setup, waited) = node.join().unwrap();
    assert_eq!(got_setup, Some(true));
    assert!(
        sent.elapsed() < Duration::from_secs(5),
        "Setup reached the waiting node only after {:?} (it waited {waited:?})",
        sent.elapsed()
    );
}

/// Shared-memory objects of a run are owner-only, except iceoryx2's per-prefix
/// management segment (which iceoryx2 creates world-readable by design).
#[test]
fn shared_memory_of_a_run_is_owner_only() {
    use std::os::unix::fs::PermissionsExt;
    let run = RunId::fresh();
    let _guard = RunGuard(run.clone());
    let specs = [spec(arm(1)), spec(SubsystemId::Object)];
    let link = CoordinatorLink::create(&run, &specs, &CoordinatorOptions::default()).unwrap();
    let files = run_leftovers(&run).unwrap();
    let shm: Vec<_> = files.iter().filter(|p| p.starts_with("/dev/shm")).collect();
    assert!(
        !shm.is_empty(),
        "the run created no shared memory: {files:?}"
    );
    let mut checked = 0;
    for path in shm {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.contains("global_mgmt") {
            continue;
        }
        let mode = std::fs::metadata(path).unwrap().permissions().mode();
        assert_eq!(
            mode & 0o077,
            0,
            "{} is accessible to others: mode {:o}",
            path.display(),
            mode & 0o777
        );
        checked += 1;
    }
    assert!(
        checked > 0,
        "no shared-memory object besides the management segment: {files:?}"
    );
    drop(link);
}
