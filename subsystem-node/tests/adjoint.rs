//! Exact discrete adjoints against central finite differences (docs/model.md "Decomposition and
//! prices"), the decomposition against the coupled model (docs/model.md "Discretisation"), and the
//! Hessian against finite differences of the gradient.

mod common;

use common::{problem, rel_err, torques, Rng};
use subsystem_node::model::Problem;
use subsystem_node::ocp::{Exogenous, Ocp};
use subsystem_node::sweep::Cluster;

/// Central finite difference of `f` at `x` in coordinate `i` with step `eps`.
fn fd(f: &mut dyn FnMut(&[f64]) -> f64, x: &[f64], i: usize, eps: f64) -> f64 {
    let mut xp = x.to_vec();
    xp[i] += eps;
    let fp = f(&xp);
    xp[i] -= 2.0 * eps;
    let fm = f(&xp);
    (fp - fm) / (2.0 * eps)
}

/// Checks `analytic[i]` against finite differences at `count` random coordinates (all
/// of them if `count >= len`), relative to the max-norm of `analytic`.
fn check_fd(
    what: &str,
    analytic: &[f64],
    x: &[f64],
    f: &mut dyn FnMut(&[f64]) -> f64,
    eps: f64,
    count: usize,
    rng: &mut Rng,
) {
    let scale = analytic.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(
        scale > 0.0,
        "{what}: analytic derivative is identically zero"
    );
    let coords: Vec<usize> = if count >= x.len() {
        (0..x.len()).collect()
    } else {
        (0..count).map(|_| rng.index(x.len())).collect()
    };
    let mut worst = 0.0f64;
    for i in coords {
        let num = fd(f, x, i, eps);
        let err = (num - analytic[i]).abs() / scale;
        worst = worst.max(err);
        assert!(
            err <= 1e-6,
            "{what}[{i}]: analytic {} vs finite difference {num} (relative {err:e})",
            analytic[i]
        );
    }
    eprintln!("{what}: worst relative error {worst:e}");
}

/// A random interaction sequence around `centre` with amplitude `amp`.
fn random_seq(problem: &Problem, rng: &mut Rng, centre: [f64; 2], amp: f64) -> Vec<f64> {
    (0..problem.samples())
        .flat_map(|_| [centre[0] + amp * rng.sym(), centre[1] + amp * rng.sym()])
        .collect()
}

/// The problem of the cluster of `arms` (with the object or not).
fn cluster_ocp(p: &Problem, arms: Vec<usize>, object: bool) -> Ocp {
    Ocp::new(p, Cluster { arms, object })
}

/// The cost of a fresh `cluster` problem at `tau` as a function of the exogenous input
/// that `set` replaces in `exo`.
fn input_cost<'a>(
    p: &'a Problem,
    cluster: Cluster,
    tau: &'a [f64],
    exo: &'a Exogenous,
    set: fn(&mut Exogenous, &[f64]),
) -> impl FnMut(&[f64]) -> f64 + 'a {
    let mut local = Ocp::new(p, cluster);
    move |z: &[f64]| {
        let mut e = exo.clone();
        set(&mut e, z);
        local.exogenous = e;
        local.cost(tau).total()
    }
}

/// Checks a local arm's sweep against the coupled model's `(positions, gradient,
/// price)` of that arm.
fn assert_arm_matches(ocp: &Ocp, coupled: (&[f64], &[f64], &[f64]), what: &str) {
    let (positions, gradient, price) = coupled;
    let sweep = ocp.sweep();
    assert!(
        rel_err(sweep.arm_positions(0), positions, 1.0) <= 1e-12,
        "{what} positions"
    );
    assert!(
        rel_err(sweep.gradient(), gradient, 1e-12) <= 1e-10,
        "{what} gradient"
    );
    assert!(
        rel_err(sweep.input_sensitivity(0), price, 1e-12) <= 1e-10,
        "{what} price"
    );
}

fn coupled_gradient_matches_fd(name: &str, seed: u64) {
    let p = problem(name);
    let mut rng = Rng(seed);
    let tau = torques(&p, &mut rng, 0.5);
    let mut ocp = Ocp::new(&p, Cluster::coupled(&p));
    ocp.gradient(&tau);
    let g = ocp.sweep().gradient().to_vec();
    let mut f = |t: &[f64]| ocp.cost(t).total();
    let what = format!("{name} dJ/dtau");
    check_fd(&what, &g, &tau, &mut f, 1e-6, 60, &mut rng);
}

#[test]
fn coupled_gradient_dual_arm() {
    coupled_gradient_matches_fd("dual-arm", 1);
}

#[test]
fn coupled_gradient_dual_arm_paper() {
    coupled_gradient_matches_fd("dual-arm-paper", 2);
}

#[test]
fn coupled_gradient_ring_4() {
    coupled_gradient_matches_fd("ring-4", 3);
}

#[test]
fn arm_alone_gradient_and_price_match_fd() {
    for (name, seed) in [("dual-arm", 11u64), ("ring-4", 12)] {
        let p = problem(name);
        let mut rng = Rng(seed);
        let arm = rng.index(p.arm_count());
        let tau_all = torques(&p, &mut rng, 0.5);
        let tau = tau_all[arm * 2 * p.intervals..(arm + 1) * 2 * p.intervals].to_vec();
        let mut ocp = cluster_ocp(&p, vec![arm], false);
        let exo = Exogenous {
            position: random_seq(&p, &mut rng, p.object.r0, 0.02),
            arm_price: random_seq(&p, &mut rng, [0.0, 0.0], 1.0),
            ..Exogenous::default()
        };
        ocp.exogenous = exo.clone();
        ocp.check(&tau).unwrap();
        ocp.gradient(&tau);
        let g = ocp.sweep().gradient().to_vec();
        let dz = ocp.sweep().input_sensitivity(0).to_vec();
        let mut f = |t: &[f64]| ocp.cost(t).total();
        let what = format!("{name} arm {arm} dL/dtau");
        check_fd(&what, &g, &tau, &mut f, 1e-6, 100, &mut rng);
        let cluster = Cluster {
            arms: vec![arm],
            object: false,
        };
        let mut f = input_cost(&p, cluster, &tau, &exo, |e, z| e.position = z.to_vec());
        let what = format!("{name} arm {arm} dL/dz");
        check_fd(&what, &dz, &exo.position, &mut f, 1e-7, 80, &mut rng);
        // Sample 4Nf carries no dynamics: its sensitivity is zero.
        let last = dz.len() - 2;
        assert_eq!(&dz[last..], &[0.0, 0.0]);
    }
}

#[test]
fn object_alone_price_matches_fd() {
    let p = problem("ring-4");
    let mut rng = Rng(21);
    let mut ocp = cluster_ocp(&p, vec![], true);
    let total = 400.0 * p.object.r0[0];
    let exo = Exogenous {
        force: random_seq(&p, &mut rng, [total, p.object.mass * 9.81], 2.0),
        object_price: random_seq(&p, &mut rng, [0.0, 0.0], 1.0),
        ..Exogenous::default()
    };
    ocp.exogenous = exo.clone();
    ocp.check(&[]).unwrap();
    ocp.gradient(&[]);
    let da = ocp.sweep().anchor_sensitivity().to_vec();
    let cluster = Cluster {
        arms: vec![],
        object: true,
    };
    let mut f = input_cost(&p, cluster, &[], &exo, |e, a| e.force = a.to_vec());
    check_fd("object dL/dA", &da, &exo.force, &mut f, 1e-5, 120, &mut rng);
}

#[test]
fn object_aware_gradient_and_anchor_match_fd() {
    let p = problem("ring-4");
    let mut rng = Rng(31);
    let arm = 2;
    let tau_all = torques(&p, &mut rng, 0.5);
    let tau = tau_all[arm * 2 * p.intervals..(arm + 1) * 2 * p.intervals].to_vec();
    let mut ocp = cluster_ocp(&p, vec![arm], true);
    let kbar = 300.0;
    let exo = Exogenous {
        force: random_seq(
            &p,
            &mut rng,
            [kbar * p.object.r0[0], kbar * p.object.r0[1] + 1.8],
            1.0,
        ),
        object_price: random_seq(&p, &mut rng, [0.0, 0.0], 1.0),
        ..Exogenous::default()
    };
    ocp.exogenous = exo.clone();
    ocp.gradient(&tau);
    let g = ocp.sweep().gradient().to_vec();
    let da = ocp.sweep().anchor_sensitivity().to_vec();
    let mut f = |t: &[f64]| ocp.cost(t).total();
    check_fd(
        "object-aware dL/dtau",
        &g,
        &tau,
        &mut f,
        1e-6,
        100,
        &mut rng,
    );
    let cluster = Cluster {
        arms: vec![arm],
        object: true,
    };
    let mut f = input_cost(&p, cluster, &tau, &exo, |e, a| e.force = a.to_vec());
    check_fd(
        "object-aware dL/dA",
        &da,
        &exo.force,
        &mut f,
        1e-5,
        80,
        &mut rng,
    );
}

#[test]
fn hessian_matches_fd_of_gradient() {
    let p = problem("dual-arm");
    let mut rng = Rng(41);
    let tau = torques(&p, &mut rng, 0.5);
    let mut ocp = Ocp::new(&p, Cluster::coupled(&p));
    let mut h = nalgebra::DMatrix::zeros(0, 0);
    ocp.hessian(&p, &tau, &mut h);
    let n = tau.len();
    let scale = h.amax();
    let eps = 1e-6;
    for c in 0..n {
        let mut tp = tau.clone();
        tp[c] += eps;
        ocp.gradient(&tp);
        let gp = ocp.sweep().gradient().to_vec();
        tp[c] -= 2.0 * eps;
        ocp.gradient(&tp);
        let gm = ocp.sweep().gradient().to_vec();
        for r in 0..n {
            let num = (gp[r] - gm[r]) / (2.0 * eps);
            let err = (num - h[(r, c)]).abs() / scale;
            assert!(err <= 1e-6, "H[{r},{c}] = {} vs fd {num}", h[(r, c)]);
        }
    }
}

/// The Hessian formed on two threads is the one formed on one, to the last bit (each
/// column comes from the same dual sweep), on three problem sizes.
#[test]
fn parallel_hessian_equals_sequential() {
    for name in ["dual-arm", "ring-3", "ring-4"] {
        let p = problem(name);
        let mut rng = Rng(43);
        let tau = torques(&p, &mut rng, 0.5);
        let mut ocp = Ocp::new(&p, Cluster::coupled(&p));
        let (mut one, mut two) = (
            nalgebra::DMatrix::zeros(0, 0),
            nalgebra::DMatrix::zeros(0, 0),
        );
        ocp.hessian(&p, &tau, &mut one);
        ocp.hessian_parallel(&p, &tau, &mut two, 2);
        assert_eq!(one.shape(), (tau.len(), tau.len()));
        assert!(one == two, "{name}: the two-thread Hessian differs");
    }
}

/// Feeding each subsystem the coupled model's interactions and prices reproduces the
/// coupled trajectories, gradients and prices (docs/model.md "Discretisation" and "Decomposition
/// and prices"), for every local-problem kind, at torques that are not optimal.
#[test]
fn decomposition_reproduces_coupled_model() {
    for (name, seed) in [("dual-arm", 51u64), ("ring-4", 52), ("dual-arm-paper", 53)] {
        let p = problem(name);
        let mut rng = Rng(seed);
        let tau = torques(&p, &mut rng, 0.5);
        let na = p.arm_count();
        let two_n = 2 * p.intervals;
        let mut coupled = Ocp::new(&p, Cluster::coupled(&p));
        coupled.gradient(&tau);
        let sw = coupled.sweep();
        let r = sw.object_positions().to_vec();
        let grad = sw.gradient().to_vec();
        let anchor_bar = sw.anchor_sensitivity().to_vec();
        let samples = p.samples();
        let arm_pos: Vec<Vec<f64>> = (0..na).map(|a| sw.arm_positions(a).to_vec()).collect();
        // beta_i = -dJ/dz_i ; beta_oi = -K_i dJ/dA.
        let beta: Vec<Vec<f64>> = (0..na)
            .map(|a| sw.input_sensitivity(a).iter().map(|v| -v).collect())
            .collect();
        let beta_o: Vec<Vec<f64>> = (0..na)
            .map(|a| {
                let k = p.arms[a].stiffness;
                (0..samples)
                    .flat_map(|n| {
                        let s = [anchor_bar[2 * n], anchor_bar[2 * n + 1]];
                        [
                            -(k[0][0] * s[0] + k[0][1] * s[1]),
                            -(k[1][0] * s[0] + k[1][1] * s[1]),
                        ]
                    })
                    .collect()
            })
            .collect();
        let kz = |skip: Option<usize>| -> Vec<f64> {
            (0..samples)
                .flat_map(|n| {
                    let mut s = [0.0; 2];
                    for a in (0..na).filter(|&a| Some(a) != skip) {
                        let k = p.arms[a].stiffness;
                        let z = [arm_pos[a][2 * n], arm_pos[a][2 * n + 1]];
                        s[0] += k[0][0] * z[0] + k[0][1] * z[1];
                        s[1] += k[1][0] * z[0] + k[1][1] * z[1];
                    }
                    s
                })
                .collect()
        };
        let sum_beta = |skip: Option<usize>| -> Vec<f64> {
            (0..2 * samples)
                .map(|i| {
                    (0..na)
                        .filter(|&a| Some(a) != skip)
                        .map(|a| beta[a][i])
                        .sum()
                })
                .collect()
        };
        // Object alone.
        let mut obj = cluster_ocp(&p, vec![], true);
        obj.exogenous = Exogenous {
            force: kz(None),
            object_price: sum_beta(None),
            ..Default::default()
        };
        obj.gradient(&[]);
        assert!(
            rel_err(obj.sweep().object_positions(), &r, 1.0) <= 1e-12,
            "{name}: object trajectory"
        );
        assert!(
            rel_err(obj.sweep().anchor_sensitivity(), &anchor_bar, 1e-12) <= 1e-11,
            "{name}: object prices"
        );
        for a in 0..na {
            let tau_a = &tau[a * two_n..(a + 1) * two_n];
            let g_a = &grad[a * two_n..(a + 1) * two_n];
            // Price-only arm.
            let mut arm = cluster_ocp(&p, vec![a], false);
            arm.exogenous = Exogenous {
                position: r.clone(),
                arm_price: beta_o[a].clone(),
                ..Default::default()
            };
            arm.gradient(tau_a);
            let price: Vec<f64> = beta[a].iter().map(|v| -v).collect();
            let coupled = (&arm_pos[a][..], g_a, &price[..]);
            assert_arm_matches(&arm, coupled, &format!("{name}: arm {a}"));
            // Object-aware arm.
            let mut aware = cluster_ocp(&p, vec![a], true);
            aware.exogenous = Exogenous {
                force: kz(Some(a)),
                object_price: sum_beta(Some(a)),
                ..Default::default()
            };
            aware.gradient(tau_a);
            assert_arm_matches(&aware, coupled, &format!("{name}: aware {a}"));
            assert!(
                rel_err(aware.sweep().object_positions(), &r, 1.0) <= 1e-12,
                "{name}: aware {a} object copy"
            );
        }
    }
}
