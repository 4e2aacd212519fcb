//! The `mpc` section of `launch bench`: the closed loop of `dual-arm-push` (its 20 steps)
//! by spawning `launch mpc` (this executable) and reading its `mpc.json`; converged, and
//! as the real-time iteration (one outer iteration per step) against the converged
//! centralised loop, and paced by the wall clock over 50 steps (`--realtime`).

use std::path::Path;
use std::process::Command;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use serde_json::Value;

/// The scenario of the section.
const SCENARIO: &str = "dual-arm-push";

/// The closed loop's figures.
#[derive(Debug, Serialize)]
pub struct MpcBench {
    scenario: &'static str,
    /// Where the subsystems ran (`in-process` or `iceoryx2`).
    transport: String,
    steps: usize,
    /// Warm steps (`k >= 1`): median, 95th percentile and largest solve time (s).
    warm_solve_median: f64,
    warm_solve_p95: f64,
    warm_solve_max: f64,
    /// Outer iterations per warm step: mean and largest.
    warm_iterations_mean: f64,
    warm_iterations_max: u64,
    /// Step 0 (from the guess): solve time (s) and outer iterations.
    first_solve_seconds: f64,
    first_iterations: u64,
    /// Steps whose solve took longer than `T`.
    deadline_misses: u64,
    /// `J_cl`, hierarchical and centralised, and their relative gap.
    closed_loop_cost: f64,
    centralized_closed_loop_cost: f64,
    closed_loop_cost_gap: f64,
    /// The largest difference of the applied torques (N m).
    max_applied_torque_difference: f64,
    /// The real-time iteration (one outer iteration per step): `J_cl`, its relative gap
    /// to the converged centralised loop's, the largest applied torque difference (N m)
    /// and the median warm-step solve time (s).
    rti_closed_loop_cost: f64,
    rti_closed_loop_cost_gap: f64,
    rti_max_applied_torque_difference: f64,
    rti_warm_solve_median: f64,
    /// Paced by the wall clock (`--realtime`, one `T` per step) over
    /// [`REALTIME_STEPS`] steps: steps whose plan missed its deadline.
    realtime_steps: usize,
    realtime_misses: u64,
}

/// Steps of the paced run.
const REALTIME_STEPS: usize = 50;

fn launch_mpc(out: &Path, case: &str, args: &[&str]) -> Result<Value> {
    let exe = std::env::current_exe().context("finding the launch executable")?;
    let dir = out.join(case);
    let status = Command::new(exe)
        .args(["mpc", SCENARIO])
        .args(args)
        .args(["--quiet", "--out"])
        .arg(&dir)
        .status()
        .with_context(|| format!("running launch mpc {SCENARIO} {}", args.join(" ")))?;
    if !status.success() {
        bail!("launch mpc {SCENARIO} {} failed: {status}", args.join(" "));
    }
    let path = dir.join("mpc.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn number(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// Runs the section's loops into `out/mpc*`.
pub fn run(out: &Path, say: &dyn Fn(&str)) -> Result<MpcBench> {
    say(&format!(
        "{SCENARIO}: the closed loop beside the centralised loop"
    ));
    let r = launch_mpc(out, "mpc", &[])?;
    say(&format!(
        "{SCENARIO}: the real-time iteration, one outer iteration per step"
    ));
    let rti = launch_mpc(out, "mpc-rti", &["--iterations-per-step", "1"])?;
    say(&format!(
        "{SCENARIO}: paced by the wall clock over {REALTIME_STEPS} steps"
    ));
    let steps = REALTIME_STEPS.to_string();
    let paced = launch_mpc(out, "mpc-realtime", &["--realtime", "--steps", &steps])?;
    let warm = &r["warm_steps"];
    let first = &r["steps"][0];
    Ok(MpcBench {
        scenario: SCENARIO,
        transport: r["transport"].as_str().unwrap_or("unknown").into(),
        steps: r["steps"].as_array().map_or(0, Vec::len),
        warm_solve_median: number(&warm["solve_seconds"]["median"]),
        warm_solve_p95: number(&warm["solve_seconds"]["p95"]),
        warm_solve_max: number(&warm["solve_seconds"]["max"]),
        warm_iterations_mean: number(&warm["mean_iterations"]),
        warm_iterations_max: warm["max_iterations"].as_u64().unwrap_or(0),
        first_solve_seconds: number(&first["solve_seconds"]),
        first_iterations: first["iterations"].as_u64().unwrap_or(0),
        deadline_misses: r["deadline_misses"].as_u64().unwrap_or(0),
        closed_loop_cost: number(&r["closed_loop_cost"]),
        centralized_closed_loop_cost: number(&r["centralized_closed_loop_cost"]),
        closed_loop_cost_gap: number(&r["closed_loop_cost_gap"]),
        max_applied_torque_difference: number(&r["max_applied_torque_difference"]),
        rti_closed_loop_cost: number(&rti["closed_loop_cost"]),
        rti_closed_loop_cost_gap: number(&rti["closed_loop_cost_gap"]),
        rti_max_applied_torque_difference: number(&rti["max_applied_torque_difference"]),
        rti_warm_solve_median: number(&rti["warm_steps"]["solve_seconds"]["median"]),
        realtime_steps: REALTIME_STEPS,
        realtime_misses: paced["deadline_misses"].as_u64().unwrap_or(0),
    })
}

/// The section in `bench.md`.
pub fn markdown(m: &MpcBench) -> String {
    let ms = |s: f64| format!("{:.3} ms", s * 1e3);
    format!(
        "Closed loop ({}, {} steps, {}): warm steps solve in {} at the median, {} at p95, {} at most \
         ({:.2} outer iterations per warm step, at most {}); step 0 {} ({} iterations); {} deadline \
         misses. J_cl {:.9} hierarchical, {:.9} centralised (relative gap {:.1e}), applied torques \
         within {:.1e} N m. Real-time iteration (1 outer iteration per step): J_cl {:.9}, {:.2e} \
         relative to the converged centralised loop, applied torques within {:.2e} N m, warm steps \
         {} at the median. Paced by the wall clock (--realtime) over {} steps: {} deadline \
         misses.\n\n",
        m.scenario,
        m.steps,
        m.transport,
        ms(m.warm_solve_median),
        ms(m.warm_solve_p95),
        ms(m.warm_solve_max),
        m.warm_iterations_mean,
        m.warm_iterations_max,
        ms(m.first_solve_seconds),
        m.first_iterations,
        m.deadline_misses,
        m.closed_loop_cost,
        m.centralized_closed_loop_cost,
        m.closed_loop_cost_gap,
        m.max_applied_torque_difference,
        m.rti_closed_loop_cost,
        m.rti_closed_loop_cost_gap,
        m.rti_max_applied_torque_difference,
        ms(m.rti_warm_solve_median),
        m.realtime_steps,
        m.realtime_misses,
    )
}
