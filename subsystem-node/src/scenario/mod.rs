//! Scenarios (SPEC §8): types, built-ins, TOML loading and validation.

mod types;

pub use types::*;
