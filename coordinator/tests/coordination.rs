//! Hierarchical = centralised (docs/model.md "Decomposition and prices" and "Coordination"), in
//! process: the default method lands on the centralised optimum; at the optimum's consistent
//! predictions one round changes nothing; the paper's scheme reaches consistency but not the
//! optimum; a diverging baseline says so.

use coordinator::centralized::{default_options, solve_centralized, CentralizedSolution};
use coordinator::coordination::{
    coordinate, coordinate_from, CoordinationOptions, CoordinationStatus, Method,
};
use coordinator::report::RunResult;
use coordinator::transport::{InProcess, Request, Transport};
use subsystem_node::local::add_k_times;
use subsystem_node::local::{
    default_options as local_options, LocalKind, LocalProblem, Response, Subsystem,
};
use subsystem_node::model::Problem;
use subsystem_node::ocp::Ocp;
use subsystem_node::scenario::builtin;
use subsystem_node::solver::SolveStatus;
use subsystem_node::sweep::Cluster;

fn setup(name: &str) -> (Problem, CentralizedSolution) {
    let p = Problem::new(&builtin(name).unwrap());
    let c = solve_centralized(&p, None, &default_options()).unwrap();
    assert_eq!(c.report.status, SolveStatus::Converged);
    (p, c)
}

fn named(name: &str) -> Method {
    Method::named(name).unwrap()
}

fn anderson() -> Method {
    named("anderson")
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}

fn agrees_with_centralized(
    name: &str,
    method: Method,
) -> coordinator::coordination::CoordinationResult {
    agrees_with(name, CoordinationOptions::for_method(method))
}

fn agrees_with(
    name: &str,
    options: CoordinationOptions,
) -> coordinator::coordination::CoordinationResult {
    let (p, central) = setup(name);
    let kind = options.method.local_kind();
    let mut t = in_process(&p, kind);
    let r = coordinate(&p, &mut t, &options).unwrap();
    assert_eq!(
        r.status,
        CoordinationStatus::Converged,
        "{name}: {}",
        r.reason
    );
    let gap = (r.cost.total() - central.cost.total()).abs() / central.cost.total();
    let dtau = max_diff(&r.torques, &central.torques);
    eprintln!(
        "{name}: {} iterations, gap {gap:e}, dtau {dtau:e}",
        r.iterations
    );
    assert!(gap <= 1e-8, "{name}: relative J gap {gap:e}");
    assert!(dtau <= 1e-6, "{name}: torques differ by {dtau:e}");
    r
}

/// The paper's "few iterations" (issue #7): at most 6 outer iterations to NSSE 1e-6 and
/// 10 to the full stopping test (`to_nsse` instead of 6 where the continuation's stages
/// cost more, as measured and reported in the README).
fn in_few_iterations(name: &str, r: &coordinator::coordination::CoordinationResult) {
    in_few_iterations_to(name, r, 6)
}

fn in_few_iterations_to(
    name: &str,
    r: &coordinator::coordination::CoordinationResult,
    to_nsse: usize,
) {
    // Counted from the first iteration, continuation stages included.
    let first = r.first_iteration_at(1e-6);
    eprintln!(
        "{name}: NSSE 1e-6 at iteration {first:?}, {} in all",
        r.iterations
    );
    assert!(
        first.is_some_and(|i| i <= to_nsse),
        "{name}: NSSE 1e-6 at {first:?}"
    );
    assert!(r.iterations <= 10, "{name}: {} iterations", r.iterations);
    // Every round was timed, start exchanges, solve and tangent rounds each as such.
    use coordinator::transport::RequestKind;
    assert_eq!(r.round_times.len(), r.rounds, "{name}: timed rounds");
    let count = |k: RequestKind| r.round_times.iter().filter(|t| t.kind == k).count();
    assert_eq!(count(RequestKind::Simulate), r.start_rounds, "{name}");
    let inner: usize = r.history.iter().map(|h| h.inner_rounds).sum();
    assert_eq!(inner + r.start_rounds, r.rounds, "{name}: rounds");
    assert!(count(RequestKind::Tangent) > 0 && count(RequestKind::Solve) >= r.iterations);
    assert!(r
        .round_times
        .iter()
        .all(|t| t.seconds > 0.0 && t.seconds.is_finite()));
    // Every round's slowest subsystem timed its own computation, tangent rounds as
    // well, within the round trip; the split adds up to the coordination's wall time.
    assert!(r
        .round_times
        .iter()
        .all(|t| t.local_seconds > 0.0 && t.local_seconds <= t.seconds));
    let split = r.time_split();
    assert_eq!(split.rounds, r.rounds, "{name}");
    assert!(
        (split.round_seconds + split.coordinator_seconds - r.seconds).abs() <= 1e-9,
        "{name}: {split:?} against {} s",
        r.seconds
    );
    assert!(split.local_seconds < split.round_seconds && split.critical_path_seconds() < r.seconds);
    // CPU time: positive in every round, and summed over the rounds at most the wall
    // time of the same computations (round by round the thread clock of this VM jitters
    // by up to ~0.2 ms against the wall clock, on average by 0.03%).
    assert!(
        r.round_times.iter().all(|t| t.local_cpu_seconds > 0.0),
        "{name}"
    );
    assert!(
        split.local_cpu_seconds <= 1.05 * split.local_seconds + 2e-3,
        "{name}: {split:?}"
    );
    // Up to the error test: the rounds before the first plain iteration that met it.
    let met = r.error_met_split().expect("the error test was met");
    let k = r
        .history
        .iter()
        .position(|h| {
            h.proximal_weight == 0.0 && h.nsse_z <= 1e-12 && h.nsse_beta.unwrap_or(0.0) <= 1e-12
        })
        .expect("an iteration met the error test");
    let before: usize = r.history[..k].iter().map(|h| h.inner_rounds).sum();
    assert!(
        (r.start_rounds + before..=r.start_rounds + before + 1).contains(&met.rounds),
        "{name}: {} rounds to the error test, {before} in the iterations before",
        met.rounds
    );
    assert!(
        met.round_seconds <= split.round_seconds
            && met.round_seconds < r.error_met_seconds.unwrap()
    );
}

/// The in-process transport over `kind` local problems with their default options.
fn in_process(p: &Problem, kind: LocalKind) -> InProcess {
    InProcess::new(p, kind, local_options(kind)).unwrap()
}

#[test]
fn default_agrees_with_centralized_on_dual_arm() {
    let r = agrees_with_centralized("dual-arm", Method::default());
    in_few_iterations("dual-arm", &r);
}

/// ring-4: the default's four proximal stages cost one iteration to NSSE 1e-6 (7, the
/// full test at 10); without the continuation the paper's 6 are met (6 and 8).
#[test]
fn default_agrees_with_centralized_on_ring_4() {
    let r = agrees_with_centralized("ring-4", Method::default());
    in_few_iterations_to("ring-4", &r, 7);
    let r = agrees_with(
        "ring-4",
        CoordinationOptions {
            continuation: None,
            ..CoordinationOptions::default()
        },
    );
    in_few_iterations("ring-4 without the continuation", &r);
}

#[test]
fn anderson_agrees_with_centralized_on_dual_arm() {
    agrees_with_centralized("dual-arm", anderson());
}

#[test]
fn anderson_agrees_with_centralized_on_ring_4() {
    agrees_with_centralized("ring-4", anderson());
}

#[test]
fn default_agrees_with_centralized_on_ring_8() {
    agrees_with_centralized("ring-8", Method::default());
}

/// `ring-40` has several strict local minima near the guess, and without the
/// continuation the hierarchical path reaches another one than the centralised solve
/// (J 1399.45 against 1405.00 when measured, ARCHITECTURE.md): the default's proximal
/// stages take it to the centralised one.
#[test]
fn continuation_reaches_the_centralized_minimum_on_ring_40() {
    let r = agrees_with_centralized("ring-40", Method::default());
    let stages = r.continuation_iterations();
    eprintln!("ring-40: {stages} proximal stages");
    assert!(stages > 0, "no continuation stage ran");
    assert!(r.history[..stages].iter().all(|h| h.proximal_weight > 0.0));
    assert!(r.history[stages..].iter().all(|h| h.proximal_weight == 0.0));
}

/// At the centralised optimum, with the coupled model's interactions and prices as
/// predictions, every local problem stays where it is and reports its predictions back.
#[test]
fn optimum_is_a_fixed_point_for_every_local_kind() {
    let (p, central) = setup("ring-4");
    // Object-aware, through the coordination loop.
    let options = CoordinationOptions {
        method: anderson(),
        max_iterations: 1,
        // One round of the plain problem.
        continuation: None,
        ..CoordinationOptions::default()
    };
    let mut t = in_process(&p, LocalKind::ObjectAware);
    t.set_torques(&central.torques).unwrap();
    let r = coordinate_from(&p, &mut t, &options, &central.torques).unwrap();
    let first = &r.history[0];
    assert!(
        first.nsse_z <= 1e-24,
        "object-aware NSSE_z {:e}",
        first.nsse_z
    );
    assert!(
        first.nsse_beta.unwrap() <= 1e-20,
        "object-aware NSSE_beta {:e}",
        first.nsse_beta.unwrap()
    );
    assert!(max_diff(&r.torques, &central.torques) <= 1e-10);
    // Price-only, local problems by hand.
    let mut coupled = Ocp::new(&p, Cluster::coupled(&p));
    coupled.gradient(&central.torques);
    let sw = coupled.sweep();
    let two_n = 2 * p.intervals;
    for a in 0..p.arm_count() {
        let mut local = LocalProblem::new(
            &p,
            Subsystem::Arm(a),
            LocalKind::PriceOnly,
            local_options(LocalKind::PriceOnly),
        )
        .unwrap();
        local
            .set_torques(&central.torques[a * two_n..(a + 1) * two_n])
            .unwrap();
        let k = p.arms[a].stiffness;
        let mut beta_o = vec![0.0; sw.anchor_sensitivity().len()];
        add_k_times(&k, sw.anchor_sensitivity(), &mut beta_o, -1.0);
        let resp = local.respond(sw.object_positions(), &beta_o).unwrap();
        assert!(
            max_diff(&resp.torques, &central.torques[a * two_n..(a + 1) * two_n]) <= 1e-9,
            "price-only arm {a} moved"
        );
        assert!(
            max_diff(&resp.positions, sw.arm_positions(a)) <= 1e-12,
            "price-only arm {a} positions"
        );
        let beta: Vec<f64> = sw.input_sensitivity(a).iter().map(|v| -v).collect();
        assert!(
            max_diff(&resp.price, &beta) <= 1e-9 * beta.iter().fold(1.0f64, |m, v| m.max(v.abs())),
            "price-only arm {a} price"
        );
    }
}

#[test]
fn paper_scheme_is_consistent_but_not_optimal() {
    let p_paper = Problem::new(&builtin("dual-arm-paper").unwrap());
    // The interaction-prediction iteration with prices at zero reaches the consistent
    // point; the printed P^T e rule heads there too, slowly (next test).
    let options = CoordinationOptions {
        method: named("paper").with_omega(1.0),
        ..CoordinationOptions::for_method(named("paper").with_omega(1.0))
    };
    let mut t = in_process(&p_paper, LocalKind::PriceOnly);
    let r = coordinate(&p_paper, &mut t, &options).unwrap();
    assert_eq!(r.status, CoordinationStatus::Converged, "{}", r.reason);
    assert!(r.history.iter().all(|h| h.nsse_beta.is_none()));
    let reference = solve_centralized(&p_paper, None, &default_options()).unwrap();
    let gap = (r.cost.total() - reference.cost.total()) / reference.cost.total();
    eprintln!(
        "paper: consistent after {} iterations, J {} vs centralised {} (gap {gap:.2})",
        r.iterations,
        r.cost.total(),
        reference.cost.total()
    );
    assert!(
        gap > 1.0,
        "the paper's consistent point should be far from the optimum, gap {gap}"
    );
}

#[test]
fn diverging_baseline_is_reported_as_diverged_without_nan() {
    let p = Problem::new(&builtin("ring-4").unwrap());
    let options = CoordinationOptions {
        method: named("relaxation").with_omega(1.0),
        // The undamped baseline as such.
        continuation: None,
        ..CoordinationOptions::default()
    };
    let mut t = in_process(&p, LocalKind::ObjectAware);
    let r = coordinate(&p, &mut t, &options).unwrap();
    assert!(
        matches!(
            r.status,
            CoordinationStatus::Diverged | CoordinationStatus::Stalled
        ),
        "omega = 1 should not converge on ring-4: {:?} {}",
        r.status,
        r.reason
    );
    let json = RunResult::from_coordination(&p, &r).to_json();
    assert!(
        !json.contains("NaN") && !json.contains("inf"),
        "JSON holds non-finite numbers"
    );
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["converged"], false);
    eprintln!(
        "relaxation omega=1 on ring-4: {:?} after {} iterations: {}",
        r.status, r.iterations, r.reason
    );
}

/// `gradient` (P^T e with prices) and `paper` (P^T e, prices at zero): every accepted
/// step lowers the prediction error (the line search only accepts decrease), so NSSE_z
/// falls; the runs end at the budget with a status, finite numbers, no claim of
/// convergence.
#[test]
fn transposed_gradient_rules_descend_and_report_honestly() {
    for (name, method) in [
        ("dual-arm", named("gradient")),
        ("dual-arm-paper", named("paper")),
    ] {
        let p = Problem::new(&builtin(name).unwrap());
        let options = CoordinationOptions {
            method,
            max_iterations: 12,
            ..CoordinationOptions::for_method(method)
        };
        let mut t = in_process(&p, LocalKind::PriceOnly);
        let r = coordinate(&p, &mut t, &options).unwrap();
        let first = r.history.first().unwrap().nsse_z;
        let last = r.history.last().unwrap().nsse_z;
        eprintln!(
            "{name} {}: {:?} after {} iterations ({} rounds), NSSE_z {first:e} -> {last:e}",
            method.name(),
            r.status,
            r.iterations,
            r.rounds
        );
        assert_eq!(r.status, CoordinationStatus::MaxIterations, "{}", r.reason);
        assert!(last < 0.9 * first, "{name}: NSSE_z {first:e} -> {last:e}");
        assert!(r.history.iter().all(|h| h.nsse_z.is_finite()
            && h.step.is_finite()
            && h.cost.is_finite()
            && h.inner_rounds == if h.iteration == 1 { 4 } else { 3 }));
    }
}

/// The start computed by the subsystems' exchanges (docs/model.md "Coordination") equals the
/// coupled model's interactions and prices at the guess: the first iteration from it matches the
/// first iteration from the coordinator's coupled sweep at the same torques.
#[test]
fn start_by_exchanges_matches_the_coupled_start() {
    for name in ["dual-arm", "ring-4"] {
        let p = Problem::new(&builtin(name).unwrap());
        let options = CoordinationOptions {
            method: anderson(),
            max_iterations: 1,
            ..CoordinationOptions::default()
        };
        let fresh = || in_process(&p, LocalKind::ObjectAware);
        let exchanged = coordinate(&p, &mut fresh(), &options).unwrap();
        let guess = coordinator::centralized::initial_guess(&p);
        let swept = coordinate_from(&p, &mut fresh(), &options, &guess).unwrap();
        assert!(
            exchanged.start_rounds >= 2,
            "{name}: {} start rounds",
            exchanged.start_rounds
        );
        assert_eq!(swept.start_rounds, 0);
        assert_eq!(exchanged.rounds, exchanged.start_rounds + swept.rounds);
        let (a, b) = (&exchanged.history[0], &swept.history[0]);
        eprintln!(
            "{name}: {} start rounds; NSSE_z {:e} vs {:e}, NSSE_beta {:?} vs {:?}",
            exchanged.start_rounds, a.nsse_z, b.nsse_z, a.nsse_beta, b.nsse_beta
        );
        let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-300);
        assert!(rel(a.nsse_z, b.nsse_z) <= 1e-9, "{name}: NSSE_z");
        assert!(
            rel(a.nsse_beta.unwrap(), b.nsse_beta.unwrap()) <= 1e-9,
            "{name}: NSSE_beta"
        );
        let dtau = max_diff(&exchanged.torques, &swept.torques);
        assert!(
            dtau <= 1e-10,
            "{name}: first-iteration torques differ by {dtau:e}"
        );
    }
}

/// In-process subsystems whose simulation answers drift with the round, so that the
/// start exchanges never settle.
struct Restless(InProcess);

impl Transport for Restless {
    fn exchange(
        &mut self,
        round: u64,
        requests: &[Request<'_>],
    ) -> coordinator::Result<Vec<Response>> {
        let mut responses = self.0.exchange(round, requests)?;
        for r in &mut responses {
            r.positions
                .iter_mut()
                .for_each(|p| *p += 1e-3 * round as f64);
        }
        Ok(responses)
    }
}

/// Start exchanges that do not settle end the run with a status of their own (no
/// iteration, the initial guess's torques), not with an error.
#[test]
fn start_exchanges_that_do_not_settle_are_an_outcome() {
    let p = Problem::new(&builtin("dual-arm").unwrap());
    let options = CoordinationOptions::default();
    let kind = options.method.local_kind();
    let mut t = Restless(in_process(&p, kind));
    let r = coordinate(&p, &mut t, &options).unwrap();
    assert_eq!(r.status, CoordinationStatus::StartUnsettled, "{}", r.reason);
    assert!(
        r.reason.contains("did not settle in 400 rounds"),
        "{}",
        r.reason
    );
    assert_eq!((r.iterations, r.rounds, r.start_rounds), (0, 400, 400));
    assert_eq!(r.round_times.len(), 400);
    assert_eq!(r.torques, coordinator::centralized::initial_guess(&p));
    let json = RunResult::from_coordination(&p, &r).to_json();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["status"], "start_unsettled");
    assert_eq!(v["converged"], false);
}
