//! More than one machine (ARCHITECTURE.md "More than one machine"): `launch host`, the
//! agent of one machine, and the coordinator's side of a run placed across hosts.
//!
//! Within a host every process of a run talks iceoryx2 as on one machine; between hosts
//! zenoh carries the same services. A host agent (a zenoh router) joins the network, takes
//! the runs that place subsystems on its host (a zenoh query from the coordinator's side,
//! [`plan::RunPlan`]), relays their services ([`bridge`]), starts their nodes and stops
//! them when the run ends. Files: `net` (endpoints, TLS, lease, key expressions), `plan`
//! (a run offered to a host), `bridge` (one run's relay), `agent` (the `launch host`
//! process), `placed` (`launch run --place`).

pub mod agent;
pub mod bridge;
pub mod net;
pub mod placed;
pub mod plan;

pub use agent::HostArgs;
pub use placed::{PlaceArgs, Placed};
