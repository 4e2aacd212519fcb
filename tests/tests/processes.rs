//! Runs as separate processes over iceoryx2: `launch run`, nodes and coordinator started
//! by hand in either order, a node killed mid-run, and a lone node's idle CPU.

mod util;

use std::time::{Duration, Instant};

use serde_json::Value;
use util::{alive, cpu_seconds, fresh_run, logged_run, result, Fixture};

const NODES: [&str; 3] = ["arm-1", "arm-2", "object"];
const LONG: Duration = Duration::from_secs(120);

fn launch(fx: &mut Fixture, name: &str, args: &[&str], out: &std::path::Path) -> usize {
    fx.launch_run(name, args, out, &[])
}

fn torques(v: &Value) -> Vec<f64> {
    v["torques"]
        .as_array()
        .expect("torques")
        .iter()
        .flat_map(|arm| arm.as_array().expect("arm").iter())
        .flat_map(|pair| {
            pair.as_array()
                .expect("pair")
                .iter()
                .map(|x| x.as_f64().expect("number"))
        })
        .collect()
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1.0)
}

/// Checks a finished run's processes: the coordinator and one node per subsystem, each its
/// own process, all gone now.
fn check_processes(r: &Value, expected_nodes: &[(&str, Option<u32>)]) {
    let procs = r["processes"].as_array().expect("processes");
    let names: Vec<&str> = procs
        .iter()
        .map(|p| p["name"].as_str().expect("name"))
        .collect();
    let mut want = vec!["coordinator"];
    want.extend(expected_nodes.iter().map(|(n, _)| *n));
    assert_eq!(names, want, "process names");
    let pids: Vec<u32> = procs
        .iter()
        .map(|p| p["pid"].as_u64().expect("pid") as u32)
        .collect();
    for (i, a) in pids.iter().enumerate() {
        assert!(
            pids[..i].iter().all(|b| b != a),
            "pids are distinct: {pids:?}"
        );
        assert_ne!(*a, std::process::id());
    }
    for ((_, pid), got) in expected_nodes.iter().zip(&pids[1..]) {
        if let Some(pid) = pid {
            assert_eq!(
                pid, got,
                "a node's pid in result.json is the process we started"
            );
        }
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    while pids.iter().any(|p| alive(*p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        pids.iter().all(|p| !alive(*p)),
        "no process of the run is left: {pids:?}"
    );
}

#[test]
fn launch_runs_dual_arm_as_processes_and_agrees_with_in_process() {
    let mut fx = Fixture::new();
    let (a, b) = (fx.temp_dir("ipc"), fx.temp_dir("inproc"));
    let ipc = launch(&mut fx, "launch-ipc", &["dual-arm"], &a);
    let status = fx.proc(ipc).wait_timeout(LONG).expect("launch finishes");
    assert_eq!(status.code(), Some(0), "launch (iceoryx2) converges");
    let inproc = launch(
        &mut fx,
        "launch-in-process",
        &["dual-arm", "--transport", "in-process"],
        &b,
    );
    let status = fx.proc(inproc).wait_timeout(LONG).expect("launch finishes");
    assert_eq!(status.code(), Some(0), "launch (in-process) converges");

    let (r, q) = (result(&a), result(&b));
    assert_eq!(r["converged"], Value::Bool(true));
    check_processes(&r, &NODES.map(|n| (n, None)));
    let (j, k) = (r["cost"].as_f64().unwrap(), q["cost"].as_f64().unwrap());
    assert!(
        relative(j, k) <= 1e-9,
        "J over iceoryx2 {j} vs in-process {k}"
    );
    assert!(r["centralized_cost"].as_f64().is_some());
    assert_eq!(r["iterations"], q["iterations"]);
    let (t, u) = (torques(&r), torques(&q));
    assert_eq!(t.len(), u.len());
    let worst = t
        .iter()
        .zip(&u)
        .map(|(x, y)| relative(*x, *y))
        .fold(0.0, f64::max);
    assert!(worst <= 1e-9, "torques differ by {worst:e} (relative)");
    for key in ["method", "history", "wall_seconds", "centralized_cost"] {
        assert!(!r[key].is_null(), "result.json has {key}");
    }

    // launch removed the run's shared memory.
    let run = logged_run(&fx.proc(ipc).output()).expect("launch logs its run id");
    let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn two_concurrent_runs_both_finish() {
    let mut fx = Fixture::new();
    let (a, b) = (fx.temp_dir("first"), fx.temp_dir("second"));
    let first = launch(&mut fx, "launch-1", &["dual-arm"], &a);
    let second = launch(&mut fx, "launch-2", &["dual-arm"], &b);
    for i in [first, second] {
        let status = fx.proc(i).wait_timeout(LONG).expect("launch finishes");
        assert_eq!(status.code(), Some(0), "run {i} converges");
    }
    let (r, q) = (result(&a), result(&b));
    let (j, k) = (r["cost"].as_f64().unwrap(), q["cost"].as_f64().unwrap());
    assert!(
        relative(j, k) <= 1e-12,
        "the same problem gives the same J: {j} vs {k}"
    );
    let runs = [
        logged_run(&fx.proc(first).output()),
        logged_run(&fx.proc(second).output()),
    ];
    assert!(
        runs[0].is_some() && runs[0] != runs[1],
        "two distinct run ids: {runs:?}"
    );
    check_processes(&r, &NODES.map(|n| (n, None)));
    check_processes(&q, &NODES.map(|n| (n, None)));
}

/// Starts the nodes and the coordinator of one run by hand, in the given order.
fn by_hand(nodes_first: bool) {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let out = fx.temp_dir("hand");
    let mut nodes = Vec::new();
    let coordinator = if nodes_first {
        nodes.extend(NODES.map(|n| fx.node(&run, n)));
        std::thread::sleep(Duration::from_millis(500));
        fx.coordinator(&run, &[], &out)
    } else {
        let c = fx.coordinator(&run, &[], &out);
        std::thread::sleep(Duration::from_millis(500));
        nodes.extend(NODES.map(|n| fx.node(&run, n)));
        c
    };
    let status = fx
        .proc(coordinator)
        .wait_timeout(LONG)
        .expect("coordinator finishes");
    assert_eq!(status.code(), Some(0), "coordinator converges");
    for &n in &nodes {
        let s = fx
            .proc(n)
            .wait_timeout(Duration::from_secs(10))
            .expect("node exits after Shutdown");
        assert!(s.success(), "node exits cleanly");
    }
    let pids: Vec<(&str, Option<u32>)> = NODES
        .iter()
        .zip(&nodes)
        .map(|(n, &i)| (*n, Some(fx.proc(i).pid())))
        .collect();
    let r = result(&out);
    assert_eq!(r["converged"], Value::Bool(true));
    check_processes(&r, &pids);
    let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn nodes_started_before_the_coordinator() {
    by_hand(true);
}

#[test]
fn nodes_started_after_the_coordinator() {
    by_hand(false);
}

#[test]
fn a_killed_node_fails_the_coordinator_quickly() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let out = fx.temp_dir("kill");
    // Relaxation takes more rounds than Anderson: time to kill a node mid-run.
    let coordinator = fx.coordinator(&run, &["dual-arm", "--method", "relaxation"], &out);
    let nodes: Vec<usize> = NODES.iter().map(|n| fx.node(&run, n)).collect();
    assert!(
        fx.proc(coordinator)
            .wait_for_line("coordination iteration", Duration::from_secs(60)),
        "the coordinator logs a first iteration"
    );
    fx.proc(nodes[0]).kill();
    let killed = Instant::now();
    let status = fx
        .proc(coordinator)
        .wait_timeout(Duration::from_secs(10))
        .expect("coordinator stops");
    let took = killed.elapsed();
    assert_eq!(status.code(), Some(1), "the coordinator fails");
    assert!(
        took < Duration::from_secs(5),
        "it noticed within a few seconds ({took:?})"
    );
    let out_text = fx.proc(coordinator).output();
    let error = out_text
        .lines()
        .find(|l| l.contains("coordinator: error:"))
        .expect("an error line");
    assert!(
        error.contains("arm-1"),
        "the error names the dead subsystem: {error}"
    );
    for &n in &nodes[1..] {
        let s = fx
            .proc(n)
            .wait_timeout(Duration::from_secs(10))
            .expect("the other nodes exit");
        assert!(s.success(), "the other nodes were shut down cleanly");
    }
    for &i in &[coordinator, nodes[1], nodes[2]] {
        assert!(!fx.proc(i).running());
    }
    let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn a_lone_node_waits_without_burning_cpu() {
    let mut fx = Fixture::new();
    let run = fresh_run();
    fx.track_run(&run);
    let node = fx.node(&run, "arm-1");
    std::thread::sleep(Duration::from_millis(300));
    let pid = fx.proc(node).pid();
    assert!(
        fx.proc(node).running(),
        "the node waits for its coordinator"
    );
    let (c0, t0) = (cpu_seconds(pid), Instant::now());
    std::thread::sleep(Duration::from_secs(3));
    let (c1, wall) = (cpu_seconds(pid), t0.elapsed().as_secs_f64());
    assert!(fx.proc(node).running(), "still waiting");
    let share = (c1 - c0) / wall;
    assert!(
        share < 0.10,
        "a waiting node uses {:.1}% of a core",
        100.0 * share
    );
    eprintln!(
        "lone node CPU: {:.2}% of a core over {wall:.1} s",
        100.0 * share
    );
}

/// The default method lands on the centralised optimum of `ring-4` as 6 processes
/// (the coordination issue's agreement target: relative J gap <= 1e-8, torques <= 1e-6).
#[test]
fn launch_ring_4_as_processes_lands_on_the_centralised_optimum() {
    let mut fx = Fixture::new();
    let dir = fx.temp_dir("ring4");
    let p = launch(&mut fx, "launch-ring-4", &["ring-4"], &dir);
    let status = fx.proc(p).wait_timeout(LONG).expect("launch finishes");
    assert_eq!(
        status.code(),
        Some(0),
        "launch ring-4 converges:\n{}",
        fx.proc(p).output()
    );
    let r = result(&dir);
    assert_eq!(r["method"], "newton-krylov");
    assert_eq!(
        r["processes"].as_array().map(|a| a.len()),
        Some(6),
        "coordinator + 4 arms + object"
    );
    let gap = r["relative_gap"].as_f64().unwrap().abs();
    let dtau = r["max_torque_difference"].as_f64().unwrap();
    assert!(gap <= 1e-8, "relative J gap {gap:e}");
    assert!(
        dtau <= 1e-6,
        "torques differ from the centralised ones by {dtau:e} N m"
    );
}

/// `gradient` sends adjoint rounds (`P^T e`) as well as tangent and solve rounds: over
/// iceoryx2 the same iterations as in-process, to rounding.
#[test]
fn gradient_method_over_iceoryx2_matches_in_process() {
    let mut fx = Fixture::new();
    let (a, b) = (fx.temp_dir("grad-ipc"), fx.temp_dir("grad-inproc"));
    let args = ["dual-arm", "--method", "gradient", "--max-iterations", "4"];
    let ipc = launch(&mut fx, "launch-grad-ipc", &args, &a);
    let status = fx.proc(ipc).wait_timeout(LONG).expect("launch finishes");
    // Four iterations of steepest descent do not converge: exit code 3, a result.
    assert_eq!(status.code(), Some(3), "gradient stops at its budget");
    let mut local: Vec<&str> = args.to_vec();
    local.extend(["--transport", "in-process"]);
    let inproc = launch(&mut fx, "launch-grad-in-process", &local, &b);
    let status = fx.proc(inproc).wait_timeout(LONG).expect("launch finishes");
    assert_eq!(status.code(), Some(3));
    let (r, q) = (result(&a), result(&b));
    assert_eq!(r["status"], "max_iterations");
    assert_eq!(r["rounds"], q["rounds"]);
    check_processes(&r, &NODES.map(|n| (n, None)));
    let (h, g) = (
        r["history"].as_array().unwrap(),
        q["history"].as_array().unwrap(),
    );
    assert_eq!(h.len(), 4);
    for (x, y) in h.iter().zip(g) {
        let (s, t) = (x["nsse_z"].as_f64().unwrap(), y["nsse_z"].as_f64().unwrap());
        assert!(
            relative(s, t) <= 1e-9,
            "NSSE_z {s} over iceoryx2 vs {t} in-process"
        );
    }
}
