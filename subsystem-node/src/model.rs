//! Continuous-time models of docs/model.md "The arm" and "The object", with their exact
//! vector-Jacobian products (the building blocks of the adjoint sweep).
//!
//! Arm state `x = (q1, q2, w1, w2)`, absolute link angles. With
//! `u(t) = R(alpha)(sigma sin t, cos t)`:
//!
//! ```text
//! p_e = b + l1 u(q1) + l2 u(q2),   Jac = [l1 u'(q1) | l2 u'(q2)]
//! M(q) dw/dt = B tau_ff + kp (q0 - q) - kd w + Jac^T K (z - p_e) - V(q, w) - Fr(w) - G(q)
//! ```
//!
//! (the servo's `B B^{-1}` cancels in the generalised force). Object state
//! `(r, v)`: `M_o dv/dt = S - mu_o v - M_o g e_y` with the spring force
//! `S = sum_i K_i (z_oi - r)`, which the caller forms (it is a function of the
//! interactions the object receives).

use crate::scalar::{v2, Real};

mod partials;
use crate::scenario::{ArmSpec, ObjectSpec, Scenario};

/// `B^{-1} = [[1, 1], [0, 1]]` applied to `a`.
#[inline(always)]
pub fn b_inverse<T: Real>(a: [T; 2]) -> [T; 2] {
    [a[0] + a[1], a[1]]
}

/// The trigonometric values an arm's functions need at one configuration: computed
/// once per stage point in the forward sweep and reused by the adjoint.
#[derive(Debug, Clone, Copy, Default)]
pub struct ArmTrig<T> {
    s1: T,
    c1: T,
    s2: T,
    c2: T,
    /// `sin(q1 - q2)`.
    sd: T,
    /// `cos(q1 - q2)`.
    cd: T,
}

impl<T: Real> ArmTrig<T> {
    /// The values at absolute angles `q`.
    #[inline(always)]
    pub fn new(q: [T; 2]) -> Self {
        let (s1, c1) = q[0].sin_cos();
        let (s2, c2) = q[1].sin_cos();
        Self {
            s1,
            c1,
            s2,
            c2,
            sd: s1 * c2 - c1 * s2,
            cd: c1 * c2 + s1 * s2,
        }
    }
}

/// One arm with every derived constant of docs/model.md "The arm" precomputed.
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// Base position `b`.
    pub base: [f64; 2],
    sigma: f64,
    cos_alpha: f64,
    sin_alpha: f64,
    l1: f64,
    l2: f64,
    /// `a1 = I1 + m1 k1^2 + m2 l1^2`.
    a1: f64,
    /// `a2 = I2 + m2 k2^2`.
    a2: f64,
    /// `c = m2 l1 k2`.
    c: f64,
    /// `g (m1 k1 + m2 l1)`.
    g1: f64,
    /// `g m2 k2`.
    g2: f64,
    /// Potential-energy constants for the energy check.
    gravity_mass_1: f64,
    gravity_mass_2: f64,
    links: [crate::scenario::LinkSpec; 2],
    friction: [f64; 2],
    /// Spring stiffness `K` (symmetric).
    pub stiffness: [[f64; 2]; 2],
    kp: f64,
    kd: f64,
    /// The servo's set point `q0`: the scenario's initial angles (docs/model.md "The arm"), which stay the
    /// set point in the closed loop (docs/model.md "Receding horizon") when the horizon starts elsewhere.
    pub q0: [f64; 2],
    /// The horizon's initial state `(q1, q2, w1, w2)`: the scenario's `(q0, w0)`, or a
    /// closed-loop step's measured state (docs/model.md "Receding horizon").
    pub initial: [f64; 4],
}

impl ArmModel {
    /// The model of one validated arm under gravity `g`.
    pub fn new(spec: &ArmSpec, gravity: f64) -> Self {
        let [l1s, l2s] = spec.links;
        let (sin_alpha, cos_alpha) = spec.mounting_angle.sin_cos();
        Self {
            base: spec.base,
            sigma: spec.mirror,
            cos_alpha,
            sin_alpha,
            l1: l1s.length,
            l2: l2s.length,
            a1: l1s.inertia + l1s.mass * l1s.com * l1s.com + l2s.mass * l1s.length * l1s.length,
            a2: l2s.inertia + l2s.mass * l2s.com * l2s.com,
            c: l2s.mass * l1s.length * l2s.com,
            g1: gravity * (l1s.mass * l1s.com + l2s.mass * l1s.length),
            g2: gravity * l2s.mass * l2s.com,
            gravity_mass_1: gravity * l1s.mass,
            gravity_mass_2: gravity * l2s.mass,
            links: spec.links,
            friction: spec.friction,
            stiffness: spec.stiffness,
            kp: spec.servo.kp,
            kd: spec.servo.kd,
            q0: spec.angles,
            initial: [
                spec.angles[0],
                spec.angles[1],
                spec.velocities[0],
                spec.velocities[1],
            ],
        }
    }

    /// The horizon's initial state (see [`Self::initial`]).
    pub fn initial_state(&self) -> [f64; 4] {
        self.initial
    }

    /// `u(t)` and `u'(t)` from `(sin t, cos t)`.
    #[inline(always)]
    fn unit<T: Real>(&self, s: T, c: T) -> ([T; 2], [T; 2]) {
        let (ca, sa, sg) = (self.cos_alpha, self.sin_alpha, self.sigma);
        let lx = s * sg;
        let u = [lx * ca - c * sa, lx * sa + c * ca];
        let dx = c * sg;
        let du = [dx * ca + s * sa, dx * sa - s * ca];
        (u, du)
    }

    /// End-effector position `p_e(q)`.
    #[inline(always)]
    pub fn position<T: Real>(&self, q: [T; 2]) -> [T; 2] {
        self.position_at(&ArmTrig::new(q))
    }

    /// End-effector position from precomputed trigonometric values.
    #[inline(always)]
    pub fn position_at<T: Real>(&self, t: &ArmTrig<T>) -> [T; 2] {
        let (s1, c1, s2, c2) = (t.s1, t.c1, t.s2, t.c2);
        let (u1, _) = self.unit(s1, c1);
        let (u2, _) = self.unit(s2, c2);
        [
            u1[0] * self.l1 + u2[0] * self.l2 + self.base[0],
            u1[1] * self.l1 + u2[1] * self.l2 + self.base[1],
        ]
    }

    /// `Jac(q)^T p_bar`: the adjoint of the angles from the adjoint of `p_e`.
    #[inline(always)]
    pub fn position_vjp<T: Real>(&self, q: [T; 2], p_bar: [T; 2]) -> [T; 2] {
        self.position_vjp_at(&ArmTrig::new(q), p_bar)
    }

    /// [`Self::position_vjp`] from precomputed trigonometric values.
    #[inline(always)]
    pub fn position_vjp_at<T: Real>(&self, t: &ArmTrig<T>, p_bar: [T; 2]) -> [T; 2] {
        let (s1, c1, s2, c2) = (t.s1, t.c1, t.s2, t.c2);
        let (_, du1) = self.unit(s1, c1);
        let (_, du2) = self.unit(s2, c2);
        [v2::dot(du1, p_bar) * self.l1, v2::dot(du2, p_bar) * self.l2]
    }

    /// Motor torque `tau = tau_ff + B^{-1}(kp (q0 - q) - kd w)` at state `x`.
    #[inline(always)]
    pub fn motor_torque<T: Real>(&self, x: &[T; 4], tau_ff: [T; 2]) -> [T; 2] {
        let fb = [
            (-x[0] + self.q0[0]) * self.kp - x[2] * self.kd,
            (-x[1] + self.q0[1]) * self.kp - x[3] * self.kd,
        ];
        v2::add(tau_ff, b_inverse(fb))
    }

    /// Adjoint of the motor torque: adds `tau_bar`'s contribution to `x_bar` and
    /// `tau_ff_bar`.
    #[inline(always)]
    pub fn motor_torque_vjp<T: Real>(
        &self,
        tau_bar: [T; 2],
        x_bar: &mut [T; 4],
        tau_ff_bar: &mut [T; 2],
    ) {
        tau_ff_bar[0] += tau_bar[0];
        tau_ff_bar[1] += tau_bar[1];
        // B^{-T} tau_bar = (tb0, tb0 + tb1)
        let s = [tau_bar[0], tau_bar[0] + tau_bar[1]];
        x_bar[0] -= s[0] * self.kp;
        x_bar[1] -= s[1] * self.kp;
        x_bar[2] -= s[0] * self.kd;
        x_bar[3] -= s[1] * self.kd;
    }

    /// `dx/dt = f(x, tau_ff, z)`; `z` is the object position the spring pulls toward.
    #[inline(always)]
    pub fn derivative<T: Real>(&self, x: &[T; 4], tau_ff: [T; 2], z: [T; 2]) -> [T; 4] {
        self.derivative_at(&ArmTrig::new([x[0], x[1]]), x, tau_ff, z)
    }

    /// [`Self::derivative`] with the trigonometric values of `x`'s angles precomputed.
    #[inline(always)]
    pub fn derivative_at<T: Real>(
        &self,
        t: &ArmTrig<T>,
        x: &[T; 4],
        tau_ff: [T; 2],
        z: [T; 2],
    ) -> [T; 4] {
        let (u1, du1) = self.unit(t.s1, t.c1);
        let (u2, du2) = self.unit(t.s2, t.c2);
        let (sd, cd) = (t.sd, t.cd);
        let (w1, w2) = (x[2], x[3]);
        let p = [
            u1[0] * self.l1 + u2[0] * self.l2 + self.base[0],
            u1[1] * self.l1 + u2[1] * self.l2 + self.base[1],
        ];
        let phi = v2::mat(&self.stiffness, v2::sub(z, p));
        let gy1 = du1[1];
        let gy2 = du2[1];
        let csd = sd * self.c;
        let f1 = tau_ff[0] - tau_ff[1] + (-x[0] + self.q0[0]) * self.kp - w1 * self.kd
            + v2::dot(du1, phi) * self.l1
            - csd * w2 * w2
            - w1 * self.friction[0]
            - gy1 * self.g1;
        let f2 = tau_ff[1] + (-x[1] + self.q0[1]) * self.kp - w2 * self.kd
            + v2::dot(du2, phi) * self.l2
            + csd * w1 * w1
            - w2 * self.friction[1]
            - gy2 * self.g2;
        let m12 = cd * self.c;
        let inv_det = T::cst(1.0) / (-(m12 * m12) + self.a1 * self.a2);
        let wd1 = (f1 * self.a2 - m12 * f2) * inv_det;
        let wd2 = (f2 * self.a1 - m12 * f1) * inv_det;
        [w1, w2, wd1, wd2]
    }

    /// Vector-Jacobian product of [`Self::derivative`]: given the adjoint `k_bar` of
    /// `k = f(x, tau_ff, z)` (and `k` itself), adds `k_bar^T df/dx` to `x_bar`,
    /// `k_bar^T df/dtau_ff` to `tau_bar` and `k_bar^T df/dz` to `z_bar`.
    #[inline(always)]
    pub fn derivative_vjp<T: Real>(
        &self,
        x: &[T; 4],
        z: [T; 2],
        k: &[T; 4],
        k_bar: &[T; 4],
        x_bar: &mut [T; 4],
        tau_bar: &mut [T; 2],
        z_bar: &mut [T; 2],
    ) {
        self.derivative_vjp_at(
            &ArmTrig::new([x[0], x[1]]),
            x,
            z,
            k,
            k_bar,
            x_bar,
            tau_bar,
            z_bar,
        )
    }

    /// [`Self::derivative_vjp`] with the trigonometric values precomputed.
    #[inline(always)]
    pub fn derivative_vjp_at<T: Real>(
        &self,
        t: &ArmTrig<T>,
        x: &[T; 4],
        z: [T; 2],
        k: &[T; 4],
        k_bar: &[T; 4],
        x_bar: &mut [T; 4],
        tau_bar: &mut [T; 2],
        z_bar: &mut [T; 2],
    ) {
        let (u1, du1) = self.unit(t.s1, t.c1);
        let (u2, du2) = self.unit(t.s2, t.c2);
        let (sd, cd) = (t.sd, t.cd);
        let (w1, w2) = (x[2], x[3]);
        let (wd1, wd2) = (k[2], k[3]);
        // dq/dt = w
        x_bar[2] += k_bar[0];
        x_bar[3] += k_bar[1];
        // dw/dt = M^{-1} F: lambda = M^{-1} y_bar (M symmetric).
        let m12 = cd * self.c;
        let inv_det = T::cst(1.0) / (-(m12 * m12) + self.a1 * self.a2);
        let (y1, y2) = (k_bar[2], k_bar[3]);
        let l1 = (y1 * self.a2 - m12 * y2) * inv_det;
        let l2 = (y2 * self.a1 - m12 * y1) * inv_det;
        // M_bar = -lambda wd^T; dM12/dd = -c sin d.
        let mut d_bar = sd * self.c * (l1 * wd2 + l2 * wd1);
        // Generalised torque of the motors: B^T lambda.
        tau_bar[0] += l1;
        tau_bar[1] += l2 - l1;
        // Servo feedback.
        x_bar[0] -= l1 * self.kp;
        x_bar[1] -= l2 * self.kp;
        x_bar[2] -= l1 * self.kd;
        x_bar[3] -= l2 * self.kd;
        // Spring: T = Jac^T K (z - p).
        let p = [
            u1[0] * self.l1 + u2[0] * self.l2 + self.base[0],
            u1[1] * self.l1 + u2[1] * self.l2 + self.base[1],
        ];
        let phi = v2::mat(&self.stiffness, v2::sub(z, p));
        let rho = [
            (du1[0] * l1) * self.l1 + (du2[0] * l2) * self.l2,
            (du1[1] * l1) * self.l1 + (du2[1] * l2) * self.l2,
        ];
        let k_rho = v2::mat_t(&self.stiffness, rho);
        z_bar[0] += k_rho[0];
        z_bar[1] += k_rho[1];
        // p_bar = -K rho -> q_bar -= Jac^T K rho; u'' = -u.
        x_bar[0] -= v2::dot(du1, k_rho) * self.l1 + v2::dot(u1, phi) * (l1 * self.l1);
        x_bar[1] -= v2::dot(du2, k_rho) * self.l2 + v2::dot(u2, phi) * (l2 * self.l2);
        // Coriolis: -V = (-c sd w2^2, c sd w1^2).
        let csd = sd * self.c;
        d_bar += cd * self.c * (l2 * w1 * w1 - l1 * w2 * w2);
        x_bar[2] += csd * l2 * w1 * 2.0;
        x_bar[3] -= csd * l1 * w2 * 2.0;
        // Friction.
        x_bar[2] -= l1 * self.friction[0];
        x_bar[3] -= l2 * self.friction[1];
        // Gravity: -G, G_j = g_j gy(q_j), gy' = -u_y.
        x_bar[0] += l1 * u1[1] * self.g1;
        x_bar[1] += l2 * u2[1] * self.g2;
        // d = q1 - q2.
        x_bar[0] += d_bar;
        x_bar[1] -= d_bar;
    }

    /// Mechanical energy of the arm: kinetic plus gravitational (docs/model.md "The object").
    pub fn energy<T: Real>(&self, x: &[T; 4]) -> T {
        let (s1, c1) = x[0].sin_cos();
        let (s2, c2) = x[1].sin_cos();
        let (u1, _) = self.unit(s1, c1);
        let (u2, _) = self.unit(s2, c2);
        let (_, cd) = (x[0] - x[1]).sin_cos();
        let (w1, w2) = (x[2], x[3]);
        let kinetic = (w1 * w1 * self.a1 + cd * w1 * w2 * (2.0 * self.c) + w2 * w2 * self.a2) * 0.5;
        let [ls1, ls2] = self.links;
        let c1y = u1[1] * ls1.com + self.base[1];
        let c2y = u1[1] * ls1.length + u2[1] * ls2.com + self.base[1];
        kinetic + c1y * self.gravity_mass_1 + c2y * self.gravity_mass_2
    }

    /// Motor power `tau1 w1 + tau2 (w2 - w1)` and friction loss at state `x`.
    pub fn power(&self, x: &[f64; 4], tau_ff: [f64; 2]) -> (f64, f64) {
        let tau = self.motor_torque(x, tau_ff);
        let motor = tau[0] * x[2] + tau[1] * (x[3] - x[2]);
        let friction = self.friction[0] * x[2] * x[2] + self.friction[1] * x[3] * x[3];
        (motor, friction)
    }
}

/// The object of docs/model.md "The object".
#[derive(Debug, Clone)]
pub struct ObjectModel {
    /// Mass `M_o`.
    pub mass: f64,
    /// Viscous friction `mu_o`.
    pub friction: f64,
    /// Gravity `g`.
    pub gravity: f64,
    /// Initial position.
    pub r0: [f64; 2],
    /// Initial velocity.
    pub v0: [f64; 2],
    /// `sum_i K_i` over all arms.
    pub total_stiffness: [[f64; 2]; 2],
}

impl ObjectModel {
    /// The object of a validated scenario.
    pub fn new(spec: &ObjectSpec, gravity: f64, arms: &[ArmModel]) -> Self {
        let mut total = [[0.0; 2]; 2];
        for arm in arms {
            for r in 0..2 {
                for c in 0..2 {
                    total[r][c] += arm.stiffness[r][c];
                }
            }
        }
        Self {
            mass: spec.mass,
            friction: spec.friction,
            gravity,
            r0: spec.position,
            v0: spec.velocity,
            total_stiffness: total,
        }
    }

    /// Initial state `(r0, v0)`.
    pub fn initial_state(&self) -> [f64; 4] {
        [self.r0[0], self.r0[1], self.v0[0], self.v0[1]]
    }

    /// `dx/dt` given the spring force `S` on the object.
    #[inline(always)]
    pub fn derivative<T: Real>(&self, x: &[T; 4], spring_force: [T; 2]) -> [T; 4] {
        let inv_m = 1.0 / self.mass;
        [
            x[2],
            x[3],
            (spring_force[0] - x[2] * self.friction) * inv_m,
            (spring_force[1] - x[3] * self.friction) * inv_m - self.gravity,
        ]
    }

    /// Vector-Jacobian product of [`Self::derivative`]; the spring force's adjoint is
    /// added to `force_bar`.
    #[inline(always)]
    pub fn derivative_vjp<T: Real>(
        &self,
        k_bar: &[T; 4],
        x_bar: &mut [T; 4],
        force_bar: &mut [T; 2],
    ) {
        let inv_m = 1.0 / self.mass;
        x_bar[2] += k_bar[0] - k_bar[2] * (self.friction * inv_m);
        x_bar[3] += k_bar[1] - k_bar[3] * (self.friction * inv_m);
        force_bar[0] += k_bar[2] * inv_m;
        force_bar[1] += k_bar[3] * inv_m;
    }
}

/// A reference of docs/model.md "The optimal control problem" at time `t`: `offset + amplitude sin(2 pi t / period)`,
/// componentwise.
pub fn reference_at(r: &crate::scenario::ReferenceSpec, t: f64) -> [f64; 2] {
    let ph = (2.0 * std::f64::consts::PI * t / r.period).sin();
    [
        r.offset[0] + r.amplitude[0] * ph,
        r.offset[1] + r.amplitude[1] * ph,
    ]
}

/// All models of a scenario plus the discretisation and cost data (docs/model.md "Discretisation" to "The optimal control problem").
#[derive(Debug, Clone)]
pub struct Problem {
    /// The scenario this came from.
    pub scenario: Scenario,
    /// Arms `1 .. m-1` (index 0 is arm 1).
    pub arms: Vec<ArmModel>,
    /// The object.
    pub object: ObjectModel,
    /// Control intervals `N`.
    pub intervals: usize,
    /// Substeps `s`.
    pub substeps: usize,
    /// Fine step `h = T/s`.
    pub step: f64,
    /// `w_u / s`.
    pub torque_weight: f64,
    /// `w_f / s`.
    pub force_weight: f64,
    /// `w_r / s`.
    pub position_weight: f64,
    /// `f_m(t_j)`, `j = 0 .. Nf`.
    pub force_reference: Vec<[f64; 2]>,
    /// `r_ref(t_j)`, `j = 0 .. Nf`.
    pub position_reference: Vec<[f64; 2]>,
}

impl Problem {
    /// Builds the models of a validated scenario.
    pub fn new(scenario: &Scenario) -> Self {
        let g = scenario.gravity;
        let arms: Vec<ArmModel> = scenario.arms.iter().map(|a| ArmModel::new(a, g)).collect();
        let object = ObjectModel::new(&scenario.object, g, &arms);
        let hz = scenario.horizon;
        let s = hz.substeps as f64;
        let step = hz.interval / s;
        let nf = hz.intervals * hz.substeps;
        let force_reference = (0..=nf)
            .map(|j| reference_at(&scenario.cost.force_reference, j as f64 * step))
            .collect();
        let position_reference = (0..=nf)
            .map(|j| reference_at(&scenario.cost.position_reference, j as f64 * step))
            .collect();
        Self {
            scenario: scenario.clone(),
            arms,
            object,
            intervals: hz.intervals,
            substeps: hz.substeps,
            step,
            torque_weight: scenario.cost.torque_weight / s,
            force_weight: scenario.cost.force_weight / s,
            position_weight: scenario.cost.position_weight / s,
            force_reference,
            position_reference,
        }
    }

    /// Number of fine steps `Nf = N s`.
    pub fn fine_steps(&self) -> usize {
        self.intervals * self.substeps
    }

    /// Samples of an interaction sequence, `4 Nf + 1`.
    pub fn samples(&self) -> usize {
        4 * self.fine_steps() + 1
    }

    /// Number of arms `m - 1`.
    pub fn arm_count(&self) -> usize {
        self.arms.len()
    }
}
