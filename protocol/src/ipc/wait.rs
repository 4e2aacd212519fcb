//! The one waiter of every wait of both ends: block until a listener is notified, the
//! deadline passes or a signal arrives; consume the notifications, then drain; list the
//! run's nodes when the wait has lasted a liveness period. What a wait waits for (which
//! messages it accepts, when it is done, what a death means) is a [`Wait`].
//!
//! Measured facts it keeps:
//! * One listener is waited on directly, without a WaitSet: a WaitSet built per wait, with
//!   two attachments and an interval, cost ~16 us and ~20 system calls per wait (each
//!   attachment reads `/proc/sys/fs/epoll/max_user_watches`), which a node pays every
//!   round. A node waits on its predictions listener alone: the coordinator notifies it
//!   after every message to the node, `Setup` included, and the node's control channel is
//!   drained on every wake. Several listeners (the coordinator waiting on every node) share
//!   one WaitSet per wait, built once, not per wake-up.
//! * Notifications are consumed before the receivers are drained: a WaitSet whose
//!   notification is left pending fires again at once, forever.
//! * The run's nodes are listed only when a wait has lasted a liveness period since it
//!   began or last listed them (or a dead notifier was reported), never on a timer of its
//!   own: listing them every period whatever the traffic cost ring-64 eight times its wall
//!   time (65 nodes each scanning 66 every 200 ms).

use std::time::{Duration, Instant};

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

use super::liveness::{scan_nodes, Scan};
use super::ports::consume;
use super::{Svc, EVENT_NOTIFIER_DEAD};
use crate::{LinkError, ProtocolError};

/// What a wait waits for; [`Waiter::run`] calls it.
pub(super) trait Wait {
    /// What the wait returns.
    type Output;

    /// The result, if the wait is over (asked before every wake-up).
    fn done(&mut self) -> Option<Self::Output>;

    /// Reads what arrived: every receiver, or those whose listener `notified[k]` says
    /// woke (their notifications are consumed already). Reads everything before it fails.
    fn drain(&mut self, notified: &[bool]) -> Result<(), ProtocolError>;

    /// After a drain: a signal, a dead notifier, the liveness scan if one was made.
    fn woke(&mut self, wake: &Wake) -> Result<Option<Self::Output>, ProtocolError>;

    /// The deadline passed first.
    fn timed_out(&mut self) -> Result<Self::Output, ProtocolError>;
}

/// What one wake-up brought besides messages.
#[derive(Debug, Default)]
pub(super) struct Wake {
    /// SIGINT or SIGTERM arrived.
    pub(super) terminate: bool,
    /// A notification said that a notifier of a channel died.
    pub(super) notifier_died: bool,
    /// The run's nodes, listed because the wait lasted a liveness period (or a notifier
    /// died); dead ones were reaped.
    pub(super) scan: Option<Scan>,
}

/// A listener and its channel's name (for errors).
pub(super) type Watched<'a> = (&'a Listener<Svc>, &'a str);

/// The listeners of one wait and how often it checks liveness.
#[derive(Debug)]
pub(super) struct Waiter<'a> {
    /// The process's iceoryx2 node (its config for the scans; its signal state).
    pub(super) node: &'a Node<Svc>,
    /// Listeners the wait blocks on.
    pub(super) listeners: &'a [Watched<'a>],
    /// Listeners whose notifications are consumed on every wake-up without blocking on
    /// them (a node's control channel).
    pub(super) consumed: &'a [Watched<'a>],
    /// How long a wait goes without listing the run's nodes.
    pub(super) liveness: Duration,
    /// Drain once before blocking (a message may precede the listener that announces it).
    pub(super) drain_first: bool,
}

impl Waiter<'_> {
    /// Waits until `wait` is done, the deadline passes or the wait ends it.
    pub(super) fn run<W: Wait>(
        &self,
        deadline: Instant,
        wait: &mut W,
    ) -> Result<W::Output, ProtocolError> {
        let waitset = match self.listeners.len() {
            0 | 1 => None,
            _ => Some(
                WaitSetBuilder::new()
                    .create::<Svc>()
                    .map_err(|e| LinkError::ipc("create waitset", e))?,
            ),
        };
        let mut guards = Vec::new();
        if let Some(ws) = &waitset {
            for (listener, name) in self.listeners {
                guards.push(
                    ws.attach_notification(*listener)
                        .map_err(|e| LinkError::ipc(format!("attach listener of {name}"), e))?,
                );
            }
        }
        let mut notified = vec![false; self.listeners.len()];
        let mut listed = Instant::now();
        let mut block = !self.drain_first;
        loop {
            if let Some(out) = wait.done() {
                return Ok(out);
            }
            let now = Instant::now();
            if now >= deadline {
                return wait.timed_out();
            }
            notified.fill(false);
            let mut wake = Wake::default();
            if block {
                let timeout = deadline
                    .min(listed + self.liveness)
                    .saturating_duration_since(now)
                    .max(Duration::from_micros(1));
                match &waitset {
                    Some(ws) => self.block_set(ws, &guards, timeout, &mut notified, &mut wake)?,
                    None => self.block_one(timeout, &mut notified, &mut wake)?,
                }
            }
            block = true;
            let mut failure = None;
            for (listener, name) in self.consumed {
                match consume(listener, name) {
                    Ok(dead) => wake.notifier_died |= dead,
                    Err(e) => failure = Some(e.into()),
                }
            }
            let drained = wait.drain(&notified);
            if let Some(e) = failure.or(drained.err()) {
                return Err(e);
            }
            let now = Instant::now();
            if wake.notifier_died || now.duration_since(listed) >= self.liveness {
                listed = now;
                wake.scan = Some(scan_nodes(self.node.config()));
            }
            if let Some(out) = wait.woke(&wake)? {
                return Ok(out);
            }
        }
    }

    /// Blocks on the one listener (or, without any, sleeps) up to `timeout`; a signal that
    /// arrived meanwhile ends it at once.
    fn block_one(
        &self,
        timeout: Duration,
        notified: &mut [bool],
        wake: &mut Wake,
    ) -> Result<(), LinkError> {
        // A termination request (SIGTERM or SIGINT) may have arrived while we computed.
        if self.node.wait(Duration::ZERO).is_err() {
            wake.terminate = true;
            return Ok(());
        }
        let Some((listener, name)) = self.listeners.first() else {
            wake.terminate = self.node.wait(timeout).is_err();
            return Ok(());
        };
        let woke = listener.timed_wait(
            |activation| {
                notified[0] = true;
                wake.notifier_died |= activation.id == EVENT_NOTIFIER_DEAD;
            },
            timeout,
        );
        match woke {
            Ok(_) => Ok(()),
            Err(ListenerWaitError::InterruptSignal) => {
                wake.terminate = true;
                Ok(())
            }
            Err(e) => Err(LinkError::ipc(format!("wait on {name}"), e)),
        }
    }

    /// Blocks on the WaitSet of every listener up to `timeout`, then consumes the
    /// notifications of those that woke.
    fn block_set(
        &self,
        waitset: &WaitSet<Svc>,
        guards: &[WaitSetGuard<'_, '_, Svc>],
        timeout: Duration,
        notified: &mut [bool],
        wake: &mut Wake,
    ) -> Result<(), LinkError> {
        let result = waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    for (k, guard) in guards.iter().enumerate() {
                        notified[k] |= id.has_event_from(guard);
                    }
                    CallbackProgression::Continue
                },
                timeout,
            )
            .map_err(|e| LinkError::ipc("wait on a waitset", e))?;
        wake.terminate = matches!(
            result,
            WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest
        );
        for ((listener, name), woke) in self.listeners.iter().zip(notified.iter()) {
            if *woke {
                wake.notifier_died |= consume(listener, name)?;
            }
        }
        Ok(())
    }
}
