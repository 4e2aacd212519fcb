//! The coordinator of a closed loop over processes (`launch mpc`, docs/processes.md
//! "The plant"): it sets up the nodes as for one run (each also opens the plant's
//! services), opens the plant's, and runs the loop of docs/model.md "Receding horizon"
//! ([`run_steps`]) with the hierarchical controller over iceoryx2: per step the plant's
//! measurement, a `Step` to every node (each reads its part of the measurement from the
//! plant), the coordination, a `Commit` (each arm hands its plan to the plant), and the
//! plant's `Advance`. Writes `DIR/loop.json` ([`LoopRecord`]), also when a step fails
//! (the steps before it and the error, naming the step and the party). Exit status: 0
//! every step as asked, 3 a step did not converge, 1 error.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use subsystem_node::model::Problem;
use subsystem_node::scenario::Scenario;
use subsystem_node::settings::NodeSettings;
use subsystem_node::solver::SolveStatus;
use tracing::{info, warn};

use crate::closed_loop::{run_steps, ClosedLoopOptions, Controller, Hierarchical};
use crate::coordination::CoordinationOptions;
use crate::loop_record::LoopRecord;
use crate::paced::{plan_one, PlanRecord};
use crate::plant_client::PlantProcess;
use crate::process::{
    connect, node_peaks, process_infos, remove_leftovers, Connected, CoordinatorArgs,
};
use crate::report::{peak_rss_kb, EXIT_NOT_CONVERGED};
use crate::transport::Transport;

/// Runs the closed loop of `args` with `loop_options` (the coordination of every step
/// with `options`).
pub fn run(
    args: &CoordinatorArgs,
    scenario: &Scenario,
    options: &CoordinationOptions,
    loop_options: &ClosedLoopOptions,
) -> Result<ExitCode> {
    loop_options.validate(scenario)?;
    let problem = Problem::new(scenario);
    let mut node_settings = NodeSettings::for_kind(options.method.local_kind());
    node_settings.closed_loop = true;
    let wait = Duration::from_secs_f64(args.wait_seconds);
    let round = Duration::from_secs_f64(args.round_seconds);
    let run = &args.run;
    let Connected {
        transport,
        registered,
        ready,
    } = connect(args, scenario, &problem, node_settings)?;
    let nonce = transport.link().nonce();
    let mut controller = Hierarchical::new(transport, *options);
    let plant = PlantProcess::open(run, problem.arm_count(), wait, round)
        .and_then(|p| p.start(nonce).map(|()| p));
    let mut plant = match plant {
        Ok(p) => {
            controller.transport.set_republish(p.republisher());
            p
        }
        Err(e) => {
            controller
                .transport
                .shutdown(&format!("coordinator error: {e}"));
            drop(controller);
            remove_leftovers(run, Duration::from_millis(500));
            return Err(e).context("the plant process");
        }
    };
    info!(run = %run, method = options.method.name(), steps = loop_options.steps, "every node and the plant are up; closing the loop");
    let (steps, plans, error) = match args.pace_period {
        None => {
            let ran = run_steps(scenario, &mut controller, loop_options, &mut plant)?;
            (ran.steps, Vec::new(), ran.error)
        }
        Some(_) => {
            let (plans, error) = plan_paced(scenario, &mut controller, loop_options, &plant);
            (Vec::new(), plans, error)
        }
    };
    let ran = crate::closed_loop::LoopSteps { steps, error };
    let peaks = node_peaks(&registered);
    let own_peak = peak_rss_kb(None);
    let reason = match &ran.error {
        None => "the closed loop ended".to_owned(),
        Some(e) => format!("coordinator error: {e}"),
    };
    plant.stop(&reason);
    controller.transport.shutdown(&reason);
    let record = LoopRecord {
        controller: controller.name(),
        steps: ran.steps,
        error: ran.error.as_ref().map(ToString::to_string),
        processes: process_infos(&registered, &ready, &peaks, own_peak),
        plans,
    };
    drop(controller);
    drop(plant);
    let path = args.out.join("loop.json");
    let json = serde_json::to_string(&record).context("encoding loop.json")?;
    std::fs::write(&path, json).with_context(|| format!("cannot write {}", path.display()))?;
    remove_leftovers(run, Duration::from_secs(2));
    if let Some(e) = ran.error {
        warn!(steps = record.steps.len(), path = %path.display(), "the closed loop stopped early");
        // The error's own text names the step and the party (its chain would repeat it).
        anyhow::bail!("the closed loop over iceoryx2: {e}");
    }
    info!(steps = record.steps.len(), path = %path.display(), "wrote the loop's record");
    let statuses = record.steps.iter().map(|s| s.status);
    let converged = statuses
        .chain(record.plans.iter().map(|p| p.status))
        .all(|s| s == SolveStatus::Converged || loop_options.iterations_per_step.is_some());
    Ok(if converged {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_NOT_CONVERGED)
    })
}

/// The controller's side of a loop paced by the plant: plans the newest measurement,
/// warm-started from its own last plan shifted to it, commits it (the arms hand it to
/// the plant, which applies it if it is in time), until it planned the last step. The
/// plans, and the error that stopped it, if one did.
fn plan_paced(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    loop_options: &ClosedLoopOptions,
    plant: &PlantProcess,
) -> (Vec<PlanRecord>, Option<crate::Error>) {
    let intervals = scenario.horizon.intervals;
    let mut last: Option<(usize, Vec<f64>)> = None;
    let mut plans = Vec::new();
    let mut clock: Option<Instant> = None;
    loop {
        let m = match plant.newest() {
            Ok(m) => m,
            Err(e) => {
                let step = last.as_ref().map_or(0, |(k, _)| k + 1);
                return (plans, Some(at_step(step, e)));
            }
        };
        let t0 = *clock.get_or_insert_with(Instant::now);
        let planned = plan_one(
            scenario,
            controller,
            loop_options.iterations_per_step,
            &m,
            last.as_ref(),
            intervals,
        )
        .and_then(|(plan, seconds)| {
            controller.commit(m.step, &plan.torques)?;
            Ok((plan, seconds))
        });
        let (plan, solve_seconds) = match planned {
            Ok(p) => p,
            Err(e) => return (plans, Some(at_step(m.step, e))),
        };
        tracing::info!(
            step = m.step,
            iterations = plan.iterations,
            seconds = solve_seconds,
            "paced plan committed"
        );
        last = Some((m.step, plan.torques.clone()));
        plans.push(PlanRecord::of(
            m.step,
            t0.elapsed().as_secs_f64(),
            solve_seconds,
            plan,
        ));
        if m.step + 1 >= loop_options.steps {
            return (plans, None);
        }
    }
}

fn at_step(step: usize, source: crate::Error) -> crate::Error {
    match source {
        e @ crate::Error::Step { .. } => e,
        e => crate::Error::Step {
            step,
            source: Box::new(e),
        },
    }
}
