//! Command line of `launch`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use coordinator::centralized::{default_options, gradient_options, solve_centralized};
use coordinator::coordination::{coordinate, CoordinationOptions};
use coordinator::report::{ProcessInfo, RunResult};
use coordinator::resources::Placement;
use coordinator::transport::InProcess;
use subsystem_node::local::default_options as local_options;
use subsystem_node::model::Problem;

use crate::common::{load_scenario, prepare_output_dir, write_output};

/// `launch --help`: every subcommand with a one-line example.
const EXAMPLES: &str = "\
Examples:
  launch                                  run dual-arm as processes, write out/
  launch run ring-16 --out out/ring-16    any built-in scenario or a TOML file
  launch centralized dual-arm             the reference solver alone
  launch mpc                              the closed loop: dual-arm-push, 20 steps
  launch compare dual-arm ring-4          every method side by side
  launch bench --quick                    round cost and scaling (bench.json)
  launch scenario ring-4 > my.toml        a built-in scenario as TOML
  launch clean --dry-run                  what dead runs left in shared memory
  launch host b --listen tcp/10.77.1.2:7447
                                          this machine's agent for runs across hosts
  launch coordinator --run r1 dual-arm    one process of a run, by hand (debugging)
  launch node --run r1 --subsystem arm-1  one node of run r1, by hand (debugging)
  launch plant --run r1 --steps 20 --record out/plant.json
                                          the closed loop's plant, by hand (debugging)";

/// armada: hierarchical optimal control of multiple-arm robots (Sadati and Babazadeh,
/// IFAC 2005), with prices, verified against the centralised optimum.
#[derive(Debug, Parser)]
#[command(
    name = "launch",
    version,
    about,
    args_conflicts_with_subcommands = true,
    after_help = EXAMPLES
)]
pub struct Cli {
    /// Print nothing but errors.
    #[arg(long, global = true)]
    pub quiet: bool,
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Arguments of the default subcommand, `run`.
    #[command(flatten)]
    pub run: RunArgs,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Runs the hierarchical coordination (the default).
    #[command(after_help = "Examples:
  launch run                              dual-arm, one process per subsystem, into out/
  launch run ring-8 --restart 2           respawn a node that dies, up to twice
  launch run --method anderson            another coordination method
  launch run ring-4 --transport in-process --out out/ring-4
  launch run --place arm-2=b --connect tcp/10.77.1.2:7447   arm-2 on host b
  launch run my.toml                      a scenario file (see launch scenario)")]
    Run(RunArgs),
    /// Solves the whole problem in one process (the reference).
    #[command(after_help = "Examples:
  launch centralized                      dual-arm, into out/
  launch centralized dual-arm-paper --out out/paper")]
    Centralized(CentralizedArgs),
    /// Runs the closed loop (receding horizon from the measured state) beside the
    /// centralised loop on the same plant.
    #[command(after_help = "Examples:
  launch mpc                              dual-arm-push, the scenario's 20 steps, into out/mpc
  launch mpc dual-arm --steps 40          another scenario, more steps
  launch mpc --iterations-per-step 1      the real-time iteration: one outer iteration per step
  launch mpc --realtime                   paced by the wall clock: a late plan is not applied
  launch mpc my.toml --out out/my-mpc     a scenario file with [mpc] and [plant] (see launch scenario)")]
    Mpc(crate::mpc::MpcArgs),
    /// Measures round cost against its floors, scaling over ring-n and the closed loop of
    /// dual-arm-push (bench.json).
    #[command(after_help = "Examples:
  launch bench --quick                    ring-2, ring-4, ring-8; well under a minute
  launch bench --out out/bench            the full set")]
    Bench(crate::bench::BenchArgs),
    /// Runs the centralised solve and every method on scenarios, side by side.
    #[command(after_help = "Examples:
  launch compare dual-arm ring-4
  launch compare ring-8 --max-seconds 30 --out out/compare")]
    Compare(crate::compare::CompareArgs),
    /// Removes the shared memory that dead runs left behind (never a live run's).
    #[command(after_help = "Examples:
  launch clean                            every dead run's leftovers
  launch clean --dry-run                  only list them
  launch clean RUN_ID                     one run's")]
    Clean(crate::clean::CleanArgs),
    /// Prints a built-in scenario as TOML (every number explicit).
    #[command(after_help = "Examples:
  launch scenario dual-arm
  launch scenario ring-4 > my.toml        then edit it and: launch run my.toml")]
    Scenario {
        /// Built-in name: dual-arm, dual-arm-paper, ring-N.
        name: String,
    },
    /// Runs the coordinator process of a run by hand (what `launch run` starts; for
    /// debugging one process at a time).
    #[command(after_help = "Example (then start its nodes with launch node):
  launch coordinator --run r1 dual-arm --out out")]
    Coordinator(coordinator::process::CoordinatorArgs),
    /// Runs one subsystem node of a run by hand (what `launch run` starts per arm and for
    /// the object; for debugging one node under a debugger or a profiler).
    #[command(after_help = "Example (the coordinator of run r1 waits for it):
  launch node --run r1 --subsystem arm-2")]
    Node(subsystem_node::node::NodeArgs),
    /// Runs the plant process of a closed loop by hand (what `launch mpc` starts: the
    /// stand-in for the robot; docs/processes.md "The plant").
    #[command(after_help = "Example (the coordinator of run r1 runs the loop):
  launch plant --run r1 dual-arm-push --steps 20 --record out/mpc/plant.json")]
    Plant(coordinator::plant_process::PlantArgs),
    /// Runs the agent of this machine for runs placed across hosts: it joins the zenoh
    /// network, relays the runs' services and starts the nodes placed here.
    #[command(after_help = "Examples (README \"More than one machine\"):
  launch host b --listen tcp/10.77.1.2:7447     wait for the other hosts
  launch host c --connect tcp/10.77.1.2:7447    join through host b's agent
  launch host b --listen tls/10.77.1.2:7447 --tls-cert b.pem --tls-key b.key --tls-ca ca.pem")]
    Host(crate::host::HostArgs),
}

impl Command {
    /// Whether this is one process of a run (a role), which sets up its own logging.
    pub fn is_role(&self) -> bool {
        matches!(
            self,
            Command::Coordinator(_) | Command::Node(_) | Command::Plant(_) | Command::Host(_)
        )
    }
}

/// Where the subsystems run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TransportArg {
    /// One process per subsystem over iceoryx2 shared memory (default).
    Iceoryx2,
    /// Every subsystem in this process (threads).
    InProcess,
}

/// Arguments of `launch run`.
#[derive(Debug, Args, Clone)]
pub struct RunArgs {
    /// A built-in scenario (dual-arm, dual-arm-paper, ring-N) or a TOML file.
    #[arg(default_value = "dual-arm")]
    pub scenario: String,
    #[command(flatten)]
    pub coordination: coordinator::cli::CoordinationArgs,
    /// Where the subsystems run.
    #[arg(long, value_enum, default_value_t = TransportArg::Iceoryx2)]
    pub transport: TransportArg,
    /// Output folder for result.json, the CSV files and the figures.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// One line per coordination iteration on stderr: `auto` when stderr is a terminal.
    #[arg(long, value_enum, default_value_t = crate::progress::ProgressArg::Auto)]
    pub progress: crate::progress::ProgressArg,
    #[command(flatten)]
    pub reliability: crate::processes::ReliabilityArgs,
    #[command(flatten)]
    pub guard: crate::guard::GuardArgs,
    #[command(flatten)]
    pub placement: crate::host::PlaceArgs,
    /// Benchmarking only: the nodes answer with zeros at once (the floor of a round).
    #[arg(long, hide = true)]
    pub trivial_nodes: bool,
}

/// Arguments of `launch centralized`.
#[derive(Debug, Args)]
pub struct CentralizedArgs {
    /// A built-in scenario (dual-arm, dual-arm-paper, ring-N) or a TOML file.
    #[arg(default_value = "dual-arm")]
    pub scenario: String,
    /// Use the paper's fixed-step gradient method with this step size instead of Newton.
    #[arg(long)]
    pub gradient_step: Option<f64>,
    /// Iteration budget.
    #[arg(long)]
    pub max_iterations: Option<usize>,
    /// Output folder for result.json, the CSV file and the figures.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
}

impl RunArgs {
    /// The coordination options these arguments select.
    pub fn options(&self) -> CoordinationOptions {
        self.coordination.options()
    }
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    let quiet = cli.quiet;
    match cli.command {
        Some(Command::Centralized(args)) => centralized(args, quiet),
        Some(Command::Scenario { name }) => {
            let s = subsystem_node::scenario::builtin(&name)?;
            print!("{}", s.to_toml()?);
            Ok(ExitCode::SUCCESS)
        }
        Some(Command::Run(args)) => run_hierarchical(args, quiet),
        Some(Command::Compare(args)) => crate::compare::run(args, quiet),
        Some(Command::Mpc(args)) => crate::mpc::run(args, quiet),
        Some(Command::Bench(args)) => crate::bench::run(args, quiet),
        Some(Command::Clean(args)) => crate::clean::run(args, quiet),
        Some(Command::Coordinator(args)) => Ok(coordinator::process::main(&args)),
        Some(Command::Node(args)) => Ok(subsystem_node::node::process::main(&args)),
        Some(Command::Plant(args)) => Ok(coordinator::plant_process::main(&args)),
        Some(Command::Host(args)) => Ok(crate::host::agent::main(&args)),
        None => run_hierarchical(cli.run, quiet),
    }
}

fn centralized(args: CentralizedArgs, quiet: bool) -> Result<ExitCode> {
    let scenario = load_scenario(&args.scenario)?;
    coordinator::machine::guard(&scenario, &Default::default(), Placement::Centralized, 0)?;
    let problem = Problem::new(&scenario);
    prepare_output_dir(&args.out)?;
    let mut options = match args.gradient_step {
        Some(step) => gradient_options(step, 1e-12, 100_000),
        None => default_options(),
    };
    if let Some(m) = args.max_iterations {
        options.max_iterations = m;
    }
    let solution = solve_centralized(&problem, None, &options).context("centralised solve")?;
    let mut result = RunResult::from_centralized(&problem, &solution);
    result.processes.push(ProcessInfo::this_process("launch"));
    write_output(&args.out, "result.json", &result.to_json())?;
    let files = crate::outputs::write_all(&result, &problem, None, &args.out)?;
    if !quiet {
        println!("scenario        {}", result.scenario);
        println!(
            "method          centralized ({})",
            if args.gradient_step.is_some() {
                "paper's gradient method"
            } else {
                "trust-region Newton, exact Hessian"
            }
        );
        println!(
            "status          {} after {} iterations",
            result.status, result.iterations
        );
        println!(
            "J               {:.12}  (arms {:.6}, object {:.6})",
            result.cost, result.cost_split.arms, result.cost_split.object
        );
        println!("gradient norm   {:.3e}", solution.report.gradient_norm);
        println!(
            "Newton step     {:.3e} (relative)",
            solution.report.last_step
        );
        if let Some(c) = solution.conditioning {
            println!(
                "Hessian         eigenvalues {:.3e} .. {:.3e} (condition {:.2e}{})",
                c.min_eigenvalue,
                c.max_eigenvalue,
                c.condition_number(),
                if c.positive_definite() {
                    ", strict local minimum"
                } else {
                    ", NOT positive definite"
                }
            );
        }
        let r = &solution.trajectory.object_positions;
        println!(
            "load moved      {:.4} m (start to end)",
            ((r[r.len() - 1][0] - r[0][0]).powi(2) + (r[r.len() - 1][1] - r[0][1]).powi(2)).sqrt()
        );
        println!("wall time       {:.3} s", result.wall_seconds);
        crate::summary::print_files(&files);
    }
    Ok(if result.converged {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(coordinator::report::EXIT_NOT_CONVERGED)
    })
}

fn run_hierarchical(args: RunArgs, quiet: bool) -> Result<ExitCode> {
    crate::progress::configure(args.progress, quiet);
    match args.transport {
        TransportArg::InProcess => run_in_process(args, quiet),
        TransportArg::Iceoryx2 => crate::processes::run(args, quiet),
    }
}

fn run_in_process(args: RunArgs, quiet: bool) -> Result<ExitCode> {
    let scenario = load_scenario(&args.scenario)?;
    let problem = Problem::new(&scenario);
    let options = args.options();
    options.validate()?;
    coordinator::machine::guard(&scenario, &options, Placement::InProcess, 0)?;
    prepare_output_dir(&args.out)?;
    let kind = options.method.local_kind();
    let mut transport = InProcess::new(&problem, kind, local_options(kind))?;
    let result = coordinate(&problem, &mut transport, &options)?;
    let central = solve_centralized(&problem, None, &default_options())?;
    let mut report =
        RunResult::from_coordination(&problem, &result).with_centralized(&problem, &central);
    report.processes.push(ProcessInfo::this_process("launch"));
    let path = write_output(&args.out, "result.json", &report.to_json())?;
    crate::outputs::finish(&report, &path, &problem, options.tolerance, quiet)?;
    Ok(if report.converged {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(coordinator::report::EXIT_NOT_CONVERGED)
    })
}
