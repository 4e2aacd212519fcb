//! The one seam between the coordination loop and the processes: a round trip of
//! predictions to a set of subsystems and their responses. The in-process transport
//! runs the subsystems' local problems itself (on scoped threads); the iceoryx2
//! transport lives in the coordinator binary.

use subsystem_node::local::{LocalKind, LocalProblem, Response, Stage, Subsystem};
use subsystem_node::model::Problem;
use subsystem_node::receding::{Measurement, SystemState};
use subsystem_node::solver::SolverOptions;

use crate::error::{Error, Result};

/// What a request asks of a subsystem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RequestKind {
    /// Solve the local problem for these predictions and report (a round of docs/model.md
    /// "Coordination").
    #[default]
    Solve,
    /// Report the directional derivative of the last response along these prediction
    /// tangents (a Jacobian-vector product of `F`, for Newton–Krylov).
    Tangent,
    /// Report the transposed derivative of the last response for weights on it (a
    /// vector-Jacobian product of `F`, for `P^T e`): the weights on the two predicted
    /// sequences, in the places of positions and prices.
    Adjoint,
    /// Report as to `Solve`, with the torques held where they are (a simulation and
    /// adjoint sweep of the local model): the exchanges of the consistent start.
    Simulate,
    /// Closed loop, over processes: a step begins; `first` holds an arm's warm start (its
    /// measurement comes from the plant). Answered with zeros.
    Step,
    /// Closed loop, over processes: the step's plan (an arm's, in `first`) goes to the
    /// plant. Answered with zeros.
    Commit,
}

impl RequestKind {
    /// The kind's name in `result.json`.
    pub fn name(&self) -> &'static str {
        match self {
            RequestKind::Solve => "solve",
            RequestKind::Tangent => "tangent",
            RequestKind::Adjoint => "adjoint",
            RequestKind::Simulate => "simulate",
            RequestKind::Step => "step",
            RequestKind::Commit => "commit",
        }
    }
}

/// Predictions (or their tangents) for one subsystem for one round (the two sequences
/// of `subsystem_node::local`'s table).
#[derive(Debug, Clone, Copy)]
pub struct Request<'a> {
    /// Who.
    pub subsystem: Subsystem,
    /// Solve or tangent.
    pub kind: RequestKind,
    /// First sequence (`zb_i`, `z^_i` or `A`).
    pub first: &'a [f64],
    /// Second sequence (`bs_i`, `beta^_oi` or `sum_j beta^_j`).
    pub second: &'a [f64],
    /// The continuation stage (stage 0, weight 0, without continuation).
    pub stage: Stage,
}

/// A round trip to the subsystems.
pub trait Transport {
    /// Sends round `round`'s `requests` and returns one response per request, in the
    /// same order. An error names the subsystem at fault.
    fn exchange(&mut self, round: u64, requests: &[Request<'_>]) -> Result<Vec<Response>>;

    /// Tells every subsystem to stop (best effort).
    fn shutdown(&mut self, _reason: &str) {}
}

/// Every subsystem's local problem in this process.
#[derive(Debug)]
pub struct InProcess {
    locals: Vec<LocalProblem>,
    threads: usize,
}

impl InProcess {
    /// Local problems for every subsystem of `problem` (arms with `kind`), warmed up as
    /// a node process warms up its own (see [`LocalProblem::warm_up`]), so that both
    /// transports start their first round alike.
    pub fn new(problem: &Problem, kind: LocalKind, options: SolverOptions) -> Result<Self> {
        let mut locals = Vec::new();
        for a in 0..problem.arm_count() {
            locals.push(LocalProblem::new(
                problem,
                Subsystem::Arm(a),
                kind,
                options,
            )?);
        }
        locals.push(LocalProblem::new(
            problem,
            Subsystem::Object,
            kind,
            options,
        )?);
        for local in &mut locals {
            let subsystem = local.subsystem;
            local
                .warm_up()
                .map_err(|source| Error::Local { subsystem, source })?;
        }
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        Ok(Self { locals, threads })
    }

    /// Sets the number of worker threads (1 = sequential).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = threads.max(1);
        self
    }

    /// Sets every arm's warm start (per arm `2N`, concatenated).
    pub fn set_torques(&mut self, tau: &[f64]) -> Result<()> {
        for local in &mut self.locals {
            if let Subsystem::Arm(a) = local.subsystem {
                let n = local.torques().len();
                let part = tau.get(a * n..(a + 1) * n).ok_or_else(|| Error::Setting {
                    field: "torques".into(),
                    reason: format!("expected {} numbers per arm", n),
                })?;
                local.set_torques(part)?;
            }
        }
        Ok(())
    }

    /// Starts closed-loop step `step` (docs/model.md "Receding horizon") on every local problem: each takes the
    /// part of `measured` its subsystem receives ([`Measurement::of`]) and keeps its
    /// solver state (see [`LocalProblem::begin_step`]).
    pub fn begin_step(&mut self, step: usize, measured: &SystemState) -> Result<()> {
        for local in &mut self.locals {
            let m = Measurement::of(measured, local.subsystem, local.kind);
            local.begin_step(step, &m).map_err(|source| Error::Local {
                subsystem: local.subsystem,
                source,
            })?;
        }
        Ok(())
    }

    fn index(&self, s: Subsystem) -> Option<usize> {
        self.locals.iter().position(|l| l.subsystem == s)
    }
}

impl Transport for InProcess {
    fn exchange(&mut self, _round: u64, requests: &[Request<'_>]) -> Result<Vec<Response>> {
        let mut jobs: Vec<(usize, &Request<'_>)> = Vec::with_capacity(requests.len());
        for (k, r) in requests.iter().enumerate() {
            let i = self.index(r.subsystem).ok_or_else(|| Error::Transport {
                party: r.subsystem.into(),
                reason: "no such subsystem in this run".into(),
            })?;
            jobs.push((k, r));
            let _ = i;
        }
        let mut out: Vec<Option<Result<Response>>> = (0..requests.len()).map(|_| None).collect();
        let threads = self.threads.min(requests.len()).max(1);
        let order: Vec<usize> = requests
            .iter()
            .map(|r| self.index(r.subsystem).unwrap_or(0))
            .collect();
        // Hand each worker a disjoint set of local problems.
        let mut slots: Vec<Option<&mut LocalProblem>> = self.locals.iter_mut().map(Some).collect();
        let mut buckets: Vec<Vec<(usize, &mut LocalProblem, &Request<'_>)>> =
            (0..threads).map(|_| Vec::new()).collect();
        for (n, (k, r)) in jobs.into_iter().enumerate() {
            let Some(local) = slots[order[k]].take() else {
                return Err(Error::Transport {
                    party: r.subsystem.into(),
                    reason: "asked twice in one round".into(),
                });
            };
            buckets[n % threads].push((k, local, r));
        }
        let results: Vec<Vec<(usize, Result<Response>)>> = if threads == 1 {
            buckets
                .into_iter()
                .map(|b| b.into_iter().map(|(k, l, r)| (k, respond(l, r))).collect())
                .collect()
        } else {
            std::thread::scope(|scope| {
                let handles: Vec<_> = buckets
                    .into_iter()
                    .map(|b| {
                        scope.spawn(move || {
                            b.into_iter()
                                .map(|(k, l, r)| (k, respond(l, r)))
                                .collect::<Vec<_>>()
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap_or_default())
                    .collect()
            })
        };
        for (k, r) in results.into_iter().flatten() {
            out[k] = Some(r);
        }
        out.into_iter()
            .zip(requests)
            .map(|(r, q)| {
                r.unwrap_or_else(|| {
                    Err(Error::Transport {
                        party: q.subsystem.into(),
                        reason: "worker thread failed".into(),
                    })
                })
            })
            .collect()
    }
}

/// Serves one request with a subsystem's local problem: the round logic every transport
/// shares.
pub fn respond(local: &mut LocalProblem, r: &Request<'_>) -> Result<Response> {
    let err = |source| Error::Local {
        subsystem: r.subsystem,
        source,
    };
    match r.kind {
        RequestKind::Solve | RequestKind::Simulate => local.enter_stage(r.stage).map_err(err)?,
        RequestKind::Tangent | RequestKind::Adjoint => local.check_stage(r.stage).map_err(err)?,
        RequestKind::Step | RequestKind::Commit => {}
    }
    match r.kind {
        RequestKind::Solve => local.respond(r.first, r.second).map_err(err),
        RequestKind::Simulate => local.simulate(r.first, r.second).map_err(err),
        RequestKind::Step | RequestKind::Commit => Err(Error::Transport {
            party: r.subsystem.into(),
            reason: format!(
                "a {} request goes through StepTransport, not a round",
                r.kind.name()
            ),
        }),
        RequestKind::Tangent | RequestKind::Adjoint => {
            let clock = subsystem_node::solver::Stopwatch::start();
            let t = if r.kind == RequestKind::Tangent {
                local.tangent(r.first, r.second)
            } else {
                local.adjoint(r.first, r.second)
            }
            .map_err(err)?;
            let (seconds, cpu_seconds) = clock.read();
            Ok(Response {
                positions: t.positions,
                price: t.price,
                torques: t.torques,
                min_curvature: None,
                cost: 0.0,
                objective: 0.0,
                report: subsystem_node::solver::SolveReport {
                    status: subsystem_node::solver::SolveStatus::Converged,
                    iterations: 0,
                    cost: 0.0,
                    gradient_norm: 0.0,
                    last_step: 0.0,
                    decrement: 0.0,
                    evaluations: 0,
                    seconds,
                    cpu_seconds,
                },
            })
        }
    }
}
