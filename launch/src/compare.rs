//! `launch compare`: the centralised solve and every coordination method on one
//! scenario, side by side (in-process transport), as a table, `compare.json` and
//! `compare.md`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use coordinator::centralized::{default_options, solve_centralized};
use coordinator::coordination::{coordinate, CoordinationOptions, Method};
use coordinator::transport::InProcess;
use serde::Serialize;
use subsystem_node::local::default_options as local_options;
use subsystem_node::model::Problem;

use crate::common::{load_scenario, prepare_output_dir, write_output};

/// Arguments of `launch compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Built-in scenarios or TOML files.
    #[arg(default_values_t = vec!["dual-arm".to_string()])]
    pub scenarios: Vec<String>,
    /// Outer iteration budget of every method.
    #[arg(long, default_value_t = 500)]
    pub max_iterations: usize,
    /// Wall-clock budget of every method (s).
    #[arg(long, default_value_t = 300.0)]
    pub max_seconds: f64,
    /// Output folder for compare.json and compare.md.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
}

/// One row of the table.
#[derive(Debug, Serialize)]
pub struct Row {
    scenario: String,
    method: String,
    status: String,
    outer_iterations: usize,
    inner_rounds: usize,
    /// First iteration (counted from the first, continuation stages included) of the
    /// plain problem with NSSE_z and NSSE_beta at most 1e-6.
    iterations_to_1e6: Option<usize>,
    cost: f64,
    relative_gap: f64,
    max_torque_difference: f64,
    wall_seconds: f64,
}

/// The methods compared, in table order, each with whether it runs without the
/// continuation (`--no-continuation`; price-only methods never have one).
pub fn methods() -> coordinator::Result<Vec<(Method, bool)>> {
    let named = Method::named;
    Ok(vec![
        (named("anderson")?, false),
        (named("newton-krylov")?, false),
        (named("newton-krylov")?, true),
        (named("relaxation")?, false),
        (named("newton")?, false),
        (named("gradient")?, false),
        (named("paper")?, false),
        (named("paper")?.with_omega(1.0), false),
    ])
}

/// A method's row label: its name, with `--omega` where that changes the update and
/// `--no-continuation` where that is asked.
fn label(method: &Method, plain: bool) -> String {
    let name = method.command_line();
    if plain {
        format!("{name} --no-continuation")
    } else {
        name
    }
}

/// Runs the comparison.
pub fn run(args: CompareArgs, quiet: bool) -> Result<ExitCode> {
    let scenarios = args
        .scenarios
        .iter()
        .map(|name| load_scenario(name))
        .collect::<Result<Vec<_>>>()?;
    // Every scenario is loaded and sized before any is solved.
    for scenario in &scenarios {
        let options = coordinator::coordination::CoordinationOptions::default();
        let placement = coordinator::resources::Placement::InProcess;
        coordinator::machine::guard(scenario, &options, placement, 0)?;
    }
    prepare_output_dir(&args.out)?;
    let mut rows = Vec::new();
    for scenario in scenarios {
        let problem = Problem::new(&scenario);
        let central = solve_centralized(&problem, None, &default_options())?;
        rows.push(Row {
            scenario: scenario.name.clone(),
            method: "centralized".into(),
            status: format!("{:?}", central.report.status).to_lowercase(),
            outer_iterations: central.report.iterations,
            inner_rounds: 0,
            iterations_to_1e6: None,
            cost: central.cost.total(),
            relative_gap: 0.0,
            max_torque_difference: 0.0,
            wall_seconds: central.seconds,
        });
        for (method, plain) in methods()? {
            let kind = method.local_kind();
            let mut transport = InProcess::new(&problem, kind, local_options(kind))?;
            let mut options = CoordinationOptions {
                method,
                max_iterations: args.max_iterations,
                max_seconds: args.max_seconds,
                ..CoordinationOptions::for_method(method)
            };
            if plain {
                options.continuation = None;
            }
            let r = match coordinate(&problem, &mut transport, &options) {
                Ok(r) => r,
                Err(e) => {
                    // A method that cannot run on a scenario is a row, not the end of the table.
                    rows.push(Row {
                        scenario: scenario.name.clone(),
                        method: label(&method, plain),
                        status: format!("error: {e}"),
                        outer_iterations: 0,
                        inner_rounds: 0,
                        iterations_to_1e6: None,
                        cost: f64::NAN,
                        relative_gap: f64::NAN,
                        max_torque_difference: f64::NAN,
                        wall_seconds: f64::NAN,
                    });
                    continue;
                }
            };
            let gap = (r.cost.total() - central.cost.total()) / central.cost.total();
            let dtau = r
                .torques
                .iter()
                .zip(&central.torques)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            rows.push(Row {
                scenario: scenario.name.clone(),
                method: label(&method, plain),
                status: serde_json::to_value(r.status)?
                    .as_str()
                    .unwrap_or("")
                    .to_string(),
                outer_iterations: r.iterations,
                inner_rounds: r.rounds,
                iterations_to_1e6: r.first_iteration_at(1e-6),
                cost: r.cost.total(),
                relative_gap: gap,
                max_torque_difference: dtau,
                wall_seconds: r.seconds,
            });
            if !quiet {
                eprintln!(
                    "compare: {} {} done ({:?}, {} iterations)",
                    scenario.name,
                    label(&method, plain),
                    r.status,
                    r.iterations
                );
            }
        }
    }
    let md = markdown(&rows);
    write_output(
        &args.out,
        "compare.json",
        &serde_json::to_string_pretty(&rows)?,
    )?;
    let path = write_output(&args.out, "compare.md", &md)?;
    if !quiet {
        print!("{md}");
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| scenario | method | status | outer iterations | to NSSE 1e-6 | inner rounds | J | relative J gap | max abs(dtau) (N m) | wall (s) |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {:.6} | {:.1e} | {:.1e} | {:.3} |\n",
            r.scenario,
            r.method,
            r.status,
            r.outer_iterations,
            r.iterations_to_1e6
                .map(|i| i.to_string())
                .unwrap_or_else(|| "-".into()),
            r.inner_rounds,
            r.cost,
            r.relative_gap,
            r.max_torque_difference,
            r.wall_seconds
        ));
    }
    s
}
