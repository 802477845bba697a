//! Drawing with plotters, for both SVG and PNG from one description. Text uses the
//! DejaVu Sans font embedded in the binary (registered by [`register_font`]), so no
//! system font is needed.
//!
//! Logarithmic axes are drawn as linear axes of `log10` of the value with tick labels
//! `10^k`, which keeps one coordinate type for every plot. Data curves are drawn with
//! stroke width [`CURVE_WIDTH`] and nothing else is, so a test can count the curves of
//! an SVG as its `<polyline>`s of that width.

use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Once;

/// DejaVu Sans (Bitstream Vera licence, `coordinator/assets/DejaVuSans-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Stroke width of data curves (and only of them).
pub const CURVE_WIDTH: u32 = 2;

/// Registers the embedded font as "sans-serif" (idempotent).
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            // The font is compiled in and tested; this cannot fail at run time.
            panic!("the embedded DejaVu Sans font is not a valid TTF");
        }
    });
}

pub(crate) fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e:?}")
}

/// One data curve: points `(x, y, y_err)` in data units.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub color: RGBColor,
    pub points: Vec<(f64, f64, f64)>,
}

/// A 2D plot of curves with error bars and guide lines.
#[derive(Debug, Clone)]
pub struct Plot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_log: bool,
    pub y_log: bool,
    /// Draw a marker at each point.
    pub markers: bool,
    pub series: Vec<Series>,
    /// Horizontal guide lines (y, label).
    pub hlines: Vec<(f64, String)>,
    /// Vertical guide lines (x, label).
    pub vlines: Vec<(f64, String)>,
}

impl Plot {
    pub fn new(title: &str, x_label: &str, y_label: &str, x_log: bool, y_log: bool) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_log,
            y_log,
            markers: false,
            series: Vec::new(),
            hlines: Vec::new(),
            vlines: Vec::new(),
        }
    }
    /// Number of series with at least one drawable point.
    pub fn curve_count(&self) -> usize {
        self.series.iter().filter(|s| !self.transformed(s).is_empty()).count()
    }
    /// Drawable points `(x, y, y_lo, y_hi)` in axis units.
    fn transformed(&self, s: &Series) -> Vec<(f64, f64, f64, f64)> {
        s.points
            .iter()
            .filter_map(|&(x, y, e)| {
                let tx = axis(x, self.x_log)?;
                let ty = axis(y, self.y_log)?;
                let e = if e.is_finite() { e.abs() } else { 0.0 };
                let (lo, hi) = if self.y_log {
                    // A lower end at or below zero is drawn at a tenth of the value.
                    let lo = if y - e > 0.0 { y - e } else { y / 10.0 };
                    (lo.log10(), (y + e).log10())
                } else {
                    (y - e, y + e)
                };
                Some((tx, ty, lo, hi))
            })
            .collect()
    }
}

fn axis(v: f64, log: bool) -> Option<f64> {
    if !v.is_finite() {
        return None;
    }
    if log { (v > 0.0).then(|| v.log10()) } else { Some(v) }
}

/// `10^k` with superscript digits.
pub fn pow10_label(v: f64) -> String {
    if (v - v.round()).abs() > 1e-6 {
        return format!("{:.3}", 10f64.powf(v));
    }
    let sup: String = format!("{}", v.round() as i64)
        .chars()
        .map(|c| match c {
            '-' => '\u{207b}',
            '0' => '\u{2070}',
            '1' => '\u{00b9}',
            '2' => '\u{00b2}',
            '3' => '\u{00b3}',
            d => char::from_u32(0x2070 + d.to_digit(10).unwrap_or(0)).unwrap_or(d),
        })
        .collect();
    format!("10{sup}")
}

fn num_label(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e4).contains(&a) {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        if s == "-0" { "0".into() } else { s.into() }
    }
}

/// A padded range over values; a degenerate range is widened.
pub fn padded_range(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        let w = if log { 0.5 } else { 0.5 * lo.abs().max(1e-3) };
        return (lo - w, hi + w);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// A perceptually ordered colour for `u` in [0, 1] (viridis, cut before its pale end).
pub fn viridis(u: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 9] = [
        (68.0, 1.0, 84.0),
        (71.0, 44.0, 122.0),
        (59.0, 81.0, 139.0),
        (44.0, 113.0, 142.0),
        (33.0, 144.0, 141.0),
        (39.0, 173.0, 129.0),
        (92.0, 200.0, 99.0),
        (170.0, 220.0, 50.0),
        (253.0, 231.0, 37.0),
    ];
    let u = if u.is_finite() { u.clamp(0.0, 1.0) } else { 0.0 };
    let x = u * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |p: f64, q: f64| (p + f * (q - p)).round().clamp(0.0, 255.0) as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Colour of curve `i` of `n` (viridis up to 0.85, so the last is not pale yellow).
pub fn curve_color(i: usize, n: usize) -> RGBColor {
    viridis(if n <= 1 { 0.0 } else { 0.85 * i as f64 / (n - 1) as f64 })
}

/// Distinct colours for a handful of categories (radii).
pub fn category_color(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    C[i % C.len()]
}

/// Draws `plot` on `area`.
pub fn draw_plot<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, plot: &Plot) -> Result<()> {
    area.fill(&WHITE).map_err(err)?;
    let pts: Vec<Vec<(f64, f64, f64, f64)>> = plot.series.iter().map(|s| plot.transformed(s)).collect();
    let guide_x = plot.vlines.iter().filter_map(|(x, _)| axis(*x, plot.x_log));
    let guide_y = plot.hlines.iter().filter_map(|(y, _)| axis(*y, plot.y_log));
    let (x0, x1) = padded_range(pts.iter().flatten().map(|p| p.0).chain(guide_x), plot.x_log);
    let (y0, y1) =
        padded_range(pts.iter().flatten().flat_map(|p| [p.1, p.2.max(p.1 - 1.0), p.3]).chain(guide_y), plot.y_log);
    let mut chart = ChartBuilder::on(area)
        .caption(&plot.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    let (xl, yl) = (plot.x_log, plot.y_log);
    let xf = move |v: &f64| if xl { pow10_label(*v) } else { num_label(*v) };
    let yf = move |v: &f64| if yl { pow10_label(*v) } else { num_label(*v) };
    chart
        .configure_mesh()
        .x_desc(plot.x_label.as_str())
        .y_desc(plot.y_label.as_str())
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .x_labels(8)
        .y_labels(8)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(RGBColor(240, 240, 240))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(err)?;
    for (y, label) in &plot.hlines {
        if let Some(ty) = axis(*y, plot.y_log) {
            let s = ShapeStyle::from(&BLACK.mix(0.7)).stroke_width(1);
            chart.draw_series(std::iter::once(PathElement::new(vec![(x0, ty), (x1, ty)], s))).map_err(err)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    label.clone(),
                    (x0 + 0.02 * (x1 - x0), ty + 0.01 * (y1 - y0)),
                    ("sans-serif", 13),
                )))
                .map_err(err)?;
        }
    }
    for (x, label) in &plot.vlines {
        if let Some(tx) = axis(*x, plot.x_log) {
            let s = ShapeStyle::from(&BLACK.mix(0.7)).stroke_width(1);
            chart.draw_series(std::iter::once(PathElement::new(vec![(tx, y0), (tx, y1)], s))).map_err(err)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    label.clone(),
                    (tx + 0.01 * (x1 - x0), y1 - 0.04 * (y1 - y0)),
                    ("sans-serif", 13),
                )))
                .map_err(err)?;
        }
    }
    let mut any_label = false;
    for (s, p) in plot.series.iter().zip(&pts) {
        if p.is_empty() {
            continue;
        }
        let color = s.color;
        let line = ShapeStyle::from(&color).stroke_width(CURVE_WIDTH);
        let bar = ShapeStyle::from(&color.mix(0.6)).stroke_width(1);
        chart
            .draw_series(p.iter().filter(|q| q.3 > q.2).map(|q| ErrorBar::new_vertical(q.0, q.2, q.1, q.3, bar, 4)))
            .map_err(err)?;
        if plot.markers {
            chart.draw_series(p.iter().map(|q| Circle::new((q.0, q.1), 3, color.filled()))).map_err(err)?;
        }
        let series = chart.draw_series(LineSeries::new(p.iter().map(|q| (q.0, q.1)), line)).map_err(err)?;
        if !s.label.is_empty() {
            any_label = true;
            series
                .label(s.label.clone())
                .legend(move |(x, y)| Rectangle::new([(x, y - 4), (x + 16, y + 4)], color.filled()));
        }
    }
    if any_label {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// The files one figure was written to.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FigureFiles {
    pub svg: PathBuf,
    pub png: PathBuf,
}

/// Something that can draw itself on any plotters backend.
pub trait Drawing {
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()>;
}

impl Drawing for Plot {
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()> {
        draw_plot(area, self)
    }
}

/// Renders `d` to `dir/name.svg` and `dir/name.png`.
pub fn render<D: Drawing>(dir: &Path, name: &str, size: (u32, u32), d: &D) -> Result<FigureFiles> {
    register_font();
    let svg = dir.join(format!("{name}.svg"));
    let png = dir.join(format!("{name}.png"));
    render_to(&svg, size, d)?;
    render_to(&png, size, d)?;
    Ok(FigureFiles { svg, png })
}

/// Renders `d` to one file, SVG or PNG by its extension.
pub fn render_to<D: Drawing>(path: &Path, size: (u32, u32), d: &D) -> Result<()> {
    register_font();
    let ext = path.extension().and_then(|e| e.to_str());
    if !matches!(ext, Some("svg" | "png")) {
        anyhow::bail!("{}: the file name must end in .svg or .png", path.display());
    }
    // The backends report a file they cannot write only as a debug dump, at the end.
    std::fs::File::create(path).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    if ext == Some("svg") {
        let area = SVGBackend::new(path, size).into_drawing_area();
        d.draw(&area)?;
        area.present().map_err(err)?;
    } else {
        let area = BitMapBackend::new(path, size).into_drawing_area();
        d.draw(&area)?;
        area.present().map_err(err)?;
    }
    Ok(())
}
