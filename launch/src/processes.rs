//! `launch run` over iceoryx2: spawns the coordinator and one node per subsystem.

use std::process::ExitCode;

use anyhow::Result;

use crate::cli::RunArgs;

/// Runs `args` as separate processes.
pub fn run(_args: RunArgs, _quiet: bool) -> Result<ExitCode> {
    anyhow::bail!("the iceoryx2 transport is being built; use --transport in-process")
}
