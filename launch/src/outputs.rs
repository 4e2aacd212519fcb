//! The files of a run beside `result.json`, written by `launch` from the result alone
//! (whichever transport ran it): the trajectories are recomputed on the coupled model
//! from the result's feed-forward torques (one cheap simulation each, docs/model.md
//! "Discretisation").
//!
//! - `trajectory.csv`: the run's solution on the grid `t_j`, `j = 0 .. Nf` (`Nf + 1`
//!   rows after the header);
//! - `centralized_trajectory.csv`: the centralised solution, same columns (beside a
//!   hierarchical run);
//! - `history.csv`: one row per coordination iteration;
//! - the figures of [`crate::figures`], SVG and PNG;
//! - the picture of the robot moving, [`crate::motion`]: SVG, PNG and an HTML animation.
//!
//! Columns carry their units in their names (`_rad`, `_rad_s`, `_Nm`, `_m`, `_m_s`,
//! `_N`). Torques are defined on the intervals `j = 0 .. Nf-1`: their cells are empty in
//! the last row.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use coordinator::coordination::IterationRecord;
use coordinator::report::RunResult;
use subsystem_node::model::Problem;
use subsystem_node::trajectory::{coupled_trajectory, Trajectory};
use tracing::warn;

use crate::common::write_output;
use crate::figures::{self, FigureData};

/// Writes every output of `result` (whose `result.json` is in `dir`) and returns the
/// files written, `result.json` first. `tolerance` is drawn in the convergence figure.
pub fn write_all(
    result: &RunResult,
    problem: &Problem,
    tolerance: Option<f64>,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    let mut files = vec![dir.join("result.json")];
    if !result.history.is_empty() {
        files.push(write_output(
            dir,
            "history.csv",
            &history_csv(&result.history),
        )?);
    }
    let solution = match trajectory(problem, &result.torques) {
        Ok(t) => Some(t),
        Err(e) => {
            // A diverged run has no trajectory to show; its history still tells why.
            warn!(error = %format!("{e:#}"), "no trajectory files or figures: the run's torques do not simulate");
            None
        }
    };
    let centralized = if result.centralized_torques.is_empty() {
        None
    } else {
        Some(trajectory(problem, &result.centralized_torques).context("the centralised torques")?)
    };
    let Some(solution) = solution else {
        return Ok(files);
    };
    files.push(write_output(
        dir,
        "trajectory.csv",
        &trajectory_csv(problem, &solution, &result.torques),
    )?);
    if let Some(c) = &centralized {
        files.push(write_output(
            dir,
            "centralized_trajectory.csv",
            &trajectory_csv(problem, c, &result.centralized_torques),
        )?);
    }
    let data = FigureData {
        solution: &solution,
        centralized: centralized.as_ref(),
        history: &result.history,
        tolerance,
        position_reference: (problem.position_weight > 0.0)
            .then_some(problem.position_reference.as_slice()),
        title: format!("{} · {}", result.scenario, result.method),
        pushes: &[],
    };
    files.extend(figures::write_all(&data, dir)?);
    files.extend(crate::motion::write_run(
        problem,
        &result.method,
        &data,
        dir,
    )?);
    Ok(files)
}

fn trajectory(problem: &Problem, torques: &[Vec<[f64; 2]>]) -> Result<Trajectory> {
    let flat: Vec<f64> = torques.iter().flatten().flatten().copied().collect();
    let (_, t) = coupled_trajectory(problem, &flat).context("simulating the coupled model")?;
    Ok(t)
}

/// Formats a number for CSV: shortest round-trip text (decimal, or exponent for very
/// small or large magnitudes), empty when not finite.
pub(crate) fn num(out: &mut String, v: f64) {
    if v == 0.0 || (v.is_finite() && (1e-4..1e15).contains(&v.abs())) {
        let _ = write!(out, "{v}");
    } else if v.is_finite() {
        let _ = write!(out, "{v:e}");
    }
}

/// The header of a trajectory file for `arms` arms.
pub fn trajectory_header(arms: usize) -> Vec<String> {
    let mut h = vec!["time_s".to_string()];
    for a in 1..=arms {
        for col in [
            "q1_rad",
            "q2_rad",
            "w1_rad_s",
            "w2_rad_s",
            "motor_tau1_Nm",
            "motor_tau2_Nm",
            "ff_tau1_Nm",
            "ff_tau2_Nm",
        ] {
            h.push(format!("arm{a}_{col}"));
        }
    }
    for col in [
        "object_x_m",
        "object_y_m",
        "object_vx_m_s",
        "object_vy_m_s",
        "force_error_x_N",
        "force_error_y_N",
    ] {
        h.push(col.to_string());
    }
    h
}

pub(crate) fn trajectory_csv(problem: &Problem, t: &Trajectory, ff: &[Vec<[f64; 2]>]) -> String {
    let arms = t.arm_angles.len();
    let mut out = trajectory_header(arms).join(",");
    out.push('\n');
    for (j, &time) in t.times.iter().enumerate() {
        let mut cells: Vec<String> = Vec::new();
        let mut push = |v: Option<f64>| {
            let mut s = String::new();
            if let Some(v) = v {
                num(&mut s, v);
            }
            cells.push(s);
        };
        push(Some(time));
        let interval = j / problem.substeps.max(1);
        for a in 0..arms {
            let q = t.arm_angles[a][j];
            let w = t.arm_rates[a][j];
            let m = t.motor_torques[a].get(j);
            let f = (j < t.motor_torques[a].len())
                .then(|| ff.get(a).and_then(|arm| arm.get(interval)))
                .flatten();
            push(Some(q[0]));
            push(Some(q[1]));
            push(Some(w[0]));
            push(Some(w[1]));
            push(m.map(|m| m[0]));
            push(m.map(|m| m[1]));
            push(f.map(|f| f[0]));
            push(f.map(|f| f[1]));
        }
        let r = t.object_positions[j];
        let v = t.object_velocities[j];
        let e = t.force_error[j];
        for x in [r[0], r[1], v[0], v[1], e[0], e[1]] {
            push(Some(x));
        }
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out
}

/// The header of `history.csv`.
pub const HISTORY_HEADER: &str =
    "iteration,nsse_z,nsse_beta,step,cost,inner_rounds,slowest_local_seconds,seconds,elapsed_seconds,round_seconds,proximal_weight";

fn history_csv(history: &[IterationRecord]) -> String {
    let mut out = String::from(HISTORY_HEADER);
    out.push('\n');
    for r in history {
        let _ = write!(out, "{},", r.iteration);
        num(&mut out, r.nsse_z);
        out.push(',');
        if let Some(b) = r.nsse_beta {
            num(&mut out, b);
        }
        out.push(',');
        num(&mut out, r.step);
        out.push(',');
        num(&mut out, r.cost);
        let _ = write!(out, ",{},", r.inner_rounds);
        num(&mut out, r.slowest_local_seconds);
        out.push(',');
        num(&mut out, r.seconds);
        out.push(',');
        num(&mut out, r.elapsed_seconds);
        out.push(',');
        num(&mut out, r.round_seconds);
        out.push(',');
        num(&mut out, r.proximal_weight);
        out.push('\n');
    }
    out
}

/// The end of `launch run` on either transport: writes the outputs beside `path`
/// (`result.json`), then prints the summary unless `quiet`.
pub fn finish(
    result: &RunResult,
    path: &Path,
    problem: &Problem,
    tolerance: f64,
    quiet: bool,
) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let files = write_all(result, problem, Some(tolerance), dir)?;
    if !quiet {
        crate::summary::print(result, &files);
    }
    Ok(())
}
