//! The node's round loop as a library type, free of any particular transport: it waits
//! for `Setup` (scenario and settings), builds its local problem, answers `Ready`, then
//! per round decodes the request, solves (warm-started from the previous round) or takes
//! a derivative, and answers, until `Shutdown`, a signal, the coordinator's death or the
//! idle deadline.
//!
//! It talks to the coordinator through a [`Link`]: the iceoryx2 link of a node process
//! (`super::process`), or an in-memory one in tests (`super::memory`), so a test can drive
//! the very loop a process runs, and recorded requests can be replayed.

use std::time::{Duration, Instant};

use protocol::ipc::NodeEvent;
use protocol::{
    Answer, ControlToNode, Expected, PredictionHeader, ProtocolError, RoundRule, Setup, Shape,
    SolveSummary, SubsystemId, ToNode, WireError,
};
use tracing::{debug, info, warn};

use super::codec;
use crate::local::{LocalProblem, Stage};
use crate::model::Problem;
use crate::receding::Measurement;
use crate::scenario::parse_scenario;
use crate::settings::NodeSettings;
use crate::solver::Stopwatch;
use crate::{Error, Result};

/// What the round loop needs of its link to the coordinator.
pub trait Link {
    /// A received request, still to be decoded (it may hold shared memory until dropped).
    type Message;

    /// The subsystem this link serves.
    fn subsystem(&self) -> SubsystemId;
    /// The session nonce, once a `Setup` for this subsystem arrived.
    fn nonce(&self) -> Option<u64>;
    /// The next event, or `Ok(None)` when `deadline` passes first.
    fn wait(
        &mut self,
        deadline: Instant,
    ) -> std::result::Result<Option<NodeEvent<Self::Message>>, ProtocolError>;
    /// The header and payload of a received request.
    fn parts<'m>(&self, message: &'m Self::Message) -> (&'m PredictionHeader, &'m [f64]);
    /// Makes room for responses of `capacity` numbers (called once, after `Setup`).
    fn set_response_capacity(&mut self, capacity: usize) -> std::result::Result<(), ProtocolError>;
    /// Tells the coordinator that `Setup` is done, `setup` after it arrived.
    fn send_ready(&self, setup: Duration) -> std::result::Result<(), ProtocolError>;
    /// Sends the answer of `round`.
    fn send_response(&self, answer: Answer<'_>) -> std::result::Result<(), ProtocolError>;
    /// Opens the plant's services (a closed loop; called once, after `Setup`). A link
    /// without a plant refuses.
    fn open_plant(&mut self, _plan_len: usize) -> std::result::Result<(), ProtocolError> {
        Err(no_plant(self.subsystem()))
    }
    /// The plant's measurement of `step` for this subsystem.
    fn measurement(&self, step: u64) -> std::result::Result<Vec<f64>, ProtocolError> {
        let _ = step;
        Err(no_plant(self.subsystem()))
    }
    /// Hands the arm's plan of `step` to the plant.
    fn send_plan(&self, step: u64, torques: &[f64]) -> std::result::Result<(), ProtocolError> {
        let _ = (step, torques);
        Err(no_plant(self.subsystem()))
    }
}

fn no_plant(subsystem: SubsystemId) -> ProtocolError {
    protocol::LinkError::Closed(format!("the link of {subsystem} has no plant")).into()
}

/// How a node's service ended without an error.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum End {
    /// The coordinator said stop, for this reason.
    Shutdown(String),
    /// SIGINT or SIGTERM.
    Signal,
}

fn link_error(what: impl Into<String>) -> impl FnOnce(ProtocolError) -> Error {
    let what = what.into();
    move |source| Error::Link {
        what,
        source: Box::new(source),
    }
}

/// What a request asks of the node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ask {
    Solve,
    Tangent,
    Adjoint,
    /// Report with the torques held (a start exchange).
    Simulate,
    /// A closed-loop step begins.
    Step,
    /// Hand the step's plan to the plant.
    Commit,
}

/// The node's local problem once `Setup` arrived, with its message shapes and its reusable
/// response buffer.
#[derive(Debug)]
pub struct Worker {
    local: LocalProblem,
    prediction: Shape,
    response: Shape,
    samples: usize,
    payload: Vec<f64>,
    /// Benchmarking: answer with zeros without solving.
    trivial: bool,
    /// A closed loop (the plant's services are open).
    closed_loop: bool,
}

impl Worker {
    /// The local problem of `id` for `setup`, warmed up (see [`LocalProblem::warm_up`]).
    pub fn new(id: SubsystemId, setup: &Setup) -> Result<Self> {
        let settings = NodeSettings::decode(&setup.settings)
            .map_err(|e| Error::Setup(format!("settings: {e}")))?;
        let scenario = parse_scenario(&setup.scenario_toml)
            .map_err(|e| Error::Setup(format!("scenario: {e}")))?;
        let problem = Problem::new(&scenario);
        let arms = problem.arm_count();
        let subsystem = codec::core_id(id, arms).ok_or_else(|| {
            Error::Setup(format!(
                "subsystem {id} is not part of scenario {:?}: it has {arms} arms (arm-1 .. arm-{arms}) and the object",
                scenario.name
            ))
        })?;
        let mut local =
            LocalProblem::new(&problem, subsystem, settings.local_kind, settings.solver)?;
        // Fault the workspaces in now, not in the first rounds (see `warm_up`).
        if !settings.trivial {
            local.warm_up()?;
        }
        let samples = problem.samples();
        let wire_samples = u32::try_from(samples)
            .map_err(|_| Error::Setup(format!("{samples} samples exceed the wire's u32")))?;
        let prediction = Shape::new(codec::REQUEST_SEQUENCES, wire_samples);
        let response = Shape::new(codec::response_sequences(id), wire_samples);
        if problem.intervals > samples {
            return Err(Error::Setup(format!(
                "the torques of {id} do not fit in one sequence"
            )));
        }
        let len = response
            .payload_len()
            .ok_or_else(|| Error::Setup("response too large".into()))?;
        info!(subsystem = %id, scenario = %scenario.name, kind = ?settings.local_kind, samples, "set up");
        Ok(Self {
            local,
            prediction,
            response,
            samples,
            payload: vec![0.0; len],
            trivial: settings.trivial,
            closed_loop: settings.closed_loop,
        })
    }

    /// The response payload's length.
    pub fn response_len(&self) -> usize {
        self.payload.len()
    }

    /// The numbers of a plan: `2N` for an arm, none for the object.
    fn plan_len(&self) -> usize {
        self.local.torques().len()
    }

    /// Starts closed-loop step `step` from the plant's `measurement` (see
    /// [`protocol::plant::measurement_len`]) with the warm start at the head of `data`;
    /// the response is zeros.
    fn begin_step(&mut self, step: u64, measurement: &[f64], data: &[f64]) -> Result<SolveSummary> {
        let clock = Stopwatch::start();
        let four = |k: usize| -> Option<[f64; 4]> { measurement.get(k..k + 4)?.try_into().ok() };
        let m = match self.local.subsystem {
            crate::local::Subsystem::Arm(_) => Measurement {
                arm: four(0),
                object: four(4),
            },
            crate::local::Subsystem::Object => Measurement {
                arm: None,
                object: four(0),
            },
        };
        let step = usize::try_from(step).map_err(|_| Error::Step(format!("step {step}")))?;
        self.local.begin_step(step, &m)?;
        let n = self.plan_len();
        if n > 0 {
            self.local.set_torques(&data[..n])?;
        }
        self.payload.fill(0.0);
        let (wall, cpu) = clock.read();
        Ok(codec::computed_summary(wall, cpu))
    }

    /// Computes what `ask` asks for `data` and fills the response payload.
    fn compute(&mut self, ask: Ask, data: &[f64], stage: Stage) -> Result<SolveSummary> {
        if ask == Ask::Solve || ask == Ask::Simulate {
            self.local.enter_stage(stage)?;
        } else {
            self.local.check_stage(stage)?;
        }
        if self.trivial {
            self.payload.fill(0.0);
            return Ok(codec::computed_summary(0.0, 0.0));
        }
        let (first, second) = codec::split_request(data, self.samples);
        let (positions, price, torques, summary) = match ask {
            Ask::Solve | Ask::Simulate => {
                let r = if ask == Ask::Simulate {
                    self.local.simulate(first, second)?
                } else {
                    self.local.respond(first, second)?
                };
                let summary = codec::solve_summary(&r);
                (r.positions, r.price, r.torques, summary)
            }
            Ask::Step | Ask::Commit => {
                return Err(Error::Step(
                    "a closed-loop request served as a round".into(),
                ))
            }
            Ask::Tangent | Ask::Adjoint => {
                let clock = Stopwatch::start();
                let t = if ask == Ask::Tangent {
                    self.local.tangent(first, second)?
                } else {
                    self.local.adjoint(first, second)?
                };
                let (wall, cpu) = clock.read();
                (
                    t.positions,
                    t.price,
                    t.torques,
                    codec::computed_summary(wall, cpu),
                )
            }
        };
        codec::write_response(
            &mut self.payload,
            self.samples,
            &positions,
            &price,
            &torques,
        );
        Ok(summary)
    }
}

/// One subsystem's round server over a [`Link`].
#[derive(Debug)]
pub struct Server<L> {
    link: L,
    idle: Duration,
}

impl<L: Link> Server<L> {
    /// Serves `link`, giving up after `idle` without any message from the coordinator.
    pub fn new(link: L, idle: Duration) -> Self {
        Self { link, idle }
    }

    /// The link (for what the process does after the service).
    pub fn link(&self) -> &L {
        &self.link
    }

    /// Gives the link back.
    pub fn into_link(self) -> L {
        self.link
    }

    /// Waits for `Setup`, then serves rounds until the service ends.
    pub fn serve(&mut self) -> Result<End> {
        let mut worker = match self.setup()? {
            Ok(worker) => worker,
            Err(end) => return Ok(end),
        };
        let id = self.link.subsystem();
        let mut next_round = 0u64;
        loop {
            let message = match self.next_event("waiting for predictions", next_round)? {
                NodeEvent::Prediction(m) => m,
                NodeEvent::Control(ControlToNode::Shutdown(s)) => {
                    return Ok(End::Shutdown(s.reason))
                }
                NodeEvent::Control(ControlToNode::Setup(_)) => {
                    warn!(subsystem = %id, "second Setup ignored");
                    continue;
                }
                NodeEvent::TerminationRequested => return Ok(End::Signal),
                NodeEvent::CoordinatorDied => unreachable!("next_event turns it into an error"),
            };
            let (header, data) = self.link.parts(&message);
            let expected = Expected {
                nonce: self.link.nonce().unwrap_or(0),
                subsystem: id,
                round: RoundRule::AtLeast(next_round),
                shape: worker.prediction,
            };
            let (prediction, ask) =
                match protocol::coordinator_to_node::decode(header, data, &expected) {
                    Ok(ToNode::Predict(p)) => (p, Ask::Solve),
                    Ok(ToNode::Tangent(p)) => (p, Ask::Tangent),
                    Ok(ToNode::Adjoint(p)) => (p, Ask::Adjoint),
                    Ok(ToNode::Simulate(p)) => (p, Ask::Simulate),
                    Ok(ToNode::Step(p)) => (p, Ask::Step),
                    Ok(ToNode::Commit(p)) => (p, Ask::Commit),
                    Ok(ToNode::Shutdown { round, .. }) => {
                        return Ok(End::Shutdown(format!(
                            "shutdown on the prediction channel at round {round}"
                        )))
                    }
                    Err(WireError::RoundMismatch { got, .. }) => {
                        debug!(subsystem = %id, got, next_round, "stale prediction dropped");
                        continue;
                    }
                    Err(e @ WireError::NonceMismatch { .. }) => {
                        warn!(subsystem = %id, error = %e, "prediction of another session dropped");
                        continue;
                    }
                    Err(e) => return Err(link_error("invalid prediction")(e.into())),
                };
            let round = prediction.round;
            let stage = Stage {
                index: prediction.stage,
                weight: prediction.proximal_weight,
            };
            let answer = match ask {
                Ask::Step | Ask::Commit => {
                    self.closed_loop(&mut worker, ask, prediction.step, prediction.data)
                }
                _ => worker.compute(ask, prediction.data, stage),
            };
            drop(message);
            self.answer(&mut worker, round, ask, answer)?;
            next_round = round + 1;
        }
    }

    /// A `Step` (the plant's measurement, the warm start) or a `Commit` (an arm hands its
    /// plan to the plant).
    fn closed_loop(
        &mut self,
        worker: &mut Worker,
        ask: Ask,
        step: u64,
        data: &[f64],
    ) -> Result<SolveSummary> {
        if !worker.closed_loop {
            return Err(Error::Step(format!(
                "a closed-loop request for step {step} in an open-loop run"
            )));
        }
        let n = worker.plan_len();
        if data.len() < n {
            return Err(Error::Step(format!(
                "a request for step {step} without a plan"
            )));
        }
        if ask == Ask::Step {
            let measurement = self.link.measurement(step).map_err(link_error(format!(
                "reading the measurement of step {step}"
            )))?;
            return worker.begin_step(step, &measurement, data);
        }
        if n > 0 {
            self.link
                .send_plan(step, &data[..n])
                .map_err(link_error(format!(
                    "handing the plan of step {step} to the plant"
                )))?;
        }
        worker.payload.fill(0.0);
        Ok(codec::computed_summary(0.0, 0.0))
    }

    /// Waits for `Setup` and builds the worker; `Err(end)` if the service ended first.
    fn setup(&mut self) -> Result<std::result::Result<Worker, End>> {
        let id = self.link.subsystem();
        loop {
            match self.next_event("waiting for Setup", 0)? {
                NodeEvent::Control(ControlToNode::Setup(setup)) => {
                    let received = Instant::now();
                    let worker = Worker::new(id, &setup)?;
                    self.link
                        .set_response_capacity(worker.response_len())
                        .map_err(link_error("sizing the response publisher"))?;
                    if worker.closed_loop {
                        self.link
                            .open_plant(worker.plan_len().max(1))
                            .map_err(link_error("opening the plant's services"))?;
                    }
                    self.link
                        .send_ready(received.elapsed())
                        .map_err(link_error("reporting the setup done"))?;
                    return Ok(Ok(worker));
                }
                NodeEvent::Control(ControlToNode::Shutdown(s)) => {
                    return Ok(Err(End::Shutdown(s.reason)))
                }
                NodeEvent::Prediction(_) => {
                    warn!(subsystem = %id, "prediction before Setup dropped")
                }
                NodeEvent::TerminationRequested => return Ok(Err(End::Signal)),
                NodeEvent::CoordinatorDied => unreachable!("next_event turns it into an error"),
            }
        }
    }

    /// The next event within the idle time; silence and the coordinator's death are
    /// errors.
    fn next_event(&mut self, what: &str, round: u64) -> Result<NodeEvent<L::Message>> {
        match self
            .link
            .wait(Instant::now() + self.idle)
            .map_err(link_error(what))?
        {
            None => Err(Error::CoordinatorGone(format!(
                "no message from the coordinator for {} s ({what}); giving up",
                self.idle.as_secs_f64()
            ))),
            Some(NodeEvent::CoordinatorDied) => Err(Error::CoordinatorGone(format!(
                "the coordinator died ({what}, round {round})"
            ))),
            Some(event) => Ok(event),
        }
    }

    /// Sends the answer of `round`, or, when its computation failed, a failed status (so
    /// the coordinator learns it at once) and the error.
    fn answer(
        &mut self,
        worker: &mut Worker,
        round: u64,
        ask: Ask,
        answer: Result<SolveSummary>,
    ) -> Result<()> {
        let id = self.link.subsystem();
        match answer {
            Ok(summary) => {
                let answer = Answer {
                    round,
                    shape: worker.response,
                    summary,
                    data: &worker.payload,
                };
                self.link
                    .send_response(answer)
                    .map_err(link_error(format!("sending the response of round {round}")))?;
                debug!(subsystem = %id, round, iterations = summary.iterations, cost = summary.local_cost, seconds = summary.solve_seconds, ?ask, "round answered");
                Ok(())
            }
            Err(e) => {
                worker.payload.fill(0.0);
                let answer = Answer {
                    round,
                    shape: worker.response,
                    summary: codec::failed_summary(),
                    data: &worker.payload,
                };
                if let Err(send) = self.link.send_response(answer) {
                    warn!(subsystem = %id, error = %send, "could not report the failed computation");
                }
                Err(Error::Round {
                    round,
                    source: Box::new(e),
                })
            }
        }
    }
}
