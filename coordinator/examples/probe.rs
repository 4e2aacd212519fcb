use coordinator::centralized::*;
use coordinator::coordination::*;
use coordinator::transport::InProcess;
use subsystem_node::model::Problem;
use subsystem_node::ocp::Ocp;
use subsystem_node::sweep::Cluster;
fn main() {
    let name = std::env::args().nth(1).unwrap();
    let p = Problem::new(&subsystem_node::scenario::builtin(&name).unwrap());
    let central = solve_centralized(&p, None, &default_options()).unwrap();
    println!(
        "central J={} {:?} cond={:?}",
        central.cost.total(),
        central.report.status,
        central.conditioning
    );
    let method = Method::Anderson {
        depth: 10,
        omega: None,
    };
    let mut t = InProcess::new(
        &p,
        method.local_kind(),
        subsystem_node::local::default_options(method.local_kind()),
    )
    .unwrap();
    let r = coordinate(
        &p,
        &mut t,
        &CoordinationOptions {
            method,
            ..Default::default()
        },
    )
    .unwrap();
    let mut ocp = Ocp::new(&p, Cluster::coupled(&p));
    let c = conditioning(&p, &mut ocp, &r.torques);
    ocp.gradient(&r.torques);
    let g = ocp
        .sweep()
        .gradient()
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    println!(
        "hier J={} status {:?} grad_inf={:e} eig {:?}",
        r.cost.total(),
        r.status,
        g,
        c
    );
    let again = solve_centralized(&p, Some(&r.torques), &default_options()).unwrap();
    println!(
        "central from hier: J={} {:?} its {} cond={:?}",
        again.cost.total(),
        again.report.status,
        again.report.iterations,
        again.conditioning
    );
    // per-arm torque norms
    let two_n = 2 * p.intervals;
    for a in 0..p.arm_count() {
        let s = |v: &[f64]| {
            v[a * two_n..(a + 1) * two_n]
                .iter()
                .map(|x| x * x)
                .sum::<f64>()
                .sqrt()
        };
        println!(
            "arm {a}: |tau| central {:.3} hier {:.3}",
            s(&central.torques),
            s(&r.torques)
        );
    }
}
