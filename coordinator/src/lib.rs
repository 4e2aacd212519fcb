//! armada's second level: the centralised reference solver and the coordination of the
//! subsystems' local problems (docs/model.md "Coordination"), written against a small transport
//! trait so that the same loop runs in-process and over iceoryx2.
//!
//! Without default features the crate is that library alone: no iceoryx2, no command line.
//! The `process` feature (on by default) adds the coordinator process: [`cli`] (the
//! coordination settings as arguments, shared with `launch`), [`ipc_transport`] (the
//! [`transport::Transport`] over iceoryx2), [`machine`] (what the binaries read of the
//! machine: the resource guard against its available memory), [`process`] (the body of
//! the `coordinator` binary and of `launch coordinator`), [`process_loop`] (the
//! coordinator of a closed loop over processes), [`plant_client`] (its plant process)
//! and [`plant_process`] (the body of `launch plant`).

pub mod centralized;
pub mod closed_loop;
pub mod coordination;
pub mod error;
pub mod loop_record;
pub mod paced;
pub mod report;
pub mod resources;
pub mod transport;

#[cfg(feature = "process")]
pub mod cli;
#[cfg(feature = "process")]
pub mod ipc_transport;
#[cfg(feature = "process")]
pub mod machine;
#[cfg(feature = "process")]
pub mod plant_client;
#[cfg(feature = "process")]
pub mod plant_process;
#[cfg(feature = "process")]
pub mod process;
#[cfg(feature = "process")]
pub mod process_loop;

pub use error::{Error, Party, Result};
