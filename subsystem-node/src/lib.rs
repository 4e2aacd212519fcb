//! armada's numerical core: the multiple-arm model of SPEC.md, its stage-coupled RK4
//! discretisation, exact discrete adjoints, and the local problems of the decomposition.
//! No I/O and no transport live here.

pub mod error;
pub mod scenario;

pub use error::{Error, Result};
pub mod local;
pub mod model;
pub mod ocp;
pub mod plant;
pub mod receding;
pub mod scalar;
pub mod settings;
pub mod solver;
pub mod sweep;
pub mod trajectory;
