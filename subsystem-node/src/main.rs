//! `subsystem-node`: one subsystem of a run (an arm or the object) as its own process.
//!
//! Opens the services the coordinator created for this subsystem (waiting for them up to
//! `--wait-seconds`, so a node may start first), registers, waits for `Setup` (scenario
//! and settings), builds its local problem, then per round: waits for its predictions,
//! solves warm-started from the previous round, answers with positions, prices (and an
//! arm's torques). Every wait has a deadline and is woken by iceoryx2 events; the node
//! exits on `Shutdown`, SIGINT/SIGTERM, when the coordinator dies, or after
//! `--idle-seconds` without a message.
//!
//! A thin `main`: parse, set up logging, call `run`, print the error once, exit non-zero.
//!
//! Test hook: `ARMADA_FAULT` (see [`fault`]) makes a node misbehave on purpose so that the
//! integration tests can check how the rest of the run copes. Unset, it changes nothing.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Parser;
use protocol::ipc::{remove_run_leftovers, NodeEvent, NodeLink, NodeOptions};
use protocol::{
    ControlToNode, ProtocolError, RoundRule, RunId, Setup, Shape, SolveStatus as WireStatus,
    SolveSummary, SubsystemId, ToNode,
};
use subsystem_node::local::{LocalProblem, Response, Stage, Subsystem};
use subsystem_node::model::Problem;
use subsystem_node::scenario::parse_scenario;
use subsystem_node::solver::SolveStatus;
use tracing::{debug, info, warn};

use subsystem_node::settings::NodeSettings;

/// One subsystem of an armada run: solves its local problem each round for the
/// coordinator of the run (over iceoryx2 shared memory).
#[derive(Debug, Parser)]
#[command(name = "subsystem-node", version, about)]
struct Args {
    /// Run id shared with the coordinator (ASCII letters, digits, '-', '_'; at most 32).
    #[arg(long, env = "ARMADA_RUN")]
    run: RunId,
    /// Which subsystem this node is: arm-1, arm-2, ..., or object.
    #[arg(long, env = "ARMADA_SUBSYSTEM")]
    subsystem: SubsystemId,
    /// Seconds to wait for the coordinator's services to appear (the node may start
    /// first).
    #[arg(long, env = "ARMADA_WAIT_SECONDS", default_value_t = 60.0)]
    wait_seconds: f64,
    /// Seconds without any message from the coordinator after which the node gives up.
    #[arg(long, env = "ARMADA_IDLE_SECONDS", default_value_t = 600.0)]
    idle_seconds: f64,
}

fn main() -> ExitCode {
    // Usage errors exit 1, like every other error of the node.
    let args = match Args::try_parse() {
        Ok(args) => args,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::FAILURE
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    init_tracing();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("subsystem-node {}: error: {err:#}", args.subsystem);
            ExitCode::FAILURE
        }
    }
}

/// Logging to stderr; `RUST_LOG` wins, else this binary's and the protocol's `info` and
/// everybody else's (iceoryx2's) `warn`.
fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new("warn,subsystem_node=info,protocol=info")
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .try_init();
}

fn seconds(what: &str, s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| format!("--{what} must be a positive number of seconds, got {s}"))
}

/// How the node's session ended without an error.
#[derive(Debug)]
enum End {
    /// The coordinator said stop.
    Shutdown(String),
    /// SIGINT or SIGTERM.
    Signal,
}

fn run(args: &Args) -> Result<()> {
    let wait = seconds("wait-seconds", args.wait_seconds)?;
    let idle = seconds("idle-seconds", args.idle_seconds)?;
    let (run, id) = (&args.run, args.subsystem);
    let faults = fault::Faults::from_env(id)?;
    info!(run = %run, subsystem = %id, incarnation = fault::incarnation(), "waiting for the coordinator's services");
    let options = NodeOptions {
        open_timeout: wait,
        ..NodeOptions::default()
    };
    // The response shape comes with `Setup`: open with a placeholder capacity and size the
    // publisher once the scenario is known.
    let mut link = match NodeLink::open(run, id, 1, &options) {
        Ok(link) => link,
        Err(e) => {
            // Opening created the run's management segment: the last process out removes it.
            match remove_run_leftovers(run) {
                Ok(_) | Err(ProtocolError::RunStillAlive { .. }) => {}
                Err(e) => warn!(run = %run, error = %e, "could not remove the run's leftovers"),
            }
            return Err(e).with_context(|| {
                format!(
                    "{id} cannot join run {run} (is its coordinator up, and does its scenario have {id}?)"
                )
            });
        }
    };
    if faults.crash_after_register {
        fault::crash(id, "after registering");
    }
    let ended = session(&mut link, idle, &faults);
    drop(link);
    if ended.is_err() {
        // The coordinator (which removes the run's leftovers) may be gone: the last process
        // of the run removes them; others still use them.
        match remove_run_leftovers(run) {
            Ok(_) | Err(ProtocolError::RunStillAlive { .. }) => {}
            Err(e) => warn!(run = %run, error = %e, "could not remove the run's leftovers"),
        }
    }
    match ended? {
        End::Shutdown(reason) => info!(subsystem = %id, %reason, "shut down by the coordinator"),
        End::Signal => info!(subsystem = %id, "termination requested by signal"),
    }
    Ok(())
}

/// The local problem of this node once `Setup` arrived, with its message shapes and a
/// reusable response buffer.
#[derive(Debug)]
struct Worker {
    local: LocalProblem,
    prediction: Shape,
    response: Shape,
    samples: usize,
    payload: Vec<f64>,
    /// Benchmarking: answer with zeros without solving.
    trivial: bool,
}

impl Worker {
    fn new(id: SubsystemId, setup: &Setup) -> Result<Self> {
        let settings = NodeSettings::decode(&setup.settings).context("settings in Setup")?;
        let scenario = parse_scenario(&setup.scenario_toml).context("scenario in Setup")?;
        let problem = Problem::new(&scenario);
        let arms = problem.arm_count();
        let subsystem = match id {
            SubsystemId::Object => Subsystem::Object,
            SubsystemId::Arm(i) if (i.get() as usize) <= arms => Subsystem::Arm(i.get() as usize - 1),
            SubsystemId::Arm(_) => bail!(
                "subsystem {id} is not part of scenario {:?}: it has {arms} arms (arm-1 .. arm-{arms}) and the object",
                scenario.name
            ),
        };
        let mut local =
            LocalProblem::new(&problem, subsystem, settings.local_kind, settings.solver)
                .with_context(|| format!("local problem of {id}"))?;
        // Fault the workspaces in now, not in the first rounds (see `warm_up`).
        if !settings.trivial {
            local
                .warm_up()
                .with_context(|| format!("warming up the local problem of {id}"))?;
        }
        let samples = problem.samples();
        let shape = |n: usize| -> Result<Shape> {
            Ok(Shape::new(
                n as u32,
                u32::try_from(samples).context("samples exceed u32")?,
            ))
        };
        let (prediction, response) = (shape(2)?, shape(response_sequences(id))?);
        anyhow::ensure!(
            2 * problem.intervals <= 2 * samples,
            "torques of {id} do not fit in one sequence"
        );
        let len = response.payload_len().context("response too large")?;
        info!(
            subsystem = %id,
            scenario = %scenario.name,
            kind = ?settings.local_kind,
            samples,
            "set up"
        );
        Ok(Self {
            local,
            prediction,
            response,
            samples,
            payload: vec![0.0; len],
            trivial: settings.trivial,
        })
    }

    /// Solves round `round` and fills `self.payload`; returns the summary.
    fn solve(
        &mut self,
        data: &[f64],
        stage: Stage,
        hold: bool,
    ) -> Result<SolveSummary, subsystem_node::Error> {
        self.local.enter_stage(stage)?;
        if self.trivial {
            self.payload.fill(0.0);
            return Ok(SolveSummary {
                local_cost: 0.0,
                iterations: 0,
                status: WireStatus::Converged,
                gradient_norm: 0.0,
                solve_seconds: 0.0,
                cpu_seconds: 0.0,
                min_curvature: None,
            });
        }
        let seq = 2 * self.samples;
        let (first, second) = data.split_at(seq);
        let r = if hold {
            self.local.simulate(first, second)?
        } else {
            self.local.respond(first, second)?
        };
        self.fill(&r.positions, &r.price, &r.torques);
        Ok(summary(&r))
    }

    /// Fills `self.payload` with the directional derivative of the last response along the
    /// prediction tangents in `data`.
    fn derivative(
        &mut self,
        data: &[f64],
        stage: Stage,
        ask: Ask,
    ) -> Result<SolveSummary, subsystem_node::Error> {
        self.local.check_stage(stage)?;
        let clock = subsystem_node::solver::Stopwatch::start();
        let seq = 2 * self.samples;
        let (first, second) = data.split_at(seq);
        let t = if ask == Ask::Tangent {
            self.local.tangent(first, second)?
        } else {
            self.local.adjoint(first, second)?
        };
        let (solve_seconds, cpu_seconds) = clock.read();
        self.fill(&t.positions, &t.price, &t.torques);
        Ok(SolveSummary {
            local_cost: 0.0,
            iterations: 0,
            status: WireStatus::Converged,
            gradient_norm: 0.0,
            solve_seconds,
            cpu_seconds,
            min_curvature: None,
        })
    }

    /// Layout (see `docs/processes.md`): positions, prices, and for an arm its `2N`
    /// torques zero-padded to a third sequence.
    fn fill(&mut self, positions: &[f64], price: &[f64], torques: &[f64]) {
        let seq = 2 * self.samples;
        self.payload.fill(0.0);
        self.payload[..seq].copy_from_slice(positions);
        self.payload[seq..2 * seq].copy_from_slice(price);
        if !torques.is_empty() {
            self.payload[2 * seq..2 * seq + torques.len()].copy_from_slice(torques);
        }
    }
}

/// What a hot-path message asks of the node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ask {
    /// Solve the local problem.
    Solve,
    /// The tangent of the last response.
    Tangent,
    /// The transposed derivative of the last response.
    Adjoint,
    /// Report with the torques held (a start exchange).
    Simulate,
}

/// Response sequences: arms send positions, prices and torques; the object no torques.
fn response_sequences(id: SubsystemId) -> usize {
    match id {
        SubsystemId::Arm(_) => 3,
        SubsystemId::Object => 2,
    }
}

fn summary(r: &Response) -> SolveSummary {
    SolveSummary {
        local_cost: r.cost,
        iterations: u32::try_from(r.report.iterations).unwrap_or(u32::MAX),
        status: match r.report.status {
            SolveStatus::Converged => WireStatus::Converged,
            SolveStatus::MaxIterations => WireStatus::MaxIterations,
            SolveStatus::MaxTime => WireStatus::MaxTime,
            SolveStatus::Stalled => WireStatus::Stalled,
            SolveStatus::Diverged => WireStatus::Failed,
        },
        gradient_norm: r.report.gradient_norm,
        solve_seconds: r.report.seconds,
        cpu_seconds: r.report.cpu_seconds,
        min_curvature: r.min_curvature,
    }
}

/// Waits for `Setup`, then serves rounds until the session ends.
fn session(link: &mut NodeLink, idle: Duration, faults: &fault::Faults) -> Result<End> {
    let id = link.subsystem();
    let mut worker = loop {
        match link
            .wait(Instant::now() + idle)
            .context("waiting for Setup")?
        {
            None => bail!(
                "no Setup from the coordinator within {} s",
                idle.as_secs_f64()
            ),
            Some(NodeEvent::Control(ControlToNode::Setup(setup))) => {
                let received = Instant::now();
                if faults.crash_in_setup {
                    fault::crash(id, "during setup");
                }
                let worker = Worker::new(id, &setup)?;
                link.set_response_capacity(worker.payload.len())
                    .context("sizing the response publisher")?;
                link.send_ready(received.elapsed())
                    .context("reporting the setup done")?;
                break worker;
            }
            Some(NodeEvent::Control(ControlToNode::Shutdown(s))) => {
                return Ok(End::Shutdown(s.reason))
            }
            Some(NodeEvent::Prediction(_)) => {
                warn!(subsystem = %id, "prediction before Setup dropped")
            }
            Some(NodeEvent::CoordinatorDied) => bail!("the coordinator died before sending Setup"),
            Some(NodeEvent::TerminationRequested) => return Ok(End::Signal),
        }
    };

    let mut next_round = 0u64;
    loop {
        let event = link
            .wait(Instant::now() + idle)
            .context("waiting for predictions")?;
        let received = match event {
            None => bail!(
                "no message from the coordinator for {} s; giving up",
                idle.as_secs_f64()
            ),
            Some(NodeEvent::Prediction(p)) => p,
            Some(NodeEvent::Control(ControlToNode::Shutdown(s))) => {
                return Ok(End::Shutdown(s.reason))
            }
            Some(NodeEvent::Control(ControlToNode::Setup(_))) => {
                warn!(subsystem = %id, "second Setup ignored");
                continue;
            }
            Some(NodeEvent::CoordinatorDied) => bail!("the coordinator died (round {next_round})"),
            Some(NodeEvent::TerminationRequested) if faults.ignore_sigterm => {
                warn!(subsystem = %id, "fault injection: SIGTERM ignored");
                continue;
            }
            Some(NodeEvent::TerminationRequested) => return Ok(End::Signal),
        };
        let (prediction, ask) =
            match link.decode(&received, RoundRule::AtLeast(next_round), worker.prediction) {
                Ok(ToNode::Predict(p)) => (p, Ask::Solve),
                Ok(ToNode::Tangent(p)) => (p, Ask::Tangent),
                Ok(ToNode::Adjoint(p)) => (p, Ask::Adjoint),
                Ok(ToNode::Simulate(p)) => (p, Ask::Simulate),
                Ok(ToNode::Shutdown { round, .. }) => {
                    return Ok(End::Shutdown(format!(
                        "shutdown on the prediction channel at round {round}"
                    )))
                }
                Err(ProtocolError::RoundMismatch { got, .. }) => {
                    debug!(subsystem = %id, got, next_round, "stale prediction dropped");
                    continue;
                }
                Err(e @ ProtocolError::NonceMismatch { .. }) => {
                    warn!(subsystem = %id, error = %e, "prediction of another session dropped");
                    continue;
                }
                Err(e) => return Err(e).context("invalid prediction"),
            };
        let round = prediction.round;
        match faults.at(round) {
            Some(fault::Fault::Crash) => fault::crash(id, &format!("at round {round}")),
            Some(fault::Fault::Hang) => {
                drop(received);
                return fault::hang(link, id, round, faults.ignore_sigterm);
            }
            _ => {}
        }
        let stage = Stage {
            index: prediction.stage,
            weight: prediction.proximal_weight,
        };
        let answer = match ask {
            Ask::Solve => worker.solve(prediction.data, stage, false),
            Ask::Simulate => worker.solve(prediction.data, stage, true),
            Ask::Tangent | Ask::Adjoint => worker.derivative(prediction.data, stage, ask),
        };
        match answer {
            Ok(summary) => {
                if faults.any() {
                    match fault::respond(
                        link,
                        faults,
                        round,
                        worker.response,
                        summary,
                        &mut worker.payload,
                    )? {
                        fault::Sent::Done => {
                            next_round = round + 1;
                            continue;
                        }
                        fault::Sent::Nothing => {}
                    }
                }
                link.send_response(round, worker.response, summary, &worker.payload)
                    .with_context(|| format!("sending the response of round {round}"))?;
                debug!(
                    subsystem = %id,
                    round,
                    iterations = summary.iterations,
                    cost = summary.local_cost,
                    seconds = summary.solve_seconds,
                    ?ask,
                    "round answered"
                );
            }
            Err(e) => {
                // Tell the coordinator at once instead of letting its round time out.
                worker.payload.fill(0.0);
                let failed = SolveSummary {
                    local_cost: f64::NAN,
                    iterations: 0,
                    status: WireStatus::Failed,
                    gradient_norm: f64::NAN,
                    solve_seconds: 0.0,
                    cpu_seconds: 0.0,
                    min_curvature: None,
                };
                if let Err(send) =
                    link.send_response(round, worker.response, failed, &worker.payload)
                {
                    warn!(subsystem = %id, error = %send, "could not report the failed solve");
                }
                return Err(e).with_context(|| format!("local solve of round {round}"));
            }
        }
        next_round = round + 1;
    }
}

/// Test-only fault injection: nodes that crash, hang, ignore SIGTERM or send bad messages,
/// for the reliability tests in `tests/tests/` (in the manner of dora's
/// `tests/fault_tolerance`).
///
/// `ARMADA_FAULT` is a comma-separated list of `<subsystem>=<fault>`; a node applies only
/// the entries of its own subsystem, and none at all when `ARMADA_INCARNATION` (set by
/// `launch run --restart` on a respawned node) is above 0, so a restarted node behaves.
/// `K` is the coordinator's round number (from 1):
///
/// | fault | what the node does |
/// |---|---|
/// | `crash-after-register` | aborts (no cleanup, like SIGKILL) right after registering |
/// | `crash-in-setup` | aborts on receiving `Setup`, before it answers `Ready` |
/// | `crash-at-round:K` | aborts on receiving the predictions of round `K` (or later) |
/// | `hang-at-round:K` | from round `K` on answers nothing and ignores `Shutdown` (alive but stuck; gives up after 60 s) |
/// | `ignore-sigterm` | logs SIGINT/SIGTERM and carries on |
/// | `garbage-at-round:K` | answers round `K` with a header whose shape is wrong |
/// | `version-at-round:K` | answers round `K` with another protocol version |
/// | `nan-at-round:K` | answers round `K` with NaN positions and a "converged" status |
/// | `fail-at-round:K` | answers round `K` with the status "local solve failed" |
/// | `short-at-round:K` | answers round `K` with one number fewer than its header promises |
/// | `wrong-nonce` | sends, before every answer, a forged one with another nonce and NaN data |
///
/// Production runs never set the variable; a malformed value stops the node with an error
/// naming it.
mod fault {
    use super::*;

    /// The variable.
    pub const VAR: &str = "ARMADA_FAULT";

    /// One scheduled fault.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Fault {
        Crash,
        Hang,
        Garbage,
        Version,
        Nan,
        Fail,
        Short,
    }

    /// The faults of this node.
    #[derive(Debug, Default)]
    pub struct Faults {
        pub crash_after_register: bool,
        pub crash_in_setup: bool,
        pub ignore_sigterm: bool,
        pub wrong_nonce: bool,
        at: Vec<(u64, Fault)>,
    }

    /// How often this node was restarted (`ARMADA_INCARNATION`, 0 when unset).
    pub fn incarnation() -> u32 {
        std::env::var("ARMADA_INCARNATION")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    }

    impl Faults {
        /// The faults `ARMADA_FAULT` gives `id`.
        pub fn from_env(id: SubsystemId) -> Result<Self> {
            let mut faults = Self::default();
            let Ok(spec) = std::env::var(VAR) else {
                return Ok(faults);
            };
            if incarnation() > 0 {
                return Ok(faults);
            }
            for entry in spec.split(',').map(str::trim).filter(|e| !e.is_empty()) {
                let (who, what) = entry.split_once('=').with_context(|| {
                    format!("{VAR}: entry {entry:?} is not <subsystem>=<fault>")
                })?;
                let who: SubsystemId = who
                    .parse()
                    .with_context(|| format!("{VAR}: entry {entry:?}"))?;
                if who != id {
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
                    "crash-after-register" => faults.crash_after_register = true,
                    "crash-in-setup" => faults.crash_in_setup = true,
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
            if faults.any() || faults.crash_after_register || faults.crash_in_setup {
                warn!(subsystem = %id, faults = ?faults, "fault injection active ({VAR})");
            }
            Ok(faults)
        }

        /// Whether a fault changes how this node answers.
        pub fn any(&self) -> bool {
            self.wrong_nonce || !self.at.is_empty()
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

    /// Alive but stuck: waits (woken by events, never spinning) and answers nothing, not
    /// even `Shutdown`; leaves on a signal unless SIGTERM is ignored too, or after 60 s.
    pub fn hang(
        link: &mut NodeLink,
        id: SubsystemId,
        round: u64,
        ignore_sigterm: bool,
    ) -> Result<End> {
        warn!(subsystem = %id, round, "fault injection: hanging");
        // Bounded, so that a test that loses track of it leaves no process for long.
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            match link.wait(until) {
                Ok(None) => bail!("fault injection: hung for 60 s, giving up"),
                Ok(Some(NodeEvent::TerminationRequested)) if !ignore_sigterm => {
                    return Ok(End::Signal)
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

    /// Whether [`respond`] already sent this round's answer.
    pub enum Sent {
        Done,
        Nothing,
    }

    /// Sends the bad messages due at `round`.
    pub fn respond(
        link: &NodeLink,
        faults: &Faults,
        round: u64,
        shape: Shape,
        summary: SolveSummary,
        payload: &mut [f64],
    ) -> Result<Sent> {
        let id = link.subsystem();
        let header = protocol::Response {
            nonce: link.nonce().unwrap_or(0),
            round,
            subsystem: id,
            shape,
            summary,
            data: payload,
        }
        .header()?;
        if faults.wrong_nonce {
            let forged = protocol::ResponseHeader {
                nonce: header.nonce ^ 0x5eed_5eed_5eed_5eed,
                ..header
            };
            let nan = vec![f64::NAN; payload.len()];
            link.send_raw_response(forged, &nan)?;
            warn!(subsystem = %id, round, "fault injection: sent a response with a wrong nonce");
        }
        let bad = match faults.at(round) {
            Some(Fault::Garbage) => protocol::ResponseHeader {
                n_sequences: header.n_sequences + 5,
                samples: header.samples.wrapping_mul(3),
                ..header
            },
            Some(Fault::Version) => protocol::ResponseHeader {
                protocol_version: protocol::PROTOCOL_VERSION + 1,
                ..header
            },
            Some(Fault::Fail) => protocol::ResponseHeader {
                status: WireStatus::Failed.code(),
                ..header
            },
            Some(Fault::Nan) => {
                payload[..2].fill(f64::NAN);
                header
            }
            Some(Fault::Short) => {
                warn!(subsystem = %id, round, "fault injection: short answer");
                let n = payload.len().saturating_sub(1);
                link.send_raw_response(header, &payload[..n])?;
                return Ok(Sent::Done);
            }
            _ => return Ok(Sent::Nothing),
        };
        warn!(subsystem = %id, round, fault = ?faults.at(round), "fault injection: bad answer");
        link.send_raw_response(bad, payload)?;
        Ok(Sent::Done)
    }
}
