//! `subsystem-node`: one subsystem of a run (an arm or the object) as its own process, for
//! running one node by hand (`launch` starts its nodes as `launch node`, the same code).
//! See [`subsystem_node::node::process`].

use std::process::ExitCode;

use clap::Parser;
use subsystem_node::app::parse_args;
use subsystem_node::node::NodeArgs;

/// One subsystem of an armada run: solves its local problem each round for the
/// coordinator of the run (over iceoryx2 shared memory).
#[derive(Debug, Parser)]
#[command(
    name = "subsystem-node",
    version,
    about,
    after_help = "Example (the coordinator of run r1 waits for its nodes):\n  subsystem-node --run r1 --subsystem arm-2"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
}

fn main() -> ExitCode {
    match parse_args::<Cli>() {
        Ok(cli) => subsystem_node::node::process::main(&cli.node),
        Err(code) => code,
    }
}
