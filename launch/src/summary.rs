//! The closing summary of a hierarchical run.

use std::path::Path;

use coordinator::report::RunResult;

/// Prints the summary of `r`, whose `result.json` is at `path`.
pub fn print(r: &RunResult, path: &Path) {
    println!("scenario        {}", r.scenario);
    println!("method          {}", r.method);
    println!(
        "status          {} after {} iterations ({} rounds): {}",
        r.status, r.iterations, r.rounds, r.reason
    );
    if let Some(last) = r.history.last() {
        println!(
            "last figures    NSSE_z {:.3e}, NSSE_beta {}, step {:.3e}",
            last.nsse_z,
            last.nsse_beta
                .map(|b| format!("{b:.3e}"))
                .unwrap_or_else(|| "-".into()),
            last.step
        );
    }
    println!(
        "J hierarchical  {:.12}  (arms {:.6}, object {:.6})",
        r.cost, r.cost_split.arms, r.cost_split.object
    );
    if let (Some(c), Some(gap)) = (r.centralized_cost, r.relative_gap) {
        println!("J centralised   {c:.12}  (relative gap {gap:.3e})");
    }
    if let Some(d) = r.max_torque_difference {
        println!("max |dtau|      {d:.3e} N m (feed-forward, vs centralised)");
    }
    if r.method == "paper" {
        println!("note            the paper's scheme holds the prices at zero: its consistent point is not the optimum");
    }
    if !r.processes.is_empty() {
        let names: Vec<String> = r
            .processes
            .iter()
            .map(|p| format!("{} ({})", p.name, p.pid))
            .collect();
        println!("processes       {}", names.join(", "));
    }
    println!("wall time       {:.3} s", r.wall_seconds);
    println!("wrote           {}", path.display());
}
