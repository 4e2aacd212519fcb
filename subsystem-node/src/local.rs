//! The first level: one local problem per subsystem (docs/model.md "Decomposition and prices"), and
//! the round logic of a subsystem node, free of any transport (so recorded predictions can be
//! replayed).
//!
//! Sequences are flat `[f64]` of `2 * samples` numbers (`samples = 4 Nf + 1` two-vectors,
//! sample `4j + c` = stage point `c` of fine step `j`).
//!
//! | subsystem | kind | receives | reports |
//! |---|---|---|---|
//! | arm `i` | object-aware | `zb_i`, `bs_i` | `p_ei`, `beta_i`, `tau_ff_i` |
//! | arm `i` | price-only | `z^_i` (object position), `beta^_oi` | `p_ei`, `beta_i`, `tau_ff_i` |
//! | object | — | `A = sum_j K_j z^_oj`, `sum_j beta^_j` | `r`, `sigma = -dL_o/dA` |
//!
//! The object's prices for every arm follow from one sequence: `beta_oi[n] = K_i
//! sigma[n]` (the end effectors enter the object only through `A`), so the object sends
//! `sigma` instead of `m - 1` copies of it scaled by each `K_i`.

use serde::{Deserialize, Serialize};

use crate::model::Problem;
use crate::ocp::{Exogenous, Ocp};
use crate::solver::{solve_with, Curvature, SolveReport, SolverOptions};
use crate::sweep::Cluster;

mod step;

/// Which local problem the arms solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LocalKind {
    /// Arm plus an exact copy of the object (docs/model.md "Decomposition and prices", the
    /// default).
    ObjectAware,
    /// The arm alone with a price on its end effector.
    PriceOnly,
}

/// Which subsystem a node is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Subsystem {
    /// Arm `i`, 0-based index into the scenario's arms (displayed 1-based: `arm-1`).
    Arm(usize),
    /// The object.
    Object,
}

impl std::fmt::Display for Subsystem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Arm(i) => write!(f, "arm-{}", i + 1),
            Self::Object => write!(f, "object"),
        }
    }
}

/// What one subsystem reports for one round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Response {
    /// Positions at every sample: `p_ei` for an arm, `r` for the object.
    pub positions: Vec<f64>,
    /// Prices: `beta_i` for an arm, `sigma` for the object.
    pub price: Vec<f64>,
    /// An arm's feed-forward torques (`2N`); empty for the object.
    pub torques: Vec<f64>,
    /// In a proximal stage of the continuation, the smallest eigenvalue of an arm's
    /// local Hessian without the proximal term at its answer (see
    /// [`LocalProblem::enter_stage`]); `None` otherwise.
    #[serde(default)]
    pub min_curvature: Option<f64>,
    /// Local cost without price terms: `J_i` (arm, object-aware: `J_i` only) or `J_o`.
    pub cost: f64,
    /// The local objective including price terms (and the copy's `J_o^(i)`).
    pub objective: f64,
    /// How the local solve ended.
    pub report: SolveReport,
}

/// Adds `sign K v_n` to `out_n` for every two-vector `v_n` of `v`: the spring forces of
/// the displacements `v`, or (with `sign = -1` and the object's anchor sensitivities as
/// `v`) the price a price-only arm sees from the object.
pub fn add_k_times(k: &[[f64; 2]; 2], v: &[f64], out: &mut [f64], sign: f64) {
    for (o, z) in out.chunks_exact_mut(2).zip(v.chunks_exact(2)) {
        o[0] += sign * (k[0][0] * z[0] + k[0][1] * z[1]);
        o[1] += sign * (k[1][0] * z[0] + k[1][1] * z[1]);
    }
}

/// The 2x2 matrix sum of the stiffnesses of every arm but `skip`.
pub fn stiffness_without(problem: &Problem, skip: Option<usize>) -> [[f64; 2]; 2] {
    let mut k = [[0.0; 2]; 2];
    for (a, arm) in problem.arms.iter().enumerate() {
        if Some(a) != skip {
            for r in 0..2 {
                for c in 0..2 {
                    k[r][c] += arm.stiffness[r][c];
                }
            }
        }
    }
    k
}

/// A stage of the proximal continuation (the coordinator's `--continuation`): every arm's
/// local objective carries `weight/2 |tau - centre|^2`, centred at the arm's torques
/// when the stage began. Stage 0 with weight 0 is the plain problem, where every run
/// without continuation stays; a stage ends when the coordinator sends the next index.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Stage {
    /// Increasing over a run.
    pub index: u32,
    /// The proximal weight (0: none).
    pub weight: f64,
}

/// Local state of one subsystem across rounds: its problem, workspace and warm start.
#[derive(Debug, Clone)]
pub struct LocalProblem {
    /// Which subsystem.
    pub subsystem: Subsystem,
    /// Which local problem (arms only).
    pub kind: LocalKind,
    problem: Problem,
    ocp: Ocp,
    tau: Vec<f64>,
    options: SolverOptions,
    kbar: [[f64; 2]; 2],
    /// The last exact local Hessian: the next solve's first model, and the tangents'
    /// Hessian when it was formed at the solution.
    curvature: Curvature,
    /// LU factors of the local Hessian at the last solution (for tangents).
    factors: Option<nalgebra::LU<f64, nalgebra::Dyn, nalgebra::Dyn>>,
    /// The torques `factors` and the recorded output Jacobians were accepted for (see
    /// [`Self::factorise`]).
    factored_at: Vec<f64>,
    /// The continuation stage of the last solve.
    stage: Stage,
    /// The closed-loop step the local problem is at (docs/model.md "Receding horizon"; 0 for an open-loop run).
    step: usize,
}

/// Directional derivative of a subsystem's response map (docs/model.md "Coordination", `dF/dw`), at
/// its last solution: the tangents of what [`LocalProblem::respond`] reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Tangent {
    /// Tangent of the positions.
    pub positions: Vec<f64>,
    /// Tangent of the prices.
    pub price: Vec<f64>,
    /// Tangent of the torques (empty for the object).
    pub torques: Vec<f64>,
}

impl LocalProblem {
    /// The local problem of `subsystem`, warm-started at the scenario's initial guess.
    pub fn new(
        problem: &Problem,
        subsystem: Subsystem,
        kind: LocalKind,
        options: SolverOptions,
    ) -> crate::Result<Self> {
        let (cluster, tau, kbar) = match subsystem {
            Subsystem::Arm(i) => {
                if i >= problem.arm_count() {
                    return Err(crate::Error::Scenario {
                        field: "arm".into(),
                        reason: format!(
                            "subsystem arm-{} does not exist: the scenario has {} arms",
                            i + 1,
                            problem.arm_count()
                        ),
                    });
                }
                let guess = problem.scenario.initial_guess()[i];
                let tau = (0..problem.intervals).flat_map(|_| guess).collect();
                let object = kind == LocalKind::ObjectAware;
                (
                    Cluster {
                        arms: vec![i],
                        object,
                    },
                    tau,
                    stiffness_without(problem, Some(i)),
                )
            }
            Subsystem::Object => (
                Cluster {
                    arms: vec![],
                    object: true,
                },
                Vec::new(),
                stiffness_without(problem, None),
            ),
        };
        Ok(Self {
            subsystem,
            kind,
            problem: problem.clone(),
            ocp: {
                let mut ocp = Ocp::new(problem, cluster);
                ocp.record_arm_jacobian();
                ocp
            },
            tau,
            options,
            kbar,
            curvature: Curvature::default(),
            factors: None,
            factored_at: Vec::new(),
            stage: Stage::default(),
            step: 0,
        })
    }

    /// Runs every kind of round once on made-up predictions (the object at rest at its
    /// initial position, zero prices: a short solve, a tangent, and the transposed
    /// tangent where the local problem has one) and then
    /// forgets everything it computed, so that the first rounds of a run pay no first-
    /// touch page faults of the dual-number workspaces: a node does this before it
    /// reports ready, as a real-time loop pre-faults its memory before the first cycle.
    /// Afterwards every round answers exactly as it would have without it (tested bit
    /// for bit).
    pub fn warm_up(&mut self) -> crate::Result<()> {
        let samples = self.problem.samples();
        let r0 = self.problem.object.r0;
        let first: Vec<f64> = (0..samples).flat_map(|_| r0).collect();
        let second = vec![0.0; 2 * samples];
        let tau = self.tau.clone();
        let options = self.options;
        self.options.max_iterations = self.options.max_iterations.min(2);
        let warmed = (|| -> crate::Result<()> {
            self.simulate(&first, &second)?;
            self.respond(&first, &second)?;
            self.tangent(&first, &second)?;
            let object_aware_arm =
                self.kind == LocalKind::ObjectAware && matches!(self.subsystem, Subsystem::Arm(_));
            if !object_aware_arm {
                self.adjoint(&first, &second)?;
            }
            Ok(())
        })();
        self.options = options;
        self.tau = tau;
        self.curvature = Curvature::default();
        self.factors = None;
        self.ocp.forget_arm_jacobian();
        warmed
    }

    /// Current torques (the warm start of the next round).
    pub fn torques(&self) -> &[f64] {
        &self.tau
    }

    /// Exact local Hessians formed so far (solves and tangents).
    pub fn hessians_formed(&self) -> usize {
        self.curvature.formed
    }

    /// Replaces the warm start (for example after a restart).
    pub fn set_torques(&mut self, tau: &[f64]) -> crate::Result<()> {
        if tau.len() != self.tau.len() {
            return Err(crate::Error::Dimension {
                what: "torques".into(),
                expected: self.tau.len(),
                got: tau.len(),
            });
        }
        self.tau.copy_from_slice(tau);
        Ok(())
    }

    /// The continuation stage of the last solve.
    pub fn stage(&self) -> Stage {
        self.stage
    }

    /// Enters `stage` before a solve (or a simulation) if it is a new one: the arm's
    /// proximal term is then centred at its current torques, the last solve's answer
    /// (see [`Self::set_proximal`]). The same stage again changes nothing; the same index
    /// with another weight, or an index lower than the current one, is an error.
    pub fn enter_stage(&mut self, stage: Stage) -> crate::Result<()> {
        if stage == self.stage {
            return Ok(());
        }
        if stage.index <= self.stage.index || !(stage.weight.is_finite() && stage.weight >= 0.0) {
            return Err(crate::Error::Stage(format!(
                "{}: stage {} (weight {:e}) after stage {} (weight {:e})",
                self.subsystem, stage.index, stage.weight, self.stage.index, self.stage.weight
            )));
        }
        self.set_proximal((stage.weight > 0.0).then_some(stage.weight))?;
        self.stage = stage;
        Ok(())
    }

    /// In a proximal stage, the smallest eigenvalue of the arm's local Hessian without the
    /// proximal term at the last solve's answer (whether the plain local problem is
    /// convex there: what the continuation guards against); `None` outside a proximal
    /// stage, for the object, and where the solve left no Hessian exact at its answer.
    fn plain_min_curvature(&self) -> Option<f64> {
        let weight = self.ocp.proximal()?.weight;
        if self.curvature.matrix.nrows() == 0 {
            return None;
        }
        // One eigen-decomposition for both the reuse test's conditioning and the answer.
        let e = self.curvature.matrix.clone().symmetric_eigenvalues();
        let mut cond = Some(condition_number(&e));
        (self.serves_at_solution(&self.curvature.at, &mut cond)).then(|| e.min() - weight)
    }

    /// Checks that a derivative round asks about the stage of the last solve.
    pub fn check_stage(&self, stage: Stage) -> crate::Result<()> {
        if stage == self.stage {
            Ok(())
        } else {
            Err(crate::Error::Stage(format!(
                "{}: a derivative at stage {} but the last solve was at stage {}",
                self.subsystem, stage.index, self.stage.index
            )))
        }
    }

    /// Adds the proximal term `weight/2 |tau - tau_now|^2` to an arm's local objective,
    /// centred at its current torques (or removes it: `None`); the object has no
    /// decisions and ignores it. The kept Hessian stays the next solve's first model,
    /// shifted by the change of weight (exact), but is no longer exact at any point.
    pub fn set_proximal(&mut self, weight: Option<f64>) -> crate::Result<()> {
        if self.tau.is_empty() {
            return Ok(());
        }
        let old = self.ocp.proximal().map_or(0.0, |p| p.weight);
        self.ocp
            .set_proximal(weight.map(|weight| crate::ocp::Proximal {
                weight,
                centre: self.tau.clone(),
            }))?;
        let shift = weight.unwrap_or(0.0) - old;
        let m = &mut self.curvature.matrix;
        for i in 0..m.nrows().min(m.ncols()) {
            m[(i, i)] += shift;
        }
        self.curvature.at.clear();
        self.factors = None;
        Ok(())
    }

    /// The solver options.
    pub fn options_mut(&mut self) -> &mut SolverOptions {
        &mut self.options
    }

    /// The workspace after the last round (trajectories of the local model).
    pub fn ocp(&self) -> &Ocp {
        &self.ocp
    }

    /// One round: takes the two predicted sequences of the table above, solves the
    /// local problem warm-started from the last round, and reports.
    pub fn respond(&mut self, first: &[f64], second: &[f64]) -> crate::Result<Response> {
        self.check_sequences("prediction", first, second)?;
        self.set_predictions(first, second);
        let report = solve_with(
            &self.problem,
            &mut self.ocp,
            &mut self.tau,
            &self.options,
            &mut self.curvature,
        );
        let mut response = self.report(report);
        response.min_curvature = self.plain_min_curvature();
        Ok(response)
    }

    /// What [`Self::respond`] reports, with the torques held where they are (no solve):
    /// the simulation and the adjoint sweep of the local model at the current torques
    /// for these predictions. The exchanges of the start (docs/model.md "Coordination") are made of
    /// these: with every subsystem at the initial torque guess, repeating them until the
    /// predictions stop changing gives the interactions and prices of the coupled model
    /// at the guess, computed by the subsystems themselves.
    pub fn simulate(&mut self, first: &[f64], second: &[f64]) -> crate::Result<Response> {
        self.check_sequences("prediction", first, second)?;
        self.set_predictions(first, second);
        let clock = crate::solver::Stopwatch::start();
        let cost = self.ocp.gradient(&self.tau).total();
        let g = self.ocp.sweep().gradient();
        let gradient_norm = g.iter().map(|v| v * v).sum::<f64>().sqrt();
        let status = if cost.is_finite() && gradient_norm.is_finite() {
            crate::solver::SolveStatus::Converged
        } else {
            crate::solver::SolveStatus::Diverged
        };
        let (seconds, cpu_seconds) = clock.read();
        Ok(self.report(SolveReport {
            status,
            iterations: 0,
            cost,
            gradient_norm,
            last_step: 0.0,
            decrement: f64::NAN,
            evaluations: 1,
            seconds,
            cpu_seconds,
        }))
    }

    /// Installs a round's predictions as the local problem's exogenous inputs. Whatever
    /// was exact for the old inputs (the kept Hessian, its output Jacobians, their
    /// factors) stays only as a model.
    fn set_predictions(&mut self, first: &[f64], second: &[f64]) {
        self.curvature.at.clear();
        self.ocp.forget_arm_jacobian();
        self.factors = None;
        let exo = &mut self.ocp.exogenous;
        match (self.subsystem, self.kind) {
            (Subsystem::Object, _) => {
                exo.force.clear();
                exo.force.extend_from_slice(first);
                exo.object_price.clear();
                exo.object_price.extend_from_slice(second);
            }
            (Subsystem::Arm(_), LocalKind::ObjectAware) => {
                let k = self.kbar;
                exo.force.clear();
                exo.force.extend(first.chunks_exact(2).flat_map(|z| {
                    [
                        k[0][0] * z[0] + k[0][1] * z[1],
                        k[1][0] * z[0] + k[1][1] * z[1],
                    ]
                }));
                exo.object_price.clear();
                exo.object_price.extend_from_slice(second);
            }
            (Subsystem::Arm(_), LocalKind::PriceOnly) => {
                exo.position.clear();
                exo.position.extend_from_slice(first);
                exo.arm_price.clear();
                exo.arm_price.extend_from_slice(second);
            }
        }
    }

    /// The response from the workspace's last evaluation (at the current torques).
    fn report(&self, report: SolveReport) -> Response {
        let sweep = self.ocp.sweep();
        let cost = sweep.cost();
        match self.subsystem {
            Subsystem::Object => Response {
                positions: sweep.object_positions().to_vec(),
                price: sweep.anchor_sensitivity().iter().map(|v| -v).collect(),
                torques: Vec::new(),
                min_curvature: None,
                cost: cost.object,
                objective: cost.total(),
                report,
            },
            Subsystem::Arm(_) => Response {
                positions: sweep.arm_positions(0).to_vec(),
                price: sweep.input_sensitivity(0).iter().map(|v| -v).collect(),
                torques: self.tau.clone(),
                min_curvature: None,
                cost: cost.arms,
                objective: cost.total(),
                report,
            },
        }
    }
}

impl LocalProblem {
    /// Checks that both sequences of a request have `2 * samples` finite numbers; the
    /// error names the subsystem and the sequence.
    fn check_sequences(&self, kind: &str, first: &[f64], second: &[f64]) -> crate::Result<()> {
        let seq = 2 * self.problem.samples();
        for (which, s) in [("first", first), ("second", second)] {
            let what = format!("{} {which} {kind} sequence", self.subsystem);
            if s.len() != seq {
                return Err(crate::Error::Dimension {
                    what,
                    expected: seq,
                    got: s.len(),
                });
            }
            if s.iter().any(|v| !v.is_finite()) {
                return Err(crate::Error::NonFinite(what));
            }
        }
        Ok(())
    }

    /// The exogenous tangent of a pair of prediction tangents (see the module table).
    fn exogenous_tangent(&self, first: &[f64], second: &[f64]) -> Exogenous {
        match (self.subsystem, self.kind) {
            (Subsystem::Object, _) => Exogenous {
                force: first.to_vec(),
                object_price: second.to_vec(),
                ..Default::default()
            },
            (Subsystem::Arm(_), LocalKind::ObjectAware) => {
                let k = self.kbar;
                Exogenous {
                    force: first
                        .chunks_exact(2)
                        .flat_map(|z| {
                            [
                                k[0][0] * z[0] + k[0][1] * z[1],
                                k[1][0] * z[0] + k[1][1] * z[1],
                            ]
                        })
                        .collect(),
                    object_price: second.to_vec(),
                    ..Default::default()
                }
            }
            (Subsystem::Arm(_), LocalKind::PriceOnly) => Exogenous {
                position: first.to_vec(),
                arm_price: second.to_vec(),
                ..Default::default()
            },
        }
    }

    /// The directional derivative of this subsystem's response at its last solution
    /// along the prediction tangents `(first, second)`: implicit differentiation of the
    /// local stationarity conditions, `H dtau = -(d grad / d predictions) . d`, with the
    /// exact Hessian (at the solution, or at the point before the solve's last Newton step
    /// where that step was negligible, see [`Self::serves_at_solution`]), then the
    /// tangents of positions and prices, all by dual-number sweeps. Call after
    /// [`Self::respond`].
    pub fn tangent(&mut self, first: &[f64], second: &[f64]) -> crate::Result<Tangent> {
        self.check_sequences("tangent", first, second)?;
        let d_exo = self.exogenous_tangent(first, second);
        let n = self.tau.len();
        let tau = self.tau.clone();
        let is_arm = matches!(self.subsystem, Subsystem::Arm(_));
        let pick =
            |sw: &crate::sweep::Sweep<crate::scalar::Dual<1>>| -> (Vec<f64>, Vec<f64>, Vec<f64>) {
                let g: Vec<f64> = sw.gradient().iter().map(|v| v.d[0]).collect();
                if is_arm {
                    (
                        g,
                        sw.arm_positions(0).iter().map(|v| v.d[0]).collect(),
                        sw.input_sensitivity(0).iter().map(|v| -v.d[0]).collect(),
                    )
                } else {
                    (
                        g,
                        sw.object_positions().iter().map(|v| v.d[0]).collect(),
                        sw.anchor_sensitivity().iter().map(|v| -v.d[0]).collect(),
                    )
                }
            };
        let (gu, mut positions, mut price) =
            pick(self.ocp.directional(&self.problem, &tau, &[], &d_exo));
        let mut torques = Vec::new();
        if n > 0 {
            let rhs = nalgebra::DVector::from_iterator(n, gu.iter().map(|v| -v));
            let dtau = self.solve_hessian(&rhs)?;
            torques = dtau.iter().copied().collect();
            // The Hessian's sweeps recorded the outputs' torque derivatives.
            let j = self.output_jacobian()?;
            let p_tau = &j.positions * &dtau;
            let z_tau = &j.input_sensitivity * &dtau;
            for (a, b) in positions.iter_mut().zip(p_tau.iter()) {
                *a += b;
            }
            for (a, b) in price.iter_mut().zip(z_tau.iter()) {
                *a -= b;
            }
        }
        Ok(Tangent {
            positions,
            price,
            torques,
        })
    }
}

impl LocalProblem {
    /// `H^{-1} rhs` with the exact local Hessian at the last solution (formed, and its
    /// output derivatives recorded, unless the solve left it there).
    fn solve_hessian(
        &mut self,
        rhs: &nalgebra::DVector<f64>,
    ) -> crate::Result<nalgebra::DVector<f64>> {
        self.factorise();
        self.factors
            .as_ref()
            .and_then(|f| f.solve(rhs))
            .filter(|d| d.iter().all(|v| v.is_finite()))
            .ok_or_else(|| {
                crate::Error::NonFinite(format!("{} local Hessian is singular", self.subsystem))
            })
    }

    /// The output derivatives recorded with the exact Hessian at the last solution
    /// (formed if needed).
    fn output_jacobian(&mut self) -> crate::Result<&crate::ocp::ArmJacobian> {
        self.factorise();
        // `factorise` decided for these torques whether the recorded Jacobians serve.
        let current = self.factored_at == self.tau;
        self.ocp.arm_jacobian().filter(|_| current).ok_or_else(|| {
            crate::Error::NonFinite(format!("{}: no output Jacobian", self.subsystem))
        })
    }

    /// Whether the Hessian (and its output derivatives) formed at `at` serve as those of
    /// the solution: `at` is the solution, or the point this round's solve left with its
    /// last Newton step, and that step was so short against the Hessian's conditioning
    /// that the derivatives it moved are far below what the tangents need. A solve
    /// declares convergence with the exact Hessian of the point before that step (of at
    /// most the step tolerance); the tangents' relative error from using it is about
    /// `cond(H)` times the step's relative size, so it is kept only where that is at most
    /// [`REUSE_ACROSS_LAST_STEP`]. Forming them again at the solution cost a 20 x 20
    /// Hessian (~1 ms) after 10 of dual-arm's 16 local solves. `at` is cleared whenever
    /// the predictions change.
    fn serves_at_solution(&self, at: &[f64], cond: &mut Option<f64>) -> bool {
        let tau = &self.tau;
        if at.len() != tau.len() || tau.is_empty() {
            return false;
        }
        if at == &tau[..] {
            return true;
        }
        let scale = tau.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        let step = at
            .iter()
            .zip(tau)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
            / scale;
        if step > self.options.step_tolerance {
            return false;
        }
        let cond = *cond.get_or_insert_with(|| {
            condition_number(&self.curvature.matrix.clone().symmetric_eigenvalues())
        });
        cond * step <= REUSE_ACROSS_LAST_STEP
    }

    /// Forms (if needed) and factorises the exact local Hessian at the last solution (or
    /// at the point of its last Newton step, see [`Self::serves_at_solution`]), recording
    /// its output derivatives on the way.
    fn factorise(&mut self) {
        if self.factors.is_none() {
            let mut cond = None;
            let exact = self.serves_at_solution(&self.curvature.at, &mut cond)
                && self
                    .ocp
                    .arm_jacobian()
                    .is_some_and(|j| self.serves_at_solution(&j.at, &mut cond));
            let c = &mut self.curvature;
            if !exact {
                let mut obj = crate::solver::OcpObjective {
                    problem: &self.problem,
                    ocp: &mut self.ocp,
                };
                c.form(&mut obj, &self.tau);
            }
            self.factors = Some(c.matrix.clone().lu());
            self.factored_at.clone_from(&self.tau);
        }
    }

    /// The transpose of [`Self::tangent`]: for weights `(v_positions, v_price)` on what
    /// this subsystem reports, the weights `(first, second)` on its two predicted
    /// sequences such that `first . d_first + second . d_second = v_positions .
    /// d_positions + v_price . d_price` for every prediction tangent (a vector-Jacobian
    /// product of `F`, for the `P^T e` of the gradient coordination). For the object
    /// and price-only arms, whose reported price is the sensitivity to their own first
    /// input: with `S = dL/du1`, `p` the reported positions, `Z = dS/dtau`, `P =
    /// dp/dtau`, one dual sweep along `(du1, du2) = -(v_price, v_positions)` gives
    /// `dS` and `dp`, and
    ///
    /// ```text
    /// q = H^{-1} (P^T v_positions - Z^T v_price)
    /// first = dS - Z q,   second = -dp + P q
    /// ```
    ///
    /// Object-aware arms report the sensitivity to an input that is not among their
    /// predictions (the object position where it enters the arm), whose transpose
    /// would need reverse-over-reverse differentiation: an error. Call after
    /// [`Self::respond`].
    pub fn adjoint(&mut self, v_positions: &[f64], v_price: &[f64]) -> crate::Result<Tangent> {
        self.check_sequences("adjoint", v_positions, v_price)?;
        if self.kind == LocalKind::ObjectAware && matches!(self.subsystem, Subsystem::Arm(_)) {
            return Err(crate::Error::Scenario {
                field: "local_kind".into(),
                reason: format!(
                    "{}: the transposed response needs price-only local problems",
                    self.subsystem
                ),
            });
        }
        let neg = |v: &[f64]| -> Vec<f64> { v.iter().map(|x| -x).collect() };
        let d_exo = match self.subsystem {
            Subsystem::Object => Exogenous {
                force: neg(v_price),
                object_price: neg(v_positions),
                ..Default::default()
            },
            Subsystem::Arm(_) => Exogenous {
                position: neg(v_price),
                arm_price: neg(v_positions),
                ..Default::default()
            },
        };
        let tau = self.tau.clone();
        let is_arm = matches!(self.subsystem, Subsystem::Arm(_));
        let sweep = self.ocp.directional(&self.problem, &tau, &[], &d_exo);
        let (mut first, mut second): (Vec<f64>, Vec<f64>) = if is_arm {
            (
                sweep.input_sensitivity(0).iter().map(|v| v.d[0]).collect(),
                sweep.arm_positions(0).iter().map(|v| -v.d[0]).collect(),
            )
        } else {
            (
                sweep.anchor_sensitivity().iter().map(|v| v.d[0]).collect(),
                sweep.object_positions().iter().map(|v| -v.d[0]).collect(),
            )
        };
        if !tau.is_empty() {
            let j = self.output_jacobian()?;
            let vp = nalgebra::DVector::from_column_slice(v_positions);
            let vb = nalgebra::DVector::from_column_slice(v_price);
            let rhs = j.positions.tr_mul(&vp) - j.input_sensitivity.tr_mul(&vb);
            let q = self.solve_hessian(&rhs)?;
            let j = self.output_jacobian()?;
            let (zq, pq) = (&j.input_sensitivity * &q, &j.positions * &q);
            for (a, b) in first.iter_mut().zip(zq.iter()) {
                *a -= b;
            }
            for (a, b) in second.iter_mut().zip(pq.iter()) {
                *a += b;
            }
        }
        Ok(Tangent {
            positions: first,
            price: second,
            torques: Vec::new(),
        })
    }
}

/// `max |lambda| / min |lambda|` of a symmetric matrix's eigenvalues (infinite when one
/// is zero).
fn condition_number(eigenvalues: &nalgebra::DVector<f64>) -> f64 {
    let (lo, hi) = eigenvalues
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(l, h), v| {
            (l.min(v.abs()), h.max(v.abs()))
        });
    if lo > 0.0 {
        hi / lo
    } else {
        f64::INFINITY
    }
}

/// Objects with no decision variables need no budget; this is the options a node uses
/// when none are given.
pub fn default_options(kind: LocalKind) -> SolverOptions {
    let mut o = SolverOptions::default();
    if kind == LocalKind::PriceOnly {
        o.method = crate::solver::LocalMethod::Stationary;
    }
    // Between exact Hessians, two secant updates of the model (measured on dual-arm
    // in-process: solve rounds 25 -> 19 ms, local Newton iterations 82 -> 116, the same
    // outer iterations, rounds and optimum on dual-arm and ring-2 .. ring-32).
    o.quasi_newton_updates = QUASI_NEWTON_UPDATES;
    o
}

/// See [`default_options`].
pub const QUASI_NEWTON_UPDATES: usize = 2;

/// See [`LocalProblem::serves_at_solution`]: the largest `cond(H)` times the relative
/// last step for which the Hessian of the point before that step stands for the one at
/// the solution (about the relative error of the tangents it gives, which slows the
/// outer Newton's contraction by about that factor). Measured: on dual-arm the products
/// were 1e-9 to 4e-9 (same outer iterations, rounds and J on dual-arm and ring-2 ..
/// ring-64); on dual-arm-paper every one was above 1e-8, and reusing those too took its
/// `newton-krylov` run to another, inconsistent, stalled point.
pub const REUSE_ACROSS_LAST_STEP: f64 = 1e-8;

/// Exogenous inputs are exposed for tests that build local problems by hand.
pub fn exogenous_of(local: &LocalProblem) -> &Exogenous {
    &local.ocp.exogenous
}
