//! Ten runs on one machine at once (40 processes): every one converges to the same optimum,
//! each under its own run id (iceoryx2 prefix), with its own processes, and none leaves
//! shared memory behind. Cross-talk would show as a failed run, a different J, a foreign
//! pid in a run's `result.json` or leftovers.

mod util;

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use util::{alive, logged_run, result, Fixture};

const RUNS: usize = 10;

#[test]
fn ten_concurrent_runs_converge_without_cross_talk() {
    let mut fx = Fixture::new();
    let started = Instant::now();
    let launched: Vec<(usize, std::path::PathBuf)> = (0..RUNS)
        .map(|k| {
            let out = fx.temp_dir(&format!("concurrent-{k}"));
            (
                fx.launch_run(&format!("launch-{k}"), &["dual-arm"], &out, &[]),
                out,
            )
        })
        .collect();
    for (i, _) in &launched {
        let status = fx
            .proc(*i)
            .wait_timeout(Duration::from_secs(120))
            .expect("every run finishes within 120 s");
        assert_eq!(status.code(), Some(0), "run {i} converges");
    }
    eprintln!(
        "{RUNS} concurrent dual-arm runs took {:.2} s",
        started.elapsed().as_secs_f64()
    );

    let mut runs = BTreeSet::new();
    let mut pids = BTreeSet::new();
    let mut costs = Vec::new();
    for (i, out) in &launched {
        let run = logged_run(&fx.proc(*i).output()).expect("run id logged");
        fx.track_run(&run);
        assert!(runs.insert(run.clone()), "run id {run} used twice");
        let r = result(out);
        assert_eq!(r["converged"], true);
        costs.push(r["cost"].as_f64().expect("cost"));
        let procs = r["processes"].as_array().expect("processes");
        assert_eq!(procs.len(), 4, "coordinator and three nodes");
        for p in procs {
            let pid = p["pid"].as_u64().expect("pid") as u32;
            assert!(pids.insert(pid), "pid {pid} appears in two runs");
        }
        let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
        assert!(left.is_empty(), "run {run} left {left:?}");
    }
    let first = costs[0];
    for j in &costs {
        assert!(
            (j - first).abs() <= 1e-12 * first.abs(),
            "the same problem gives the same J in every run: {costs:?}"
        );
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    while pids.iter().any(|p| alive(*p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        pids.iter().all(|p| !alive(*p)),
        "a process outlived its run"
    );
}
