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
        RequestKind::Step => PredictionKind::Step,
        RequestKind::Commit => PredictionKind::Commit,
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
    /// The wire round of the current closed-loop step's `Step` message: a coordination's
    /// rounds, counted from 1 in every step, travel as `base + round` (0 in an open loop).
    base: u64,
    shut_down: bool,
    policy: Option<RestartPolicy>,
    /// The last solve request (predictions) each subsystem answered or was sent, in the
    /// current closed-loop step.
    last_solve: BTreeMap<SubsystemId, Vec<f64>>,
    restarts: Vec<Restart>,
    /// The closed-loop step under way and its warm start (what a replacement node is
    /// brought to before it rejoins).
    step: Option<(usize, Vec<f64>)>,
    /// Asks the plant to publish the step's measurement to a subsystem again.
    republish: Option<Republish>,
}

/// How the transport asks the plant to publish a step's measurement to a replacement
/// node again: `(subsystem, step)`; an error says why it could not.
pub struct Republish(pub Box<dyn Fn(SubsystemId, u64) -> std::result::Result<(), String>>);

impl std::fmt::Debug for Republish {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Republish")
    }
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
            base: 0,
            shut_down: false,
            policy: None,
            last_solve: BTreeMap::new(),
            restarts: Vec::new(),
            step: None,
            republish: None,
        }
    }

    /// In a closed loop: how to have the plant publish a step's measurement again to a
    /// node that replaced a dead one.
    pub fn set_republish(&mut self, republish: Republish) {
        self.republish = Some(republish);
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
        if let Some((step, warm)) = self.step.clone() {
            let current_step = matches!(current, Some((RequestKind::Step, _)));
            self.restore_step(dead, round, step, &warm, current_step, policy.wait)?;
        }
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

    /// Brings the replacement of `dead` to closed-loop step `step`: waits for its `Ready`
    /// (it has opened the plant's services), has the plant publish it the step's
    /// measurement again, and, unless the current request is that `Step` itself, sends
    /// it the step's `Step` with the warm start.
    fn restore_step(
        &mut self,
        dead: SubsystemId,
        round: u64,
        step: usize,
        warm: &[f64],
        current_is_step: bool,
        wait: Duration,
    ) -> Result<()> {
        let failed = |what: &str| {
            let what = what.to_owned();
            move |e: String| {
                transport_error(dead, format!("{what} of step {step} after a restart: {e}"))
            }
        };
        self.link
            .wait_ready_of(&[dead], Instant::now() + wait)
            .map_err(|e| failed("waiting for the replacement's setup")(e.to_string()))?;
        let republish = self.republish.as_ref().ok_or_else(|| {
            transport_error(
                dead,
                format!("step {step}: no plant to publish its measurement again"),
            )
        })?;
        (republish.0)(dead, step as u64).map_err(failed("publishing the measurement"))?;
        if current_is_step {
            return Ok(());
        }
        let data = self.step_payload(core_id(dead), warm)?;
        send(&self.link, RequestKind::Step, dead, self.base, &data)
            .map_err(|e| failed("sending the Step")(e.to_string()))?;
        match self
            .link
            .wait_responses_from(self.base, &[dead], Instant::now() + self.round_timeout)
            .map_err(|e| failed("the Step")(e.to_string()))?
        {
            RoundOutcome::Complete(_) => {
                info!(subsystem = %dead, round, step, "the replacement is at the loop's step");
                Ok(())
            }
            RoundOutcome::NodesDied { .. } => Err(transport_error(
                dead,
                format!("its replacement died too, in step {step}"),
            )),
            other => Err(failed("the Step")(format!("{other:?}"))),
        }
    }

    /// The first sequence of a `Step` or `Commit` for `s`: an arm's `2N` numbers of
    /// `plan` (per arm `2N`, concatenated) at its head, zeros elsewhere.
    fn step_first(&self, s: Subsystem, plan: &[f64]) -> Result<Vec<f64>> {
        let two_n = 2 * self.intervals;
        let mut first = vec![0.0; 2 * self.samples];
        if let Subsystem::Arm(a) = s {
            let part = plan.get(a * two_n..(a + 1) * two_n).ok_or_else(|| {
                transport_error(
                    Party::Coordinator,
                    format!("a plan of {} numbers", plan.len()),
                )
            })?;
            first[..two_n].copy_from_slice(part);
        }
        Ok(first)
    }

    /// The whole request payload of a `Step` or `Commit` for `s` (see [`Self::step_first`]).
    fn step_payload(&self, s: Subsystem, plan: &[f64]) -> Result<Vec<f64>> {
        let mut data = Vec::with_capacity(4 * self.samples);
        codec::write_request(
            &mut data,
            &self.step_first(s, plan)?,
            &vec![0.0; 2 * self.samples],
        );
        Ok(data)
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

impl Iceoryx2Transport {
    /// Sends `kind` for closed-loop step `step` to every subsystem (an arm's `2N` numbers
    /// of `plan` in its first sequence) as the next wire round, and waits for the answers.
    fn step_round(&mut self, kind: RequestKind, step: usize, plan: &[f64]) -> Result<()> {
        let subsystems: Vec<Subsystem> = self.link.subsystems().into_iter().map(core_id).collect();
        let zeros = vec![0.0; 2 * self.samples];
        let firsts = subsystems
            .iter()
            .map(|s| self.step_first(*s, plan))
            .collect::<Result<Vec<_>>>()?;
        let requests: Vec<Request<'_>> = subsystems
            .iter()
            .zip(&firsts)
            .map(|(s, first)| Request {
                subsystem: *s,
                kind,
                first,
                second: &zeros,
                stage: Default::default(),
            })
            .collect();
        self.link.set_step(step as u64);
        let round = self.last_round + 1;
        self.exchange_wire(round, &requests)?;
        Ok(())
    }
}

impl crate::closed_loop::StepTransport for Iceoryx2Transport {
    fn begin_step(
        &mut self,
        step: usize,
        _measured: &subsystem_node::receding::SystemState,
        warm_start: &[f64],
    ) -> Result<()> {
        // Each node reads its part of the measured state from the plant.
        self.step = Some((step, warm_start.to_vec()));
        self.last_solve.clear();
        self.step_round(RequestKind::Step, step, warm_start)?;
        self.base = self.last_round;
        Ok(())
    }

    fn commit_step(&mut self, step: usize, plan: &[f64]) -> Result<()> {
        self.step_round(RequestKind::Commit, step, plan)
    }
}

impl Transport for Iceoryx2Transport {
    fn exchange(&mut self, round: u64, requests: &[Request<'_>]) -> Result<Vec<Response>> {
        self.exchange_wire(self.base + round, requests)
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

impl Iceoryx2Transport {
    /// One round trip as wire round `round`.
    fn exchange_wire(&mut self, round: u64, requests: &[Request<'_>]) -> Result<Vec<Response>> {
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
}

impl Drop for Iceoryx2Transport {
    fn drop(&mut self) {
        self.shutdown("the coordinator stopped");
    }
}
