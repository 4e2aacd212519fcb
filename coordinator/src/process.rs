//! The coordinator process: its command line and its body, shared by the `coordinator`
//! binary and `launch coordinator` (feature `process`).
//!
//! Creates the run's services for every subsystem of the scenario, waits for each node to
//! register (with a deadline; the error names the missing ones), sends `Setup`, runs the
//! coordination loop over iceoryx2, tells the nodes to shut down, solves the centralised
//! problem in-process and writes `DIR/result.json`. Exit status: 0 converged, 3 ran but
//! did not converge, 1 error.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use protocol::ipc::{
    live_nodes, remove_run_leftovers, CoordinatorLink, CoordinatorOptions, NodeSpec,
};
use protocol::{IpcKind, LinkError, ProtocolError, Ready, Register, RunId};
use subsystem_node::app::{load_scenario, prepare_output_dir, seconds};
use subsystem_node::model::Problem;
use subsystem_node::node::codec::node_specs;
use subsystem_node::scenario::Scenario;
use subsystem_node::settings::NodeSettings;
use tracing::{info, warn};

use crate::centralized::{default_options, solve_centralized};
use crate::coordination::{coordinate, CoordinationOptions};
use crate::ipc_transport::{Iceoryx2Transport, RestartPolicy};
use crate::report::{peak_rss_kb, ProcessInfo, RunResult};
use crate::resources::Placement;
use crate::transport::Transport;

/// The log filter of a coordinator process when `RUST_LOG` is unset.
pub const DEFAULT_LOG: &str = "warn,coordinator=info,protocol=info";

/// The coordinator of an armada run: predicts the subsystems' interactions and prices
/// and collects their answers over iceoryx2 shared memory until the prediction error
/// converges.
#[derive(Debug, Clone, clap::Args)]
pub struct CoordinatorArgs {
    /// Run id shared with the nodes (ASCII letters, digits, '-', '_'; at most 32).
    #[arg(long, env = "ARMADA_RUN")]
    pub run: RunId,
    /// A built-in scenario (dual-arm, dual-arm-paper, ring-N) or a TOML file.
    #[arg(default_value = "dual-arm")]
    pub scenario: String,
    #[command(flatten)]
    pub coordination: crate::cli::CoordinationArgs,
    /// Every coordination setting as the JSON of `CoordinationOptions` (what `launch`
    /// passes); replaces --method, --depth, --krylov, --omega, --tolerance,
    /// --max-iterations and --max-seconds.
    #[arg(long, env = "ARMADA_OPTIONS_JSON")]
    pub options_json: Option<String>,
    /// Seconds to wait for every node to register.
    #[arg(long, env = "ARMADA_WAIT_SECONDS", default_value_t = 60.0)]
    pub wait_seconds: f64,
    /// Seconds to wait for the responses of one round (a node alive but not answering is
    /// caught by this deadline).
    #[arg(long, env = "ARMADA_ROUND_SECONDS", default_value_t = 30.0)]
    pub round_seconds: f64,
    /// Restarts allowed per node: a node process that dies is waited for (up to
    /// --wait-seconds) to be respawned by a supervisor (`launch run --restart N`), gets
    /// `Setup` and the current predictions again, and the run goes on. 0: a death ends
    /// the run.
    #[arg(long, env = "ARMADA_RESTARTS", default_value_t = 0)]
    pub restarts: u32,
    /// Benchmarking only: the nodes answer every request with zeros at once (the floor
    /// of a round); the run cannot converge.
    #[arg(long, hide = true)]
    pub trivial_nodes: bool,
    /// Run the closed loop of docs/model.md "Receding horizon" with these settings (the
    /// JSON of `ClosedLoopOptions`, what `launch mpc` passes) against the run's plant
    /// process, and write `DIR/loop.json` instead of `result.json`.
    #[arg(long, env = "ARMADA_CLOSED_LOOP_JSON")]
    pub closed_loop_json: Option<String>,
    /// With --closed-loop-json: the plant is paced by the wall clock with this period
    /// (s); plan the newest measurement each time, as soon as the last plan is committed.
    #[arg(long, requires = "closed_loop_json")]
    pub pace_period: Option<f64>,
    /// Output folder for result.json.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
}

impl CoordinatorArgs {
    /// The coordination options: `--options-json` if given, else the flags.
    pub fn options(&self) -> Result<CoordinationOptions> {
        if let Some(json) = &self.options_json {
            return serde_json::from_str(json).context("--options-json");
        }
        Ok(self.coordination.options())
    }
}

/// The whole coordinator process after its arguments are parsed: logging, [`run`], the
/// error printed once, the exit code (0 converged, 3 not converged, 1 error).
pub fn main(args: &CoordinatorArgs) -> ExitCode {
    subsystem_node::app::init_tracing(DEFAULT_LOG);
    match run(args) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("coordinator: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// Runs the coordinator process of `args`.
pub fn run(args: &CoordinatorArgs) -> Result<ExitCode> {
    let t0 = Instant::now();
    seconds("wait-seconds", args.wait_seconds)?;
    seconds("round-seconds", args.round_seconds)?;
    let scenario = load_scenario(&args.scenario)?;
    let problem = Problem::new(&scenario);
    let options = args.options()?;
    options.validate()?;
    crate::machine::guard(&scenario, &options, Placement::Coordinator, usize::MAX)?;
    prepare_output_dir(&args.out)?;
    if let Some(json) = &args.closed_loop_json {
        let loop_options = serde_json::from_str(json).context("--closed-loop-json")?;
        return crate::process_loop::run(args, &scenario, &options, &loop_options);
    }
    let mut node_settings = NodeSettings::for_kind(options.method.local_kind());
    node_settings.trivial = args.trivial_nodes;
    let Connected {
        mut transport,
        registered,
        ready,
    } = connect(args, &scenario, &problem, node_settings)?;
    let run = &args.run;
    info!(run = %run, method = options.method.name(), "all nodes registered; coordinating");

    let outcome = coordinate(&problem, &mut transport, &options);
    let reason = match &outcome {
        Ok(r) => format!("coordination {}", r.reason),
        Err(e) => format!("coordinator error: {e}"),
    };
    // Peak memory of every process, read while the nodes are still alive.
    let peaks = node_peaks(&registered);
    let own_peak = peak_rss_kb(None);
    transport.shutdown(&reason);
    for r in transport.restarts() {
        info!(subsystem = %r.subsystem, round = r.round, pid = r.pid, "node was restarted");
    }
    drop(transport);
    if outcome.is_err() {
        // The nodes got Shutdown (and a dead one was reaped): clean up before failing. A
        // hung node may never leave; the supervisor stops it and removes the rest.
        remove_leftovers(run, Duration::from_millis(500));
    }
    let result = outcome.context("coordination over iceoryx2")?;

    let central =
        solve_centralized(&problem, None, &default_options()).context("centralised solve")?;
    let mut report =
        RunResult::from_coordination(&problem, &result).with_centralized(&problem, &central);
    report.processes = process_infos(&registered, &ready, &peaks, own_peak);
    report.wall_seconds = t0.elapsed().as_secs_f64();
    let path = args.out.join("result.json");
    std::fs::write(&path, report.to_json())
        .with_context(|| format!("cannot write {}", path.display()))?;
    info!(
        status = %report.status,
        iterations = report.iterations,
        cost = report.cost,
        centralized_cost = report.centralized_cost.unwrap_or(f64::NAN),
        path = %path.display(),
        "wrote result"
    );
    remove_leftovers(run, Duration::from_secs(2));
    Ok(if report.converged {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(crate::report::EXIT_NOT_CONVERGED)
    })
}

/// The nodes of a run, registered and set up.
pub(crate) struct Connected {
    /// The transport to them.
    pub(crate) transport: Iceoryx2Transport,
    /// Their registrations (pids).
    pub(crate) registered: Vec<Register>,
    /// Their `Ready` (setup times).
    pub(crate) ready: Vec<Ready>,
}

/// Creates the services of the run of `args`, waits for every node to register, sends
/// `Setup` (the scenario and `node_settings`) and waits until each is ready. On an error
/// the nodes that came are told to stop and the run's files are removed.
pub(crate) fn connect(
    args: &CoordinatorArgs,
    scenario: &Scenario,
    problem: &Problem,
    node_settings: NodeSettings,
) -> Result<Connected> {
    let wait = seconds("wait-seconds", args.wait_seconds)?;
    let round = seconds("round-seconds", args.round_seconds)?;
    let scenario_toml = scenario
        .to_toml()
        .context("cannot write the scenario for the nodes")?;
    let settings = node_settings.encode();
    let run = &args.run;

    let specs = node_specs(problem);
    let link_options = CoordinatorOptions {
        control_max_bytes: (scenario_toml.len() + settings.len() + 4096)
            .max(CoordinatorOptions::default().control_max_bytes),
        ..CoordinatorOptions::default()
    };
    let link = create_link(run, &specs, &link_options)?;
    let mut transport = Iceoryx2Transport::new(link, problem, round).with_restarts(RestartPolicy {
        max_per_node: args.restarts,
        wait,
        scenario_toml: scenario_toml.clone(),
        settings: settings.clone(),
    });
    let names: Vec<String> = specs.iter().map(|s| s.subsystem.to_string()).collect();
    info!(run = %run, scenario = %scenario.name, nodes = ?names, "waiting for the nodes to register");
    let registered = transport
        .wait_registrations(wait)
        .with_context(|| {
            format!(
                "waiting up to {} s for the nodes of run {run} to register",
                wait.as_secs_f64()
            )
        })
        .and_then(|registered| {
            for spec in &specs {
                transport
                    .link()
                    .send_setup(spec.subsystem, &scenario_toml, &settings)
                    .with_context(|| format!("sending Setup to {}", spec.subsystem))?;
            }
            // The coordination, and its clock, start when every node is set up.
            let subsystems: Vec<_> = specs.iter().map(|s| s.subsystem).collect();
            let ready = transport
                .link()
                .wait_ready_of(&subsystems, Instant::now() + wait)
                .with_context(|| {
                    format!(
                        "waiting up to {} s for the nodes of run {run} to finish their setup",
                        wait.as_secs_f64()
                    )
                })?;
            Ok((registered, ready))
        });
    let (registered, ready) = match registered {
        Ok(r) => r,
        Err(e) => {
            // Tell the nodes that did come, then remove what the run created.
            transport.shutdown(&format!("coordinator error: {e:#}"));
            drop(transport);
            remove_leftovers(run, Duration::from_millis(500));
            return Err(e);
        }
    };
    Ok(Connected {
        transport,
        registered,
        ready,
    })
}

/// The coordinator (with its peak memory `own_peak`) and every registered node (with
/// its peak memory from `peaks`, by pid, and its setup time from `ready`).
pub(crate) fn process_infos(
    registered: &[Register],
    ready: &[Ready],
    peaks: &[(u32, Option<u64>)],
    own_peak: Option<u64>,
) -> Vec<ProcessInfo> {
    let mut out = vec![ProcessInfo {
        name: "coordinator".into(),
        pid: std::process::id(),
        peak_rss_kb: own_peak,
        setup_seconds: None,
    }];
    out.extend(registered.iter().map(|r| {
        ProcessInfo {
            name: r.subsystem.to_string(),
            pid: r.pid,
            peak_rss_kb: peaks
                .iter()
                .find(|(p, _)| *p == r.pid)
                .and_then(|(_, k)| *k),
            setup_seconds: ready
                .iter()
                .find(|s| s.subsystem == r.subsystem)
                .map(|s| s.setup_micros as f64 * 1e-6),
        }
    }));
    out
}

/// The peak memory of every registered node, by pid (read while they are alive).
pub(crate) fn node_peaks(registered: &[Register]) -> Vec<(u32, Option<u64>)> {
    registered
        .iter()
        .map(|r| (r.pid, peak_rss_kb(Some(r.pid))))
        .collect()
}

/// Creates the services of `run` once it is ours ([`claim_run`]). Services of a dead run
/// with the same id may still be being removed (by this process's scan or a node's): a
/// short, bounded retry while no coordinator of the run lives.
fn create_link(
    run: &RunId,
    specs: &[NodeSpec],
    options: &CoordinatorOptions,
) -> Result<CoordinatorLink> {
    claim_run(run)?;
    let retry_until = Instant::now() + Duration::from_secs(3);
    loop {
        match CoordinatorLink::create(run, specs, options) {
            Ok(link) => return Ok(link),
            Err(ProtocolError::Link(LinkError::Ipc {
                kind: IpcKind::AlreadyExists,
                ..
            })) if Instant::now() < retry_until => {
                std::thread::sleep(Duration::from_millis(50));
                claim_run(run)?;
            }
            Err(e @ ProtocolError::Link(LinkError::Interrupted)) => {
                return Err(e).with_context(|| format!("creating the services of run {run}"))
            }
            Err(e) => {
                return Err(e).with_context(|| {
                    format!(
                        "cannot create the services of run {run} (is the run id already in use?)"
                    )
                })
            }
        }
    }
}

/// Makes sure `run` is ours: refuses it while a coordinator of the run is alive. Listing
/// the run's nodes also reaps the dead ones of an earlier run with the same id, whose
/// stale services would otherwise be in the way (nodes already waiting are fine).
fn claim_run(run: &RunId) -> Result<()> {
    if live_nodes(run).iter().any(|n| n == "coordinator") {
        anyhow::bail!(
            "run id {run} is already in use: a coordinator of that run is alive (pick another --run / ARMADA_RUN)"
        );
    }
    Ok(())
}

/// Removes the run's shared-memory leftovers once the nodes (told to shut down) are gone;
/// gives up quietly after a short while (the last node out, or `launch`, removes them).
pub(crate) fn remove_leftovers(run: &RunId, patience: Duration) {
    let deadline = Instant::now() + patience;
    loop {
        match remove_run_leftovers(run) {
            Ok(_) => return,
            Err(LinkError::RunStillAlive { alive, .. }) if Instant::now() < deadline => {
                // Nodes exit within milliseconds of Shutdown: a short, bounded retry.
                let _ = alive;
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(LinkError::RunStillAlive { alive, .. }) => {
                info!(run = %run, alive, "nodes still up; they remove the run's leftovers");
                return;
            }
            Err(e) => {
                warn!(run = %run, error = %e, "could not remove the run's leftovers");
                return;
            }
        }
    }
}
