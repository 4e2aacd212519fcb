//! Which local minimum the centralised solve reaches, by first trust radius:
//! `cargo run --release -p coordinator --example minima -- ring-8 0.5 5`.
use coordinator::centralized::*;
use subsystem_node::model::Problem;
fn main() {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap();
    let radii: Vec<f64> = args.map(|a| a.parse().unwrap()).collect();
    let p = Problem::new(&subsystem_node::scenario::builtin(&name).unwrap());
    for r in radii {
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
