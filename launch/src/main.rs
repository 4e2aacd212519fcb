//! `launch`: armada's front door. Solves a scenario centrally, runs the hierarchical
//! coordination (as separate processes over iceoryx2, or in-process), prints scenarios.
//! It is also every process of a run: `launch run` starts itself as `launch coordinator`
//! and as one `launch node` per subsystem, so `cargo run -p launch` needs nothing else.
//!
//! A thin `main`: parse, set up logging, call `run`, print the error once, exit non-zero.
//! The roles (`coordinator`, `node`) set up their own logging and print their own errors.

mod bench;
mod clean;
mod cli;
mod common;
mod compare;
mod figures;
mod guard;
mod host;
mod motion;
mod mpc;
mod outputs;
mod processes;
mod progress;
mod summary;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    if !cli.command.as_ref().is_some_and(cli::Command::is_role) {
        common::init_tracing(cli.quiet);
    }
    match cli::run(cli) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("launch: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
