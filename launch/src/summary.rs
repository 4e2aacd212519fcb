//! The closing summary of a hierarchical run.

use std::path::PathBuf;

use coordinator::report::{ProcessInfo, RunResult};

/// Prints the summary of `r`; `files` are the outputs written (`result.json` first).
pub fn print(r: &RunResult, files: &[PathBuf]) {
    println!("scenario        {}", r.scenario);
    println!("method          {}", r.method);
    println!(
        "status          {} after {} iterations ({} rounds): {}",
        r.status, r.iterations, r.rounds, r.reason
    );
    let stages: Vec<f64> = r
        .history
        .iter()
        .map(|h| h.proximal_weight)
        .filter(|w| *w > 0.0)
        .collect();
    if let (Some(first), Some(last)) = (stages.first(), stages.last()) {
        println!(
            "continuation    {} proximal stages (weights {first} .. {last}), then the plain problem",
            stages.len()
        );
    }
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
    if let Some(v) = &r.verification {
        if v.is_local_minimum(1e-6) {
            println!(
                "verification    the centralised solve started at the hierarchical torques stays there ({} iterations, torques move {:.1e} N m{}): another local minimum of this nonconvex problem",
                v.iterations,
                v.max_torque_change,
                v.conditioning.map(|c| format!(", Hessian eigenvalues {:.3e} .. {:.3e}", c.min_eigenvalue, c.max_eigenvalue)).unwrap_or_default()
            );
        } else {
            println!(
                "verification    the centralised solve started at the hierarchical torques moves them by {:.3e} N m to J = {:.6} ({:?}): not a local minimum",
                v.max_torque_change, v.cost, v.status
            );
        }
    }
    if r.method == "paper" {
        println!("note            the paper's scheme holds the prices at zero: its consistent point is not the optimum (the gap above)");
    }
    print_processes(&r.processes);
    println!(
        "coordination    {:.3} s{}",
        r.coordination_seconds,
        r.error_met_seconds
            .map(|t| format!(" (NSSE within the tolerance after {t:.3} s)"))
            .unwrap_or_default()
    );
    if let Some(t) = &r.time_split {
        println!(
            "time split      {} round trips {:.3} s (the slowest subsystem's computation {:.3} s, CPU {:.3} s), the coordinator's own work {:.3} s",
            t.rounds, t.round_seconds, t.local_seconds, t.local_cpu_seconds, t.coordinator_seconds
        );
    }
    println!("wall time       {:.3} s", r.wall_seconds);
    print_files(files);
}

/// Prints the processes of a run with their ids (nothing for none).
pub fn print_processes(processes: &[ProcessInfo]) {
    if !processes.is_empty() {
        let names: Vec<String> = processes
            .iter()
            .map(|p| format!("{} ({})", p.name, p.pid))
            .collect();
        println!("processes       {}", names.join(", "));
    }
}

/// Prints where the files are: the folder, then the file names.
pub fn print_files(files: &[PathBuf]) {
    let Some(first) = files.first() else {
        return;
    };
    let dir = first
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map(|d| d.display().to_string())
        .unwrap_or_else(|| ".".into());
    println!("wrote           {dir}/");
    let names: Vec<String> = files
        .iter()
        .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    // A few names per line, so that the list stays readable in 80 columns.
    for chunk in names.chunks(4) {
        println!("                {}", chunk.join("  "));
    }
}
