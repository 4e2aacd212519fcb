use coordinator::centralized::*;
use subsystem_node::model::Problem;
fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    for name in std::env::args().skip(1) {
        let s = subsystem_node::scenario::builtin(&name).unwrap();
        let p = Problem::new(&s);
        let sol = solve_centralized(&p, None, &default_options()).unwrap();
        println!(
            "{name}: {:?} J={} split={:?} cond={:?} t={:.4}s",
            sol.report,
            sol.cost.total(),
            sol.cost,
            sol.conditioning,
            sol.seconds
        );
        let r = &sol.trajectory.object_positions;
        println!("  load drop {:.4} m", r[0][1] - r[r.len() - 1][1]);
    }
}
