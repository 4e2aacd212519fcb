//! The second level (SPEC §7): the coordinator predicts interactions and prices `w`,
//! the subsystems answer `F(w)`, and the update drives the interaction prediction error
//! `e(w) = F(w) - w` to zero. At `e = 0` the hierarchical solution is the centralised
//! optimum (SPEC §6).
//!
//! | method | local problems | `w` | update |
//! |---|---|---|---|
//! | `newton-krylov` (default) | object-aware | `(z^_oi, beta^_i)` per arm | GMRES on `(dF/dw - I) d = -e` with tangent rounds, trust radius, backtracking on `|e|`; where Newton's last step cut the error by less than a fifth, the Anderson step competes with Newton's (one more solve round) |
//! | `anderson` | object-aware | same | Anderson(depth) on `G(w) = w + omega e(w)`, `omega = 1/n` |
//! | `relaxation` | object-aware | same | `w <- w + omega e` |
//! | `paper` | price-only, prices 0 | `(r^, z^_oi)` | `w <- w + omega e` (the interaction-prediction iteration with prices fixed at zero) |
//!
//! Sequence layout: see `subsystem_node::local`. The loop is written once against
//! [`Transport`]: the same code runs in-process and across processes.

use std::collections::VecDeque;
use std::time::Instant;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use subsystem_node::local::{LocalKind, Response, Stage, Subsystem};
use subsystem_node::model::Problem;
use subsystem_node::ocp::Ocp;
use subsystem_node::solver::SolveStatus;
use subsystem_node::sweep::{Cluster, CostParts};
use subsystem_node::trajectory::{coupled_trajectory, Trajectory};

use crate::centralized::initial_guess;
use crate::error::{Error, Result};
use crate::transport::{Request, RequestKind, Transport};

/// A coordination method (SPEC §7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum Method {
    /// Anderson acceleration of the damped fixed-point map.
    Anderson {
        /// History depth.
        depth: usize,
        /// Damping `omega` of `G(w) = w + omega e(w)`; `None` = `1/n`.
        omega: Option<f64>,
    },
    /// Newton–Krylov on `e(w) = 0` with object-aware local problems: GMRES on
    /// `(dF/dw - I) d = -e` with Jacobian-vector products that the arms compute
    /// (implicit differentiation of their local solves), backtracking on `|e|`.
    NewtonKrylov {
        /// Largest Krylov subspace per outer iteration.
        krylov: usize,
    },
    /// Newton–Krylov on `e(w) = 0` with price-only local problems (SPEC §7 `newton`):
    /// GMRES with tangent rounds to every subsystem, the same trust radius and
    /// backtracking, no Anderson fallback.
    Newton {
        /// Largest Krylov subspace per outer iteration.
        krylov: usize,
    },
    /// The paper's coordination rule with prices (SPEC §7 `gradient`): steepest descent
    /// on `|S e|^2 / 2`, `w <- w - eta P^T S^2 e`, with price-only local problems. `P^T`
    /// times a vector takes one adjoint round (every subsystem transposes its own
    /// response), `eta` is the exact minimiser along the direction of the linearised
    /// error (one tangent round), backtracking on `|S e|`.
    Gradient,
    /// Damped fixed-point iteration `w <- w + omega e`.
    Relaxation {
        /// `omega`; `None` = `1/n`.
        omega: Option<f64>,
    },
    /// The paper's scheme: prices held at zero, price-only local problems. With `omega`
    /// `None`, the printed rule `w <- w - eta P^T e` (as [`Method::Gradient`] without
    /// prices); with `Some(omega)`, the interaction-prediction iteration `w <- w + omega
    /// e`, which reaches the consistent point (not the optimum).
    Paper {
        /// `None`: the printed `P^T e` rule; `Some(omega)`: the damped fixed point.
        omega: Option<f64>,
    },
}

impl Method {
    /// The method's name on the command line and in results.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Anderson { .. } => "anderson",
            Self::NewtonKrylov { .. } => "newton-krylov",
            Self::Newton { .. } => "newton",
            Self::Gradient => "gradient",
            Self::Relaxation { .. } => "relaxation",
            Self::Paper { .. } => "paper",
        }
    }

    /// Which local problem the arms solve under this method.
    pub fn local_kind(&self) -> LocalKind {
        match self {
            Self::Anderson { .. } | Self::Relaxation { .. } | Self::NewtonKrylov { .. } => {
                LocalKind::ObjectAware
            }
            Self::Paper { .. } | Self::Newton { .. } | Self::Gradient => LocalKind::PriceOnly,
        }
    }

    /// Whether the method predicts prices.
    pub fn has_prices(&self) -> bool {
        !matches!(self, Self::Paper { .. })
    }
}

impl Default for Method {
    /// Newton–Krylov: it beats Anderson on every scenario measured (see ARCHITECTURE.md).
    fn default() -> Self {
        Self::NewtonKrylov { krylov: 40 }
    }
}

/// Budgets and tolerances of a coordination run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoordinationOptions {
    /// The method.
    pub method: Method,
    /// Converged when `NSSE_z`, `NSSE_beta` and `step` are all at most this.
    pub tolerance: f64,
    /// Outer iteration budget.
    pub max_iterations: usize,
    /// Wall-clock budget (s).
    pub max_seconds: f64,
    /// Stalled when the best error has not improved for this many iterations.
    pub stall_iterations: usize,
    /// Take the start from the coordinator's coupled sweep at the guess instead of the
    /// subsystems' exchanges (for the benchmark's floor, whose trivial nodes would
    /// make the exchanges settle at a fixed point at once).
    #[serde(default)]
    pub coupled_start: bool,
    /// The proximal continuation (`None`: solve the plain problem from the start).
    #[serde(default)]
    pub continuation: Option<Continuation>,
}

/// The proximal continuation: the first `stages` outer iterations solve, each, the
/// problem with every arm's local objective extended by `weight/2 |tau_i - c_i|^2`, `c_i`
/// the arm's torques of the iteration before (the start's torques for the first), with
/// the weights `first_weight * factor^k`, `k = 0 .. stages - 1`; then the plain problem
/// to the run's tolerance. The term is separable over the arms, so the hierarchical
/// fixed point of a stage is the centralised minimiser of the same proximal problem,
/// which is unique where the weight exceeds the problem's negative curvature; taking
/// the weight down slowly keeps the iterates on that path of minimisers instead of
/// each level's own globalisation's path (ARCHITECTURE.md has what it measured). A
/// stage whose local solves did not all converge is repeated. The stages end early,
/// after a stage at whose answer every arm's local Hessian without the term has its
/// smallest eigenvalue above the stage's weight: every plain local problem is then
/// convex there by more than the term made it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Continuation {
    /// Weight of the first stage (cost per (N m)^2).
    pub first_weight: f64,
    /// Ratio of each stage's weight to the one before, in (0, 1).
    pub factor: f64,
    /// Proximal stages (outer iterations) before the plain problem.
    pub stages: u32,
}

impl Default for Continuation {
    /// Measured (ARCHITECTURE.md): the first weight three times the largest negative
    /// curvature met at the guess of any built-in scenario (0.15, ring-64), halved
    /// each stage (a quarter each time was too fast on ring-40), at most eight stages.
    fn default() -> Self {
        Self {
            first_weight: 0.5,
            factor: 0.5,
            stages: 8,
        }
    }
}

impl Continuation {
    /// The weight of proximal stage `k` (from 0).
    pub fn weight(&self, k: u32) -> f64 {
        self.first_weight * self.factor.powi(k as i32)
    }
}

impl Default for CoordinationOptions {
    /// [`CoordinationOptions::for_method`] of the default method.
    fn default() -> Self {
        Self::for_method(Method::default())
    }
}

impl Method {
    /// The continuation a method runs with unless told otherwise: the default one for the
    /// methods with object-aware local problems; none for the price-only ones (their
    /// local problems are stationary points, and `paper` reproduces the printed scheme).
    pub fn default_continuation(&self) -> Option<Continuation> {
        (self.local_kind() == LocalKind::ObjectAware).then(Continuation::default)
    }
}

impl CoordinationOptions {
    /// The default budgets and tolerances with `method` and its default continuation.
    pub fn for_method(method: Method) -> Self {
        Self {
            method,
            tolerance: 1e-12,
            max_iterations: 500,
            max_seconds: 600.0,
            stall_iterations: 60,
            coupled_start: false,
            continuation: method.default_continuation(),
        }
    }
}

impl CoordinationOptions {
    /// Checks the settings; errors name the setting.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::Setting {
                field: field.into(),
                reason: reason.into(),
            })
        };
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return bad("tolerance", "must be a positive number");
        }
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be at least 1");
        }
        if !(self.max_seconds.is_finite() && self.max_seconds > 0.0) {
            // Infinity would be no deadline, and JSON (the coordinator's --options-json)
            // cannot carry it.
            return bad(
                "max_seconds",
                "must be a positive, finite number of seconds",
            );
        }
        if let Some(c) = self.continuation {
            if !(c.first_weight.is_finite() && c.first_weight > 0.0) {
                return bad("continuation_weight", "must be a positive number");
            }
            if !(c.factor > 0.0 && c.factor < 1.0) {
                return bad("continuation_factor", "must be in (0, 1)");
            }
            if c.stages == 0 || c.stages > 100 {
                return bad("continuation_stages", "must be between 1 and 100");
            }
        }
        match self.method {
            Method::Anderson { depth, omega } => {
                if depth == 0 || depth > 100 {
                    return bad("depth", "must be between 1 and 100");
                }
                if let Some(w) = omega {
                    if !(w.is_finite() && w > 0.0 && w <= 2.0) {
                        return bad("omega", "must be in (0, 2]");
                    }
                }
            }
            Method::NewtonKrylov { krylov } | Method::Newton { krylov } => {
                if krylov == 0 || krylov > 500 {
                    return bad("krylov", "must be between 1 and 500");
                }
            }
            Method::Gradient => {}
            Method::Relaxation { omega } | Method::Paper { omega } => {
                if let Some(w) = omega {
                    if !(w.is_finite() && w > 0.0 && w <= 2.0) {
                        return bad("omega", "must be in (0, 2]");
                    }
                }
            }
        }
        Ok(())
    }
}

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
}

/// Figures of one outer iteration (SPEC §7).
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

impl CoordinationResult {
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

/// Interaction and price predictions: the vector `w` and its layout.
#[derive(Debug, Clone)]
struct Layout {
    arms: usize,
    seq: usize,
    kind: LocalKind,
    prices: bool,
}

impl Layout {
    // Object-aware: [z_o1, beta_1, z_o2, beta_2, ...].
    // Price-only: [r, sigma, z_o1, beta_1, ...] (prices zero and unused without them).
    fn len(&self) -> usize {
        let blocks = 2 * self.arms
            + if self.kind == LocalKind::PriceOnly {
                2
            } else {
                0
            };
        blocks * self.seq
    }
    fn arm_base(&self, a: usize) -> usize {
        let off = if self.kind == LocalKind::PriceOnly {
            2
        } else {
            0
        };
        (off + 2 * a) * self.seq
    }
    fn z(&self, a: usize) -> std::ops::Range<usize> {
        let b = self.arm_base(a);
        b..b + self.seq
    }
    fn beta(&self, a: usize) -> std::ops::Range<usize> {
        let b = self.arm_base(a) + self.seq;
        b..b + self.seq
    }
    fn r(&self) -> std::ops::Range<usize> {
        0..self.seq
    }
    fn sigma(&self) -> std::ops::Range<usize> {
        self.seq..2 * self.seq
    }
    /// Whether index `i` of `w` holds a position (else a price).
    fn position_ranges(&self) -> Vec<std::ops::Range<usize>> {
        let mut v: Vec<_> = (0..self.arms).map(|a| self.z(a)).collect();
        if self.kind == LocalKind::PriceOnly {
            v.push(self.r());
        }
        v
    }
    fn price_ranges(&self) -> Vec<std::ops::Range<usize>> {
        if !self.prices {
            return Vec::new();
        }
        let mut v: Vec<_> = (0..self.arms).map(|a| self.beta(a)).collect();
        if self.kind == LocalKind::PriceOnly {
            v.push(self.sigma());
        }
        v
    }
}

/// `K * v` for a 2x2 `K`, per two-vector of `v`, added to `out`.
fn add_k_times(k: &[[f64; 2]; 2], v: &[f64], out: &mut [f64], sign: f64) {
    for (o, z) in out.chunks_exact_mut(2).zip(v.chunks_exact(2)) {
        o[0] += sign * (k[0][0] * z[0] + k[0][1] * z[1]);
        o[1] += sign * (k[1][0] * z[0] + k[1][1] * z[1]);
    }
}

fn inverse2(k: &[[f64; 2]; 2]) -> Option<[[f64; 2]; 2]> {
    let det = k[0][0] * k[1][1] - k[0][1] * k[1][0];
    if det.abs() <= 1e-300 || !det.is_finite() {
        return None;
    }
    Some([
        [k[1][1] / det, -k[0][1] / det],
        [-k[1][0] / det, k[0][0] / det],
    ])
}

/// Builds the subsystems' predictions (requests) from `w`.
struct RequestBuilder {
    arm_first: Vec<Vec<f64>>,
    arm_second: Vec<Vec<f64>>,
    object_first: Vec<f64>,
    object_second: Vec<f64>,
    /// The `w` of the last solve round: tangent and adjoint rounds linearise every
    /// subsystem at its last solution, so they are only valid there.
    solved_at: Vec<f64>,
    /// The continuation stage every request carries.
    stage: Stage,
}

impl RequestBuilder {
    fn new(layout: &Layout) -> Self {
        Self {
            arm_first: vec![vec![0.0; layout.seq]; layout.arms],
            arm_second: vec![vec![0.0; layout.seq]; layout.arms],
            object_first: vec![0.0; layout.seq],
            object_second: vec![0.0; layout.seq],
            solved_at: Vec::new(),
            stage: Stage::default(),
        }
    }

    /// An error unless the subsystems last solved at `w`.
    fn check_solved_at(&self, w: &[f64]) -> Result<()> {
        if self.solved_at == w {
            Ok(())
        } else {
            Err(Error::Invariant(
                "derivative rounds asked at a point the subsystems did not last solve at".into(),
            ))
        }
    }

    fn build(&mut self, problem: &Problem, layout: &Layout, w: &[f64]) {
        let na = layout.arms;
        // Totals over the arms: A = sum K_j z_oj and sum beta_j.
        self.object_first.iter_mut().for_each(|v| *v = 0.0);
        self.object_second.iter_mut().for_each(|v| *v = 0.0);
        for a in 0..na {
            add_k_times(
                &problem.arms[a].stiffness,
                &w[layout.z(a)],
                &mut self.object_first,
                1.0,
            );
            if layout.prices {
                for (o, b) in self.object_second.iter_mut().zip(&w[layout.beta(a)]) {
                    *o += b;
                }
            }
        }
        match layout.kind {
            LocalKind::ObjectAware => {
                for a in 0..na {
                    // zb_a = Kbar_a^{-1} (A - K_a z_oa); bs_a = sum - beta_a.
                    let mut others = self.object_first.clone();
                    add_k_times(
                        &problem.arms[a].stiffness,
                        &w[layout.z(a)],
                        &mut others,
                        -1.0,
                    );
                    let kbar = subsystem_node::local::stiffness_without(problem, Some(a));
                    let first = &mut self.arm_first[a];
                    match inverse2(&kbar) {
                        Some(inv) => {
                            first.iter_mut().for_each(|v| *v = 0.0);
                            add_k_times(&inv, &others, first, 1.0);
                        }
                        None => first.iter_mut().for_each(|v| *v = 0.0),
                    }
                    let second = &mut self.arm_second[a];
                    for ((s, t), b) in second
                        .iter_mut()
                        .zip(&self.object_second)
                        .zip(&w[layout.beta(a)])
                    {
                        *s = t - b;
                    }
                }
            }
            LocalKind::PriceOnly => {
                for a in 0..na {
                    self.arm_first[a].copy_from_slice(&w[layout.r()]);
                    let second = &mut self.arm_second[a];
                    second.iter_mut().for_each(|v| *v = 0.0);
                    if layout.prices {
                        add_k_times(&problem.arms[a].stiffness, &w[layout.sigma()], second, 1.0);
                    }
                }
            }
        }
    }

    fn requests(&self, na: usize, kind: RequestKind) -> Vec<Request<'_>> {
        let mut v: Vec<Request<'_>> = (0..na)
            .map(|a| Request {
                subsystem: Subsystem::Arm(a),
                kind,
                first: &self.arm_first[a],
                second: &self.arm_second[a],
                stage: self.stage,
            })
            .collect();
        v.push(Request {
            subsystem: Subsystem::Object,
            kind,
            first: &self.object_first,
            second: &self.object_second,
            stage: self.stage,
        });
        v
    }
}

/// Anderson acceleration (type II, Walker and Ni 2011) of a fixed-point map with
/// residual `f(w) = G(w) - w`.
#[derive(Debug)]
struct Anderson {
    depth: usize,
    dw: VecDeque<Vec<f64>>,
    df: VecDeque<Vec<f64>>,
    last: Option<(Vec<f64>, Vec<f64>)>,
}

impl Anderson {
    fn new(depth: usize) -> Self {
        Self {
            depth,
            dw: VecDeque::new(),
            df: VecDeque::new(),
            last: None,
        }
    }

    /// Adds the iterate `w` and its step `f` to the history without forming a step.
    fn remember(&mut self, w: &[f64], f: &[f64]) {
        if let Some((lw, lf)) = self.last.take() {
            self.dw
                .push_back(w.iter().zip(&lw).map(|(a, b)| a - b).collect());
            self.df
                .push_back(f.iter().zip(&lf).map(|(a, b)| a - b).collect());
            if self.dw.len() > self.depth {
                self.dw.pop_front();
                self.df.pop_front();
            }
        }
        self.last = Some((w.to_vec(), f.to_vec()));
    }

    /// Adds `(w, f)` to the history and returns the Anderson step from `w`.
    fn next(&mut self, w: &[f64], f: &[f64], scale: &[f64]) -> Vec<f64> {
        self.remember(w, f);
        let mut out: Vec<f64> = w.iter().zip(f).map(|(a, b)| a + b).collect();
        let m = self.df.len();
        if m == 0 {
            return out;
        }
        // min |S (f - DF gamma)| with the scaling S (positions and prices in comparable
        // units), by QR.
        let n = f.len();
        let dfm = DMatrix::from_fn(n, m, |r, c| self.df[c][r] * scale[r]);
        let rhs = DVector::from_iterator(n, f.iter().zip(scale).map(|(v, s)| v * s));
        let qr = dfm.qr();
        let r = qr.r();
        let mut qtb = rhs;
        qr.q_tr_mul(&mut qtb);
        // Drop columns that make R near singular.
        let rmax = (0..m).fold(0.0f64, |a, i| a.max(r[(i, i)].abs()));
        let mut gamma = DVector::zeros(m);
        for i in (0..m).rev() {
            if r[(i, i)].abs() <= 1e-12 * rmax {
                gamma[i] = 0.0;
                continue;
            }
            let mut s = qtb[i];
            for j in i + 1..m {
                s -= r[(i, j)] * gamma[j];
            }
            gamma[i] = s / r[(i, i)];
        }
        if gamma.iter().any(|g| !g.is_finite()) {
            self.dw.clear();
            self.df.clear();
            return out;
        }
        for c in 0..m {
            let g = gamma[c];
            for i in 0..n {
                out[i] -= g * (self.dw[c][i] + self.df[c][i]);
            }
        }
        out
    }
}

fn sq(v: &[f64]) -> f64 {
    dot(v, v)
}

/// `a . b` with eight partial sums, which the compiler can keep in vector registers (a
/// single running sum is one chain of dependent additions).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 8];
    let (ca, ra) = (a.chunks_exact(8), a.chunks_exact(8).remainder());
    let rb = b.chunks_exact(8).remainder();
    for (x, y) in ca.zip(b.chunks_exact(8)) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f64>() + tail
}

/// Runs the coordination of `problem` over `transport` from the consistent start of
/// SPEC §7 (interactions and prices of the coupled model at the initial guess).
pub fn coordinate(
    problem: &Problem,
    transport: &mut dyn Transport,
    options: &CoordinationOptions,
) -> Result<CoordinationResult> {
    if options.coupled_start {
        run(problem, transport, options, Some(&initial_guess(problem)))
    } else {
        run(problem, transport, options, None)
    }
}

/// As [`coordinate`], with the start's consistent predictions taken at the torques
/// `start` (per arm `2N`, concatenated) instead of the initial guess.
pub fn coordinate_from(
    problem: &Problem,
    transport: &mut dyn Transport,
    options: &CoordinationOptions,
    start: &[f64],
) -> Result<CoordinationResult> {
    run(problem, transport, options, Some(start))
}

/// Times every round trip of the transport it wraps.
struct Timed<'a> {
    inner: &'a mut dyn Transport,
    rounds: Vec<RoundTime>,
}

impl Transport for Timed<'_> {
    fn exchange(&mut self, round: u64, requests: &[Request<'_>]) -> Result<Vec<Response>> {
        let t = Instant::now();
        let out = self.inner.exchange(round, requests);
        let seconds = t.elapsed().as_secs_f64();
        self.rounds.push(RoundTime {
            kind: requests.first().map(|r| r.kind).unwrap_or_default(),
            seconds,
            local_seconds: out.as_ref().map_or(0.0, |responses| {
                responses.iter().fold(0.0, |m, r| m.max(r.report.seconds))
            }),
            local_cpu_seconds: out.as_ref().map_or(0.0, |responses| {
                responses
                    .iter()
                    .fold(0.0, |m, r| m.max(r.report.cpu_seconds))
            }),
        });
        out
    }

    fn shutdown(&mut self, reason: &str) {
        self.inner.shutdown(reason)
    }
}

/// The coordination loop, with every round trip timed.
fn run(
    problem: &Problem,
    transport: &mut dyn Transport,
    options: &CoordinationOptions,
    start: Option<&[f64]>,
) -> Result<CoordinationResult> {
    let mut timed = Timed {
        inner: transport,
        rounds: Vec::new(),
    };
    let mut result = run_untimed(problem, &mut timed, options, start)?;
    // Each iteration's rounds follow the start's, `inner_rounds` of them.
    let mut next = result.start_rounds;
    for record in &mut result.history {
        let end = (next + record.inner_rounds).min(timed.rounds.len());
        record.round_seconds = timed.rounds[next.min(end)..end]
            .iter()
            .map(|r| r.seconds)
            .sum();
        next = end;
    }
    result.round_times = timed.rounds;
    Ok(result)
}

/// The coordination loop; `start`: `None` for the initial guess with the start computed
/// by the subsystems' exchanges, or torques at which the coordinator computes it with
/// one coupled sweep.
fn run_untimed(
    problem: &Problem,
    transport: &mut dyn Transport,
    options: &CoordinationOptions,
    start: Option<&[f64]>,
) -> Result<CoordinationResult> {
    options.validate()?;
    let t0 = Instant::now();
    let na = problem.arm_count();
    let seq = 2 * problem.samples();
    let method = options.method;
    let layout = Layout {
        arms: na,
        seq,
        kind: method.local_kind(),
        prices: method.has_prices(),
    };
    let omega = match method {
        Method::Anderson { omega, .. } | Method::Relaxation { omega } => {
            omega.unwrap_or(1.0 / na as f64)
        }
        Method::Paper { omega } => omega.unwrap_or(1.0),
        Method::NewtonKrylov { .. } | Method::Newton { .. } | Method::Gradient => 1.0,
    };

    // z0: each subsystem's initial position repeated (prices zero).
    let mut z0 = vec![0.0; layout.len()];
    for a in 0..na {
        let arm = &problem.arms[a];
        let p0 = arm.position(arm.q0);
        for c in z0[layout.z(a)].chunks_exact_mut(2) {
            c.copy_from_slice(&p0);
        }
    }
    if layout.kind == LocalKind::PriceOnly {
        for c in z0[layout.r()].chunks_exact_mut(2) {
            c.copy_from_slice(&problem.object.r0);
        }
    }
    let mut builder = RequestBuilder::new(&layout);
    if let Some(c) = options.continuation {
        builder.stage = Stage {
            index: 1,
            weight: c.weight(0),
        };
    }
    let mut rounds = 0usize;
    let (guess, w, start_rounds) = match start {
        None => {
            // Start: the subsystems' own exchanges at the initial guess.
            match start_by_exchanges(problem, &layout, &mut builder, transport, &z0, &mut rounds) {
                Ok((w, n)) => (initial_guess(problem), w, n),
                Err(e) => {
                    // A non-finite answer ends the run as diverged, as in the iterations.
                    let reason = divergence(e)?;
                    let torques = initial_guess(problem);
                    let (cost, trajectory) = coupled_trajectory(problem, &torques)?;
                    return Ok(CoordinationResult {
                        method,
                        status: CoordinationStatus::Diverged,
                        reason: format!("during the start exchanges: {reason}"),
                        iterations: 0,
                        rounds,
                        start_rounds: rounds,
                        history: Vec::new(),
                        torques,
                        cost,
                        trajectory,
                        seconds: t0.elapsed().as_secs_f64(),
                        error_met_seconds: None,
                        round_times: Vec::new(),
                        error_met_rounds: None,
                    });
                }
            }
        }
        Some(start) => {
            // Start: the coupled model at the given torques.
            let guess = start.to_vec();
            let mut coupled = Ocp::new(problem, Cluster::coupled(problem));
            coupled.check(&guess)?;
            coupled.gradient(&guess);
            let mut w = vec![0.0; layout.len()];
            let sw = coupled.sweep();
            for a in 0..na {
                w[layout.z(a)].copy_from_slice(sw.arm_positions(a));
                if layout.prices {
                    for (d, s) in w[layout.beta(a)].iter_mut().zip(sw.input_sensitivity(a)) {
                        *d = -s;
                    }
                }
            }
            if layout.kind == LocalKind::PriceOnly {
                w[layout.r()].copy_from_slice(sw.object_positions());
                if layout.prices {
                    for (d, s) in w[layout.sigma()].iter_mut().zip(sw.anchor_sensitivity()) {
                        *d = -s;
                    }
                }
            }
            (guess, w, 0)
        }
    };
    let mut w = w;
    // Anderson's least squares weighs positions and prices by their typical size.
    let position_ranges = layout.position_ranges();
    let price_ranges = layout.price_ranges();
    let rms = |ranges: &[std::ops::Range<usize>], v: &[f64]| -> f64 {
        let (s, n) = ranges.iter().fold((0.0, 0usize), |(s, n), r| {
            (s + sq(&v[r.clone()]), n + r.len())
        });
        if n == 0 {
            1.0
        } else {
            (s / n as f64).sqrt().max(1e-12)
        }
    };
    let mut scale = vec![1.0; layout.len()];
    {
        let dz: Vec<f64> = w.iter().zip(&z0).map(|(a, b)| a - b).collect();
        let zs = rms(&position_ranges, &dz).max(1e-6);
        let bs = rms(&price_ranges, &w).max(1e-9);
        for r in &position_ranges {
            scale[r.clone()].iter_mut().for_each(|s| *s = 1.0 / zs);
        }
        for r in &price_ranges {
            scale[r.clone()].iter_mut().for_each(|s| *s = 1.0 / bs);
        }
    }

    let mut anderson = Anderson::new(match method {
        Method::Anderson { depth, .. } => depth,
        _ => 10,
    });
    let mut last_residual: Option<f64> = None;
    let mut history = Vec::new();
    let mut torques = guess.clone();
    let mut f_w = vec![0.0; layout.len()];
    let mut status = CoordinationStatus::MaxIterations;
    let mut reason = format!("iteration budget of {} spent", options.max_iterations);
    let mut first_error: Option<f64> = None;
    let mut best = f64::INFINITY;
    let mut best_at = 0usize;
    let mut pending: Option<Vec<Response>> = None;
    let mut first_residual: Option<f64> = None;
    let mut radius = START_RADIUS;
    let mut stop: Option<String> = None;
    // Per iteration, the round trips before its update (the start's included).
    let mut rounds_at: Vec<usize> = Vec::new();

    for iteration in 1..=options.max_iterations {
        let ti = Instant::now();
        if t0.elapsed().as_secs_f64() > options.max_seconds {
            status = CoordinationStatus::MaxTime;
            reason = format!("wall-clock budget of {} s spent", options.max_seconds);
            break;
        }
        let mut inner_rounds = 0;
        let responses = match pending.take() {
            Some(r) => r,
            None => {
                inner_rounds += 1;
                match solve_round(problem, &layout, &mut builder, transport, &w, &mut rounds) {
                    Ok(r) => r,
                    Err(e) => {
                        reason = divergence(e)?;
                        status = CoordinationStatus::Diverged;
                        break;
                    }
                }
            }
        };
        // F(w).
        for a in 0..na {
            f_w[layout.z(a)].copy_from_slice(&responses[a].positions);
            if layout.prices {
                f_w[layout.beta(a)].copy_from_slice(&responses[a].price);
            }
            torques[a * 2 * problem.intervals..(a + 1) * 2 * problem.intervals]
                .copy_from_slice(&responses[a].torques);
        }
        if layout.kind == LocalKind::PriceOnly {
            f_w[layout.r()].copy_from_slice(&responses[na].positions);
            if layout.prices {
                f_w[layout.sigma()].copy_from_slice(&responses[na].price);
            }
        }
        let e: Vec<f64> = f_w.iter().zip(&w).map(|(a, b)| a - b).collect();
        // Figures.
        let (mut ez, mut dz, mut nz) = (0.0, 0.0, 0usize);
        for r in &position_ranges {
            ez += sq(&e[r.clone()]);
            dz += f_w[r.clone()]
                .iter()
                .zip(&z0[r.clone()])
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>();
            nz += r.len();
        }
        let nsse_z = ez / dz.max(nz as f64 * 1e-12);
        let nsse_beta = layout.prices.then(|| {
            let (mut eb, mut bb, mut nb) = (0.0, 0.0, 0usize);
            for r in &price_ranges {
                eb += sq(&e[r.clone()]);
                bb += sq(&f_w[r.clone()]);
                nb += r.len();
            }
            eb / bb.max(nb as f64 * 1e-12)
        });
        let elapsed_seconds = t0.elapsed().as_secs_f64();
        rounds_at.push(rounds);
        // Update.
        let g: Vec<f64> = e.iter().map(|v| omega * v).collect();
        let w_new = match method {
            Method::Anderson { .. } => anderson.next(&w, &g, &scale),
            Method::NewtonKrylov { .. }
            | Method::Newton { .. }
            | Method::Gradient
            | Method::Paper { omega: None } => {
                let before = rounds;
                let stepped = match method {
                    Method::NewtonKrylov { krylov } | Method::Newton { krylov } => {
                        let residual = scaled_norm(&e, &scale);
                        // The error test already met: what is left is the step test, and
                        // the error sits at its rounding floor, where no step can lower it.
                        let floor = (nsse_z <= options.tolerance
                            && nsse_beta.unwrap_or(0.0) <= options.tolerance)
                            .then_some(options.tolerance);
                        // Newton's last step cut the error by less than a fifth: the
                        // Anderson step (whose history holds every iterate, Newton's
                        // included) competes with this iteration's Newton step.
                        let compete = matches!(method, Method::NewtonKrylov { .. })
                            && floor.is_none()
                            && last_residual.is_some_and(|last| residual > ANDERSON_SWITCH * last);
                        let damped: Vec<f64> = e.iter().map(|v| v / na as f64).collect();
                        let candidate = if compete {
                            anderson.next(&w, &damped, &scale)
                        } else {
                            anderson.remember(&w, &damped);
                            Vec::new()
                        };
                        last_residual = Some(residual);
                        let rho = residual / *first_residual.get_or_insert(residual.max(1e-300));
                        // Eisenstat–Walker-like: the relative error itself (measured: the
                        // square root cost ring-4 two more outer iterations at the end).
                        let forcing = rho.clamp(1e-10, 0.1);
                        // The trust radius holds for the Anderson step too.
                        let cap = radius * sq(&w).sqrt().max(1.0);
                        let newton = newton_krylov_step(
                            problem,
                            &layout,
                            &mut builder,
                            transport,
                            &w,
                            &e,
                            &scale,
                            krylov,
                            forcing,
                            floor,
                            &mut radius,
                            &mut rounds,
                        );
                        match newton {
                            Ok(step) if compete => anderson_against_newton(
                                problem,
                                &layout,
                                &mut builder,
                                transport,
                                &w,
                                candidate,
                                cap,
                                step,
                                residual,
                                &scale,
                                &mut rounds,
                            )
                            .map(|step| NewtonKrylovStep {
                                rounds: rounds - before,
                                ..step
                            }),
                            other => other,
                        }
                    }
                    _ => gradient_step(
                        problem,
                        &layout,
                        &mut builder,
                        transport,
                        &w,
                        &e,
                        &scale,
                        &mut rounds,
                    )
                    .map(|step| {
                        step.unwrap_or_else(|| {
                            // Recorded below, then the run ends.
                            stop = Some(format!(
                                "no decrease of the prediction error along -P^T e at iteration {iteration}{}",
                                unconverged(&responses, na)
                            ));
                            NewtonKrylovStep {
                                w: w.clone(),
                                responses: None,
                                error: None,
                                rounds: rounds - before,
                            }
                        })
                    }),
                };
                match stepped {
                    Ok(step) => {
                        inner_rounds += step.rounds;
                        pending = step.responses;
                        step.w
                    }
                    Err(e) => {
                        reason = divergence(e)?;
                        status = CoordinationStatus::Diverged;
                        break;
                    }
                }
            }
            _ => w.iter().zip(&g).map(|(a, b)| a + b).collect(),
        };
        let step = sq(&w_new.iter().zip(&w).map(|(a, b)| a - b).collect::<Vec<_>>()).sqrt()
            / sq(&w).sqrt().max(1.0);
        let cost = match coupled_trajectory(problem, &torques) {
            Ok((cost, _)) => cost,
            Err(e) => {
                reason = divergence(Error::Core(e))?;
                status = CoordinationStatus::Diverged;
                break;
            }
        };
        let local_ok = responses
            .iter()
            .all(|r| r.report.status == SolveStatus::Converged);
        let record = IterationRecord {
            iteration,
            nsse_z,
            nsse_beta,
            step,
            cost: cost.total(),
            inner_rounds,
            local_iterations: responses.iter().map(|r| r.report.iterations).collect(),
            slowest_local_seconds: responses.iter().fold(0.0, |m, r| m.max(r.report.seconds)),
            seconds: ti.elapsed().as_secs_f64(),
            elapsed_seconds,
            // Filled in by `run` from the timed round trips.
            round_seconds: 0.0,
            proximal_weight: builder.stage.weight,
        };
        tracing::info!(
            iteration,
            nsse_z,
            nsse_beta = nsse_beta.unwrap_or(f64::NAN),
            step,
            cost = record.cost,
            seconds = record.seconds,
            proximal_weight = record.proximal_weight,
            "coordination iteration"
        );
        history.push(record);
        let error = nsse_z.max(nsse_beta.unwrap_or(0.0));
        let start_error = *first_error.get_or_insert(error.max(1e-300));
        let diverged = if !error.is_finite() || !step.is_finite() {
            Some(format!(
                "prediction error or step became non-finite at iteration {iteration}"
            ))
        } else if !cost.total().is_finite() {
            Some(format!(
                "the coupled model's cost became non-finite at iteration {iteration}"
            ))
        } else if error > 1e6 * start_error.max(1e-12) {
            Some(format!(
                "prediction error grew to {error:e} (started at {start_error:e})"
            ))
        } else {
            None
        };
        if let Some(why) = diverged {
            status = CoordinationStatus::Diverged;
            reason = why;
            break;
        }
        if let Some(why) = stop.take() {
            status = CoordinationStatus::Stalled;
            reason = why;
            break;
        }
        let proximal = builder.stage.weight > 0.0;
        if !proximal
            && nsse_z <= options.tolerance
            && nsse_beta.unwrap_or(0.0) <= options.tolerance
            && step <= options.tolerance
            && local_ok
        {
            status = CoordinationStatus::Converged;
            reason = format!("NSSE and step at most {:e}", options.tolerance);
            break;
        }
        if proximal && local_ok {
            // The next stage: every arm centres its proximal term at its last solve's
            // torques (this iteration's, or a trial point's of its line search within
            // the step), and the map changes, so nothing measured on this one carries
            // over but the predictions and the trust radius.
            // Once every arm's plain local problem is convex at its answer by more than
            // the stage's weight (without the term, its curvature would still be at
            // least what the term gave it), the term has nothing left to guard: the
            // plain problem follows at once. Measured: requiring only convexity (> 0)
            // sent ring-40 to another minimum; half the weight made it crawl (79
            // iterations).
            let weight = builder.stage.weight;
            let convex = responses[..na]
                .iter()
                .all(|r| r.min_curvature.is_some_and(|c| c > weight));
            let c = options.continuation.unwrap_or_default();
            let next = builder.stage.index; // stage k + 1 has weight(k)
            builder.stage = Stage {
                index: next + 1,
                weight: if next < c.stages && !convex {
                    c.weight(next)
                } else {
                    0.0
                },
            };
            pending = None;
            anderson = Anderson::new(anderson.depth);
            last_residual = None;
            first_residual = None;
            best = f64::INFINITY;
            best_at = iteration;
            w = w_new;
            continue;
        }
        let measure = error.max(step);
        if measure < best {
            best = measure;
            best_at = iteration;
        } else if iteration - best_at >= options.stall_iterations {
            status = CoordinationStatus::Stalled;
            reason = format!(
                "no progress for {} iterations (best {best:e})",
                options.stall_iterations
            );
            break;
        }
        w = w_new;
    }
    let (cost, trajectory) = coupled_trajectory(problem, &torques)?;
    let error_met = history.iter().position(|r| {
        r.proximal_weight == 0.0
            && r.nsse_z <= options.tolerance
            && r.nsse_beta.unwrap_or(0.0) <= options.tolerance
    });
    Ok(CoordinationResult {
        method,
        status,
        reason,
        iterations: history.len(),
        rounds,
        start_rounds,
        torques,
        cost,
        trajectory,
        seconds: t0.elapsed().as_secs_f64(),
        error_met_seconds: error_met.map(|k| history[k].elapsed_seconds),
        error_met_rounds: error_met.and_then(|k| rounds_at.get(k).copied()),
        history,
        round_times: Vec::new(),
    })
}

/// `" (local solves not converged: arm-2, ...)"`, or nothing when all converged.
fn unconverged(responses: &[Response], arms: usize) -> String {
    let names: Vec<String> = responses
        .iter()
        .enumerate()
        .filter(|(_, r)| r.report.status != SolveStatus::Converged)
        .map(|(i, _)| {
            if i < arms {
                Subsystem::Arm(i).to_string()
            } else {
                Subsystem::Object.to_string()
            }
        })
        .collect();
    if names.is_empty() {
        String::new()
    } else {
        format!(" (local solves not converged: {})", names.join(", "))
    }
}

/// A subsystem answered with non-finite numbers (or its local solve diverged): the run
/// has diverged, which is an outcome, not an error; anything else stays an error.
fn divergence(e: Error) -> Result<String> {
    match e {
        Error::NonFinite { .. } | Error::Core(subsystem_node::Error::NonFinite(_)) => {
            Ok(e.to_string())
        }
        Error::Local {
            source: subsystem_node::Error::NonFinite(_),
            ..
        } => Ok(e.to_string()),
        other => Err(other),
    }
}

/// Start exchanges (SPEC §7) give up after this many rounds.
const MAX_START_ROUNDS: usize = 400;

/// The consistent start computed by the subsystems: with every subsystem at its
/// initial torque guess, exchange predictions with the torques held ([`RequestKind::
/// Simulate`]) and feed each round's reports back as the next predictions until they
/// stop changing. The simulation is causal and the price recursion anti-causal, so the
/// iteration settles sample by sample; starting from every subsystem at rest at its
/// initial position with zero prices, it ends at the coupled model's interactions and
/// prices at the guess. Returns `w` and the rounds used.
fn start_by_exchanges(
    problem: &Problem,
    layout: &Layout,
    builder: &mut RequestBuilder,
    transport: &mut dyn Transport,
    z0: &[f64],
    rounds: &mut usize,
) -> Result<(Vec<f64>, usize)> {
    let first_round = *rounds;
    let mut w = z0.to_vec();
    let mut f = vec![0.0; layout.len()];
    for _ in 0..MAX_START_ROUNDS {
        builder.build(problem, layout, &w);
        let requests = builder.requests(layout.arms, RequestKind::Simulate);
        let responses = exchange(transport, layout, &requests, rounds)?;
        response_vector(layout, &responses, &mut f);
        let settled = layout
            .position_ranges()
            .into_iter()
            .chain(layout.price_ranges())
            .all(|r| {
                let size = f[r.clone()].iter().fold(0.0f64, |m, v| m.max(v.abs()));
                f[r.clone()]
                    .iter()
                    .zip(&w[r])
                    .all(|(a, b)| (a - b).abs() <= 1e-14 * size.max(1e-300))
            });
        std::mem::swap(&mut w, &mut f);
        if settled {
            return Ok((w, *rounds - first_round));
        }
    }
    Err(Error::Transport {
        subsystem: "all".into(),
        reason: format!("the start exchanges did not settle in {MAX_START_ROUNDS} rounds"),
    })
}

/// One round trip of `requests` as round `rounds + 1`: exchanges, counts, checks.
fn exchange(
    transport: &mut dyn Transport,
    layout: &Layout,
    requests: &[Request<'_>],
    rounds: &mut usize,
) -> Result<Vec<Response>> {
    let responses = transport.exchange(*rounds as u64 + 1, requests)?;
    *rounds += 1;
    check_responses(&responses, requests, *rounds as u64, layout.seq)?;
    Ok(responses)
}

/// One solve round at `w`: builds every subsystem's predictions, exchanges, checks.
fn solve_round(
    problem: &Problem,
    layout: &Layout,
    builder: &mut RequestBuilder,
    transport: &mut dyn Transport,
    w: &[f64],
    rounds: &mut usize,
) -> Result<Vec<Response>> {
    builder.solved_at.clear();
    builder.build(problem, layout, w);
    let responses = {
        let requests = builder.requests(layout.arms, RequestKind::Solve);
        exchange(transport, layout, &requests, rounds)?
    };
    builder.solved_at.extend_from_slice(w);
    Ok(responses)
}

/// A solve round at the trial predictions `w` and the scaled norm `|S e(w)|` of the
/// error it shows.
fn trial_error(
    problem: &Problem,
    layout: &Layout,
    builder: &mut RequestBuilder,
    transport: &mut dyn Transport,
    w: &[f64],
    scale: &[f64],
    rounds: &mut usize,
) -> Result<(Vec<Response>, f64)> {
    let responses = solve_round(problem, layout, builder, transport, w, rounds)?;
    let mut f = vec![0.0; layout.len()];
    response_vector(layout, &responses, &mut f);
    let e: Vec<f64> = f.iter().zip(w).map(|(a, b)| a - b).collect();
    Ok((responses, scaled_norm(&e, scale)))
}

/// `F(w)` from a solve round's responses.
fn response_vector(layout: &Layout, responses: &[Response], out: &mut [f64]) {
    for a in 0..layout.arms {
        out[layout.z(a)].copy_from_slice(&responses[a].positions);
        if layout.prices {
            out[layout.beta(a)].copy_from_slice(&responses[a].price);
        }
    }
    if layout.kind == LocalKind::PriceOnly {
        out[layout.r()].copy_from_slice(&responses[layout.arms].positions);
        if layout.prices {
            out[layout.sigma()].copy_from_slice(&responses[layout.arms].price);
        }
    }
}

fn scaled_norm(v: &[f64], scale: &[f64]) -> f64 {
    // The same partial sums as `dot`, without allocating the scaled vector.
    let n = v.len().min(scale.len());
    let (v, scale) = (&v[..n], &scale[..n]);
    let mut acc = [0.0f64; 8];
    for (x, s) in v.chunks_exact(8).zip(scale.chunks_exact(8)) {
        for l in 0..8 {
            let y = x[l] * s[l];
            acc[l] += y * y;
        }
    }
    let tail: f64 = v
        .chunks_exact(8)
        .remainder()
        .iter()
        .zip(scale.chunks_exact(8).remainder())
        .map(|(a, s)| (a * s) * (a * s))
        .sum();
    (acc.iter().sum::<f64>() + tail).sqrt()
}

/// What one Newton–Krylov update did.
struct NewtonKrylovStep {
    w: Vec<f64>,
    /// The solve round at the new `w` (from the line search), reused as the next
    /// iteration's round.
    responses: Option<Vec<Response>>,
    /// `|S e|` at the new `w` when the round was made.
    error: Option<f64>,
    rounds: usize,
}

/// `(dF/dw) v` by one tangent round to the arms (object-aware `w` only).
fn jacobian_vector(
    problem: &Problem,
    layout: &Layout,
    builder: &mut RequestBuilder,
    transport: &mut dyn Transport,
    v: &[f64],
    rounds: &mut usize,
) -> Result<Vec<f64>> {
    builder.build(problem, layout, v);
    // Object-aware `w` holds no object prediction: only the arms answer tangents.
    let answering = if layout.kind == LocalKind::ObjectAware {
        layout.arms
    } else {
        layout.arms + 1
    };
    let mut requests = builder.requests(layout.arms, RequestKind::Tangent);
    requests.truncate(answering);
    let responses = exchange(transport, layout, &requests, rounds)?;
    let mut out = vec![0.0; layout.len()];
    response_vector(layout, &responses, &mut out);
    Ok(out)
}

/// Entries per block of [`orthogonalise`]: a block of `w` (8 KiB) stays in the first
/// cache level while the basis streams past it once.
const ORTHOGONALISE_BLOCK: usize = 1024;

/// Classical Gram–Schmidt of `w` against the orthonormal `basis` (adding the
/// coefficients to `col`), blocked so that each pass reads the basis once, repeated
/// once only if the pass cut `|w|` below `1/sqrt(2)` of what it was (the
/// Daniel–Gragg–Kaufman–Stewart test: "twice is enough"). It replaced modified
/// Gram–Schmidt done twice. Measured at ring-64 (205,056 numbers per vector), where the
/// Krylov basis does not fit in the caches and orthogonalisation is bound by memory
/// reads: alone on 20 vectors 11.0 -> 4.0 ms (one pass) or 7.0 ms (two); within runs,
/// where GMRES near convergence often needs the second pass, 1.0 -> 0.8-0.9 s of a 3.6-
/// 4.6 s coordination. The second pass's coefficients are summed during the first
/// pass's subtraction, block by block, from the basis blocks just read (bit for bit the
/// sums of a separate pass): three reads of the basis where two passes are needed, not
/// four (ring-64 in-process, three alternating runs each, the coordinator's own time
/// 2.18 -> 1.81 s at the median, the same torques to the bit; splitting the vector
/// between two threads gave nothing: the reads are bound by the memory's bandwidth,
/// not by one core).
fn orthogonalise(w: &mut [f64], basis: &[Vec<f64>], col: &mut [f64]) {
    let k = basis.len();
    let before = sq(w).sqrt();
    // First pass: the coefficients, one read of the basis.
    let mut h = vec![0.0; k];
    for (start, chunk) in (0..w.len())
        .step_by(ORTHOGONALISE_BLOCK)
        .zip(w.chunks(ORTHOGONALISE_BLOCK))
    {
        for (hi, v) in h.iter_mut().zip(basis) {
            *hi += dot(chunk, &v[start..start + chunk.len()]);
        }
    }
    // The subtraction, and with it the second pass's coefficients: a block of `w` is
    // final once its own subtraction is done, and the basis blocks it read are still
    // in the cache, so the second pass costs no read of the basis from memory unless
    // its subtraction is needed (the same sums in the same order as a separate pass).
    let mut h2 = vec![0.0; k];
    for (start, chunk) in (0..w.len())
        .step_by(ORTHOGONALISE_BLOCK)
        .zip(w.chunks_mut(ORTHOGONALISE_BLOCK))
    {
        subtract_block(chunk, start, basis, &h);
        for (hi, v) in h2.iter_mut().zip(basis) {
            *hi += dot(chunk, &v[start..start + chunk.len()]);
        }
    }
    for (c, hi) in col.iter_mut().zip(&h) {
        *c += hi;
    }
    let after = sq(w).sqrt();
    if after > std::f64::consts::FRAC_1_SQRT_2 * before {
        return;
    }
    // Second pass.
    for (start, chunk) in (0..w.len())
        .step_by(ORTHOGONALISE_BLOCK)
        .zip(w.chunks_mut(ORTHOGONALISE_BLOCK))
    {
        subtract_block(chunk, start, basis, &h2);
    }
    for (c, hi) in col.iter_mut().zip(&h2) {
        *c += hi;
    }
}

/// `chunk -= sum_i h_i basis_i[start ..]`, the block of `w` that starts at `start`.
fn subtract_block(chunk: &mut [f64], start: usize, basis: &[Vec<f64>], h: &[f64]) {
    let len = chunk.len();
    for (hi, v) in h.iter().zip(basis) {
        for (x, y) in chunk.iter_mut().zip(&v[start..start + len]) {
            *x -= hi * y;
        }
    }
}

/// GMRES (no restart) for `A x = b` from `x = 0`, until `|b - A x| <= tol |b|` or
/// `max_iter` Krylov vectors. Returns `x`, the iterations used and the relative
/// residual `|b - A x| / |b|` reached.
fn gmres(
    matvec: &mut dyn FnMut(&[f64]) -> Result<Vec<f64>>,
    b: &[f64],
    tol: f64,
    max_iter: usize,
) -> Result<(Vec<f64>, usize, f64)> {
    let n = b.len();
    let beta = sq(b).sqrt();
    if beta == 0.0 || !beta.is_finite() {
        return Ok((vec![0.0; n], 0, 0.0));
    }
    let mut v: Vec<Vec<f64>> = vec![b.iter().map(|x| x / beta).collect()];
    let mut h: Vec<Vec<f64>> = Vec::new(); // columns, length j + 2
    let mut cs: Vec<f64> = Vec::new();
    let mut sn: Vec<f64> = Vec::new();
    let mut g = vec![beta];
    let mut k = 0;
    while k < max_iter {
        let mut w = matvec(&v[k])?;
        let mut col = vec![0.0; k + 2];
        orthogonalise(&mut w, &v, &mut col);
        let norm = sq(&w).sqrt();
        col[k + 1] = norm;
        for i in 0..k {
            let t = cs[i] * col[i] + sn[i] * col[i + 1];
            col[i + 1] = -sn[i] * col[i] + cs[i] * col[i + 1];
            col[i] = t;
        }
        let r = (col[k] * col[k] + col[k + 1] * col[k + 1]).sqrt();
        let (c, s) = if r == 0.0 {
            (1.0, 0.0)
        } else {
            (col[k] / r, col[k + 1] / r)
        };
        cs.push(c);
        sn.push(s);
        col[k] = r;
        col[k + 1] = 0.0;
        g.push(-s * g[k]);
        g[k] *= c;
        h.push(col);
        k += 1;
        if g[k].abs() <= tol * beta || norm <= 1e-300 || !norm.is_finite() {
            break;
        }
        v.push(w.iter().map(|x| x / norm).collect());
    }
    // Back substitution.
    let mut y = vec![0.0; k];
    for i in (0..k).rev() {
        let mut s = g[i];
        for j in i + 1..k {
            s -= h[j][i] * y[j];
        }
        y[i] = if h[i][i] != 0.0 { s / h[i][i] } else { 0.0 };
    }
    let mut x = vec![0.0; n];
    for (j, yj) in y.iter().enumerate() {
        for (xi, vi) in x.iter_mut().zip(&v[j]) {
            *xi += yj * vi;
        }
    }
    Ok((x, k, g[k].abs() / beta))
}

/// In an iteration whose error is more than this fraction of the previous one,
/// Newton–Krylov's Anderson step competes with its Newton step (measured with an
/// Anderson step taken outright: 0.5 and 0.8 both converge on dual-arm and ring-4/8/16,
/// 0.8 in fewer iterations; 0.9 lets ring-8 crawl for 50 iterations).
const ANDERSON_SWITCH: f64 = 0.8;

/// Where the two compete, Newton's step is taken only if its error is below this
/// fraction of the Anderson step's (measured at the first competition: Newton's error
/// 0.54 of Anderson's on ring-4, where Newton is the better step, and 0.98 on ring-8,
/// where taking it costs 4 more outer iterations).
const NEWTON_MARGIN: f64 = 0.75;

/// Starting trust radius of Newton–Krylov on the relative step `|d| / max(|w|, 1)`.
const START_RADIUS: f64 = 0.1;
const MIN_RADIUS: f64 = 1e-3;
const MAX_RADIUS: f64 = 1.0;
/// Growth of the radius after a full, capped step that paid off (measured over dual-arm
/// and ring-2..64: 4 saves 1-3 outer iterations against 2 and stays in the guess's
/// basin; 6 and a later Anderson switch send ring-2 to another KKT point, J +28%).
const GROWTH: f64 = 4.0;
/// Growth of the radius after a full, capped step that cut the error by less than a
/// tenth but by at least half what the linear model promised (measured: outer
/// iterations ring-10 13 -> 9, ring-3 15 -> 14, ring-40 15 -> 9, no other scenario's
/// changed; growing by [`GROWTH`] here sent `dual-arm-paper` wandering, stalled at
/// NSSE 0.5 instead of at a consistent point).
const MODEL_GROWTH: f64 = 2.0;

/// One globalised Newton–Krylov update: GMRES on the scaled system
/// `S (dF/dw - I) S^-1 d~ = -S e` to relative accuracy `forcing`, then backtracking on
/// `|S e|` (each trial is a solve round).
#[allow(clippy::too_many_arguments)]
fn newton_krylov_step(
    problem: &Problem,
    layout: &Layout,
    builder: &mut RequestBuilder,
    transport: &mut dyn Transport,
    w: &[f64],
    e: &[f64],
    scale: &[f64],
    krylov: usize,
    forcing: f64,
    floor: Option<f64>,
    radius: &mut f64,
    rounds: &mut usize,
) -> Result<NewtonKrylovStep> {
    builder.check_solved_at(w)?;
    let max_step = *radius;
    let start_rounds = *rounds;
    let b: Vec<f64> = e.iter().zip(scale).map(|(v, s)| -v * s).collect();
    let mut matvec = |vs: &[f64]| -> Result<Vec<f64>> {
        let v: Vec<f64> = vs.iter().zip(scale).map(|(x, s)| x / s).collect();
        let jv = jacobian_vector(problem, layout, builder, transport, &v, rounds)?;
        Ok(jv
            .iter()
            .zip(&v)
            .zip(scale)
            .map(|((a, b), s)| (a - b) * s)
            .collect())
    };
    let (ds, iterations, linear_residual) = gmres(&mut matvec, &b, forcing, krylov)?;
    let mut d: Vec<f64> = ds.iter().zip(scale).map(|(x, s)| x / s).collect();
    // Stay near the current predictions: the map is strongly nonlinear far out, and
    // other fixed points (other KKT points of the nonconvex problem) lie there.
    let cap = max_step * sq(w).sqrt().max(1.0);
    let d_norm = sq(&d).sqrt();
    let capped = d_norm > cap;
    if capped {
        d.iter_mut().for_each(|v| *v *= cap / d_norm);
    }
    let e_norm = scaled_norm(e, scale);
    // The decrease of |S e| that the linear model promises for the step taken: a
    // fraction `cap / |d|` of the GMRES step, whose own residual is `linear_residual`.
    let fraction = if capped { cap / d_norm } else { 1.0 };
    let promised = fraction * (1.0 - linear_residual).max(0.0) * e_norm;
    if let Some(tolerance) = floor {
        // At the error's rounding floor the Newton step is taken as it is: a step within
        // the tolerance ends the run (the loop's test) without another round, a larger
        // one is evaluated once, whatever that round's error (a line search there would
        // only halve the step against rounding noise).
        let trial: Vec<f64> = w.iter().zip(&d).map(|(a, b)| a + b).collect();
        if (sq(&d).sqrt() / sq(w).sqrt().max(1.0)) <= tolerance {
            return Ok(NewtonKrylovStep {
                w: trial,
                responses: None,
                error: None,
                rounds: *rounds - start_rounds,
            });
        }
        let (responses, n_trial) =
            trial_error(problem, layout, builder, transport, &trial, scale, rounds)?;
        if n_trial.is_finite() {
            return Ok(NewtonKrylovStep {
                w: trial,
                responses: Some(responses),
                error: Some(n_trial),
                rounds: *rounds - start_rounds,
            });
        }
    }
    let mut t = 1.0;
    for _ in 0..8 {
        let trial: Vec<f64> = w.iter().zip(&d).map(|(a, b)| a + t * b).collect();
        let (responses, n_trial) =
            trial_error(problem, layout, builder, transport, &trial, scale, rounds)?;
        tracing::debug!(
            t,
            e_norm,
            n_trial,
            iterations,
            forcing,
            "newton-krylov line search"
        );
        if n_trial.is_finite() && (n_trial <= (1.0 - 1e-4 * t) * e_norm || e_norm <= 1e-300) {
            // The trust radius on the relative step grows after full, capped steps that
            // paid off (cut the error by a tenth, or by half what the linear model
            // promised: a step held to a tenth of Newton's can promise only a tenth)
            // and halves after backtracking.
            if t == 1.0 && capped && n_trial <= 0.9 * e_norm {
                *radius = (*radius * GROWTH).min(MAX_RADIUS);
            } else if t == 1.0 && capped && e_norm - n_trial >= 0.5 * promised {
                *radius = (*radius * MODEL_GROWTH).min(MAX_RADIUS);
            } else if t < 1.0 {
                *radius = (*radius * 0.5).max(MIN_RADIUS);
            }
            return Ok(NewtonKrylovStep {
                w: trial,
                responses: Some(responses),
                error: Some(n_trial),
                rounds: *rounds - start_rounds,
            });
        }
        t *= 0.5;
    }
    *radius = (*radius * 0.25).max(MIN_RADIUS);
    // No decrease along the Newton direction: take the damped fixed-point step instead.
    let n = layout.arms as f64;
    Ok(NewtonKrylovStep {
        w: w.iter().zip(e).map(|(a, b)| a + b / n).collect(),
        responses: None,
        error: None,
        rounds: *rounds - start_rounds,
    })
}

/// The Anderson step `candidate` (held to the trust radius `cap` around `w`) against
/// Newton's `newton`: one solve round at the candidate, and Newton's step is kept only if
/// its error is below [`NEWTON_MARGIN`] of Anderson's. A Newton step whose line search
/// found no decrease (the damped fixed-point step, not evaluated) counts as the current
/// error `residual` over the margin: it loses only to an Anderson step that lowers it.
#[allow(clippy::too_many_arguments)]
fn anderson_against_newton(
    problem: &Problem,
    layout: &Layout,
    builder: &mut RequestBuilder,
    transport: &mut dyn Transport,
    w: &[f64],
    mut candidate: Vec<f64>,
    cap: f64,
    newton: NewtonKrylovStep,
    residual: f64,
    scale: &[f64],
    rounds: &mut usize,
) -> Result<NewtonKrylovStep> {
    let d = sq(&candidate
        .iter()
        .zip(w)
        .map(|(a, b)| a - b)
        .collect::<Vec<_>>())
    .sqrt();
    if d > cap {
        for (n, o) in candidate.iter_mut().zip(w) {
            *n = o + (*n - o) * cap / d;
        }
    }
    let (responses, n_anderson) = trial_error(
        problem, layout, builder, transport, &candidate, scale, rounds,
    )?;
    let n_newton = newton.error.unwrap_or(residual / NEWTON_MARGIN);
    tracing::debug!(
        n_anderson,
        n_newton,
        "the Anderson step competes with Newton's"
    );
    Ok(if n_anderson * NEWTON_MARGIN < n_newton {
        NewtonKrylovStep {
            w: candidate,
            responses: Some(responses),
            error: Some(n_anderson),
            rounds: 0,
        }
    } else if newton.responses.is_some() {
        // The subsystems last solved at the candidate, and tangents linearise at a
        // subsystem's last solution: solve at Newton's point again, or the next
        // iteration's Krylov solve differentiates the map at the losing candidate (on
        // ring-3 that gave directions along which the error grew from the first
        // halving to the eighth).
        let (responses, error) = trial_error(
            problem, layout, builder, transport, &newton.w, scale, rounds,
        )?;
        NewtonKrylovStep {
            responses: Some(responses),
            error: Some(error),
            ..newton
        }
    } else {
        newton
    })
}

/// `(dF/dw)^T v` by one adjoint round to every subsystem (price-only `w` only): each
/// receives the weights `v` puts on what it reports and answers the weights on its two
/// predicted sequences; the transpose of [`RequestBuilder::build`] maps those back onto
/// `w`.
fn vector_jacobian(
    problem: &Problem,
    layout: &Layout,
    transport: &mut dyn Transport,
    v: &[f64],
    stage: Stage,
    rounds: &mut usize,
) -> Result<Vec<f64>> {
    if layout.kind != LocalKind::PriceOnly {
        return Err(Error::Setting {
            field: "method".into(),
            reason: "P^T e needs price-only local problems".into(),
        });
    }
    let na = layout.arms;
    let zeros = vec![0.0; layout.seq];
    let price = |r: std::ops::Range<usize>| -> &[f64] {
        if layout.prices {
            &v[r]
        } else {
            &zeros
        }
    };
    let mut requests: Vec<Request<'_>> = (0..na)
        .map(|a| Request {
            subsystem: Subsystem::Arm(a),
            kind: RequestKind::Adjoint,
            first: &v[layout.z(a)],
            second: price(layout.beta(a)),
            stage,
        })
        .collect();
    requests.push(Request {
        subsystem: Subsystem::Object,
        kind: RequestKind::Adjoint,
        first: &v[layout.r()],
        second: price(layout.sigma()),
        stage,
    });
    let responses = exchange(transport, layout, &requests, rounds)?;
    // Arm a's first input is r^, its second K_a sigma^; the object's first is
    // sum_a K_a z^_oa, its second sum_a beta^_a.
    let mut out = vec![0.0; layout.len()];
    let transposed = |k: &[[f64; 2]; 2]| [[k[0][0], k[1][0]], [k[0][1], k[1][1]]];
    for a in 0..na {
        let kt = transposed(&problem.arms[a].stiffness);
        for (o, x) in out[layout.r()].iter_mut().zip(&responses[a].positions) {
            *o += x;
        }
        if layout.prices {
            add_k_times(&kt, &responses[a].price, &mut out[layout.sigma()], 1.0);
        }
        let object = &responses[na];
        add_k_times(&kt, &object.positions, &mut out[layout.z(a)], 1.0);
        if layout.prices {
            for (o, x) in out[layout.beta(a)].iter_mut().zip(&object.price) {
                *o += x;
            }
        }
    }
    Ok(out)
}

/// One update of the `gradient` method: `g = P^T S^2 e` (one adjoint round), `P g` (one
/// tangent round), `w - eta g` with `eta = (S e . S P g) / |S P g|^2` (the exact line
/// search on the linearised error), halved until `|S e|` decreases (each trial a solve
/// round, the accepted one reused as the next iteration's round). `None` when no trial
/// decreased the error.
#[allow(clippy::too_many_arguments)]
fn gradient_step(
    problem: &Problem,
    layout: &Layout,
    builder: &mut RequestBuilder,
    transport: &mut dyn Transport,
    w: &[f64],
    e: &[f64],
    scale: &[f64],
    rounds: &mut usize,
) -> Result<Option<NewtonKrylovStep>> {
    builder.check_solved_at(w)?;
    let start_rounds = *rounds;
    let s2e: Vec<f64> = e.iter().zip(scale).map(|(v, s)| v * s * s).collect();
    let ft = vector_jacobian(problem, layout, transport, &s2e, builder.stage, rounds)?;
    let g: Vec<f64> = ft.iter().zip(&s2e).map(|(a, b)| a - b).collect();
    let jg = jacobian_vector(problem, layout, builder, transport, &g, rounds)?;
    let pg: Vec<f64> = jg.iter().zip(&g).map(|(a, b)| a - b).collect();
    let spg2 = scaled_norm(&pg, scale).powi(2);
    let e_norm = scaled_norm(e, scale);
    let se_spg: f64 = e
        .iter()
        .zip(&pg)
        .zip(scale)
        .map(|((a, b), s)| a * b * s * s)
        .sum();
    let eta = if spg2 > 0.0 { se_spg / spg2 } else { 0.0 };
    tracing::debug!(
        eta,
        e_norm,
        "gradient step: exact line search on the linearised error"
    );
    let mut t = 1.0;
    for _ in 0..8 {
        let trial: Vec<f64> = w.iter().zip(&g).map(|(a, b)| a - t * eta * b).collect();
        let (responses, n_trial) =
            trial_error(problem, layout, builder, transport, &trial, scale, rounds)?;
        if n_trial.is_finite() && n_trial < e_norm {
            return Ok(Some(NewtonKrylovStep {
                w: trial,
                responses: Some(responses),
                error: Some(n_trial),
                rounds: *rounds - start_rounds,
            }));
        }
        t *= 0.5;
    }
    Ok(None)
}

fn check_responses(
    responses: &[Response],
    requests: &[Request<'_>],
    round: u64,
    seq: usize,
) -> Result<()> {
    if responses.len() != requests.len() {
        return Err(Error::Transport {
            subsystem: "all".into(),
            reason: format!(
                "expected {} responses, got {}",
                requests.len(),
                responses.len()
            ),
        });
    }
    for (r, q) in responses.iter().zip(requests) {
        let who = q.subsystem.to_string();
        if r.positions.len() != seq || r.price.len() != seq {
            return Err(Error::Transport {
                subsystem: who,
                reason: "response with wrong sequence lengths".into(),
            });
        }
        for (what, v) in [
            ("positions", &r.positions),
            ("prices", &r.price),
            ("torques", &r.torques),
        ] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(Error::NonFinite {
                    subsystem: who,
                    round,
                    what: what.into(),
                });
            }
        }
        if r.report.status == SolveStatus::Diverged {
            return Err(Error::NonFinite {
                subsystem: who,
                round,
                what: "local solve".into(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random vector in [-0.5, 0.5).
    fn noise(n: usize, seed: u64) -> Vec<f64> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect()
    }

    #[test]
    fn dot_matches_the_plain_sum() {
        for n in [0, 1, 7, 8, 9, 1023, 5000] {
            let (a, b) = (noise(n, 1), noise(n, 2));
            let plain: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!(
                (dot(&a, &b) - plain).abs() <= 1e-12 * (1.0 + plain.abs()),
                "n = {n}"
            );
            // The scaled norm sums exactly as `dot` of the scaled vector with itself.
            let scaled: Vec<f64> = a.iter().zip(&b).map(|(x, s)| x * s).collect();
            assert_eq!(scaled_norm(&a, &b), sq(&scaled).sqrt(), "n = {n}");
        }
    }

    #[test]
    fn orthogonalise_leaves_w_orthogonal_and_returns_its_coefficients() {
        // An orthonormal basis of 12 vectors, longer than a block, by Gram–Schmidt.
        let n = 3 * ORTHOGONALISE_BLOCK + 17;
        let mut basis: Vec<Vec<f64>> = Vec::new();
        for k in 0..12 {
            let mut v = noise(n, 10 + k);
            let mut c = vec![0.0; basis.len()];
            orthogonalise(&mut v, &basis, &mut c);
            let norm = sq(&v).sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
            basis.push(v);
        }
        for (i, a) in basis.iter().enumerate() {
            for (j, b) in basis.iter().enumerate() {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((dot(a, b) - want).abs() <= 1e-13, "basis {i}.{j}");
            }
        }
        // A general vector, and one almost in the span (the second pass's case).
        let r = noise(n, 99);
        let near: Vec<f64> = basis[0]
            .iter()
            .zip(&basis[5])
            .zip(&r)
            .map(|((a, b), c)| a - 2.0 * b + 1e-9 * c)
            .collect();
        for w0 in [noise(n, 42), near] {
            let mut w = w0.clone();
            let mut col = vec![0.0; basis.len() + 1];
            orthogonalise(&mut w, &basis, &mut col);
            let (scale, left) = (sq(&w0).sqrt(), sq(&w).sqrt());
            for (i, v) in basis.iter().enumerate() {
                // Orthogonal relative to what is left (1e-9 of w0 in the second case:
                // one pass leaves ~1e-8 there, the second pass rounding).
                let c = dot(&w, v) / left;
                assert!(c.abs() <= 1e-12, "w . v{i} / |w| = {c:e}");
                assert!(
                    (col[i] - dot(&w0, v)).abs() <= 1e-13 * scale,
                    "coefficient {i}"
                );
            }
            assert_eq!(col[basis.len()], 0.0);
            // w0 = V col + w.
            for (k, x) in w0.iter().enumerate() {
                let back = w[k] + basis.iter().zip(&col).map(|(v, c)| c * v[k]).sum::<f64>();
                assert!((back - x).abs() <= 1e-13 * scale);
            }
        }
    }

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
    use crate::transport::InProcess;
    use subsystem_node::local::default_options;
    use subsystem_node::scenario::builtin;

    /// The assembled `(dF/dw)^T` (adjoint round + transposed request map) against the
    /// assembled `dF/dw` (tangent round + request map): `<J^T v, d> = <v, J d>` for the
    /// price-only layout, with and without prices.
    #[test]
    fn assembled_transpose_passes_the_dot_product_test() {
        for (name, prices) in [("dual-arm", true), ("ring-4", true), ("dual-arm", false)] {
            let problem = Problem::new(&builtin(name).unwrap());
            let layout = Layout {
                arms: problem.arm_count(),
                seq: 2 * problem.samples(),
                kind: LocalKind::PriceOnly,
                prices,
            };
            let mut transport = InProcess::new(
                &problem,
                LocalKind::PriceOnly,
                default_options(LocalKind::PriceOnly),
            )
            .unwrap();
            let mut builder = RequestBuilder::new(&layout);
            let mut rounds = 0;
            // Predictions of the coupled model at the guess (prices too when used).
            let mut coupled = Ocp::new(&problem, Cluster::coupled(&problem));
            coupled.gradient(&initial_guess(&problem));
            let mut w = vec![0.0; layout.len()];
            let sw = coupled.sweep();
            for a in 0..layout.arms {
                w[layout.z(a)].copy_from_slice(sw.arm_positions(a));
                if prices {
                    for (d, s) in w[layout.beta(a)].iter_mut().zip(sw.input_sensitivity(a)) {
                        *d = -s;
                    }
                }
            }
            w[layout.r()].copy_from_slice(sw.object_positions());
            if prices {
                for (d, s) in w[layout.sigma()].iter_mut().zip(sw.anchor_sensitivity()) {
                    *d = -s;
                }
            }
            solve_round(
                &problem,
                &layout,
                &mut builder,
                &mut transport,
                &w,
                &mut rounds,
            )
            .unwrap();
            let mut seed = 0x9e3779b97f4a7c15u64;
            let mut random = |ranges: &[std::ops::Range<usize>]| {
                let mut v = vec![0.0; layout.len()];
                for r in ranges {
                    for x in &mut v[r.clone()] {
                        seed ^= seed << 13;
                        seed ^= seed >> 7;
                        seed ^= seed << 17;
                        *x = (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                    }
                }
                v
            };
            let mut ranges = layout.position_ranges();
            ranges.extend(layout.price_ranges());
            let (v, d) = (random(&ranges), random(&ranges));
            let jtv = vector_jacobian(
                &problem,
                &layout,
                &mut transport,
                &v,
                builder.stage,
                &mut rounds,
            )
            .unwrap();
            let jd = jacobian_vector(
                &problem,
                &layout,
                &mut builder,
                &mut transport,
                &d,
                &mut rounds,
            )
            .unwrap();
            let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
            let (lhs, rhs) = (dot(&jtv, &d), dot(&v, &jd));
            let scale = sq(&jtv).sqrt() * sq(&d).sqrt();
            let err = (lhs - rhs).abs() / scale;
            eprintln!(
                "{name} prices {prices}: <J^T v, d> {lhs:e}, <v, J d> {rhs:e}, relative {err:e}"
            );
            assert!(err <= 1e-10, "{name}: dot-product test failed, {err:e}");
        }
    }
}
