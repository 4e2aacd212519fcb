//! armada's numerical core: the multiple-arm model of docs/model.md, its stage-coupled RK4
//! discretisation, exact discrete adjoints, and the local problems of the decomposition.
//! No I/O and no transport live here: with `--no-default-features` the crate is the core
//! alone. The `node` feature (on by default) adds [`node`], the subsystem node process
//! around the core (its round server, its iceoryx2 link, its command line), and [`app`],
//! what every binary of the workspace shares (logging set-up, scenario arguments).

pub mod error;
pub mod scenario;

pub use error::{Error, Result};
pub mod local;
pub mod memory;
pub mod model;
pub mod ocp;
pub mod plant;
pub mod receding;
pub mod scalar;
pub mod settings;
pub mod solver;
pub mod sweep;
pub mod trajectory;

#[cfg(feature = "node")]
pub mod app;
#[cfg(feature = "node")]
pub mod node;
