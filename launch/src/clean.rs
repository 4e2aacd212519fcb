//! `launch clean`: removes what dead runs left in `/dev/shm` and iceoryx2's root folder.
//!
//! A run that was SIGKILLed as a whole leaves its shared-memory segments, its iceoryx2 node
//! and service files, and the per-prefix management segment. Every name starts with the
//! run's prefix `armada<len>_<id>_`, so the run is known from the file name alone
//! ([`protocol::ipc::run_of_file_name`]). A run with a live process is never touched
//! ([`protocol::ipc::remove_run_leftovers`] refuses it), and files younger than
//! `--min-age-seconds` are skipped so that a run that is just starting up (whose first
//! files exist before its first iceoryx2 node does) is safe. `--dry-run` lists what would
//! be removed and which runs are alive, and touches nothing (not even a dead node's files).

use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use protocol::ipc::{all_leftovers, count_live_nodes, remove_run_leftovers};
use protocol::{LinkError, RunId};

/// Arguments of `launch clean`.
#[derive(Debug, Clone, clap::Args)]
pub struct CleanArgs {
    /// Only these run ids (default: every run found).
    pub runs: Vec<RunId>,
    /// Skip runs whose newest file is younger than this (a run starting up).
    #[arg(long, default_value_t = 10.0)]
    pub min_age_seconds: f64,
    /// List what would be removed, remove nothing.
    #[arg(long)]
    pub dry_run: bool,
}

/// Runs `launch clean`.
pub fn run(args: CleanArgs, quiet: bool) -> Result<ExitCode> {
    let min_age = Duration::try_from_secs_f64(args.min_age_seconds).with_context(|| {
        format!(
            "--min-age-seconds must be a non-negative number, got {}",
            args.min_age_seconds
        )
    })?;
    let found = all_leftovers().context("listing shared-memory leftovers")?;
    let (mut removed, mut runs, mut live, mut young) = (0usize, 0usize, 0usize, 0usize);
    for left in found {
        if !args.runs.is_empty() && !args.runs.contains(&left.run) {
            continue;
        }
        // An explicitly named run is cleaned regardless of age (still never while alive).
        if args.runs.is_empty() && left.age < min_age {
            young += 1;
            continue;
        }
        if args.dry_run {
            // Lists the run's iceoryx2 nodes without reaping the dead ones.
            let alive = count_live_nodes(&left.run);
            if alive > 0 {
                live += 1;
                if !quiet {
                    println!(
                        "run {}: {alive} process(es) still alive, would be left alone",
                        left.run
                    );
                }
                continue;
            }
            runs += 1;
            removed += left.paths.len();
            if !quiet {
                for p in &left.paths {
                    println!("would remove {} (run {})", p.display(), left.run);
                }
            }
            continue;
        }
        match remove_run_leftovers(&left.run) {
            Ok(paths) => {
                runs += 1;
                removed += paths.len();
                if !quiet {
                    println!("run {}: removed {} file(s)", left.run, paths.len());
                }
            }
            Err(LinkError::RunStillAlive { alive, .. }) => {
                live += 1;
                if !quiet {
                    println!(
                        "run {}: {alive} process(es) still alive, left alone",
                        left.run
                    );
                }
            }
            Err(e) => return Err(e).with_context(|| format!("cleaning run {}", left.run)),
        }
    }
    if !quiet {
        let removed_or_not = if args.dry_run {
            "would remove"
        } else {
            "removed"
        };
        println!(
            "{removed_or_not} {removed} file(s) of {runs} dead run(s); {live} live run(s) and {young} run(s) younger than {} s left alone",
            min_age.as_secs_f64()
        );
    }
    Ok(ExitCode::SUCCESS)
}
