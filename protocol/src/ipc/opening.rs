//! A node's open of the services the coordinator creates: retried at a low rate while a
//! service is missing, until a deadline or a termination signal.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use tracing::debug;

use super::ports::{check_termination, event_builder, iox_name, pubsub_builder, Elem, Hdr};
use super::Svc;
use crate::LinkError;

/// Opens the services of one node, each retried until it exists.
pub(super) struct Opener<'a> {
    pub(super) node: &'a Node<Svc>,
    pub(super) deadline: Instant,
    pub(super) started: Instant,
    pub(super) retry: Duration,
}

impl Opener<'_> {
    /// The publish-subscribe service `name`.
    pub(super) fn pubsub<T: Elem, H: Hdr>(
        &self,
        name: &str,
    ) -> Result<PubSubFactory<Svc, [T], H>, LinkError> {
        let iox = iox_name(name)?;
        self.retrying(
            name,
            || pubsub_builder::<T, H>(self.node, &iox).open(),
            |e| {
                matches!(
                    e,
                    PublishSubscribeOpenError::DoesNotExist
                        | PublishSubscribeOpenError::IsMarkedForDestruction
                )
            },
        )
    }

    /// The event service `name`.
    pub(super) fn event(&self, name: &str) -> Result<EventFactory<Svc>, LinkError> {
        let iox = iox_name(name)?;
        self.retrying(
            name,
            || event_builder(self.node, &iox).open(),
            |e| matches!(e, EventOpenError::DoesNotExist),
        )
    }

    /// Retries `attempt` while the service does not exist yet, pausing `retry` between
    /// tries. The pause is the node's wait, so SIGINT or SIGTERM ends it at once.
    fn retrying<F, E: core::fmt::Debug>(
        &self,
        name: &str,
        mut attempt: impl FnMut() -> Result<F, E>,
        is_missing: impl Fn(&E) -> bool,
    ) -> Result<F, LinkError> {
        let mut tries = 0u32;
        loop {
            match attempt() {
                Ok(factory) => {
                    if tries > 0 {
                        debug!(service = name, tries, "service appeared");
                    }
                    return Ok(factory);
                }
                Err(e) if is_missing(&e) => {
                    let now = Instant::now();
                    if now >= self.deadline {
                        return Err(LinkError::OpenTimeout {
                            service: name.to_owned(),
                            waited_ms: now.duration_since(self.started).as_millis(),
                        });
                    }
                    tries += 1;
                    // A low-rate retry, not a spin: the coordinator creates services once.
                    if self.node.wait(self.retry.min(self.deadline - now)).is_err() {
                        // SIGINT or SIGTERM.
                        return Err(LinkError::Interrupted);
                    }
                }
                Err(e) => {
                    check_termination(self.node)?;
                    return Err(LinkError::ipc(format!("open service {name}"), e));
                }
            }
        }
    }
}
