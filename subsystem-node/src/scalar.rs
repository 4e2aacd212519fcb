//! The scalar the model is written in.
//!
//! Every model function and the whole adjoint sweep are generic over [`Real`], so the
//! same code runs on `f64` (values, gradients, prices) and on forward-mode dual numbers
//! [`Dual`] (directional derivatives of those: exact Hessian columns of a local
//! problem, exact Jacobian-vector products of a local solve). Nothing is approximated by
//! finite differences.

use std::fmt::Debug;

use crate::model::{ArmModel, ArmTrig};
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real number type: `f64` or a dual number over it.
pub trait Real:
    Copy
    + Debug
    + Default
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign<f64>
    + 'static
{
    /// A constant (zero derivative part).
    fn cst(value: f64) -> Self;
    /// The value part.
    fn re(self) -> f64;
    /// `(sin self, cos self)`.
    fn sin_cos(self) -> (Self, Self);

    /// [`ArmTrig::new`] as the sweeps evaluate it on this scalar (see
    /// [`Real::arm_derivative`]).
    #[inline(always)]
    fn arm_trig(q: [Self; 2]) -> ArmTrig<Self> {
        ArmTrig::new(q)
    }

    /// [`ArmModel::position_at`] as the sweeps evaluate it on this scalar; `q` are the
    /// angles `t` was formed from (see [`Real::arm_derivative`]).
    #[inline(always)]
    fn arm_position(arm: &ArmModel, t: &ArmTrig<Self>, q: [Self; 2]) -> [Self; 2] {
        let _ = q;
        arm.position_at(t)
    }

    /// [`ArmModel::position_vjp_at`] as the sweeps evaluate it on this scalar; `q` are
    /// the angles `t` was formed from (see [`Real::arm_derivative`]).
    #[inline(always)]
    fn arm_position_vjp(
        arm: &ArmModel,
        t: &ArmTrig<Self>,
        q: [Self; 2],
        p_bar: [Self; 2],
    ) -> [Self; 2] {
        let _ = q;
        arm.position_vjp_at(t, p_bar)
    }

    /// [`ArmModel::derivative_at`] as the sweeps evaluate it on this scalar: the generic
    /// code on `f64`, the closed-form partials on [`Dual`].
    #[inline(always)]
    fn arm_derivative(
        arm: &ArmModel,
        t: &ArmTrig<Self>,
        x: &[Self; 4],
        tau_ff: [Self; 2],
        z: [Self; 2],
    ) -> [Self; 4] {
        arm.derivative_at(t, x, tau_ff, z)
    }

    /// [`ArmModel::derivative_vjp_at`] as the sweeps evaluate it on this scalar (see
    /// [`Real::arm_derivative`]).
    #[inline(always)]
    fn arm_derivative_vjp(
        arm: &ArmModel,
        t: &ArmTrig<Self>,
        x: &[Self; 4],
        z: [Self; 2],
        k: &[Self; 4],
        k_bar: &[Self; 4],
        x_bar: &mut [Self; 4],
        tau_bar: &mut [Self; 2],
        z_bar: &mut [Self; 2],
    ) {
        arm.derivative_vjp_at(t, x, z, k, k_bar, x_bar, tau_bar, z_bar)
    }
}

impl Real for f64 {
    #[inline(always)]
    fn cst(value: f64) -> Self {
        value
    }
    #[inline(always)]
    fn re(self) -> f64 {
        self
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        f64::sin_cos(self)
    }
}

/// A number that enters a sweep on scalar `T`: `T` itself, or an `f64` constant of a dual
/// sweep (the exogenous inputs of a Hessian's sweeps have no tangent, and reading them as
/// `f64` spares writing and reading 88-byte duals where 8 bytes do).
pub trait Lift<T>: Copy {
    /// The number as a `T` (a constant if it is an `f64`).
    fn lift(self) -> T;
}

impl<T: Real> Lift<T> for T {
    #[inline(always)]
    fn lift(self) -> T {
        self
    }
}

impl<const D: usize> Lift<Dual<D>> for f64 {
    #[inline(always)]
    fn lift(self) -> Dual<D> {
        Dual::cst(self)
    }
}

/// A forward-mode dual number with `D` tangent directions: `v + sum_k d[k] eps_k`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dual<const D: usize> {
    /// Value.
    pub v: f64,
    /// Tangents, one per direction.
    pub d: [f64; D],
}

impl<const D: usize> Default for Dual<D> {
    #[inline(always)]
    fn default() -> Self {
        Self {
            v: 0.0,
            d: [0.0; D],
        }
    }
}

impl<const D: usize> Dual<D> {
    /// A variable with value `v` and tangent `e_k` (unit in direction `k`).
    pub fn var(v: f64, k: usize) -> Self {
        let mut d = [0.0; D];
        d[k] = 1.0;
        Self { v, d }
    }
}

impl<const D: usize> Add for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: Self) -> Self {
        self.v += o.v;
        for k in 0..D {
            self.d[k] += o.d[k];
        }
        self
    }
}
impl<const D: usize> Sub for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: Self) -> Self {
        self.v -= o.v;
        for k in 0..D {
            self.d[k] -= o.d[k];
        }
        self
    }
}
impl<const D: usize> Mul for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        let mut d = [0.0; D];
        for k in 0..D {
            d[k] = self.d[k] * o.v + self.v * o.d[k];
        }
        Self { v: self.v * o.v, d }
    }
}
impl<const D: usize> Div for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        let inv = 1.0 / o.v;
        let v = self.v * inv;
        let mut d = [0.0; D];
        for k in 0..D {
            d[k] = (self.d[k] - v * o.d[k]) * inv;
        }
        Self { v, d }
    }
}
impl<const D: usize> Neg for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn neg(mut self) -> Self {
        self.v = -self.v;
        for k in 0..D {
            self.d[k] = -self.d[k];
        }
        self
    }
}
impl<const D: usize> Add<f64> for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: f64) -> Self {
        self.v += o;
        self
    }
}
impl<const D: usize> Sub<f64> for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: f64) -> Self {
        self.v -= o;
        self
    }
}
impl<const D: usize> Mul<f64> for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn mul(mut self, o: f64) -> Self {
        self.v *= o;
        for k in 0..D {
            self.d[k] *= o;
        }
        self
    }
}
impl<const D: usize> Div<f64> for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: f64) -> Self {
        self * (1.0 / o)
    }
}
impl<const D: usize> AddAssign for Dual<D> {
    #[inline(always)]
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}
impl<const D: usize> SubAssign for Dual<D> {
    #[inline(always)]
    fn sub_assign(&mut self, o: Self) {
        *self = *self - o;
    }
}
impl<const D: usize> MulAssign<f64> for Dual<D> {
    #[inline(always)]
    fn mul_assign(&mut self, o: f64) {
        *self = *self * o;
    }
}

impl<const D: usize> Real for Dual<D> {
    #[inline(always)]
    fn cst(value: f64) -> Self {
        Self {
            v: value,
            d: [0.0; D],
        }
    }
    #[inline(always)]
    fn re(self) -> f64 {
        self.v
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        let (s, c) = self.v.sin_cos();
        let mut ds = [0.0; D];
        let mut dc = [0.0; D];
        for k in 0..D {
            ds[k] = c * self.d[k];
            dc[k] = -s * self.d[k];
        }
        (Self { v: s, d: ds }, Self { v: c, d: dc })
    }
    #[inline(always)]
    fn arm_trig(q: [Self; 2]) -> ArmTrig<Self> {
        ArmTrig::new_dual(q)
    }
    #[inline(always)]
    fn arm_position(arm: &ArmModel, t: &ArmTrig<Self>, q: [Self; 2]) -> [Self; 2] {
        arm.position_dual(t, q)
    }
    #[inline(always)]
    fn arm_position_vjp(
        arm: &ArmModel,
        t: &ArmTrig<Self>,
        q: [Self; 2],
        p_bar: [Self; 2],
    ) -> [Self; 2] {
        arm.position_vjp_dual(t, q, p_bar)
    }
    #[inline(always)]
    fn arm_derivative(
        arm: &ArmModel,
        t: &ArmTrig<Self>,
        x: &[Self; 4],
        tau_ff: [Self; 2],
        z: [Self; 2],
    ) -> [Self; 4] {
        arm.derivative_dual(t, x, tau_ff, z)
    }
    #[inline(always)]
    fn arm_derivative_vjp(
        arm: &ArmModel,
        t: &ArmTrig<Self>,
        x: &[Self; 4],
        z: [Self; 2],
        k: &[Self; 4],
        k_bar: &[Self; 4],
        x_bar: &mut [Self; 4],
        tau_bar: &mut [Self; 2],
        z_bar: &mut [Self; 2],
    ) {
        arm.derivative_vjp_dual(t, x, z, k, k_bar, x_bar, tau_bar, z_bar)
    }
}

/// 2-vector helpers on `[T; 2]`.
pub(crate) mod v2 {
    use super::Real;

    #[inline(always)]
    pub fn add<T: Real>(a: [T; 2], b: [T; 2]) -> [T; 2] {
        [a[0] + b[0], a[1] + b[1]]
    }
    #[inline(always)]
    pub fn sub<T: Real>(a: [T; 2], b: [T; 2]) -> [T; 2] {
        [a[0] - b[0], a[1] - b[1]]
    }
    #[inline(always)]
    pub fn dot<T: Real>(a: [T; 2], b: [T; 2]) -> T {
        a[0] * b[0] + a[1] * b[1]
    }
    /// `K * a` with a constant (symmetric) matrix `K`.
    #[inline(always)]
    pub fn mat<T: Real>(k: &[[f64; 2]; 2], a: [T; 2]) -> [T; 2] {
        [
            a[0] * k[0][0] + a[1] * k[0][1],
            a[0] * k[1][0] + a[1] * k[1][1],
        ]
    }
    /// `K^T * a`.
    #[inline(always)]
    pub fn mat_t<T: Real>(k: &[[f64; 2]; 2], a: [T; 2]) -> [T; 2] {
        [
            a[0] * k[0][0] + a[1] * k[1][0],
            a[0] * k[0][1] + a[1] * k[1][1],
        ]
    }
    #[inline(always)]
    pub fn cst<T: Real>(a: [f64; 2]) -> [T; 2] {
        [T::cst(a[0]), T::cst(a[1])]
    }
}
