//! The `mpc` section of `launch bench`: closed loops by spawning `launch mpc` (this
//! executable) and reading its `mpc.json`. `dual-arm-push` (its 20 steps) as processes
//! and in-process, side by side; as processes the real-time iteration (one outer
//! iteration per step) against the converged centralised loop; paced by the wall clock
//! over 50 steps (`--realtime`), as processes and in-process; and, unless `--quick`,
//! `ring-16` with the same push as processes.

use std::path::Path;
use std::process::Command;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use serde_json::Value;

use super::number;

/// The scenario of the section.
const SCENARIO: &str = "dual-arm-push";

/// One closed loop's figures.
#[derive(Debug, Serialize)]
pub struct LoopFigures {
    scenario: String,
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
}

impl LoopFigures {
    fn of(r: &Value) -> Self {
        let warm = &r["warm_steps"];
        let first = &r["steps"][0];
        Self {
            scenario: r["scenario"].as_str().unwrap_or("unknown").into(),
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
        }
    }
}

/// The closed loops' figures.
#[derive(Debug, Serialize)]
pub struct MpcBench {
    /// The converged loops: `dual-arm-push` as processes, the same in-process, then
    /// (unless `--quick`) `ring-16` with the push as processes.
    loops: Vec<LoopFigures>,
    /// The real-time iteration as processes (one outer iteration per step).
    rti: LoopFigures,
    /// Paced by the wall clock (`--realtime`, one `T` per step) over [`REALTIME_STEPS`]
    /// steps: steps whose plan missed its deadline, as processes and in-process.
    realtime_steps: usize,
    realtime_misses: u64,
    realtime_in_process_misses: u64,
}

/// Steps of the paced run.
const REALTIME_STEPS: usize = 50;

fn launch_mpc(out: &Path, case: &str, scenario: &str, args: &[&str]) -> Result<Value> {
    let exe = std::env::current_exe().context("finding the launch executable")?;
    let dir = out.join(case);
    let status = Command::new(exe)
        .args(["mpc", scenario])
        .args(args)
        .args(["--quiet", "--out"])
        .arg(&dir)
        .status()
        .with_context(|| format!("running launch mpc {scenario} {}", args.join(" ")))?;
    if !status.success() {
        bail!("launch mpc {scenario} {} failed: {status}", args.join(" "));
    }
    let path = dir.join("mpc.json");
    super::read_json(&path)
}

/// `ring-16` with the push of `dual-arm-push`, as a scenario file in `out`.
fn ring16_push(out: &Path) -> Result<String> {
    let ring = subsystem_node::scenario::builtin("ring-16")?;
    let push = subsystem_node::scenario::builtin(SCENARIO)?;
    let mut s = ring.clone();
    s.name = "ring-16-push".into();
    s.plant.pushes = push.plant.pushes.clone();
    let path = out.join("ring-16-push.toml");
    std::fs::write(&path, s.to_toml()?).with_context(|| format!("writing {}", path.display()))?;
    Ok(path.to_string_lossy().into_owned())
}

/// Runs the section's loops into `out/mpc*`.
pub fn run(out: &Path, quick: bool, say: &dyn Fn(&str)) -> Result<MpcBench> {
    say(&format!(
        "{SCENARIO}: the closed loop as processes, beside the centralised loop"
    ));
    let mut loops = vec![LoopFigures::of(&launch_mpc(out, "mpc", SCENARIO, &[])?)];
    say(&format!("{SCENARIO}: the same loop in-process"));
    let in_process = ["--transport", "in-process"];
    loops.push(LoopFigures::of(&launch_mpc(
        out,
        "mpc-in-process",
        SCENARIO,
        &in_process,
    )?));
    if !quick {
        say("ring-16 with the push: the closed loop as processes");
        let file = ring16_push(out)?;
        loops.push(LoopFigures::of(&launch_mpc(
            out,
            "mpc-ring-16-push",
            &file,
            &[],
        )?));
    }
    say(&format!(
        "{SCENARIO}: the real-time iteration as processes, one outer iteration per step"
    ));
    let rti = LoopFigures::of(&launch_mpc(
        out,
        "mpc-rti",
        SCENARIO,
        &["--iterations-per-step", "1"],
    )?);
    say(&format!(
        "{SCENARIO}: paced by the wall clock over {REALTIME_STEPS} steps, as processes and in-process"
    ));
    let steps = REALTIME_STEPS.to_string();
    let paced = ["--realtime", "--steps", &steps];
    let misses = |r: Value| r["deadline_misses"].as_u64().unwrap_or(0);
    let processes = misses(launch_mpc(out, "mpc-realtime", SCENARIO, &paced)?);
    let mut args = in_process.to_vec();
    args.extend_from_slice(&paced);
    let threads = misses(launch_mpc(out, "mpc-realtime-in-process", SCENARIO, &args)?);
    Ok(MpcBench {
        loops,
        rti,
        realtime_steps: REALTIME_STEPS,
        realtime_misses: processes,
        realtime_in_process_misses: threads,
    })
}

/// The section in `bench.md`.
pub fn markdown(m: &MpcBench) -> String {
    let ms = |s: f64| format!("{:.3} ms", s * 1e3);
    let mut s = String::new();
    for l in &m.loops {
        s.push_str(&format!(
            "Closed loop ({}, {} steps, {}): warm steps solve in {} at the median, {} at p95, {} at most \
             ({:.2} outer iterations per warm step, at most {}); step 0 {} ({} iterations); {} deadline \
             misses. J_cl {:.9} hierarchical, {:.9} centralised (relative gap {:.1e}), applied torques \
             within {:.1e} N m.\n\n",
            l.scenario,
            l.steps,
            l.transport,
            ms(l.warm_solve_median),
            ms(l.warm_solve_p95),
            ms(l.warm_solve_max),
            l.warm_iterations_mean,
            l.warm_iterations_max,
            ms(l.first_solve_seconds),
            l.first_iterations,
            l.deadline_misses,
            l.closed_loop_cost,
            l.centralized_closed_loop_cost,
            l.closed_loop_cost_gap,
            l.max_applied_torque_difference,
        ));
    }
    s.push_str(&format!(
        "Real-time iteration ({}, {}, 1 outer iteration per step): J_cl {:.9}, {:.2e} relative to \
         the converged centralised loop, applied torques within {:.2e} N m, warm steps {} at the \
         median. Paced by the wall clock (--realtime) over {} steps: {} deadline misses as \
         processes, {} in-process.\n\n",
        m.rti.scenario,
        m.rti.transport,
        m.rti.closed_loop_cost,
        m.rti.closed_loop_cost_gap,
        m.rti.max_applied_torque_difference,
        ms(m.rti.warm_solve_median),
        m.realtime_steps,
        m.realtime_misses,
        m.realtime_in_process_misses,
    ));
    s
}
