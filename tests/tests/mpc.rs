//! `launch mpc`, the closed loop of docs/model.md "Receding horizon", with the real
//! binary: the hierarchical loop equals the centralised loop beside it (every step
//! converged, the applied torques within 1e-9 N m), the real-time iteration runs and
//! reports its difference, and bad settings are refused before any work, naming the
//! setting or the scenario field. Every process has a deadline.

mod util;

use std::process::Command;
use util::mpc::{
    applied, check_loops_agree, check_paced_misses, f, largest_difference, mpc, report,
};

use util::{bin, Fixture};

#[test]
fn the_in_process_loop_equals_the_centralised_loop() {
    let (_fx, r, _) = check_loops_agree("in-process");
    assert_eq!(r["processes"].as_array().map(Vec::len), Some(1));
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
    let cases: [(&[&str], &str); 10] = [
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
        (
            &["--realtime", "--restart", "1"],
            "--restart: a plant paced by the wall clock does not wait for a replacement node",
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

/// The miss path of `--realtime` in one process (see [`check_paced_misses`]).
#[test]
fn a_paced_loop_whose_deadline_is_below_every_solve_applies_the_fallback() {
    check_paced_misses("in-process");
}
