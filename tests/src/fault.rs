//! Fault injection for the reliability tests: a node that crashes, hangs, ignores SIGTERM
//! or sends bad messages (in the manner of dora's `tests/fault_tolerance`), so that the
//! tests can check how the rest of a run copes.
//!
//! It is a [`Link`] decorator around the node's real iceoryx2 link, used only by the
//! `armada-fault-node` binary of this test crate: the production node (`subsystem-node`,
//! `launch node`) contains none of it. Tests start it through `launch run` with
//! `ARMADA_NODE_PROGRAM` naming this binary.
//!
//! `ARMADA_FAULT` is a comma-separated list of `<subsystem>=<fault>` or
//! `<subsystem>@<N>=<fault>`; a node applies only the entries of its own subsystem and its
//! own incarnation (`ARMADA_INCARNATION`, set by `launch run --restart` on a respawned
//! node): `N`, 0 when not given, so a restarted node behaves unless an entry names its
//! incarnation. `K` is the coordinator's round number (from 1):
//!
//! | fault | what the node does |
//! |---|---|
//! | `crash-before-node` | aborts before it creates its iceoryx2 node (only its pipes tell) |
//! | `crash-after-register` | aborts (no cleanup, like SIGKILL) right after registering |
//! | `crash-in-setup` | aborts on receiving `Setup`, before it answers `Ready` |
//! | `pause-in-setup:MS` | sleeps `MS` milliseconds on receiving `Setup`, before it sets up |
//! | `crash-at-round:K` | aborts on receiving the predictions of round `K` (or later) |
//! | `hang-at-round:K` | from round `K` on answers nothing and ignores `Shutdown` (alive but stuck; gives up after 60 s) |
//! | `ignore-sigterm` | logs SIGINT/SIGTERM and carries on |
//! | `garbage-at-round:K` | answers round `K` with a header whose shape is wrong |
//! | `version-at-round:K` | answers round `K` with another protocol version |
//! | `nan-at-round:K` | answers round `K` with NaN positions and a "converged" status |
//! | `fail-at-round:K` | answers round `K` with the status "local solve failed" |
//! | `short-at-round:K` | answers round `K` with one number fewer than its header promises |
//! | `wrong-nonce` | sends, before every answer, a forged one with another nonce and NaN data |
//!
//! A malformed value stops the node with an error naming the variable.

use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use protocol::ipc::{NodeEvent, NodeLink, ReceivedPrediction};
use protocol::{
    Answer, ControlToNode, PredictionHeader, ProtocolError, ResponseHeader, SolveStatus,
    SubsystemId,
};
use subsystem_node::node::Link;
use tracing::{debug, warn};

/// The variable.
pub const VAR: &str = "ARMADA_FAULT";

/// One fault due at a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// Abort.
    Crash,
    /// Answer nothing from then on.
    Hang,
    /// A header with a wrong shape.
    Garbage,
    /// Another protocol version.
    Version,
    /// NaN positions, "converged".
    Nan,
    /// The status "failed".
    Fail,
    /// One number fewer than promised.
    Short,
}

/// The faults of one node.
#[derive(Debug, Default, Clone)]
pub struct Faults {
    /// Abort before creating the iceoryx2 node.
    pub crash_before_node: bool,
    /// Abort right after registering.
    pub crash_after_register: bool,
    /// Abort on `Setup`.
    pub crash_in_setup: bool,
    /// Sleep this long on `Setup` (a window in which the coordinator can be killed).
    pub pause_in_setup: Option<Duration>,
    /// Carry on after SIGINT/SIGTERM.
    pub ignore_sigterm: bool,
    /// Forge an answer with another nonce before every answer.
    pub wrong_nonce: bool,
    at: Vec<(u64, Fault)>,
}

impl Faults {
    /// The faults `spec` (the value of `ARMADA_FAULT`) gives `id` in its `incarnation`
    /// (0 for the first process, `n` for its `n`-th restart).
    pub fn parse(spec: &str, id: SubsystemId, incarnation: u32) -> Result<Self> {
        let mut faults = Self::default();
        for entry in spec.split(',').map(str::trim).filter(|e| !e.is_empty()) {
            let (who, what) = entry
                .split_once('=')
                .with_context(|| format!("{VAR}: entry {entry:?} is not <subsystem>=<fault>"))?;
            let (who, wanted) = match who.split_once('@') {
                Some((who, n)) => (
                    who,
                    n.parse::<u32>().with_context(|| {
                        format!("{VAR}: incarnation {n:?} of {entry:?} is not a number")
                    })?,
                ),
                None => (who, 0),
            };
            let who: SubsystemId = who
                .parse()
                .with_context(|| format!("{VAR}: entry {entry:?}"))?;
            if who != id || wanted != incarnation {
                continue;
            }
            let (name, round) = match what.split_once(':') {
                Some((n, k)) => (
                    n,
                    Some(k.parse::<u64>().with_context(|| {
                        format!("{VAR}: round {k:?} of {entry:?} is not a number")
                    })?),
                ),
                None => (what, None),
            };
            let timed = |f| -> Result<(u64, Fault)> {
                Ok((
                    round.with_context(|| format!("{VAR}: {name} needs a round: {name}:K"))?,
                    f,
                ))
            };
            match name {
                "crash-before-node" => faults.crash_before_node = true,
                "crash-after-register" => faults.crash_after_register = true,
                "crash-in-setup" => faults.crash_in_setup = true,
                "pause-in-setup" => {
                    let ms = round
                        .with_context(|| format!("{VAR}: {name} needs milliseconds: {name}:MS"))?;
                    faults.pause_in_setup = Some(Duration::from_millis(ms));
                }
                "ignore-sigterm" => faults.ignore_sigterm = true,
                "wrong-nonce" => faults.wrong_nonce = true,
                "crash-at-round" => faults.at.push(timed(Fault::Crash)?),
                "hang-at-round" => faults.at.push(timed(Fault::Hang)?),
                "garbage-at-round" => faults.at.push(timed(Fault::Garbage)?),
                "version-at-round" => faults.at.push(timed(Fault::Version)?),
                "nan-at-round" => faults.at.push(timed(Fault::Nan)?),
                "fail-at-round" => faults.at.push(timed(Fault::Fail)?),
                "short-at-round" => faults.at.push(timed(Fault::Short)?),
                other => bail!("{VAR}: unknown fault {other:?} in {entry:?}"),
            }
        }
        Ok(faults)
    }

    /// Whether any fault is set.
    pub fn any(&self) -> bool {
        self.crash_before_node
            || self.crash_after_register
            || self.crash_in_setup
            || self.pause_in_setup.is_some()
            || self.ignore_sigterm
            || self.wrong_nonce
            || !self.at.is_empty()
    }

    /// The fault due at `round`: crash and hang from their round on, the others at
    /// exactly theirs.
    pub fn at(&self, round: u64) -> Option<Fault> {
        self.at.iter().find_map(|&(k, f)| match f {
            Fault::Crash | Fault::Hang if round >= k => Some(f),
            _ if round == k => Some(f),
            _ => None,
        })
    }
}

/// Dies without any cleanup.
pub fn crash(id: SubsystemId, when: &str) -> ! {
    eprintln!("subsystem-node {id}: fault injection: crashing {when}");
    std::process::abort()
}

/// The node's iceoryx2 link with faults.
#[derive(Debug)]
pub struct FaultyLink {
    inner: NodeLink,
    faults: Faults,
}

impl FaultyLink {
    /// Wraps `inner` (just opened and registered) with `faults`.
    pub fn new(inner: NodeLink, faults: Faults) -> Self {
        let id = inner.subsystem();
        if faults.any() {
            warn!(subsystem = %id, faults = ?faults, "fault injection active ({VAR})");
        }
        if faults.crash_after_register {
            crash(id, "after registering");
        }
        Self { inner, faults }
    }

    /// Alive but stuck: waits (woken by events, never spinning) and answers nothing, not
    /// even `Shutdown`; leaves on a signal unless SIGTERM is ignored too, or after 60 s.
    fn hang(&mut self, round: u64) -> Result<Option<NodeEvent>, ProtocolError> {
        let id = self.inner.subsystem();
        warn!(subsystem = %id, round, "fault injection: hanging");
        // Bounded, so that a test that loses track of it leaves no process for long.
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            match self.inner.wait(until) {
                Ok(None) => {
                    eprintln!("subsystem-node {id}: fault injection: hung for 60 s, giving up");
                    std::process::exit(1);
                }
                Ok(Some(NodeEvent::TerminationRequested)) if !self.faults.ignore_sigterm => {
                    return Ok(Some(NodeEvent::TerminationRequested))
                }
                Ok(Some(NodeEvent::TerminationRequested)) => {
                    warn!(subsystem = %id, "fault injection: SIGTERM ignored while hanging")
                }
                Ok(Some(_)) => {}
                Err(e) => {
                    debug!(subsystem = %id, error = %e, "fault injection: error while hanging");
                    std::thread::sleep(Duration::from_millis(200));
                }
            }
        }
    }

    /// Sends the bad answers due at `round`; `true` if that was the answer.
    fn misbehave(&self, answer: Answer<'_>) -> Result<bool, ProtocolError> {
        let id = self.inner.subsystem();
        let Answer { round, data, .. } = answer;
        let header = answer
            .response(self.inner.nonce().unwrap_or(0), id)
            .header()?;
        if self.faults.wrong_nonce {
            let forged = ResponseHeader {
                nonce: header.nonce ^ 0x5eed_5eed_5eed_5eed,
                ..header
            };
            self.inner
                .send_raw_response(forged, &vec![f64::NAN; data.len()])?;
            warn!(subsystem = %id, round, "fault injection: sent a response with a wrong nonce");
        }
        let fault = self.faults.at(round);
        let mut payload = data.to_vec();
        let bad = match fault {
            Some(Fault::Garbage) => ResponseHeader {
                n_sequences: header.n_sequences + 5,
                samples: header.samples.wrapping_mul(3),
                ..header
            },
            Some(Fault::Version) => ResponseHeader {
                protocol_version: protocol::PROTOCOL_VERSION + 1,
                ..header
            },
            Some(Fault::Fail) => ResponseHeader {
                status: SolveStatus::Failed.code(),
                ..header
            },
            Some(Fault::Nan) => {
                payload[..2].fill(f64::NAN);
                header
            }
            Some(Fault::Short) => {
                payload.pop();
                header
            }
            _ => return Ok(false),
        };
        warn!(subsystem = %id, round, ?fault, "fault injection: bad answer");
        self.inner.send_raw_response(bad, &payload)?;
        Ok(true)
    }
}

impl Link for FaultyLink {
    type Message = ReceivedPrediction;

    fn subsystem(&self) -> SubsystemId {
        self.inner.subsystem()
    }

    fn nonce(&self) -> Option<u64> {
        self.inner.nonce()
    }

    fn wait(&mut self, deadline: Instant) -> Result<Option<NodeEvent>, ProtocolError> {
        let id = self.inner.subsystem();
        loop {
            let event = self.inner.wait(deadline)?;
            match &event {
                Some(NodeEvent::Control(ControlToNode::Setup(_))) if self.faults.crash_in_setup => {
                    crash(id, "during setup")
                }
                Some(NodeEvent::Control(ControlToNode::Setup(_))) => {
                    if let Some(pause) = self.faults.pause_in_setup {
                        warn!(subsystem = %id, ms = pause.as_millis(), "fault injection: pausing in setup");
                        std::thread::sleep(pause);
                    }
                }
                Some(NodeEvent::Prediction(p)) => match self.faults.at(p.header().round) {
                    Some(Fault::Crash) => crash(id, &format!("at round {}", p.header().round)),
                    Some(Fault::Hang) => {
                        let round = p.header().round;
                        drop(event);
                        return self.hang(round);
                    }
                    _ => {}
                },
                Some(NodeEvent::TerminationRequested) if self.faults.ignore_sigterm => {
                    warn!(subsystem = %id, "fault injection: SIGTERM ignored");
                    continue;
                }
                _ => {}
            }
            return Ok(event);
        }
    }

    fn parts<'m>(&self, message: &'m ReceivedPrediction) -> (&'m PredictionHeader, &'m [f64]) {
        (message.header(), message.payload())
    }

    fn set_response_capacity(&mut self, capacity: usize) -> Result<(), ProtocolError> {
        self.inner.set_response_capacity(capacity)
    }

    fn send_ready(&self, setup: Duration) -> Result<(), ProtocolError> {
        self.inner.send_ready(setup)
    }

    fn send_response(&self, answer: Answer<'_>) -> Result<(), ProtocolError> {
        if self.misbehave(answer)? {
            return Ok(());
        }
        self.inner.send_response(answer)
    }

    fn open_plant(&mut self, plan_len: usize) -> Result<(), ProtocolError> {
        self.inner.open_plant(plan_len)
    }

    fn measurement(&self, step: u64) -> Result<Vec<f64>, ProtocolError> {
        self.inner.measurement(step)
    }

    fn send_plan(&self, step: u64, torques: &[f64]) -> Result<(), ProtocolError> {
        self.inner.send_plan(step, torques)
    }
}
