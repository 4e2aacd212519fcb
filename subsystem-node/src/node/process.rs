//! The node process: its command line and its body, shared by the `subsystem-node` binary
//! and `launch node`.
//!
//! Opens the services the coordinator created for this subsystem (waiting for them up to
//! `--wait-seconds`, so a node may start first), registers, and serves rounds with the
//! [`Server`] over the iceoryx2 [`NodeLink`] until `Shutdown`, SIGINT/SIGTERM, the
//! coordinator's death, or `--idle-seconds` without a message. Every wait has a deadline
//! and is woken by iceoryx2 events. When the service ends in an error the process removes
//! the run's shared memory if it is the last one of the run.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use protocol::ipc::{remove_run_leftovers, NodeEvent, NodeLink, NodeOptions, ReceivedPrediction};
use protocol::{Answer, LinkError, PredictionHeader, ProtocolError, RunId, SubsystemId};
use tracing::{debug, info, warn};

use super::server::{End, Link, Server};
use crate::app::seconds;

/// One subsystem of an armada run: solves its local problem each round for the
/// coordinator of the run (over iceoryx2 shared memory).
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// Run id shared with the coordinator (ASCII letters, digits, '-', '_'; at most 32).
    #[arg(long, env = "ARMADA_RUN")]
    pub run: RunId,
    /// Which subsystem this node is: arm-1, arm-2, ..., or object.
    #[arg(long, env = "ARMADA_SUBSYSTEM")]
    pub subsystem: SubsystemId,
    /// Seconds to wait for the coordinator's services to appear (the node may start
    /// first).
    #[arg(long, env = "ARMADA_WAIT_SECONDS", default_value_t = 60.0)]
    pub wait_seconds: f64,
    /// Seconds without any message from the coordinator after which the node gives up.
    #[arg(long, env = "ARMADA_IDLE_SECONDS", default_value_t = 600.0)]
    pub idle_seconds: f64,
    /// How often this node's process was restarted (set by `launch run --restart`).
    #[arg(long, env = "ARMADA_INCARNATION", default_value_t = 0, hide = true)]
    pub incarnation: u32,
}

/// The log filter of a node process when `RUST_LOG` is unset.
pub const DEFAULT_LOG: &str = "warn,subsystem_node=info,protocol=info";

impl Link for NodeLink {
    type Message = ReceivedPrediction;

    fn subsystem(&self) -> SubsystemId {
        NodeLink::subsystem(self)
    }

    fn nonce(&self) -> Option<u64> {
        NodeLink::nonce(self)
    }

    fn wait(&mut self, deadline: Instant) -> Result<Option<NodeEvent>, ProtocolError> {
        NodeLink::wait(self, deadline)
    }

    fn parts<'m>(&self, message: &'m ReceivedPrediction) -> (&'m PredictionHeader, &'m [f64]) {
        (message.header(), message.payload())
    }

    fn set_response_capacity(&mut self, capacity: usize) -> Result<(), ProtocolError> {
        NodeLink::set_response_capacity(self, capacity)
    }

    fn send_ready(&self, setup: Duration) -> Result<(), ProtocolError> {
        NodeLink::send_ready(self, setup)
    }

    fn send_response(&self, answer: Answer<'_>) -> Result<(), ProtocolError> {
        NodeLink::send_response(self, answer)
    }

    fn open_plant(&mut self, plan_len: usize) -> Result<(), ProtocolError> {
        NodeLink::open_plant(self, plan_len)
    }

    fn measurement(&self, step: u64) -> Result<Vec<f64>, ProtocolError> {
        NodeLink::measurement(self, step)
    }

    fn send_plan(&self, step: u64, torques: &[f64]) -> Result<(), ProtocolError> {
        NodeLink::send_plan(self, step, torques)
    }
}

/// The whole node process after its arguments are parsed: logging, [`run`], the error
/// printed once, the exit code (0, or 1 on any error).
pub fn main(args: &NodeArgs) -> ExitCode {
    crate::app::init_tracing(DEFAULT_LOG);
    report(args, run(args))
}

/// The exit code of a node process that ended with `outcome`, its error printed once.
pub fn report(args: &NodeArgs, outcome: Result<()>) -> ExitCode {
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("subsystem-node {}: error: {err:#}", args.subsystem);
            ExitCode::FAILURE
        }
    }
}

/// Runs the node process of `args`.
pub fn run(args: &NodeArgs) -> Result<()> {
    run_with(args, Ok)
}

/// Runs the node process of `args` with its iceoryx2 link wrapped by `wrap` (right after
/// the link opened and registered): how a test build plays a misbehaving node.
pub fn run_with<L: Link>(args: &NodeArgs, wrap: impl FnOnce(NodeLink) -> Result<L>) -> Result<()> {
    let wait = seconds("wait-seconds", args.wait_seconds)?;
    let idle = seconds("idle-seconds", args.idle_seconds)?;
    let (run, id) = (&args.run, args.subsystem);
    debug!(run = %run, subsystem = %id, incarnation = args.incarnation, "node starting");
    let options = NodeOptions {
        open_timeout: wait,
        ..NodeOptions::default()
    };
    // The response shape comes with `Setup`: open with a placeholder capacity and size the
    // publisher once the scenario is known.
    let link = match NodeLink::open(run, id, 1, &options) {
        Ok(link) => link,
        Err(e) => {
            // Opening created the run's management segment: the last process out removes it.
            remove_if_last(run);
            if matches!(e, ProtocolError::Link(LinkError::Interrupted)) {
                info!(subsystem = %id, "termination requested by signal while waiting for the coordinator");
                return Ok(());
            }
            return Err(e).with_context(|| {
                format!(
                    "{id} cannot join run {run} (is its coordinator up, and does its scenario have {id}?)"
                )
            });
        }
    };
    let mut server = Server::new(wrap(link)?, idle);
    let ended = server.serve();
    drop(server);
    if ended.is_err() {
        // The coordinator (which removes the run's leftovers) may be gone: the last process
        // of the run removes them; others still use them.
        remove_if_last(run);
    }
    match ended? {
        End::Shutdown(reason) => info!(subsystem = %id, %reason, "shut down by the coordinator"),
        End::Signal => info!(subsystem = %id, "termination requested by signal"),
    }
    Ok(())
}

/// Removes the run's shared memory unless another process of the run is alive.
fn remove_if_last(run: &RunId) {
    match remove_run_leftovers(run) {
        Ok(_) | Err(LinkError::RunStillAlive { .. }) => {}
        Err(e) => warn!(run = %run, error = %e, "could not remove the run's leftovers"),
    }
}
