//! Runs of `dual-arm` with faults, as the reliability tests (`faults.rs`, `restarts.rs`,
//! `isolation.rs`) start and check them.

use std::path::Path;
use std::sync::OnceLock;
use std::time::Duration;

use protocol::RunId;

use super::{logged_run, result, Fixture};

/// The deadline of one run.
pub const LONG: Duration = Duration::from_secs(60);

/// `launch run dual-arm` with `ARMADA_FAULT=fault` (and `extra` environment); returns the
/// fixture index after it finished, with its exit code.
pub fn faulty_launch(
    fx: &mut Fixture,
    out: &Path,
    fault: &str,
    args: &[&str],
    extra: &[(&str, &str)],
) -> (usize, Option<i32>) {
    let i = start_faulty_launch(fx, out, fault, args, extra);
    let status = fx
        .proc(i)
        .wait_timeout(LONG)
        .unwrap_or_else(|| panic!("launch with {fault} did not finish within {LONG:?}"));
    (i, status.code())
}

/// [`faulty_launch`] without waiting: the fixture index of the running `launch`.
pub fn start_faulty_launch(
    fx: &mut Fixture,
    out: &Path,
    fault: &str,
    args: &[&str],
    extra: &[(&str, &str)],
) -> usize {
    let mut env = vec![("ARMADA_FAULT", fault)];
    env.extend_from_slice(extra);
    let mut all = vec!["dual-arm"];
    all.extend_from_slice(args);
    fx.launch_run("launch", &all, out, &env)
}

/// The run id that `launch` process `i` logged (and the fixture now tracks).
pub fn launched_run(fx: &mut Fixture, i: usize) -> RunId {
    let run = logged_run(&fx.proc(i).output()).expect("launch logs its run id");
    fx.track_run(&run);
    run
}

/// The launcher removed everything of its run, and nothing panicked.
pub fn assert_clean(fx: &mut Fixture, i: usize) {
    let run = launched_run(fx, i);
    let left = protocol::ipc::run_leftovers(&run).expect("list leftovers");
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    let out = fx.proc(i).output();
    assert!(!out.contains("panicked at"), "a process panicked:\n{out}");
}

/// The first line of process `i` with `needle`; panics without one.
pub fn error_line(fx: &mut Fixture, i: usize, needle: &str) -> String {
    fx.proc(i)
        .line(needle)
        .unwrap_or_else(|| panic!("no line with {needle:?}"))
}

/// The first line of process `i` with `prefix` contains every one of `needles`; the line.
pub fn assert_line(fx: &mut Fixture, i: usize, prefix: &str, needles: &[&str]) -> String {
    let line = error_line(fx, i, prefix);
    let missing: Vec<&&str> = needles.iter().filter(|n| !line.contains(**n)).collect();
    assert!(missing.is_empty(), "{missing:?} missing from: {line}");
    line
}

/// J of the run that wrote `dir/result.json`.
pub fn cost(dir: &Path) -> f64 {
    result(dir)["cost"].as_f64().expect("cost")
}

/// J of the undisturbed run (in-process: same loop, same numbers), computed once per
/// test binary.
pub fn reference_cost() -> f64 {
    static J: OnceLock<f64> = OnceLock::new();
    *J.get_or_init(|| {
        let mut fx = Fixture::new();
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
    })
}

/// `|a - b|` relative to `max(|b|, 1)`.
pub fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1.0)
}

/// Asserts that the run that wrote `out` reached the undisturbed J (relative 1e-12).
pub fn assert_undisturbed_cost(out: &Path, what: &str) {
    let (j, reference) = (cost(out), reference_cost());
    let gap = relative(j, reference);
    eprintln!("{what}: J {j} vs undisturbed {reference}, relative {gap:e}");
    assert!(gap <= 1e-12, "{what}: J {j} vs undisturbed {reference}");
}

/// Starts a whole run by hand, held mid-way (the object hangs at round 3); the fixture
/// indices of the coordinator and of `arm-1`, `arm-2` and `object`.
pub fn start_a_run_held_mid_way(fx: &mut Fixture, run: &RunId) -> (usize, [usize; 3]) {
    let out = fx.temp_dir("held-run");
    let c = fx.coordinator(run, &["dual-arm"], &out);
    let hang = [("ARMADA_FAULT", "object=hang-at-round:3")];
    let nodes = ["arm-1", "arm-2", "object"].map(|n| fx.node_with(run, n, &hang));
    assert!(
        fx.proc(nodes[2])
            .wait_for_line("fault injection: hanging", Duration::from_secs(30)),
        "the run is mid-way"
    );
    (c, nodes)
}

/// Starts a whole run by hand, held mid-way, and SIGKILLs every process of it.
pub fn kill_a_run_mid_way(fx: &mut Fixture, run: &RunId) {
    let (c, nodes) = start_a_run_held_mid_way(fx, run);
    for i in [c, nodes[0], nodes[1], nodes[2]] {
        fx.proc(i).kill();
    }
}
