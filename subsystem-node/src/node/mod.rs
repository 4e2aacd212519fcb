//! The subsystem node around the numerical core (feature `node`): one subsystem of a run
//! (an arm or the object) serving the coordinator's rounds.
//!
//! - [`codec`]: the round codec, how requests and answers of [`crate::local`] travel on the
//!   wire, shared with the coordinator's transport;
//! - [`server`]: the round loop as a library type over a [`server::Link`];
//! - [`memory`]: an in-memory link, to drive the server in one process;
//! - [`process`]: the node process (command line, iceoryx2 link, clean-up), the body of the
//!   `subsystem-node` binary and of `launch node`.

pub mod codec;
pub mod memory;
pub mod process;
pub mod server;

pub use process::NodeArgs;
pub use server::{End, Link, Server};
