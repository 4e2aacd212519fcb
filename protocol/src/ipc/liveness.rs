//! Liveness: listing the run's iceoryx2 nodes, telling live processes from dead ones, and
//! removing the stale resources of the dead.
//!
//! One death is one log line: of all the processes that find a dead node, only the one that
//! removes its resources says so; the others (another process was faster, or is at it)
//! log at debug level.

use iceoryx2::node::{NodeCleanupFailure, NodeView};
use iceoryx2::prelude::*;
use tracing::{debug, warn};

use super::{logging, Svc};
use crate::naming::{run_config, RunId};

/// An iceoryx2 node of the run: its name and the pid of its process (0 if unknown).
pub(super) type NodeEntry = (String, u32);

/// What one listing of the run's iceoryx2 nodes found.
#[derive(Debug, Default)]
pub(super) struct Scan {
    /// Dead nodes (their stale resources now removed, when they could be).
    pub(super) dead: Vec<NodeEntry>,
    /// Nodes whose process is alive.
    pub(super) alive: Vec<NodeEntry>,
}

impl Scan {
    /// Whether the process `pid` registered as `name` is gone: no live node of that
    /// process has that name (one process may hold the nodes of several subsystems: a
    /// relay's stand-ins, `relay`). Without a pid (not registered yet): whether a dead node
    /// of that name was found and none is alive.
    pub(super) fn is_gone(&self, name: &str, pid: Option<u32>) -> bool {
        match pid {
            // A node whose details are unreadable counts by its pid alone.
            Some(pid) => !self
                .alive
                .iter()
                .any(|(n, p)| *p == pid && (n == name || n.is_empty())),
            None => {
                self.dead.iter().any(|(n, _)| n == name)
                    && !self.alive.iter().any(|(n, _)| n == name)
            }
        }
    }

    /// Whether a dead node of this name was found.
    pub(super) fn found_dead(&self, name: &str) -> bool {
        self.dead.iter().any(|(n, _)| n == name)
    }

    /// Whether a node of this name belongs to a live process.
    pub(super) fn found_alive(&self, name: &str) -> bool {
        self.alive.iter().any(|(n, _)| n == name)
    }
}

fn node_pid(view: &impl NodeView) -> u32 {
    view.id()
        .pid::<Svc>()
        .map(|p| u32::try_from(p.value()).unwrap_or(0))
        .unwrap_or(0)
}

fn node_name(view: &impl NodeView) -> Option<String> {
    view.details()
        .as_ref()
        .map(|d| d.name().as_str().to_owned())
}

/// Whether a process with this pid runs on this host: it exists and is not a zombie. A
/// process that died stays a zombie until its parent reaps it (`launch` may take up to a
/// second to); taken for alive, a SIGKILLed coordinator went unnoticed by its nodes that long.
fn process_alive(pid: u32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // The state follows the command name, which is in parentheses and may contain any byte.
    let state = stat
        .rfind(')')
        .and_then(|end| stat[end + 1..].trim_start().chars().next());
    !matches!(state, Some('Z' | 'X') | None)
}

/// Lists the run's iceoryx2 nodes (`config` is the run's) and removes the stale resources
/// of dead ones.
pub(super) fn scan_nodes(config: &Config) -> Scan {
    logging::install(None);
    let mut scan = Scan::default();
    let listed = Node::<Svc>::list(config, |state| {
        match state {
            NodeState::Dead(view) => {
                let pid = node_pid(&view);
                // A node that another process is still creating is listed as dead while
                // its process lives (seen when the 66 processes of ring-64 start at once:
                // live arms of the same run, with and without their details written): not
                // stale, so not removed. (A dead node whose pid was reused meanwhile waits
                // for a later scan or `launch clean`.)
                if pid != 0 && process_alive(pid) {
                    debug!(pid, "iceoryx2 node still being created, skipped");
                    return CallbackProgression::Continue;
                }
                let name = reap(view, pid);
                scan.dead.push((name, pid));
            }
            NodeState::Alive(view) => {
                scan.alive
                    .push((node_name(&view).unwrap_or_default(), node_pid(&view)));
            }
            _ => {}
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        warn!(error = ?e, "could not list iceoryx2 nodes");
    }
    scan
}

/// Removes the stale resources of the dead node `view` (of process `pid`) and returns its
/// name ("" if its details are unreadable).
fn reap(view: iceoryx2::node::DeadNodeView<Svc>, pid: u32) -> String {
    let Some(name) = node_name(&view) else {
        // Its process died while creating it, before it wrote its details: it never joined
        // a service, so only its files are left, and they go with the run's files (see
        // `cleanup`). iceoryx2 would clean it with its global config, not the run's.
        debug!(
            pid,
            "dead iceoryx2 node without details; its files go with the run's"
        );
        return String::new();
    };
    match view.try_remove_stale_resources() {
        Ok(()) => {
            warn!(node = %name, pid, "found a dead iceoryx2 node and removed its stale resources")
        }
        Err(
            NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode
            | NodeCleanupFailure::ResourcesAlreadyCleanedUp,
        ) => debug!(node = %name, pid, "dead iceoryx2 node, being removed by another process"),
        Err(e) => {
            warn!(node = %name, pid, error = ?e, "found a dead iceoryx2 node but could not remove its stale resources")
        }
    }
    name
}

/// The iceoryx2 node names of the run that belong to live processes (`coordinator`,
/// `arm-1`, ..., `object`). Dead ones are reaped first. A coordinator uses it to refuse a
/// run id that is already in use.
pub fn live_nodes(run: &RunId) -> Vec<String> {
    scan_nodes(&run_config(run))
        .alive
        .into_iter()
        .map(|(n, _)| n)
        .collect()
}

/// How many iceoryx2 nodes of the run belong to live processes, found without removing
/// anything (a dry run; [`live_nodes`] reaps the dead first).
pub fn count_live_nodes(run: &RunId) -> usize {
    logging::install(None);
    let mut alive = 0;
    let listed = Node::<Svc>::list(&run_config(run), |state| {
        if let NodeState::Alive(_) = state {
            alive += 1;
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        warn!(error = ?e, "could not list iceoryx2 nodes");
    }
    alive
}
