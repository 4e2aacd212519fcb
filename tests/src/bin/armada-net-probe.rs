//! `armada-net-probe`: a TCP listener and a TCP client, for the test of the simulated
//! hosts (`tests/tests/hosts.rs`) only.
//!
//! - `armada-net-probe listen ADDR:PORT...` listens on every address, prints
//!   `listening on ADDR:PORT` for each once it is bound, and answers every connection
//!   with the line `hello from ADDR:PORT` (the address that was reached); it runs until it
//!   is killed.
//! - `armada-net-probe connect ADDR:PORT [--timeout-ms MS]` connects (giving up after
//!   `MS`, 2000 by default), prints `answer: <the line it read>` and exits 0; prints
//!   `cannot connect to ADDR:PORT: <error>` and exits 1 if it cannot.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};

/// A TCP listener and a TCP client (tests only).
#[derive(Debug, Parser)]
#[command(name = "armada-net-probe", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Probe,
}

#[derive(Debug, Subcommand)]
enum Probe {
    /// Answers every connection on these addresses with `hello from ADDR:PORT`.
    Listen {
        #[arg(required = true)]
        addrs: Vec<SocketAddr>,
    },
    /// Connects, prints the answer.
    Connect {
        addr: SocketAddr,
        /// Gives up connecting (and reading) after this many milliseconds.
        #[arg(long, default_value_t = 2000)]
        timeout_ms: u64,
    },
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Probe::Listen { addrs } => listen(&addrs),
        Probe::Connect { addr, timeout_ms } => connect(addr, Duration::from_millis(timeout_ms)),
    }
}

fn listen(addrs: &[SocketAddr]) -> ExitCode {
    let mut listeners = Vec::new();
    for addr in addrs {
        match TcpListener::bind(addr) {
            Ok(l) => listeners.push((*addr, l)),
            Err(e) => {
                eprintln!("cannot listen on {addr}: {e}");
                return ExitCode::FAILURE;
            }
        }
        println!("listening on {addr}");
    }
    let _ = std::io::stdout().flush();
    let threads: Vec<_> = listeners
        .into_iter()
        .map(|(addr, listener)| {
            std::thread::spawn(move || {
                for stream in listener.incoming().flatten() {
                    let mut stream = stream;
                    let _ = writeln!(stream, "hello from {addr}");
                }
            })
        })
        .collect();
    for t in threads {
        let _ = t.join();
    }
    ExitCode::FAILURE
}

fn connect(addr: SocketAddr, timeout: Duration) -> ExitCode {
    let answer = TcpStream::connect_timeout(&addr, timeout).and_then(|stream| {
        stream.set_read_timeout(Some(timeout))?;
        let mut line = String::new();
        BufReader::new(stream).read_line(&mut line)?;
        Ok(line)
    });
    match answer {
        Ok(line) => {
            println!("answer: {}", line.trim_end());
            ExitCode::SUCCESS
        }
        Err(e) => {
            println!("cannot connect to {addr}: {e}");
            ExitCode::FAILURE
        }
    }
}
