//! Closed-form partial derivatives of an arm's dynamics (docs/model.md "The arm"), for the
//! dual-number sweeps: the forward tangent of `f(x, tau_ff, z)` and the tangent of its
//! vector-Jacobian product, each lane a linear combination of the inputs' tangents with
//! coefficients formed once per stage point in `f64`.
//!
//! With one lane (`Dual<1>`, the tangent rounds) each function is the generic dual-number
//! code: it measured faster there than forming the partials.
//!
//! The value parts are the `f64` functions' own results, bit for bit; the tangents equal
//! the generic dual-number evaluation of [`ArmModel::derivative_at`] and
//! [`ArmModel::derivative_vjp_at`] to rounding (the tests compare both, and finite
//! differences).

use super::{ArmModel, ArmTrig};
use crate::scalar::{v2, Dual};

impl<const D: usize> ArmTrig<Dual<D>> {
    /// The value parts.
    #[inline(always)]
    fn values(&self) -> ArmTrig<f64> {
        ArmTrig {
            s1: self.s1.v,
            c1: self.c1.v,
            s2: self.s2.v,
            c2: self.c2.v,
            sd: self.sd.v,
            cd: self.cd.v,
        }
    }
}

impl<const D: usize> ArmTrig<Dual<D>> {
    /// [`ArmTrig::new`] on dual numbers: `d sin q = cos q dq`, `d sin(q1 - q2) = cos(q1 - q2)
    /// (dq1 - dq2)` (and the cosines), the values those of `f64`.
    #[inline(always)]
    pub fn new_dual(q: [Dual<D>; 2]) -> Self {
        if D == 1 {
            return ArmTrig::new(q);
        }
        let t = ArmTrig::new([q[0].v, q[1].v]);
        let mut dd = [0.0; D];
        for l in 0..D {
            dd[l] = q[0].d[l] - q[1].d[l];
        }
        let lane = scaled::<D>;
        Self {
            s1: lane(t.s1, t.c1, &q[0].d),
            c1: lane(t.c1, -t.s1, &q[0].d),
            s2: lane(t.s2, t.c2, &q[1].d),
            c2: lane(t.c2, -t.s2, &q[1].d),
            sd: lane(t.sd, t.cd, &dd),
            cd: lane(t.cd, -t.sd, &dd),
        }
    }
}

/// `v + c d eps` (plain loops: `std::array::from_fn` over the lanes measured slower here,
/// left out of line with its result copied).
#[inline(always)]
fn scaled<const D: usize>(v: f64, c: f64, d: &[f64; D]) -> Dual<D> {
    let mut out = Dual { v, d: [0.0; D] };
    for l in 0..D {
        out.d[l] = c * d[l];
    }
    out
}

#[inline(always)]
fn values<const D: usize, const N: usize>(a: &[Dual<D>; N]) -> [f64; N] {
    std::array::from_fn(|i| a[i].v)
}

impl ArmModel {
    /// `dw/dt` and its partials `d(dw/dt)/d(q1, q2, w1, w2, tau1, tau2, z1, z2)` (rows: the
    /// two accelerations) at `x`; the value is [`Self::derivative_at`]'s.
    #[inline(always)]
    pub fn derivative_partials(
        &self,
        t: &ArmTrig<f64>,
        x: &[f64; 4],
        tau_ff: [f64; 2],
        z: [f64; 2],
    ) -> ([f64; 4], [[f64; 8]; 2]) {
        let k = self.derivative_at(t, x, tau_ff, z);
        let (u1, du1) = self.unit(t.s1, t.c1);
        let (u2, du2) = self.unit(t.s2, t.c2);
        let (w1, w2) = (x[2], x[3]);
        let (wd1, wd2) = (k[2], k[3]);
        let p = [
            u1[0] * self.l1 + u2[0] * self.l2 + self.base[0],
            u1[1] * self.l1 + u2[1] * self.l2 + self.base[1],
        ];
        let phi = v2::mat(&self.stiffness, v2::sub(z, p));
        // K u'_j and u'_i . K u'_j.
        let kd1 = v2::mat(&self.stiffness, du1);
        let kd2 = v2::mat(&self.stiffness, du2);
        let kt1 = v2::mat_t(&self.stiffness, du1);
        let kt2 = v2::mat_t(&self.stiffness, du2);
        let csd = self.c * t.sd;
        let ccd = self.c * t.cd;
        // dF/dv, v = (q1, q2, w1, w2, tau1, tau2, z1, z2).
        let mut df = [[0.0; 8]; 2];
        df[0][0] = -self.kp
            - self.l1 * v2::dot(u1, phi)
            - self.l1 * self.l1 * v2::dot(du1, kd1)
            - ccd * w2 * w2
            + self.g1 * u1[1];
        df[0][1] = -self.l1 * self.l2 * v2::dot(du1, kd2) + ccd * w2 * w2;
        df[0][2] = -self.kd - self.friction[0];
        df[0][3] = -2.0 * csd * w2;
        df[0][4] = 1.0;
        df[0][5] = -1.0;
        df[0][6] = self.l1 * kt1[0];
        df[0][7] = self.l1 * kt1[1];
        df[1][0] = -self.l1 * self.l2 * v2::dot(du2, kd1) + ccd * w1 * w1;
        df[1][1] = -self.kp
            - self.l2 * v2::dot(u2, phi)
            - self.l2 * self.l2 * v2::dot(du2, kd2)
            - ccd * w1 * w1
            + self.g2 * u2[1];
        df[1][2] = 2.0 * csd * w1;
        df[1][3] = -self.kd - self.friction[1];
        df[1][4] = 0.0;
        df[1][5] = 1.0;
        df[1][6] = self.l2 * kt2[0];
        df[1][7] = self.l2 * kt2[1];
        // dM/dq1 = -dM/dq2 = [[0, -c sd], [-c sd, 0]]: -dM/dq1 wd = c sd (wd2, wd1).
        df[0][0] += csd * wd2;
        df[1][0] += csd * wd1;
        df[0][1] -= csd * wd2;
        df[1][1] -= csd * wd1;
        let inv_det = 1.0 / (self.a1 * self.a2 - ccd * ccd);
        let mut jac = [[0.0; 8]; 2];
        for j in 0..8 {
            jac[0][j] = (self.a2 * df[0][j] - ccd * df[1][j]) * inv_det;
            jac[1][j] = (self.a1 * df[1][j] - ccd * df[0][j]) * inv_det;
        }
        (k, jac)
    }

    /// [`Self::position_at`] on dual numbers: `dp = l1 u'(q1) dq1 + l2 u'(q2) dq2`.
    #[inline(always)]
    pub fn position_dual<const D: usize>(
        &self,
        t: &ArmTrig<Dual<D>>,
        q: [Dual<D>; 2],
    ) -> [Dual<D>; 2] {
        if D == 1 {
            return self.position_at(t);
        }
        let tv = t.values();
        let p = self.position_at(&tv);
        let (_, du1) = self.unit(tv.s1, tv.c1);
        let (_, du2) = self.unit(tv.s2, tv.c2);
        let mut out = [
            Dual {
                v: p[0],
                d: [0.0; D],
            },
            Dual {
                v: p[1],
                d: [0.0; D],
            },
        ];
        for (r, o) in out.iter_mut().enumerate() {
            let (c1, c2) = (self.l1 * du1[r], self.l2 * du2[r]);
            for l in 0..D {
                o.d[l] = c1 * q[0].d[l] + c2 * q[1].d[l];
            }
        }
        out
    }

    /// [`Self::position_vjp_at`] on dual numbers: `d(l_j u'(q_j) . p_bar) = l_j (u'(q_j)
    /// . dp_bar - u(q_j) . p_bar dq_j)`.
    #[inline(always)]
    pub fn position_vjp_dual<const D: usize>(
        &self,
        t: &ArmTrig<Dual<D>>,
        q: [Dual<D>; 2],
        p_bar: [Dual<D>; 2],
    ) -> [Dual<D>; 2] {
        if D == 1 {
            return self.position_vjp_at(t, p_bar);
        }
        let tv = t.values();
        let pb = values(&p_bar);
        let qb = self.position_vjp_at(&tv, pb);
        let (u1, du1) = self.unit(tv.s1, tv.c1);
        let (u2, du2) = self.unit(tv.s2, tv.c2);
        let ls = [self.l1, self.l2];
        let (u, du) = ([u1, u2], [du1, du2]);
        let mut out = [
            Dual {
                v: qb[0],
                d: [0.0; D],
            },
            Dual {
                v: qb[1],
                d: [0.0; D],
            },
        ];
        for (j, o) in out.iter_mut().enumerate() {
            let curvature = v2::dot(u[j], pb);
            for l in 0..D {
                o.d[l] = ls[j]
                    * (du[j][0] * p_bar[0].d[l] + du[j][1] * p_bar[1].d[l] - curvature * q[j].d[l]);
            }
        }
        out
    }

    /// [`Self::derivative_at`] on dual numbers from [`Self::derivative_partials`].
    #[inline(always)]
    pub fn derivative_dual<const D: usize>(
        &self,
        t: &ArmTrig<Dual<D>>,
        x: &[Dual<D>; 4],
        tau_ff: [Dual<D>; 2],
        z: [Dual<D>; 2],
    ) -> [Dual<D>; 4] {
        if D == 1 {
            return self.derivative_at(t, x, tau_ff, z);
        }
        let (k, jac) =
            self.derivative_partials(&t.values(), &values(x), values(&tau_ff), values(&z));
        let inputs = [
            &x[0], &x[1], &x[2], &x[3], &tau_ff[0], &tau_ff[1], &z[0], &z[1],
        ];
        let mut out = [
            Dual { v: k[0], d: x[2].d },
            Dual { v: k[1], d: x[3].d },
            Dual {
                v: k[2],
                d: [0.0; D],
            },
            Dual {
                v: k[3],
                d: [0.0; D],
            },
        ];
        for (row, o) in jac.iter().zip(&mut out[2..]) {
            for (&c, input) in row.iter().zip(&inputs) {
                if c != 0.0 {
                    for l in 0..D {
                        o.d[l] += c * input.d[l];
                    }
                }
            }
        }
        out
    }

    /// [`Self::derivative_vjp_at`] on dual numbers: the value parts from the `f64`
    /// product, the tangents from its hand-derived directional derivative along the
    /// tangents of `x`, `z`, `k` and `k_bar`.
    #[inline(always)]
    pub fn derivative_vjp_dual<const D: usize>(
        &self,
        t: &ArmTrig<Dual<D>>,
        x: &[Dual<D>; 4],
        z: [Dual<D>; 2],
        k: &[Dual<D>; 4],
        k_bar: &[Dual<D>; 4],
        x_bar: &mut [Dual<D>; 4],
        tau_bar: &mut [Dual<D>; 2],
        z_bar: &mut [Dual<D>; 2],
    ) {
        if D == 1 {
            return self.derivative_vjp_at(t, x, z, k, k_bar, x_bar, tau_bar, z_bar);
        }
        let tv = t.values();
        let (xv, zv, kv, kbv) = (values(x), values(&z), values(k), values(k_bar));
        let mut xbv = values(x_bar);
        let mut tbv = values(tau_bar);
        let mut zbv = values(z_bar);
        self.derivative_vjp_at(&tv, &xv, zv, &kv, &kbv, &mut xbv, &mut tbv, &mut zbv);
        for (o, v) in x_bar.iter_mut().zip(xbv) {
            o.v = v;
        }
        for (o, v) in tau_bar.iter_mut().zip(tbv) {
            o.v = v;
        }
        for (o, v) in z_bar.iter_mut().zip(zbv) {
            o.v = v;
        }
        let c = SecondOrder::new(self, &tv, &xv, zv, &kv, &kbv);
        for l in 0..D {
            let lane = c.tangent(
                self,
                [
                    x[0].d[l],
                    x[1].d[l],
                    x[2].d[l],
                    x[3].d[l],
                    z[0].d[l],
                    z[1].d[l],
                    k[2].d[l],
                    k[3].d[l],
                    k_bar[0].d[l],
                    k_bar[1].d[l],
                    k_bar[2].d[l],
                    k_bar[3].d[l],
                ],
            );
            for r in 0..4 {
                x_bar[r].d[l] += lane.x_bar[r];
            }
            for r in 0..2 {
                tau_bar[r].d[l] += lane.tau_bar[r];
                z_bar[r].d[l] += lane.z_bar[r];
            }
        }
    }
}

/// The directional derivative of the vector-Jacobian product along one lane.
#[derive(Debug, Clone, Copy)]
struct Lane {
    x_bar: [f64; 4],
    tau_bar: [f64; 2],
    z_bar: [f64; 2],
}

/// The values at one stage point that every lane's tangent of the vector-Jacobian product
/// reuses.
#[derive(Debug, Clone, Copy)]
struct SecondOrder {
    u: [[f64; 2]; 2],
    du: [[f64; 2]; 2],
    w: [f64; 2],
    wd: [f64; 2],
    lambda: [f64; 2],
    csd: f64,
    ccd: f64,
    inv_det: f64,
    /// `u_j . K^T rho`, `u'_j . phi`, `u_j . phi`.
    u_krho: [f64; 2],
    du_phi: [f64; 2],
    u_phi: [f64; 2],
}

impl SecondOrder {
    #[inline(always)]
    fn new(
        arm: &ArmModel,
        t: &ArmTrig<f64>,
        x: &[f64; 4],
        z: [f64; 2],
        k: &[f64; 4],
        k_bar: &[f64; 4],
    ) -> Self {
        let (u1, du1) = arm.unit(t.s1, t.c1);
        let (u2, du2) = arm.unit(t.s2, t.c2);
        let ccd = t.cd * arm.c;
        let inv_det = 1.0 / (arm.a1 * arm.a2 - ccd * ccd);
        let (y1, y2) = (k_bar[2], k_bar[3]);
        let lambda = [
            (y1 * arm.a2 - ccd * y2) * inv_det,
            (y2 * arm.a1 - ccd * y1) * inv_det,
        ];
        let p = [
            u1[0] * arm.l1 + u2[0] * arm.l2 + arm.base[0],
            u1[1] * arm.l1 + u2[1] * arm.l2 + arm.base[1],
        ];
        let phi = v2::mat(&arm.stiffness, v2::sub(z, p));
        let rho = [
            du1[0] * lambda[0] * arm.l1 + du2[0] * lambda[1] * arm.l2,
            du1[1] * lambda[0] * arm.l1 + du2[1] * lambda[1] * arm.l2,
        ];
        let k_rho = v2::mat_t(&arm.stiffness, rho);
        Self {
            u: [u1, u2],
            du: [du1, du2],
            w: [x[2], x[3]],
            wd: [k[2], k[3]],
            lambda,
            csd: t.sd * arm.c,
            ccd,
            inv_det,
            u_krho: [v2::dot(u1, k_rho), v2::dot(u2, k_rho)],
            du_phi: [v2::dot(du1, phi), v2::dot(du2, phi)],
            u_phi: [v2::dot(u1, phi), v2::dot(u2, phi)],
        }
    }

    /// The tangent of the product along `(dq1, dq2, dw1, dw2, dz1, dz2, dwd1, dwd2,
    /// dk_bar1 .. dk_bar4)`.
    #[inline(always)]
    fn tangent(&self, arm: &ArmModel, d: [f64; 12]) -> Lane {
        let [dq1, dq2, dw1, dw2, dz1, dz2, dwd1, dwd2, dy0, dy1, dy_1, dy_2] = d;
        let dq = [dq1, dq2];
        let (csd, ccd) = (self.csd, self.ccd);
        let [l1, l2] = self.lambda;
        let [w1, w2] = self.w;
        let [wd1, wd2] = self.wd;
        let dd = dq1 - dq2;
        // M dlambda = dy - dM lambda, dM = -c sd dd [[0, 1], [1, 0]].
        let r1 = dy_1 + csd * dd * l2;
        let r2 = dy_2 + csd * dd * l1;
        let dl1 = (r1 * arm.a2 - ccd * r2) * self.inv_det;
        let dl2 = (r2 * arm.a1 - ccd * r1) * self.inv_det;
        let dl = [dl1, dl2];
        let mut out = Lane {
            x_bar: [0.0; 4],
            tau_bar: [dl1, dl2 - dl1],
            z_bar: [0.0; 2],
        };
        // d_bar = c sd (l1 wd2 + l2 wd1) + c cd (l2 w1^2 - l1 w2^2).
        let dd_bar = ccd * dd * (l1 * wd2 + l2 * wd1)
            + csd * (dl1 * wd2 + l1 * dwd2 + dl2 * wd1 + l2 * dwd1)
            - csd * dd * (l2 * w1 * w1 - l1 * w2 * w2)
            + ccd * (dl2 * w1 * w1 + 2.0 * l2 * w1 * dw1 - dl1 * w2 * w2 - 2.0 * l1 * w2 * dw2);
        // Spring: p, phi = K (z - p), rho = Jac lambda, K^T rho.
        let ls = [arm.l1, arm.l2];
        let dp = [
            ls[0] * self.du[0][0] * dq1 + ls[1] * self.du[1][0] * dq2,
            ls[0] * self.du[0][1] * dq1 + ls[1] * self.du[1][1] * dq2,
        ];
        let dphi = v2::mat(&arm.stiffness, [dz1 - dp[0], dz2 - dp[1]]);
        let mut drho = [0.0; 2];
        for j in 0..2 {
            for r in 0..2 {
                drho[r] += ls[j] * (dl[j] * self.du[j][r] - self.lambda[j] * self.u[j][r] * dq[j]);
            }
        }
        let dk_rho = v2::mat_t(&arm.stiffness, drho);
        out.z_bar = dk_rho;
        let gravity = [arm.g1, arm.g2];
        for j in 0..2 {
            let spring = -dq[j] * self.u_krho[j]
                + v2::dot(self.du[j], dk_rho)
                + dl[j] * self.u_phi[j]
                + self.lambda[j] * (dq[j] * self.du_phi[j] + v2::dot(self.u[j], dphi));
            out.x_bar[j] = -dl[j] * arm.kp - ls[j] * spring
                + gravity[j] * (dl[j] * self.u[j][1] + self.lambda[j] * self.du[j][1] * dq[j]);
        }
        out.x_bar[0] += dd_bar;
        out.x_bar[1] -= dd_bar;
        out.x_bar[2] = dy0 - dl1 * (arm.kd + arm.friction[0])
            + 2.0 * (ccd * dd * l2 * w1 + csd * dl2 * w1 + csd * l2 * dw1);
        out.x_bar[3] = dy1
            - dl2 * (arm.kd + arm.friction[1])
            - 2.0 * (ccd * dd * l1 * w2 + csd * dl1 * w2 + csd * l1 * dw2);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Problem;
    use crate::scalar::Real;
    use crate::scenario::builtin;

    type D3 = Dual<3>;

    /// A deterministic sequence in `[-1, 1)`.
    struct Numbers(u64);
    impl Numbers {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
        fn array<const N: usize>(&mut self, scale: f64) -> [f64; N] {
            std::array::from_fn(|_| scale * self.next())
        }
        fn duals<const N: usize>(&mut self, scale: f64) -> [D3; N] {
            std::array::from_fn(|_| D3 {
                v: scale * self.next(),
                d: self.array(1.0),
            })
        }
    }

    /// Both arms of the servo scenario and the open-loop arm of the paper's.
    fn arms() -> Vec<ArmModel> {
        ["dual-arm", "dual-arm-paper", "ring-3"]
            .iter()
            .flat_map(|n| Problem::new(&builtin(n).unwrap()).arms)
            .collect()
    }

    /// A state, torques and an object position near the arm's working point.
    fn point(arm: &ArmModel, n: &mut Numbers) -> ([f64; 4], [f64; 2], [f64; 2]) {
        let x0 = arm.initial_state();
        let d: [f64; 4] = n.array(0.5);
        let x = std::array::from_fn(|r| x0[r] + d[r] * if r < 2 { 1.0 } else { 4.0 });
        let p = arm.position(arm.q0);
        let dz: [f64; 2] = n.array(0.05);
        (x, n.array(20.0), [p[0] + dz[0], p[1] + dz[1]])
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn trigonometry_and_positions_match_generic_duals() {
        let mut n = Numbers(5);
        for arm in arms() {
            for _ in 0..20 {
                let q: [D3; 2] = n.duals(3.0);
                let pb: [D3; 2] = n.duals(2.0);
                let closed = ArmTrig::new_dual(q);
                let generic = ArmTrig::new(q);
                let pairs = [
                    (closed.s1, generic.s1),
                    (closed.c1, generic.c1),
                    (closed.s2, generic.s2),
                    (closed.c2, generic.c2),
                    (closed.sd, generic.sd),
                    (closed.cd, generic.cd),
                ];
                let (p, pg) = (arm.position_dual(&closed, q), arm.position_at(&generic));
                let (v, vg) = (
                    arm.position_vjp_dual(&closed, q, pb),
                    arm.position_vjp_at(&generic, pb),
                );
                let all = pairs.iter().copied().chain([
                    (p[0], pg[0]),
                    (p[1], pg[1]),
                    (v[0], vg[0]),
                    (v[1], vg[1]),
                ]);
                for (i, (c, g)) in all.enumerate() {
                    assert_eq!(c.v, g.v, "value of quantity {i}");
                    for l in 0..3 {
                        assert!(
                            close(c.d[l], g.d[l], 1e-13),
                            "tangent {l} of quantity {i}: closed form {} against duals {}",
                            c.d[l],
                            g.d[l]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn position_tangents_match_finite_differences() {
        let mut n = Numbers(6);
        for arm in arms() {
            for _ in 0..20 {
                let q: [f64; 2] = n.array(3.0);
                let pb: [f64; 2] = n.array(2.0);
                let dv: [f64; 4] = n.array(1.0);
                let dual = |v: f64, l: usize| D3 {
                    v,
                    d: [dv[l], 0.0, 0.0],
                };
                let qd = [dual(q[0], 0), dual(q[1], 1)];
                let pbd = [dual(pb[0], 2), dual(pb[1], 3)];
                let t = ArmTrig::new_dual(qd);
                let (p, v) = (
                    arm.position_dual(&t, qd),
                    arm.position_vjp_dual(&t, qd, pbd),
                );
                let h = 1e-6;
                let at = |s: f64| {
                    let q = [q[0] + s * dv[0], q[1] + s * dv[1]];
                    let pb = [pb[0] + s * dv[2], pb[1] + s * dv[3]];
                    let (p, v) = (arm.position(q), arm.position_vjp(q, pb));
                    [p[0], p[1], v[0], v[1]]
                };
                let (plus, minus) = (at(h), at(-h));
                for (i, c) in [p[0], p[1], v[0], v[1]].iter().enumerate() {
                    let fd = (plus[i] - minus[i]) / (2.0 * h);
                    assert!(
                        close(c.d[0], fd, 1e-7),
                        "tangent of quantity {i}: closed form {} against finite differences {fd}",
                        c.d[0]
                    );
                }
            }
        }
    }

    #[test]
    fn dynamics_partials_match_finite_differences() {
        let mut n = Numbers(1);
        for arm in arms() {
            for _ in 0..20 {
                let (x, tau, z) = point(&arm, &mut n);
                let (k, jac) = arm.derivative_partials(&ArmTrig::new([x[0], x[1]]), &x, tau, z);
                assert_eq!(k, arm.derivative(&x, tau, z));
                let v: [f64; 8] = [x[0], x[1], x[2], x[3], tau[0], tau[1], z[0], z[1]];
                for j in 0..8 {
                    let h = 1e-6 * (1.0 + v[j].abs());
                    let at = |s: f64| {
                        let mut w = v;
                        w[j] += s;
                        arm.derivative(&[w[0], w[1], w[2], w[3]], [w[4], w[5]], [w[6], w[7]])
                    };
                    let (kp, km) = (at(h), at(-h));
                    for i in 0..2 {
                        let fd = (kp[2 + i] - km[2 + i]) / (2.0 * h);
                        assert!(
                            close(jac[i][j], fd, 1e-6),
                            "d wd{i} / d v{j}: closed form {} against finite differences {fd}",
                            jac[i][j]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn dynamics_tangent_matches_generic_duals() {
        let mut n = Numbers(2);
        for arm in arms() {
            for _ in 0..20 {
                let x: [D3; 4] = n.duals(2.0);
                let (tau, z): ([D3; 2], [D3; 2]) = (n.duals(20.0), n.duals(1.0));
                let t = ArmTrig::new([x[0], x[1]]);
                let closed = arm.derivative_dual(&t, &x, tau, z);
                let generic = arm.derivative_at(&t, &x, tau, z);
                for r in 0..4 {
                    assert_eq!(closed[r].v, generic[r].v, "value of k{r}");
                    for l in 0..3 {
                        assert!(
                            close(closed[r].d[l], generic[r].d[l], 1e-12),
                            "tangent {l} of k{r}: closed form {} against duals {}",
                            closed[r].d[l],
                            generic[r].d[l]
                        );
                    }
                }
            }
        }
    }

    /// The accumulated outputs of the `f64` product.
    fn vjp(arm: &ArmModel, x: &[f64; 4], tau: [f64; 2], z: [f64; 2], kb: &[f64; 4]) -> [f64; 8] {
        let k = arm.derivative(x, tau, z);
        let (mut xb, mut tb, mut zb) = ([0.0; 4], [0.0; 2], [0.0; 2]);
        arm.derivative_vjp(x, z, &k, kb, &mut xb, &mut tb, &mut zb);
        [xb[0], xb[1], xb[2], xb[3], tb[0], tb[1], zb[0], zb[1]]
    }

    #[test]
    fn product_tangent_matches_finite_differences() {
        let mut n = Numbers(3);
        for arm in arms() {
            for _ in 0..20 {
                let (x, tau, z) = point(&arm, &mut n);
                let kb: [f64; 4] = n.array(3.0);
                // One direction in (x, tau, z, k_bar); k moves with them.
                let dv: [f64; 12] = n.array(1.0);
                let dual = |v: f64, l: usize| D3 {
                    v,
                    d: [dv[l], 0.0, 0.0],
                };
                let xd: [D3; 4] = std::array::from_fn(|r| dual(x[r], r));
                let td = [dual(tau[0], 4), dual(tau[1], 5)];
                let zd = [dual(z[0], 6), dual(z[1], 7)];
                let kbd: [D3; 4] = std::array::from_fn(|r| dual(kb[r], 8 + r));
                let t = ArmTrig::new([xd[0], xd[1]]);
                let k = arm.derivative_at(&t, &xd, td, zd);
                let (mut xb, mut tb, mut zb) =
                    ([D3::cst(0.0); 4], [D3::cst(0.0); 2], [D3::cst(0.0); 2]);
                arm.derivative_vjp_dual(&t, &xd, zd, &k, &kbd, &mut xb, &mut tb, &mut zb);
                let h = 1e-6;
                let at = |s: f64| {
                    let x: [f64; 4] = std::array::from_fn(|r| x[r] + s * dv[r]);
                    let kb: [f64; 4] = std::array::from_fn(|r| kb[r] + s * dv[8 + r]);
                    vjp(
                        &arm,
                        &x,
                        [tau[0] + s * dv[4], tau[1] + s * dv[5]],
                        [z[0] + s * dv[6], z[1] + s * dv[7]],
                        &kb,
                    )
                };
                let (plus, minus) = (at(h), at(-h));
                let closed = [xb[0], xb[1], xb[2], xb[3], tb[0], tb[1], zb[0], zb[1]];
                assert_eq!(closed.map(|v| v.v), vjp(&arm, &x, tau, z, &kb));
                for i in 0..8 {
                    let fd = (plus[i] - minus[i]) / (2.0 * h);
                    assert!(
                        close(closed[i].d[0], fd, 1e-6),
                        "tangent of output {i}: closed form {} against finite differences {fd}",
                        closed[i].d[0]
                    );
                }
            }
        }
    }

    #[test]
    fn product_tangent_matches_generic_duals() {
        let mut n = Numbers(4);
        for arm in arms() {
            for _ in 0..20 {
                let x: [D3; 4] = n.duals(2.0);
                let z: [D3; 2] = n.duals(1.0);
                let k: [D3; 4] = n.duals(10.0);
                let kb: [D3; 4] = n.duals(3.0);
                let t = ArmTrig::new([x[0], x[1]]);
                // Outputs that already hold something: the product adds to them.
                let (xb0, tb0, zb0): ([D3; 4], [D3; 2], [D3; 2]) =
                    (n.duals(1.0), n.duals(1.0), n.duals(1.0));
                let (mut xa, mut ta, mut za) = (xb0, tb0, zb0);
                arm.derivative_vjp_dual(&t, &x, z, &k, &kb, &mut xa, &mut ta, &mut za);
                let (mut xg, mut tg, mut zg) = (xb0, tb0, zb0);
                arm.derivative_vjp_at(&t, &x, z, &k, &kb, &mut xg, &mut tg, &mut zg);
                let closed = [xa[0], xa[1], xa[2], xa[3], ta[0], ta[1], za[0], za[1]];
                let generic = [xg[0], xg[1], xg[2], xg[3], tg[0], tg[1], zg[0], zg[1]];
                for i in 0..8 {
                    assert_eq!(closed[i].v, generic[i].v, "value of output {i}");
                    for l in 0..3 {
                        assert!(
                            close(closed[i].d[l], generic[i].d[l], 1e-12),
                            "tangent {l} of output {i}: closed form {} against duals {}",
                            closed[i].d[l],
                            generic[i].d[l]
                        );
                    }
                }
            }
        }
    }
}
