//! The stage-coupled RK4 discretisation (docs/model.md "Discretisation") of a *cluster* of
//! subsystems, its cost (docs/model.md "The optimal control problem" and "Decomposition and
//! prices") and the exact discrete adjoint sweep (the paper's §4.2 costate recursion applied to the
//! four RK4 stages).
//!
//! A cluster is any set of arms, with or without the object, integrated together by one
//! RK4 step per fine step; what a cluster does not contain comes in as exogenous stage
//! samples. The four uses of docs/model.md "Decomposition and prices" are all clusters:
//!
//! | cluster | exogenous input | objective |
//! |---|---|---|
//! | all arms + object (coupled model) | none | `J` |
//! | arm `i` (price-only local problem) | object position `z^_i[n]` | `J_i - sum_n beta^_oi[n] . p_ei[n]` |
//! | object (object local problem) | spring anchor `A[n] = sum_j K_j z^_oj[n]` | `J_o - sum_n (sum_i beta^_i[n]) . r[n]` |
//! | arm `i` + object copy (object-aware) | `A[n] = Kbar_i zb_i[n]` | `J_i + J_o^(i) - sum_n bs_i[n] . r[n]` |
//!
//! Sample `n = 4j + c` is stage point `c` of fine step `j`; sample `4 Nf` is the last grid
//! point. In stage `c` of step `j` every arm of the cluster sees the object position at
//! the object's own stage point `c` (or the exogenous sample `n`), and the object sees
//! the spring force `S[n] = sum_{arms in cluster} K_i p_ei[n] + A[n] - K_tot r[n]`, which
//! is also the `f_ext` of the cost at grid samples.
//!
//! The reverse sweep returns, besides the gradient with respect to the feed-forward
//! torques, the sensitivity of the objective to every arm's *input* position sample
//! (`dL/dz_i[n]`, whose negative is the arm's price `beta_i`) and to every anchor sample
//! (`dL/dA[n]`, from which the object's prices are `beta_oi[n] = -K_i dL/dA[n]`).
//! Everything is generic over [`Real`], so running it on dual numbers differentiates the
//! gradient itself (exact Hessian columns).

use crate::model::{ArmModel, ArmTrig, ObjectModel, Problem};
use crate::scalar::{v2, Lift, Real};

/// The four numbers of `s` from `at`, borrowed: copying four `Dual<10>` for each arm call
/// measured ~6% of a Hessian's sweeps.
#[inline(always)]
fn four<T>(s: &[T], at: usize) -> &[T; 4] {
    s[at..at + 4]
        .try_into()
        .expect("a range of four numbers is an array of four")
}

/// Which subsystems integrate together.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cluster {
    /// Arm indices (0-based into `Problem::arms`), in the order of the torque and
    /// sequence blocks of the inputs and outputs.
    pub arms: Vec<usize>,
    /// Whether the object (or its copy) is integrated in the cluster.
    pub object: bool,
}

impl Cluster {
    /// The coupled model: every arm and the object.
    pub fn coupled(problem: &Problem) -> Self {
        Self {
            arms: (0..problem.arm_count()).collect(),
            object: true,
        }
    }
}

/// Inputs of a sweep. Empty slices mean zero where noted. The exogenous sequences are
/// numbers `E` that lift to `T` (see [`Lift`]): `T` itself by default.
#[derive(Debug, Clone, Copy)]
pub struct Inputs<'a, T, E = T> {
    /// Feed-forward torques, per cluster arm `2N` numbers (`[tau1, tau2]` per interval).
    pub tau_ff: &'a [T],
    /// Only without the object: per cluster arm, the object position entering the arm
    /// (`2 * samples` numbers each).
    pub exo_position: &'a [E],
    /// Only with the object: the spring anchor `A[n]` (`2 * samples`); empty = zero.
    pub exo_force: &'a [E],
    /// Prices on the arms' positions, per cluster arm `2 * samples`; empty = zero.
    pub arm_price: &'a [E],
    /// Price on the object's positions (`2 * samples`); empty = zero.
    pub object_price: &'a [E],
}

/// Cost of a forward pass, split as docs/model.md "Decomposition and prices".
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CostParts<T> {
    /// `sum_i J_i` over the cluster's arms.
    pub arms: T,
    /// `J_o` (zero without the object).
    pub object: T,
    /// The price terms `- sum beta . position`.
    pub price: T,
}

impl<T: Real> CostParts<T> {
    /// The objective: everything added.
    pub fn total(&self) -> T {
        self.arms + self.object + self.price
    }
}

/// Workspace of one cluster: trajectories, stage values and adjoints, allocated once and
/// reused by every sweep.
#[derive(Debug, Clone)]
pub struct Sweep<T> {
    /// The cluster.
    pub cluster: Cluster,
    arms: Vec<ArmModel>,
    object: ObjectModel,
    intervals: usize,
    substeps: usize,
    step: f64,
    torque_weight: f64,
    force_weight: f64,
    position_weight: f64,
    force_reference: Vec<[f64; 2]>,
    position_reference: Vec<[f64; 2]>,
    nx: usize,
    /// Grid states `x_j`, `(Nf + 1) * nx`.
    states: Vec<T>,
    /// Stage points `X_c` of every step, `Nf * 4 * nx`.
    stage_points: Vec<T>,
    /// Stage derivatives `k_c`, `Nf * 4 * nx`.
    stage_derivs: Vec<T>,
    /// Positions: per cluster arm then the object, `2 * samples` each.
    positions: Vec<T>,
    /// Spring force on the object `S[n]`, `2 * samples`.
    spring: Vec<T>,
    /// Trigonometric values of every arm at every sample (`samples * arms`).
    trig: Vec<ArmTrig<T>>,
    /// Costate scratch.
    x_bar: Vec<T>,
    k_bar: Vec<T>,
    stage_bar: Vec<T>,
    /// Adjoint outputs.
    tau_bar: Vec<T>,
    z_bar: Vec<T>,
    anchor_bar: Vec<T>,
    cost: CostParts<T>,
}

impl<T: Real> Sweep<T> {
    /// A workspace for `cluster` of `problem`.
    pub fn new(problem: &Problem, cluster: Cluster) -> Self {
        let na = cluster.arms.len();
        let nx = 4 * na + if cluster.object { 4 } else { 0 };
        let nf = problem.fine_steps();
        let samples = problem.samples();
        let nsub = na + usize::from(cluster.object);
        Self {
            arms: cluster
                .arms
                .iter()
                .map(|&i| problem.arms[i].clone())
                .collect(),
            object: problem.object.clone(),
            cluster,
            intervals: problem.intervals,
            substeps: problem.substeps,
            step: problem.step,
            torque_weight: problem.torque_weight,
            force_weight: problem.force_weight,
            position_weight: problem.position_weight,
            force_reference: problem.force_reference.clone(),
            position_reference: problem.position_reference.clone(),
            nx,
            states: vec![T::default(); (nf + 1) * nx],
            stage_points: vec![T::default(); nf * 4 * nx],
            stage_derivs: vec![T::default(); nf * 4 * nx],
            positions: vec![T::default(); nsub * 2 * samples],
            spring: vec![T::default(); 2 * samples],
            trig: vec![ArmTrig::default(); samples * na],
            x_bar: vec![T::default(); nx],
            k_bar: vec![T::default(); 4 * nx],
            stage_bar: vec![T::default(); nx],
            tau_bar: vec![T::default(); na * 2 * problem.intervals],
            z_bar: vec![T::default(); na * 2 * samples],
            anchor_bar: vec![T::default(); 2 * samples],
            cost: CostParts::default(),
        }
    }

    /// Takes the models and references of `problem` (another step of the same scenario:
    /// new initial states and references, docs/model.md "Receding horizon"), keeping every buffer.
    ///
    /// Errors: [`crate::Error::Dimension`] if `problem` has another grid or other arms.
    pub fn set_models(&mut self, problem: &Problem) -> crate::Result<()> {
        let same = |what: &str, expected: usize, got: usize| {
            if expected == got {
                Ok(())
            } else {
                Err(crate::Error::Dimension {
                    what: format!("{what} of a new step's problem"),
                    expected,
                    got,
                })
            }
        };
        same("fine steps", self.fine_steps(), problem.fine_steps())?;
        same("intervals", self.intervals, problem.intervals)?;
        let highest = self.cluster.arms.iter().max().map_or(0, |&a| a + 1);
        if problem.arm_count() < highest {
            same("arms", highest, problem.arm_count())?;
        }
        for (model, &a) in self.arms.iter_mut().zip(&self.cluster.arms) {
            model.clone_from(&problem.arms[a]);
        }
        self.object.clone_from(&problem.object);
        self.force_reference
            .copy_from_slice(&problem.force_reference);
        self.position_reference
            .copy_from_slice(&problem.position_reference);
        Ok(())
    }

    /// Fine steps `Nf`.
    pub fn fine_steps(&self) -> usize {
        self.intervals * self.substeps
    }

    /// Samples per sequence, `4 Nf + 1`.
    pub fn samples(&self) -> usize {
        4 * self.fine_steps() + 1
    }

    /// Number of decision variables (`2N` per cluster arm).
    pub fn decisions(&self) -> usize {
        self.cluster.arms.len() * 2 * self.intervals
    }

    /// State dimension of the cluster.
    pub fn state_dim(&self) -> usize {
        self.nx
    }

    /// Checks the lengths of `inputs` against the cluster.
    pub fn check<E: Lift<T>>(&self, inputs: &Inputs<'_, T, E>) -> crate::Result<()> {
        let na = self.cluster.arms.len();
        let seq = 2 * self.samples();
        let expect = |what: &str, got: usize, expected: usize, optional: bool| {
            if got == expected || (optional && got == 0) {
                Ok(())
            } else {
                Err(crate::Error::Dimension {
                    what: what.into(),
                    expected,
                    got,
                })
            }
        };
        expect(
            "tau_ff",
            inputs.tau_ff.len(),
            na * 2 * self.intervals,
            false,
        )?;
        if self.cluster.object {
            expect("exo_position", inputs.exo_position.len(), 0, false)?;
            expect("exo_force", inputs.exo_force.len(), seq, true)?;
        } else {
            expect("exo_position", inputs.exo_position.len(), na * seq, false)?;
            expect("exo_force", inputs.exo_force.len(), 0, false)?;
        }
        expect("arm_price", inputs.arm_price.len(), na * seq, true)?;
        expect("object_price", inputs.object_price.len(), seq, true)?;
        Ok(())
    }

    #[inline(always)]
    fn get2(s: &[T], n: usize) -> [T; 2] {
        [s[2 * n], s[2 * n + 1]]
    }

    /// Sample `n` of an input sequence at `offset`.
    #[inline(always)]
    fn lift2<E: Lift<T>>(s: &[E], offset: usize, n: usize) -> [T; 2] {
        [s[offset + 2 * n].lift(), s[offset + 2 * n + 1].lift()]
    }

    /// [`Self::lift2`], or zero for an empty sequence.
    #[inline(always)]
    fn lift2_or_zero<E: Lift<T>>(s: &[E], offset: usize, n: usize) -> [T; 2] {
        if s.is_empty() {
            [T::default(); 2]
        } else {
            Self::lift2(s, offset, n)
        }
    }

    /// Positions and spring force at sample `n` from the cluster state `x` (length
    /// `nx`); stores them and returns nothing.
    fn sample_outputs<E: Lift<T>>(
        &mut self,
        inputs: &Inputs<'_, T, E>,
        x_offset: usize,
        from_states: bool,
        n: usize,
    ) {
        let na = self.cluster.arms.len();
        let seq = 2 * self.samples();
        for a in 0..na {
            let x = if from_states {
                &self.states
            } else {
                &self.stage_points
            };
            let q = [x[x_offset + 4 * a], x[x_offset + 4 * a + 1]];
            let trig = T::arm_trig(q);
            self.trig[n * na + a] = trig;
            let p = T::arm_position(&self.arms[a], &trig, q);
            self.positions[a * seq + 2 * n] = p[0];
            self.positions[a * seq + 2 * n + 1] = p[1];
        }
        if self.cluster.object {
            let x = if from_states {
                &self.states
            } else {
                &self.stage_points
            };
            let r = [x[x_offset + 4 * na], x[x_offset + 4 * na + 1]];
            self.positions[na * seq + 2 * n] = r[0];
            self.positions[na * seq + 2 * n + 1] = r[1];
            let mut s = v2::mat(&self.object.total_stiffness, r);
            s = [-s[0], -s[1]];
            s = v2::add(s, Self::lift2_or_zero(inputs.exo_force, 0, n));
            for a in 0..na {
                let p = Self::get2(&self.positions[a * seq..], n);
                s = v2::add(s, v2::mat(&self.arms[a].stiffness, p));
            }
            self.spring[2 * n] = s[0];
            self.spring[2 * n + 1] = s[1];
        }
    }

    /// The position entering cluster arm `a` at sample `n`.
    #[inline(always)]
    fn arm_input<E: Lift<T>>(&self, inputs: &Inputs<'_, T, E>, a: usize, n: usize) -> [T; 2] {
        let seq = 2 * self.samples();
        if self.cluster.object {
            let na = self.cluster.arms.len();
            Self::get2(&self.positions[na * seq..], n)
        } else {
            Self::lift2(inputs.exo_position, a * seq, n)
        }
    }

    /// Runs the coupled RK4 forward from the initial states and evaluates the cost.
    /// Inputs must have passed [`Self::check`].
    pub fn forward<E: Lift<T>>(&mut self, inputs: &Inputs<'_, T, E>) -> CostParts<T> {
        let na = self.cluster.arms.len();
        let nx = self.nx;
        let nf = self.fine_steps();
        let h = self.step;
        let coeff = [0.0, 0.5 * h, 0.5 * h, h];
        for a in 0..na {
            let x0 = self.arms[a].initial_state();
            for r in 0..4 {
                self.states[4 * a + r] = T::cst(x0[r]);
            }
        }
        if self.cluster.object {
            let x0 = self.object.initial_state();
            for r in 0..4 {
                self.states[4 * na + r] = T::cst(x0[r]);
            }
        }
        for j in 0..nf {
            let k = j / self.substeps;
            for c in 0..4 {
                let base = (j * 4 + c) * nx;
                for r in 0..nx {
                    let x = self.states[j * nx + r];
                    self.stage_points[base + r] = if c == 0 {
                        x
                    } else {
                        x + self.stage_derivs[base - nx + r] * coeff[c]
                    };
                }
                let n = 4 * j + c;
                self.sample_outputs(inputs, base, false, n);
                for a in 0..na {
                    let xs = four(&self.stage_points, base + 4 * a);
                    let tau = [
                        inputs.tau_ff[a * 2 * self.intervals + 2 * k],
                        inputs.tau_ff[a * 2 * self.intervals + 2 * k + 1],
                    ];
                    let z = self.arm_input(inputs, a, n);
                    let d = T::arm_derivative(&self.arms[a], &self.trig[n * na + a], xs, tau, z);
                    self.stage_derivs[base + 4 * a..base + 4 * a + 4].copy_from_slice(&d);
                }
                if self.cluster.object {
                    let xs: [T; 4] = std::array::from_fn(|r| self.stage_points[base + 4 * na + r]);
                    let s = Self::get2(&self.spring, n);
                    let d = self.object.derivative(&xs, s);
                    self.stage_derivs[base + 4 * na..base + 4 * na + 4].copy_from_slice(&d);
                }
            }
            let base = j * 4 * nx;
            for r in 0..nx {
                let kd = |c: usize| self.stage_derivs[base + c * nx + r];
                let inc = (kd(0) + kd(1) * 2.0 + kd(2) * 2.0 + kd(3)) * (h / 6.0);
                self.states[(j + 1) * nx + r] = self.states[j * nx + r] + inc;
            }
        }
        self.sample_outputs(inputs, nf * nx, true, 4 * nf);
        self.cost = self.evaluate_cost(inputs);
        self.cost
    }

    fn evaluate_cost<E: Lift<T>>(&self, inputs: &Inputs<'_, T, E>) -> CostParts<T> {
        let na = self.cluster.arms.len();
        let nx = self.nx;
        let nf = self.fine_steps();
        let seq = 2 * self.samples();
        let mut cost = CostParts::<T>::default();
        for j in 0..nf {
            let k = j / self.substeps;
            for a in 0..na {
                let x: [T; 4] = std::array::from_fn(|r| self.states[j * nx + 4 * a + r]);
                let tau = [
                    inputs.tau_ff[a * 2 * self.intervals + 2 * k],
                    inputs.tau_ff[a * 2 * self.intervals + 2 * k + 1],
                ];
                let t = self.arms[a].motor_torque(&x, tau);
                cost.arms += v2::dot(t, t) * self.torque_weight;
            }
        }
        if self.cluster.object {
            for j in 1..=nf {
                let n = 4 * j;
                let e = v2::sub(
                    Self::get2(&self.spring, n),
                    v2::cst(self.force_reference[j]),
                );
                let r = Self::get2(&self.positions[na * seq..], n);
                let er = v2::sub(r, v2::cst(self.position_reference[j]));
                cost.object +=
                    v2::dot(e, e) * self.force_weight + v2::dot(er, er) * self.position_weight;
            }
        }
        let samples = self.samples();
        if !inputs.arm_price.is_empty() {
            for a in 0..na {
                for n in 0..samples {
                    let p = Self::get2(&self.positions[a * seq..], n);
                    cost.price -= v2::dot(Self::lift2(inputs.arm_price, a * seq, n), p);
                }
            }
        }
        if self.cluster.object && !inputs.object_price.is_empty() {
            for n in 0..samples {
                let r = Self::get2(&self.positions[na * seq..], n);
                cost.price -= v2::dot(Self::lift2(inputs.object_price, 0, n), r);
            }
        }
        cost
    }

    /// Adjoint terms of sample `n` (prices, grid costs at `n = 4j`, the arms' input
    /// adjoints and the spring force adjoint), turned into the adjoint of the cluster
    /// state at that sample and added to `stage_bar`. `s_bar` and `z_bar[n]` hold the
    /// adjoints that the dynamics already gave the spring force and the arms' inputs.
    fn sample_adjoint<E: Lift<T>>(
        &mut self,
        inputs: &Inputs<'_, T, E>,
        n: usize,
        x_offset: usize,
        from_states: bool,
        mut s_bar: [T; 2],
    ) {
        let na = self.cluster.arms.len();
        let seq = 2 * self.samples();
        let nf = self.fine_steps();
        let j = n / 4;
        let is_grid = n.is_multiple_of(4);
        // Torque cost at grid points j < Nf.
        if is_grid && j < nf {
            let k = j / self.substeps;
            for a in 0..na {
                let x: [T; 4] = std::array::from_fn(|r| {
                    if from_states {
                        self.states[x_offset + 4 * a + r]
                    } else {
                        self.stage_points[x_offset + 4 * a + r]
                    }
                });
                let ti = a * 2 * self.intervals + 2 * k;
                let tau = [inputs.tau_ff[ti], inputs.tau_ff[ti + 1]];
                let t = self.arms[a].motor_torque(&x, tau);
                let t_bar = [
                    t[0] * (2.0 * self.torque_weight),
                    t[1] * (2.0 * self.torque_weight),
                ];
                let mut xb = [T::default(); 4];
                let mut tb = [T::default(); 2];
                self.arms[a].motor_torque_vjp(t_bar, &mut xb, &mut tb);
                for r in 0..4 {
                    self.stage_bar[4 * a + r] += xb[r];
                }
                self.tau_bar[ti] += tb[0];
                self.tau_bar[ti + 1] += tb[1];
            }
        }
        // Object: position adjoint from price, cost and the arms' inputs.
        let r_bar = if self.cluster.object {
            let mut rb = Self::lift2_or_zero(inputs.object_price, 0, n);
            rb = [-rb[0], -rb[1]];
            if is_grid && j >= 1 {
                let e = v2::sub(
                    Self::get2(&self.spring, n),
                    v2::cst(self.force_reference[j]),
                );
                s_bar = v2::add(
                    s_bar,
                    [
                        e[0] * (2.0 * self.force_weight),
                        e[1] * (2.0 * self.force_weight),
                    ],
                );
                let r = Self::get2(&self.positions[na * seq..], n);
                let er = v2::sub(r, v2::cst(self.position_reference[j]));
                rb = v2::add(
                    rb,
                    [
                        er[0] * (2.0 * self.position_weight),
                        er[1] * (2.0 * self.position_weight),
                    ],
                );
            }
            for a in 0..na {
                rb = v2::add(rb, Self::get2(&self.z_bar[a * seq..], n));
            }
            // S = sum K_a p_a + A - K_tot r.
            let ks = v2::mat_t(&self.object.total_stiffness, s_bar);
            self.anchor_bar[2 * n] = s_bar[0];
            self.anchor_bar[2 * n + 1] = s_bar[1];
            v2::sub(rb, ks)
        } else {
            [T::default(); 2]
        };
        for a in 0..na {
            let mut pb = Self::lift2_or_zero(inputs.arm_price, a * seq, n);
            pb = [-pb[0], -pb[1]];
            if self.cluster.object {
                pb = v2::add(pb, v2::mat_t(&self.arms[a].stiffness, s_bar));
            }
            let x = if from_states {
                &self.states
            } else {
                &self.stage_points
            };
            let q = [x[x_offset + 4 * a], x[x_offset + 4 * a + 1]];
            let qb = T::arm_position_vjp(&self.arms[a], &self.trig[n * na + a], q, pb);
            self.stage_bar[4 * a] += qb[0];
            self.stage_bar[4 * a + 1] += qb[1];
        }
        if self.cluster.object {
            self.stage_bar[4 * na] += r_bar[0];
            self.stage_bar[4 * na + 1] += r_bar[1];
        }
    }

    /// The adjoint sweep after [`Self::forward`] with the same inputs: fills the
    /// gradient with respect to `tau_ff`, the input-position sensitivities and the anchor
    /// sensitivities (read them with the accessors).
    pub fn reverse<E: Lift<T>>(&mut self, inputs: &Inputs<'_, T, E>) {
        let na = self.cluster.arms.len();
        let nx = self.nx;
        let nf = self.fine_steps();
        let h = self.step;
        let coeff = [0.0, 0.5 * h, 0.5 * h, h];
        let weights = [h / 6.0, h / 3.0, h / 3.0, h / 6.0];
        let seq = 2 * self.samples();
        self.tau_bar.iter_mut().for_each(|v| *v = T::default());
        // The sweep assigns (does not add) every sample's input and anchor adjoints before
        // it reads them, except the inputs' at the last sample, which no stage uses; the
        // anchor's are never written without the object. Zeroing only those spares
        // writing two sequences of 88-byte duals per Hessian sweep.
        for a in 0..na {
            self.z_bar[a * seq + 8 * nf..(a + 1) * seq].fill(T::default());
        }
        // Final sample.
        self.stage_bar.iter_mut().for_each(|v| *v = T::default());
        self.sample_adjoint(inputs, 4 * nf, nf * nx, true, [T::default(); 2]);
        self.x_bar.copy_from_slice(&self.stage_bar);
        for j in (0..nf).rev() {
            let k = j / self.substeps;
            for c in 0..4 {
                for r in 0..nx {
                    self.k_bar[c * nx + r] = self.x_bar[r] * weights[c];
                }
            }
            for c in (0..4).rev() {
                let n = 4 * j + c;
                let base = (j * 4 + c) * nx;
                self.stage_bar.iter_mut().for_each(|v| *v = T::default());
                for a in 0..na {
                    let xs = four(&self.stage_points, base + 4 * a);
                    let kd = four(&self.stage_derivs, base + 4 * a);
                    let kb = four(&self.k_bar, c * nx + 4 * a);
                    let z = self.arm_input(inputs, a, n);
                    let mut xb = [T::default(); 4];
                    let mut tb = [T::default(); 2];
                    let mut zb = [T::default(); 2];
                    T::arm_derivative_vjp(
                        &self.arms[a],
                        &self.trig[n * na + a],
                        xs,
                        z,
                        kd,
                        kb,
                        &mut xb,
                        &mut tb,
                        &mut zb,
                    );
                    for r in 0..4 {
                        self.stage_bar[4 * a + r] += xb[r];
                    }
                    let ti = a * 2 * self.intervals + 2 * k;
                    self.tau_bar[ti] += tb[0];
                    self.tau_bar[ti + 1] += tb[1];
                    self.z_bar[a * seq + 2 * n] = zb[0];
                    self.z_bar[a * seq + 2 * n + 1] = zb[1];
                }
                let mut s_bar = [T::default(); 2];
                if self.cluster.object {
                    let kb: [T; 4] = std::array::from_fn(|r| self.k_bar[c * nx + 4 * na + r]);
                    let mut xb = [T::default(); 4];
                    self.object.derivative_vjp(&kb, &mut xb, &mut s_bar);
                    for r in 0..4 {
                        self.stage_bar[4 * na + r] += xb[r];
                    }
                }
                self.sample_adjoint(inputs, n, base, false, s_bar);
                // X_c = x_j + coeff_c k_{c-1}.
                for r in 0..nx {
                    let sb = self.stage_bar[r];
                    self.x_bar[r] += sb;
                    if c > 0 {
                        self.k_bar[(c - 1) * nx + r] += sb * coeff[c];
                    }
                }
            }
        }
    }

    /// Cost of the last forward pass.
    pub fn cost(&self) -> CostParts<T> {
        self.cost
    }

    /// Gradient of the objective with respect to `tau_ff` (after [`Self::reverse`]).
    pub fn gradient(&self) -> &[T] {
        &self.tau_bar
    }

    /// `dL/dz_a[n]`: sensitivity to the position entering cluster arm `a`, `2 * samples`.
    pub fn input_sensitivity(&self, a: usize) -> &[T] {
        let seq = 2 * self.samples();
        &self.z_bar[a * seq..(a + 1) * seq]
    }

    /// `dL/dA[n]`: sensitivity to the spring anchor of the object, `2 * samples`.
    pub fn anchor_sensitivity(&self) -> &[T] {
        &self.anchor_bar
    }

    /// Positions of cluster arm `a` (its end effector) at every sample, `2 * samples`.
    pub fn arm_positions(&self, a: usize) -> &[T] {
        let seq = 2 * self.samples();
        &self.positions[a * seq..(a + 1) * seq]
    }

    /// Positions of the object at every sample (empty without the object).
    pub fn object_positions(&self) -> &[T] {
        let seq = 2 * self.samples();
        let na = self.cluster.arms.len();
        if self.cluster.object {
            &self.positions[na * seq..(na + 1) * seq]
        } else {
            &[]
        }
    }

    /// Spring force on the object at every sample (`f_ext` at grid samples).
    pub fn spring_force(&self) -> &[T] {
        &self.spring
    }

    /// Grid states `x_j`, `j = 0 .. Nf`, `nx` numbers each (arms first, then the object).
    pub fn states(&self) -> &[T] {
        &self.states
    }

    /// The arm models of the cluster.
    pub fn arm_models(&self) -> &[ArmModel] {
        &self.arms
    }

    /// Motor torque of cluster arm `a` at grid point `j < Nf` (last forward pass).
    pub fn motor_torque<E: Lift<T>>(
        &self,
        inputs: &Inputs<'_, T, E>,
        a: usize,
        j: usize,
    ) -> [T; 2] {
        let k = j / self.substeps;
        let x: [T; 4] = std::array::from_fn(|r| self.states[j * self.nx + 4 * a + r]);
        let ti = a * 2 * self.intervals + 2 * k;
        self.arms[a].motor_torque(&x, [inputs.tau_ff[ti], inputs.tau_ff[ti + 1]])
    }
}
