//! The coordination settings as command-line arguments, shared by the `coordinator`
//! and `launch` binaries so that the two cannot drift (clap derive; the doc comments are
//! the help text).

use clap::{Args, ValueEnum};

use crate::coordination::{Continuation, CoordinationOptions, Method};

/// Coordination methods (docs/model.md "Coordination").
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Newton–Krylov on the object-aware map (GMRES on tangent rounds); where Newton's
    /// last step cut the error by less than a fifth, an Anderson step competes (default).
    NewtonKrylov,
    /// Anderson acceleration of the damped map, object-aware local problems.
    Anderson,
    /// Damped fixed-point iteration, object-aware local problems.
    Relaxation,
    /// Newton–Krylov with price-only local problems (stationary points; may land on a
    /// saddle of the centralised problem).
    Newton,
    /// The paper's coordination rule `w <- w - eta P^T e` with prices, price-only local
    /// problems (exact line search; steepest descent: slow).
    Gradient,
    /// The paper's scheme: prices fixed at zero, the printed rule `w <- w - eta P^T e`
    /// (with `--omega`: the fixed point `w <- w + omega e`, consistent, not optimal).
    Paper,
}

/// Coordination settings.
#[derive(Debug, Clone, Args)]
pub struct CoordinationArgs {
    /// Coordination method.
    #[arg(long, value_enum, default_value_t = MethodArg::NewtonKrylov)]
    pub method: MethodArg,
    /// Anderson history depth.
    #[arg(long, default_value_t = 10)]
    pub depth: usize,
    /// Largest Krylov subspace per Newton–Krylov iteration.
    #[arg(long, default_value_t = 40)]
    pub krylov: usize,
    /// Damping omega of the fixed-point map (default 1/n); for `paper`, replaces the
    /// printed `P^T e` rule by the fixed point `w <- w + omega e`.
    #[arg(long)]
    pub omega: Option<f64>,
    /// Stopping tolerance on NSSE and step.
    #[arg(long, default_value_t = 1e-12)]
    pub tolerance: f64,
    /// Outer iteration budget.
    #[arg(long, default_value_t = 500)]
    pub max_iterations: usize,
    /// Wall-clock budget of the coordination (s).
    #[arg(long, default_value_t = 600.0)]
    pub max_seconds: f64,
    /// Start from the coordinator's coupled sweep instead of the subsystems' exchanges
    /// (the benchmark's floor).
    #[arg(long, hide = true)]
    pub coupled_start: bool,
    /// Solve the plain problem from the first iteration, without the proximal
    /// continuation. By default the object-aware methods first take up to eight outer
    /// iterations on problems with every arm's objective extended by
    /// weight/2 |tau_i - c_i|^2 (centred at the iteration before's answer, the weight
    /// halved each time, ending early once every plain local problem is convex), so
    /// that the hierarchical solve follows one path of minimisers, the one a centralised
    /// solve follows, and reaches the same local minimum where the problem has several
    /// (ring-40 .. ring-64).
    #[arg(long)]
    pub no_continuation: bool,
    /// First proximal weight of the continuation (cost per (N m)^2); it should exceed the
    /// largest negative curvature of the problem along the path (ring-64: 0.15).
    #[arg(long, default_value_t = Continuation::default().first_weight)]
    pub continuation_weight: f64,
    /// Ratio of each proximal weight of the continuation to the one before.
    #[arg(long, default_value_t = Continuation::default().factor)]
    pub continuation_factor: f64,
    /// Largest number of proximal stages (outer iterations) of the continuation.
    #[arg(long, default_value_t = Continuation::default().stages)]
    pub continuation_stages: u32,
}

impl CoordinationArgs {
    /// The options these arguments select (not yet validated).
    pub fn options(&self) -> CoordinationOptions {
        let method = match self.method {
            MethodArg::NewtonKrylov => Method::NewtonKrylov {
                krylov: self.krylov,
            },
            MethodArg::Anderson => Method::Anderson {
                depth: self.depth,
                omega: self.omega,
            },
            MethodArg::Relaxation => Method::Relaxation { omega: self.omega },
            MethodArg::Newton => Method::Newton {
                krylov: self.krylov,
            },
            MethodArg::Gradient => Method::Gradient,
            MethodArg::Paper => Method::Paper { omega: self.omega },
        };
        CoordinationOptions {
            method,
            tolerance: self.tolerance,
            max_iterations: self.max_iterations,
            max_seconds: self.max_seconds,
            coupled_start: self.coupled_start,
            continuation: method
                .default_continuation()
                .filter(|_| !self.no_continuation)
                .map(|_| Continuation {
                    first_weight: self.continuation_weight,
                    factor: self.continuation_factor,
                    stages: self.continuation_stages,
                }),
            ..CoordinationOptions::for_method(method)
        }
    }
}
