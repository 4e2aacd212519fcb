//! The resource guard's arithmetic: what a run of a scenario will hold in memory, process
//! by process, and the two rules that refuse a run before it starts (pure: the binaries
//! read the machine's available memory, see [`crate::machine`], and pass it in).
//!
//! - **Memory.** A run is refused when what its processes hold at once (estimated from the
//!   scenario's sizes, [`subsystem_node::memory`]) exceeds the machine's available memory;
//!   the error names the largest process, its largest part, the scenario fields it grows
//!   with and both numbers.
//! - **Processes.** A run over processes starts one per arm and one for the object; more
//!   than [`DEFAULT_MAX_PROCESSES`] (or the binary's `--max-processes`) on one machine are
//!   refused: a thousand processes on a few cores fit in memory but make no useful run.
//!
//! The estimates are upper bounds, calibrated against measured peak resident memory
//! (`tests/tests/resources.rs`, and the table in ARCHITECTURE.md).

use subsystem_node::local::{LocalKind, Subsystem};
use subsystem_node::memory::{self, Estimate, Sizes};
use subsystem_node::scenario::Scenario;

use crate::coordination::CoordinationOptions;
use crate::error::MemoryShortfall;
use crate::{Error, Result};

/// Most subsystem processes (arms and the object) one run may start on one machine
/// unless raised (`launch run --max-processes N`).
pub const DEFAULT_MAX_PROCESSES: usize = 128;

/// What every process of ours holds before its workspaces: code, the allocator's and
/// the runtime's own memory, iceoryx2's node and management segments (measured: 7.7 MB
/// peak for the object node of `dual-arm`, whose workspaces hold about 0.5 MB, as its own
/// `subsystem-node` binary; 10.6 MB as `launch node`, whose binary also holds the figures,
/// the fonts and every subcommand).
pub const PROCESS_BASELINE: f64 = 13.0 * MIB;

/// What `launch` holds to draw a run's figures and write its files, beyond the result.
pub const FIGURES: f64 = 16.0 * MIB;

/// Samples of a message each channel's shared memory holds: the subscriber's buffer and
/// borrowed samples, the publisher's loan, and one in flight (see `protocol::ipc`).
pub const SHARED_SAMPLES_PER_CHANNEL: f64 = 8.0;

/// Coordination vectors (each as long as the prediction vector `w`) the coordinator holds
/// besides the Krylov basis and the Anderson history: the iterate, its map and errors,
/// trial points, scales, the requests and responses of a round.
pub const COORDINATION_VECTORS: f64 = 24.0;

const MIB: f64 = 1024.0 * 1024.0;

/// Where a run's parts run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// One process per subsystem, the coordinator and `launch` supervising them.
    Processes,
    /// Every subsystem, the coordination and the centralised solve in `launch`.
    InProcess,
    /// The centralised solve alone, in `launch`.
    Centralized,
    /// The `coordinator` process alone (its nodes may run elsewhere).
    Coordinator,
}

/// One process of a run and what it holds at most.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessEstimate {
    /// `launch`, `coordinator`, `arm-1`, ..., `object`.
    pub name: String,
    /// Its parts.
    pub estimate: Estimate,
}

/// What a run holds: its processes, and the most they hold at the same time.
#[derive(Debug, Clone, PartialEq)]
pub struct RunEstimate {
    /// The scenario's sizes.
    pub sizes: Sizes,
    /// Every process of the run (the arms are alike: one stands for all).
    pub processes: Vec<ProcessEstimate>,
    /// Subsystem processes the run starts (0 unless over processes).
    pub subsystem_processes: usize,
    /// The most that the run's processes hold at one time (bytes).
    pub at_once: f64,
}

impl RunEstimate {
    /// The process that holds the most.
    pub fn largest(&self) -> &ProcessEstimate {
        self.processes
            .iter()
            .max_by(|a, b| a.estimate.total().total_cmp(&b.estimate.total()))
            .expect("a run has a process")
    }
}

/// Numbers in the coordination's prediction vector `w` (see `coordination::Layout`).
fn prediction_len(sizes: &Sizes, kind: LocalKind) -> f64 {
    let blocks = 2 * sizes.arms + if kind == LocalKind::PriceOnly { 2 } else { 0 };
    blocks as f64 * sizes.sequence()
}

/// Shared memory of one subsystem's two channels (predictions: two sequences; responses:
/// three for an arm, two for the object).
fn channels(sizes: &Sizes, subsystem: Subsystem) -> f64 {
    let response = if matches!(subsystem, Subsystem::Arm(_)) {
        3.0
    } else {
        2.0
    };
    (2.0 + response) * sizes.sequence() * 8.0 * SHARED_SAMPLES_PER_CHANNEL
}

/// The coordination loop's vectors: the Krylov basis, the Anderson history and the rest.
fn coordination(sizes: &Sizes, options: &CoordinationOptions) -> Estimate {
    // A Krylov method keeps its basis and the history of the Anderson step that competes
    // with Newton's; Anderson its history.
    let method = options.method;
    let krylov = method.krylov().map_or(0, |k| k + 1);
    let depth = method.depth().unwrap_or(if krylov > 0 { 10 } else { 0 });
    let len = prediction_len(sizes, options.method.local_kind());
    let mut e = Estimate::default();
    let grid = "horizon.intervals * horizon.substeps * the number of arms";
    e.add(
        format!(
            "the coordination: its Krylov basis, {krylov} vectors of {} numbers",
            len as u64
        ),
        grid,
        krylov as f64 * len * 8.0,
    );
    e.add(
        format!(
            "the coordination: its Anderson history, {} vectors",
            2 * depth
        ),
        grid,
        2.0 * depth as f64 * len * 8.0,
    );
    e.add(
        "the coordination: its iterates, errors and round buffers",
        grid,
        COORDINATION_VECTORS * len * 8.0,
    );
    e
}

/// A run's result as `result.json` and its figures: the trajectories in memory and as
/// pretty JSON (about 80 bytes per two-vector), once each.
fn report(sizes: &Sizes) -> Estimate {
    let mut e = Estimate::default();
    e.add(
        "the result: its trajectories, as numbers and as JSON",
        "horizon.intervals * horizon.substeps * the number of arms",
        memory::trajectory_pairs(sizes) * (3.0 * 16.0 + 80.0),
    );
    e
}

fn baseline(what: &str, bytes: f64) -> Estimate {
    let mut e = Estimate::default();
    e.add(what, "nothing", bytes);
    e
}

fn sum(parts: impl IntoIterator<Item = Estimate>) -> Estimate {
    let mut e = Estimate::default();
    for p in parts {
        e.extend(p);
    }
    e
}

fn larger(a: Estimate, b: Estimate) -> Estimate {
    if a.total() >= b.total() {
        a
    } else {
        b
    }
}

/// What a run of `scenario` with `options` holds, placed as `placement`.
pub fn estimate(
    scenario: &Scenario,
    options: &CoordinationOptions,
    placement: Placement,
) -> RunEstimate {
    let sizes = Sizes::of(scenario);
    let kind = options.method.local_kind();
    let base = || baseline("the process itself", PROCESS_BASELINE);
    let figures = || baseline("the figures", FIGURES);
    let arm = memory::subsystem(&sizes, Subsystem::Arm(0), kind);
    let object = memory::subsystem(&sizes, Subsystem::Object, kind);
    let central = || sum([memory::centralized(&sizes), report(&sizes)]);
    let mut shm = Estimate::default();
    let all_channels = sizes.arms as f64 * channels(&sizes, Subsystem::Arm(0))
        + channels(&sizes, Subsystem::Object);
    shm.add(
        "the shared memory of every subsystem's channels",
        "horizon.intervals * horizon.substeps * the number of arms",
        all_channels,
    );
    let one = |name: &str, estimate| ProcessEstimate {
        name: name.into(),
        estimate,
    };
    let (processes, subsystem_processes, at_once) = match placement {
        Placement::Centralized => {
            let p = one("launch", sum([base(), figures(), central()]));
            let t = p.estimate.total();
            (vec![p], 0, t)
        }
        Placement::InProcess => {
            let mut nodes = Estimate::default();
            for _ in 0..sizes.arms {
                nodes.extend(arm.clone());
            }
            nodes.extend(object.clone());
            let work = larger(coordination(&sizes, options), central());
            let p = one("launch", sum([base(), figures(), nodes, work]));
            let t = p.estimate.total();
            (vec![p], 0, t)
        }
        Placement::Coordinator | Placement::Processes => {
            let own = |s: Subsystem| {
                let mut e = base();
                e.add(
                    format!("{s}: the shared memory of its channels"),
                    "horizon.intervals * horizon.substeps",
                    channels(&sizes, s),
                );
                e
            };
            let coordinating = sum([base(), shm.clone(), coordination(&sizes, options)]);
            let solving = sum([base(), shm, central()]);
            let coordinator = one("coordinator", larger(coordinating.clone(), solving.clone()));
            if placement == Placement::Coordinator {
                let t = coordinator.estimate.total();
                (vec![coordinator], 0, t)
            } else {
                let arm_p = one("arm-1", sum([own(Subsystem::Arm(0)), arm]));
                let object_p = one("object", sum([own(Subsystem::Object), object]));
                let launch = one("launch", sum([base(), figures(), report(&sizes)]));
                let during = sizes.arms as f64 * arm_p.estimate.total()
                    + object_p.estimate.total()
                    + coordinating.total()
                    + launch.estimate.total();
                let after = solving.total() + launch.estimate.total();
                let count = sizes.arms + 1;
                (
                    vec![coordinator, arm_p, object_p, launch],
                    count,
                    during.max(after),
                )
            }
        }
    };
    RunEstimate {
        sizes,
        processes,
        subsystem_processes,
        at_once,
    }
}

/// `bytes` for a person: `1.5 GiB`.
pub fn human(bytes: f64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = bytes;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{v:.0} {}", units[u])
    } else {
        format!("{v:.1} {}", units[u])
    }
}

/// The two rules of the guard: the run's subsystem processes against `max_processes`,
/// then what it holds at once against `available` bytes (`None`: unknown, not checked).
pub fn check(run: &RunEstimate, available: Option<u64>, max_processes: usize) -> Result<()> {
    if run.subsystem_processes > max_processes {
        return Err(Error::TooManyProcesses {
            count: run.subsystem_processes,
            arms: run.sizes.arms,
            limit: max_processes,
        });
    }
    let Some(available) = available else {
        return Ok(());
    };
    if run.at_once <= available as f64 {
        return Ok(());
    }
    let process = run.largest();
    let part = process
        .estimate
        .largest()
        .expect("a process has parts")
        .clone();
    Err(Error::OutOfMemory(Box::new(MemoryShortfall {
        needed: human(run.at_once),
        available: human(available as f64),
        process: process.name.clone(),
        process_needs: human(process.estimate.total()),
        part: part.what,
        part_needs: human(part.bytes),
        fields: part.fields.to_string(),
        sizes: format!(
            "horizon.intervals = {}, horizon.substeps = {}, {} arm{}",
            run.sizes.intervals,
            run.sizes.substeps,
            run.sizes.arms,
            if run.sizes.arms == 1 { "" } else { "s" }
        ),
    })))
}

#[cfg(test)]
mod tests {
    use super::*;
    use subsystem_node::scenario::{builtin, ring};

    fn run_of(name: &str, placement: Placement) -> RunEstimate {
        estimate(
            &builtin(name).unwrap(),
            &CoordinationOptions::default(),
            placement,
        )
    }

    #[test]
    fn the_process_limit_counts_arms_and_the_object() {
        let at = estimate(
            &ring(127).unwrap(),
            &Default::default(),
            Placement::Processes,
        );
        assert_eq!(at.subsystem_processes, DEFAULT_MAX_PROCESSES);
        assert!(check(&at, None, DEFAULT_MAX_PROCESSES).is_ok());
        let over = estimate(
            &ring(128).unwrap(),
            &Default::default(),
            Placement::Processes,
        );
        match check(&over, None, DEFAULT_MAX_PROCESSES) {
            Err(Error::TooManyProcesses { count, arms, limit }) => {
                assert_eq!((count, arms, limit), (129, 128, DEFAULT_MAX_PROCESSES))
            }
            other => panic!("{other:?}"),
        }
        // One process: never limited.
        let one = estimate(
            &ring(999).unwrap(),
            &Default::default(),
            Placement::InProcess,
        );
        assert_eq!(one.subsystem_processes, 0);
        assert!(check(&one, None, 0).is_ok());
    }

    #[test]
    fn memory_is_checked_against_what_is_available() {
        let run = run_of("dual-arm", Placement::Processes);
        let needed = run.at_once as u64;
        assert!(check(&run, Some(needed + 1), usize::MAX).is_ok());
        assert!(check(&run, None, usize::MAX).is_ok());
        let err = check(&run, Some(needed / 2), usize::MAX).unwrap_err();
        let Error::OutOfMemory(m) = &err else {
            panic!("{err:?}")
        };
        assert_eq!(m.process, run.largest().name);
        assert!(m
            .sizes
            .contains("horizon.intervals = 10, horizon.substeps = 20, 2 arms"));
        assert!(err.to_string().contains("MemAvailable"), "{err}");
        // Processes share the machine: the run holds more than its largest process.
        assert!(run.at_once > run.largest().estimate.total());
    }

    #[test]
    fn human_sizes() {
        assert_eq!(human(512.0), "512 B");
        assert_eq!(human(1536.0), "1.5 KiB");
        assert_eq!(human(3.0 * 1024.0 * 1024.0 * 1024.0), "3.0 GiB");
    }
}
