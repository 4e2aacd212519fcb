//! The centralised solve's second-order check, at every size: a solve that stops at a
//! stationary point whose Hessian is not positive definite is reported as such (status
//! `not_positive_definite`, not converged), from the eigenvalues up to 1280 decisions and
//! from a Cholesky factorisation above; a strict local minimum at scale (`ring-64`) passes
//! both checks.
//!
//! The non-minimum is constructed (`tests/data/upright-saddle.toml`): an arm standing
//! straight up holds the load while the cost asks for no force on it; by mirror symmetry
//! the gradient at the initial guess is exactly 0, and bending the elbow either way lowers
//! J, which the paper's gradient method does not see.

use coordinator::centralized::{
    gradient_options, positive_definite_by_cholesky, solve_centralized, CONDITIONING_LIMIT,
};
use coordinator::report::{RunResult, NOT_POSITIVE_DEFINITE};
use subsystem_node::model::Problem;
use subsystem_node::ocp::Ocp;
use subsystem_node::scenario::{builtin, parse_scenario};
use subsystem_node::solver::SolveStatus;
use subsystem_node::sweep::Cluster;

/// The upright saddle with `intervals` intervals of `interval` s and `substeps` substeps.
fn upright(intervals: usize, interval: f64, substeps: usize) -> Problem {
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/upright-saddle.toml"),
    )
    .expect("tests/data/upright-saddle.toml");
    let text = text.replacen(
        "intervals = 10\ninterval = 0.1\nsubsteps = 20\n",
        &format!("intervals = {intervals}\ninterval = {interval}\nsubsteps = {substeps}\n"),
        1,
    );
    Problem::new(&parse_scenario(&text).expect("valid scenario"))
}

/// `J` at `tau`.
fn cost(problem: &Problem, tau: &[f64]) -> f64 {
    Ocp::new(problem, Cluster::coupled(problem))
        .cost(tau)
        .total()
}

/// Checks the construction by function values: the gradient at the guess is exactly 0,
/// and J falls both ways along the Hessian's lowest eigenvector (a step sized for a drop
/// of 1e-3 J), so the guess is a stationary point and no minimum.
fn is_a_stationary_non_minimum(problem: &Problem) {
    let guess = coordinator::centralized::initial_guess(problem);
    assert!(guess.iter().all(|v| *v == 0.0), "{guess:?}");
    let mut ocp = Ocp::new(problem, Cluster::coupled(problem));
    let j0 = ocp.gradient(&guess).total();
    assert!(ocp.sweep().gradient().iter().all(|g| *g == 0.0));
    let mut h = nalgebra::DMatrix::zeros(0, 0);
    ocp.hessian(problem, &guess, &mut h);
    let eig = h.symmetric_eigen();
    let k = eig.eigenvalues.imin();
    let lowest = eig.eigenvalues[k];
    assert!(lowest < 0.0, "{lowest}");
    let step = (2e-3 * j0 / -lowest).sqrt();
    let v = eig.eigenvectors.column(k);
    let plus: Vec<f64> = v.iter().map(|x| step * x).collect();
    let minus: Vec<f64> = v.iter().map(|x| -step * x).collect();
    let (a, b) = (cost(problem, &plus), cost(problem, &minus));
    assert!(
        a < j0 && b < j0,
        "J {j0} at the guess, {a} and {b} a step away"
    );
}

#[test]
fn a_stationary_saddle_is_not_reported_converged_by_eigenvalues() {
    let problem = upright(10, 0.1, 20);
    is_a_stationary_non_minimum(&problem);
    let s = solve_centralized(&problem, None, &gradient_options(1e-3, 1e-12, 1000)).unwrap();
    assert_eq!(s.report.status, SolveStatus::Converged, "{:?}", s.report);
    assert_eq!(s.report.iterations, 0);
    let c = s.conditioning.expect("eigenvalues up to the limit");
    assert!(c.min_eigenvalue < 0.0, "{c:?}");
    assert_eq!(s.positive_definite, Some(false));
    let r = RunResult::from_centralized(&problem, &s);
    assert_eq!(r.status, NOT_POSITIVE_DEFINITE);
    assert!(!r.converged);
    assert!(
        r.reason.contains("not a strict local minimum"),
        "{}",
        r.reason
    );
    assert_eq!(
        r.centralized.as_ref().map(|c| c.status.as_str()),
        Some(NOT_POSITIVE_DEFINITE)
    );
}

#[test]
fn a_stationary_saddle_above_the_eigenvalue_limit_is_caught_by_cholesky() {
    // 700 intervals of 1 ms: 1400 decisions, over a horizon short enough for the
    // unstable arm's trajectories to stay finite.
    let problem = upright(700, 0.001, 2);
    assert!(2 * problem.intervals > CONDITIONING_LIMIT);
    is_a_stationary_non_minimum(&problem);
    let s = solve_centralized(&problem, None, &gradient_options(1e-3, 1e-12, 1000)).unwrap();
    assert_eq!(s.report.status, SolveStatus::Converged, "{:?}", s.report);
    assert!(s.conditioning.is_none());
    assert_eq!(s.positive_definite, Some(false));
    let r = RunResult::from_centralized(&problem, &s);
    assert_eq!(r.status, NOT_POSITIVE_DEFINITE);
    assert!(!r.converged);
    assert!(
        r.reason.contains("no Cholesky factorisation"),
        "{}",
        r.reason
    );
    // What a hierarchical answer there would be told.
    let v = coordinator::centralized::Verification {
        status: s.report.status,
        iterations: 0,
        cost: s.cost.total(),
        max_torque_change: 0.0,
        conditioning: None,
        positive_definite: s.positive_definite,
    };
    assert!(!v.is_local_minimum(1e-6));
}

/// `ring-64`, 1280 decisions: its strict local minimum passes the eigenvalue check and the
/// Cholesky check of the same Hessian (about 30 s with the tests' opt-level 2 on two
/// cores: two Hessians of 1280 columns).
#[test]
fn ring_64_minimum_passes_both_checks() {
    let problem = Problem::new(&builtin("ring-64").unwrap());
    let s =
        solve_centralized(&problem, None, &coordinator::centralized::default_options()).unwrap();
    assert_eq!(s.torques.len(), CONDITIONING_LIMIT);
    assert_eq!(s.report.status, SolveStatus::Converged, "{:?}", s.report);
    let c = s.conditioning.expect("eigenvalues at the limit");
    assert!(c.min_eigenvalue > 0.0, "{c:?}");
    assert_eq!(s.positive_definite, Some(true));
    let mut ocp = Ocp::new(&problem, Cluster::coupled(&problem));
    assert!(positive_definite_by_cholesky(
        &problem, &mut ocp, &s.torques
    ));
    let r = RunResult::from_centralized(&problem, &s);
    assert_eq!(r.status, "converged");
    assert!(r.converged);
}
