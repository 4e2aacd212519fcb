//! The Jacobian-vector products of the local response maps (implicit differentiation
//! of the local solves) against central finite differences of re-solved local
//! problems.

mod common;

use common::{predictions, problem, Rng};
use subsystem_node::local::{default_options, LocalKind, LocalProblem, Stage, Subsystem};

fn check(name: &str, subsystem: Subsystem, kind: LocalKind, seed: u64) -> Vec<f64> {
    check_in(name, subsystem, kind, seed, Stage::default())
}

/// As [`check`], in a continuation stage (the proximal term centred at the initial
/// guess); returns the torque tangent.
fn check_in(
    name: &str,
    subsystem: Subsystem,
    kind: LocalKind,
    seed: u64,
    stage: Stage,
) -> Vec<f64> {
    let p = problem(name);
    let mut rng = Rng(seed);
    let (first, second) = predictions(&p, subsystem, kind);
    let mut options = default_options(kind);
    options.step_tolerance = 1e-13;
    let mut local = LocalProblem::new(&p, subsystem, kind, options).unwrap();
    local.enter_stage(stage).unwrap();
    local.respond(&first, &second).unwrap();
    let d1: Vec<f64> = first.iter().map(|_| 1e-3 * rng.sym()).collect();
    let d2: Vec<f64> = second
        .iter()
        .map(|v| 1e-2 * rng.sym() * v.abs().max(1.0))
        .collect();
    let t = local.tangent(&d1, &d2).unwrap();
    let solution = local.torques().to_vec();
    let eps = 1e-4;
    let at = |s: f64| {
        let mut l = local.clone();
        l.set_torques(&solution).unwrap();
        let f: Vec<f64> = first.iter().zip(&d1).map(|(a, b)| a + s * b).collect();
        let g: Vec<f64> = second.iter().zip(&d2).map(|(a, b)| a + s * b).collect();
        l.respond(&f, &g).unwrap()
    };
    let plus = at(eps);
    let minus = at(-eps);
    for (what, tangent, a, b) in [
        ("positions", &t.positions, &plus.positions, &minus.positions),
        ("price", &t.price, &plus.price, &minus.price),
        ("torques", &t.torques, &plus.torques, &minus.torques),
    ] {
        if tangent.is_empty() {
            continue;
        }
        let fd: Vec<f64> = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y) / (2.0 * eps))
            .collect();
        let scale = fd.iter().fold(1e-12f64, |m, v| m.max(v.abs()));
        let err = tangent
            .iter()
            .zip(&fd)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
            / scale;
        eprintln!("{name} {subsystem} {kind:?} {what}: relative error {err:e} (scale {scale:e})");
        assert!(
            err <= 1e-5,
            "{name} {subsystem} {kind:?} tangent of {what}: relative error {err:e}"
        );
    }
    t.torques
}

#[test]
fn object_aware_arm_tangent_matches_fd() {
    check("ring-4", Subsystem::Arm(1), LocalKind::ObjectAware, 3);
    check("dual-arm", Subsystem::Arm(0), LocalKind::ObjectAware, 4);
}

/// In a stage of the continuation the local solve minimises `L + w/2 |tau - c|^2`: its
/// tangent (with the Hessian's `w I`) still matches finite differences of re-solves in
/// the same stage, and differs from the plain problem's.
#[test]
fn proximal_stage_tangent_matches_fd() {
    let plain = check("ring-4", Subsystem::Arm(1), LocalKind::ObjectAware, 3);
    let stage = Stage {
        index: 1,
        weight: 2.0,
    };
    let held = check_in(
        "ring-4",
        Subsystem::Arm(1),
        LocalKind::ObjectAware,
        3,
        stage,
    );
    let scale = plain.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let apart = plain
        .iter()
        .zip(&held)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    eprintln!("torque tangents {scale:e} plain, {apart:e} apart with the proximal term");
    assert!(apart > 0.1 * scale, "the proximal term changed nothing");
}

#[test]
fn price_only_arm_tangent_matches_fd() {
    check("dual-arm", Subsystem::Arm(1), LocalKind::PriceOnly, 5);
}

#[test]
fn object_tangent_matches_fd() {
    check("ring-4", Subsystem::Object, LocalKind::ObjectAware, 6);
}

/// The transposed response against the (finite-difference-checked) tangent: the
/// dot-product test `<adjoint(v), d> = <v, tangent(d)>` for random `v` and `d`.
fn check_adjoint(name: &str, subsystem: Subsystem, seed: u64) {
    let p = problem(name);
    let kind = LocalKind::PriceOnly;
    let mut rng = Rng(seed);
    let (first, second) = predictions(&p, subsystem, kind);
    let mut local = LocalProblem::new(&p, subsystem, kind, default_options(kind)).unwrap();
    local.respond(&first, &second).unwrap();
    let random = |rng: &mut Rng, n: usize| -> Vec<f64> { (0..n).map(|_| rng.sym()).collect() };
    let dot = |a: &[f64], b: &[f64]| -> f64 { a.iter().zip(b).map(|(x, y)| x * y).sum() };
    for _ in 0..3 {
        let (d1, d2) = (
            random(&mut rng, first.len()),
            random(&mut rng, second.len()),
        );
        let (v1, v2) = (
            random(&mut rng, first.len()),
            random(&mut rng, second.len()),
        );
        let t = local.tangent(&d1, &d2).unwrap();
        let a = local.adjoint(&v1, &v2).unwrap();
        let lhs = dot(&a.positions, &d1) + dot(&a.price, &d2);
        let rhs = dot(&v1, &t.positions) + dot(&v2, &t.price);
        let scale = dot(&a.positions, &a.positions).sqrt() * dot(&d1, &d1).sqrt()
            + dot(&a.price, &a.price).sqrt() * dot(&d2, &d2).sqrt();
        let err = (lhs - rhs).abs() / scale.max(1e-300);
        eprintln!("{name} {subsystem}: <A^T v, d> = {lhs:e}, <v, A d> = {rhs:e}, relative {err:e}");
        assert!(
            err <= 1e-10,
            "{name} {subsystem}: dot-product test failed ({err:e})"
        );
    }
}

#[test]
fn transposed_responses_pass_the_dot_product_test() {
    check_adjoint("dual-arm", Subsystem::Arm(0), 7);
    check_adjoint("ring-4", Subsystem::Arm(2), 8);
    check_adjoint("dual-arm", Subsystem::Object, 9);
}

#[test]
fn object_aware_arms_refuse_the_transposed_response() {
    let p = problem("dual-arm");
    let kind = LocalKind::ObjectAware;
    let (first, second) = predictions(&p, Subsystem::Arm(0), kind);
    let mut local = LocalProblem::new(&p, Subsystem::Arm(0), kind, default_options(kind)).unwrap();
    local.respond(&first, &second).unwrap();
    let e = local.adjoint(&first, &second).unwrap_err().to_string();
    assert!(e.contains("price-only"), "{e}");
}

/// A warmed-up local problem answers every kind of round exactly (bit for bit) as a
/// fresh one: the warm-up leaves no model, factors or torques behind.
#[test]
fn warm_up_changes_no_answer() {
    for (name, subsystem, kind) in [
        ("dual-arm", Subsystem::Arm(0), LocalKind::ObjectAware),
        ("dual-arm", Subsystem::Object, LocalKind::ObjectAware),
        ("ring-4", Subsystem::Arm(2), LocalKind::PriceOnly),
        ("ring-4", Subsystem::Object, LocalKind::PriceOnly),
    ] {
        let p = problem(name);
        let (first, second) = predictions(&p, subsystem, kind);
        let fresh = LocalProblem::new(&p, subsystem, kind, default_options(kind)).unwrap();
        let mut warm = fresh.clone();
        warm.warm_up().unwrap();
        assert_eq!(warm.torques(), fresh.torques(), "{name} {subsystem}");
        assert_eq!(warm.hessians_formed(), 0, "{name} {subsystem}");
        let mut fresh = fresh;
        let d1: Vec<f64> = first.iter().map(|v| 1e-3 * v).collect();
        for l in [&mut fresh, &mut warm] {
            l.options_mut().max_iterations = 100;
        }
        let run = |l: &mut LocalProblem| {
            let s = l.simulate(&first, &second).unwrap();
            let r = l.respond(&first, &second).unwrap();
            let t = l.tangent(&d1, &second).unwrap();
            // The second solve starts from the first one's Hessian, if it kept one.
            let r2 = l
                .respond(
                    &d1.iter()
                        .zip(&first)
                        .map(|(a, b)| a + b)
                        .collect::<Vec<_>>(),
                    &second,
                )
                .unwrap();
            (
                [
                    s.positions,
                    s.price,
                    r.positions,
                    r.price,
                    r.torques,
                    r2.positions,
                    r2.price,
                    r2.torques,
                ],
                [t.positions, t.price, t.torques],
                [
                    r.report.iterations,
                    r2.report.iterations,
                    r.report.evaluations,
                    r2.report.evaluations,
                ],
            )
        };
        let (a, b) = (run(&mut fresh), run(&mut warm));
        assert_eq!(
            a, b,
            "{name} {subsystem} {kind:?}: the warm-up changed an answer"
        );
        assert_eq!(
            fresh.hessians_formed(),
            warm.hessians_formed(),
            "{name} {subsystem}"
        );
    }
}

/// The local solves' BFGS corrections of a reused Hessian save exact Hessians and change
/// nothing of the answer: the same solution (to the solver's tolerance) as with an exact
/// Hessian at every re-form, over a sequence of rounds with moving predictions, and the
/// tangents after each still match (they use a Hessian exact at the solution, or at the
/// point of its last short Newton step).
#[test]
fn quasi_newton_updates_save_hessians_not_accuracy() {
    let p = problem("dual-arm");
    let kind = LocalKind::ObjectAware;
    let (first, second) = predictions(&p, Subsystem::Arm(0), kind);
    let mut exact_only = default_options(kind);
    exact_only.quasi_newton_updates = 0;
    let with_updates = default_options(kind);
    assert!(with_updates.quasi_newton_updates > 0);
    let mut a = LocalProblem::new(&p, Subsystem::Arm(0), kind, exact_only).unwrap();
    let mut b = LocalProblem::new(&p, Subsystem::Arm(0), kind, with_updates).unwrap();
    for k in 0..8 {
        // Predictions that move from round to round, as in a coordination (by a tenth
        // per round: with smaller moves the solves converge in so few steps that the
        // exact Hessians of both variants are the final ones and the tangents').
        let s = 1.0 + 0.1 * k as f64;
        let f: Vec<f64> = first.iter().map(|v| v * s).collect();
        let g: Vec<f64> = second.iter().map(|v| v * s).collect();
        let (ra, rb) = (a.respond(&f, &g).unwrap(), b.respond(&f, &g).unwrap());
        assert_eq!(ra.report.status, rb.report.status, "round {k}");
        let dtau = ra
            .torques
            .iter()
            .zip(&rb.torques)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(dtau <= 1e-8, "round {k}: torques {dtau:e} apart");
        let (ta, tb) = (a.tangent(&f, &g).unwrap(), b.tangent(&f, &g).unwrap());
        let scale = ta.price.iter().fold(1e-300f64, |m, v| m.max(v.abs()));
        let dt = ta
            .price
            .iter()
            .zip(&tb.price)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(dt <= 1e-6 * scale, "round {k}: tangents {dt:e} apart");
    }
    eprintln!(
        "exact Hessians formed: {} without updates, {} with",
        a.hessians_formed(),
        b.hessians_formed()
    );
    assert!(b.hessians_formed() < a.hessians_formed());
}

/// A solve whose last Newton step was at most the step tolerance leaves the exact
/// Hessian of the point before that step; the tangents use it (no new Hessian) only
/// where `cond(H)` times that step is at most `REUSE_ACROSS_LAST_STEP`, and then agree
/// with tangents from a Hessian formed at the solution itself. The ill-conditioned
/// open-loop scenario never reuses one.
#[test]
fn tangents_reuse_the_last_steps_hessian_only_where_it_is_harmless() {
    for (name, expect_reuse) in [("dual-arm", true), ("dual-arm-paper", false)] {
        let p = problem(name);
        let kind = LocalKind::ObjectAware;
        let (first, second) = predictions(&p, Subsystem::Arm(0), kind);
        let options = default_options(kind);
        let mut a = LocalProblem::new(&p, Subsystem::Arm(0), kind, options).unwrap();
        let mut reused = 0;
        for k in 0..6 {
            let s = 1.0 + 0.1 * k as f64;
            let f: Vec<f64> = first.iter().map(|v| v * s).collect();
            let g: Vec<f64> = second.iter().map(|v| v * s).collect();
            a.respond(&f, &g).unwrap();
            // The same state, allowed only a Hessian formed at its solution.
            let mut b = a.clone();
            b.options_mut().step_tolerance = 0.0;
            let (ha, hb) = (a.hessians_formed(), b.hessians_formed());
            let (ta, tb) = (a.tangent(&f, &g).unwrap(), b.tangent(&f, &g).unwrap());
            if a.hessians_formed() == ha && b.hessians_formed() > hb {
                reused += 1;
                for (what, x, y) in [
                    ("positions", &ta.positions, &tb.positions),
                    ("prices", &ta.price, &tb.price),
                    ("torques", &ta.torques, &tb.torques),
                ] {
                    let scale = y.iter().fold(1e-300f64, |m, v| m.max(v.abs()));
                    let d = x
                        .iter()
                        .zip(y)
                        .fold(0.0f64, |m, (u, v)| m.max((u - v).abs()));
                    assert!(
                        d <= 1e-6 * scale,
                        "{name} round {k}: {what} tangents {:e} apart (relative)",
                        d / scale
                    );
                }
            } else {
                assert_eq!(a.hessians_formed() - ha, b.hessians_formed() - hb);
                assert_eq!(ta.price, tb.price, "{name} round {k}");
            }
        }
        assert_eq!(
            reused > 0,
            expect_reuse,
            "{name}: reused in {reused} of 6 rounds"
        );
    }
}
