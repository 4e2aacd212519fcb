//! The figures of a closed loop beside the panels of [`crate::figures`] (angles, torques
//! and the load over the loop's time, the pushes shaded):
//!
//! - `solve_times`: every step's solve time, hierarchical and centralised, against the
//!   deadline `T` (a dashed line);
//! - `iterations`: every step's outer iterations, hierarchical and centralised.

use std::path::{Path, PathBuf};

use anyhow::Result;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::report::StepRow;
use crate::figures::{
    colour, draw_legend, drawing, limit_line, padded, register_font, render, tick_format, Figure,
    FONT,
};

/// Light shading of the pushes' spans.
const PUSH_SHADE: RGBColor = RGBColor(255, 200, 120);

/// Shades every push span `(start, end)` (s) over the chart's height `y`, under the
/// curves drawn after it; the first one is labelled for the legend.
pub(crate) fn mark_pushes<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    pushes: &[(f64, f64)],
    y: (f64, f64),
) -> Result<()> {
    // Only what falls in the plotted time: a push after a short loop's end would be a
    // rectangle of negative width.
    let t = chart.x_range();
    let shown: Vec<(f64, f64)> = pushes
        .iter()
        .map(|&(a, b)| (a.max(t.start), b.min(t.end)))
        .filter(|(a, b)| b > a)
        .collect();
    if shown.is_empty() {
        return Ok(());
    }
    let style = PUSH_SHADE.mix(0.45).filled();
    chart
        .draw_series(
            shown
                .iter()
                .map(|&(a, b)| Rectangle::new([(a, y.0), (b, y.1)], style)),
        )
        .map_err(drawing)?
        .label("push on the load")
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], style));
    Ok(())
}

/// What the per-step figures show.
#[derive(Debug)]
pub struct StepData<'a> {
    /// The hierarchical loop's steps.
    pub hierarchical: &'a [StepRow],
    /// The centralised loop's steps.
    pub centralized: &'a [StepRow],
    /// The deadline `T` (s).
    pub interval: f64,
    /// Title prefix: scenario and method.
    pub title: String,
}

/// Writes `solve_times` and `iterations`; returns the files written.
pub fn write_all(data: &StepData<'_>, dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    let mut files = render(&PerStep::solve_times(data), dir)?;
    files.extend(render(&PerStep::iterations(data), dir)?);
    Ok(files)
}

/// One figure of a figure per step: both loops' values, a marker each, and an optional
/// horizontal limit line.
struct PerStep<'a> {
    data: &'a StepData<'a>,
    name: &'static str,
    what: &'static str,
    y_desc: &'static str,
    value: fn(&StepRow) -> Option<f64>,
    limit: Option<(f64, String)>,
}

impl<'a> PerStep<'a> {
    fn solve_times(data: &'a StepData<'a>) -> Self {
        Self {
            data,
            name: "solve_times",
            what: "solve time per step",
            y_desc: "solve time (ms)",
            value: |s| s.solve_seconds.map(|t| 1e3 * t),
            limit: Some((
                1e3 * data.interval,
                format!("deadline T = {} ms", 1e3 * data.interval),
            )),
        }
    }

    fn iterations(data: &'a StepData<'a>) -> Self {
        Self {
            data,
            name: "iterations",
            what: "iterations per step",
            y_desc: "outer iterations",
            value: |s| s.iterations.map(|i| i as f64),
            limit: None,
        }
    }
}

impl Figure for PerStep<'_> {
    fn file(&self) -> (&'static str, u32) {
        (self.name, 480)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let d = self.data;
        let series = [
            ("hierarchical", colour(0), d.hierarchical),
            ("centralised", colour(1), d.centralized),
        ];
        let values = series
            .iter()
            .flat_map(|(_, _, steps)| steps.iter().filter_map(self.value))
            .chain(self.limit.as_ref().map(|l| l.0))
            .chain([0.0]);
        let (lo, hi) = padded(values, 0.35);
        let last = d.hierarchical.len().max(1) as f64;
        let title = format!("{}: {}", d.title, self.what);
        let mut chart = ChartBuilder::on(root)
            .caption(&title, (FONT, 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5..(last - 0.5), lo.max(0.0)..hi)
            .map_err(drawing)?;
        let y_format = tick_format((lo, hi));
        chart
            .configure_mesh()
            .y_label_formatter(&y_format)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .light_line_style(WHITE.mix(0.0))
            .bold_line_style(BLACK.mix(0.08))
            .x_desc("step k")
            .y_desc(self.y_desc)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()
            .map_err(drawing)?;
        for (label, c, steps) in series {
            let points: Vec<(f64, f64)> = steps
                .iter()
                .filter_map(|s| Some((s.k as f64, (self.value)(s)?)))
                .collect();
            chart
                .draw_series(LineSeries::new(points.clone(), c.stroke_width(2)))
                .map_err(drawing)?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 4, c.filled())))
                .map_err(drawing)?;
        }
        if let Some((limit, label)) = &self.limit {
            limit_line(&mut chart, (-0.5, last - 0.5), *limit, label.clone())?;
        }
        draw_legend(&mut chart)?;
        Ok(())
    }
}
