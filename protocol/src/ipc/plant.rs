//! The plant's services over iceoryx2 (docs/processes.md "The plant"): the plant's end
//! ([`PlantLink`], which creates them, as a robot's driver would), and what the
//! coordinator ([`PlantClient`]) and a node ([`NodePlantPorts`]) open of them.
//!
//! Order: the plant creates its services before anything else of the loop, receivers'
//! subscribers first; a node opens its measurement and plan services after `Setup` and
//! before it answers `Ready`, so a measurement published after `Start` always finds its
//! subscriber. The coordinator sends `Start` once every node is ready, and a `Step` to
//! the nodes only after the plant reported the step's measurement published: a node
//! reads it without waiting.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use tracing::{debug, info};

use super::liveness::Scan;
use super::opening::Opener;
use super::ports::{create_rx, create_tx, make_node, rx_ports, tx_ports, Rx, Tx};
use super::wait::{Wait, Waiter, Wake, Watched};
use super::{Svc, COORDINATOR_NODE_NAME};
use crate::naming::{plant_service_name, PlantChannel, RunId, SubsystemId};
use crate::plant::{measurement_len, FromPlant, PlantHeader, PlantKind, ToPlant};
use crate::{LinkError, ProtocolError};

/// The plant's iceoryx2 node name.
pub const PLANT_NODE_NAME: &str = "plant";

/// Largest command to the plant (a `Stop` with its reason).
const COMMAND_MAX_BYTES: usize = 64 * 1024;

fn invalid(service: &str) -> impl FnOnce(crate::WireError) -> ProtocolError + '_ {
    move |source| {
        LinkError::InvalidPlantMessage {
            service: service.to_owned(),
            source,
        }
        .into()
    }
}

/// What the plant's wait for a command produced.
#[derive(Debug, Clone, PartialEq)]
pub enum PlantEvent {
    /// A command of the coordinator.
    Command(ToPlant),
    /// SIGINT or SIGTERM.
    TerminationRequested,
}

/// A plan an arm handed over, as the plant received it (checked).
#[derive(Debug, Clone, PartialEq)]
pub struct ArmPlan {
    /// The arm.
    pub arm: SubsystemId,
    /// The step it was made for.
    pub step: u64,
    /// Its `2N` feed-forward torques.
    pub torques: Vec<f64>,
}

/// The plant's end: the services of the loop's plant, created for `subsystems`.
#[derive(Debug)]
pub struct PlantLink {
    measurements: Vec<(SubsystemId, Tx<f64, PlantHeader>)>,
    plans: Vec<(SubsystemId, Rx<f64, PlantHeader>)>,
    commands: Rx<u8, ()>,
    reports: Tx<u8, ()>,
    liveness: Duration,
    /// The coordinator was seen alive (its death is reported only after that).
    coordinator_seen: bool,
    /// Commands received and not yet handed out, oldest first.
    pending: VecDeque<ToPlant>,
    // Dropped last.
    node: Node<Svc>,
}

impl PlantLink {
    /// Creates the plant's services of `run` for `subsystems` (arms and the object);
    /// `report_max_bytes` sizes the report publisher (a measurement of every subsystem).
    pub fn create(
        run: &RunId,
        subsystems: &[SubsystemId],
        report_max_bytes: usize,
        liveness: Duration,
    ) -> Result<Self, ProtocolError> {
        let node = make_node(run, PLANT_NODE_NAME)?;
        let mut measurements = Vec::new();
        let mut plans = Vec::new();
        for &s in subsystems {
            let name = plant_service_name(run, PlantChannel::Measurement, Some(s));
            measurements.push((s, create_tx(&node, &name, measurement_len(s))?));
            if matches!(s, SubsystemId::Arm(_)) {
                let name = plant_service_name(run, PlantChannel::Plan, Some(s));
                plans.push((s, create_rx(&node, &name)?));
            }
        }
        let reports = create_tx(
            &node,
            &plant_service_name(run, PlantChannel::Report, None),
            report_max_bytes,
        )?;
        // Created last: a coordinator that could open it finds every other port in place.
        let commands = create_rx(&node, &plant_service_name(run, PlantChannel::Command, None))?;
        info!(run = %run, subsystems = subsystems.len(), "plant services created");
        Ok(Self {
            measurements,
            plans,
            commands,
            reports,
            liveness,
            coordinator_seen: false,
            pending: VecDeque::new(),
            node,
        })
    }

    /// Publishes the measurement `data` of `step` to `subsystem`.
    pub fn publish_measurement(
        &self,
        subsystem: SubsystemId,
        nonce: u64,
        step: u64,
        data: &[f64],
    ) -> Result<(), ProtocolError> {
        let (_, tx) = self
            .measurements
            .iter()
            .find(|(s, _)| *s == subsystem)
            .ok_or(LinkError::UnknownSubsystem(subsystem))?;
        let header = PlantHeader::new(PlantKind::Measurement, nonce, step, subsystem, data.len());
        Ok(tx.send(header, data)?)
    }

    /// The plan of `step` that `arm` handed over (the newest valid one), if any; plans of
    /// other steps are dropped, an invalid one is an error naming the service.
    pub fn take_plan(
        &self,
        arm: SubsystemId,
        nonce: u64,
        step: u64,
        len: usize,
    ) -> Result<Option<Vec<f64>>, ProtocolError> {
        let (_, rx) = self
            .plans
            .iter()
            .find(|(s, _)| *s == arm)
            .ok_or(LinkError::UnknownSubsystem(arm))?;
        let mut plan = None;
        let mut failure = None;
        rx.drain(|sample| {
            let header = sample.user_header();
            if header.step != step {
                debug!(subsystem = %arm, got = header.step, step, "plan of another step dropped");
                return;
            }
            match header.check(sample.payload(), PlantKind::Plan, nonce, arm, len) {
                Ok(()) => plan = Some(sample.payload().to_vec()),
                Err(e) => failure = Some(invalid(&rx.name)(e)),
            }
        })?;
        failure.map_or(Ok(plan), Err)
    }

    /// A command that arrived during [`Self::wait_plans`], oldest first.
    pub fn take_command(&mut self) -> Option<ToPlant> {
        self.pending.pop_front()
    }

    /// Paced by the wall clock: waits until a plan of any step or a command arrives, or
    /// `deadline` passes; returns the plans (of `len` numbers, checked) and queues the
    /// commands ([`Self::take_command`]). The coordinator's death, once seen, is
    /// `Err(CoordinatorDied)`, a signal `Err(Interrupted)`.
    pub fn wait_plans(
        &mut self,
        nonce: u64,
        len: usize,
        deadline: Instant,
    ) -> Result<Vec<ArmPlan>, ProtocolError> {
        let mut listeners: Vec<Watched<'_>> = self
            .plans
            .iter()
            .map(|(_, rx)| (&rx.listener, rx.name.as_str()))
            .collect();
        listeners.push((&self.commands.listener, self.commands.name.as_str()));
        let waiter = waiter(&self.node, &listeners, self.liveness);
        let mut wait = PlansWait {
            plans: &self.plans,
            commands: &self.commands,
            nonce,
            len,
            got: Vec::new(),
            pending: &mut self.pending,
            seen: &mut self.coordinator_seen,
        };
        waiter.run(deadline, &mut wait)
    }

    /// Reports `message` to the coordinator.
    pub fn report(&self, message: &FromPlant) -> Result<(), ProtocolError> {
        Ok(self.reports.send((), &message.encode()?)?)
    }

    /// The next command, until `deadline` (`Err(PeerSilent)` then). The coordinator's
    /// death, once it was seen alive, is `Err(CoordinatorDied)`.
    pub fn wait_command(
        &mut self,
        deadline: Instant,
        what: &str,
    ) -> Result<PlantEvent, ProtocolError> {
        // Commands queued by an earlier wait come first (`done` is asked before any wake).
        let listeners = [(&self.commands.listener, self.commands.name.as_str())];
        let waiter = waiter(&self.node, &listeners, self.liveness);
        let started = Instant::now();
        let mut wait = CommandWait {
            commands: &self.commands,
            got: &mut self.pending,
            seen: &mut self.coordinator_seen,
            what,
            started,
        };
        waiter.run(deadline, &mut wait)
    }
}

/// The plant's wait for one command.
struct CommandWait<'a> {
    commands: &'a Rx<u8, ()>,
    got: &'a mut VecDeque<ToPlant>,
    seen: &'a mut bool,
    what: &'a str,
    started: Instant,
}

impl Wait for CommandWait<'_> {
    type Output = PlantEvent;

    fn done(&mut self) -> Option<PlantEvent> {
        self.got.pop_front().map(PlantEvent::Command)
    }

    fn drain(&mut self, _: &[bool]) -> Result<(), ProtocolError> {
        drain_decoded(self.commands, ToPlant::decode, self.got)
    }

    fn woke(&mut self, wake: &Wake) -> Result<Option<PlantEvent>, ProtocolError> {
        if wake.terminate {
            return Ok(Some(PlantEvent::TerminationRequested));
        }
        coordinator_gone(wake, self.seen)?;
        Ok(None)
    }

    fn timed_out(&mut self) -> Result<PlantEvent, ProtocolError> {
        Err(silent(COORDINATOR_NODE_NAME, self.what, self.started))
    }
}

/// The waiter on one channel's listener, draining first (a message may precede the
/// listener that announces it).
fn waiter<'a>(node: &'a Node<Svc>, listeners: &'a [Watched<'a>], liveness: Duration) -> Waiter<'a> {
    Waiter {
        node,
        listeners,
        consumed: &[],
        liveness,
        drain_first: true,
    }
}

/// Decodes every queued control message of `rx` into `into`, oldest last; the first
/// that does not decode is the error (after the rest were read).
fn drain_decoded<T>(
    rx: &Rx<u8, ()>,
    decode: fn(&[u8]) -> Result<T, crate::WireError>,
    into: &mut VecDeque<T>,
) -> Result<(), ProtocolError> {
    let mut failure = None;
    rx.drain(|sample| match decode(sample.payload()) {
        Ok(m) => into.push_back(m),
        Err(e) => {
            failure.get_or_insert(invalid(&rx.name)(e));
        }
    })?;
    failure.map_or(Ok(()), Err)
}

/// Nothing came from `peer` while waiting for `what` since `started`.
fn silent(peer: &'static str, what: &str, started: Instant) -> ProtocolError {
    LinkError::PeerSilent {
        peer,
        what: what.to_owned(),
        waited_ms: started.elapsed().as_millis(),
    }
    .into()
}

/// The plant's wait for plans (paced by the wall clock).
struct PlansWait<'a> {
    plans: &'a [(SubsystemId, Rx<f64, PlantHeader>)],
    commands: &'a Rx<u8, ()>,
    nonce: u64,
    len: usize,
    got: Vec<ArmPlan>,
    pending: &'a mut VecDeque<ToPlant>,
    seen: &'a mut bool,
}

impl Wait for PlansWait<'_> {
    type Output = Vec<ArmPlan>;

    fn done(&mut self) -> Option<Vec<ArmPlan>> {
        (!self.got.is_empty() || !self.pending.is_empty()).then(|| std::mem::take(&mut self.got))
    }

    fn drain(&mut self, _: &[bool]) -> Result<(), ProtocolError> {
        let mut failure = None;
        for (arm, rx) in self.plans {
            rx.drain(|sample| {
                let header = sample.user_header();
                match header.check(
                    sample.payload(),
                    PlantKind::Plan,
                    self.nonce,
                    *arm,
                    self.len,
                ) {
                    Ok(()) => self.got.push(ArmPlan {
                        arm: *arm,
                        step: header.step,
                        torques: sample.payload().to_vec(),
                    }),
                    Err(e) => {
                        failure.get_or_insert(invalid(&rx.name)(e));
                    }
                }
            })?;
        }
        drain_decoded(self.commands, ToPlant::decode, self.pending)?;
        failure.map_or(Ok(()), Err)
    }

    fn woke(&mut self, wake: &Wake) -> Result<Option<Vec<ArmPlan>>, ProtocolError> {
        coordinator_gone(wake, self.seen)?;
        Ok(None)
    }

    fn timed_out(&mut self) -> Result<Vec<ArmPlan>, ProtocolError> {
        Ok(std::mem::take(&mut self.got))
    }
}

/// `Err` on a signal, or when the coordinator, once seen alive (`seen`), is dead.
fn coordinator_gone(wake: &Wake, seen: &mut bool) -> Result<(), ProtocolError> {
    if wake.terminate {
        return Err(LinkError::Interrupted.into());
    }
    if let Some(scan) = &wake.scan {
        *seen |= scan.found_alive(COORDINATOR_NODE_NAME);
        if *seen && peer_died(scan, wake, COORDINATOR_NODE_NAME) {
            return Err(LinkError::CoordinatorDied.into());
        }
    }
    Ok(())
}

/// Whether the scan says `name` died: listed dead, or, after a dead-notifier event, no
/// longer listed alive (whoever reaped it first sends the event).
fn peer_died(scan: &Scan, wake: &Wake, name: &str) -> bool {
    scan.found_dead(name) || (wake.notifier_died && !scan.found_alive(name))
}

/// The coordinator's end of the plant's services.
#[derive(Debug)]
pub struct PlantClient {
    commands: Tx<u8, ()>,
    reports: Rx<u8, ()>,
    liveness: Duration,
    /// Reports received and not yet handed out, oldest first.
    pending: RefCell<VecDeque<FromPlant>>,
    // Dropped last.
    node: Node<Svc>,
}

impl PlantClient {
    /// Opens the plant's command and report services of `run` (waiting up to `timeout`
    /// for the plant to create them), on an iceoryx2 node of its own named `coordinator`.
    pub fn open(run: &RunId, timeout: Duration, liveness: Duration) -> Result<Self, ProtocolError> {
        let node = make_node(run, COORDINATOR_NODE_NAME)?;
        let started = Instant::now();
        let opener = Opener {
            node: &node,
            deadline: started + timeout,
            started,
            retry: Duration::from_millis(50),
        };
        let name = plant_service_name(run, PlantChannel::Report, None);
        let reports = rx_ports(&name, &opener.pubsub(&name)?, &opener.event(&name)?)?;
        let name = plant_service_name(run, PlantChannel::Command, None);
        let commands = tx_ports(
            &name,
            &opener.pubsub(&name)?,
            &opener.event(&name)?,
            COMMAND_MAX_BYTES,
        )?;
        info!(run = %run, "plant services open");
        Ok(Self {
            commands,
            reports,
            liveness,
            pending: RefCell::new(VecDeque::new()),
            node,
        })
    }

    /// Sends `command` to the plant.
    pub fn send(&self, command: &ToPlant) -> Result<(), ProtocolError> {
        Ok(self.commands.send((), &command.encode()?)?)
    }

    /// The plant's next report, until `deadline` (`Err(PeerSilent)` then); the plant's
    /// death is `Err(PlantDied)`, a signal `Err(Interrupted)`.
    pub fn wait_report(&self, deadline: Instant, what: &str) -> Result<FromPlant, ProtocolError> {
        // Reports queued by an earlier wait come first (`done` is asked before any wake).
        let mut pending = self.pending.borrow_mut();
        let listeners = [(&self.reports.listener, self.reports.name.as_str())];
        let waiter = waiter(&self.node, &listeners, self.liveness);
        let mut wait = ReportWait {
            reports: &self.reports,
            got: &mut pending,
            what,
            started: Instant::now(),
        };
        waiter.run(deadline, &mut wait)
    }
}

impl PlantClient {
    /// A report that already arrived, if any (a wait of a millisecond at most).
    pub fn try_report(&self) -> Result<Option<FromPlant>, ProtocolError> {
        match self.wait_report(Instant::now() + Duration::from_millis(1), "a queued report") {
            Ok(r) => Ok(Some(r)),
            Err(ProtocolError::Link(LinkError::PeerSilent { .. })) => Ok(None),
            Err(e) => Err(e),
        }
    }
}

/// The coordinator's wait for one report.
struct ReportWait<'a> {
    reports: &'a Rx<u8, ()>,
    got: &'a mut VecDeque<FromPlant>,
    what: &'a str,
    started: Instant,
}

impl Wait for ReportWait<'_> {
    type Output = FromPlant;

    fn done(&mut self) -> Option<FromPlant> {
        self.got.pop_front()
    }

    fn drain(&mut self, _: &[bool]) -> Result<(), ProtocolError> {
        drain_decoded(self.reports, FromPlant::decode, self.got)
    }

    fn woke(&mut self, wake: &Wake) -> Result<Option<FromPlant>, ProtocolError> {
        if wake.terminate {
            return Err(LinkError::Interrupted.into());
        }
        if let Some(scan) = &wake.scan {
            if peer_died(scan, wake, PLANT_NODE_NAME) || !scan.found_alive(PLANT_NODE_NAME) {
                return Err(LinkError::PlantDied.into());
            }
        }
        Ok(None)
    }

    fn timed_out(&mut self) -> Result<FromPlant, ProtocolError> {
        Err(silent(PLANT_NODE_NAME, self.what, self.started))
    }
}

/// A node's end of the plant's services: its measurement subscriber and, for an arm,
/// its plan publisher.
#[derive(Debug)]
pub struct NodePlantPorts {
    subsystem: SubsystemId,
    measurements: Rx<f64, PlantHeader>,
    plans: Option<Tx<f64, PlantHeader>>,
}

impl NodePlantPorts {
    /// Opens the plant services of `subsystem` in `run` on `node`, waiting up to
    /// `timeout` for the plant to create them; an arm's plans hold `plan_len` numbers.
    pub(super) fn open(
        node: &Node<Svc>,
        run: &RunId,
        subsystem: SubsystemId,
        plan_len: usize,
        timeout: Duration,
    ) -> Result<Self, ProtocolError> {
        let started = Instant::now();
        let opener = Opener {
            node,
            deadline: started + timeout,
            started,
            retry: Duration::from_millis(50),
        };
        let name = plant_service_name(run, PlantChannel::Measurement, Some(subsystem));
        let measurements = rx_ports(&name, &opener.pubsub(&name)?, &opener.event(&name)?)?;
        let plans = match subsystem {
            SubsystemId::Arm(_) => {
                let name = plant_service_name(run, PlantChannel::Plan, Some(subsystem));
                Some(tx_ports(
                    &name,
                    &opener.pubsub(&name)?,
                    &opener.event(&name)?,
                    plan_len,
                )?)
            }
            SubsystemId::Object => None,
        };
        Ok(Self {
            subsystem,
            measurements,
            plans,
        })
    }

    /// The measurement of `step`: the plant published it before the coordinator started
    /// the step, or publishes it again for a node that replaced a dead one; waits for it
    /// on the service's event until `deadline` (`Err(NoMeasurement)` then).
    pub(super) fn measurement(
        &self,
        nonce: u64,
        step: u64,
        deadline: Instant,
    ) -> Result<Vec<f64>, ProtocolError> {
        loop {
            if let Some(m) = self.take_measurement(nonce, step)? {
                return Ok(m);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(LinkError::NoMeasurement {
                    subsystem: self.subsystem,
                    step,
                }
                .into());
            }
            let listener = &self.measurements.listener;
            match listener.timed_wait(|_| {}, deadline - now) {
                Ok(_) => {}
                Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {
                    return Err(LinkError::Interrupted.into())
                }
                Err(e) => {
                    return Err(
                        LinkError::ipc(format!("wait on {}", self.measurements.name), e).into(),
                    )
                }
            }
        }
    }

    /// The measurement of `step` if it arrived.
    fn take_measurement(&self, nonce: u64, step: u64) -> Result<Option<Vec<f64>>, ProtocolError> {
        let len = measurement_len(self.subsystem);
        let mut found = None;
        let mut failure = None;
        let rx = &self.measurements;
        rx.drain(|sample| {
            let header = sample.user_header();
            if header.step != step {
                return;
            }
            match header.check(
                sample.payload(),
                PlantKind::Measurement,
                nonce,
                self.subsystem,
                len,
            ) {
                Ok(()) => found = Some(sample.payload().to_vec()),
                Err(e) => failure = Some(invalid(&rx.name)(e)),
            }
        })?;
        failure.map_or(Ok(found), Err)
    }

    /// Hands the plan `torques` of `step` to the plant (arms only).
    pub(super) fn send_plan(
        &self,
        nonce: u64,
        step: u64,
        torques: &[f64],
    ) -> Result<(), ProtocolError> {
        let Some(tx) = &self.plans else {
            return Err(LinkError::UnknownSubsystem(self.subsystem).into());
        };
        let header = PlantHeader::new(PlantKind::Plan, nonce, step, self.subsystem, torques.len());
        Ok(tx.send(header, torques)?)
    }
}
