use coordinator::coordination::*;
use coordinator::transport::InProcess;
use subsystem_node::model::Problem;
fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = &args[0];
    let method = match args.get(1).map(|s| s.as_str()).unwrap_or("anderson") {
        "relaxation" => Method::Relaxation { omega: None },
        "paper" => Method::Paper { omega: None },
        "newton" => Method::Newton { krylov: 40 },
        "nk" => Method::NewtonKrylov {
            krylov: std::env::var("KRYLOV")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(40),
        },
        _ => Method::Anderson {
            depth: 10,
            omega: None,
        },
    };
    let s = subsystem_node::scenario::builtin(name).unwrap();
    let p = Problem::new(&s);
    let central = coordinator::centralized::solve_centralized(
        &p,
        None,
        &coordinator::centralized::default_options(),
    )
    .unwrap();
    let mut t = InProcess::new(
        &p,
        method.local_kind(),
        subsystem_node::local::default_options(method.local_kind()),
    )
    .unwrap();
    let opts = CoordinationOptions {
        method,
        ..Default::default()
    };
    let r = coordinate(&p, &mut t, &opts).unwrap();
    for h in &r.history {
        println!(
            "{:3} nsse_z {:9.3e} nsse_b {:9.3e} step {:9.3e} J {:.12} its {:?} inner {} {:.4}s",
            h.iteration,
            h.nsse_z,
            h.nsse_beta.unwrap_or(f64::NAN),
            h.step,
            h.cost,
            h.local_iterations,
            h.inner_rounds,
            h.seconds
        );
    }
    let dtau = r
        .torques
        .iter()
        .zip(&central.torques)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    println!(
        "{:?} {} its={} J={} central={} gap={:e} dtau={:e} t={:.3}s",
        r.status,
        r.reason,
        r.iterations,
        r.cost.total(),
        central.cost.total(),
        (r.cost.total() - central.cost.total()) / central.cost.total(),
        dtau,
        r.seconds
    );
}
