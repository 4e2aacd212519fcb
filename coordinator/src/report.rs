//! `result.json`: what a run computed, in one serde type shared by every binary.
//! Non-finite numbers are written as `null` (serde_json's rule), never as NaN.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use subsystem_node::model::Problem;
use subsystem_node::sweep::CostParts;
use subsystem_node::trajectory::Trajectory;

use crate::centralized::{CentralizedSolution, Conditioning};
use crate::coordination::{CoordinationResult, IterationRecord, RoundStats, TimeSplit};
use crate::transport::RequestKind;

/// Above this torque difference (N m) from the centralised solution a result also
/// carries [`RunResult::verification`].
pub const VERIFY_ABOVE: f64 = 1e-6;

/// Exit status of a run that ran to its end without converging (0 = converged, 1 = could
/// not run, 2 = bad command line, as clap reports it).
pub const EXIT_NOT_CONVERGED: u8 = 3;

/// `J` split as docs/model.md "Decomposition and prices".
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CostSplit {
    /// `sum_i J_i`.
    pub arms: f64,
    /// `J_o`.
    pub object: f64,
}

impl From<CostParts<f64>> for CostSplit {
    fn from(c: CostParts<f64>) -> Self {
        Self {
            arms: c.arms,
            object: c.object,
        }
    }
}

/// One process of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessInfo {
    /// `coordinator`, `arm-1`, ..., `object`.
    pub name: String,
    /// OS process id.
    pub pid: u32,
    /// Peak resident memory (kB, `VmHWM`) when the coordination ended, where it could be
    /// read (Linux).
    #[serde(default)]
    pub peak_rss_kb: Option<u64>,
    /// How long a node took from `Setup` to `Ready` (s): parsing the scenario, building
    /// and warming up its local problem. Outside the coordination's time.
    #[serde(default)]
    pub setup_seconds: Option<f64>,
}

impl ProcessInfo {
    /// This process, named `name`, with its peak resident memory so far (for runs in
    /// one process: `launch centralized`, `launch run --transport in-process`).
    pub fn this_process(name: &str) -> Self {
        Self {
            name: name.into(),
            pid: std::process::id(),
            peak_rss_kb: peak_rss_kb(None),
            setup_seconds: None,
        }
    }
}

/// Peak resident memory (`VmHWM`, kB) of process `pid` (`None` for this process), read
/// from `/proc`; `None` where that is not available.
pub fn peak_rss_kb(pid: Option<u32>) -> Option<u64> {
    let path = match pid {
        Some(p) => format!("/proc/{p}/status"),
        None => "/proc/self/status".to_string(),
    };
    let text = std::fs::read_to_string(path).ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// The centralised solve as reported beside a hierarchical run, or alone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CentralizedSummary {
    /// `converged`, `max_iterations`, `stalled`, ...
    pub status: String,
    /// Newton iterations.
    pub iterations: usize,
    /// `J`.
    pub cost: f64,
    /// Gradient norm at the solution.
    pub gradient_norm: f64,
    /// Last relative Newton step.
    pub newton_step: f64,
    /// Hessian eigenvalue range at the solution.
    pub conditioning: Option<Conditioning>,
    /// Whether the Hessian at the solution is positive definite (checked at every size:
    /// eigenvalues up to 1280 decisions, a Cholesky factorisation above).
    #[serde(default)]
    pub positive_definite: Option<bool>,
    /// Wall time (s).
    pub seconds: f64,
}

impl From<&CentralizedSolution> for CentralizedSummary {
    fn from(s: &CentralizedSolution) -> Self {
        Self {
            status: centralized_status(s),
            iterations: s.report.iterations,
            cost: s.cost.total(),
            gradient_norm: s.report.gradient_norm,
            newton_step: s.report.last_step,
            conditioning: s.conditioning,
            positive_definite: s.positive_definite,
            seconds: s.seconds,
        }
    }
}

/// The status of a centralised solve: the solver's, except that a solve that met its
/// stopping test where the Hessian is not positive definite (a saddle or a degenerate
/// point, which the paper's gradient method and truncated Newton from a symmetric start can
/// stop at) is [`NOT_POSITIVE_DEFINITE`], not `converged`.
pub fn centralized_status(s: &CentralizedSolution) -> String {
    let status = status_name(&s.report.status);
    if status == "converged" && s.positive_definite != Some(true) {
        NOT_POSITIVE_DEFINITE.into()
    } else {
        status
    }
}

/// The status of a centralised solve that stopped where the Hessian is not positive
/// definite (see [`centralized_status`]); such a run exits [`EXIT_NOT_CONVERGED`].
pub const NOT_POSITIVE_DEFINITE: &str = "not_positive_definite";

fn status_name<T: Serialize>(s: &T) -> String {
    serde_json::to_value(s)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// The content of `result.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// Scenario name.
    pub scenario: String,
    /// `centralized`, `anderson`, `relaxation`, `paper`, ...
    pub method: String,
    /// Whether the run met its stopping test.
    pub converged: bool,
    /// How it ended (`converged`, `max_iterations`, `diverged`, `stalled`, `max_time`).
    pub status: String,
    /// Why, in a sentence.
    pub reason: String,
    /// Outer iterations (Newton iterations for the centralised solve).
    pub iterations: usize,
    /// `J` of the result's torques on the coupled model.
    pub cost: f64,
    /// Its split.
    pub cost_split: CostSplit,
    /// `J` of the in-process centralised solve, beside a hierarchical run.
    pub centralized_cost: Option<f64>,
    /// `(cost - centralized_cost) / centralized_cost`.
    pub relative_gap: Option<f64>,
    /// Largest feed-forward torque difference from the centralised solution (N m).
    pub max_torque_difference: Option<f64>,
    /// Per arm, per interval, `[tau1, tau2]` feed-forward.
    pub torques: Vec<Vec<[f64; 2]>>,
    /// The centralised solution's feed-forward torques in the same layout, beside a
    /// hierarchical run (empty for the centralised solve alone, whose `torques` they
    /// are): what the figures draw dashed.
    #[serde(default)]
    pub centralized_torques: Vec<Vec<[f64; 2]>>,
    /// Where the hierarchical torques differ from the centralised solution by more than
    /// [`VERIFY_ABOVE`]: the centralised solve started at the hierarchical torques (does
    /// it stay, i.e. is the hierarchical answer another strict local minimum?).
    #[serde(default)]
    pub verification: Option<crate::centralized::Verification>,
    /// Per arm, motor torque at grid points `j = 0 .. Nf-1`.
    pub motor_torques: Vec<Vec<[f64; 2]>>,
    /// Object position at grid points `j = 0 .. Nf`.
    pub object_positions: Vec<[f64; 2]>,
    /// Per arm, `[q1, q2]` at grid points `j = 0 .. Nf`.
    pub arm_angles: Vec<Vec<[f64; 2]>>,
    /// Per outer iteration (empty for the centralised solve).
    pub history: Vec<IterationRecord>,
    /// Exchanges with the subsystems in all.
    pub rounds: usize,
    /// Of those, the exchanges that computed the consistent start (docs/model.md "Coordination").
    pub start_rounds: usize,
    /// Round-trip times: of all rounds (`all`) and per kind (`solve`, `tangent`,
    /// `adjoint`, `simulate`), the kinds a run did not use left out.
    pub round_times: BTreeMap<String, RoundStats>,
    /// The processes of the run (empty in-process).
    pub processes: Vec<ProcessInfo>,
    /// The centralised solve (alone or beside the hierarchical run).
    pub centralized: Option<CentralizedSummary>,
    /// Wall time of the run (s).
    pub wall_seconds: f64,
    /// Wall time of the coordination alone, start exchanges included (s; 0 for the
    /// centralised solve alone).
    pub coordination_seconds: f64,
    /// Of that, the time to the first solve round whose `NSSE_z` and `NSSE_beta` met
    /// the tolerance, before the step test (s; `null` if none did).
    pub error_met_seconds: Option<f64>,
    /// Where the coordination's wall time went: round trips, the slowest subsystem's
    /// computation within them, the coordinator's own work (`null` for the centralised
    /// solve alone).
    pub time_split: Option<TimeSplit>,
    /// The same up to `error_met_seconds` (`null` if the error test was not met).
    pub error_met_split: Option<TimeSplit>,
}

fn per_arm(problem: &Problem, tau: &[f64]) -> Vec<Vec<[f64; 2]>> {
    let two_n = 2 * problem.intervals;
    tau.chunks(two_n)
        .map(|c| c.chunks_exact(2).map(|p| [p[0], p[1]]).collect())
        .collect()
}

impl RunResult {
    fn base(
        problem: &Problem,
        method: &str,
        tau: &[f64],
        cost: CostParts<f64>,
        traj: &Trajectory,
    ) -> Self {
        Self {
            scenario: problem.scenario.name.clone(),
            method: method.into(),
            converged: false,
            status: String::new(),
            reason: String::new(),
            iterations: 0,
            cost: cost.total(),
            cost_split: cost.into(),
            centralized_cost: None,
            relative_gap: None,
            max_torque_difference: None,
            torques: per_arm(problem, tau),
            centralized_torques: Vec::new(),
            verification: None,
            motor_torques: traj.motor_torques.clone(),
            object_positions: traj.object_positions.clone(),
            arm_angles: traj.arm_angles.clone(),
            history: Vec::new(),
            rounds: 0,
            start_rounds: 0,
            round_times: BTreeMap::new(),
            processes: Vec::new(),
            centralized: None,
            wall_seconds: 0.0,
            coordination_seconds: 0.0,
            error_met_seconds: None,
            time_split: None,
            error_met_split: None,
        }
    }

    /// The result of a centralised solve.
    pub fn from_centralized(problem: &Problem, s: &CentralizedSolution) -> Self {
        let mut r = Self::base(problem, "centralized", &s.torques, s.cost, &s.trajectory);
        r.status = centralized_status(s);
        r.converged = r.status == "converged";
        let solver = status_name(&s.report.status);
        let hessian = match (s.conditioning, s.positive_definite) {
            (Some(c), _) => format!(
                "; Hessian eigenvalues {:.3e} .. {:.3e}",
                c.min_eigenvalue, c.max_eigenvalue
            ),
            (None, Some(true)) => "; Hessian positive definite (Cholesky)".into(),
            (None, Some(false)) => "; no Cholesky factorisation of the Hessian".into(),
            (None, None) => String::new(),
        };
        r.reason = format!(
            "Newton {solver}: step {:.1e}, gradient {:.1e}{hessian}",
            s.report.last_step, s.report.gradient_norm
        );
        if r.status == NOT_POSITIVE_DEFINITE {
            r.reason += ": the Hessian is not positive definite there, a saddle or a degenerate point, not a strict local minimum";
        }
        r.iterations = s.report.iterations;
        r.centralized = Some(s.into());
        r.wall_seconds = s.seconds;
        r
    }

    /// The result of a coordination run.
    pub fn from_coordination(problem: &Problem, c: &CoordinationResult) -> Self {
        let mut r = Self::base(problem, c.method.name(), &c.torques, c.cost, &c.trajectory);
        r.status = status_name(&c.status);
        r.converged = r.status == "converged";
        r.reason = c.reason.clone();
        r.iterations = c.iterations;
        r.history = c.history.clone();
        r.rounds = c.rounds;
        r.start_rounds = c.start_rounds;
        let kinds = [
            RequestKind::Solve,
            RequestKind::Tangent,
            RequestKind::Adjoint,
            RequestKind::Simulate,
        ];
        r.round_times = std::iter::once(("all", None))
            .chain(kinds.iter().map(|k| (k.name(), Some(*k))))
            .filter_map(|(name, kind)| {
                RoundStats::of(&c.round_times, kind).map(|s| (name.to_string(), s))
            })
            .collect();
        r.wall_seconds = c.seconds;
        r.coordination_seconds = c.seconds;
        r.error_met_seconds = c.error_met_seconds;
        r.time_split = Some(c.time_split());
        r.error_met_split = c.error_met_split();
        r
    }

    /// Adds the centralised solve beside a hierarchical result.
    pub fn with_centralized(mut self, problem: &Problem, s: &CentralizedSolution) -> Self {
        self.centralized_torques = per_arm(problem, &s.torques);
        self.centralized_cost = Some(s.cost.total());
        self.relative_gap = Some((self.cost - s.cost.total()) / s.cost.total().abs().max(1e-300));
        let mine: Vec<f64> = self.torques.iter().flatten().flatten().copied().collect();
        self.max_torque_difference = Some(
            mine.iter()
                .zip(&s.torques)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs())),
        );
        self.centralized = Some(s.into());
        // The problem is nonconvex: where the two answers differ, say what the
        // centralised solver makes of the hierarchical one.
        if self.max_torque_difference.is_some_and(|d| d > VERIFY_ABOVE)
            && mine.iter().all(|v| v.is_finite())
        {
            self.verification = crate::centralized::verify(problem, &mine).ok();
        }
        self
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}
