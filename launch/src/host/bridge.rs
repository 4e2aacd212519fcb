//! One run's services carried between this host and the others: the two halves of the
//! relay (protocol's `ipc::relay`) in two threads, joined to zenoh.
//!
//! The receiving half waits on its iceoryx2 listeners and puts each frame on the frame
//! key of its subsystem and direction (one key per direction: zenoh keeps the order of
//! a key's frames). The sending half waits on one channel fed by zenoh's callbacks: frames
//! from the other hosts, and liveliness news (a host agent's token gone: its host dropped
//! off the network or the agent died; the coordinator's side gone).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use protocol::ipc::{Delivered, Frame, RelayIn, RelayOut, RelaySide, RelayState, Relayed};
use protocol::{ControlToNode, LinkError, ProtocolError, RunId, SubsystemId};
use tracing::{debug, info, warn};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Wait;

use super::net::{self, Direction};

/// How often a relay checks the liveness of this host's processes when nothing arrives.
const LIVENESS: Duration = Duration::from_millis(200);

/// What the sending half is told.
#[derive(Debug)]
enum Inbound {
    /// A frame from another host for a subsystem.
    Frame(SubsystemId, Frame),
    /// The agent of this host dropped off the network (its liveliness token is gone).
    HostLost(String),
    /// The coordinator's side of the run is gone.
    CoordinatorLost,
    /// The receiving half ended (or the owner stops the bridge).
    Stop,
}

/// The relayed subsystems of one side and where each runs.
#[derive(Debug, Clone)]
pub struct Sides {
    /// The relayed subsystems.
    pub relayed: Vec<Relayed>,
    /// The host of each (nodes' side: this host).
    pub hosts: Vec<String>,
}

/// One run's relay on this host.
#[derive(Debug)]
pub struct Bridge {
    inbound: Sender<Inbound>,
    stop: Arc<AtomicBool>,
    /// Set once every relayed node was told to stop (the run ended on the other side).
    told: Arc<AtomicBool>,
    lost: Arc<Mutex<Vec<String>>>,
    threads: Vec<JoinHandle<Result<()>>>,
    ended: Receiver<()>,
    // Undeclared when dropped.
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _token: Option<zenoh::liveliness::LivelinessToken>,
}

impl Bridge {
    /// Starts relaying `sides` of `run` on `side`; the services must exist (coordinator's
    /// host) or come into being (nodes' host) by `deadline`.
    pub fn start(
        session: &zenoh::Session,
        run: &RunId,
        side: RelaySide,
        sides: Sides,
        deadline: Instant,
    ) -> Result<Self> {
        let (tx, rx) = mpsc::channel();
        let (incoming, outgoing, token) = match side {
            RelaySide::ForNodes => (
                Direction::ToCoordinator,
                Direction::ToNode,
                Some(declare(
                    session
                        .liveliness()
                        .declare_token(net::coordinator_token(run)),
                )?),
            ),
            RelaySide::ForCoordinator => (Direction::ToNode, Direction::ToCoordinator, None),
        };
        let subscribers = subscribe(session, run, side, &sides, incoming, &tx)?;

        // The services one half needs before the other may start: on the nodes' host
        // the sending half creates them (the nodes open them); on the coordinator's host
        // the receiving half subscribes first, so that the coordinator's `Setup`, sent as
        // soon as a relayed `Register` arrives, finds its subscriber (no history).
        let (first_tx, first_rx) = mpsc::channel();
        let (ready_tx, ready_rx) = mpsc::channel();
        let (in_order, out_order) = match side {
            // The starter answers the offer once both halves' services exist.
            RelaySide::ForCoordinator => (
                Order {
                    wait: None,
                    tell: vec![first_tx],
                },
                Order {
                    wait: Some(first_rx),
                    tell: vec![ready_tx],
                },
            ),
            RelaySide::ForNodes => (
                Order {
                    wait: Some(first_rx),
                    tell: vec![ready_tx],
                },
                Order {
                    wait: None,
                    tell: vec![first_tx],
                },
            ),
        };
        let (ended_tx, ended) = mpsc::channel();
        let lost = Arc::new(Mutex::new(Vec::new()));
        let stopped = Stopped::default();
        let stop_flag = Arc::new(AtomicBool::new(false));
        let told = Arc::new(AtomicBool::new(false));
        let span = tracing::Span::current();
        let in_thread = {
            let (run, sides, span, lost) = (run.clone(), sides.clone(), span.clone(), lost.clone());
            let stopped = stopped.clone();
            let (flag, told) = (stop_flag.clone(), told.clone());
            std::thread::Builder::new()
                .name("relay-in".into())
                .spawn(move || {
                    let _entered = span.enter();
                    let halves = Halves {
                        order: in_order,
                        lost,
                        stopped,
                        stop: flag,
                        told,
                    };
                    let stop = halves.stop.clone();
                    let result = send_half(&run, side, &sides, deadline, rx, halves);
                    if let Err(e) = &result {
                        warn!(run = %run, error = %e, "relay stopped");
                    }
                    // The receiving half ends too (and with it the bridge): a relay that
                    // cannot deliver must not look alive.
                    stop.store(true, Ordering::Relaxed);
                    result
                })?
        };
        let out_thread = {
            let (run, session, stop) = (run.clone(), session.clone(), tx.clone());
            let flag = stop_flag.clone();
            std::thread::Builder::new()
                .name("relay-out".into())
                .spawn(move || {
                    let _entered = span.enter();
                    let result = receive_half(
                        &session, &run, side, &sides, outgoing, deadline, &flag, &stopped,
                        out_order,
                    );
                    if let Err(e) = &result {
                        warn!(run = %run, error = %e, "relay stopped");
                    }
                    let _ = stop.send(Inbound::Stop);
                    let _ = ended_tx.send(());
                    result
                })?
        };
        let bridge = Self {
            inbound: tx,
            stop: stop_flag,
            told,
            lost,
            threads: vec![in_thread, out_thread],
            ended,
            _subscribers: subscribers,
            _token: token,
        };
        // On the nodes' host the services exist once `start` returns (the nodes open them);
        // the coordinator's host opens its services as the coordinator creates them.
        if side == RelaySide::ForCoordinator {
            let why = match ready_rx.recv() {
                Ok(Ok(())) => None,
                Ok(Err(e)) => Some(e),
                Err(_) => Some("the relay stopped".to_owned()),
            };
            if let Some(why) = why {
                let _ = bridge.stop();
                return Err(anyhow!("cannot create the run's services here: {why}"));
            }
        }
        Ok(bridge)
    }

    /// What was lost so far, one phrase each (`arm-2 on host b: ...`).
    pub fn losses(&self) -> Arc<Mutex<Vec<String>>> {
        self.lost.clone()
    }

    /// Waits up to `timeout` for the relay to end on its own (the coordinator gone, or
    /// every node of this host); true if it did.
    pub fn wait_end(&self, timeout: Duration) -> bool {
        !matches!(
            self.ended.recv_timeout(timeout),
            Err(mpsc::RecvTimeoutError::Timeout)
        )
    }

    /// Whether every relayed node was told to stop (by the coordinator's side, or because
    /// it dropped off): a node that never came (one to be started by hand) leaves the
    /// relay open, so its owner ends it after a grace period.
    pub fn told_to_end(&self) -> bool {
        self.told.load(Ordering::Relaxed)
    }

    /// Stops both halves and waits for them; the first error of either.
    pub fn stop(mut self) -> Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.inbound.send(Inbound::Stop);
        let mut first = Ok(());
        for t in self.threads.drain(..) {
            let r = t
                .join()
                .unwrap_or_else(|_| Err(anyhow!("a relay thread panicked")));
            if first.is_ok() {
                first = r;
            }
        }
        first
    }
}

/// The zenoh subscriptions of one side: the frames coming in for each relayed subsystem,
/// and the liveliness news that matters there (a host agent gone, on the coordinator's
/// host; the coordinator's side gone, on a nodes' host), all into `tx`.
fn subscribe(
    session: &zenoh::Session,
    run: &RunId,
    side: RelaySide,
    sides: &Sides,
    incoming: Direction,
    tx: &Sender<Inbound>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    let mut subscribers = Vec::new();
    for r in &sides.relayed {
        let tx = tx.clone();
        let (s, key) = (r.subsystem, net::frames_key(run, incoming, r.subsystem));
        let sub = session
            .declare_subscriber(&key)
            .callback(
                move |sample: Sample| match Frame::decode(&sample.payload().to_bytes()) {
                    Ok(frame) => drop(tx.send(Inbound::Frame(s, frame))),
                    Err(e) => warn!(key = %sample.key_expr(), error = %e, "frame refused"),
                },
            );
        subscribers.push(declare(sub)?);
    }
    let tx_live = tx.clone();
    let watched = match side {
        RelaySide::ForNodes => net::host_token("*"),
        RelaySide::ForCoordinator => net::coordinator_token(run),
    };
    let live = session
        .liveliness()
        .declare_subscriber(&watched)
        // The tokens there are already, then their ends.
        .history(true)
        .callback(move |sample: Sample| {
            if sample.kind() != SampleKind::Delete {
                return;
            }
            let key = sample.key_expr().as_str().to_owned();
            let news = match side {
                RelaySide::ForNodes => key
                    .strip_prefix(&net::host_token(""))
                    .map(|h| Inbound::HostLost(h.to_owned())),
                RelaySide::ForCoordinator => Some(Inbound::CoordinatorLost),
            };
            if let Some(news) = news {
                let _ = tx_live.send(news);
            }
        });
    subscribers.push(declare(live)?);
    Ok(subscribers)
}

impl Drop for Bridge {
    fn drop(&mut self) {
        // Threads not joined by `stop` end on their own.
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.inbound.send(Inbound::Stop);
    }
}

fn declare<T>(resolvable: impl Wait<To = zenoh::Result<T>>) -> Result<T> {
    resolvable
        .wait()
        .map_err(|e| anyhow!("zenoh declaration failed: {e}"))
}

/// The sending half: creates (or opens) its ports, then passes on what comes in until told
/// to stop.
fn send_half(
    run: &RunId,
    side: RelaySide,
    sides: &Sides,
    deadline: Instant,
    inbound: Receiver<Inbound>,
    halves: Halves,
) -> Result<()> {
    let Some(mut relay) = halves.order.run(|| {
        until_stopped(&halves.stop, deadline, |by| {
            RelayIn::create(run, side, &sides.relayed, by)
        })
    })?
    else {
        return Ok(());
    };
    let record = |s: SubsystemId, why: &str| {
        halves
            .lost
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(format!("{s} on host {}: {why}", host_of(sides, s)));
    };
    let mut ended = false;
    let mut told = Vec::new();
    while let Ok(msg) = inbound.recv() {
        match msg {
            Inbound::Frame(s, frame) => match relay.deliver(s, halves.stopped.note(s, frame)) {
                // A frame that does not belong here (another sender on the key): dropped.
                Err(ProtocolError::Link(
                    e @ (LinkError::Relay { .. } | LinkError::PayloadTooLarge { .. }),
                )) => {
                    warn!(error = %e, "frame dropped");
                }
                Err(ProtocolError::Wire(e)) => {
                    warn!(subsystem = %s, error = %e, "undecodable control message dropped");
                }
                Err(e) => return Err(e.into()),
                Ok(Delivered::Passed | Delivered::Dropped) => {}
                Ok(Delivered::Lost(reason)) if halves.stopped.contains(s) => {
                    debug!(subsystem = %s, reason, "relayed node exited after the run's Shutdown");
                }
                Ok(Delivered::Lost(reason)) => {
                    let host = host_of(sides, s);
                    warn!(subsystem = %s, host, reason, "relayed subsystem lost");
                    record(s, &reason);
                }
                Ok(Delivered::Ended(reason)) => {
                    info!(subsystem = %s, reason, "run ended; node told to stop");
                    if !told.contains(&s) {
                        told.push(s);
                    }
                    if told.len() == relay.subsystems().len() {
                        halves.told.store(true, Ordering::Relaxed);
                    }
                }
            },
            Inbound::HostLost(host) => {
                for (r, h) in sides.relayed.iter().zip(&sides.hosts) {
                    if *h == host && relay.lose(r.subsystem) {
                        warn!(subsystem = %r.subsystem, host, "host dropped off the network (its agent's liveliness ended); subsystem lost");
                        record(
                            r.subsystem,
                            "the host dropped off the network (its agent is unreachable or gone)",
                        );
                    }
                }
            }
            Inbound::CoordinatorLost if !ended => {
                ended = true;
                warn!(run = %run, "the coordinator's side dropped off the network; stopping this host's nodes");
                for s in relay.subsystems().to_vec() {
                    relay.deliver(
                        s,
                        Frame::End {
                            reason: "the coordinator's host dropped off the network".into(),
                        },
                    )?;
                }
                halves.told.store(true, Ordering::Relaxed);
            }
            Inbound::CoordinatorLost => {}
            Inbound::Stop => break,
        }
    }
    debug!(run = %run, "relay's sending half done");
    Ok(())
}

/// Which half makes its ports first: one waits for the other's word.
struct Order {
    /// The other half's word, if this one goes second.
    wait: Option<Receiver<std::result::Result<(), String>>>,
    /// Told once this half's ports exist, or why not.
    tell: Vec<Sender<std::result::Result<(), String>>>,
}

impl Order {
    /// Waits for the other half (`None` if it failed), makes the ports, tells.
    fn run<T>(
        self,
        make: impl FnOnce() -> std::result::Result<T, ProtocolError>,
    ) -> Result<Option<T>> {
        if let Some(wait) = self.wait {
            if !matches!(wait.recv(), Ok(Ok(()))) {
                return Ok(None);
            }
        }
        let made = make();
        for t in &self.tell {
            let _ = t.send(made.as_ref().map(|_| ()).map_err(|e| e.to_string()));
        }
        Ok(Some(made?))
    }
}

/// What the sending half shares with the starter and the receiving half.
struct Halves {
    order: Order,
    /// What was lost, for the owner's error.
    lost: Arc<Mutex<Vec<String>>>,
    stopped: Stopped,
    /// Set when the owner stops the bridge.
    stop: Arc<AtomicBool>,
    /// Set once every relayed node was told to stop.
    told: Arc<AtomicBool>,
}

/// How long one attempt to open the services lasts before the stop flag is looked at.
const OPEN_SLICE: Duration = Duration::from_millis(250);

/// Calls `open` with short deadlines until it succeeds, fails otherwise than by a missing
/// service, the owner stops the bridge, or `deadline` passes.
fn until_stopped<T>(
    stop: &AtomicBool,
    deadline: Instant,
    open: impl Fn(Instant) -> std::result::Result<T, ProtocolError>,
) -> std::result::Result<T, ProtocolError> {
    loop {
        let by = deadline.min(Instant::now() + OPEN_SLICE);
        match open(by) {
            Err(ProtocolError::Link(LinkError::OpenTimeout { .. }))
                if by < deadline && !stop.load(Ordering::Relaxed) => {}
            Err(ProtocolError::Link(LinkError::OpenTimeout { .. }))
                if stop.load(Ordering::Relaxed) =>
            {
                return Err(LinkError::Interrupted.into())
            }
            other => return other,
        }
    }
}

/// The subsystems the coordinator told to shut down: their nodes' exit is the run's end,
/// not a loss.
#[derive(Debug, Clone, Default)]
struct Stopped(Arc<Mutex<Vec<SubsystemId>>>);

impl Stopped {
    /// Notes a `Shutdown` to `s` in `frame`, which it returns.
    fn note(&self, s: SubsystemId, frame: Frame) -> Frame {
        let shutdown = match &frame {
            Frame::ToNode(bytes) => {
                matches!(ControlToNode::decode(bytes), Ok(ControlToNode::Shutdown(_)))
            }
            Frame::End { .. } => true,
            _ => false,
        };
        if shutdown {
            let mut v = self.0.lock().unwrap_or_else(|p| p.into_inner());
            if !v.contains(&s) {
                v.push(s);
            }
        }
        frame
    }

    fn contains(&self, s: SubsystemId) -> bool {
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .contains(&s)
    }
}

fn host_of(sides: &Sides, s: SubsystemId) -> &str {
    sides
        .relayed
        .iter()
        .position(|r| r.subsystem == s)
        .map_or("?", |i| sides.hosts[i].as_str())
}

/// The receiving half: puts every message of this host's processes on the network until
/// the relay ends.
fn receive_half(
    session: &zenoh::Session,
    run: &RunId,
    side: RelaySide,
    sides: &Sides,
    outgoing: Direction,
    deadline: Instant,
    stop: &AtomicBool,
    stopped: &Stopped,
    order: Order,
) -> Result<()> {
    let Some(mut relay) = order.run(|| {
        until_stopped(stop, deadline, |by| {
            RelayOut::create(run, side, &sides.relayed, by, LIVENESS)
        })
    })?
    else {
        return Ok(());
    };
    let mut publishers = Vec::new();
    for r in &sides.relayed {
        let publisher = session
            .declare_publisher(net::frames_key(run, outgoing, r.subsystem))
            .congestion_control(CongestionControl::Block)
            .express(true);
        publishers.push((r.subsystem, declare(publisher)?));
    }
    info!(run = %run, subsystems = ?sides.relayed.iter().map(|r| r.subsystem.to_string()).collect::<Vec<_>>(), "relaying");
    let mut failure = None;
    while !stop.load(Ordering::Relaxed) {
        let mut put = |s: SubsystemId, frame: Frame| {
            let frame = stopped.note(s, frame);
            if matches!(frame, Frame::Lost { .. }) && !stopped.contains(s) {
                warn!(subsystem = %s, "relayed node process is gone");
            }
            let sent = frame
                .encode()
                .map_err(anyhow::Error::from)
                .and_then(|bytes| {
                    let p = publishers
                        .iter()
                        .find(|(x, _)| *x == s)
                        .map(|(_, p)| p)
                        .ok_or_else(|| anyhow!("no publisher for {s}"))?;
                    p.put(bytes)
                        .wait()
                        .map_err(|e| anyhow!("zenoh put for {s}: {e}"))
                });
            if let Err(e) = sent {
                failure.get_or_insert(e);
            }
        };
        let state = relay.relay(LIVENESS, &mut put)?;
        if let Some(e) = failure.take() {
            return Err(e);
        }
        match state {
            RelayState::Open => {}
            RelayState::Ended => {
                info!(run = %run, "relay ended");
                return Ok(());
            }
            RelayState::Interrupted => {
                info!(run = %run, "relay interrupted by a signal");
                return Ok(());
            }
        }
    }
    debug!(run = %run, "relay stopped by its owner");
    Ok(())
}
