//! Drawing with plotters, for both SVG and PNG from one description. Text uses the
//! DejaVu Sans font embedded in the binary (registered by [`register_font`]), so no
//! system font is needed.
//!
//! Logarithmic axes are drawn as linear axes of `log10` of the value, which keeps one
//! coordinate type for every plot, with ticks placed by [`log_ticks`] (decades, or
//! 1-2-5 and 1..9 times a decade on a short axis) and labelled with their value by
//! [`pow10_label`] (`10⁻³`, `2×10⁻³`). Data curves are drawn with stroke width
//! [`CURVE_WIDTH`] and nothing else is, so a test can count the curves of an SVG as its
//! `<polyline>`s of that width.

use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use schemas::report::FigureFiles;
use std::path::Path;
use std::sync::Once;

/// DejaVu Sans (Bitstream Vera licence, `coordinator/assets/DejaVuSans-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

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
    /// Drawn from unfinished tasks' snapshots: pale, hollow markers (the caller says
    /// so in the label).
    pub partial: bool,
}

impl Series {
    pub fn new(label: String, color: RGBColor, points: Vec<(f64, f64, f64)>) -> Self {
        Self { label, color, points, partial: false }
    }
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
    /// Lines of text written inside the plot area (e.g. why a panel is empty).
    pub notes: Vec<String>,
    /// The x range of a plot with nothing to draw (axis units).
    pub empty_x: (f64, f64),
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
            notes: Vec::new(),
            empty_x: (0.0, 1.0),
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

fn superscript(k: i64) -> String {
    format!("{k}")
        .chars()
        .map(|c| match c {
            '-' => '\u{207b}',
            '1' => '\u{00b9}',
            '2' => '\u{00b2}',
            '3' => '\u{00b3}',
            d => char::from_u32(0x2070 + d.to_digit(10).unwrap_or(0)).unwrap_or(d),
        })
        .collect()
}

/// The label of a log-axis tick at `v = log10(value)`: `10ᵏ` at a decade, else
/// `m×10ᵏ` with the mantissa to `sig` significant digits, trailing zeros dropped
/// (`2×10⁻³`, `3.16×10⁻⁴`), so every label is the tick's value in one notation.
pub fn pow10_label(v: f64, sig: usize) -> String {
    if (v - v.round()).abs() <= 1e-9 {
        return format!("10{}", superscript(v.round() as i64));
    }
    let mut k = v.floor() as i64;
    let scale = 10f64.powi(sig.saturating_sub(1) as i32);
    let mut m = (10f64.powf(v - k as f64) * scale).round() / scale;
    // 9.996 rounds to the next decade.
    if m >= 10.0 {
        m /= 10.0;
        k += 1;
    }
    let ms = format!("{m:.*}", sig.saturating_sub(1));
    let ms = ms.trim_end_matches('0').trim_end_matches('.');
    if ms == "1" {
        return format!("10{}", superscript(k));
    }
    format!("{ms}×10{}", superscript(k))
}

/// The fewest significant digits (3 to 8) that give the ticks distinct labels.
pub fn label_digits(ticks: &[f64]) -> usize {
    (3..=8)
        .find(|&d| {
            let mut l: Vec<String> = ticks.iter().map(|&v| pow10_label(v, d)).collect();
            l.sort();
            l.dedup();
            l.len() == ticks.len()
        })
        .unwrap_or(8)
}

fn inside(v: f64, lo: f64, hi: f64) -> bool {
    let eps = 1e-9 * (hi - lo).abs().max(1e-12);
    v >= lo - eps && v <= hi + eps
}

/// Ticks of a log axis over `[lo, hi]` (in `log10` units): `(labelled, light)`. Over
/// more than 3 decades, the decades (every second or more when there are over 8)
/// with light lines at 2..9 times each; over less, 1, 2 and 5 times each decade, or
/// 1..9 times when that gives fewer than 3; within less than that, evenly spaced
/// round values. Never fewer than 2 labelled ticks on a non-degenerate axis.
pub fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return (Vec::new(), Vec::new());
    }
    let (k0, k1) = (lo.floor() as i64 - 1, hi.ceil() as i64 + 1);
    let times = |ms: &[f64]| -> Vec<f64> {
        (k0..=k1).flat_map(|k| ms.iter().map(move |m| k as f64 + m.log10())).filter(|&v| inside(v, lo, hi)).collect()
    };
    const ALL: [f64; 9] = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0];
    if hi - lo > 3.0 {
        let decades: Vec<i64> = (k0..=k1).filter(|&k| inside(k as f64, lo, hi)).collect();
        let step = decades.len().div_ceil(8).max(1) as i64;
        let bold = decades.iter().filter(|&&k| k.rem_euclid(step) == 0).map(|&k| k as f64).collect();
        let light = if hi - lo <= 10.0 { times(&ALL) } else { decades.iter().map(|&k| k as f64).collect() };
        return (bold, light);
    }
    let b = times(&[1.0, 2.0, 5.0]);
    if b.len() >= 3 {
        return (b, times(&ALL));
    }
    let b = times(&ALL);
    if b.len() >= 3 {
        return (b, Vec::new());
    }
    // Within a short stretch of one decade: round values, evenly spaced.
    let (a, z) = (10f64.powf(lo), 10f64.powf(hi));
    let vals = linear_ticks(a, z, 5);
    (vals.into_iter().filter(|&x| x > 0.0).map(f64::log10).filter(|&v| inside(v, lo, hi)).collect(), Vec::new())
}

/// About `n` round values (1, 2 or 5 times a power of ten apart) within `[lo, hi]`.
pub fn linear_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Vec::new();
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let e = raw.log10().floor() as i32;
    let p = 10f64.powi(e);
    let m = [1.0, 2.0, 5.0, 10.0].into_iter().find(|&m| m * p >= raw * 0.999).unwrap_or(10.0);
    let step = m * p;
    let (i0, i1) = ((lo / step).ceil() as i64, (hi / step).floor() as i64);
    // i * m / 10^-e rather than i * step: 0.3, not 0.30000000000000004.
    (i0..=i1).map(|i| if e < 0 { i as f64 * m / 10f64.powi(-e) } else { i as f64 * step }).collect()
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

/// An f64 axis with the ticks given (plotters' `WithKeyPoints` over an f64 range has
/// no value formatter, which the mesh needs; the labels come from our formatters).
struct Ticked {
    inner: plotters::coord::types::RangedCoordf64,
    bold: Vec<f64>,
    light: Vec<f64>,
}

impl Ticked {
    fn new(lo: f64, hi: f64, (bold, light): (Vec<f64>, Vec<f64>)) -> Self {
        Self { inner: (lo..hi).into(), bold, light }
    }
}

impl Ranged for Ticked {
    type ValueType = f64;
    type FormatOption = plotters::coord::ranged1d::DefaultFormatting;
    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }
    fn key_points<H: plotters::coord::ranged1d::KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() { self.light.clone() } else { self.bold.clone() }
    }
}

/// Labelled and light tick positions of one axis over `[lo, hi]` (axis units).
fn axis_ticks(lo: f64, hi: f64, log: bool) -> (Vec<f64>, Vec<f64>) {
    if log {
        return log_ticks(lo, hi);
    }
    let bold = linear_ticks(lo, hi, 8);
    let step = if bold.len() >= 2 { bold[1] - bold[0] } else { hi - lo };
    (bold, linear_ticks(lo, hi, ((hi - lo) / step * 5.0).round().max(1.0) as usize))
}

/// Where a vertical guide's label goes: right of the line, or left of it (anchored
/// at its end) when the line is in the right 40% of the plot, so it is not cut off.
fn vline_label_anchor(tx: f64, x0: f64, x1: f64) -> (f64, HPos) {
    if tx > x0 + 0.6 * (x1 - x0) { (tx - 0.01 * (x1 - x0), HPos::Right) } else { (tx + 0.01 * (x1 - x0), HPos::Left) }
}

/// A plot's chart: both axes in axis units (`log10` of a log axis's values).
type PlotChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<Ticked, Ticked>>;

/// Drawable points `(x, y, y_lo, y_hi)` of each of a plot's series, in axis units.
type SeriesPoints = [Vec<(f64, f64, f64, f64)>];

/// Draws `plot` on `area`: axes, guide lines, notes, then the curves and their legend.
pub fn draw_plot<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, plot: &Plot, page: Page) -> Result<()> {
    area.fill(&WHITE).map_err(err)?;
    let pts: Vec<Vec<(f64, f64, f64, f64)>> = plot.series.iter().map(|s| plot.transformed(s)).collect();
    let (x, y) = plot_ranges(plot, &pts);
    let mut chart = plot_chart(area, plot, x, y)?;
    draw_hlines(&mut chart, plot, x, y)?;
    draw_vlines(&mut chart, plot, x, y)?;
    draw_notes(&mut chart, plot, x, y)?;
    let mut any_label = false;
    for (s, p) in plot.series.iter().zip(&pts) {
        any_label |= draw_curve(&mut chart, s, p, plot.markers, page)?;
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

/// The x and y ranges (axis units) over the points `pts` with their error bars and
/// every guide line, so none is drawn clamped to an edge.
fn plot_ranges(plot: &Plot, pts: &SeriesPoints) -> ((f64, f64), (f64, f64)) {
    let guide_x = plot.vlines.iter().filter_map(|(x, _)| axis(*x, plot.x_log));
    let guide_y = plot.hlines.iter().filter_map(|(y, _)| axis(*y, plot.y_log));
    let xs: Vec<f64> = pts.iter().flatten().map(|p| p.0).chain(guide_x).collect();
    let x = if xs.is_empty() { plot.empty_x } else { padded_range(xs.into_iter(), plot.x_log) };
    let y = padded_range(pts.iter().flatten().flat_map(|p| [p.1, p.2.max(p.1 - 1.0), p.3]).chain(guide_y), plot.y_log);
    (x, y)
}

/// The chart over the ranges `(x0, x1)`, `(y0, y1)`, with its title, ticks, labels and mesh.
fn plot_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    plot: &Plot,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Result<PlotChart<'a, DB>> {
    let xt = Ticked::new(x0, x1, axis_ticks(x0, x1, plot.x_log));
    let yt = Ticked::new(y0, y1, axis_ticks(y0, y1, plot.y_log));
    let (xd, yd) = (label_digits(&xt.bold), label_digits(&yt.bold));
    let mut chart = ChartBuilder::on(area)
        .caption(&plot.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(84)
        .build_cartesian_2d(xt, yt)
        .map_err(err)?;
    let (xlog, ylog) = (plot.x_log, plot.y_log);
    let xf = move |v: &f64| if xlog { pow10_label(*v, xd) } else { num_label(*v) };
    let yf = move |v: &f64| if ylog { pow10_label(*v, yd) } else { num_label(*v) };
    chart
        .configure_mesh()
        .x_desc(plot.x_label.as_str())
        .y_desc(plot.y_label.as_str())
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(RGBColor(240, 240, 240))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(err)?;
    Ok(chart)
}

/// The horizontal guide lines, each labelled above its left end.
fn draw_hlines<DB: DrawingBackend>(
    chart: &mut PlotChart<DB>,
    plot: &Plot,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Result<()> {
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
    Ok(())
}

/// The vertical guide lines, each labelled at its top (see [`vline_label_anchor`]).
fn draw_vlines<DB: DrawingBackend>(
    chart: &mut PlotChart<DB>,
    plot: &Plot,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Result<()> {
    for (x, label) in &plot.vlines {
        if let Some(tx) = axis(*x, plot.x_log) {
            let s = ShapeStyle::from(&BLACK.mix(0.7)).stroke_width(1);
            chart.draw_series(std::iter::once(PathElement::new(vec![(tx, y0), (tx, y1)], s))).map_err(err)?;
            let (lx, h) = vline_label_anchor(tx, x0, x1);
            let style = TextStyle::from(("sans-serif", 13).into_font()).pos(Pos::new(h, VPos::Top));
            chart
                .draw_series(std::iter::once(Text::new(label.clone(), (lx, y1 - 0.02 * (y1 - y0)), style)))
                .map_err(err)?;
        }
    }
    Ok(())
}

/// The plot's notes, centred one under another from the middle of the plot area.
fn draw_notes<DB: DrawingBackend>(
    chart: &mut PlotChart<DB>,
    plot: &Plot,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Result<()> {
    for (k, note) in plot.notes.iter().enumerate() {
        let style = TextStyle::from(("sans-serif", 15).into_font())
            .color(&RGBColor(160, 60, 0))
            .pos(Pos::new(HPos::Center, VPos::Center));
        let y = 0.5 * (y0 + y1) - 0.06 * k as f64 * (y1 - y0);
        chart.draw_series(std::iter::once(Text::new(note.clone(), (0.5 * (x0 + x1), y), style))).map_err(err)?;
    }
    Ok(())
}

/// One series `s` with its drawable points `p`: error bars, markers (when `markers`),
/// the curve, and its legend entry. Returns whether it added a legend entry.
fn draw_curve<DB: DrawingBackend>(
    chart: &mut PlotChart<DB>,
    s: &Series,
    p: &[(f64, f64, f64, f64)],
    markers: bool,
    page: Page,
) -> Result<bool> {
    if p.is_empty() {
        return Ok(false);
    }
    let color = if s.partial { s.color.mix(0.45) } else { s.color.mix(1.0) };
    let line = ShapeStyle::from(&color).stroke_width(CURVE_WIDTH);
    let bar = ShapeStyle::from(&s.color.mix(if s.partial { 0.35 } else { 0.6 })).stroke_width(1);
    chart
        .draw_series(p.iter().filter(|q| q.3 > q.2).map(|q| ErrorBar::new_vertical(q.0, q.2, q.1, q.3, bar, 4)))
        .map_err(err)?;
    if markers {
        let marker = if s.partial { ShapeStyle::from(&s.color).stroke_width(1) } else { s.color.filled() };
        chart.draw_series(p.iter().map(|q| Circle::new((q.0, q.1), 3, marker))).map_err(err)?;
    }
    let curve: Vec<(f64, f64)> = p.iter().map(|q| (q.0, q.1)).collect();
    let pieces = thick_line_pieces(&curve, page, |q| chart.backend_coord(&q));
    let series = chart.draw_series(pieces.into_iter().map(|c| PathElement::new(c.to_vec(), line))).map_err(err)?;
    if s.label.is_empty() {
        return Ok(false);
    }
    series.label(s.label.clone()).legend(move |(x, y)| Rectangle::new([(x, y - 4), (x + 16, y + 4)], color.filled()));
    Ok(true)
}

/// Something that can draw itself on any plotters backend.
pub trait Drawing {
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, page: Page) -> Result<()>;
}

impl Drawing for Plot {
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, page: Page) -> Result<()> {
        draw_plot(area, self, page)
    }
}

/// What a drawing is rendered to: the two backends draw thick lines differently.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Page {
    Svg,
    Bitmap,
}

/// The pieces in which to draw the thick polyline `points` on `page`, sharing their
/// end points; `to_px` maps a point to the page's pixels. An SVG viewer joins a
/// line's segments itself (with a miter limit): one piece. plotters' bitmap backend
/// fills a thick line as one polygon whose inner corners are never capped, so where
/// the line doubles back on itself the polygon reaches far past the line, a spike
/// that is not in the data (a wall-following path reverses at many corners; a noisy
/// curve zigzags). There the line is split at every vertex where it turns by more
/// than 90 degrees on the page, which keeps every corner of the polygon within
/// sqrt(2) half-widths of its vertex.
pub fn thick_line_pieces<T: Copy>(points: &[T], page: Page, to_px: impl Fn(T) -> (i32, i32)) -> Vec<&[T]> {
    if page == Page::Svg || points.len() < 3 {
        return vec![points];
    }
    let px: Vec<(i64, i64)> = points.iter().map(|&p| to_px(p)).map(|(x, y)| (i64::from(x), i64::from(y))).collect();
    let mut pieces = Vec::new();
    let (mut start, mut vertex, mut before) = (0, 0, None);
    for i in 1..points.len() {
        // Points on the same pixel make no segment (plotters skips them too).
        if px[i] == px[vertex] {
            continue;
        }
        if let Some(b) = before {
            let (d1, d2) = (sub(px[vertex], px[b]), sub(px[i], px[vertex]));
            if d1.0 * d2.0 + d1.1 * d2.1 < 0 {
                pieces.push(&points[start..=vertex]);
                start = vertex;
            }
        }
        before = Some(vertex);
        vertex = i;
    }
    pieces.push(&points[start..]);
    pieces
}

fn sub(a: (i64, i64), b: (i64, i64)) -> (i64, i64) {
    (a.0 - b.0, a.1 - b.1)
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

/// Refuses a figure file name that names neither SVG nor PNG (a refusal of the
/// command as given: checked before anything is drawn or simulated), naming the
/// flag it came from if any.
pub fn check_figure_path(flag: Option<&str>, path: &Path) -> Result<()> {
    if !matches!(path.extension().and_then(|e| e.to_str()), Some("svg" | "png")) {
        let flag = flag.map(|f| format!("{f} ")).unwrap_or_default();
        host::refuse!("{flag}{}: the file name must end in .svg or .png", path.display());
    }
    Ok(())
}

/// Renders `d` to one file, SVG or PNG by its extension.
pub fn render_to<D: Drawing>(path: &Path, size: (u32, u32), d: &D) -> Result<()> {
    register_font();
    check_figure_path(None, path)?;
    let ext = path.extension().and_then(|e| e.to_str());
    // The backends report a file they cannot write only as a debug dump, at the end.
    std::fs::File::create(path).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    if ext == Some("svg") {
        let area = SVGBackend::new(path, size).into_drawing_area();
        d.draw(&area, Page::Svg)?;
        area.present().map_err(err)?;
    } else {
        let area = BitMapBackend::new(path, size).into_drawing_area();
        d.draw(&area, Page::Bitmap)?;
        area.present().map_err(err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thick_lines_are_split_only_where_they_turn_by_more_than_a_right_angle_on_a_bitmap() {
        let px = |p: (i32, i32)| p;
        // Out, back (a reversal at (10, 0)), a right angle at (2, 0) kept.
        let line = [(0, 0), (10, 0), (2, 0), (2, 0), (2, 10)];
        let pieces = thick_line_pieces(&line, Page::Bitmap, px);
        assert_eq!(pieces, [&line[..2], &line[1..]]);
        // A turn of exactly 90 degrees, a straight run and repeated pixels: one piece.
        let gentle = [(0, 0), (5, 0), (5, 0), (10, 0), (10, 5), (15, 10)];
        assert_eq!(thick_line_pieces(&gentle, Page::Bitmap, px), [&gentle[..]]);
        // Every piece shares its end points with the next; an SVG is never split.
        let zigzag = [(0, 0), (4, 0), (0, 1), (4, 2), (0, 3)];
        let pieces = thick_line_pieces(&zigzag, Page::Bitmap, px);
        assert_eq!(pieces.len(), 4);
        assert!(pieces.windows(2).all(|w| w[0].last() == w[1].first()));
        assert_eq!(thick_line_pieces(&zigzag, Page::Svg, px), [&zigzag[..]]);
    }

    /// The value a log-axis label names: `10ᵏ` or `m×10ᵏ`.
    fn label_value(l: &str) -> f64 {
        let (m, pow) = match l.split_once('×') {
            Some((m, p)) => (m.parse::<f64>().unwrap(), p),
            None => (1.0, l),
        };
        let exp: String = pow
            .strip_prefix("10")
            .unwrap_or_else(|| panic!("{l:?} is not a power of ten"))
            .chars()
            .map(|c| match c {
                '\u{207b}' => '-',
                '\u{00b9}' => '1',
                '\u{00b2}' => '2',
                '\u{00b3}' => '3',
                c => char::from_u32(c as u32 - 0x2070 + '0' as u32).unwrap(),
            })
            .collect();
        m * 10f64.powi(exp.parse().unwrap())
    }

    #[test]
    fn log_tick_labels_name_their_ticks_values() {
        // The reviewer's Fig. 4 axis (3.2e-4 to 0.32), short and long axes, a sliver
        // of one decade, and time axes over 9 decades.
        for (lo, hi) in [(-3.6, -0.4), (-3.2, -3.1), (-3.02, -2.98), (-1.2, 0.3), (-2.0, 7.1), (0.1, 0.9), (-12.0, 8.0)]
        {
            let (bold, light) = log_ticks(lo, hi);
            assert!(bold.len() >= 2, "{lo}..{hi}: {bold:?}");
            assert!(bold.iter().chain(&light).all(|&v| v >= lo - 1e-9 && v <= hi + 1e-9));
            let digits = label_digits(&bold);
            let labels: Vec<String> = bold.iter().map(|&v| pow10_label(v, digits)).collect();
            let mut unique = labels.clone();
            unique.dedup();
            assert_eq!(unique.len(), labels.len(), "{lo}..{hi}: repeated labels {labels:?}");
            for (v, l) in bold.iter().zip(&labels) {
                let x = label_value(l);
                assert!((x.log10() - v).abs() < 2e-3, "{lo}..{hi}: label {l} at 10^{v} = {}", 10f64.powf(*v));
            }
        }
        assert_eq!(pow10_label(-3.0, 3), "10⁻³");
        assert_eq!(pow10_label(2f64.log10() - 3.0, 3), "2×10⁻³");
        assert_eq!(pow10_label(-3.5, 3), "3.16×10⁻⁴");
        // Over 1.2 decades: 1, 2 and 5 times each decade.
        let (b, _) = log_ticks(-3.6, -2.4);
        let l: Vec<String> = b.iter().map(|&v| pow10_label(v, 3)).collect();
        assert_eq!(l, ["5×10⁻⁴", "10⁻³", "2×10⁻³"]);
    }

    #[test]
    fn linear_ticks_are_round() {
        assert_eq!(linear_ticks(0.19, 0.37, 8), vec![0.2, 0.25, 0.3, 0.35]);
        assert_eq!(linear_ticks(0.19, 0.37, 16), vec![0.2, 0.22, 0.24, 0.26, 0.28, 0.3, 0.32, 0.34, 0.36]);
        assert_eq!(linear_ticks(-1.0, 0.0, 5), vec![-1.0, -0.8, -0.6, -0.4, -0.2, 0.0]);
    }

    #[test]
    fn a_guide_label_near_the_right_edge_goes_left_of_its_line() {
        // Fig. 4's n*c line near the right end of its axis: the label ends at the line.
        let (x, h) = vline_label_anchor(0.359, 0.19, 0.368);
        assert!(matches!(h, HPos::Right) && x < 0.359);
        let (x, h) = vline_label_anchor(0.2, 0.19, 0.368);
        assert!(matches!(h, HPos::Left) && x > 0.2);
    }
}
