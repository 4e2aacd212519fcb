//! The elements of the picture of the robot, as SVG text: the view from metres to
//! pixels, the line widths, the strokes of an answer, one pose (arms, springs, load), the
//! static ground (bases, the load's path) and the legend. `motion.svg` and `motion.html`
//! draw with the same functions.

use std::fmt::Write as _;

use super::{Motion, Pose, Style};

const SPRING: &str = "#2ca02c";
const GHOST: &str = "#b4b4b4";

/// The region drawn (m), around every point of every pose, with a margin.
#[derive(Debug, Clone, Copy)]
pub(super) struct Bounds {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Bounds {
    pub(super) fn of(posed: &[Vec<Pose>]) -> Self {
        let points = posed
            .iter()
            .flatten()
            .flat_map(|p| p.arms.iter().flatten().chain(std::iter::once(&p.load)));
        let (mut x0, mut x1, mut y0, mut y1) =
            (f64::INFINITY, -f64::INFINITY, f64::INFINITY, -f64::INFINITY);
        for p in points {
            (x0, x1) = (x0.min(p[0]), x1.max(p[0]));
            (y0, y1) = (y0.min(p[1]), y1.max(p[1]));
        }
        let margin = 0.06 * (x1 - x0).max(y1 - y0).max(1e-6);
        Self {
            x0: x0 - margin,
            x1: x1 + margin,
            y0: y0 - margin,
            y1: y1 + margin,
        }
    }

    pub(super) fn width(&self) -> f64 {
        self.x1 - self.x0
    }

    pub(super) fn height(&self) -> f64 {
        self.y1 - self.y0
    }
}

/// Metres to pixels: `scale` px per metre, the bounds' upper left corner at `origin`, y up.
#[derive(Debug, Clone, Copy)]
pub(super) struct View {
    pub(super) bounds: Bounds,
    pub(super) scale: f64,
    pub(super) origin: (f64, f64),
}

impl View {
    /// The largest view of `bounds` inside `size` px, at `origin`.
    pub(super) fn fit(bounds: Bounds, size: (f64, f64), origin: (f64, f64)) -> Self {
        let scale = (size.0 / bounds.width()).min(size.1 / bounds.height());
        Self {
            bounds,
            scale,
            origin,
        }
    }

    pub(super) fn size(&self) -> (f64, f64) {
        (
            self.bounds.width() * self.scale,
            self.bounds.height() * self.scale,
        )
    }

    pub(super) fn px(&self, p: [f64; 2]) -> [f64; 2] {
        [
            self.origin.0 + (p[0] - self.bounds.x0) * self.scale,
            self.origin.1 + (self.bounds.y1 - p[1]) * self.scale,
        ]
    }
}

/// Line widths (px) of a view: set by the shortest link's length on screen, thinner
/// past four arms (ring-64's arms stand a few pixels apart at their bases).
#[derive(Debug, Clone, Copy)]
pub(super) struct Widths {
    pub(super) solid: f64,
    pub(super) dashed: f64,
    pub(super) load: f64,
}

impl Widths {
    pub(super) fn new(view: &View, link: f64, arms: usize) -> Self {
        let crowding = (4.0 / arms.max(4) as f64).sqrt();
        let solid = ((link * view.scale / 18.0).min(7.0) * crowding).max(0.8);
        Self {
            solid,
            dashed: (0.38 * solid).max(0.5),
            load: (2.4 * solid).max(8.0),
        }
    }
}

/// The stroke of one answer (or of the grey pose at `t = 0`).
#[derive(Debug, Clone)]
struct Look {
    pub(super) colour: String,
    pub(super) width: f64,
    pub(super) opacity: f64,
    pub(super) dash: Option<String>,
    pub(super) filled_load: bool,
}

impl Look {
    fn of(style: &Style, w: &Widths) -> Self {
        if style.dashed {
            Self {
                colour: style.hex(),
                width: w.dashed,
                opacity: 1.0,
                dash: Some(format!("{:.1} {:.1}", 4.0 * w.dashed, 3.0 * w.dashed)),
                filled_load: false,
            }
        } else {
            Self {
                colour: style.hex(),
                width: w.solid,
                opacity: 0.55,
                dash: None,
                filled_load: true,
            }
        }
    }

    fn ghost(w: &Widths) -> Self {
        Self {
            colour: GHOST.into(),
            width: w.dashed,
            opacity: 0.7,
            dash: None,
            filled_load: false,
        }
    }

    /// Stroke attributes for `colour` (the look's own, or the spring's).
    fn stroke(&self, colour: &str) -> String {
        let mut s = format!(
            "stroke=\"{colour}\" stroke-width=\"{:.2}\" stroke-opacity=\"{}\"",
            self.width, self.opacity
        );
        if let Some(d) = &self.dash {
            let _ = write!(s, " stroke-dasharray=\"{d}\"");
        }
        s
    }
}

/// Text for XML attributes and elements.
pub(super) fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The scene at time `t`: the ground, the pose at `t = 0` in grey if `ghost`, then every
/// answer's pose at `t` (the first underneath).
pub(super) fn draw_scene(
    out: &mut String,
    motions: &[Motion<'_>],
    posed: &[Vec<Pose>],
    view: &View,
    w: &Widths,
    t: f64,
    ghost: bool,
) {
    draw_ground(out, motions, posed, view, w);
    if ghost {
        draw_pose(
            out,
            "ghost",
            "t = 0",
            &Look::ghost(w),
            view,
            w,
            &posed[0][0],
        );
    }
    for (m, poses) in motions.iter().zip(posed) {
        let look = Look::of(&m.style, w);
        draw_pose(
            out,
            "answer",
            &m.label,
            &look,
            view,
            w,
            &poses[m.index_at(t)],
        );
    }
}

/// One pose as `<g class="{class}">`, with one `<g class="arm">` per arm: the links
/// (base, elbow, end effector), the spring to the load, the two joints; then the load.
/// The element classes are the ones `motion.js` moves.
fn draw_pose(
    out: &mut String,
    class: &str,
    label: &str,
    look: &Look,
    view: &View,
    w: &Widths,
    pose: &Pose,
) {
    let _ = writeln!(
        out,
        "<g class=\"{class}\" data-label=\"{}\" fill=\"none\" stroke-linecap=\"round\" stroke-linejoin=\"round\">",
        escape(label)
    );
    let load = view.px(pose.load);
    let r = 0.75 * look.width;
    let joint = |class: &str, p: [f64; 2]| {
        format!(
            "<circle class=\"{class}\" cx=\"{:.1}\" cy=\"{:.1}\" r=\"{r:.2}\" fill=\"{}\" fill-opacity=\"{}\"/>",
            p[0], p[1], look.colour, look.opacity
        )
    };
    for (a, arm) in pose.arms.iter().enumerate() {
        let [b, e, h] = arm.map(|p| view.px(p));
        let links = format!(
            "<polyline class=\"links\" points=\"{:.1},{:.1} {:.1},{:.1} {:.1},{:.1}\" {}/>",
            b[0],
            b[1],
            e[0],
            e[1],
            h[0],
            h[1],
            look.stroke(&look.colour)
        );
        let spring = format!(
            "<line class=\"spring\" x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" {}/>",
            h[0],
            h[1],
            load[0],
            load[1],
            look.stroke(SPRING)
        );
        let _ = writeln!(
            out,
            "<g class=\"arm\" data-arm=\"{}\">{links}{spring}{}{}</g>",
            a + 1,
            joint("elbow", e),
            joint("hand", h)
        );
    }
    let side = w.load;
    let fill = if look.filled_load {
        format!(
            "fill=\"{}\" fill-opacity=\"{}\" stroke=\"#333333\" stroke-width=\"1\"",
            look.colour, look.opacity
        )
    } else {
        format!("fill=\"none\" {}", look.stroke(&look.colour))
    };
    let _ = writeln!(
        out,
        "<rect class=\"load\" x=\"{:.1}\" y=\"{:.1}\" width=\"{side:.1}\" height=\"{side:.1}\" {fill}/>\n</g>",
        load[0] - side / 2.0,
        load[1] - side / 2.0,
    );
}

/// The static part of a view: the load's path per answer and the bases.
fn draw_ground(
    out: &mut String,
    motions: &[Motion<'_>],
    posed: &[Vec<Pose>],
    view: &View,
    w: &Widths,
) {
    for (m, poses) in motions.iter().zip(posed) {
        let points: Vec<String> = poses
            .iter()
            .map(|p| {
                let q = view.px(p.load);
                format!("{:.1},{:.1}", q[0], q[1])
            })
            .collect();
        let _ = writeln!(
            out,
            "<polyline class=\"path\" points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"1\" stroke-opacity=\"0.6\"/>",
            points.join(" "),
            m.style.hex()
        );
    }
    let side = (2.4 * w.solid).max(5.0);
    let _ = write!(out, "<g class=\"bases\" fill=\"#333333\">");
    for arm in &posed[0][0].arms {
        let b = view.px(arm[0]);
        let _ = write!(
            out,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{side:.1}\" height=\"{side:.1}\"/>",
            b[0] - side / 2.0,
            b[1] - side / 2.0
        );
    }
    let _ = writeln!(out, "</g>");
}

/// The legend, one line from `(x, y)` (the baseline of its text).
pub(super) fn draw_legend(out: &mut String, motions: &[Motion<'_>], x: f64, y: f64) {
    let w = Widths {
        solid: 6.0,
        dashed: 2.2,
        load: 10.0,
    };
    let mut x = x;
    let _ = writeln!(out, "<g class=\"legend\" font-size=\"14\">");
    let mut item = |out: &mut String, look: &Look, colour: &str, text: &str| {
        let _ = write!(
            out,
            "<line x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" {}/>",
            y - 5.0,
            x + 26.0,
            y - 5.0,
            look.stroke(colour)
        );
        let _ = writeln!(
            out,
            "<text x=\"{:.1}\" y=\"{y:.1}\">{}</text>",
            x + 32.0,
            escape(text)
        );
        x += 44.0 + 7.4 * text.chars().count() as f64;
    };
    for m in motions {
        let look = Look::of(&m.style, &w);
        item(out, &look, &look.colour, &m.label);
    }
    item(out, &Look::of(&Style::HIERARCHICAL, &w), SPRING, "spring");
    item(out, &Look::ghost(&w), GHOST, "pose at t = 0");
    let _ = write!(
        out,
        "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"10\" height=\"10\" fill=\"#888888\"/>",
        x,
        y - 10.0
    );
    let _ = writeln!(out, "<text x=\"{:.1}\" y=\"{y:.1}\">load</text>", x + 16.0);
    let _ = writeln!(out, "</g>");
}
