//! Which local minimum the hierarchical solve reaches when it starts from the
//! centralised solver's own iterates:
//! `cargo run --release -p coordinator --example basins -- ring-64 0 1 2 3 5 8`.
//!
//! For each `k`, the centralised trust-region Newton runs `k` iterations from the
//! initial guess, and the default coordination without its continuation (the plain path,
//! in-process) starts from the torques it reached. Printed: where each run ends, its gap to the centralised optimum, and the
//! largest torque difference from the optimum's, and the arms in another configuration
//! (torques more than 10 N m apart), with the largest difference of their first link's
//! angle over the horizon.
use coordinator::centralized::{default_options, solve_centralized};
use coordinator::coordination::{coordinate_from, CoordinationOptions};
use coordinator::transport::InProcess;
use subsystem_node::model::Problem;
use subsystem_node::trajectory::coupled_trajectory;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let name = args.next().ok_or("usage: basins SCENARIO K...")?;
    let ks = args
        .map(|a| a.parse::<usize>())
        .collect::<Result<Vec<_>, _>>()?;
    let problem = Problem::new(&subsystem_node::scenario::builtin(&name)?);
    let optimum = solve_centralized(&problem, None, &default_options())?;
    let (_, best) = coupled_trajectory(&problem, &optimum.torques)?;
    println!(
        "{name}: centralised optimum J = {:.6} after {} iterations",
        optimum.cost.total(),
        optimum.report.iterations
    );
    let per_arm = optimum.torques.len() / problem.arm_count();
    for k in ks {
        let mut options = default_options();
        options.max_iterations = k;
        let iterate = solve_centralized(&problem, None, &options)?;
        let coordination = CoordinationOptions {
            continuation: None,
            ..CoordinationOptions::default()
        };
        let kind = coordination.method.local_kind();
        let mut transport =
            InProcess::new(&problem, kind, subsystem_node::local::default_options(kind))?;
        transport.set_torques(&iterate.torques)?;
        let r = coordinate_from(&problem, &mut transport, &coordination, &iterate.torques)?;
        let (_, path) = coupled_trajectory(&problem, &r.torques)?;
        let j = r.cost.total();
        let differing: Vec<String> = (0..problem.arm_count())
            .filter_map(|a| {
                let range = a * per_arm..(a + 1) * per_arm;
                let dtau = r.torques[range.clone()]
                    .iter()
                    .zip(&optimum.torques[range])
                    .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
                let dq1 = path.arm_angles[a]
                    .iter()
                    .zip(&best.arm_angles[a])
                    .fold(0.0f64, |m, (x, y)| m.max((x[0] - y[0]).abs()));
                (dtau > 10.0).then(|| format!("arm-{} ({dtau:.1} N m, q1 {dq1:.2} rad)", a + 1))
            })
            .collect();
        let max_dtau = r
            .torques
            .iter()
            .zip(&optimum.torques)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        println!(
            "from iterate {k:>2} (J {:>10.4}): {} J = {j:.6}, gap {:+.1e}, max |dtau| {max_dtau:.1e} N m{}",
            iterate.cost.total(),
            format!("{:?}", r.status).to_lowercase(),
            (j - optimum.cost.total()) / optimum.cost.total(),
            if differing.is_empty() {
                String::new()
            } else {
                format!(", differs in {}", differing.join(", "))
            }
        );
    }
    Ok(())
}
