//! The picture of the robot: the arms (bases, links, joints), the spring from each end
//! effector to the load, and the load, as they move.
//!
//! - `motion.svg` and `motion.png`: six instants of the motion as small multiples, every
//!   panel at the same scale over the same bounding box (the whole workspace of the run),
//!   every answer drawn in each, the pose at `t = 0` in grey behind the later ones and the
//!   load's path as a thin line;
//! - `motion.html`: an animation of the same, self-contained (inline SVG and script, no
//!   network, no other file), with play, pause, a time slider, the speed and the time
//!   shown. `motion.html#play` presses its play button on load (the same handler a click
//!   runs).
//!
//! The input is generic: the problem's geometry and one or more labelled [`Motion`]s (arm
//! angles per arm and object positions, sampled every `step` seconds), so that a motion
//! of any length (one horizon, or a closed loop over many control steps) draws the same
//! way. Answers are drawn in the given order, the first underneath: a solid [`Style`] as
//! wide light lines, a dashed one as thin dark dashes on top, so that both stay visible
//! where they coincide (as the hierarchical and the centralised answers do at the
//! optimum).
//!
//! `launch` writes every element of the drawing, for the figure and the page alike; the
//! page's script (`assets/motion.js`) only moves them, frame by frame, from the pixel
//! coordinates embedded beside it. Lines get thinner with the number of arms, so that
//! the rings stay legible.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use subsystem_node::model::Problem;
use tracing::warn;

use crate::common::write_output;
use crate::figures::{self, FigureData};

mod draw;
mod page;

use draw::{draw_legend, draw_scene, escape, Bounds, View, Widths};

/// Instants drawn in `motion.svg`.
const SNAPSHOTS: usize = 6;

/// How one answer is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Style {
    /// Stroke and fill colour (RGB).
    pub colour: [u8; 3],
    /// Thin dark dashes (drawn over a solid answer), else wide light solid lines.
    pub dashed: bool,
}

impl Style {
    /// The hierarchical answer (or any run's own answer).
    pub const HIERARCHICAL: Style = Style {
        colour: [31, 119, 180],
        dashed: false,
    };
    /// The centralised answer beside another one.
    pub const CENTRALISED: Style = Style {
        colour: [200, 40, 30],
        dashed: true,
    };
    /// The centralised answer drawn alone.
    pub const CENTRALISED_ALONE: Style = Style {
        colour: [200, 40, 30],
        dashed: false,
    };

    fn hex(&self) -> String {
        let [r, g, b] = self.colour;
        format!("#{r:02x}{g:02x}{b:02x}")
    }
}

/// One labelled motion of the problem's arms and load.
#[derive(Debug, Clone)]
pub struct Motion<'a> {
    /// Legend text.
    pub label: String,
    /// How it is drawn.
    pub style: Style,
    /// Per arm, `[q1, q2]` at every sample.
    pub arm_angles: &'a [Vec<[f64; 2]>],
    /// The object's position at every sample.
    pub object_positions: &'a [[f64; 2]],
    /// Time between samples (s).
    pub step: f64,
}

impl Motion<'_> {
    fn samples(&self) -> usize {
        self.object_positions.len()
    }

    fn duration(&self) -> f64 {
        self.samples().saturating_sub(1) as f64 * self.step
    }

    /// The sample shown at time `t` (the last one after the motion's end).
    fn index_at(&self, t: f64) -> usize {
        ((t / self.step + 1e-9).floor().max(0.0) as usize).min(self.samples() - 1)
    }
}

/// Writes `motion.svg`, `motion.png` and `motion.html` of a run's answers (the figures'
/// data: its own solution, and the centralised one beside a hierarchical run); returns
/// the files written. A motion that leaves the finite numbers (a diverged run) is not
/// drawn: a warning says so and nothing is written.
pub fn write_run(
    problem: &Problem,
    method: &str,
    data: &FigureData<'_>,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    let alone = method == "centralized";
    let mut motions = vec![Motion {
        label: if alone {
            "centralised".into()
        } else {
            format!("hierarchical ({method})")
        },
        style: if alone {
            Style::CENTRALISED_ALONE
        } else {
            Style::HIERARCHICAL
        },
        arm_angles: &data.solution.arm_angles,
        object_positions: &data.solution.object_positions,
        step: problem.step,
    }];
    if let Some(c) = data.centralized {
        motions.push(Motion {
            label: "centralised".into(),
            style: Style::CENTRALISED,
            arm_angles: &c.arm_angles,
            object_positions: &c.object_positions,
            step: problem.step,
        });
    }
    let finite = |m: &Motion| {
        m.arm_angles
            .iter()
            .flatten()
            .flatten()
            .all(|v| v.is_finite())
            && m.object_positions.iter().flatten().all(|v| v.is_finite())
    };
    if let Some(m) = motions.iter().find(|m| !finite(m)) {
        warn!(answer = %m.label, "no motion figure: the trajectory is not finite");
        return Ok(Vec::new());
    }
    write(
        problem,
        &format!("{}: the motion", data.title),
        &motions,
        dir,
    )
}

/// Writes `motion.svg`, `motion.png` and `motion.html` of `motions` (at least one, each
/// with one angle series per arm of `problem`) into `dir`; returns the files written.
pub fn write(
    problem: &Problem,
    title: &str,
    motions: &[Motion<'_>],
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    let posed = motions
        .iter()
        .map(|m| poses(problem, m).with_context(|| format!("the motion {:?}", m.label)))
        .collect::<Result<Vec<_>>>()?;
    if posed.is_empty() {
        bail!("no motion to draw");
    }
    let bounds = Bounds::of(&posed);
    let link = problem
        .scenario
        .arms
        .iter()
        .map(|a| a.links[0].length.min(a.links[1].length))
        .fold(f64::INFINITY, f64::min);
    let (svg, height) = figure(title, motions, &posed, &bounds, link);
    let svg_path = write_output(dir, "motion.svg", &svg)?;
    let png_path = dir.join("motion.png");
    let png = figures::rasterise(&svg, (figures::WIDTH, height))
        .with_context(|| format!("rendering {}", png_path.display()))?;
    std::fs::write(&png_path, png)
        .with_context(|| format!("cannot write {}", png_path.display()))?;
    let html = page::page(title, motions, &posed, &bounds, link)?;
    let html_path = write_output(dir, "motion.html", &html)?;
    Ok(vec![svg_path, png_path, html_path])
}

/// One instant: per arm its base, elbow and end effector; the load.
#[derive(Debug, Clone)]
struct Pose {
    arms: Vec<[[f64; 2]; 3]>,
    load: [f64; 2],
}

/// Every sample of `m` as a pose. The elbow is `b + l1 u(q1)`: the model's end effector
/// at `(q1, q1)` is `b + (l1 + l2) u(q1)`, so the elbow lies the fraction `l1 / (l1 + l2)`
/// of the way from the base to it (the model's kinematics, mounting angle and mirror
/// sign included, with no second copy of them here).
fn poses(problem: &Problem, m: &Motion<'_>) -> Result<Vec<Pose>> {
    let n = m.samples();
    if n == 0 {
        bail!("no samples");
    }
    if !(m.step.is_finite() && m.step > 0.0) {
        bail!("time step {} is not positive", m.step);
    }
    if m.arm_angles.len() != problem.arms.len() {
        bail!(
            "{} arm angle series for the problem's {} arms",
            m.arm_angles.len(),
            problem.arms.len()
        );
    }
    if let Some(a) = m.arm_angles.iter().position(|q| q.len() != n) {
        bail!(
            "arm {} has {} samples, the object {n}",
            a + 1,
            m.arm_angles[a].len()
        );
    }
    let finite = |p: [f64; 2]| p.iter().all(|v| v.is_finite());
    (0..n)
        .map(|j| {
            let arms = problem
                .arms
                .iter()
                .zip(&problem.scenario.arms)
                .zip(m.arm_angles)
                .map(|((model, spec), q)| {
                    let [q1, q2] = q[j];
                    let b = model.base;
                    let reach = model.position([q1, q1]);
                    let f = spec.links[0].length / (spec.links[0].length + spec.links[1].length);
                    let elbow = [b[0] + f * (reach[0] - b[0]), b[1] + f * (reach[1] - b[1])];
                    [b, elbow, model.position([q1, q2])]
                })
                .collect::<Vec<_>>();
            let load = m.object_positions[j];
            if !(finite(load) && arms.iter().flatten().all(|p| finite(*p))) {
                bail!("not finite at sample {j}");
            }
            Ok(Pose { arms, load })
        })
        .collect()
}

/// `motion.svg`: title, legend, the snapshots in a grid; returns it and its height (px).
fn figure(
    title: &str,
    motions: &[Motion<'_>],
    posed: &[Vec<Pose>],
    bounds: &Bounds,
    link: f64,
) -> (String, u32) {
    let width = f64::from(figures::WIDTH);
    let duration = motions.iter().map(Motion::duration).fold(0.0, f64::max);
    let instants: Vec<f64> = if duration > 0.0 {
        (0..SNAPSHOTS)
            .map(|k| duration * k as f64 / (SNAPSHOTS - 1) as f64)
            .collect()
    } else {
        vec![0.0]
    };
    // Wide workspaces (two arms side by side) and crowded ones (rings of many arms) in
    // two columns, others in three.
    let arms = posed[0][0].arms.len();
    let columns = if bounds.width() >= 1.4 * bounds.height() || arms >= 12 {
        2
    } else {
        3
    }
    .min(instants.len());
    let rows = instants.len().div_ceil(columns);
    let (margin, gap, label, top) = (12.0, 10.0, 22.0, 76.0);
    let panel_width = (width - 2.0 * margin - gap * (columns - 1) as f64) / columns as f64;
    let inner = panel_width - 16.0;
    let probe = View::fit(*bounds, (inner, 1.3 * inner), (0.0, 0.0));
    let panel_height = probe.size().1 + label + 16.0;
    let height = (top + rows as f64 * (panel_height + gap) + margin - gap).ceil();
    let mut out = String::new();
    let _ = writeln!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" font-family=\"sans-serif\">"
    );
    let _ = writeln!(
        out,
        "<rect width=\"100%\" height=\"100%\" fill=\"#ffffff\"/>"
    );
    let _ = writeln!(
        out,
        "<text x=\"{:.1}\" y=\"30\" font-size=\"22\" text-anchor=\"middle\">{}</text>",
        width / 2.0,
        escape(title)
    );
    draw_legend(&mut out, motions, margin, 60.0);
    for (k, &t) in instants.iter().enumerate() {
        let (col, row) = (k % columns, k / columns);
        let x = margin + col as f64 * (panel_width + gap);
        let y = top + row as f64 * (panel_height + gap);
        let size = probe.size();
        let origin = (x + (panel_width - size.0) / 2.0, y + label + 8.0);
        let view = View::fit(*bounds, size, origin);
        let w = Widths::new(&view, link, arms);
        let _ = writeln!(out, "<g class=\"panel\" data-time=\"{t}\">");
        let _ = writeln!(
            out,
            "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{panel_width:.1}\" height=\"{panel_height:.1}\" fill=\"#f8f8f8\" stroke=\"#cccccc\"/>"
        );
        let _ = writeln!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"15\">t = {t:.2} s</text>",
            x + 8.0,
            y + 18.0
        );
        draw_scene(&mut out, motions, posed, &view, &w, t, k > 0);
        let _ = writeln!(out, "</g>");
    }
    let _ = writeln!(out, "</svg>");
    (out, height as u32)
}

#[cfg(test)]
mod tests {
    use super::page::PAGE_FRAMES;
    use super::*;
    use subsystem_node::scenario::builtin;

    #[test]
    fn elbow_is_the_first_link_from_the_base_and_the_hand_the_model_s_end_effector() {
        // ring-4: mounting angles of ±45° and ±135°, so the mounting rotation matters.
        let problem = Problem::new(&builtin("ring-4").expect("ring-4"));
        let angles: Vec<Vec<[f64; 2]>> = problem
            .arms
            .iter()
            .map(|a| vec![a.q0, [0.3, -1.1]])
            .collect();
        let load = vec![[0.0, 0.0]; 2];
        let m = Motion {
            label: "x".into(),
            style: Style::HIERARCHICAL,
            arm_angles: &angles,
            object_positions: &load,
            step: 0.1,
        };
        let poses = poses(&problem, &m).expect("poses");
        for pose in &poses {
            for ((arm, spec), [b, e, h]) in problem
                .arms
                .iter()
                .zip(&problem.scenario.arms)
                .zip(&pose.arms)
            {
                let dist = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).hypot(p[1] - q[1]);
                assert_eq!(*b, arm.base);
                assert!((dist(*b, *e) - spec.links[0].length).abs() < 1e-12);
                assert!((dist(*e, *h) - spec.links[1].length).abs() < 1e-12);
            }
        }
        let [_, _, h] = poses[1].arms[2];
        let expected = problem.arms[2].position([0.3, -1.1]);
        assert_eq!(h, expected);
        // A series of the wrong length is refused, naming the arm.
        let short = vec![
            angles[0].clone(),
            angles[1].clone(),
            angles[2].clone(),
            vec![[0.0; 2]],
        ];
        let bad = Motion {
            arm_angles: &short,
            ..m.clone()
        };
        let err = format!("{:#}", poses_err(&problem, &bad));
        assert!(err.contains("arm 4 has 1 samples, the object 2"), "{err}");
    }

    fn poses_err(problem: &Problem, m: &Motion<'_>) -> anyhow::Error {
        poses(problem, m).expect_err("refused")
    }

    /// A motion far longer than one horizon (as a closed loop's plant would give) draws
    /// six instants over its whole length, and the page carries at most `PAGE_FRAMES`
    /// frames of it, the last at its end.
    #[test]
    fn a_long_motion_is_subsampled_for_the_page_and_drawn_to_its_end() {
        let problem = Problem::new(&builtin("dual-arm").expect("dual-arm"));
        let n = 5001;
        let angles: Vec<Vec<[f64; 2]>> = problem
            .arms
            .iter()
            .map(|a| {
                (0..n)
                    .map(|j| [a.q0[0] + 1e-4 * j as f64, a.q0[1]])
                    .collect()
            })
            .collect();
        let load = vec![problem.object.initial_state()[..2].try_into().expect("xy"); n];
        let m = Motion {
            label: "plant <closed loop>".into(),
            style: Style::HIERARCHICAL,
            arm_angles: &angles,
            object_positions: &load,
            step: 0.005,
        };
        let dir = std::env::temp_dir().join(format!("armada-motion-long-{}", std::process::id()));
        let files = write(&problem, "long & slow", &[m], &dir).expect("written");
        assert_eq!(files.len(), 3);
        let svg = std::fs::read_to_string(dir.join("motion.svg")).expect("svg");
        assert!(
            svg.contains("data-time=\"25\"") && svg.contains("t = 25.00 s"),
            "the last instant"
        );
        assert!(svg.contains("long &amp; slow") && svg.contains("plant &lt;closed loop&gt;"));
        let html = std::fs::read_to_string(dir.join("motion.html")).expect("html");
        let json = html
            .split_once("const DATA = ")
            .and_then(|(_, rest)| rest.split_once(";\n"))
            .map(|(json, _)| json)
            .expect("the frames");
        assert!(!json.contains('<'), "no markup inside the script");
        let data: serde_json::Value = serde_json::from_str(json).expect("JSON");
        let times = data["answers"][0]["times"].as_array().expect("times");
        assert!(
            times.len() <= PAGE_FRAMES && times.len() > PAGE_FRAMES / 2,
            "{}",
            times.len()
        );
        assert_eq!(times.last().and_then(|t| t.as_f64()), Some(25.0));
        assert_eq!(data["duration"].as_f64(), Some(25.0));
        let frame = data["answers"][0]["frames"][0].as_array().expect("a frame");
        assert_eq!(
            frame.len(),
            4 * 2 + 2,
            "elbow and hand per arm, then the load"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
