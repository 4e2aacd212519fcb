//! `launch centralized` enforces its second-order check: on a stationary point whose
//! Hessian is not positive definite (`tests/data/upright-saddle.toml`, where the paper's
//! gradient method stops at once) it reports `not_positive_definite`, not `converged`, and
//! exits 3, below the eigenvalue limit (20 decisions) and above it (1400, Cholesky).

mod util;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use util::{bin, result, Fixture};

fn saddle(fx: &mut Fixture, intervals: usize, interval: f64, substeps: usize) -> String {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("data/upright-saddle.toml"),
    )
    .expect("tests/data/upright-saddle.toml");
    let horizon = "intervals = 10\ninterval = 0.1\nsubsteps = 20\n";
    assert!(text.contains(horizon));
    let text = text.replacen(
        horizon,
        &format!("intervals = {intervals}\ninterval = {interval}\nsubsteps = {substeps}\n"),
        1,
    );
    let path = fx
        .temp_dir("saddle")
        .join(format!("saddle-{intervals}.toml"));
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_owned()
}

fn centralized_on(fx: &mut Fixture, file: &str, decisions: usize) {
    let out = fx.temp_dir("saddle-out");
    let mut c = Command::new(bin("launch"));
    c.args(["centralized", file, "--gradient-step", "1e-3", "--out"])
        .arg(&out);
    let i = fx.spawn("launch", c);
    let status = fx.proc(i).wait_timeout(Duration::from_secs(120));
    let output = fx.proc(i).output();
    assert_eq!(
        status.and_then(|s| s.code()),
        Some(3),
        "{decisions}:\n{output}"
    );
    assert!(
        output.contains("status          not_positive_definite after 0 iterations"),
        "{decisions}:\n{output}"
    );
    let r = result(&out);
    assert_eq!(r["status"], "not_positive_definite", "{decisions}");
    assert_eq!(r["converged"], false);
    assert_eq!(r["centralized"]["positive_definite"], false);
    assert_eq!(
        r["torques"][0].as_array().map(|a| 2 * a.len()),
        Some(decisions)
    );
}

#[test]
fn a_saddle_is_reported_not_positive_definite_and_exits_3() {
    let mut fx = Fixture::new();
    let small = saddle(&mut fx, 10, 0.1, 20);
    centralized_on(&mut fx, &small, 20);
    // Above the eigenvalue limit of 1280 decisions: the Cholesky check.
    let large = saddle(&mut fx, 700, 0.001, 2);
    centralized_on(&mut fx, &large, 1400);
}
