//! An optimal control problem over one cluster: objective, exact gradient and exact
//! Hessian with respect to the feed-forward torques, for fixed exogenous inputs.
//!
//! The Hessian is the derivative of the adjoint gradient, computed by running the same
//! sweep on dual numbers with [`HESSIAN_LANES`] torque directions at a time: exact to
//! rounding, no finite differences.

use nalgebra::DMatrix;

use crate::model::Problem;
use crate::scalar::{Dual, Real};
use crate::sweep::{Cluster, CostParts, Inputs, Sweep};

/// Directions per dual sweep when forming a Hessian: every built-in scenario's decisions come in
/// multiples of 20 (`2N` per arm, `N = 10`), so 10 lanes waste none (8 left 4 of 24 idle
/// on an arm's local problem) and need fewer sweeps (4 instead of 5 for dual-arm's 40).
pub const HESSIAN_LANES: usize = 10;
type HDual = Dual<HESSIAN_LANES>;

/// Exogenous inputs of a cluster problem (docs/model.md "Decomposition and prices"), owned. Empty
/// vectors mean zero.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Exogenous {
    /// Without the object: per cluster arm, the object position it sees (`2 * samples`).
    pub position: Vec<f64>,
    /// With the object: the spring anchor `A[n]` (`2 * samples`).
    pub force: Vec<f64>,
    /// Prices on the cluster arms' positions (per arm `2 * samples`).
    pub arm_price: Vec<f64>,
    /// Price on the object's positions (`2 * samples`).
    pub object_price: Vec<f64>,
}

/// A cluster's optimal control problem with its workspaces.
#[derive(Debug, Clone)]
pub struct Ocp {
    sweep: Sweep<f64>,
    dual: Option<Box<Sweep<HDual>>>,
    /// The exogenous inputs the objective is evaluated with.
    pub exogenous: Exogenous,
    dual_tau: Vec<HDual>,
    tangent: Option<Box<Sweep<TDual>>>,
    tangent_inputs: [Vec<TDual>; 5],
    evaluations: usize,
    /// Derivatives of cluster arm 0's outputs with respect to the torques, recorded by
    /// every [`Self::hessian`] when enabled (see [`Self::record_arm_jacobian`]).
    arm_jacobian: Option<ArmJacobian>,
    /// The proximal term of the objective, if any (see [`Proximal`]).
    proximal: Option<Proximal>,
    /// The objective's gradient (the sweep's plus the proximal term's) of the last
    /// [`Self::gradient`], where there is a proximal term.
    objective_gradient: Vec<f64>,
}

/// A proximal term `weight/2 |tau - centre|^2` added to a cluster's objective: a stage of
/// the proximal continuation (the coordinator's `--continuation`). It depends on the
/// torques alone, so it changes the gradient and the Hessian's diagonal but none of the
/// sweep's outputs (trajectories, sensitivities, prices, the model cost).
#[derive(Debug, Clone, PartialEq)]
pub struct Proximal {
    /// `weight` (> 0).
    pub weight: f64,
    /// `centre`, one number per decision.
    pub centre: Vec<f64>,
}

/// `d p_e / d tau` and `d (dL/dz) / d tau` of cluster arm 0 (each `2 samples x n`, column
/// `k` the derivative along torque `k`), exact at `at`: what a Hessian's dual sweeps
/// compute on the way, kept so that a tangent of a local solve needs one sweep, not two.
#[derive(Debug, Clone, Default)]
pub struct ArmJacobian {
    /// Derivatives of the end-effector positions.
    pub positions: DMatrix<f64>,
    /// Derivatives of the input sensitivity `dL/dz_0`.
    pub input_sensitivity: DMatrix<f64>,
    /// The torques at which they were recorded.
    pub at: Vec<f64>,
}

type TDual = Dual<1>;

/// `value + tangent eps` per element; an empty `tangent` means zero, an empty `value`
/// with a non-empty tangent means a zero value.
fn to_tangent(value: &[f64], tangent: &[f64], dst: &mut Vec<TDual>) {
    dst.clear();
    let n = value.len().max(tangent.len());
    if value.is_empty() && tangent.is_empty() {
        return;
    }
    dst.extend((0..n).map(|i| TDual {
        v: value.get(i).copied().unwrap_or(0.0),
        d: [tangent.get(i).copied().unwrap_or(0.0)],
    }));
}

impl Ocp {
    /// The problem of `cluster`, with zero exogenous inputs.
    pub fn new(problem: &Problem, cluster: Cluster) -> Self {
        Self {
            sweep: Sweep::new(problem, cluster),
            dual: None,
            exogenous: Exogenous::default(),
            dual_tau: Vec::new(),
            tangent: None,
            tangent_inputs: Default::default(),
            evaluations: 0,
            arm_jacobian: None,
            proximal: None,
            objective_gradient: Vec::new(),
        }
    }

    /// Takes the models and references of `problem`, another step of the same scenario
    /// (docs/model.md "Receding horizon"), into every workspace; see [`Sweep::set_models`].
    pub fn set_models(&mut self, problem: &Problem) -> crate::Result<()> {
        self.sweep.set_models(problem)?;
        if let Some(dual) = self.dual.as_mut() {
            dual.set_models(problem)?;
        }
        if let Some(tangent) = self.tangent.as_mut() {
            tangent.set_models(problem)?;
        }
        self.forget_arm_jacobian();
        Ok(())
    }

    /// Sets (or removes) the proximal term of the objective; its centre must have one
    /// number per decision.
    pub fn set_proximal(&mut self, proximal: Option<Proximal>) -> crate::Result<()> {
        if let Some(p) = &proximal {
            if p.centre.len() != self.decisions() {
                return Err(crate::Error::Dimension {
                    what: "proximal centre".into(),
                    expected: self.decisions(),
                    got: p.centre.len(),
                });
            }
            if !(p.weight.is_finite() && p.weight > 0.0) || p.centre.iter().any(|v| !v.is_finite())
            {
                return Err(crate::Error::NonFinite("proximal term".into()));
            }
        }
        self.proximal = proximal;
        Ok(())
    }

    /// The proximal term, if any.
    pub fn proximal(&self) -> Option<&Proximal> {
        self.proximal.as_ref()
    }

    /// The proximal term's value at `tau` (0 without one).
    pub fn proximal_value(&self, tau: &[f64]) -> f64 {
        self.proximal.as_ref().map_or(0.0, |p| {
            0.5 * p.weight
                * tau
                    .iter()
                    .zip(&p.centre)
                    .map(|(x, c)| (x - c) * (x - c))
                    .sum::<f64>()
        })
    }

    /// The objective's gradient at the last [`Self::gradient`]: the sweep's gradient of
    /// the model cost plus the proximal term's.
    pub fn objective_gradient(&self) -> &[f64] {
        if self.proximal.is_some() {
            &self.objective_gradient
        } else {
            self.sweep.gradient()
        }
    }

    /// From now on every [`Self::hessian`] also records [`ArmJacobian`] (the cluster
    /// must have an arm).
    pub fn record_arm_jacobian(&mut self) {
        if !self.sweep.cluster.arms.is_empty() {
            self.arm_jacobian.get_or_insert_with(Default::default);
        }
    }

    /// Marks the recorded output derivatives as not exact any more (the exogenous
    /// inputs changed).
    pub fn forget_arm_jacobian(&mut self) {
        if let Some(j) = self.arm_jacobian.as_mut() {
            j.at.clear();
        }
    }

    /// The output derivatives of the last [`Self::hessian`], if recorded.
    pub fn arm_jacobian(&self) -> Option<&ArmJacobian> {
        self.arm_jacobian.as_ref().filter(|j| !j.at.is_empty())
    }

    /// The f64 sweep (trajectories and adjoint outputs of the last evaluation).
    pub fn sweep(&self) -> &Sweep<f64> {
        &self.sweep
    }

    /// Number of decision variables.
    pub fn decisions(&self) -> usize {
        self.sweep.decisions()
    }

    /// Sweeps run so far (forward passes, f64 and dual).
    pub fn evaluations(&self) -> usize {
        self.evaluations
    }

    fn inputs<'a>(exo: &'a Exogenous, tau: &'a [f64]) -> Inputs<'a, f64> {
        Inputs {
            tau_ff: tau,
            exo_position: &exo.position,
            exo_force: &exo.force,
            arm_price: &exo.arm_price,
            object_price: &exo.object_price,
        }
    }

    /// Checks `tau` and the exogenous inputs against the cluster's dimensions and for
    /// non-finite numbers.
    pub fn check(&self, tau: &[f64]) -> crate::Result<()> {
        self.sweep.check(&Self::inputs(&self.exogenous, tau))?;
        let e = &self.exogenous;
        for (name, v) in [
            ("tau_ff", tau),
            ("exogenous position", &e.position[..]),
            ("exogenous force", &e.force[..]),
            ("arm price", &e.arm_price[..]),
            ("object price", &e.object_price[..]),
        ] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(crate::Error::NonFinite(name.into()));
            }
        }
        Ok(())
    }

    /// Objective at `tau` (forward pass only).
    pub fn cost(&mut self, tau: &[f64]) -> CostParts<f64> {
        self.evaluations += 1;
        self.sweep.forward(&Self::inputs(&self.exogenous, tau))
    }

    /// Objective and gradient at `tau`; the gradient and the sensitivities are then in
    /// [`Self::sweep`].
    pub fn gradient(&mut self, tau: &[f64]) -> CostParts<f64> {
        self.evaluations += 1;
        let inputs = Self::inputs(&self.exogenous, tau);
        let cost = self.sweep.forward(&inputs);
        self.sweep.reverse(&inputs);
        if let Some(p) = &self.proximal {
            self.objective_gradient.clear();
            self.objective_gradient.extend(
                self.sweep
                    .gradient()
                    .iter()
                    .zip(tau.iter().zip(&p.centre))
                    .map(|(g, (x, c))| g + p.weight * (x - c)),
            );
        }
        cost
    }

    /// The directional derivative of everything the sweep computes (cost, trajectories,
    /// gradient, sensitivities) at `(tau, exogenous)` along `(d_tau, d_exogenous)`: the
    /// same sweep on dual numbers. Read the tangents as `.d[0]` of the returned sweep's
    /// outputs. Empty fields of `d_exogenous` (or an empty `d_tau`) mean zero.
    pub fn directional(
        &mut self,
        problem: &Problem,
        tau: &[f64],
        d_tau: &[f64],
        d_exogenous: &Exogenous,
    ) -> &Sweep<Dual<1>> {
        let cluster = self.sweep.cluster.clone();
        let sweep = self
            .tangent
            .get_or_insert_with(|| Box::new(Sweep::new(problem, cluster)));
        let e = &self.exogenous;
        let [t, p, f, ap, op] = &mut self.tangent_inputs;
        to_tangent(tau, d_tau, t);
        if tau.is_empty() {
            t.clear();
        }
        to_tangent(&e.position, &d_exogenous.position, p);
        to_tangent(&e.force, &d_exogenous.force, f);
        to_tangent(&e.arm_price, &d_exogenous.arm_price, ap);
        to_tangent(&e.object_price, &d_exogenous.object_price, op);
        let inputs = Inputs {
            tau_ff: t,
            exo_position: p,
            exo_force: f,
            arm_price: ap,
            object_price: op,
        };
        sweep.forward(&inputs);
        sweep.reverse(&inputs);
        self.evaluations += 1;
        sweep
    }

    /// The exact Hessian of the objective (with its proximal term) at `tau`, into `out`
    /// (resized if needed).
    pub fn hessian(&mut self, problem: &Problem, tau: &[f64], out: &mut DMatrix<f64>) {
        let n = tau.len();
        self.hessian_columns(problem, tau, 0..n, out);
        if let Some(j) = self.arm_jacobian.as_mut() {
            j.at.extend_from_slice(tau);
        }
        symmetrise(out);
        self.add_proximal_curvature(out);
    }

    fn add_proximal_curvature(&self, out: &mut DMatrix<f64>) {
        if let Some(p) = &self.proximal {
            for i in 0..out.nrows() {
                out[(i, i)] += p.weight;
            }
        }
    }

    /// The exact Hessian at `tau` with its columns computed by two threads, each with
    /// its own workspace (this one and a clone), when `threads >= 2` and there are
    /// enough columns; otherwise [`Self::hessian`]. The same numbers either way: each
    /// column comes from the same dual sweep. Outputs of the arm Jacobian are not
    /// recorded on this path.
    pub fn hessian_parallel(
        &mut self,
        problem: &Problem,
        tau: &[f64],
        out: &mut DMatrix<f64>,
        threads: usize,
    ) {
        let n = tau.len();
        // Split at a multiple of the lanes, so that no sweep runs with idle lanes.
        let mid = (n / 2).div_ceil(HESSIAN_LANES) * HESSIAN_LANES;
        if threads < 2 || self.arm_jacobian.is_some() || mid == 0 || mid >= n {
            return self.hessian(problem, tau, out);
        }
        if out.nrows() != n || out.ncols() != n {
            *out = DMatrix::zeros(n, n);
        }
        let mut other = self.clone();
        let mut right = DMatrix::zeros(n, n);
        std::thread::scope(|scope| {
            scope.spawn(|| other.hessian_columns(problem, tau, mid..n, &mut right));
            self.hessian_columns(problem, tau, 0..mid, out);
        });
        for c in mid..n {
            out.set_column(c, &right.column(c));
        }
        self.evaluations += other.evaluations;
        symmetrise(out);
        self.add_proximal_curvature(out);
    }

    /// Columns `cols` of the exact Hessian at `tau` into `out` (resized to `n x n` if
    /// needed), not yet symmetrised.
    fn hessian_columns(
        &mut self,
        problem: &Problem,
        tau: &[f64],
        cols: std::ops::Range<usize>,
        out: &mut DMatrix<f64>,
    ) {
        let n = tau.len();
        if out.nrows() != n || out.ncols() != n {
            *out = DMatrix::zeros(n, n);
        }
        let cluster = self.sweep.cluster.clone();
        let dual = self
            .dual
            .get_or_insert_with(|| Box::new(Sweep::new(problem, cluster)));
        let e = &self.exogenous;
        let seq = 2 * self.sweep.samples();
        if let Some(j) = self.arm_jacobian.as_mut() {
            for m in [&mut j.positions, &mut j.input_sensitivity] {
                if m.nrows() != seq || m.ncols() != n {
                    *m = DMatrix::zeros(seq, n);
                }
            }
            j.at.clear();
        }
        let mut first = cols.start;
        while first < cols.end {
            let lanes = HESSIAN_LANES.min(cols.end - first);
            self.dual_tau.clear();
            self.dual_tau.extend(tau.iter().map(|&v| HDual::cst(v)));
            for l in 0..lanes {
                self.dual_tau[first + l].d[l] = 1.0;
            }
            // The exogenous inputs enter as f64 constants (see `Lift`).
            let inputs = Inputs {
                tau_ff: &self.dual_tau[..],
                exo_position: &e.position[..],
                exo_force: &e.force[..],
                arm_price: &e.arm_price[..],
                object_price: &e.object_price[..],
            };
            dual.forward(&inputs);
            dual.reverse(&inputs);
            self.evaluations += 1;
            let g = dual.gradient();
            for l in 0..lanes {
                for r in 0..n {
                    out[(r, first + l)] = g[r].d[l];
                }
            }
            if let Some(j) = self.arm_jacobian.as_mut() {
                copy_lanes(dual.arm_positions(0), &mut j.positions, first, lanes);
                copy_lanes(
                    dual.input_sensitivity(0),
                    &mut j.input_sensitivity,
                    first,
                    lanes,
                );
            }
            first += lanes;
        }
    }
}

/// Lane `l < lanes` of every dual of `src` into column `first + l` of `dst` (`src.len()`
/// rows), in one pass over `src`: a pass per lane over the 88-byte duals measured ~7% of a
/// local solve.
fn copy_lanes(src: &[HDual], dst: &mut DMatrix<f64>, first: usize, lanes: usize) {
    let rows = src.len();
    let cols = &mut dst.as_mut_slice()[first * rows..(first + lanes) * rows];
    for (r, s) in src.iter().enumerate() {
        for (l, d) in s.d[..lanes].iter().enumerate() {
            cols[l * rows + r] = *d;
        }
    }
}

/// Symmetrises the rounding of a Hessian formed column by column.
fn symmetrise(out: &mut DMatrix<f64>) {
    let n = out.nrows();
    for r in 0..n {
        for c in 0..r {
            let m = 0.5 * (out[(r, c)] + out[(c, r)]);
            out[(r, c)] = m;
            out[(c, r)] = m;
        }
    }
}
