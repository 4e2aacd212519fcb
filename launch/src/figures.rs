//! The figures of a run, each as SVG and PNG (the `plotters` crate), 800 px wide:
//!
//! - `angles`: every arm's joint angles over time (the paper's Fig. 3);
//! - `torques`: every arm's motor torques over time (Fig. 4);
//! - `convergence`: `NSSE_z`, `NSSE_beta` and the step per iteration on a log axis, with
//!   the tolerance (Fig. 5);
//! - `load`: the object's path in the plane and the force error `f_ext - f_m` over time.
//!
//! The hierarchical solution is drawn as a wide, light, solid line and the centralised
//! one as a dark dashed line of the same colour on top of it, so that the two stay
//! visible where they coincide (as they do at the optimum).
//!
//! plotters draws each figure as SVG; resvg renders that SVG to the PNG (anti-aliased).
//! Text: plotters' `ttf` feature finds fonts through the system (fontconfig), which a
//! fresh machine may lack, and its bitmap backend with the `ab_glyph` feature drops
//! every glyph's side bearing (letters drift: "tim e"). So `launch` embeds DejaVu Sans
//! (`assets/DejaVuSans.ttf`, its Bitstream Vera licence beside it): plotters measures
//! labels with it (`ab_glyph`) and resvg sets them with it, loaded from the same bytes
//! and no system font, so every machine draws the same figures.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{anyhow, Context, Result};
use coordinator::coordination::IterationRecord;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use subsystem_node::trajectory::Trajectory;

use crate::common::write_output;

/// Width of every figure (px).
pub const WIDTH: u32 = 800;
pub(crate) const FONT: &str = "sans-serif";
/// The family name inside the embedded font file.
const FONT_FAMILY: &str = "DejaVu Sans";
static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Arm colours (the "tab10" palette), repeated past ten arms.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
/// Arms named one by one in a legend up to this many; past it, the legend names the
/// line styles only.
const LEGEND_ARMS: usize = 8;

pub(crate) fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

pub(crate) fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
            .map_err(|_| anyhow!("the embedded font DejaVuSans.ttf is not a valid font"));
    });
    result
}

pub(crate) fn drawing<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e}")
}

/// What the figures of a run show.
#[derive(Debug)]
pub struct FigureData<'a> {
    /// The hierarchical (or, alone, the centralised) solution.
    pub solution: &'a Trajectory,
    /// The centralised solution beside a hierarchical run.
    pub centralized: Option<&'a Trajectory>,
    /// Per iteration (empty for the centralised solve alone).
    pub history: &'a [IterationRecord],
    /// The stopping tolerance, if known.
    pub tolerance: Option<f64>,
    /// `r_ref(t_j)`, drawn in the load's path when the cost weighs it.
    pub position_reference: Option<&'a [[f64; 2]]>,
    /// Title prefix: scenario and method.
    pub title: String,
    /// Time spans `(start, end)` (s) of pushes on the load, shaded in the panels over
    /// time (a closed loop's; none for one horizon).
    pub pushes: &'a [(f64, f64)],
}

/// One figure, drawable on any backend.
pub(crate) trait Figure {
    /// The file name (without extension) and the height in pixels.
    fn file(&self) -> (&'static str, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>;
}

pub(crate) fn render<F: Figure>(figure: &F, dir: &Path) -> Result<Vec<PathBuf>> {
    let (name, height) = figure.file();
    let size = (WIDTH, height);
    let mut svg_text = String::new();
    {
        let root = SVGBackend::with_string(&mut svg_text, size).into_drawing_area();
        root.fill(&WHITE).map_err(drawing)?;
        figure.draw(&root)?;
        root.present().map_err(drawing)?;
    }
    let svg_text = without_degenerate_polylines(&svg_text);
    let svg = write_output(dir, &format!("{name}.svg"), &svg_text)?;
    let png = dir.join(format!("{name}.png"));
    let bytes =
        rasterise(&svg_text, size).with_context(|| format!("rendering {}", png.display()))?;
    std::fs::write(&png, bytes).with_context(|| format!("cannot write {}", png.display()))?;
    Ok(vec![svg, png])
}

/// `svg` without the `<polyline>` elements whose points all coincide. plotters splits a
/// dashed line into one polyline per dash, and where a dash ends at the line's end it can
/// round to a single pixel; tiny-skia then fails to stroke it and logs a warning for
/// each (ring-64's figures: eleven). Such a polyline draws nothing.
fn without_degenerate_polylines(svg: &str) -> String {
    let mut out = String::with_capacity(svg.len());
    let mut rest = svg;
    while let Some(start) = rest.find("<polyline") {
        let Some(len) = rest[start..].find("/>").map(|e| e + 2) else {
            break;
        };
        let element = &rest[start..start + len];
        let degenerate = element
            .split_once("points=\"")
            .and_then(|(_, p)| p.split_once('"'))
            .is_some_and(|(points, _)| {
                let mut it = points.split_whitespace();
                let first = it.next();
                it.all(|p| Some(p) == first)
            });
        out.push_str(&rest[..start]);
        if !degenerate {
            out.push_str(element);
        }
        rest = &rest[start + len..];
    }
    out.push_str(rest);
    out
}

/// The PNG of an SVG drawing of `size` px, its text set in the embedded font.
pub(crate) fn rasterise(svg: &str, size: (u32, u32)) -> Result<Vec<u8>> {
    let mut options = resvg::usvg::Options::default();
    {
        let fonts = options.fontdb_mut();
        fonts.load_font_data(FONT_BYTES.to_vec());
        fonts.set_sans_serif_family(FONT_FAMILY);
    }
    options.font_family = FONT_FAMILY.into();
    let tree = resvg::usvg::Tree::from_str(svg, &options).context("parsing the SVG")?;
    let mut pixmap =
        resvg::tiny_skia::Pixmap::new(size.0, size.1).context("allocating the image")?;
    resvg::render(
        &tree,
        resvg::tiny_skia::Transform::identity(),
        &mut pixmap.as_mut(),
    );
    pixmap.encode_png().context("encoding the PNG")
}

/// Writes every figure that `data` supports into `dir`; returns the files written.
pub fn write_all(data: &FigureData<'_>, dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    let mut files = Vec::new();
    files.extend(render(
        &TimePanels {
            data,
            name: "angles",
            what: "Joint angles",
            unit: "rad",
            symbol: "q",
            series: |t| &t.arm_angles,
        },
        dir,
    )?);
    files.extend(render(
        &TimePanels {
            data,
            name: "torques",
            what: "Motor torques",
            unit: "N m",
            symbol: "τ",
            series: |t| &t.motor_torques,
        },
        dir,
    )?);
    if !data.history.is_empty() {
        files.extend(render(&Convergence { data }, dir)?);
    }
    files.extend(render(&Load { data }, dir)?);
    Ok(files)
}

/// Range of `values` with a margin, never empty; `headroom` (a fraction of the span)
/// above it leaves the legend room in the upper right.
pub(crate) fn padded(values: impl Iterator<Item = f64>, headroom: f64) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = (hi - lo).max(1e-9 * lo.abs().max(1.0)).max(1e-12);
    (lo - 0.06 * span, hi + (0.06 + headroom) * span)
}

/// Tick labels for an axis over `range`: as many decimals as its span needs, no "-0".
pub(crate) fn tick_format(range: (f64, f64)) -> impl Fn(&f64) -> String {
    let span = (range.1 - range.0).abs().max(1e-300);
    let decimals = ((-span.log10()).ceil() + 1.0).clamp(0.0, 12.0) as usize;
    move |v: &f64| {
        let text = format!("{v:.decimals$}");
        if text
            .trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            text.trim_start_matches('-').to_string()
        } else {
            text
        }
    }
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A chart over the time `0..t_end` and `y`, with the mesh of every figure: ticks that
/// fit the range, a light grid, the y axis described by `y_desc`.
fn time_chart<'a, DB: DrawingBackend + 'a>(
    area: &'a DrawingArea<DB, Shift>,
    t_end: f64,
    y: (f64, f64),
    y_area: u32,
    y_desc: &str,
) -> Result<Chart<'a, DB>> {
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(y_area)
        .build_cartesian_2d(0.0..t_end, y.0..y.1)
        .map_err(drawing)?;
    let y_format = tick_format(y);
    chart
        .configure_mesh()
        .y_label_formatter(&y_format)
        .light_line_style(WHITE.mix(0.0))
        .bold_line_style(BLACK.mix(0.08))
        .x_desc("time t (s)")
        .y_desc(y_desc)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .draw()
        .map_err(drawing)?;
    Ok(chart)
}

/// Legend labels of the arms: an arm whose curves equal an earlier arm's (the mirrored
/// arms of `dual-arm` share their joint angles) says so, since its line hides the other.
fn arm_labels(arms: &[Vec<[f64; 2]>]) -> Vec<String> {
    (0..arms.len())
        .map(|a| {
            let same = (0..a).find(|&b| {
                arms[b].len() == arms[a].len()
                    && arms[b].iter().zip(&arms[a]).all(|(p, q)| {
                        (p[0] - q[0]).abs() <= 1e-9 * (1.0 + p[0].abs())
                            && (p[1] - q[1]).abs() <= 1e-9 * (1.0 + p[1].abs())
                    })
            });
            match same {
                Some(b) => format!("arm {} (= arm {}, on top)", a + 1, b + 1),
                None => format!("arm {}", a + 1),
            }
        })
        .collect()
}

fn solid_style(c: RGBColor) -> ShapeStyle {
    c.mix(0.45).stroke_width(5)
}

fn dashed_style(c: RGBColor) -> ShapeStyle {
    c.stroke_width(2)
}

/// Draws a legend for the arms (or only for the styles) and the two line styles.
fn style_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    arm_labels: &[String],
    with_centralized: bool,
    solution_label: &str,
) -> Result<()> {
    if arm_labels.len() <= LEGEND_ARMS {
        for (a, label) in arm_labels.iter().enumerate() {
            let c = colour(a);
            chart
                .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
                .map_err(drawing)?
                .label(label.clone())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], c.filled()));
        }
    }
    line_styles_legend(chart, with_centralized, solution_label)
}

/// Draws the legend of the two line styles (this solution solid, the centralised one
/// dashed) with the series labels already on the chart.
fn line_styles_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    with_centralized: bool,
    solution_label: &str,
) -> Result<()> {
    let grey = RGBColor(60, 60, 60);
    chart
        .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
        .map_err(drawing)?
        .label(solution_label.to_string())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], solid_style(grey)));
    if with_centralized {
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
            .map_err(drawing)?
            .label("centralised (dashed)")
            .legend(move |(x, y)| {
                DashedPathElement::new(vec![(x, y), (x + 20, y)], 5, 3, dashed_style(grey))
            });
    }
    draw_legend(chart)?;
    Ok(())
}

/// The legend of `chart`'s labelled series, in its upper right corner.
pub(crate) fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 15))
        .draw()
        .map_err(drawing)
}

/// A black dashed horizontal line at `y` over `x`, labelled for the legend (a
/// tolerance, a deadline).
pub(crate) fn limit_line<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    x: (f64, f64),
    y: f64,
    label: String,
) -> Result<()> {
    chart
        .draw_series(DashedLineSeries::new(
            vec![(x.0, y), (x.1, y)],
            8,
            5,
            BLACK.stroke_width(2),
        ))
        .map_err(drawing)?
        .label(label)
        .legend(|(x, y)| {
            DashedPathElement::new(vec![(x, y), (x + 20, y)], 5, 3, BLACK.stroke_width(2))
        });
    Ok(())
}

fn solution_label(data: &FigureData<'_>) -> &'static str {
    if data.centralized.is_some() {
        "hierarchical (solid)"
    } else {
        "solution"
    }
}

/// Two panels over time, one per joint: every arm's `series` (angles or torques).
struct TimePanels<'a> {
    data: &'a FigureData<'a>,
    name: &'static str,
    what: &'static str,
    unit: &'static str,
    symbol: &'static str,
    series: fn(&Trajectory) -> &Vec<Vec<[f64; 2]>>,
}

impl Figure for TimePanels<'_> {
    fn file(&self) -> (&'static str, u32) {
        (self.name, 760)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let d = self.data;
        let title = format!("{}: {}", d.title, self.what);
        let root = root.titled(&title, (FONT, 22)).map_err(drawing)?;
        let panels = root.split_evenly((2, 1));
        let times = &d.solution.times;
        let t_end = times.last().copied().unwrap_or(1.0).max(1e-9);
        for (joint, panel) in panels.iter().enumerate() {
            let mine = (self.series)(d.solution);
            let all = std::iter::once(mine)
                .chain(d.centralized.map(self.series))
                .flat_map(|arms| arms.iter().flatten().map(move |p| p[joint]));
            let legend_rows = if mine.len() <= LEGEND_ARMS {
                mine.len() + 2
            } else {
                2
            } + usize::from(!d.pushes.is_empty());
            let headroom = if joint == 0 {
                0.09 * legend_rows as f64
            } else {
                0.0
            };
            let (lo, hi) = padded(all, headroom);
            let y_desc = format!("{}{} ({})", self.symbol, ["₁", "₂"][joint], self.unit);
            let mut chart = time_chart(panel, t_end, (lo, hi), 70, &y_desc)?;
            crate::mpc::figures::mark_pushes(&mut chart, d.pushes, (lo, hi))?;
            for (a, arm) in mine.iter().enumerate() {
                chart
                    .draw_series(LineSeries::new(
                        arm.iter().enumerate().map(|(j, p)| (times[j], p[joint])),
                        solid_style(colour(a)),
                    ))
                    .map_err(drawing)?;
            }
            if let Some(c) = d.centralized {
                for (a, arm) in (self.series)(c).iter().enumerate() {
                    chart
                        .draw_series(DashedLineSeries::new(
                            arm.iter().enumerate().map(|(j, p)| (times[j], p[joint])),
                            7,
                            5,
                            dashed_style(colour(a)),
                        ))
                        .map_err(drawing)?;
                }
            }
            if joint == 0 {
                style_legend(
                    &mut chart,
                    &arm_labels(mine),
                    d.centralized.is_some(),
                    solution_label(d),
                )?;
            }
        }
        Ok(())
    }
}

/// `NSSE_z`, `NSSE_beta` and the step per iteration on a log axis, with the tolerance.
struct Convergence<'a> {
    data: &'a FigureData<'a>,
}

impl Figure for Convergence<'_> {
    fn file(&self) -> (&'static str, u32) {
        ("convergence", 520)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let d = self.data;
        let h = d.history;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        type Pick = fn(&IterationRecord) -> Option<f64>;
        let curves: [(&str, RGBColor, Pick); 3] = [
            ("NSSE_z", colour(0), |r| Some(r.nsse_z)),
            ("NSSE_beta", colour(1), |r| r.nsse_beta),
            ("step (relative)", RGBColor(120, 120, 120), |r| Some(r.step)),
        ];
        let values = h
            .iter()
            .flat_map(|r| curves.iter().filter_map(move |c| (c.2)(r)))
            .chain(d.tolerance)
            .filter(|v| positive(*v));
        let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
        // log10 of the values on a linear axis, labelled 1e<k>: plotters' own log axis
        // labels too few decades over the 25 that a run spans.
        let (lo, hi) = if lo.is_finite() {
            // Room above the data for the legend.
            let (lo, hi) = (lo.log10().floor() - 0.3, hi.log10().ceil() + 0.3);
            (lo, hi + 0.3 * (hi - lo))
        } else {
            (-16.0, 0.0)
        };
        let decades = (hi - lo).ceil() as usize;
        let every = decades.div_ceil(12).max(1) as i32;
        let last = h.last().map_or(1, |r| r.iteration).max(1);
        let title = format!("{}: convergence", d.title);
        let mut chart = ChartBuilder::on(root)
            .caption(&title, (FONT, 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(80)
            .build_cartesian_2d(0.5..(last as f64 + 0.5), lo..hi)
            .map_err(drawing)?;
        chart
            .configure_mesh()
            .light_line_style(WHITE.mix(0.0))
            .bold_line_style(BLACK.mix(0.08))
            .x_desc("coordination iteration")
            .y_desc("normalised sum-squared error (log scale)")
            .x_labels(last.min(20))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_labels(decades + 1)
            .y_label_formatter(&|y| {
                let k = y.round() as i32;
                if (y - k as f64).abs() < 1e-6 && k.rem_euclid(every) == 0 {
                    format!("1e{k}")
                } else {
                    String::new()
                }
            })
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()
            .map_err(drawing)?;
        for (label, c, pick) in curves {
            let points: Vec<(f64, f64)> = h
                .iter()
                .filter_map(|r| {
                    pick(r)
                        .filter(|v| positive(*v))
                        .map(|v| (r.iteration as f64, v.log10()))
                })
                .collect();
            if points.is_empty() {
                continue;
            }
            let width = if label.starts_with("step") { 1 } else { 2 };
            chart
                .draw_series(LineSeries::new(points.clone(), c.stroke_width(width)))
                .map_err(drawing)?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 3, c.filled())))
                .map_err(drawing)?;
        }
        if let Some(tol) = d.tolerance.filter(|t| positive(*t)) {
            limit_line(
                &mut chart,
                (0.5, last as f64 + 0.5),
                tol.log10(),
                format!("tolerance {tol:.0e}"),
            )?;
        }
        draw_legend(&mut chart)?;
        Ok(())
    }
}

/// The object's path in the plane (top) and the force error over time (bottom).
struct Load<'a> {
    data: &'a FigureData<'a>,
}

impl Figure for Load<'_> {
    fn file(&self) -> (&'static str, u32) {
        ("load", 860)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let d = self.data;
        let title = format!("{}: the load", d.title);
        let root = root.titled(&title, (FONT, 22)).map_err(drawing)?;
        let (top, bottom) = root.split_vertically(430);
        let path_colour = RGBColor(31, 119, 180);

        // The path.
        let sols: Vec<&Trajectory> = std::iter::once(d.solution).chain(d.centralized).collect();
        let reference = d.position_reference.unwrap_or(&[]);
        // Equal scale on both axes (the plot area is about 700 x 365 px), so that the path
        // keeps its shape; room above it for the legend.
        let xs = || {
            sols.iter()
                .flat_map(|t| t.object_positions.iter().map(|p| p[0]))
                .chain(reference.iter().map(|p| p[0]))
        };
        let ys = || {
            sols.iter()
                .flat_map(|t| t.object_positions.iter().map(|p| p[1]))
                .chain(reference.iter().map(|p| p[1]))
        };
        let (x0, x1) = padded(xs(), 0.0);
        let (y0, y1) = padded(ys(), 0.6);
        let aspect = 700.0 / 365.0;
        let half_height = ((y1 - y0) / 2.0).max((x1 - x0) / 2.0 / aspect);
        let (xc, yc) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let (x0, x1) = (xc - half_height * aspect, xc + half_height * aspect);
        let (y0, y1) = (yc - half_height, yc + half_height);
        let mut chart = ChartBuilder::on(&top)
            .margin(10)
            .x_label_area_size(45)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(drawing)?;
        let (x_format, y_format) = (tick_format((x0, x1)), tick_format((y0, y1)));
        chart
            .configure_mesh()
            .x_label_formatter(&x_format)
            .y_label_formatter(&y_format)
            .light_line_style(WHITE.mix(0.0))
            .bold_line_style(BLACK.mix(0.08))
            .x_desc("object x (m)")
            .y_desc("object y (m)")
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()
            .map_err(drawing)?;
        let grey = RGBColor(110, 110, 110);
        let fixed_reference = reference.windows(2).all(|w| w[0] == w[1]);
        if let (true, Some(p)) = (fixed_reference, reference.first()) {
            // A fixed reference point (the load held in place).
            chart
                .draw_series(std::iter::once(TriangleMarker::new(
                    (p[0], p[1]),
                    9,
                    grey.stroke_width(2),
                )))
                .map_err(drawing)?
                .label("reference r_ref")
                .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, grey.stroke_width(2)));
        } else if !reference.is_empty() {
            chart
                .draw_series(DashedLineSeries::new(
                    reference.iter().map(|p| (p[0], p[1])),
                    2,
                    4,
                    grey.stroke_width(2),
                ))
                .map_err(drawing)?
                .label("reference r_ref")
                .legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 20, y)], 2, 3, grey.stroke_width(2))
                });
        }
        let r = &d.solution.object_positions;
        chart
            .draw_series(LineSeries::new(
                r.iter().map(|p| (p[0], p[1])),
                solid_style(path_colour),
            ))
            .map_err(drawing)?
            .label(solution_label(d))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], solid_style(path_colour))
            });
        if let Some(c) = d.centralized {
            chart
                .draw_series(DashedLineSeries::new(
                    c.object_positions.iter().map(|p| (p[0], p[1])),
                    7,
                    5,
                    dashed_style(path_colour),
                ))
                .map_err(drawing)?
                .label("centralised (dashed)")
                .legend(move |(x, y)| {
                    DashedPathElement::new(
                        vec![(x, y), (x + 20, y)],
                        5,
                        3,
                        dashed_style(path_colour),
                    )
                });
        }
        if let (Some(first), Some(last)) = (r.first(), r.last()) {
            chart
                .draw_series(std::iter::once(Circle::new(
                    (first[0], first[1]),
                    6,
                    BLACK.filled(),
                )))
                .map_err(drawing)?
                .label("start")
                .legend(|(x, y)| Circle::new((x + 10, y), 5, BLACK.filled()));
            chart
                .draw_series(std::iter::once(Cross::new(
                    (last[0], last[1]),
                    7,
                    BLACK.stroke_width(2),
                )))
                .map_err(drawing)?
                .label("end")
                .legend(|(x, y)| Cross::new((x + 10, y), 5, BLACK.stroke_width(2)));
        }
        draw_legend(&mut chart)?;

        self.force_error(&bottom, &sols)
    }
}

impl Load<'_> {
    /// The force error over time, of this solution and the centralised one.
    fn force_error<DB: DrawingBackend>(
        &self,
        bottom: &DrawingArea<DB, Shift>,
        sols: &[&Trajectory],
    ) -> Result<()> {
        let d = self.data;
        let times = &d.solution.times;
        let t_end = times.last().copied().unwrap_or(1.0).max(1e-9);
        let (f0, f1) = padded(
            sols.iter()
                .flat_map(|t| t.force_error.iter().flatten().copied()),
            0.45,
        );
        let y_desc = "force error f_ext − f_m (N)";
        let mut chart = time_chart(bottom, t_end, (f0, f1), 80, y_desc)?;
        crate::mpc::figures::mark_pushes(&mut chart, d.pushes, (f0, f1))?;
        for (k, name) in ["x", "y"].into_iter().enumerate() {
            let c = colour(k + 2);
            let f = &d.solution.force_error;
            chart
                .draw_series(LineSeries::new(
                    f.iter().enumerate().map(|(j, e)| (times[j], e[k])),
                    solid_style(c),
                ))
                .map_err(drawing)?
                .label(format!("{name} component"))
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], c.filled()));
            if let Some(central) = d.centralized {
                chart
                    .draw_series(DashedLineSeries::new(
                        central
                            .force_error
                            .iter()
                            .enumerate()
                            .map(|(j, e)| (times[j], e[k])),
                        7,
                        5,
                        dashed_style(c),
                    ))
                    .map_err(drawing)?;
            }
        }
        line_styles_legend(&mut chart, d.centralized.is_some(), solution_label(d))
    }
}

#[cfg(test)]
mod tests {
    use super::without_degenerate_polylines;

    #[test]
    fn drops_only_polylines_whose_points_coincide() {
        let svg = concat!(
            "<svg>\n",
            "<polyline stroke=\"#1F77B4\" points=\"777,571 778,571 \"/>\n",
            "<polyline stroke=\"#1F77B4\" points=\"789,571 789,571 \"/>\n",
            "<polyline stroke=\"#D62728\" points=\"80,502 \"/>\n",
            "<circle cx=\"1\" cy=\"2\" r=\"3\"/>\n",
            "</svg>\n"
        );
        assert_eq!(
            without_degenerate_polylines(svg),
            concat!(
                "<svg>\n",
                "<polyline stroke=\"#1F77B4\" points=\"777,571 778,571 \"/>\n",
                "\n",
                "\n",
                "<circle cx=\"1\" cy=\"2\" r=\"3\"/>\n",
                "</svg>\n"
            )
        );
        let plain = "<svg><rect x=\"0\"/></svg>";
        assert_eq!(without_degenerate_polylines(plain), plain);
    }
}
