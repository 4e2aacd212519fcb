//! Hot paths of the numerical core: one coupled simulation, one adjoint gradient, one
//! exact Hessian, one warm-started object-aware local solve.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use subsystem_node::local::{default_options, LocalKind, LocalProblem, Subsystem};
use subsystem_node::model::Problem;
use subsystem_node::ocp::Ocp;
use subsystem_node::scenario::builtin;
use subsystem_node::sweep::Cluster;

fn guess(p: &Problem) -> Vec<f64> {
    p.scenario
        .initial_guess()
        .iter()
        .flat_map(|g| (0..p.intervals).flat_map(move |_| *g))
        .collect()
}

fn bench(c: &mut Criterion) {
    for name in ["dual-arm", "ring-8"] {
        let p = Problem::new(&builtin(name).unwrap());
        let tau = guess(&p);
        let mut ocp = Ocp::new(&p, Cluster::coupled(&p));
        c.bench_function(&format!("{name}/coupled_simulation"), |b| {
            b.iter(|| black_box(ocp.cost(black_box(&tau))))
        });
        c.bench_function(&format!("{name}/adjoint_gradient"), |b| {
            b.iter(|| black_box(ocp.gradient(black_box(&tau))))
        });
        if name == "dual-arm" {
            let mut h = nalgebra::DMatrix::zeros(0, 0);
            c.bench_function(&format!("{name}/exact_hessian"), |b| {
                b.iter(|| ocp.hessian(&p, black_box(&tau), &mut h))
            });
        }
    }
    // One object-aware arm: a cold solve from the initial guess and a warm one.
    let p = Problem::new(&builtin("dual-arm").unwrap());
    let seq = 2 * p.samples();
    let mut c0 = Ocp::new(&p, Cluster::coupled(&p));
    let tau = guess(&p);
    c0.gradient(&tau);
    let zb = c0.sweep().arm_positions(1).to_vec();
    let bs: Vec<f64> = c0.sweep().input_sensitivity(1).iter().map(|v| -v).collect();
    assert_eq!(zb.len(), seq);
    let fresh = LocalProblem::new(
        &p,
        Subsystem::Arm(0),
        LocalKind::ObjectAware,
        default_options(LocalKind::ObjectAware),
    )
    .unwrap();
    c.bench_function("dual-arm/local_solve_cold", |b| {
        b.iter(|| {
            let mut l = fresh.clone();
            black_box(l.respond(&zb, &bs).unwrap())
        })
    });
    let mut warm = fresh.clone();
    warm.respond(&zb, &bs).unwrap();
    c.bench_function("dual-arm/local_solve_warm", |b| {
        b.iter(|| black_box(warm.respond(&zb, &bs).unwrap()))
    });
    // Tangents of that solve: the first one forms and factorises the local Hessian,
    // the next ones reuse it (what a Newton–Krylov inner round costs an arm).
    c.bench_function("dual-arm/local_tangent_first", |b| {
        b.iter(|| {
            let mut l = warm.clone();
            black_box(l.tangent(&zb, &bs).unwrap())
        })
    });
    warm.tangent(&zb, &bs).unwrap();
    c.bench_function("dual-arm/local_tangent_next", |b| {
        b.iter(|| black_box(warm.tangent(black_box(&zb), &bs).unwrap()))
    });
    let mut object = LocalProblem::new(
        &p,
        Subsystem::Object,
        LocalKind::ObjectAware,
        default_options(LocalKind::ObjectAware),
    )
    .unwrap();
    c.bench_function("dual-arm/object_response", |b| {
        b.iter(|| black_box(object.respond(&zb, &bs).unwrap()))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(2)).warm_up_time(std::time::Duration::from_millis(500));
    targets = bench
}
criterion_main!(benches);
