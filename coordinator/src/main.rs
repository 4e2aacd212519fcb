//! `coordinator`: the second level of a run as its own process, for running a run's
//! coordinator by hand (`launch` starts it as `launch coordinator`, the same code). See
//! [`coordinator::process`].

use std::process::ExitCode;

use clap::Parser;
use coordinator::process::CoordinatorArgs;
use subsystem_node::app::parse_args;

/// The coordinator of an armada run: predicts the subsystems' interactions and prices
/// and collects their answers over iceoryx2 shared memory until the prediction error
/// converges.
#[derive(Debug, Parser)]
#[command(
    name = "coordinator",
    version,
    about,
    after_help = "Example (then start one subsystem-node per arm and one for the object):\n  coordinator --run r1 dual-arm --out out"
)]
struct Cli {
    #[command(flatten)]
    coordinator: CoordinatorArgs,
}

fn main() -> ExitCode {
    match parse_args::<Cli>() {
        Ok(cli) => coordinator::process::main(&cli.coordinator),
        Err(code) => code,
    }
}
