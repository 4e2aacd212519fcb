//! `launch`: armada's front door. Solves a scenario centrally, runs the hierarchical
//! coordination (as separate processes over iceoryx2, or in-process), prints scenarios.
//!
//! A thin `main`: parse, set up logging, call `run`, print the error once, exit non-zero.

mod bench;
mod clean;
mod cli;
mod common;
mod compare;
mod figures;
mod guard;
mod outputs;
mod processes;
mod progress;
mod summary;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    common::init_tracing(cli.quiet);
    match cli::run(cli) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("launch: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
