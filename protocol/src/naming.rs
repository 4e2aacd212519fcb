//! Names: run ids, subsystem ids, channels, service names and the per-run iceoryx2 config.
//!
//! Every service name of armada is built by [`service_name`]; every iceoryx2 node of a run is
//! built from [`run_config`], whose `global.prefix` makes the run its own iceoryx2 domain.

use core::fmt;
use core::num::NonZeroU32;
use core::str::FromStr;

use iceoryx2::prelude::{FileName, SemanticString};

use crate::WireError;

/// Longest run id accepted. The iceoryx2 prefix built from it ([`RunId::prefix`]) is then at
/// most 42 bytes, far inside iceoryx2's 255-byte file-name limit (prefix + hash + suffix must
/// fit), and service names stay far below iceoryx2's service-name limit.
pub const MAX_RUN_ID_LEN: usize = 32;

/// The id of one run; namespaces everything the run creates in shared memory.
///
/// Valid ids are 1..=[`MAX_RUN_ID_LEN`] ASCII letters, digits, `-` or `_`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RunId(String);

impl RunId {
    /// Validates `text` as a run id.
    pub fn new(text: &str) -> Result<Self, WireError> {
        let bad = |reason| WireError::InvalidRunId {
            text: text.to_owned(),
            reason,
        };
        if text.is_empty() {
            return Err(bad("empty"));
        }
        if text.len() > MAX_RUN_ID_LEN {
            return Err(bad("longer than 32 bytes"));
        }
        if !text
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        {
            return Err(bad("only ASCII letters, digits, '-' and '_' are allowed"));
        }
        Ok(Self(text.to_owned()))
    }

    /// A new id unique on this host with overwhelming probability: process id, wall-clock
    /// nanoseconds and bits from std's randomly seeded hasher, e.g. `r1a2b-5f3e9c01-9d0c4e7a`.
    pub fn fresh() -> Self {
        use std::collections::hash_map::RandomState;
        use std::hash::{BuildHasher, Hasher};
        use std::sync::atomic::{AtomicU64, Ordering};
        static COUNTER: AtomicU64 = AtomicU64::new(0);

        let pid = std::process::id();
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let mut hasher = RandomState::new().build_hasher();
        hasher.write_u128(nanos);
        hasher.write_u64(COUNTER.fetch_add(1, Ordering::Relaxed));
        let random = hasher.finish();
        // At most 1 + 8 + 1 + 8 + 1 + 8 = 27 bytes.
        Self(format!(
            "r{pid:x}-{:08x}-{:08x}",
            nanos as u32,
            (random ^ (random >> 32)) as u32
        ))
    }

    /// The id as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The iceoryx2 `global.prefix` of this run: `armada<len>_<id>_`.
    ///
    /// The length makes prefixes prefix-free: no run's prefix starts with another run's
    /// prefix, so removing "every file starting with the prefix" can never touch another run.
    pub fn prefix(&self) -> String {
        format!("armada{}_{}_", self.0.len(), self.0)
    }
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for RunId {
    type Err = WireError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

/// One subsystem of the hierarchy: arm `i` (1-based) or the carried object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SubsystemId {
    /// Arm `i`, `i >= 1`; displayed `arm-<i>`.
    Arm(NonZeroU32),
    /// The object; displayed `object`.
    Object,
}

impl SubsystemId {
    /// Arm `index` (1-based); `Err` for 0.
    pub fn arm(index: u32) -> Result<Self, WireError> {
        NonZeroU32::new(index)
            .map(SubsystemId::Arm)
            .ok_or(WireError::InvalidSubsystemCode { code: index })
    }

    /// The code carried in hot-path headers: 0 = object, `i` = arm `i`.
    pub fn code(self) -> u32 {
        match self {
            SubsystemId::Arm(i) => i.get(),
            SubsystemId::Object => 0,
        }
    }

    /// Inverse of [`SubsystemId::code`]; total (every `u32` is a valid code).
    pub fn from_code(code: u32) -> Self {
        match NonZeroU32::new(code) {
            Some(i) => SubsystemId::Arm(i),
            None => SubsystemId::Object,
        }
    }
}

impl fmt::Display for SubsystemId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SubsystemId::Arm(i) => write!(f, "arm-{i}"),
            SubsystemId::Object => f.write_str("object"),
        }
    }
}

impl FromStr for SubsystemId {
    type Err = WireError;
    /// Accepts exactly the displayed forms: `object`, `arm-<i>` (no sign, no leading zero).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || WireError::InvalidSubsystem { text: s.to_owned() };
        if s == "object" {
            return Ok(SubsystemId::Object);
        }
        let digits = s.strip_prefix("arm-").ok_or_else(bad)?;
        if digits.is_empty()
            || !digits.bytes().all(|b| b.is_ascii_digit())
            || digits.starts_with('0')
        {
            return Err(bad());
        }
        let index: u32 = digits.parse().map_err(|_| bad())?;
        NonZeroU32::new(index).map(SubsystemId::Arm).ok_or_else(bad)
    }
}

impl serde::Serialize for SubsystemId {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_u32(self.code())
    }
}

impl<'de> serde::Deserialize<'de> for SubsystemId {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        u32::deserialize(deserializer).map(SubsystemId::from_code)
    }
}

/// The services that exist once per subsystem and run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    /// Hot path, coordinator -> node: predictions (`[f64]` + [`crate::PredictionHeader`]).
    CoordinatorToNode,
    /// Hot path, node -> coordinator: responses (`[f64]` + [`crate::ResponseHeader`]).
    NodeToCoordinator,
    /// Control plane, coordinator -> node: bincode `Setup` / `Shutdown` (`[u8]`).
    ControlToNode,
    /// Control plane, node -> coordinator: bincode `Register` (`[u8]`).
    ControlToCoordinator,
}

impl Channel {
    /// The name segment of the channel.
    pub fn as_str(self) -> &'static str {
        match self {
            Channel::CoordinatorToNode => "coordinator_to_node",
            Channel::NodeToCoordinator => "node_to_coordinator",
            Channel::ControlToNode => "control_to_node",
            Channel::ControlToCoordinator => "control_to_coordinator",
        }
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The one function that names services: `armada/<run>/<channel>/<subsystem>`.
///
/// The data service and its wake-up event service share this name.
pub fn service_name(run: &RunId, channel: Channel, subsystem: &SubsystemId) -> String {
    format!("armada/{run}/{channel}/{subsystem}")
}

/// The services of a closed loop's plant (docs/processes.md "The plant"); the plant
/// creates them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PlantChannel {
    /// Plant -> node, per subsystem: measurements ([`crate::plant::PlantHeader`] + `[f64]`).
    Measurement,
    /// Arm node -> plant, per arm: plans ([`crate::plant::PlantHeader`] + `[f64]`).
    Plan,
    /// Coordinator -> plant: bincode [`crate::plant::ToPlant`] (`[u8]`).
    Command,
    /// Plant -> coordinator: bincode [`crate::plant::FromPlant`] (`[u8]`).
    Report,
}

/// The names of the plant's services: `armada/<run>/plant_measurement/<subsystem>`,
/// `armada/<run>/plant_plan/<arm>`, `armada/<run>/plant_command`,
/// `armada/<run>/plant_report`.
pub fn plant_service_name(
    run: &RunId,
    channel: PlantChannel,
    subsystem: Option<SubsystemId>,
) -> String {
    let segment = match channel {
        PlantChannel::Measurement => "plant_measurement",
        PlantChannel::Plan => "plant_plan",
        PlantChannel::Command => "plant_command",
        PlantChannel::Report => "plant_report",
    };
    match subsystem {
        Some(s) => format!("armada/{run}/{segment}/{s}"),
        None => format!("armada/{run}/{segment}"),
    }
}

/// The iceoryx2 config of a run: defaults plus `global.prefix` = [`RunId::prefix`], and
/// no sweep for dead nodes when an iceoryx2 node is created or dropped.
///
/// Pass it to every `NodeBuilder::config` of the run (coordinator and nodes alike). The
/// links' own liveness scans remove dead nodes, with this config; iceoryx2's sweeps would
/// also take nodes that other processes of the run are still creating for dead, and clean
/// those with iceoryx2's global config, not the run's (its warning "no config file was
/// loaded" in many processes of a large run). A dead node in a service is still cleaned
/// up when the service is opened.
pub fn run_config(run: &RunId) -> iceoryx2::config::Config {
    let mut config = iceoryx2::config::Config::default();
    // A validated run id gives at most 42 ASCII bytes without '/' or NUL: always a valid name.
    config.global.prefix = FileName::new(run.prefix().as_bytes())
        .expect("a validated run id always yields a valid iceoryx2 prefix");
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config
}
