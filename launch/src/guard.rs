//! The resource guard's option of `launch run` (the guard itself is
//! `coordinator::machine::guard`, run before any work by every subcommand that solves).

use coordinator::resources::DEFAULT_MAX_PROCESSES;

/// Limits of one run on this machine (flattened into `launch run`).
#[derive(Debug, Clone, clap::Args)]
pub struct GuardArgs {
    /// Most subsystem processes (one per arm, one for the object) a run over processes
    /// may start on this machine; a larger run is refused before anything starts.
    #[arg(long, default_value_t = DEFAULT_MAX_PROCESSES)]
    pub max_processes: usize,
}
