//! `armada-fault-node`: the subsystem node with the fault injection of
//! [`armada_tests::fault`] around its link, for the reliability tests only (`launch run`
//! starts it for every node when `ARMADA_NODE_PROGRAM` names it). Same arguments and
//! environment as `subsystem-node`; `ARMADA_FAULT` says what goes wrong.

use std::process::ExitCode;

use armada_tests::fault::{crash, Faults, FaultyLink, VAR};
use clap::Parser;
use subsystem_node::app::parse_args;
use subsystem_node::node::process::{report, run_with, DEFAULT_LOG};
use subsystem_node::node::NodeArgs;

/// A subsystem node that misbehaves as `ARMADA_FAULT` says (tests only).
#[derive(Debug, Parser)]
#[command(name = "armada-fault-node", version, about)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
}

fn main() -> ExitCode {
    let cli = match parse_args::<Cli>() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    subsystem_node::app::init_tracing(DEFAULT_LOG);
    let args = &cli.node;
    let faults = std::env::var(VAR)
        .ok()
        .map(|spec| Faults::parse(&spec, args.subsystem, args.incarnation))
        .transpose();
    let outcome = faults.and_then(|faults| {
        let faults = faults.unwrap_or_default();
        if faults.crash_before_node {
            crash(args.subsystem, "before creating its iceoryx2 node");
        }
        run_with(args, |link| Ok(FaultyLink::new(link, faults)))
    });
    report(args, outcome)
}
