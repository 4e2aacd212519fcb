//! The coordinator's own work, per method, on `dual-arm`, without the local solves.
//!
//! Setup: one real in-process run per method through a transport that records every
//! round (requests and responses), then one replay of it that checks, bit for bit, that
//! the coordinator sends the recorded requests again and ends with the same torques. The
//! coordination loop is deterministic, so a replay is the same run with every local solve
//! replaced by a copy of its recorded answer.
//!
//! Timed, from replays:
//!
//! * `dual-arm/coordinator_update/<method>`: one outer iteration's wall time
//!   (`IterationRecord::seconds`) less the time spent inside the transport: building the
//!   requests, checking the responses, the update itself (Anderson's least squares, or
//!   GMRES with its tangent rounds and the line search) and the cost `J` on the coupled
//!   model that every iteration reports (`dual-arm/coupled_trajectory` alone). Consecutive
//!   iterations of consecutive replays, so every iteration of the run counts once per run.
//! * `dual-arm/coordinator_run/<method>`: a whole run's wall time less the transport's:
//!   the consistent start (one coupled gradient), every iteration, the final trajectory.
//!
//! A method is recorded when its first benchmark runs (a filter such as `-- anderson` skips
//! the others; `paper`'s recording alone takes about 30 s: its price-only local solves are
//! slow), and the recording prints the same per-iteration figure from the real run.

use std::cell::OnceCell;
use std::collections::VecDeque;
use std::hint::black_box;
use std::time::{Duration, Instant};

use coordinator::centralized::initial_guess;
use coordinator::coordination::{coordinate, CoordinationOptions, CoordinationResult, Method};
use coordinator::transport::{InProcess, Request, RequestKind, Transport};
use coordinator::{Error, Party, Result};
use criterion::{criterion_group, criterion_main, Criterion};
use subsystem_node::local::{default_options as local_options, Response, Subsystem};
use subsystem_node::model::Problem;
use subsystem_node::scenario::builtin;
use subsystem_node::trajectory::coupled_trajectory;

fn same(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// A request as sent, owned.
#[derive(Debug, Clone)]
struct SentRequest {
    subsystem: Subsystem,
    kind: RequestKind,
    first: Vec<f64>,
    second: Vec<f64>,
}

impl SentRequest {
    fn new(r: &Request<'_>) -> Self {
        Self {
            subsystem: r.subsystem,
            kind: r.kind,
            first: r.first.to_vec(),
            second: r.second.to_vec(),
        }
    }

    fn matches(&self, r: &Request<'_>) -> bool {
        self.subsystem == r.subsystem
            && self.kind == r.kind
            && same(&self.first, r.first)
            && same(&self.second, r.second)
    }
}

/// One recorded exchange.
#[derive(Debug)]
struct Round {
    round: u64,
    requests: Vec<SentRequest>,
    responses: Vec<Response>,
}

/// Wraps a transport, records every round and the time spent in it.
struct Recorder<T> {
    inner: T,
    rounds: Vec<Round>,
    spent: Vec<Duration>,
}

impl<T: Transport> Transport for Recorder<T> {
    fn exchange(&mut self, round: u64, requests: &[Request<'_>]) -> Result<Vec<Response>> {
        let t = Instant::now();
        let responses = self.inner.exchange(round, requests)?;
        self.rounds.push(Round {
            round,
            requests: requests.iter().map(SentRequest::new).collect(),
            responses: responses.clone(),
        });
        self.spent.push(t.elapsed());
        Ok(responses)
    }
}

/// Answers every round with a copy of the recorded responses; optionally checks that the
/// requests are the recorded ones.
struct Replay<'a> {
    rounds: &'a [Round],
    next: usize,
    check: bool,
    spent: Vec<Duration>,
}

impl<'a> Replay<'a> {
    fn new(rounds: &'a [Round], check: bool) -> Self {
        Self {
            rounds,
            next: 0,
            check,
            spent: Vec::with_capacity(rounds.len()),
        }
    }
}

fn replay_error(round: u64, reason: String) -> Error {
    // The coordinator asked other rounds than it did when they were recorded.
    Error::Transport {
        party: Party::Coordinator,
        reason: format!("round {round}: {reason}"),
    }
}

impl Transport for Replay<'_> {
    fn exchange(&mut self, round: u64, requests: &[Request<'_>]) -> Result<Vec<Response>> {
        let t = Instant::now();
        let Some(recorded) = self.rounds.get(self.next) else {
            return Err(replay_error(
                round,
                format!("the recorded run had only {} rounds", self.rounds.len()),
            ));
        };
        if recorded.round != round || recorded.requests.len() != requests.len() {
            return Err(replay_error(
                round,
                format!(
                    "recorded round {} with {} requests, got {}",
                    recorded.round,
                    recorded.requests.len(),
                    requests.len()
                ),
            ));
        }
        if self.check
            && !recorded
                .requests
                .iter()
                .zip(requests)
                .all(|(a, b)| a.matches(b))
        {
            return Err(replay_error(
                round,
                "requests differ from the recording".into(),
            ));
        }
        self.next += 1;
        let responses = recorded.responses.clone();
        self.spent.push(t.elapsed());
        Ok(responses)
    }
}

/// Per outer iteration: its wall time less the transport's time in its rounds (the
/// start exchanges come first and belong to no iteration).
fn own_seconds(result: &CoordinationResult, spent: &[Duration]) -> Vec<f64> {
    let rounds: usize = result.history.iter().map(|r| r.inner_rounds).sum();
    assert_eq!(
        result.start_rounds + rounds,
        spent.len(),
        "rounds outside the start and the recorded iterations"
    );
    let mut at = result.start_rounds;
    result
        .history
        .iter()
        .map(|record| {
            let inside: f64 = spent[at..at + record.inner_rounds]
                .iter()
                .map(Duration::as_secs_f64)
                .sum();
            at += record.inner_rounds;
            (record.seconds - inside).max(0.0)
        })
        .collect()
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// One method's recorded run.
struct Recorded {
    options: CoordinationOptions,
    rounds: Vec<Round>,
}

impl Recorded {
    fn new(p: &Problem, method: Method) -> Self {
        let kind = method.local_kind();
        let options = CoordinationOptions::for_method(method);
        let mut recorder = Recorder {
            inner: InProcess::new(p, kind, local_options(kind)).unwrap(),
            rounds: Vec::new(),
            spent: Vec::new(),
        };
        let t = Instant::now();
        let real = coordinate(p, &mut recorder, &options).unwrap();
        let wall = t.elapsed().as_secs_f64();
        let real_own = own_seconds(&real, &recorder.spent);
        let recorded = Self {
            options,
            rounds: recorder.rounds,
        };
        let mut replay = Replay::new(&recorded.rounds, true);
        let again = coordinate(p, &mut replay, &options).unwrap();
        assert_eq!(
            replay.next,
            recorded.rounds.len(),
            "replay used fewer rounds"
        );
        assert_eq!(again.status, real.status);
        assert_eq!(again.iterations, real.iterations);
        assert!(
            same(&again.torques, &real.torques),
            "replay ended elsewhere"
        );
        eprintln!(
            "{}: {:?} after {} iterations, {} rounds, J = {:.6}; real run {:.3} s; coordinator's own \
             time per iteration in the real run: median {:.3} ms, mean {:.3} ms",
            method.name(),
            real.status,
            real.iterations,
            real.rounds,
            real.cost.total(),
            wall,
            1e3 * median(&real_own),
            1e3 * mean(&real_own),
        );
        recorded
    }

    /// One unchecked replay: the coordinator's own seconds per iteration and in all.
    fn replay(&self, p: &Problem) -> (Vec<f64>, f64) {
        let mut replay = Replay::new(&self.rounds, false);
        let t = Instant::now();
        let result = coordinate(p, &mut replay, &self.options).unwrap();
        let wall = t.elapsed().as_secs_f64();
        let inside: f64 = replay.spent.iter().map(Duration::as_secs_f64).sum();
        let per_iteration = own_seconds(&result, &replay.spent);
        black_box(result);
        (per_iteration, wall - inside)
    }
}

fn bench(c: &mut Criterion) {
    let p = Problem::new(&builtin("dual-arm").unwrap());
    // Every registered method with its defaults (as `launch compare` runs them).
    let methods: Vec<Method> = Method::all().collect();
    // Recorded when a benchmark of the method first runs (not for those a filter skips).
    let recorded: Vec<OnceCell<Recorded>> = methods.iter().map(|_| OnceCell::new()).collect();

    let mut group = c.benchmark_group("dual-arm/coordinator_update");
    group.sample_size(30);
    for (&method, cell) in methods.iter().zip(&recorded) {
        // Iterations carry over from one measurement to the next, so that every
        // iteration of the run is measured equally often.
        let mut queue: VecDeque<f64> = VecDeque::new();
        group.bench_function(method.name(), |b| {
            let r = cell.get_or_init(|| Recorded::new(&p, method));
            b.iter_custom(|iters| {
                let mut total = 0.0;
                for _ in 0..iters {
                    if queue.is_empty() {
                        queue.extend(r.replay(&p).0);
                    }
                    total += queue.pop_front().unwrap();
                }
                Duration::from_secs_f64(total)
            })
        });
    }
    group.finish();

    let mut group = c.benchmark_group("dual-arm/coordinator_run");
    group.sample_size(10);
    for (&method, cell) in methods.iter().zip(&recorded) {
        group.bench_function(method.name(), |b| {
            let r = cell.get_or_init(|| Recorded::new(&p, method));
            b.iter_custom(|iters| Duration::from_secs_f64((0..iters).map(|_| r.replay(&p).1).sum()))
        });
    }
    group.finish();

    // The cost figure every iteration evaluates.
    let torques = initial_guess(&p);
    c.bench_function("dual-arm/coupled_trajectory", |b| {
        b.iter(|| black_box(coupled_trajectory(&p, black_box(&torques)).unwrap()))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().measurement_time(std::time::Duration::from_secs(3)).warm_up_time(std::time::Duration::from_millis(500));
    targets = bench
}
criterion_main!(benches);
