//! The centralised reference solver: strict local minima on the servo scenarios, agreement
//! of two independent methods from the same guess, and a linear-quadratic problem with a
//! closed-form answer.

use coordinator::centralized::{default_options, gradient_options, solve_centralized};
use nalgebra::{DMatrix, DVector, Matrix2, Vector2};
use subsystem_node::model::Problem;
use subsystem_node::ocp::Ocp;
use subsystem_node::scenario::builtin;
use subsystem_node::solver::{solve_objective, Objective, SolveStatus, SolverOptions};
use subsystem_node::sweep::Cluster;

fn strict_local_minimum(name: &str) {
    let p = Problem::new(&builtin(name).unwrap());
    let sol = solve_centralized(&p, None, &default_options()).unwrap();
    assert_eq!(
        sol.report.status,
        SolveStatus::Converged,
        "{name}: {:?}",
        sol.report
    );
    // Independently: the Newton step at the solution is ~0 and the Hessian is PD.
    let mut ocp = Ocp::new(&p, Cluster::coupled(&p));
    ocp.gradient(&sol.torques);
    let g = DVector::from_column_slice(ocp.sweep().gradient());
    let mut h = DMatrix::zeros(0, 0);
    ocp.hessian(&p, &sol.torques, &mut h);
    let eig = h.clone().symmetric_eigenvalues();
    assert!(
        eig.min() > 0.0,
        "{name}: Hessian not positive definite, eigenvalues {} .. {}",
        eig.min(),
        eig.max()
    );
    let d = h.cholesky().unwrap().solve(&g);
    let scale = sol.torques.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    assert!(
        d.amax() / scale <= 1e-9,
        "{name}: Newton step {} at the solution",
        d.amax()
    );
    eprintln!(
        "{name}: J = {}, eigenvalues {:.3e} .. {:.3e}, Newton step {:.1e}",
        sol.cost.total(),
        eig.min(),
        eig.max(),
        d.amax()
    );
}

#[test]
fn dual_arm_optimum_is_a_strict_local_minimum() {
    strict_local_minimum("dual-arm");
}

#[test]
fn ring_4_optimum_is_a_strict_local_minimum() {
    strict_local_minimum("ring-4");
}

#[test]
fn newton_and_the_papers_gradient_method_agree_on_dual_arm() {
    let p = Problem::new(&builtin("dual-arm").unwrap());
    let newton = solve_centralized(&p, None, &default_options()).unwrap();
    let lmax = newton.conditioning.unwrap().max_eigenvalue;
    let gradient =
        solve_centralized(&p, None, &gradient_options(1.0 / lmax, 1e-18, 200_000)).unwrap();
    assert_eq!(
        gradient.report.status,
        SolveStatus::Converged,
        "{:?}",
        gradient.report
    );
    let dtau = newton
        .torques
        .iter()
        .zip(&gradient.torques)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    let gap = (gradient.cost.total() - newton.cost.total()).abs() / newton.cost.total();
    eprintln!(
        "gradient method: {} iterations, dtau {dtau:e}, gap {gap:e}",
        gradient.report.iterations
    );
    assert!(dtau <= 1e-6, "torques differ by {dtau}");
    assert!(gap <= 1e-12, "J differs by {gap}");
}

/// A point mass on a spring, `x'' = -w^2 x + u`, discretised exactly with a zero-order
/// hold, cost `sum_k (|x_{k+1}|_Q^2 + rho u_k^2)`: the optimal input is the closed-form
/// Riccati feedback of the discrete problem. Our trust-region Newton must find it.
struct SpringMass {
    a: Matrix2<f64>,
    b: Vector2<f64>,
    q: Matrix2<f64>,
    rho: f64,
    x0: Vector2<f64>,
    g: Vec<f64>,
    evaluations: usize,
}

impl SpringMass {
    fn new(omega: f64, dt: f64) -> Self {
        let (s, c) = (omega * dt).sin_cos();
        let a = Matrix2::new(c, s / omega, -omega * s, c);
        let b = Vector2::new((1.0 - c) / (omega * omega), s / omega);
        Self {
            a,
            b,
            q: Matrix2::new(3.0, 0.0, 0.0, 0.5),
            rho: 0.1,
            x0: Vector2::new(1.0, -0.5),
            g: Vec::new(),
            evaluations: 0,
        }
    }
    fn states(&self, u: &[f64]) -> Vec<Vector2<f64>> {
        let mut x = vec![self.x0];
        for &uk in u {
            let next = self.a * x[x.len() - 1] + self.b * uk;
            x.push(next);
        }
        x
    }
    /// Closed form: backward Riccati recursion, forward feedback.
    fn riccati(&self, n: usize) -> Vec<f64> {
        let mut p = self.q;
        let mut gains = vec![Vector2::zeros(); n];
        let mut s = self.q; // cost-to-go on x_{k+1}
        for k in (0..n).rev() {
            let denom = self.rho + (self.b.transpose() * s * self.b)[0];
            let kk = (self.b.transpose() * s * self.a) / denom;
            gains[k] = kk.transpose();
            let acl = self.a - self.b * kk;
            p = self.q + acl.transpose() * s * acl + kk.transpose() * kk * self.rho;
            s = if k > 0 { p } else { s };
        }
        let _ = p;
        let mut x = self.x0;
        let mut u = Vec::new();
        for k in 0..n {
            let uk = -(gains[k].transpose() * x)[0];
            u.push(uk);
            x = self.a * x + self.b * uk;
        }
        u
    }
}

impl Objective for SpringMass {
    fn value_gradient(&mut self, u: &[f64]) -> f64 {
        self.evaluations += 1;
        let x = self.states(u);
        let n = u.len();
        let mut cost = 0.0;
        for k in 0..n {
            cost += (x[k + 1].transpose() * self.q * x[k + 1])[0] + self.rho * u[k] * u[k];
        }
        // Adjoint: lambda_k = dJ/dx_k.
        self.g = vec![0.0; n];
        let mut lambda = Vector2::zeros();
        for k in (0..n).rev() {
            lambda += 2.0 * self.q * x[k + 1];
            self.g[k] = (self.b.transpose() * lambda)[0] + 2.0 * self.rho * u[k];
            lambda = self.a.transpose() * lambda;
        }
        cost
    }
    fn last_gradient(&self) -> &[f64] {
        &self.g
    }
    fn hessian(&mut self, u: &[f64], h: &mut DMatrix<f64>) {
        // Constant Hessian: columns from gradient differences of unit steps (exact for a
        // quadratic up to rounding).
        let n = u.len();
        *h = DMatrix::zeros(n, n);
        let zero = vec![0.0; n];
        self.value_gradient(&zero);
        let g0 = self.g.clone();
        for c in 0..n {
            let mut e = zero.clone();
            e[c] = 1.0;
            self.value_gradient(&e);
            for r in 0..n {
                h[(r, c)] = self.g[r] - g0[r];
            }
        }
    }
    fn evaluations(&self) -> usize {
        self.evaluations
    }
}

#[test]
fn linear_quadratic_spring_mass_matches_riccati() {
    let mut lq = SpringMass::new(3.0, 0.1);
    let n = 25;
    let exact = lq.riccati(n);
    let mut u = vec![0.0; n];
    let report = solve_objective(&mut lq, &mut u, &SolverOptions::default());
    assert_eq!(report.status, SolveStatus::Converged, "{report:?}");
    let err = u
        .iter()
        .zip(&exact)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        err <= 1e-12,
        "LQ optimum differs from the Riccati solution by {err}"
    );
    assert!(
        report.iterations <= 2,
        "a quadratic needs one Newton step, took {}",
        report.iterations
    );
}

#[test]
fn truncated_newton_reaches_the_dense_newton_optimum() {
    let p = Problem::new(&builtin("dual-arm").unwrap());
    let dense = solve_centralized(&p, None, &default_options()).unwrap();
    let options = SolverOptions {
        method: subsystem_node::solver::LocalMethod::TruncatedNewton,
        ..default_options()
    };
    let truncated = solve_centralized(&p, None, &options).unwrap();
    assert_eq!(
        truncated.report.status,
        SolveStatus::Converged,
        "{:?}",
        truncated.report
    );
    let dtau = dense
        .torques
        .iter()
        .zip(&truncated.torques)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    let gap = (truncated.cost.total() - dense.cost.total()).abs() / dense.cost.total();
    eprintln!(
        "truncated Newton: {} iterations, dtau {dtau:e}, gap {gap:e}",
        truncated.report.iterations
    );
    assert!(dtau <= 1e-8 && gap <= 1e-13, "dtau {dtau:e}, gap {gap:e}");
}

#[test]
fn verification_accepts_an_optimum_and_rejects_the_guess() {
    let p = Problem::new(&builtin("ring-4").unwrap());
    let sol = solve_centralized(&p, None, &default_options()).unwrap();
    let at_optimum = coordinator::centralized::verify(&p, &sol.torques).unwrap();
    assert!(at_optimum.is_local_minimum(1e-8), "{at_optimum:?}");
    assert!(at_optimum.iterations <= 1, "{at_optimum:?}");
    let guess = coordinator::centralized::initial_guess(&p);
    let at_guess = coordinator::centralized::verify(&p, &guess).unwrap();
    assert!(
        !at_guess.is_local_minimum(1e-8),
        "the initial guess is not a minimum: {at_guess:?}"
    );
}
