//! What a coordination run reports: how it ended, its history per outer iteration, and
//! where its wall time went, round trip by round trip.

use std::time::Instant;

use serde::{Deserialize, Serialize};
use subsystem_node::model::Problem;
use subsystem_node::sweep::CostParts;
use subsystem_node::trajectory::{coupled_trajectory, Trajectory};

use super::method::Method;
use crate::error::Result;
use crate::transport::RequestKind;

/// How a coordination run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CoordinationStatus {
    /// NSSE and step at most the tolerance, every local solve converged.
    Converged,
    /// The iteration budget ran out.
    MaxIterations,
    /// The wall-clock budget ran out.
    MaxTime,
    /// A figure became non-finite or grew past 1e6 times its start.
    Diverged,
    /// The error stopped decreasing.
    Stalled,
    /// The start exchanges did not settle within their round budget: there is no
    /// consistent start, and no iteration ran (the torques are the initial guess).
    StartUnsettled,
}

/// Figures of one outer iteration (docs/model.md "Coordination").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationRecord {
    /// Outer iteration, from 1.
    pub iteration: usize,
    /// `NSSE_z` of the predictions of this iteration.
    pub nsse_z: f64,
    /// `NSSE_beta` (`None` when prices are not predicted).
    pub nsse_beta: Option<f64>,
    /// `|w_new - w| / max(|w|, 1)` of this iteration's update.
    pub step: f64,
    /// `J` on the coupled model with the torques of this iteration.
    pub cost: f64,
    /// Exchanges with the subsystems in this iteration.
    pub inner_rounds: usize,
    /// Local solver iterations, per subsystem (arms in order, then the object).
    pub local_iterations: Vec<usize>,
    /// Slowest local solve of this iteration (s).
    pub slowest_local_seconds: f64,
    /// Wall time of this iteration (s).
    pub seconds: f64,
    /// Coordination wall time, the start exchanges included, from the run's start to
    /// this iteration's solve round: when its `NSSE` figures were known (s).
    pub elapsed_seconds: f64,
    /// The round trips of this iteration alone, summed: its `inner_rounds` exchanges
    /// without the coordinator's work between them (s).
    pub round_seconds: f64,
    /// The proximal weight of the continuation stage this iteration solved (0: the
    /// plain problem, always so without continuation).
    #[serde(default)]
    pub proximal_weight: f64,
}

/// The outcome of a coordination run.
#[derive(Debug, Clone)]
pub struct CoordinationResult {
    /// Method used.
    pub method: Method,
    /// How it ended.
    pub status: CoordinationStatus,
    /// A sentence saying why it ended.
    pub reason: String,
    /// Outer iterations.
    pub iterations: usize,
    /// Exchanges with the subsystems in all.
    pub rounds: usize,
    /// Of those, the start exchanges (0 when the coordinator computed the start).
    pub start_rounds: usize,
    /// Per iteration.
    pub history: Vec<IterationRecord>,
    /// Feed-forward torques of the last responses, per arm `2N`, concatenated.
    pub torques: Vec<f64>,
    /// `J` on the coupled model with these torques, and its split.
    pub cost: CostParts<f64>,
    /// Coupled trajectories with these torques.
    pub trajectory: Trajectory,
    /// Wall time (s).
    pub seconds: f64,
    /// Wall time to the first solve round whose `NSSE_z` and `NSSE_beta` met the
    /// tolerance (the error test alone, before the step test; s), if one did.
    pub error_met_seconds: Option<f64>,
    /// Every round trip in order: what it asked and how long it took.
    pub round_times: Vec<RoundTime>,
    /// The round trips up to the one whose responses met the error test (as
    /// `error_met_seconds`), the start exchanges included, if one did.
    pub error_met_rounds: Option<usize>,
}

/// Where a coordination's wall time went: its round trips, within them the slowest
/// subsystem's own computation of each round, and the coordinator's own work between
/// them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimeSplit {
    /// Round trips.
    pub rounds: usize,
    /// Their wall time, summed (s).
    pub round_seconds: f64,
    /// Summed over the rounds, the slowest subsystem's computation of each (solve,
    /// tangent, adjoint or simulation, as the subsystem timed it; s).
    pub local_seconds: f64,
    /// Summed over the rounds, the largest CPU time of a subsystem's computation (s):
    /// `local_seconds` less the waits for a core where processes outnumber cores.
    pub local_cpu_seconds: f64,
    /// The wall time outside the round trips: the coordinator's updates (s).
    pub coordinator_seconds: f64,
}

impl TimeSplit {
    /// The first `rounds` of `times`, within a wall time of `seconds`.
    pub fn of(times: &[RoundTime], rounds: usize, seconds: f64) -> Self {
        let times = &times[..rounds.min(times.len())];
        let round_seconds: f64 = times.iter().map(|t| t.seconds).sum();
        Self {
            rounds: times.len(),
            round_seconds,
            local_seconds: times.iter().map(|t| t.local_seconds).sum(),
            local_cpu_seconds: times.iter().map(|t| t.local_cpu_seconds).sum(),
            coordinator_seconds: (seconds - round_seconds).max(0.0),
        }
    }

    /// The wall time with one core per process and an instant transport: the largest
    /// CPU time of a subsystem's computation in every round plus the coordinator's own
    /// work (s).
    pub fn critical_path_seconds(&self) -> f64 {
        self.local_cpu_seconds + self.coordinator_seconds
    }

    /// The round trips' wall time beyond the slowest subsystem's computation: transport,
    /// wake-ups, the other subsystems' waits and a shared core's preemptions (s).
    pub fn exchange_seconds(&self) -> f64 {
        self.round_seconds - self.local_seconds
    }
}

impl IterationRecord {
    /// The record as one log line (`launch`'s progress reads it: its target and message
    /// are fixed).
    pub(crate) fn trace(&self) {
        tracing::info!(
            target: "coordinator::coordination",
            iteration = self.iteration,
            nsse_z = self.nsse_z,
            nsse_beta = self.nsse_beta.unwrap_or(f64::NAN),
            step = self.step,
            cost = self.cost,
            seconds = self.seconds,
            proximal_weight = self.proximal_weight,
            "coordination iteration"
        );
    }
}

/// What a run did, from which its result is made.
pub(crate) struct Ran {
    pub method: Method,
    pub status: CoordinationStatus,
    pub reason: String,
    /// The torques of the last solve round.
    pub torques: Vec<f64>,
    pub history: Vec<IterationRecord>,
    /// Per iteration, the round trips before its update (the start's included).
    pub rounds_at: Vec<usize>,
    pub start_rounds: usize,
    /// Round trips answered.
    pub rounds: usize,
}

impl CoordinationResult {
    /// The result of the run `ran` started at `t0`, with the coupled model's cost and
    /// trajectories at its torques, every round trip's time `times`, and where the error
    /// first met `tolerance`.
    pub(crate) fn of(
        problem: &Problem,
        tolerance: f64,
        ran: Ran,
        times: Vec<RoundTime>,
        t0: Instant,
    ) -> Result<Self> {
        let (cost, trajectory) = coupled_trajectory(problem, &ran.torques)?;
        let error_met = ran.history.iter().position(|r| {
            r.proximal_weight == 0.0
                && r.nsse_z <= tolerance
                && r.nsse_beta.unwrap_or(0.0) <= tolerance
        });
        let result = CoordinationResult {
            method: ran.method,
            status: ran.status,
            reason: ran.reason,
            iterations: ran.history.len(),
            rounds: ran.rounds,
            start_rounds: ran.start_rounds,
            torques: ran.torques,
            cost,
            trajectory,
            seconds: t0.elapsed().as_secs_f64(),
            error_met_seconds: error_met.map(|k| ran.history[k].elapsed_seconds),
            error_met_rounds: error_met.and_then(|k| ran.rounds_at.get(k).copied()),
            history: ran.history,
            round_times: Vec::new(),
        };
        Ok(result.with_round_times(times))
    }

    /// The result with every round trip's time, and each iteration's share of them: its
    /// `inner_rounds`, which follow the start's rounds and the iterations' before it.
    fn with_round_times(mut self, times: Vec<RoundTime>) -> Self {
        let mut next = self.start_rounds;
        for record in &mut self.history {
            let end = (next + record.inner_rounds).min(times.len());
            record.round_seconds = times[next.min(end)..end].iter().map(|r| r.seconds).sum();
            next = end;
        }
        self.round_times = times;
        self
    }

    /// The split of the whole coordination's wall time.
    pub fn time_split(&self) -> TimeSplit {
        TimeSplit::of(&self.round_times, self.round_times.len(), self.seconds)
    }

    /// The split of the wall time to the error test (`error_met_seconds`), if it was met.
    pub fn error_met_split(&self) -> Option<TimeSplit> {
        Some(TimeSplit::of(
            &self.round_times,
            self.error_met_rounds?,
            self.error_met_seconds?,
        ))
    }

    /// The first iteration (from 1, continuation stages included) that solved the plain
    /// problem with `NSSE_z` and `NSSE_beta` at most `nsse`.
    pub fn first_iteration_at(&self, nsse: f64) -> Option<usize> {
        self.history
            .iter()
            .find(|h| {
                h.proximal_weight == 0.0 && h.nsse_z <= nsse && h.nsse_beta.unwrap_or(0.0) <= nsse
            })
            .map(|h| h.iteration)
    }

    /// Outer iterations spent in proximal stages of the continuation.
    pub fn continuation_iterations(&self) -> usize {
        self.history
            .iter()
            .filter(|h| h.proximal_weight > 0.0)
            .count()
    }
}

/// One round trip to the subsystems.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoundTime {
    /// What the round asked.
    pub kind: RequestKind,
    /// Wall time from sending the requests to the last response (s).
    pub seconds: f64,
    /// The slowest subsystem's own computation for the round, as it timed it (s; 0 for a
    /// round that failed).
    pub local_seconds: f64,
    /// The largest CPU time of a subsystem's computation for the round (its thread's:
    /// without the time it waited for a core; s).
    pub local_cpu_seconds: f64,
}

/// Count and quantiles of round-trip times.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RoundStats {
    /// Rounds.
    pub count: usize,
    /// Median (s).
    pub median_seconds: f64,
    /// 90th percentile (s).
    pub p90_seconds: f64,
    /// Sum (s).
    pub total_seconds: f64,
    /// Sum over the rounds of the slowest subsystem's own computation (s).
    #[serde(default)]
    pub local_total_seconds: f64,
}

impl RoundStats {
    /// Statistics of the rounds `times` of which `kind` is `None` (all) or the given one;
    /// `None` when there are none.
    pub fn of(times: &[RoundTime], kind: Option<RequestKind>) -> Option<Self> {
        let chosen = || times.iter().filter(|t| kind.is_none_or(|k| t.kind == k));
        let mut v: Vec<f64> = chosen().map(|t| t.seconds).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(|a, b| a.total_cmp(b));
        let q = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Some(Self {
            count: v.len(),
            median_seconds: q(0.5),
            p90_seconds: q(0.9),
            total_seconds: v.iter().sum(),
            local_total_seconds: chosen().map(|t| t.local_seconds).sum(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_stats_and_time_split() {
        let times: Vec<RoundTime> = (1..=10)
            .map(|i| RoundTime {
                kind: if i % 2 == 0 {
                    RequestKind::Tangent
                } else {
                    RequestKind::Solve
                },
                seconds: i as f64,
                local_seconds: 0.5 * i as f64,
                local_cpu_seconds: 0.25 * i as f64,
            })
            .collect();
        let split = TimeSplit::of(&times, 4, 20.0);
        assert_eq!(split.rounds, 4);
        assert_eq!(split.round_seconds, 10.0);
        assert_eq!(split.local_seconds, 5.0);
        assert_eq!(split.coordinator_seconds, 10.0);
        assert_eq!(split.local_cpu_seconds, 2.5);
        assert_eq!(split.critical_path_seconds(), 12.5);
        assert_eq!(split.exchange_seconds(), 5.0);
        assert_eq!(TimeSplit::of(&times, 99, 0.0).rounds, 10);
        let all = RoundStats::of(&times, None).unwrap();
        assert_eq!(all.count, 10);
        assert_eq!(all.total_seconds, 55.0);
        assert_eq!(all.local_total_seconds, 27.5);
        // Nearest rank on 0-based positions: 0.5 * 9 = 4.5 -> 5 (value 6), 0.9 * 9 -> 8.
        assert_eq!((all.median_seconds, all.p90_seconds), (6.0, 9.0));
        let tangent = RoundStats::of(&times, Some(RequestKind::Tangent)).unwrap();
        assert_eq!(tangent.count, 5);
        assert_eq!(tangent.median_seconds, 6.0);
        assert_eq!(tangent.local_total_seconds, 15.0);
        assert!(RoundStats::of(&times, Some(RequestKind::Adjoint)).is_none());
    }
}
