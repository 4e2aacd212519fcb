//! What a coordination run is asked to do: the method and its settings, budgets,
//! tolerances and the proximal continuation, checked before any work.

use serde::{Deserialize, Serialize};
use subsystem_node::local::LocalKind;

use crate::error::{Error, Result};

/// A coordination method (SPEC §7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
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
        if self.max_seconds.is_nan() || self.max_seconds <= 0.0 {
            return bad("max_seconds", "must be positive");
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
