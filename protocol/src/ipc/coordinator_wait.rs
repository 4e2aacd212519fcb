//! The coordinator's two waits, as [`Wait`]s of the one waiter: for the control messages
//! of a set of nodes (registrations, `Ready`) and for the responses of a round.

use iceoryx2::sample::Sample;
use tracing::{debug, warn};

use super::coordinator::{CoordinatorLink, OnDeath};
use super::wait::{Wait, Wake};
use super::Svc;
use crate::naming::SubsystemId;
use crate::node_to_coordinator::{self, ControlToCoordinator, Response, ResponseHeader};
use crate::{Expected, LinkError, ProtocolError, RoundRule, WireError};

/// A response as received and already checked against the round, nonce and shape.
#[derive(Debug)]
pub struct ReceivedResponse {
    subsystem: SubsystemId,
    sample: Sample<Svc, [f64], ResponseHeader>,
}

impl ReceivedResponse {
    /// The sender.
    pub fn subsystem(&self) -> SubsystemId {
        self.subsystem
    }

    /// The raw header.
    pub fn header(&self) -> &ResponseHeader {
        self.sample.user_header()
    }

    /// The payload (`2 * n_sequences * samples` values, already checked).
    pub fn payload(&self) -> &[f64] {
        self.sample.payload()
    }

    /// The decoded response. Cannot fail for a `ReceivedResponse` returned by
    /// [`CoordinatorLink::wait_responses`], which decoded it before.
    pub fn response(&self, expected: &Expected) -> Result<Response<'_>, WireError> {
        node_to_coordinator::decode(self.header(), self.payload(), expected)
    }
}

/// How [`CoordinatorLink::wait_responses`] ended.
#[derive(Debug)]
pub enum RoundOutcome {
    /// One valid response per subsystem, in the order of the link's subsystems.
    Complete(Vec<ReceivedResponse>),
    /// The deadline passed first.
    TimedOut {
        /// Responses that did arrive.
        received: Vec<ReceivedResponse>,
        /// Subsystems that did not answer.
        missing: Vec<SubsystemId>,
    },
    /// Node processes died while we waited (returned as soon as that is known).
    NodesDied {
        /// The dead subsystems.
        dead: Vec<SubsystemId>,
        /// Subsystems that have not answered (including the dead ones).
        missing: Vec<SubsystemId>,
        /// Valid responses that did arrive (a restarting coordinator keeps them).
        received: Vec<ReceivedResponse>,
    },
    /// SIGINT or SIGTERM arrived.
    Interrupted,
}

/// A message of `subsystem` that failed a check, as the error that names it.
fn invalid_from(subsystem: SubsystemId, e: ProtocolError) -> ProtocolError {
    match e {
        ProtocolError::Wire(source) => LinkError::InvalidFrom { subsystem, source }.into(),
        link => link,
    }
}

/// How a control message of the node at port `i` (subsystem `s`) is taken: `Ok(None)`
/// skips it.
pub(super) type Accept<'f, T> =
    dyn Fn(usize, SubsystemId, ControlToCoordinator) -> Result<Option<T>, ProtocolError> + 'f;

/// Waits for one accepted control message of each of a set of nodes.
pub(super) struct ControlWait<'a, T> {
    link: &'a CoordinatorLink,
    subsystems: &'a [SubsystemId],
    /// Port index of each of `subsystems`.
    indices: Vec<usize>,
    got: Vec<Option<T>>,
    on_death: OnDeath,
    accept: &'a Accept<'a, T>,
    timeout: &'a dyn Fn(Vec<SubsystemId>) -> LinkError,
}

impl<'a, T> ControlWait<'a, T> {
    pub(super) fn new(
        link: &'a CoordinatorLink,
        subsystems: &'a [SubsystemId],
        indices: Vec<usize>,
        on_death: OnDeath,
        accept: &'a Accept<'a, T>,
        timeout: &'a dyn Fn(Vec<SubsystemId>) -> LinkError,
    ) -> Self {
        Self {
            link,
            subsystems,
            got: indices.iter().map(|_| None).collect(),
            indices,
            on_death,
            accept,
            timeout,
        }
    }
}

impl<T> Wait for ControlWait<'_, T> {
    type Output = Vec<T>;

    fn done(&mut self) -> Option<Vec<T>> {
        if self.got.iter().all(Option::is_some) {
            Some(self.got.drain(..).flatten().collect())
        } else {
            None
        }
    }

    fn drain(&mut self, _notified: &[bool]) -> Result<(), ProtocolError> {
        let mut failure = None;
        // Every port, notified or not (cheap; see `ports::create_rx`).
        for (k, &i) in self.indices.iter().enumerate() {
            let rx = &self.link.ports[i].control_in;
            let s = self.subsystems[k];
            let got = &mut self.got[k];
            let drained = rx.drain(|sample| {
                let msg = ControlToCoordinator::decode(sample.payload())
                    .map_err(ProtocolError::from)
                    .and_then(|m| (self.accept)(i, s, m));
                match msg {
                    Ok(Some(r)) => *got = Some(r),
                    Ok(None) => {}
                    Err(e) => {
                        warn!(subsystem = %s, error = %e, "bad control message");
                        failure.get_or_insert(invalid_from(s, e));
                    }
                }
            });
            if let Err(e) = drained {
                failure.get_or_insert(e.into());
            }
        }
        failure.map_or(Ok(()), Err)
    }

    fn woke(&mut self, wake: &Wake) -> Result<Option<Vec<T>>, ProtocolError> {
        if wake.terminate {
            return Err(LinkError::Interrupted.into());
        }
        // A dead-notifier event may be late news about a process already replaced: the
        // scan decides, per registered process.
        let Some(scan) = &wake.scan else {
            return Ok(None);
        };
        for s in self.link.gone(scan) {
            let Some(k) = self.subsystems.iter().position(|x| *x == s) else {
                continue;
            };
            match self.on_death {
                OnDeath::Fail => return Err(LinkError::NodeDied(s).into()),
                OnDeath::Wait => {
                    self.got[k] = None;
                    self.link.pids.borrow_mut()[self.indices[k]] = None;
                    warn!(subsystem = %s, "node process died; waiting for its replacement to register");
                }
            }
        }
        Ok(None)
    }

    fn timed_out(&mut self) -> Result<Vec<T>, ProtocolError> {
        let missing = self
            .subsystems
            .iter()
            .zip(&self.got)
            .filter(|(_, r)| r.is_none())
            .map(|(s, _)| *s)
            .collect();
        Err((self.timeout)(missing).into())
    }
}

/// Waits for one valid response of each asked node to one round.
pub(super) struct ResponseWait<'a> {
    link: &'a CoordinatorLink,
    round: u64,
    /// Port indices of the asked ones, in link order (the listeners waited on).
    watched: Vec<usize>,
    slots: Vec<Option<ReceivedResponse>>,
    dead: Vec<SubsystemId>,
}

impl<'a> ResponseWait<'a> {
    pub(super) fn new(link: &'a CoordinatorLink, round: u64, subsystems: &[SubsystemId]) -> Self {
        Self {
            link,
            round,
            watched: (0..link.ports.len())
                .filter(|&i| subsystems.contains(&link.ports[i].spec.subsystem))
                .collect(),
            slots: link.ports.iter().map(|_| None).collect(),
            dead: Vec::new(),
        }
    }

    /// The port indices whose listeners the wait blocks on.
    pub(super) fn watched(&self) -> &[usize] {
        &self.watched
    }

    fn missing(&self) -> Vec<SubsystemId> {
        self.watched
            .iter()
            .filter(|&&i| self.slots[i].is_none())
            .map(|&i| self.link.ports[i].spec.subsystem)
            .collect()
    }

    fn received(&mut self) -> Vec<ReceivedResponse> {
        self.slots.iter_mut().filter_map(Option::take).collect()
    }
}

/// Checks one response of port `i` for `round` and keeps it in `slot`, drops it (stale,
/// foreign, a duplicate) or returns why it is invalid.
fn take(
    link: &CoordinatorLink,
    round: u64,
    i: usize,
    slot: &mut Option<ReceivedResponse>,
    sample: Sample<Svc, [f64], ResponseHeader>,
) -> Result<(), ProtocolError> {
    let port = &link.ports[i];
    let s = port.spec.subsystem;
    let expected = Expected {
        nonce: link.nonce,
        subsystem: s,
        round: RoundRule::Exactly(round),
        shape: port.spec.response,
    };
    match node_to_coordinator::decode(sample.user_header(), sample.payload(), &expected) {
        Ok(_) if slot.is_some() => {
            warn!(subsystem = %s, round, "duplicate response dropped");
        }
        Ok(_) => {
            *slot = Some(ReceivedResponse {
                subsystem: s,
                sample,
            })
        }
        Err(WireError::RoundMismatch { got, .. }) if got < round => {
            debug!(subsystem = %s, round, got, "stale response dropped");
        }
        Err(e @ WireError::NonceMismatch { .. }) => {
            warn!(subsystem = %s, round, error = %e, "response of another session dropped");
        }
        Err(e) => {
            warn!(subsystem = %s, round, error = %e, "invalid response");
            return Err(invalid_from(s, e.into()));
        }
    }
    Ok(())
}

impl Wait for ResponseWait<'_> {
    type Output = RoundOutcome;

    fn done(&mut self) -> Option<RoundOutcome> {
        if self.watched.iter().all(|&i| self.slots[i].is_some()) {
            return Some(RoundOutcome::Complete(self.received()));
        }
        if !self.dead.is_empty() {
            return Some(RoundOutcome::NodesDied {
                dead: std::mem::take(&mut self.dead),
                missing: self.missing(),
                received: self.received(),
            });
        }
        None
    }

    fn drain(&mut self, notified: &[bool]) -> Result<(), ProtocolError> {
        let mut failure = None;
        for k in 0..self.watched.len() {
            if !notified[k] {
                continue;
            }
            let i = self.watched[k];
            let (link, round) = (self.link, self.round);
            let slot = &mut self.slots[i];
            let drained = link.ports[i].responses.drain(|sample| {
                if let Err(e) = take(link, round, i, slot, sample) {
                    failure.get_or_insert(e);
                }
            });
            if let Err(e) = drained {
                failure.get_or_insert(e.into());
            }
        }
        failure.map_or(Ok(()), Err)
    }

    fn woke(&mut self, wake: &Wake) -> Result<Option<RoundOutcome>, ProtocolError> {
        if wake.terminate {
            return Ok(Some(RoundOutcome::Interrupted));
        }
        // A dead-notifier event may be late news about a process already replaced: the
        // scan decides, per registered process.
        if let Some(scan) = &wake.scan {
            for s in self.link.gone(scan) {
                if !self.dead.contains(&s) {
                    self.dead.push(s);
                }
            }
        }
        Ok(None)
    }

    fn timed_out(&mut self) -> Result<RoundOutcome, ProtocolError> {
        let missing = self.missing();
        warn!(round = self.round, ?missing, "round timed out");
        Ok(RoundOutcome::TimedOut {
            received: self.received(),
            missing,
        })
    }
}
