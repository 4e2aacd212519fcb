//! The coordination loop's [`Transport`] over iceoryx2: one round trip is "send every
//! node its predictions, wait for every response with a deadline".
//!
//! A [`RequestKind::Tangent`] request travels as a `Tangent` message and is answered in
//! the response layout with the tangents of positions, prices and torques.
//!
//! Wire layout (see `docs/processes.md`): predictions are 2 sequences of `samples`
//! two-vectors (`first`, `second` of the [`Request`]); responses are positions, prices,
//! and for an arm a third sequence whose first `2N` numbers are its torques (zero-padded).
//! This module belongs to the coordinator binary, so the library stays free of iceoryx2.

use std::time::{Duration, Instant};

use coordinator::transport::{Request, RequestKind, Transport};
use coordinator::{Error, Result};
use protocol::ipc::{CoordinatorLink, NodeSpec, ReceivedResponse, RoundOutcome};
use protocol::{ProtocolError, Register, Shape, SolveStatus as WireStatus, SubsystemId};
use subsystem_node::local::{Response, Subsystem};
use subsystem_node::model::Problem;
use subsystem_node::solver::{SolveReport, SolveStatus};
use tracing::{debug, warn};

/// The wire id of a core subsystem (`Arm(0)` is `arm-1`).
pub fn wire_id(s: Subsystem) -> SubsystemId {
    match s {
        Subsystem::Arm(i) => SubsystemId::arm(i as u32 + 1).expect("i + 1 >= 1"),
        Subsystem::Object => SubsystemId::Object,
    }
}

/// The services every subsystem of `problem` needs: arms first, then the object.
pub fn node_specs(problem: &Problem) -> Vec<NodeSpec> {
    let samples = problem.samples() as u32;
    let arm = |i| NodeSpec {
        subsystem: wire_id(Subsystem::Arm(i)),
        prediction: Shape::new(2, samples),
        response: Shape::new(3, samples),
    };
    let mut specs: Vec<NodeSpec> = (0..problem.arm_count()).map(arm).collect();
    specs.push(NodeSpec {
        subsystem: SubsystemId::Object,
        prediction: Shape::new(2, samples),
        response: Shape::new(2, samples),
    });
    specs
}

fn transport_error(subsystem: impl ToString, reason: impl Into<String>) -> Error {
    Error::Transport {
        subsystem: subsystem.to_string(),
        reason: reason.into(),
    }
}

fn names(ids: &[SubsystemId]) -> String {
    ids.iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// The subsystem a protocol error is about, when it says.
fn culprit(e: &ProtocolError) -> String {
    match e {
        ProtocolError::ShapeMismatch { subsystem, .. }
        | ProtocolError::NodeDied(subsystem)
        | ProtocolError::UnknownSubsystem(subsystem) => subsystem.to_string(),
        ProtocolError::SubsystemMismatch { expected, .. } => expected.to_string(),
        _ => "all".into(),
    }
}

/// [`Transport`] over a [`CoordinatorLink`]. Sends `Shutdown` to every node when told to,
/// and when dropped without having done so (an error path), so nodes never wait for a
/// coordinator that is gone.
#[derive(Debug)]
pub struct Iceoryx2Transport {
    link: CoordinatorLink,
    samples: usize,
    intervals: usize,
    round_timeout: Duration,
    buffer: Vec<f64>,
    last_round: u64,
    shut_down: bool,
}

impl Iceoryx2Transport {
    /// Wraps `link` (created with [`node_specs`] of `problem`).
    pub fn new(link: CoordinatorLink, problem: &Problem, round_timeout: Duration) -> Self {
        Self {
            link,
            samples: problem.samples(),
            intervals: problem.intervals,
            round_timeout,
            buffer: Vec::with_capacity(4 * problem.samples()),
            last_round: 0,
            shut_down: false,
        }
    }

    /// The link (registration and `Setup` go through it).
    pub fn link(&self) -> &CoordinatorLink {
        &self.link
    }

    /// Waits until every node registered (see [`CoordinatorLink::wait_registrations`]).
    pub fn wait_registrations(
        &self,
        timeout: Duration,
    ) -> std::result::Result<Vec<Register>, ProtocolError> {
        self.link.wait_registrations(Instant::now() + timeout)
    }

    fn convert(&self, round: u64, r: &ReceivedResponse) -> Result<Response> {
        let id = r.subsystem();
        let h = r.header();
        let status = WireStatus::from_code(h.status)
            .map_err(|e| transport_error(id, format!("round {round}: {e}")))?;
        let status = match status {
            WireStatus::Converged => SolveStatus::Converged,
            WireStatus::MaxIterations => SolveStatus::MaxIterations,
            WireStatus::MaxTime => SolveStatus::MaxTime,
            WireStatus::Stalled => SolveStatus::Stalled,
            WireStatus::Failed => {
                return Err(transport_error(
                    id,
                    format!("its local solve failed in round {round} (see its log)"),
                ))
            }
        };
        let seq = 2 * self.samples;
        let data = r.payload();
        let torques = match id {
            SubsystemId::Arm(_) => data[2 * seq..2 * seq + 2 * self.intervals].to_vec(),
            SubsystemId::Object => Vec::new(),
        };
        Ok(Response {
            positions: data[..seq].to_vec(),
            price: data[seq..2 * seq].to_vec(),
            torques,
            cost: h.local_cost,
            // Not on the wire; the coordination loop does not use it.
            objective: h.local_cost,
            report: SolveReport {
                status,
                iterations: h.iterations as usize,
                cost: h.local_cost,
                gradient_norm: h.gradient_norm,
                last_step: f64::NAN,
                decrement: f64::NAN,
                evaluations: 0,
                seconds: h.solve_seconds,
            },
        })
    }
}

impl Transport for Iceoryx2Transport {
    fn exchange(&mut self, round: u64, requests: &[Request<'_>]) -> Result<Vec<Response>> {
        let all = self.link.subsystems();
        let ids: Vec<SubsystemId> = requests.iter().map(|r| wire_id(r.subsystem)).collect();
        for (i, id) in ids.iter().enumerate() {
            if !all.contains(id) {
                return Err(transport_error(
                    id,
                    format!("round {round}: no such subsystem in this run"),
                ));
            }
            if ids[..i].contains(id) {
                return Err(transport_error(id, format!("round {round}: asked twice")));
            }
        }
        let seq = 2 * self.samples;
        for (r, id) in requests.iter().zip(&ids) {
            if r.first.len() != seq || r.second.len() != seq {
                return Err(transport_error(
                    id,
                    format!(
                        "round {round}: prediction sequences of {} and {} numbers, expected {seq}",
                        r.first.len(),
                        r.second.len()
                    ),
                ));
            }
            self.buffer.clear();
            self.buffer.extend_from_slice(r.first);
            self.buffer.extend_from_slice(r.second);
            let sent = match r.kind {
                RequestKind::Solve => self.link.send_prediction(*id, round, &self.buffer),
                RequestKind::Tangent => self.link.send_tangent(*id, round, &self.buffer),
            };
            sent.map_err(|e| {
                transport_error(
                    id,
                    format!("sending the {:?} request of round {round}: {e}", r.kind),
                )
            })?;
        }
        self.last_round = round;
        let started = Instant::now();
        let outcome = self
            .link
            .wait_responses_from(round, &ids, started + self.round_timeout)
            .map_err(|e| {
                transport_error(
                    culprit(&e),
                    format!("waiting for the responses of round {round}: {e}"),
                )
            })?;
        let received = match outcome {
            RoundOutcome::Complete(received) => received,
            RoundOutcome::TimedOut { missing, .. } => {
                return Err(transport_error(
                    names(&missing),
                    format!(
                        "no response to round {round} within {:.1} s",
                        self.round_timeout.as_secs_f64()
                    ),
                ))
            }
            RoundOutcome::NodesDied { dead, .. } => {
                return Err(transport_error(
                    names(&dead),
                    format!("node process died during round {round}"),
                ))
            }
            RoundOutcome::Interrupted => {
                return Err(transport_error(
                    "all",
                    format!("interrupted by a signal during round {round}"),
                ))
            }
        };
        debug!(
            round,
            seconds = started.elapsed().as_secs_f64(),
            "round trip done"
        );
        ids.iter()
            .map(|id| {
                let r = received
                    .iter()
                    .find(|r| r.subsystem() == *id)
                    .ok_or_else(|| transport_error(id, format!("no response in round {round}")))?;
                self.convert(round, r)
            })
            .collect()
    }

    fn shutdown(&mut self, reason: &str) {
        if self.shut_down {
            return;
        }
        self.shut_down = true;
        if let Err(e) = self.link.send_shutdown(self.last_round, reason) {
            warn!(error = %e, "could not tell every node to shut down");
        }
    }
}

impl Drop for Iceoryx2Transport {
    fn drop(&mut self) {
        self.shutdown("the coordinator stopped");
    }
}
