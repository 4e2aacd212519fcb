//! The centralised reference solve of `dual-arm` and `ring-8`, and one in-process
//! coordination run of `dual-arm` per method.

use coordinator::centralized::{default_options, solve_centralized};
use coordinator::coordination::{coordinate, CoordinationOptions, Method};
use coordinator::transport::InProcess;
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use subsystem_node::local::default_options as local_options;
use subsystem_node::model::Problem;
use subsystem_node::scenario::builtin;

fn bench(c: &mut Criterion) {
    for name in ["dual-arm", "ring-8"] {
        let p = Problem::new(&builtin(name).unwrap());
        c.bench_function(&format!("{name}/centralized_solve"), |b| {
            b.iter(|| black_box(solve_centralized(&p, None, &default_options()).unwrap()))
        });
    }
    let p = Problem::new(&builtin("dual-arm").unwrap());
    for method in [Method::named("anderson").unwrap(), Method::default()] {
        c.bench_function(
            &format!("dual-arm/hierarchical_{}_in_process", method.name()),
            |b| {
                b.iter(|| {
                    let kind = method.local_kind();
                    let mut t = InProcess::new(&p, kind, local_options(kind)).unwrap();
                    let options = CoordinationOptions::for_method(method);
                    black_box(coordinate(&p, &mut t, &options).unwrap())
                })
            },
        );
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(std::time::Duration::from_secs(5)).warm_up_time(std::time::Duration::from_millis(500));
    targets = bench
}
criterion_main!(benches);
