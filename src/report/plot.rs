//! Chart drawing with `plotters`, the same code for the SVG and the PNG backend. Text in PNGs is
//! rasterised with `ab_glyph` from the embedded DejaVu Sans (no system font libraries needed);
//! the SVG backend writes text as `<text>` elements.

use anyhow::{anyhow, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers the embedded font as "sans-serif" (idempotent).
pub fn init_fonts() {
    REGISTER.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("embedded DejaVuSans.ttf is a valid font"));
    });
}

pub const W: u32 = 900;
pub const H: u32 = 640;

/// A fixed colour per algorithm (and a cycle for anything else).
/// Series of the non-charging scenario ("… (P1…") and teacher-aided runs get lighter shades,
/// staged pure-RL runs a darker one.
pub fn color_of(name: &str, i: usize) -> RGBColor {
    let c = base_color(name, i);
    // Lighter for P1 rules and for the teacher-aided variant, so each sits beside its
    // counterpart (P2, pure RL) in the same hue.
    let lighten = |c: RGBColor, pct: u16| {
        let l = |v: u8| (v as u16 + (255 - v as u16) * pct / 100) as u8;
        RGBColor(l(c.0), l(c.1), l(c.2))
    };
    let c = if name.contains("(P1") {
        lighten(c, 45)
    } else {
        c
    };
    if name.contains("teacher-aided") {
        lighten(c, 55)
    } else if name.contains("return guard") {
        // Brown: the return-guard one-policy recipes beside the plain one (orange); several
        // (one per recipe folder) in shades of it by `i`, their rank among themselves.
        lighten(
            RGBColor(c.0 / 2 + 60, c.1 / 3 + 50, c.2 / 6),
            [0, 12, 24, 36, 48, 60, 72, 84][i % 8],
        )
    } else if name.contains("one policy") {
        // Orange-shifted: one policy for every scenario beside the per-point specialists.
        RGBColor(c.0.max(230), c.1 / 2 + 100, c.2 / 4)
    } else if name.contains("staged") {
        // Darker: the staged recipe beside the same algorithm's one-stage run.
        RGBColor(c.0 / 5 * 3, c.1 / 5 * 3, c.2 / 5 * 3)
    } else {
        c
    }
}

fn base_color(name: &str, i: usize) -> RGBColor {
    let base = name.split(' ').next().unwrap_or(name);
    match base {
        "heuristic" => RGBColor(31, 119, 180),
        "random" => RGBColor(127, 127, 127),
        "teacher" => RGBColor(23, 190, 207),
        "maddpoc" => RGBColor(214, 39, 40),
        "ct-maddpg" => RGBColor(44, 160, 44),
        "maddpoc-nm" => RGBColor(255, 127, 14),
        "ddpoc" => RGBColor(148, 103, 189),
        "oc" => RGBColor(140, 86, 75),
        "paper" | "MADDPOC" => RGBColor(0, 0, 0),
        _ => [
            RGBColor(23, 190, 207),
            RGBColor(188, 189, 34),
            RGBColor(227, 119, 194),
            RGBColor(214, 39, 40),
            RGBColor(44, 160, 44),
            RGBColor(31, 119, 180),
        ][i % 6],
    }
}

/// One line of a [`LineChart`].
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
    /// Shaded band (x, lo, hi), e.g. min–max over layouts.
    pub band: Vec<(f64, f64, f64)>,
    pub markers: bool,
    pub dashed: bool,
}

impl Series {
    pub fn new(name: &str, color: RGBColor, points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.to_string(),
            color,
            points,
            band: vec![],
            markers: true,
            dashed: false,
        }
    }
}

#[derive(Clone, Debug)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Extra room above the data (fraction of its span) for the legend in the upper left.
    pub headroom: f64,
}

fn e<E: std::fmt::Debug>(x: E) -> anyhow::Error {
    anyhow!("drawing: {x:?}")
}

fn range(vals: impl Iterator<Item = f64>, pad_frac: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        let d = if lo.abs() > 1.0 { lo.abs() * 0.05 } else { 1.0 };
        return (lo - d, hi + d);
    }
    let pad = (hi - lo) * pad_frac;
    (lo - pad, hi + pad)
}

/// Tick label with as many decimals as the axis span needs.
fn tick(v: f64, span: f64) -> String {
    if span >= 10.0 {
        format!("{v:.0}")
    } else if span >= 2.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

fn draw_line_chart<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, c: &LineChart) -> Result<()> {
    root.fill(&WHITE).map_err(e)?;
    let xs = c.series.iter().flat_map(|s| {
        s.points
            .iter()
            .map(|p| p.0)
            .chain(s.band.iter().map(|b| b.0))
    });
    let (x0, x1) = range(xs, 0.03);
    let ys = c.series.iter().flat_map(|s| {
        s.points
            .iter()
            .map(|p| p.1)
            .chain(s.band.iter().flat_map(|b| [b.1, b.2]))
    });
    let (y0, y1) = range(ys, 0.05);
    let y1 = y1 + (y1 - y0) * c.headroom;
    let mut chart = ChartBuilder::on(root)
        .caption(&c.title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(52)
        .y_label_area_size(78)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(&c.x_label)
        .y_desc(&c.y_label)
        .axis_desc_style(("sans-serif", 18))
        .label_style(("sans-serif", 15))
        .x_label_formatter(&|v| tick(*v, x1 - x0))
        .y_label_formatter(&|v| tick(*v, y1 - y0))
        .max_light_lines(0)
        .bold_line_style(RGBColor(228, 228, 228))
        .draw()
        .map_err(e)?;
    for s in &c.series {
        if !s.band.is_empty() {
            let col = s.color.mix(0.18);
            let mut poly: Vec<(f64, f64)> = s.band.iter().map(|b| (b.0, b.2)).collect();
            poly.extend(s.band.iter().rev().map(|b| (b.0, b.1)));
            chart
                .draw_series(std::iter::once(Polygon::new(poly, col.filled())))
                .map_err(e)?;
        }
        let style = ShapeStyle {
            color: s.color.to_rgba(),
            filled: false,
            stroke_width: 2,
        };
        let anno = if s.dashed {
            chart
                .draw_series(DashedLineSeries::new(s.points.iter().copied(), 8, 5, style))
                .map_err(e)?
        } else {
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), style))
                .map_err(e)?
        };
        let col = s.color;
        let dashed = s.dashed;
        anno.label(&s.name).legend(move |(x, y)| {
            let st = ShapeStyle {
                color: col.to_rgba(),
                filled: false,
                stroke_width: if dashed { 1 } else { 3 },
            };
            PathElement::new(vec![(x, y), (x + 22, y)], st)
        });
        if s.markers {
            if s.name.contains("(P1)") {
                chart
                    .draw_series(
                        s.points
                            .iter()
                            .map(|&p| TriangleMarker::new(p, 5, s.color.filled())),
                    )
                    .map_err(e)?;
            } else {
                chart
                    .draw_series(
                        s.points
                            .iter()
                            .map(|&p| Circle::new(p, 4, s.color.filled())),
                    )
                    .map_err(e)?;
            }
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// Writes `base.svg` and `base.png`.
pub fn line_chart(base: &Path, c: &LineChart) -> Result<()> {
    render(
        base,
        (W, H),
        |root| draw_line_chart(root, c),
        |root| draw_line_chart(root, c),
    )
}

/// Renders one drawing to `base.svg` and `base.png` (each written atomically).
pub fn render<F, G>(base: &Path, size: (u32, u32), svg: F, png: G) -> Result<()>
where
    F: Fn(&DrawingArea<SVGBackend<'_>, Shift>) -> Result<()>,
    G: Fn(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<()>,
{
    init_fonts();
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        svg(&root)?;
    }
    // Appended, not `with_extension`: a base with a dot in its name ("curves_9.5k") kept its
    // stem cut off at the dot.
    let with_ext = |ext: &str| {
        let mut p = base.as_os_str().to_owned();
        p.push(".");
        p.push(ext);
        PathBuf::from(p)
    };
    crate::io::write_atomic(&with_ext("svg"), text.as_bytes())?;
    // The bitmap backend encodes by file extension: draw into a hidden temporary `.png` in the
    // same directory, then rename (atomic, like `io::write_atomic`).
    let png_path = with_ext("png");
    let dir = png_path.parent().unwrap_or(Path::new("."));
    let name = png_path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.{}.tmp.png", std::process::id()));
    {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        png(&root)?;
    }
    std::fs::rename(&tmp, &png_path).map_err(|err| {
        anyhow!(
            "renaming {} to {}: {err}",
            tmp.display(),
            png_path.display()
        )
    })?;
    Ok(())
}
