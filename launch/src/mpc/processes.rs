//! The hierarchical loop of `launch mpc` as processes (docs/processes.md "The plant"):
//! the coordinator (`launch coordinator --closed-loop-json`), one node per subsystem and
//! the plant (`launch plant`), supervised like `launch run`. The coordinator writes
//! `loop.json` (every step's solve), the plant `plant.json` (its true trajectory and
//! `J_cl`); their union is the loop's result. When the loop stops early (a node or the
//! plant died), both hold the steps before it and the error.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result};
use coordinator::loop_record::{LoopRecord, PlantRecord};
use coordinator::report::ProcessInfo;
use protocol::RunId;
use subsystem_node::model::Problem;

use super::{MpcArgs, Plan, Ran};
use crate::processes::{child_log, run_processes, Program};

/// The hierarchical loop over processes.
#[derive(Debug)]
pub(super) struct ProcessLoop {
    /// Its steps, trajectory and cost (up to the step that failed, if one did).
    pub ran: Ran,
    /// The coordinator, the nodes and the plant.
    pub processes: Vec<ProcessInfo>,
    /// Why it stopped early, naming the step and the process.
    pub error: Option<String>,
}

fn read<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("cannot parse {}", path.display()))
}

/// Runs the loop of `plan` as processes; `Ok(Err(status))` when a signal stopped it.
pub(super) fn run(
    args: &MpcArgs,
    plan: &Plan,
    paced: Option<f64>,
    quiet: bool,
) -> Result<std::result::Result<ProcessLoop, ExitCode>> {
    let problem = Problem::new(&plan.scenario);
    let run = RunId::fresh();
    let mut names: Vec<String> = (1..=problem.arm_count())
        .map(|i| format!("arm-{i}"))
        .collect();
    names.push("object".into());
    names.retain(|n| !plan.placement.is_remote(n));
    let rust_log = child_log(quiet);
    let loop_path = args.out.join("loop.json");
    let plant_path = args.out.join("plant.json");
    for stale in [&loop_path, &plant_path] {
        if stale.exists() {
            std::fs::remove_file(stale)
                .with_context(|| format!("cannot remove the old {}", stale.display()))?;
        }
    }
    let options =
        serde_json::to_string(&plan.coordination).context("encoding the coordination options")?;
    let loop_options = coordinator::closed_loop::ClosedLoopOptions {
        compare_centralized: true,
        ..plan.loop_options
    };
    let loop_json = serde_json::to_string(&loop_options).context("encoding the loop's options")?;
    let mut c = Program::role("coordinator")?.command();
    c.arg(&args.scenario)
        .arg("--options-json")
        .arg(options)
        .arg("--closed-loop-json")
        .arg(loop_json)
        .arg("--out")
        .arg(&args.out)
        .env("ARMADA_RUN", run.as_str())
        .env("ARMADA_RESTARTS", args.reliability.restart.to_string())
        .env("RUST_LOG", crate::progress::coordinator_log(&rust_log));
    let mut p = Program::role("plant")?.command();
    if let Some(period) = paced {
        c.arg("--pace-period").arg(period.to_string());
        p.arg("--pace-period").arg(period.to_string());
    }
    p.arg(&args.scenario)
        .arg("--steps")
        .arg(plan.loop_options.steps.to_string())
        .arg("--record")
        .arg(&plant_path)
        .env("ARMADA_RUN", run.as_str())
        .env("RUST_LOG", &rust_log);
    let mut placed = crate::host::Placed::start(
        &args.placement,
        &plan.placement,
        &run,
        &problem,
        &rust_log,
        Some(2 * problem.intervals),
    )?;
    let ended = run_processes(
        &run,
        c,
        &names,
        &Program::node()?,
        &rust_log,
        args.reliability.restart,
        vec![("plant".into(), p)],
        &mut || placed.iter_mut().for_each(crate::host::Placed::stop),
    )?;
    let failed = match ended.check() {
        Ok(Err(interrupted)) => return Ok(Err(interrupted)),
        Ok(Ok(_)) => None,
        Err(e) => Some(match placed.as_ref().map(|p| p.losses()) {
            Some(lost) if !lost.is_empty() => format!("lost: {}: {e:#}", lost.join("; ")),
            _ => format!("{e:#}"),
        }),
    };
    // What the processes recorded: also after a failure, up to the step that failed.
    let record: LoopRecord = match read(&loop_path) {
        Ok(r) => r,
        Err(e) => {
            let why = failed.unwrap_or_else(|| format!("{e:#}"));
            anyhow::bail!("{why} (the coordinator wrote no loop.json to report from)");
        }
    };
    let plant: PlantRecord = match read(&plant_path) {
        Ok(p) => p,
        // A plant killed outright writes no record: replay the plans the coordinator
        // committed (the plant is deterministic).
        Err(_) => {
            let applied: Vec<_> = record
                .steps
                .iter()
                .map(|s| s.applied_torques.clone())
                .collect();
            PlantRecord::replay(&plan.scenario, &applied, None)
                .context("replaying the plant of the steps that ran")?
        }
    };
    let error = record
        .error
        .clone()
        .or(plant.error.clone())
        .map(|e| match &failed {
            Some(f) => format!("{e} ({f})"),
            None => e,
        })
        .or(failed);
    if !quiet && !ended.restarted.is_empty() {
        println!("restarted       {}", ended.restarted.join("; "));
    }
    let mut processes = record.processes.clone();
    if let Some(pid) = ended.pid_of("plant") {
        processes.push(ProcessInfo {
            name: "plant".into(),
            pid,
            peak_rss_kb: None,
            setup_seconds: None,
        });
    }
    let ran = match record.paced_with_plant(&plant) {
        Some(r) => Ran::Paced(r),
        None if paced.is_some() && error.is_none() => {
            anyhow::bail!("the plant of a paced loop recorded no paced steps")
        }
        None => Ran::Lockstep(record.with_plant(&plant)),
    };
    Ok(Ok(ProcessLoop {
        ran,
        processes,
        error,
    }))
}
