//! The coordination loop's [`Transport`] over iceoryx2: one round trip is "send every
//! node its predictions, wait for every response with a deadline".
//!
//! A [`RequestKind::Tangent`] request travels as a `Tangent` message and is answered in
//! the response layout with the tangents of positions, prices and torques; a
//! [`RequestKind::Adjoint`] request as an `Adjoint` message, answered with the weights
//! on the two predicted sequences in the places of positions and prices.
//!
//! Wire layout (see `docs/processes.md`): predictions are 2 sequences of `samples`
//! two-vectors (`first`, `second` of the [`Request`]); responses are positions, prices,
//! and for an arm a third sequence whose first `2N` numbers are its torques (zero-padded).
//! The layout is written and read by `subsystem_node::node::codec`, the one round codec of
//! both ends. Feature `process`: without it the library stays free of iceoryx2.
//!
//! Restarts (`--restarts N`, what `launch run --restart N` passes): when a node process
//! dies during a round, the transport waits for its replacement (respawned by the
//! supervisor) to register, sends it `Setup`, replays the last solve request the dead
//! process had served (so that it holds the same state for tangent rounds), resends its
//! request of the current round and keeps the answers the other nodes already gave.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use protocol::ipc::{CoordinatorLink, OnDeath, ReceivedResponse, RoundOutcome};
use protocol::{PredictionKind, ProtocolError, Register, SolveStatus as WireStatus, SubsystemId};
use subsystem_node::local::{Response, Subsystem};
use subsystem_node::model::Problem;
use subsystem_node::node::codec::{self, wire_id};
use tracing::{debug, info, warn};

use crate::transport::{Request, RequestKind, Transport};
use crate::{Error, Party, Result};

/// The core subsystem of a wire id (`arm-1` is `Arm(0)`).
fn core_id(id: SubsystemId) -> Subsystem {
    codec::core_id(id, usize::MAX).expect("every wire id names a subsystem without a bound")
}

/// Whom a transport error is about: a subsystem by its wire id, or a party.
trait Named {
    fn party(self) -> Party;
}

impl Named for SubsystemId {
    fn party(self) -> Party {
        Party::Subsystem(core_id(self))
    }
}

impl Named for &SubsystemId {
    fn party(self) -> Party {
        (*self).party()
    }
}

impl Named for Party {
    fn party(self) -> Party {
        self
    }
}

fn transport_error(about: impl Named, reason: impl Into<String>) -> Error {
    Error::Transport {
        party: about.party(),
        reason: reason.into(),
    }
}

/// Sends one request's payload as the message its kind calls for.
fn send(
    link: &CoordinatorLink,
    kind: RequestKind,
    id: SubsystemId,
    round: u64,
    data: &[f64],
) -> std::result::Result<(), ProtocolError> {
    let kind = match kind {
        RequestKind::Solve => PredictionKind::Predict,
        RequestKind::Tangent => PredictionKind::Tangent,
        RequestKind::Adjoint => PredictionKind::Adjoint,
        RequestKind::Simulate => PredictionKind::Simulate,
    };
    link.send_request(kind, id, round, data)
}

fn names(ids: &[SubsystemId]) -> Party {
    Party::of(&ids.iter().map(|id| core_id(*id)).collect::<Vec<_>>())
}

/// The subsystem a protocol error is about, when it says; else the round as a whole.
fn culprit(e: &ProtocolError) -> Party {
    e.subsystem().map_or(Party::Every, |s| s.party())
}

/// How the transport brings back a node whose process died.
#[derive(Debug, Clone)]
pub struct RestartPolicy {
    /// Restarts allowed per subsystem (0: a death ends the run).
    pub max_per_node: u32,
    /// How long to wait for the replacement to register.
    pub wait: Duration,
    /// What `Setup` carries.
    pub scenario_toml: String,
    /// The node settings in `Setup`.
    pub settings: Vec<u8>,
}

/// One restart the transport went through.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Restart {
    /// The subsystem.
    pub subsystem: SubsystemId,
    /// The round during which its process was found dead.
    pub round: u64,
    /// The pid of the replacement.
    pub pid: u32,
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
    policy: Option<RestartPolicy>,
    /// The last solve request (predictions) each subsystem answered or was sent.
    last_solve: BTreeMap<SubsystemId, Vec<f64>>,
    restarts: Vec<Restart>,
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
            policy: None,
            last_solve: BTreeMap::new(),
            restarts: Vec::new(),
        }
    }

    /// Restarts dead nodes as `policy` says instead of failing the round.
    pub fn with_restarts(mut self, policy: RestartPolicy) -> Self {
        self.policy = (policy.max_per_node > 0).then_some(policy);
        self
    }

    /// The restarts so far.
    pub fn restarts(&self) -> &[Restart] {
        &self.restarts
    }

    /// The link (registration and `Setup` go through it).
    pub fn link(&self) -> &CoordinatorLink {
        &self.link
    }

    /// Waits until every node registered (see [`CoordinatorLink::wait_registrations`]).
    /// With restarts allowed, a node that dies before registering is waited for again
    /// (the supervisor respawns it).
    pub fn wait_registrations(
        &self,
        timeout: Duration,
    ) -> std::result::Result<Vec<Register>, ProtocolError> {
        let on_death = if self.policy.is_some() {
            OnDeath::Wait
        } else {
            OnDeath::Fail
        };
        self.link
            .wait_registrations_of(&self.link.subsystems(), Instant::now() + timeout, on_death)
    }

    /// Brings `dead` back during `round`: waits for its replacement to register, sends
    /// `Setup`, replays its last solve request if it needs that state (a tangent now, or
    /// later rounds), then sends `current` (its request of this round, if still owed).
    fn recover(
        &mut self,
        dead: SubsystemId,
        round: u64,
        current: Option<(RequestKind, &[f64])>,
    ) -> Result<()> {
        let Some(policy) = self.policy.clone() else {
            return Err(transport_error(
                dead,
                format!("node process died during round {round}"),
            ));
        };
        let used = self.restarts.iter().filter(|r| r.subsystem == dead).count() as u32;
        if used >= policy.max_per_node {
            return Err(transport_error(
                dead,
                format!(
                    "node process died during round {round} and its restarts are exhausted ({used} of {} used)",
                    policy.max_per_node
                ),
            ));
        }
        warn!(subsystem = %dead, round, "node process died; waiting for its replacement");
        let registered = self
            .link
            .wait_registrations_of(&[dead], Instant::now() + policy.wait, OnDeath::Wait)
            .map_err(|e| {
                transport_error(
                    dead,
                    format!(
                        "waiting for the replacement of its dead process in round {round}: {e}"
                    ),
                )
            })?;
        let pid = registered.first().map_or(0, |r| r.pid);
        self.link
            .send_setup(dead, &policy.scenario_toml, &policy.settings)
            .map_err(|e| transport_error(dead, format!("sending Setup after a restart: {e}")))?;
        self.restarts.push(Restart {
            subsystem: dead,
            round,
            pid,
        });
        info!(subsystem = %dead, round, pid, restart = used + 1, "node restarted");
        let needs_base = !matches!(current, Some((RequestKind::Solve, _)));
        if needs_base {
            if let Some(base) = self.last_solve.get(&dead).cloned() {
                // The replacement starts from round 0, so any round below the current one is
                // fresh to it; the current request follows at `round`.
                let replay = if current.is_some() { round - 1 } else { round };
                send(&self.link, RequestKind::Solve, dead, replay, &base)
                    .map_err(|e| transport_error(dead, format!("replaying its last solve: {e}")))?;
                match self
                    .link
                    .wait_responses_from(replay, &[dead], Instant::now() + self.round_timeout)
                    .map_err(|e| transport_error(dead, format!("replaying its last solve: {e}")))?
                {
                    RoundOutcome::Complete(_) => {
                        info!(subsystem = %dead, round, replayed = replay, "last solve replayed to the replacement")
                    }
                    RoundOutcome::NodesDied { .. } => {
                        return self.recover(dead, round, current);
                    }
                    other => {
                        return Err(transport_error(
                            dead,
                            format!("replaying its last solve after a restart: {other:?}"),
                        ))
                    }
                }
            }
        }
        if let Some((kind, data)) = current {
            send(&self.link, kind, dead, round, data).map_err(|e| {
                transport_error(
                    dead,
                    format!("resending round {round} after a restart: {e}"),
                )
            })?;
        }
        Ok(())
    }

    fn convert(&self, round: u64, r: &ReceivedResponse) -> Result<Response> {
        let id = r.subsystem();
        let h = r.header();
        let status = WireStatus::from_code(h.status)
            .map_err(|e| transport_error(id, format!("round {round}: {e}")))?;
        if status == WireStatus::Failed {
            // The coordination loop reports a diverged local solve with the subsystem and
            // the round, and writes what it had.
            warn!(subsystem = %id, round, "its local computation failed (see its log)");
        }
        Ok(codec::read_response(
            id,
            h,
            status,
            r.payload(),
            self.samples,
            self.intervals,
        ))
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
        if let Some(r) = requests.first() {
            self.link.set_stage(r.stage.index, r.stage.weight);
        }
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
            codec::write_request(&mut self.buffer, r.first, r.second);
            send(&self.link, r.kind, *id, round, &self.buffer).map_err(|e| {
                transport_error(
                    id,
                    format!("sending the {:?} request of round {round}: {e}", r.kind),
                )
            })?;
        }
        self.last_round = round;
        for (r, id) in requests.iter().zip(&ids) {
            if r.kind == RequestKind::Solve {
                codec::write_request(self.last_solve.entry(*id).or_default(), r.first, r.second);
            }
        }
        let started = Instant::now();
        let mut answers: Vec<Option<Response>> = ids.iter().map(|_| None).collect();
        let mut deadline = started + self.round_timeout;
        loop {
            let pending: Vec<SubsystemId> = ids
                .iter()
                .zip(&answers)
                .filter(|(_, a)| a.is_none())
                .map(|(id, _)| *id)
                .collect();
            if pending.is_empty() {
                break;
            }
            let outcome = self
                .link
                .wait_responses_from(round, &pending, deadline)
                .map_err(|e| {
                    transport_error(
                        culprit(&e),
                        format!("waiting for the responses of round {round}: {e}"),
                    )
                })?;
            let (received, dead) = match outcome {
                RoundOutcome::Complete(received) => (received, Vec::new()),
                RoundOutcome::TimedOut { missing, .. } => {
                    return Err(transport_error(
                        names(&missing),
                        format!(
                            "no response to round {round} within {:.1} s (alive but not answering)",
                            self.round_timeout.as_secs_f64()
                        ),
                    ))
                }
                RoundOutcome::NodesDied { dead, received, .. } => {
                    if self.policy.is_none() {
                        return Err(transport_error(
                            names(&dead),
                            format!("node process died during round {round}"),
                        ));
                    }
                    (received, dead)
                }
                RoundOutcome::Interrupted => {
                    return Err(transport_error(
                        Party::Coordinator,
                        format!("interrupted by a signal during round {round}"),
                    ))
                }
            };
            for r in &received {
                if let Some(k) = ids.iter().position(|id| *id == r.subsystem()) {
                    answers[k] = Some(self.convert(round, r)?);
                }
            }
            drop(received);
            for d in dead {
                let k = ids.iter().position(|id| *id == d);
                let current = k.filter(|&k| answers[k].is_none()).map(|k| {
                    let mut data = Vec::with_capacity(2 * seq);
                    codec::write_request(&mut data, requests[k].first, requests[k].second);
                    (requests[k].kind, data)
                });
                self.recover(
                    d,
                    round,
                    current.as_ref().map(|(kind, d)| (*kind, d.as_slice())),
                )?;
            }
            deadline = Instant::now() + self.round_timeout;
        }
        debug!(
            round,
            seconds = started.elapsed().as_secs_f64(),
            "round trip done"
        );
        ids.iter()
            .zip(answers)
            .map(|(id, a)| {
                a.ok_or_else(|| transport_error(id, format!("no response in round {round}")))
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
