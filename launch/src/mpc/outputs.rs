//! The files of `launch mpc` beside `mpc.json`:
//!
//! - `mpc.csv`: one row per step, both loops (iterations, solve time, status, `J_k`, the
//!   gap to the centralised solve of the step, the deadline, the applied torques);
//! - `closed_loop.csv` and `centralized_closed_loop.csv`: each loop's plant on its fine
//!   grid, the columns of `trajectory.csv` ([`crate::outputs`]);
//! - the figures: `angles`, `torques` and `load` over the loop's time with the pushes
//!   shaded ([`crate::figures`]), `solve_times` and `iterations`
//!   ([`super::figures`]), and `motion` ([`crate::motion`]), each loop's plant drawn.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Result;
use subsystem_node::model::{reference_at, Problem};
use subsystem_node::scenario::Scenario;

use crate::common::write_output;
use crate::figures::{self, FigureData};
use crate::outputs::{num, trajectory_csv};

use super::report::{LoopRun, StepRow};

/// What the files show.
#[derive(Debug)]
pub struct LoopPair<'a> {
    /// The scenario.
    pub scenario: &'a Scenario,
    /// The method's name, for titles and legends.
    pub method: &'a str,
    /// The hierarchical loop.
    pub hierarchical: &'a LoopRun<'a>,
    /// The centralised loop beside it.
    pub centralized: &'a LoopRun<'a>,
}

/// Writes every file but `mpc.json` (whose path is `json`, listed first) into `dir`;
/// returns the files.
pub fn write_all(pair: &LoopPair<'_>, json: PathBuf, dir: &Path) -> Result<Vec<PathBuf>> {
    let problem = Problem::new(pair.scenario);
    let mut files = vec![json];
    files.push(write_output(dir, "mpc.csv", &steps_csv(pair))?);
    for (name, r) in [
        ("closed_loop.csv", pair.hierarchical),
        ("centralized_closed_loop.csv", pair.centralized),
    ] {
        let ff = applied_per_arm(&r.rows, problem.arm_count());
        files.push(write_output(
            dir,
            name,
            &trajectory_csv(&problem, r.trajectory, &ff),
        )?);
    }
    let pushes: Vec<(f64, f64)> = pair
        .scenario
        .plant
        .pushes
        .iter()
        .map(|p| (p.start, p.start + p.duration))
        .collect();
    let reference: Vec<[f64; 2]> = pair
        .hierarchical
        .trajectory
        .times
        .iter()
        .map(|&t| reference_at(&pair.scenario.cost.position_reference, t))
        .collect();
    let title = format!("{} · closed loop · {}", pair.scenario.name, pair.method);
    let data = FigureData {
        solution: pair.hierarchical.trajectory,
        centralized: Some(pair.centralized.trajectory),
        history: &[],
        tolerance: None,
        position_reference: (problem.position_weight > 0.0).then_some(reference.as_slice()),
        title: title.clone(),
        pushes: &pushes,
    };
    files.extend(figures::write_all(&data, dir)?);
    files.extend(super::figures::write_all(
        &super::figures::StepData {
            hierarchical: &pair.hierarchical.rows,
            centralized: &pair.centralized.rows,
            interval: pair.scenario.horizon.interval,
            title,
        },
        dir,
    )?);
    files.extend(crate::motion::write_run(&problem, pair.method, &data, dir)?);
    Ok(files)
}

/// Per arm, the feed-forward torque applied at every step.
fn applied_per_arm(steps: &[StepRow], arms: usize) -> Vec<Vec<[f64; 2]>> {
    (0..arms)
        .map(|a| {
            steps
                .iter()
                .map(|s| s.applied_torques.get(a).copied().unwrap_or([f64::NAN; 2]))
                .collect()
        })
        .collect()
}

/// The header of `mpc.csv` for `arms` arms.
pub fn steps_header(arms: usize) -> String {
    let mut h: Vec<String> = ["k", "t_s"].map(String::from).to_vec();
    for prefix in ["", "centralized_"] {
        for col in [
            "iterations",
            "rounds",
            "solve_seconds",
            "status",
            "step_cost",
            "deadline_met",
        ] {
            h.push(format!("{prefix}{col}"));
        }
        if prefix.is_empty() {
            h.push("gap_to_centralized".into());
        }
        for a in 1..=arms {
            h.push(format!("{prefix}arm{a}_tau1_Nm"));
            h.push(format!("{prefix}arm{a}_tau2_Nm"));
        }
    }
    h.join(",")
}

fn steps_csv(pair: &LoopPair<'_>) -> String {
    let arms = pair.scenario.arms.len();
    let mut out = steps_header(arms);
    out.push('\n');
    for (h, c) in pair.hierarchical.rows.iter().zip(&pair.centralized.rows) {
        let _ = write!(out, "{},", h.k);
        num(&mut out, h.t);
        for s in [h, c] {
            out.push(',');
            if let Some(i) = s.iterations {
                let _ = write!(out, "{i}");
            }
            out.push(',');
            if let Some(r) = s.rounds {
                let _ = write!(out, "{r}");
            }
            out.push(',');
            if let Some(t) = s.solve_seconds {
                num(&mut out, t);
            }
            out.push(',');
            if let Some(status) = s.status.and_then(|x| serde_json::to_value(x).ok()) {
                out.push_str(status.as_str().unwrap_or("unknown"));
            }
            out.push(',');
            if let Some(j) = s.step_cost {
                num(&mut out, j);
            }
            let _ = write!(out, ",{}", s.deadline_met);
            if std::ptr::eq(s, h) {
                out.push(',');
                if let Some(g) = s.gap_to_centralized {
                    num(&mut out, g);
                }
            }
            for a in 0..arms {
                for v in s.applied_torques.get(a).copied().unwrap_or([f64::NAN; 2]) {
                    out.push(',');
                    num(&mut out, v);
                }
            }
        }
        out.push('\n');
    }
    out
}
