//! `launch run --place SUBSYSTEM=HOST --connect ENDPOINT`: the coordinator's side of a
//! run whose subsystems sit on other hosts. `launch` joins the network itself (a zenoh
//! peer of the agent at ENDPOINT: the agent of its own machine inside the run), offers
//! each host its subsystems, relays their services while the run's local processes run,
//! and stops the relay before the run's files are removed.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use protocol::ipc::{RelaySide, Relayed};
use protocol::{RunId, SubsystemId, PROTOCOL_VERSION};
use subsystem_node::model::Problem;
use subsystem_node::node::codec::node_specs;
use tracing::info;

use super::bridge::{Bridge, Sides};
use super::net::{self, NetArgs, Network, Role};
use super::plan::{self, RunPlan};

/// How long the relay waits for the coordinator's services.
const OPEN_DEADLINE: Duration = Duration::from_secs(60);

/// The placement options of `launch run` and `launch mpc`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct PlaceArgs {
    /// Run SUBSYSTEM's node on host HOST (repeatable; `arm-2=b`), whose `launch host HOST`
    /// agent is on the network that --connect reaches. Everything else runs here.
    #[arg(long = "place", value_name = "SUBSYSTEM=HOST")]
    pub place: Vec<String>,
    /// Do not start SUBSYSTEM's node (placed with --place) on its host: start it there by
    /// hand, `launch node --run RUN --subsystem SUBSYSTEM` (launch prints the run id).
    #[arg(long = "by-hand", value_name = "SUBSYSTEM")]
    pub by_hand: Vec<String>,
    /// The name of this host in the run's logs and plans.
    #[arg(long, value_name = "NAME", default_value = "coordinator")]
    pub host_name: String,
    #[command(flatten)]
    pub net: NetArgs,
}

/// Where each subsystem runs: the checked `--place` options.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Placement {
    /// Subsystems placed on other hosts, with their host, in the order given.
    pub remote: Vec<(SubsystemId, String)>,
    /// Those of them started by hand.
    pub by_hand: Vec<SubsystemId>,
}

impl PlaceArgs {
    /// Checks the options against the scenario's subsystems, before anything starts.
    pub fn placement(&self, problem: &Problem) -> Result<Placement> {
        let mut remote: Vec<(SubsystemId, String)> = Vec::new();
        for p in &self.place {
            let Some((s, host)) = p.split_once('=') else {
                bail!("--place {p}: write SUBSYSTEM=HOST, e.g. --place arm-2=b");
            };
            let subsystem: SubsystemId = s
                .parse()
                .with_context(|| format!("--place {p}: {s:?} is not a subsystem name"))?;
            let exists = match subsystem {
                SubsystemId::Arm(i) => i.get() as usize <= problem.arm_count(),
                SubsystemId::Object => true,
            };
            if !exists {
                bail!(
                    "--place {p}: the scenario has no {subsystem} (arms 1 to {})",
                    problem.arm_count()
                );
            }
            net::check_host_name(host).with_context(|| format!("--place {p}"))?;
            if remote.iter().any(|(x, _)| *x == subsystem) {
                bail!("--place {p}: {subsystem} is placed twice");
            }
            if host == self.host_name {
                continue;
            }
            remote.push((subsystem, host.to_owned()));
        }
        let mut by_hand = Vec::new();
        for s in &self.by_hand {
            let subsystem: SubsystemId = s
                .parse()
                .with_context(|| format!("--by-hand {s}: not a subsystem name"))?;
            if !remote.iter().any(|(x, _)| *x == subsystem) {
                bail!("--by-hand {s}: place it on another host with --place {s}=HOST");
            }
            by_hand.push(subsystem);
        }
        net::check_host_name(&self.host_name).context("--host-name")?;
        if !remote.is_empty() && self.net.connect.is_empty() {
            bail!("--place needs --connect ENDPOINT: the zenoh endpoint of a host agent (launch host)");
        }
        if remote.is_empty() && !self.net.connect.is_empty() {
            bail!("--connect is for runs placed on other hosts: give --place SUBSYSTEM=HOST");
        }
        Ok(Placement { remote, by_hand })
    }
}

impl Placement {
    /// Whether subsystem `name` runs on another host.
    pub fn is_remote(&self, name: &str) -> bool {
        self.remote.iter().any(|(s, _)| s.to_string() == name)
    }
}

/// The coordinator's side of a placed run, while it runs.
#[derive(Debug)]
pub struct Placed {
    bridge: Option<Bridge>,
    run: RunId,
    _session: zenoh::Session,
    lost: Arc<Mutex<Vec<String>>>,
}

impl Placed {
    /// Joins the network, starts the relay of the remote subsystems and offers each host
    /// its subsystems; `plan_len` (a closed loop: an arm's plan) relays the plant's
    /// services of each too. `None` without remote subsystems.
    pub fn start(
        args: &PlaceArgs,
        placement: &Placement,
        run: &RunId,
        problem: &Problem,
        rust_log: &str,
        plan_len: Option<usize>,
    ) -> Result<Option<Self>> {
        if placement.remote.is_empty() {
            return Ok(None);
        }
        let network = Network::new(&[], &args.net)?;
        // iceoryx2's handler first: launch's own (signal-hook) calls it too.
        protocol::ipc::install_signal_handler();
        let session = network.open(Role::Run)?;
        let specs = node_specs(problem);
        let relayed: Vec<Relayed> = placement
            .remote
            .iter()
            .map(|(s, _)| {
                let spec = specs
                    .iter()
                    .find(|x| x.subsystem == *s)
                    .expect("checked subsystem");
                Relayed {
                    subsystem: *s,
                    request_len: spec.prediction.payload_len().unwrap_or(1),
                    response_len: spec.response.payload_len().unwrap_or(1),
                    plan_len: plan_len.map(|n| match s {
                        SubsystemId::Arm(_) => n,
                        SubsystemId::Object => 0,
                    }),
                }
            })
            .collect();
        let sides = Sides {
            relayed: relayed.clone(),
            hosts: placement.remote.iter().map(|(_, h)| h.clone()).collect(),
        };
        let bridge = Bridge::start(
            &session,
            run,
            RelaySide::ForNodes,
            sides,
            Instant::now() + OPEN_DEADLINE,
        )?;
        let mut hosts: Vec<&str> = placement.remote.iter().map(|(_, h)| h.as_str()).collect();
        hosts.sort_unstable();
        hosts.dedup();
        for host in hosts {
            let plan = RunPlan {
                protocol_version: PROTOCOL_VERSION,
                run: run.to_string(),
                coordinator_host: args.host_name.clone(),
                subsystems: relayed
                    .iter()
                    .zip(&placement.remote)
                    .filter(|(_, (_, h))| h == host)
                    .map(|(r, _)| *r)
                    .collect(),
                rust_log: rust_log.to_owned(),
                by_hand: placement.by_hand.clone(),
            };
            let offered = plan::offer(&session, host, &plan).and_then(|()| {
                // A signal now (iceoryx2's handler is the only one yet) stops the run here.
                if protocol::ipc::termination_requested() {
                    anyhow::bail!("interrupted by a signal while offering the run to its hosts");
                }
                Ok(())
            });
            if let Err(e) = offered {
                let _ = bridge.stop();
                // The relay's nodes made the run's files; nothing else will remove them.
                let _ = protocol::ipc::remove_run_leftovers(run);
                return Err(e);
            }
            info!(run = %run, host, "host took its subsystems");
        }
        for s in &placement.by_hand {
            let host = &placement
                .remote
                .iter()
                .find(|(x, _)| x == s)
                .expect("checked")
                .1;
            eprintln!(
                "launch: start {s} on host {host} by hand: launch node --run {run} --subsystem {s}"
            );
        }
        Ok(Some(Self {
            lost: bridge.losses(),
            bridge: Some(bridge),
            run: run.clone(),
            _session: session,
        }))
    }

    /// Stops the relay (before the run's files are removed).
    pub fn stop(&mut self) {
        if let Some(b) = self.bridge.take() {
            if let Err(e) = b.stop() {
                tracing::warn!(error = %format!("{e:#}"), "relay ended with an error");
            }
        }
    }

    /// What was lost on other hosts, one phrase each (`arm-2 on host b: ...`).
    pub fn losses(&self) -> Vec<String> {
        self.lost.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

impl Drop for Placed {
    /// A run that ended before `launch`'s own cleanup (an error on the way): the relay
    /// stops and the run's files on this host go.
    fn drop(&mut self) {
        if self.bridge.is_some() {
            self.stop();
            let _ = protocol::ipc::remove_run_leftovers(&self.run);
        }
    }
}
