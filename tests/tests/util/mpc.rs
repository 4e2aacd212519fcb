//! What the closed-loop tests (`mpc.rs`, `mpc_processes.rs`) share: `launch mpc` with a
//! deadline, its `mpc.json`, and the check that a loop equals the centralised loop.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use serde_json::Value;

use super::{bin, Fixture};

/// `launch mpc <args> --out <out>`, at most `seconds`; returns (exit code, output).
pub fn mpc(fx: &mut Fixture, args: &[&str], out: &Path, seconds: u64) -> (Option<i32>, String) {
    let mut c = Command::new(bin("launch"));
    c.arg("mpc")
        .args(args)
        .arg("--out")
        .arg(out)
        .env_remove("RUST_LOG");
    let i = fx.spawn("launch mpc", c);
    let status = fx.proc(i).wait_timeout(Duration::from_secs(seconds));
    let output = fx.proc(i).output();
    assert!(
        status.is_some(),
        "launch mpc {args:?} did not finish within {seconds} s:\n{output}"
    );
    (status.and_then(|s| s.code()), output)
}

pub fn report(dir: &Path) -> Value {
    let path = dir.join("mpc.json");
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&text).expect("parse mpc.json")
}

pub fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Per step, per arm, the applied torques of a `steps` array.
pub fn applied(steps: &Value) -> Vec<Vec<[f64; 2]>> {
    steps
        .as_array()
        .expect("steps")
        .iter()
        .map(|s| {
            s["applied_torques"]
                .as_array()
                .expect("applied_torques")
                .iter()
                .map(|t| [f(&t[0]), f(&t[1])])
                .collect()
        })
        .collect()
}

pub fn largest_difference(a: &[Vec<[f64; 2]>], b: &[Vec<[f64; 2]>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| x.iter().zip(y))
        .flat_map(|(p, q)| [(p[0] - q[0]).abs(), (p[1] - q[1]).abs()])
        .fold(0.0, f64::max)
}

/// `launch mpc --transport <transport>` on the default `dual-arm-push` equals the
/// centralised loop beside it: every step converged, the applied torques within 1e-9 N m,
/// `J_cl` within 1e-9 relative; the plant's record, the summary, the CSV files and the
/// figures are there. Returns the fixture (still holding the run), `mpc.json` and the
/// output.
pub fn check_loops_agree(transport: &str) -> (Fixture, Value, String) {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc");
    let (code, output) = mpc(&mut fx, &["--transport", transport], &out, 300);
    assert_eq!(code, Some(0), "{output}");
    let r = report(&out);
    assert_eq!(r["scenario"], "dual-arm-push");
    assert_eq!(r["transport"], transport);
    let steps = r["steps"].as_array().expect("steps");
    assert_eq!(steps.len(), 20, "the scenario's [mpc] steps");
    for (k, s) in steps.iter().enumerate() {
        assert_eq!(s["k"], k);
        assert!((f(&s["t"]) - 0.1 * k as f64).abs() < 1e-12);
        assert_eq!(s["status"], "converged", "step {k}");
        assert!(f(&s["gap_to_centralized"]) < 1e-9, "step {k}: {s}");
        assert!(f(&s["step_cost"]) > 0.0);
        assert!(s["deadline_met"].is_boolean());
        assert!(s["iterations"].as_u64().unwrap() >= 1);
        assert!(s["rounds"].as_u64().unwrap() >= s["iterations"].as_u64().unwrap());
        assert!(f(&s["solve_seconds"]) > 0.0);
    }
    let hier = applied(&r["steps"]);
    let central = applied(&r["centralized_steps"]);
    let difference = largest_difference(&hier, &central);
    assert!(difference <= 1e-9, "applied torques differ by {difference}");
    assert_eq!(f(&r["max_applied_torque_difference"]), difference);
    let (j, jc) = (
        f(&r["closed_loop_cost"]),
        f(&r["centralized_closed_loop_cost"]),
    );
    assert!((j - jc).abs() <= 1e-9 * jc, "J_cl {j} vs {jc}");
    assert_eq!(r["unconverged_steps"].as_array().map(Vec::len), Some(0));
    // The push is sideways: the two arms' applied torques part after it (by up to about
    // 1.5 N m in an independent prototype), and agree before it.
    let apart = |k: usize| (hier[k][0][0] - hier[k][1][0]).abs();
    assert!(apart(0) < 1e-9, "before the push: {}", apart(0));
    assert!(
        (5..20).map(apart).fold(0.0, f64::max) > 0.1,
        "the arms answer the sideways push alike"
    );
    // The plant on its fine grid: 20 steps of 20 fine steps.
    let plant = &r["plant"];
    assert_eq!(plant["times"].as_array().map(Vec::len), Some(401));
    assert_eq!(
        plant["motor_torques"][1].as_array().map(Vec::len),
        Some(400)
    );
    let pushes = plant["push_forces"].as_array().expect("push_forces");
    assert_eq!(pushes.len(), 400);
    let pushed: Vec<usize> = (0..400).filter(|&j| f(&pushes[j][0]) != 0.0).collect();
    assert_eq!(
        pushed,
        (100..120).collect::<Vec<_>>(),
        "0.5 s for 0.1 s at h = 5 ms"
    );
    assert_eq!(r["processes"][0]["name"], "launch");
    for needle in [
        "scenario        dual-arm-push",
        "steps           20 of T = 0.1 s, 0 not converged",
        "pushes          (1, 0) N at 0.5 s for 0.1 s",
        "solve per step  warm steps: median ",
        "per warm step (at most ",
        "deadline misses ",
        "J_cl            hierarchical ",
        "max |dtau|      ",
    ] {
        assert!(output.contains(needle), "{needle:?} missing:\n{output}");
    }
    let csv = std::fs::read_to_string(out.join("mpc.csv")).expect("mpc.csv");
    assert_eq!(csv.lines().count(), 21, "a header and a row per step");
    assert!(csv.starts_with("k,t_s,iterations,rounds,solve_seconds,status,"));
    let trajectory = std::fs::read_to_string(out.join("closed_loop.csv")).expect("closed_loop.csv");
    assert_eq!(trajectory.lines().count(), 402);
    for file in [
        "angles.png",
        "torques.png",
        "load.png",
        "solve_times.png",
        "iterations.svg",
        "motion.png",
        "motion.html",
        "centralized_closed_loop.csv",
    ] {
        let len = std::fs::metadata(out.join(file))
            .map(|m| m.len())
            .unwrap_or(0);
        assert!(len > 1000, "{file}: {len} bytes");
    }
    (fx, r, output)
}

/// The miss path of `--realtime`: paced by 5 ms, shorter than any solve of the loop, every
/// step misses; the plant applies the guess until a plan arrives, then that plan's
/// interval `k - k_plan` (its last once used up), and counts every miss.
pub fn check_paced_misses(transport: &str) {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc-paced");
    let args = [
        "--transport",
        transport,
        "--realtime",
        "--pace-period",
        "0.005",
        "--steps",
        "40",
    ];
    let (code, output) = mpc(&mut fx, &args, &out, 300);
    assert_eq!(code, Some(0), "{output}");
    assert!(
        output.contains("deadline misses 40 of 40 (paced by 0.005 s"),
        "{output}"
    );
    let r = report(&out);
    assert_eq!(r["deadline_misses"], 40);
    assert_eq!(f(&r["realtime"]["period"]), 0.005);
    let plans = r["realtime"]["plans"].as_array().expect("plans");
    let intervals = 10;
    let applied = applied(&r["steps"]);
    let guess = applied[0].clone();
    for (k, s) in r["steps"].as_array().expect("steps").iter().enumerate() {
        assert_eq!(s["deadline_met"], false, "step {k}");
        let plan = &s["applied_plan"];
        if plan == "guess" {
            assert_eq!(applied[k], guess, "step {k}");
            continue;
        }
        let (made, interval) = (
            plan["plan"]["step"].as_u64().expect("step") as usize,
            plan["plan"]["interval"].as_u64().expect("interval") as usize,
        );
        assert!(made < k, "step {k} applied the plan of step {made}");
        assert_eq!(interval, (k - made).min(intervals - 1), "step {k}");
        let torques = &plans
            .iter()
            .find(|p| p["step"] == made)
            .expect("the applied plan is among the plans")["torques"];
        for (a, tau) in applied[k].iter().enumerate() {
            let first = 2 * intervals * a + 2 * interval;
            assert_eq!(
                *tau,
                [f(&torques[first]), f(&torques[first + 1])],
                "step {k}"
            );
        }
    }
    // The guess is the same at every step (constant over the intervals, docs/model.md
    // "Scenarios"), and a step the controller never planned has no solve.
    let unplanned = r["steps"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| !plans.iter().any(|p| p["step"] == s["k"]))
        .collect::<Vec<_>>();
    assert!(!unplanned.is_empty());
    assert!(unplanned.iter().all(|s| s["iterations"].is_null()));
}
