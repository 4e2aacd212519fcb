use coordinator::centralized::*;
use subsystem_node::model::Problem;
fn main() {
    let name = std::env::args().nth(1).unwrap();
    let p = Problem::new(&subsystem_node::scenario::builtin(&name).unwrap());
    for r in [0.02, 0.1, 0.5, 1.0, 5.0] {
        let mut o = default_options();
        o.trust_radius = r;
        let c = solve_centralized(&p, None, &o).unwrap();
        println!(
            "{name} radius {r}: J={} {:?} its {} t={:.3}",
            c.cost.total(),
            c.report.status,
            c.report.iterations,
            c.seconds
        );
    }
}
