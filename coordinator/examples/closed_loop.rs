//! The closed loop of docs/model.md "Receding horizon" in one process, centralised and hierarchical side by side:
//! `cargo run --release -p coordinator --example closed_loop -- [SCENARIO] [STEPS]
//! [--plain-warm-steps] [--iterations-per-step I]`.
//!
//! Prints per step the iterations, rounds and solve time of both loops, the largest
//! difference of their applied torques and both `J_cl`. `--plain-warm-steps` runs the
//! hierarchical loop's warm steps without the proximal continuation (step 0 keeps it).
use coordinator::closed_loop::{
    run_closed_loop, Centralized, ClosedLoopOptions, ClosedLoopResult, Hierarchical,
};
use coordinator::coordination::CoordinationOptions;
use coordinator::transport::InProcess;
use subsystem_node::model::Problem;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut name = "dual-arm-push".to_string();
    let mut steps = None;
    let mut plain_warm = false;
    let mut rti = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--plain-warm-steps" => plain_warm = true,
            "--iterations-per-step" => rti = Some(args.next().ok_or("I")?.parse()?),
            _ if steps.is_none() && a.parse::<usize>().is_ok() => steps = Some(a.parse()?),
            _ => name = a,
        }
    }
    let scenario = subsystem_node::scenario::builtin(&name)?;
    let mut options = ClosedLoopOptions::for_scenario(&scenario);
    options.steps = steps.unwrap_or(options.steps);
    options.iterations_per_step = rti;

    let central = run_closed_loop(&scenario, &mut Centralized::default(), &options)?;
    let coordination = CoordinationOptions::default();
    let transport = InProcess::new(
        &Problem::new(&scenario),
        coordination.method.local_kind(),
        subsystem_node::local::default_options(coordination.method.local_kind()),
    )?;
    let mut hierarchical = Hierarchical::new(transport, coordination);
    if plain_warm {
        hierarchical.warm_steps.continuation = None;
    }
    let hier = run_closed_loop(&scenario, &mut hierarchical, &options)?;

    println!(
        "{name}, {} steps{}{}",
        options.steps,
        if plain_warm {
            ", warm steps without continuation"
        } else {
            ""
        },
        rti.map_or(String::new(), |i| format!(", {i} iterations per step"))
    );
    println!("   k  central it   ms | hier it rounds    ms  status     J_k           |dtau| N m");
    for (c, h) in central.steps.iter().zip(&hier.steps) {
        let dtau = c
            .applied_torques
            .iter()
            .zip(&h.applied_torques)
            .flat_map(|(a, b)| [(a[0] - b[0]).abs(), (a[1] - b[1]).abs()])
            .fold(0.0, f64::max);
        println!(
            "{:4} {:10} {:5.1} | {:7} {:6} {:5.1}  {:9} {:<13.8} {:.1e}",
            c.k,
            c.iterations,
            1e3 * c.solve_seconds,
            h.iterations,
            h.rounds,
            1e3 * h.solve_seconds,
            format!("{:?}", h.status),
            h.step_cost,
            dtau
        );
    }
    summary("centralised", &central);
    summary("hierarchical", &hier);
    println!(
        "J_cl gap {:.1e} (relative), largest applied torque difference {:.1e} N m",
        (hier.closed_loop_cost - central.closed_loop_cost).abs() / central.closed_loop_cost,
        central.max_applied_torque_difference(&hier)
    );
    Ok(())
}

fn summary(label: &str, r: &ClosedLoopResult) {
    let warm: Vec<&_> = r.steps.iter().skip(1).collect();
    let mut times: Vec<f64> = warm.iter().map(|s| s.solve_seconds).collect();
    times.sort_by(f64::total_cmp);
    let pick = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    let iterations: usize = warm.iter().map(|s| s.iterations).sum();
    let asymmetry = r
        .steps
        .iter()
        .filter(|s| s.applied_torques.len() >= 2)
        .flat_map(|s| {
            let [a, b] = [s.applied_torques[0], s.applied_torques[1]];
            [(a[0] - b[0]).abs(), (a[1] - b[1]).abs()]
        })
        .fold(0.0, f64::max);
    println!(
        "{label}: J_cl {:.12}, warm steps: {:.2} iterations per step, solve median {:.2} ms, \
         p95 {:.2} ms, max {:.2} ms; step 0 {:.2} ms; unconverged {:?}; arms 1 and 2 \
         apply torques up to {:.3} N m apart",
        r.closed_loop_cost,
        iterations as f64 / warm.len().max(1) as f64,
        1e3 * pick(0.5),
        1e3 * pick(0.95),
        1e3 * times.last().copied().unwrap_or(0.0),
        1e3 * r.steps[0].solve_seconds,
        r.unconverged_steps(),
        asymmetry
    );
}
