//! armada's second level: the centralised reference solver and the coordination of the
//! subsystems' local problems (SPEC §7), written against a small transport trait so
//! that the same loop runs in-process and over iceoryx2.

pub mod centralized;
pub mod cli;
pub mod coordination;
pub mod error;
pub mod report;
pub mod transport;

pub use error::{Error, Party, Result};
