//! `launch host NAME`: the agent of one machine. It joins the zenoh network, takes the runs
//! that place subsystems here, relays their services, starts their nodes, and when a run
//! ends (or its coordinator's host drops off) stops them and removes the run's files from
//! this host. Every log line carries the host's name (the span `host{name=...}`).

use std::collections::HashMap;
use std::process::{Child, ExitCode, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use protocol::ipc::{remove_run_leftovers, RelaySide};
use protocol::RunId;
use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;
use tracing::{error, info, info_span, warn};
use zenoh::query::Query;
use zenoh::Wait;

use super::bridge::{Bridge, Sides};
use super::net::{self, NetArgs, Network, Role};
use super::plan::{Answer, RunPlan};
use crate::processes::{node_command, Program};

/// How long the nodes of a run that ended get to exit before SIGTERM, and then SIGKILL.
const NODE_GRACE: Duration = Duration::from_secs(3);
/// How long the services of an offered run wait for its nodes to open them.
const OPEN_DEADLINE: Duration = Duration::from_secs(60);

/// Arguments of `launch host`.
#[derive(Debug, Clone, clap::Args)]
pub struct HostArgs {
    /// This host's name, as `launch run --place SUBSYSTEM=NAME` names it.
    pub name: String,
    /// A zenoh endpoint on which to wait for other hosts (repeatable): `tcp/ADDR:PORT`
    /// or `tls/ADDR:PORT`.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    #[command(flatten)]
    pub net: NetArgs,
}

/// The runs this agent serves: the pids of their nodes (a signal to the agent stops them).
type Runs = Arc<Mutex<HashMap<String, Vec<u32>>>>;

/// `launch host`: runs the agent until SIGINT or SIGTERM.
pub fn main(args: &HostArgs) -> ExitCode {
    subsystem_node::app::init_tracing("warn,launch=info,protocol=info");
    let span = info_span!("host", name = %args.name);
    let _entered = span.enter();
    match agent(args) {
        Ok(code) => code,
        Err(e) => {
            error!("{e:#}");
            eprintln!("launch host {}: error: {e:#}", args.name);
            ExitCode::FAILURE
        }
    }
}

fn agent(args: &HostArgs) -> Result<ExitCode> {
    net::check_host_name(&args.name)?;
    let network = Network::new(&args.listen, &args.net)?;
    if network.is_empty() {
        bail!("give at least one --listen or --connect endpoint");
    }
    // iceoryx2's handler first: signal-hook's calls it too.
    protocol::ipc::install_signal_handler();
    let mut signals =
        Signals::new([SIGINT, SIGTERM]).context("cannot install the SIGINT/SIGTERM handler")?;
    let session = network.open(Role::Agent)?;
    let _token = session
        .liveliness()
        .declare_token(net::host_token(&args.name))
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare this host's liveliness: {e}"))?;
    let runs: Runs = Arc::default();
    let queryable = {
        let (session, runs, name) = (session.clone(), runs.clone(), args.name.clone());
        let span = tracing::Span::current();
        session
            .clone()
            .declare_queryable(net::host_runs(&args.name))
            .callback(move |query| {
                let _entered = span.enter();
                take_offer(&session, &name, &runs, &query);
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot take runs: {e}"))?
    };
    info!(listen = ?args.listen, connect = ?args.net.connect, zid = %session.zid(), "host agent up");
    let signal = signals.forever().next().unwrap_or(SIGTERM);
    info!(signal, "stopping: every run on this host ends");
    drop(queryable);
    stop_all(&runs);
    let _ = session.close().wait();
    Ok(ExitCode::from(128 + u8::try_from(signal).unwrap_or(0)))
}

/// Answers one offered run: accepted (its relay and nodes started) or refused, and why.
fn take_offer(session: &zenoh::Session, host: &str, runs: &Runs, query: &Query) {
    let answer = match query.payload().map(|p| p.to_bytes()) {
        None => Answer::Refused("the offer has no plan".into()),
        Some(bytes) => {
            match RunPlan::decode(&bytes).and_then(|plan| start_run(session, host, runs, plan)) {
                Ok(()) => Answer::Accepted,
                Err(e) => {
                    warn!(error = %format!("{e:#}"), "run refused");
                    Answer::Refused(format!("{e:#}"))
                }
            }
        }
    };
    let body = serde_json::to_vec(&answer).unwrap_or_default();
    if let Err(e) = query.reply(query.key_expr().clone(), body).wait() {
        warn!(error = %e, "could not answer an offered run");
    }
}

/// Starts the relay and the nodes of `plan` on this host, and a thread that ends the run.
fn start_run(session: &zenoh::Session, host: &str, runs: &Runs, plan: RunPlan) -> Result<()> {
    let run = RunId::new(&plan.run)?;
    {
        let mut live = runs.lock().unwrap_or_else(|p| p.into_inner());
        if live.contains_key(run.as_str()) {
            bail!("run {run} is on this host already");
        }
        live.insert(run.to_string(), Vec::new());
    }
    let started = (|| {
        let sides = Sides {
            hosts: vec![host.to_owned(); plan.subsystems.len()],
            relayed: plan.subsystems.clone(),
        };
        let bridge = Bridge::start(
            session,
            &run,
            RelaySide::ForCoordinator,
            sides,
            Instant::now() + OPEN_DEADLINE,
        )?;
        match spawn_nodes(&run, &plan) {
            Ok(children) => Ok((bridge, children)),
            Err(e) => {
                end_run(&run, bridge, Vec::new(), false);
                Err(e)
            }
        }
    })();
    let (bridge, children) = match started {
        Ok(x) => x,
        Err(e) => {
            runs.lock()
                .unwrap_or_else(|p| p.into_inner())
                .remove(run.as_str());
            return Err(e);
        }
    };
    runs.lock().unwrap_or_else(|p| p.into_inner()).insert(
        run.to_string(),
        children.iter().map(|(_, c)| c.id()).collect(),
    );
    info!(run = %run, coordinator_host = %plan.coordinator_host, "run accepted");
    let runs = runs.clone();
    let span = tracing::Span::current();
    std::thread::Builder::new()
        .name(format!("run-{run}"))
        .spawn(move || {
            let _entered = span.enter();
            end_run(&run, bridge, children, true);
            runs.lock()
                .unwrap_or_else(|p| p.into_inner())
                .remove(run.as_str());
        })?;
    Ok(())
}

/// Starts the nodes of `plan`; on a failure stops the ones started.
fn spawn_nodes(run: &RunId, plan: &RunPlan) -> Result<Vec<(String, Child)>> {
    let program = Program::node()?;
    let mut children = Vec::new();
    for r in &plan.subsystems {
        let name = r.subsystem.to_string();
        if plan.by_hand.contains(&r.subsystem) {
            info!(run = %run, subsystem = %name, "waiting for the node started by hand: launch node --run {run} --subsystem {name}");
            continue;
        }
        let mut c = node_command(&program, run, &name, &plan.rust_log, 0);
        match c.stdin(Stdio::null()).spawn() {
            Ok(child) => {
                info!(run = %run, subsystem = %name, pid = child.id(), "node started");
                children.push((name, child));
            }
            Err(e) => {
                stop_children(&mut children);
                return Err(e).with_context(|| format!("cannot start node {name}"));
            }
        }
    }
    Ok(children)
}

/// Waits for the run to end on this host (every node gone, or the coordinator's side),
/// stops what is left and removes the run's files.
fn end_run(run: &RunId, bridge: Bridge, mut children: Vec<(String, Child)>, wait: bool) {
    let mut told_at = None;
    while wait && !bridge.wait_end(Duration::from_secs(1)) {
        // A node to be started by hand that never came keeps the relay open.
        if bridge.told_to_end() {
            let at = *told_at.get_or_insert_with(Instant::now);
            if at.elapsed() > NODE_GRACE {
                info!(run = %run, "the run ended; no node left to wait for");
                break;
            }
        }
    }
    stop_children(&mut children);
    if let Err(e) = bridge.stop() {
        warn!(run = %run, error = %format!("{e:#}"), "relay ended with an error");
    }
    match remove_run_leftovers(run) {
        Ok(_) => info!(run = %run, "run ended; its files are removed from this host"),
        Err(e) => warn!(run = %run, error = %e, "could not remove the run's files"),
    }
}

/// Waits [`NODE_GRACE`] for the nodes to exit, then SIGTERM, then SIGKILL.
fn stop_children(children: &mut [(String, Child)]) {
    for (signal, last) in [
        (None, false),
        (Some(rustix::process::Signal::TERM), false),
        (None, true),
    ] {
        if let Some(sig) = signal {
            for (_, c) in children.iter() {
                let _ = rustix::process::kill_process(rustix::process::Pid::from_child(c), sig);
            }
        }
        let deadline = Instant::now() + NODE_GRACE;
        while children
            .iter_mut()
            .any(|(_, c)| matches!(c.try_wait(), Ok(None)))
            && Instant::now() < deadline
        {
            // Bounded: nodes exit within milliseconds of their Shutdown.
            std::thread::sleep(Duration::from_millis(20));
        }
        if last {
            for (name, c) in children.iter_mut() {
                if matches!(c.try_wait(), Ok(None)) {
                    warn!(subsystem = %name, "node did not stop; killing it");
                    let _ = c.kill();
                    let _ = c.wait();
                }
            }
        }
    }
    for (name, c) in children.iter_mut() {
        if let Ok(Some(status)) = c.try_wait() {
            info!(subsystem = %name, %status, "node exited");
        }
    }
}

/// On a signal to the agent: SIGTERM to every node it started, then a bounded wait for
/// the runs to end.
fn stop_all(runs: &Runs) {
    let pids: Vec<u32> = runs
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .values()
        .flatten()
        .copied()
        .collect();
    for pid in pids {
        if let Some(pid) = rustix::process::Pid::from_raw(pid as i32) {
            let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
        }
    }
    let deadline = Instant::now() + NODE_GRACE * 3;
    while !runs.lock().unwrap_or_else(|p| p.into_inner()).is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    // Runs that did not end in time: their files go with the agent.
    for run in runs.lock().unwrap_or_else(|p| p.into_inner()).keys() {
        if let Ok(run) = RunId::new(run) {
            let _ = remove_run_leftovers(&run);
        }
    }
}
