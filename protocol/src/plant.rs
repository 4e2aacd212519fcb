//! The plant's wire (the closed loop, docs/processes.md "The plant"): what the plant
//! process (or a robot's driver in its place) publishes and receives.
//!
//! * `plant_measurement/<subsystem>`, plant -> node: [`PlantHeader`] + `[f64]`, the part
//!   of the measured state `x(t_k)` the subsystem receives ([`measurement_len`]): an arm
//!   its `(q1, q2, w1, w2)` then the object's `(r_x, r_y, v_x, v_y)`; the object its own
//!   four.
//! * `plant_plan/<arm>`, arm node -> plant: [`PlantHeader`] + `[f64]`, the arm's whole
//!   plan of step `k`: `2N` feed-forward torques, interval by interval.
//! * `plant_command`, coordinator -> plant: bincode [`ToPlant`].
//! * `plant_report`, plant -> coordinator: bincode [`FromPlant`].

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::{check_version, control, SubsystemId, WireError, PROTOCOL_VERSION};

/// The numbers of a measurement for `subsystem`: 8 for an arm (its own state, then the
/// object's), 4 for the object.
pub fn measurement_len(subsystem: SubsystemId) -> usize {
    match subsystem {
        SubsystemId::Arm(_) => 8,
        SubsystemId::Object => 4,
    }
}

/// What a plant sample is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PlantKind {
    /// Plant -> node: a measurement.
    Measurement = 1,
    /// Arm node -> plant: a plan.
    Plan = 2,
}

/// User header of the plant's sample services.
#[repr(C)]
#[derive(
    Debug, Default, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
pub struct PlantHeader {
    /// [`PROTOCOL_VERSION`] of the sender.
    pub protocol_version: u32,
    /// [`PlantKind`] code.
    pub kind: u32,
    /// The run's session nonce (the coordinator's, from [`ToPlant::Start`] and `Setup`).
    pub nonce: u64,
    /// The closed-loop step `k`.
    pub step: u64,
    /// [`SubsystemId::code`] of the subsystem the sample is for or from.
    pub subsystem: u32,
    /// Numbers in the payload.
    pub len: u32,
}

impl PlantHeader {
    /// The header of a sample of `kind` for step `step` of `subsystem`.
    pub fn new(kind: PlantKind, nonce: u64, step: u64, subsystem: SubsystemId, len: usize) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            kind: kind as u32,
            nonce,
            step,
            subsystem: subsystem.code(),
            len: u32::try_from(len).unwrap_or(u32::MAX),
        }
    }

    /// Checks a received sample: version, kind, nonce, subsystem and that the payload has
    /// `expected_len` numbers, all finite. Never panics.
    pub fn check(
        &self,
        payload: &[f64],
        kind: PlantKind,
        nonce: u64,
        subsystem: SubsystemId,
        expected_len: usize,
    ) -> Result<(), WireError> {
        check_version(self.protocol_version)?;
        if self.kind != kind as u32 {
            return Err(WireError::UnexpectedKind {
                kind: self.kind,
                channel: "plant",
            });
        }
        if self.nonce != nonce {
            return Err(WireError::NonceMismatch {
                expected: nonce,
                got: self.nonce,
            });
        }
        let got = SubsystemId::from_code(self.subsystem);
        if got != subsystem {
            return Err(WireError::SubsystemMismatch {
                expected: subsystem,
                got,
            });
        }
        if payload.len() != expected_len || self.len as usize != expected_len {
            return Err(WireError::PayloadLength {
                expected: expected_len,
                got: payload.len(),
            });
        }
        if payload.iter().any(|v| !v.is_finite()) {
            return Err(WireError::Decode(format!(
                "a non-finite number in the plant sample of {subsystem} for step {}",
                self.step
            )));
        }
        Ok(())
    }
}

/// Coordinator -> plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ToPlant {
    /// The loop starts: every node is set up and subscribed. The plant measures `x(t_0)`
    /// and publishes it under `nonce`.
    Start {
        /// The run's session nonce.
        nonce: u64,
    },
    /// Step `step`'s plans are handed over (lockstep): apply their first interval, advance
    /// one control interval, then measure and publish the next step.
    Advance {
        /// The step.
        step: u64,
    },
    /// Publish this step's measurement to `subsystem` again (the replacement of a node
    /// that died subscribed after it was published); the same numbers, not a new
    /// measurement.
    Republish {
        /// [`SubsystemId::code`] of the subsystem.
        subsystem: u32,
    },
    /// The loop ends: write the record and exit.
    Stop {
        /// Why, for the plant's log.
        reason: String,
    },
}

/// Plant -> coordinator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum FromPlant {
    /// The measurement of step `step` is published to every node; the whole of it.
    Measured {
        /// The step.
        step: u64,
        /// Per arm `(q1, q2, w1, w2)`, then the object's `(r_x, r_y, v_x, v_y)`.
        state: Vec<f64>,
    },
    /// The plant could not go on (a plan missing or invalid, the model failing).
    Failed {
        /// The step.
        step: u64,
        /// What went wrong, naming the subsystem.
        reason: String,
    },
}

impl ToPlant {
    /// Encodes with the version prefix (see [`crate::control`]).
    pub fn encode(&self) -> Result<Vec<u8>, WireError> {
        control::encode(self)
    }

    /// Decodes bytes from the wire; `Err` (never a panic) on garbage or another version.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        control::decode(bytes)
    }
}

impl FromPlant {
    /// Encodes with the version prefix (see [`crate::control`]).
    pub fn encode(&self) -> Result<Vec<u8>, WireError> {
        control::encode(self)
    }

    /// Decodes bytes from the wire; `Err` (never a panic) on garbage or another version.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        control::decode(bytes)
    }
}
