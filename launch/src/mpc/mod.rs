//! `launch mpc`: the closed loop of docs/model.md "Receding horizon". Each control interval
//! the plant's state is measured, the hierarchical coordination plans the step's OCP from
//! it (warm-started from the last plan shifted by one interval) and the plant applies
//! every arm's first interval. The centralised loop runs beside it on the same plant
//! (same pushes, same noise), the reference that the hierarchical loop is measured
//! against: per step the gap of `J_k` to a centralised solve from the same measured
//! state, over the loop `J_cl` and the largest difference of the applied torques.
//! `--realtime` paces the hierarchical loop by the wall clock instead
//! ([`coordinator::paced`]); the centralised loop beside it stays lockstep.
//!
//! Writes `mpc.json` ([`report`]), `mpc.csv` and the figures ([`outputs`]) and prints
//! the summary.

pub(crate) mod figures;
mod outputs;
mod processes;
mod report;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use coordinator::closed_loop::{
    run_closed_loop, Centralized, ClosedLoopOptions, ClosedLoopResult, Hierarchical,
};
use coordinator::coordination::CoordinationOptions;
use coordinator::report::{ProcessInfo, EXIT_NOT_CONVERGED};
use coordinator::resources::Placement;
use coordinator::transport::InProcess;
use subsystem_node::local::default_options as local_options;
use subsystem_node::model::Problem;
use subsystem_node::scenario::Scenario;

use crate::common::{load_scenario, prepare_output_dir, write_output};
use coordinator::paced::{run_paced_loop, PacedResult};
use report::{LoopRun, MpcReport};

/// Where the subsystems of the hierarchical loop run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MpcTransport {
    /// One process per subsystem and one for the plant, over iceoryx2 (default).
    Iceoryx2,
    /// Every subsystem and the plant in this process.
    InProcess,
}

impl MpcTransport {
    fn name(self) -> &'static str {
        match self {
            MpcTransport::Iceoryx2 => "iceoryx2",
            MpcTransport::InProcess => "in-process",
        }
    }
}

/// Arguments of `launch mpc`.
#[derive(Debug, Args, Clone)]
pub struct MpcArgs {
    /// A built-in scenario (dual-arm-push, dual-arm, ring-N, ...) or a TOML file.
    #[arg(default_value = "dual-arm-push")]
    pub scenario: String,
    /// Closed-loop steps K (one control interval T each); default the scenario's
    /// `[mpc] steps`.
    #[arg(long)]
    pub steps: Option<usize>,
    /// The real-time iteration: stop each step's coordination after this many outer
    /// iterations and apply the plan it has.
    #[arg(long)]
    pub iterations_per_step: Option<usize>,
    #[command(flatten)]
    pub coordination: coordinator::cli::CoordinationArgs,
    /// Where the subsystems run.
    #[arg(long, value_enum, default_value_t = MpcTransport::Iceoryx2)]
    pub transport: MpcTransport,
    /// Pace the plant by the wall clock, one T per step: a plan that misses its deadline
    /// is not applied (the plant applies the most recent plan's next interval and counts
    /// a miss).
    #[arg(long)]
    pub realtime: bool,
    /// Testing only: with --realtime, pace by this period (s) instead of T, for example
    /// one shorter than any solve, so that every step misses.
    #[arg(long, hide = true, requires = "realtime")]
    pub pace_period: Option<f64>,
    #[command(flatten)]
    pub reliability: crate::processes::ReliabilityArgs,
    #[command(flatten)]
    pub guard: crate::guard::GuardArgs,
    #[command(flatten)]
    pub placement: crate::host::PlaceArgs,
    /// Output folder for mpc.json, mpc.csv and the figures.
    #[arg(long, default_value = "out/mpc")]
    pub out: PathBuf,
}

/// What a run of `launch mpc` is, checked before any work.
#[derive(Debug)]
struct Plan {
    scenario: Scenario,
    loop_options: ClosedLoopOptions,
    coordination: CoordinationOptions,
    /// Where the nodes run (`--place`); the plant stays with the coordinator.
    placement: crate::host::placed::Placement,
}

impl MpcArgs {
    /// Loads the scenario and checks every setting, naming the one at fault.
    fn plan(&self) -> Result<Plan> {
        let scenario = load_scenario(&self.scenario)?;
        let mut loop_options = ClosedLoopOptions::for_scenario(&scenario);
        if let Some(steps) = self.steps {
            loop_options.steps = steps;
        }
        loop_options.iterations_per_step = self.iterations_per_step;
        loop_options.validate(&scenario).map_err(|e| match e {
            coordinator::Error::Setting { field, reason } => {
                anyhow::anyhow!("--{}: {reason}", field.replace('_', "-"))
            }
            other => other.into(),
        })?;
        if let Some(p) = self.pace_period {
            subsystem_node::app::seconds("pace-period", p)?;
        }
        if self.reliability.restart > 0 && self.transport == MpcTransport::InProcess {
            anyhow::bail!("--restart: restarts are of node processes; drop --transport in-process");
        }
        if self.reliability.restart > 0 && self.realtime {
            anyhow::bail!(
                "--restart: a plant paced by the wall clock does not wait for a replacement node; drop --realtime"
            );
        }
        let coordination = self.coordination.options();
        coordination.validate()?;
        let problem = subsystem_node::model::Problem::new(&scenario);
        let placement = self.placement.placement(&problem)?;
        if !placement.remote.is_empty() {
            if self.transport == MpcTransport::InProcess {
                anyhow::bail!(
                    "--place: runs nodes as processes on other hosts; drop --transport in-process"
                );
            }
            if self.reliability.restart > 0 {
                anyhow::bail!("--restart respawns nodes of this host only: drop it, or --place");
            }
        }
        Ok(Plan {
            scenario,
            loop_options,
            coordination,
            placement,
        })
    }
}

/// Runs `launch mpc`.
pub fn run(args: MpcArgs, quiet: bool) -> Result<ExitCode> {
    let plan = args.plan()?;
    let placement = match args.transport {
        MpcTransport::Iceoryx2 => Placement::Processes,
        MpcTransport::InProcess => Placement::InProcess,
    };
    coordinator::machine::guard(
        &plan.scenario,
        &plan.coordination,
        placement,
        args.guard.max_processes,
    )?;
    prepare_output_dir(&args.out)?;
    let clock = Instant::now();
    let paced_period = args
        .realtime
        .then(|| args.pace_period.unwrap_or(plan.scenario.horizon.interval));
    let mut processes = vec![ProcessInfo::this_process("launch")];
    let mut error = None;
    let ran = match args.transport {
        MpcTransport::InProcess => hierarchical_in_process(&plan, paced_period)?,
        MpcTransport::Iceoryx2 => match processes::run(&args, &plan, paced_period, quiet)? {
            Ok(p) => {
                processes.extend(p.processes);
                error = p.error;
                p.ran
            }
            Err(interrupted) => return Ok(interrupted),
        },
    };
    let hierarchical = match &ran {
        Ran::Lockstep(r) => LoopRun::lockstep(r),
        Ran::Paced(r) => LoopRun::paced(r),
    };
    // The reference over the steps the loop ran (all of them, unless one failed).
    let steps = hierarchical.rows.len().max(1);
    let centralized = run_closed_loop(
        &plan.scenario,
        &mut Centralized::default(),
        &ClosedLoopOptions {
            steps,
            iterations_per_step: None,
            compare_centralized: false,
        },
    )
    .context("the centralised loop")?;
    let centralized = LoopRun::lockstep(&centralized);
    let mut report = MpcReport::new(
        &plan.scenario,
        plan.coordination.method.command_line(),
        args.transport.name(),
        plan.loop_options.iterations_per_step,
        &hierarchical,
        &centralized,
    );
    report.processes = processes;
    report.error = error.clone();
    report.wall_seconds = clock.elapsed().as_secs_f64();
    let json = write_output(&args.out, "mpc.json", &report.to_json())?;
    let method = plan.coordination.method.name();
    let files = outputs::write_all(
        &outputs::LoopPair {
            scenario: &plan.scenario,
            method,
            hierarchical: &hierarchical,
            centralized: &centralized,
        },
        json,
        &args.out,
    )?;
    if let Some(e) = error {
        anyhow::bail!(
            "{e}; mpc.json holds the {} steps before it",
            report.steps.len()
        );
    }
    if !quiet {
        print_summary(&report, &files);
    }
    Ok(if report.every_step_as_asked() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_NOT_CONVERGED)
    })
}

/// How the hierarchical loop ran.
#[derive(Debug)]
pub(crate) enum Ran {
    Lockstep(ClosedLoopResult),
    Paced(PacedResult),
}

/// The hierarchical loop with every subsystem in this process: lockstep, or paced by
/// the wall clock with `paced` (s).
fn hierarchical_in_process(plan: &Plan, paced: Option<f64>) -> Result<Ran> {
    let kind = plan.coordination.method.local_kind();
    let transport = InProcess::new(&Problem::new(&plan.scenario), kind, local_options(kind))?;
    // The warm steps keep the method's proximal continuation: without it, dual-arm-push
    // took as many outer iterations per warm step (7.05) and more rounds (67.3 against
    // 58.1 on average), to the same loop (2026-12-25, on 428dd9c).
    let mut controller = Hierarchical::new(transport, plan.coordination);
    if let Some(period) = paced {
        let r = run_paced_loop(&plan.scenario, &mut controller, &plan.loop_options, period)
            .context("the paced hierarchical loop")?;
        return Ok(Ran::Paced(r));
    }
    let options = ClosedLoopOptions {
        compare_centralized: true,
        ..plan.loop_options
    };
    let r = run_closed_loop(&plan.scenario, &mut controller, &options)
        .context("the hierarchical loop")?;
    Ok(Ran::Lockstep(r))
}

fn print_summary(r: &MpcReport<'_>, files: &[PathBuf]) {
    let ms = |s: f64| format!("{:.2} ms", 1e3 * s);
    println!("scenario        {}", r.scenario);
    println!(
        "method          {} ({}){}",
        r.method,
        r.transport,
        r.iterations_per_step
            .map(|i| format!(", real-time iteration: {i} per step"))
            .unwrap_or_default()
    );
    println!(
        "steps           {} of T = {} s, {} not converged{}",
        r.steps.len(),
        r.interval,
        r.unconverged_steps.len(),
        if r.unconverged_steps.is_empty() {
            String::new()
        } else {
            format!(" (steps {:?})", r.unconverged_steps)
        }
    );
    let pushes: Vec<String> = r
        .pushes
        .iter()
        .map(|p| {
            format!(
                "({}, {}) N at {} s for {} s",
                p.force[0], p.force[1], p.start, p.duration
            )
        })
        .collect();
    println!(
        "pushes          {}",
        if pushes.is_empty() {
            "none".into()
        } else {
            pushes.join("; ")
        }
    );
    if let Some(t) = r.warm_steps.solve_seconds {
        println!(
            "solve per step  warm steps: median {}, p95 {}, max {}; step 0 {}",
            ms(t.median),
            ms(t.p95),
            ms(t.max),
            r.steps[0].solve_seconds.map_or("-".into(), ms)
        );
    }
    if let (Some(mean), Some(max)) = (r.warm_steps.mean_iterations, r.warm_steps.max_iterations) {
        println!(
            "iterations      {mean:.2} per warm step (at most {max}); step 0 {}",
            r.steps[0].iterations.map_or("-".into(), |i| i.to_string())
        );
    }
    match &r.realtime {
        Some(p) => println!(
            "deadline misses {} of {} (paced by {} s; a late plan is not applied)",
            r.deadline_misses,
            r.steps.len(),
            p.period
        ),
        None => println!(
            "deadline misses {} of {} (solve longer than T)",
            r.deadline_misses,
            r.steps.len()
        ),
    }
    println!(
        "J_cl            hierarchical {:.12}, centralised {:.12} (relative gap {:.3e})",
        r.closed_loop_cost, r.centralized_closed_loop_cost, r.closed_loop_cost_gap
    );
    println!(
        "max |dtau|      {:.3e} N m (applied feed-forward, vs the centralised loop)",
        r.max_applied_torque_difference
    );
    crate::summary::print_processes(&r.processes);
    println!("wall time       {:.3} s", r.wall_seconds);
    crate::summary::print_files(files);
}
