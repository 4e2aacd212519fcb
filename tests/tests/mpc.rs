//! `launch mpc`, the closed loop of docs/model.md "Receding horizon", with the real
//! binary: the hierarchical loop equals the centralised loop beside it (every step
//! converged, the applied torques within 1e-9 N m), the real-time iteration runs and
//! reports its difference, and bad settings are refused before any work, naming the
//! setting or the scenario field. Every process has a deadline.

mod util;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use serde_json::Value;
use util::{bin, Fixture};

/// `launch mpc <args> --out <out>`, at most `seconds`; returns (exit code, output).
fn mpc(fx: &mut Fixture, args: &[&str], out: &Path, seconds: u64) -> (Option<i32>, String) {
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

fn report(dir: &Path) -> Value {
    let path = dir.join("mpc.json");
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&text).expect("parse mpc.json")
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Per step, per arm, the applied torques of a `steps` array.
fn applied(steps: &Value) -> Vec<Vec<[f64; 2]>> {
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

fn largest_difference(a: &[Vec<[f64; 2]>], b: &[Vec<[f64; 2]>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| x.iter().zip(y))
        .flat_map(|(p, q)| [(p[0] - q[0]).abs(), (p[1] - q[1]).abs()])
        .fold(0.0, f64::max)
}

#[test]
fn the_in_process_loop_equals_the_centralised_loop() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc");
    let (code, output) = mpc(&mut fx, &["--transport", "in-process"], &out, 300);
    assert_eq!(code, Some(0), "{output}");
    let r = report(&out);
    assert_eq!(r["scenario"], "dual-arm-push");
    assert_eq!(r["transport"], "in-process");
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
}

#[test]
fn the_real_time_iteration_runs_and_reports_its_difference() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc-rti");
    let args = ["--iterations-per-step", "1", "--steps", "10"];
    let (code, output) = mpc(&mut fx, &args, &out, 300);
    assert_eq!(code, Some(0), "{output}");
    let r = report(&out);
    assert_eq!(r["iterations_per_step"], 1);
    let steps = r["steps"].as_array().expect("steps");
    assert_eq!(steps.len(), 10);
    for s in steps {
        assert_eq!(s["iterations"], 1, "{s}");
        assert!(
            s["status"] == "max_iterations" || s["status"] == "converged",
            "{s}"
        );
    }
    // The centralised loop beside it is converged: its steps solve to the tolerance.
    for s in r["centralized_steps"]
        .as_array()
        .expect("centralized_steps")
    {
        assert_eq!(s["status"], "converged", "{s}");
    }
    let difference = f(&r["max_applied_torque_difference"]);
    let gap = f(&r["closed_loop_cost_gap"]);
    assert!(difference.is_finite() && difference > 1e-9, "{difference}");
    assert!(gap.is_finite() && gap > 0.0, "{gap}");
    assert_eq!(
        difference,
        largest_difference(&applied(&r["steps"]), &applied(&r["centralized_steps"]))
    );
    assert!(
        output.contains("real-time iteration: 1 per step"),
        "{output}"
    );
    assert!(
        output.contains(&format!("(relative gap {gap:.3e})")),
        "{output}"
    );
    assert!(
        output.contains(&format!("max |dtau|      {difference:.3e} N m")),
        "{output}"
    );
}

/// A loop that ends before the push draws no push (a rectangle past the plotted time
/// had a negative width, which the rasteriser warned about on every figure).
#[test]
fn a_loop_shorter_than_its_push_draws_its_figures_cleanly() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc-short");
    let args = ["--iterations-per-step", "1", "--steps", "2"];
    let (code, output) = mpc(&mut fx, &args, &out, 300);
    assert_eq!(code, Some(0), "{output}");
    assert!(!output.contains("has an invalid"), "{output}");
    assert!(out.join("torques.png").is_file(), "{output}");
}

/// A scenario file: `dual-arm-push` as `launch scenario` prints it, `edit` applied.
fn scenario_file(fx: &mut Fixture, name: &str, edit: impl Fn(String) -> String) -> String {
    let text = Command::new(bin("launch"))
        .args(["scenario", "dual-arm-push"])
        .output()
        .expect("launch scenario");
    let text = String::from_utf8(text.stdout).expect("utf-8");
    let edited = edit(text.clone());
    assert_ne!(edited, text, "{name}: the edit changed nothing");
    let path = fx.temp_dir("mpc-bad").join(format!("{name}.toml"));
    std::fs::write(&path, edited).expect("write scenario");
    path.to_str().expect("utf-8 path").to_owned()
}

#[test]
fn bad_settings_are_refused_before_any_work() {
    let mut fx = Fixture::new();
    let zero_steps = scenario_file(&mut fx, "zero-steps", |t| {
        t.replacen("[mpc]\nsteps = 20", "[mpc]\nsteps = 0", 1)
    });
    let light = scenario_file(&mut fx, "light", |t| {
        t.replacen("object_mass = 0.25", "object_mass = -0.25", 1)
    });
    let short = scenario_file(&mut fx, "short-push", |t| {
        t.replacen("duration = 0.1", "duration = 0.001", 1)
    });
    let noisy = scenario_file(&mut fx, "noisy", |t| {
        t.replacen("object_velocity = 0.0", "object_velocity = -1.0", 1)
    });
    let cases: [(&[&str], &str); 9] = [
        (&["--steps", "0"], "--steps: must be between 1 and 100000"),
        (
            &["--steps", "100001"],
            "--steps: must be between 1 and 100000",
        ),
        (
            &["--steps", "60000"],
            "--steps: 60000 steps of 20 fine steps exceed",
        ),
        (
            &["--iterations-per-step", "0"],
            "--iterations-per-step: must be at least 1",
        ),
        (&[&zero_steps], "mpc.steps"),
        (&[&light], "plant.object_mass"),
        (&[&short], "plant.push[0].duration"),
        (&[&noisy], "plant.noise.object_velocity"),
        (
            &["--realtime", "--pace-period", "0"],
            "--pace-period must be a positive number of seconds, got 0",
        ),
    ];
    let mut outputs = Vec::new();
    for (args, needle) in cases {
        let out = fx.temp_dir("mpc-refused").join("never");
        let (code, output) = mpc(&mut fx, args, &out, 60);
        assert_eq!(code, Some(1), "{args:?}:\n{output}");
        assert!(
            output.contains(needle),
            "{args:?}: {needle:?} missing:\n{output}"
        );
        assert!(!output.contains("panicked"), "{args:?}:\n{output}");
        assert!(!out.exists(), "{args:?}: the output folder was created");
        outputs.push((needle, output));
    }
    // Each needle names its own case only.
    for (i, (needle, _)) in outputs.iter().enumerate() {
        for (j, (_, other)) in outputs.iter().enumerate() {
            if i != j && !needle.starts_with("--steps: must") {
                assert!(
                    !other.contains(needle),
                    "{needle:?} also in case {j}: {other}"
                );
            }
        }
    }
}

/// The miss path of `--realtime`: paced by 5 ms, shorter than any solve of the loop, every
/// step misses; the plant applies the guess until a plan arrives, then that plan's
/// interval `k - k_plan` (its last once used up), and counts every miss.
#[test]
fn a_paced_loop_whose_deadline_is_below_every_solve_applies_the_fallback() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("mpc-paced");
    let args = ["--realtime", "--pace-period", "0.005", "--steps", "40"];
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
