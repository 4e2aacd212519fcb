//! `motion.html`: the template (`assets/motion.html`) filled with the drawing at `t = 0`,
//! every answer's frames in pixels (JSON) and the script that moves the drawing
//! (`assets/motion.js`). Nothing in it refers to a network or another file.

use std::fmt::Write as _;

use anyhow::{Context, Result};
use serde::Serialize;

use super::draw::{draw_legend, draw_scene, escape, Bounds, View, Widths};
use super::{Motion, Pose};

/// At most this many frames per answer (a long motion is subsampled).
pub(super) const PAGE_FRAMES: usize = 400;
/// The largest drawing (px).
const PAGE_SIZE: (f64, f64) = (760.0, 600.0);
const TEMPLATE: &str = include_str!("../../assets/motion.html");
const SCRIPT: &str = include_str!("../../assets/motion.js");

/// One answer's frames for `motion.js`: per frame its time and, in pixels, every arm's
/// elbow and end effector then the load (`4 m + 2` numbers).
#[derive(Debug, Serialize)]
struct PageAnswer {
    label: String,
    times: Vec<f64>,
    bases: Vec<[f64; 2]>,
    frames: Vec<Vec<f64>>,
    load: f64,
}

#[derive(Debug, Serialize)]
struct PageData {
    duration: f64,
    answers: Vec<PageAnswer>,
}

/// `motion.html`: the template with the drawing (at `t = 0`), the frames and the script.
pub(super) fn page(
    title: &str,
    motions: &[Motion<'_>],
    posed: &[Vec<Pose>],
    bounds: &Bounds,
    link: f64,
) -> Result<String> {
    let pad = 10.0;
    let probe = View::fit(*bounds, PAGE_SIZE, (0.0, 0.0));
    let (vw, vh) = probe.size();
    let legend = 30.0;
    // The full width whatever the workspace's shape, so that the legend fits.
    let view = View::fit(
        *bounds,
        (vw, vh),
        (pad + (PAGE_SIZE.0 - vw) / 2.0, legend + pad),
    );
    let w = Widths::new(&view, link, posed[0][0].arms.len());
    let (width, height) = (PAGE_SIZE.0 + 2.0 * pad, vh + legend + 2.0 * pad);
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        "<svg id=\"motion\" data-frame=\"0\" data-time=\"0\" width=\"{width:.0}\" height=\"{height:.0}\" viewBox=\"0 0 {width:.0} {height:.0}\" font-family=\"sans-serif\">"
    );
    draw_legend(&mut svg, motions, pad, 20.0);
    draw_scene(&mut svg, motions, posed, &view, &w, 0.0, true);
    let _ = writeln!(svg, "</svg>");
    let round = |v: f64| (v * 10.0).round() / 10.0;
    let answers = motions
        .iter()
        .zip(posed)
        .map(|(m, poses)| {
            let n = poses.len();
            let stride = (n - 1).div_ceil(PAGE_FRAMES - 1).max(1);
            let picks: Vec<usize> = (0..n)
                .step_by(stride)
                .chain(((n - 1) % stride != 0).then_some(n - 1))
                .collect();
            PageAnswer {
                label: m.label.clone(),
                times: picks.iter().map(|&j| j as f64 * m.step).collect(),
                bases: poses[0]
                    .arms
                    .iter()
                    .map(|a| view.px(a[0]).map(round))
                    .collect(),
                frames: picks
                    .iter()
                    .map(|&j| {
                        let p = &poses[j];
                        p.arms
                            .iter()
                            .flat_map(|a| [view.px(a[1]), view.px(a[2])])
                            .chain(std::iter::once(view.px(p.load)))
                            .flatten()
                            .map(round)
                            .collect()
                    })
                    .collect(),
                load: w.load,
            }
        })
        .collect();
    let data = PageData {
        duration: motions.iter().map(Motion::duration).fold(0.0, f64::max),
        answers,
    };
    // Inside <script>, "</script" or "<!--" in a label would end or confuse the script.
    let json = serde_json::to_string(&data)
        .context("encoding the frames")?
        .replace('<', "\\u003c");
    Ok(fill(
        TEMPLATE,
        &[
            ("TITLE", &escape(title)),
            ("SVG", &svg),
            ("DATA", &json),
            ("SCRIPT", SCRIPT),
        ],
    ))
}

/// `template` with every `{{NAME}}` replaced by its value, in one pass (a value's own
/// text is never read as a placeholder).
fn fill(template: &str, values: &[(&str, &str)]) -> String {
    let mut out =
        String::with_capacity(template.len() + values.iter().map(|v| v.1.len()).sum::<usize>());
    let mut rest = template;
    while let Some(start) = rest.find("{{") {
        let Some(len) = rest[start..].find("}}") else {
            break;
        };
        let name = &rest[start + 2..start + len];
        out.push_str(&rest[..start]);
        match values.iter().find(|(n, _)| *n == name) {
            Some((_, v)) => out.push_str(v),
            None => out.push_str(&rest[start..start + len + 2]),
        }
        rest = &rest[start + len + 2..];
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::fill;

    #[test]
    fn fill_replaces_each_placeholder_once_and_never_inside_values() {
        let t = "<h1>{{A}}</h1>{{B}}{{C}}";
        assert_eq!(
            fill(t, &[("A", "{{B}}"), ("B", "b")]),
            "<h1>{{B}}</h1>b{{C}}"
        );
    }
}
