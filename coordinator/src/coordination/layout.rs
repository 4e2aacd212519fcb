//! The predictions `w` of a method (docs/model.md "Coordination") and how they become the subsystems'
//! requests: the layout of the vector and the request builder (sequence layout: see
//! `subsystem_node::local`).

use subsystem_node::local::add_k_times;
use subsystem_node::local::{LocalKind, Response, Stage, Subsystem};
use subsystem_node::model::Problem;

use super::linalg::sq;
use crate::transport::{Request, RequestKind};

/// Interaction and price predictions: the vector `w` and its layout.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    pub(crate) arms: usize,
    pub(crate) seq: usize,
    pub(crate) kind: LocalKind,
    pub(crate) prices: bool,
}

impl Layout {
    /// The layout of `problem`'s predictions for arms that solve `kind`, with or without
    /// prices.
    pub(crate) fn new(problem: &Problem, kind: LocalKind, prices: bool) -> Self {
        Self {
            arms: problem.arm_count(),
            seq: 2 * problem.samples(),
            kind,
            prices,
        }
    }

    // Object-aware: [z_o1, beta_1, z_o2, beta_2, ...].
    // Price-only: [r, sigma, z_o1, beta_1, ...] (prices zero and unused without them).
    pub(crate) fn len(&self) -> usize {
        let blocks = 2 * self.arms
            + if self.kind == LocalKind::PriceOnly {
                2
            } else {
                0
            };
        blocks * self.seq
    }
    pub(crate) fn arm_base(&self, a: usize) -> usize {
        let off = if self.kind == LocalKind::PriceOnly {
            2
        } else {
            0
        };
        (off + 2 * a) * self.seq
    }
    pub(crate) fn z(&self, a: usize) -> std::ops::Range<usize> {
        let b = self.arm_base(a);
        b..b + self.seq
    }
    pub(crate) fn beta(&self, a: usize) -> std::ops::Range<usize> {
        let b = self.arm_base(a) + self.seq;
        b..b + self.seq
    }
    pub(crate) fn r(&self) -> std::ops::Range<usize> {
        0..self.seq
    }
    pub(crate) fn sigma(&self) -> std::ops::Range<usize> {
        self.seq..2 * self.seq
    }
    /// The parts of `w` that hold positions.
    pub(crate) fn position_ranges(&self) -> Vec<std::ops::Range<usize>> {
        let mut v: Vec<_> = (0..self.arms).map(|a| self.z(a)).collect();
        if self.kind == LocalKind::PriceOnly {
            v.push(self.r());
        }
        v
    }
    /// The parts of `w` that hold prices (none without prices).
    pub(crate) fn price_ranges(&self) -> Vec<std::ops::Range<usize>> {
        if !self.prices {
            return Vec::new();
        }
        let mut v: Vec<_> = (0..self.arms).map(|a| self.beta(a)).collect();
        if self.kind == LocalKind::PriceOnly {
            v.push(self.sigma());
        }
        v
    }

    /// The error `e = F(w) - w` that a solve round's `responses` at `w` show, and its
    /// `NSSE_z` and `NSSE_beta` (positions relative to their distance from rest `z0`).
    pub(crate) fn error(
        &self,
        responses: &[Response],
        w: &[f64],
        z0: &[f64],
    ) -> (Vec<f64>, f64, Option<f64>) {
        let mut f = vec![0.0; self.len()];
        self.response_vector(responses, &mut f);
        let e: Vec<f64> = f.iter().zip(w).map(|(a, b)| a - b).collect();
        let (nsse_z, nsse_beta) = self.nsse(&e, &f, z0);
        (e, nsse_z, nsse_beta)
    }

    /// `NSSE_z` and `NSSE_beta` (docs/model.md "Coordination"; the latter `None` without prices) of the error
    /// `e` at the responses `f = F(w)`, positions relative to their distance from rest
    /// `z0`.
    fn nsse(&self, e: &[f64], f: &[f64], z0: &[f64]) -> (f64, Option<f64>) {
        let (mut ez, mut dz, mut nz) = (0.0, 0.0, 0usize);
        for r in &self.position_ranges() {
            ez += sq(&e[r.clone()]);
            dz += f[r.clone()]
                .iter()
                .zip(&z0[r.clone()])
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>();
            nz += r.len();
        }
        let nsse_z = ez / dz.max(nz as f64 * 1e-12);
        let nsse_beta = self.prices.then(|| {
            let (mut eb, mut bb, mut nb) = (0.0, 0.0, 0usize);
            for r in &self.price_ranges() {
                eb += sq(&e[r.clone()]);
                bb += sq(&f[r.clone()]);
                nb += r.len();
            }
            eb / bb.max(nb as f64 * 1e-12)
        });
        (nsse_z, nsse_beta)
    }

    /// `F(w)` from a solve round's responses (or `(dF/dw) v` from a tangent round's).
    pub(crate) fn response_vector(&self, responses: &[Response], out: &mut [f64]) {
        for a in 0..self.arms {
            out[self.z(a)].copy_from_slice(&responses[a].positions);
            if self.prices {
                out[self.beta(a)].copy_from_slice(&responses[a].price);
            }
        }
        if self.kind == LocalKind::PriceOnly {
            out[self.r()].copy_from_slice(&responses[self.arms].positions);
            if self.prices {
                out[self.sigma()].copy_from_slice(&responses[self.arms].price);
            }
        }
    }
}

pub(crate) fn inverse2(k: &[[f64; 2]; 2]) -> Option<[[f64; 2]; 2]> {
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
pub(crate) struct RequestBuilder {
    arm_first: Vec<Vec<f64>>,
    arm_second: Vec<Vec<f64>>,
    object_first: Vec<f64>,
    object_second: Vec<f64>,
    /// The weights on the prices of an adjoint round without prices.
    zeros: Vec<f64>,
    /// The continuation stage every request carries.
    pub(crate) stage: Stage,
}

impl RequestBuilder {
    pub(crate) fn new(layout: &Layout) -> Self {
        Self {
            arm_first: vec![vec![0.0; layout.seq]; layout.arms],
            arm_second: vec![vec![0.0; layout.seq]; layout.arms],
            object_first: vec![0.0; layout.seq],
            object_second: vec![0.0; layout.seq],
            zeros: vec![0.0; layout.seq],
            stage: Stage::default(),
        }
    }

    /// Every subsystem's two predicted sequences for `w` (or their tangents for a
    /// tangent `w`; the map is linear).
    pub(crate) fn build(&mut self, problem: &Problem, layout: &Layout, w: &[f64]) {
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

    /// The requests of one round of `kind` with what [`RequestBuilder::build`] made: the
    /// arms in order, then the object.
    pub(crate) fn requests(&self, na: usize, kind: RequestKind) -> Vec<Request<'_>> {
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

    /// The requests of an adjoint round (price-only `w`): every subsystem receives the
    /// weights `v` puts on what it reports.
    pub(crate) fn adjoint_requests<'v>(
        &'v self,
        layout: &Layout,
        v: &'v [f64],
    ) -> Vec<Request<'v>> {
        let price = |r: std::ops::Range<usize>| -> &'v [f64] {
            if layout.prices {
                &v[r]
            } else {
                &self.zeros
            }
        };
        let mut requests: Vec<Request<'v>> = (0..layout.arms)
            .map(|a| Request {
                subsystem: Subsystem::Arm(a),
                kind: RequestKind::Adjoint,
                first: &v[layout.z(a)],
                second: price(layout.beta(a)),
                stage: self.stage,
            })
            .collect();
        requests.push(Request {
            subsystem: Subsystem::Object,
            kind: RequestKind::Adjoint,
            first: &v[layout.r()],
            second: price(layout.sigma()),
            stage: self.stage,
        });
        requests
    }
}

/// The transpose of [`RequestBuilder::build`] (price-only `w`): the weights that an
/// adjoint round's `responses` put on every subsystem's two predicted sequences, mapped
/// back onto `w`.
pub(crate) fn transposed(problem: &Problem, layout: &Layout, responses: &[Response]) -> Vec<f64> {
    let na = layout.arms;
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
    out
}
