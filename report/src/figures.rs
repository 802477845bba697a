//! The paper's figures (Figs. 3-7) for whatever grid the campaign has. A figure the
//! grid cannot support is skipped with the reason, which index.html shows.
//!
//! It computes no fit: every number it draws comes from `crate::analyse`.

use super::analyse::{GAMMA_MAGNETO, N_C, points_of, radii};
use super::plot::{Drawing, Page, Plot, Series, category_color, curve_color, err, padded_range, render, viridis};
use analysis::msd::MotionState;
use anyhow::Result;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use schemas::report::{Exponents, Figure, PointReport};
use sim_core::Radius;
use std::path::Path;

pub fn radius_label(r: Radius) -> String {
    match r {
        Radius::Finite(x) => format!("{x}"),
        Radius::Infinite => "inf".into(),
    }
}

fn density_label(n: f64) -> String {
    format!("n* = {n}")
}

/// The label of a point's curve: " (partial)" for one drawn from partial snapshots.
fn curve_label(p: &PointReport) -> String {
    if p.partial { format!("{} (partial)", density_label(p.density)) } else { density_label(p.density) }
}

/// What a caption adds when some curves are partial.
fn partial_note(pts: &[&PointReport]) -> &'static str {
    if pts.iter().any(|p| p.partial && !p.no_data()) {
        " Curves marked (partial), drawn pale, include unfinished tasks' partial snapshots."
    } else {
        ""
    }
}

/// Per radius: the points' values split into finished and partial series (the
/// partial one labelled so, drawn pale with hollow markers).
fn split_partial(
    label: String,
    color: RGBColor,
    pts: &[&PointReport],
    value: impl Fn(&PointReport) -> Option<(f64, f64, f64)>,
) -> [Series; 2] {
    let of = |partial: bool| pts.iter().filter(|q| q.partial == partial).filter_map(|q| value(q)).collect();
    let full = Series::new(label.clone(), color, of(false));
    let mut part = Series::new(format!("{label} (partial)"), color, of(true));
    part.partial = true;
    [full, part]
}

/// Draws `plot`, or records why it was skipped: "no results yet" when none of the
/// points `pts` (those of one radius; none for a figure across radii) has any, else
/// `empty_reason`.
pub(crate) fn draw_or_skip(
    dir: &Path,
    id: String,
    paper: &str,
    caption: String,
    plot: Plot,
    empty_reason: &str,
    pts: &[&PointReport],
) -> Result<Figure> {
    let curves = plot.curve_count();
    if curves == 0 {
        let empty_reason = if !pts.is_empty() && pts.iter().all(|p| p.no_data()) {
            let done: u64 = pts.iter().map(|p| p.tasks_done).sum();
            let total: Option<u64> = pts.iter().map(|p| p.tasks_total).sum();
            match total {
                Some(n) => format!("no results yet at this radius ({done} of {n} tasks done)"),
                None => "no results yet at this radius".to_string(),
            }
        } else {
            empty_reason.to_string()
        };
        return Ok(Figure { id, paper: paper.into(), caption, curves: 0, files: None, skipped: Some(empty_reason) });
    }
    let files = render(dir, &id, (820, 600), &plot)?;
    Ok(Figure { id, paper: paper.into(), caption, curves, files: Some(files), skipped: None })
}

/// A family of curves per radius, one per density.
fn per_density(pts: &[&PointReport], f: impl Fn(&PointReport) -> Vec<(f64, f64, f64)>) -> Vec<Series> {
    let n = pts.len();
    pts.iter()
        .enumerate()
        .map(|(i, p)| Series { label: curve_label(p), color: curve_color(i, n), points: f(p), partial: p.partial })
        .collect()
}

/// Draws every figure into `dir`: those of each radius, then Figs. 4, 3 and 7.
pub fn all_figures(dir: &Path, points: &[PointReport], ex: &Exponents) -> Result<Vec<Figure>> {
    let mut out = Vec::new();
    let rs = radii(points);
    for &r in &rs {
        let pts = points_of(points, r);
        let rl = radius_label(r);
        out.push(msd_figure(dir, &pts, &rl)?);
        out.push(diffusivity_t_figure(dir, &pts, &rl)?);
        out.push(gamma_figure(dir, &pts, &rl)?);
        if pts.iter().any(|q| q.subsets.is_some()) {
            out.push(mobile_msd_figure(dir, &pts, &rl)?);
            out.push(mobile_gamma_figure(dir, &pts, &rl)?);
        }
    }
    out.push(d_vs_density_figure(dir, points, &rs)?);
    out.push(map_figure(dir, points)?);
    out.push(rectification_figure(dir, points, ex)?);
    Ok(out)
}

/// Fig. 5a,b: the TA MSD of radius `rl`'s points `pts`, one curve per density.
fn msd_figure(dir: &Path, pts: &[&PointReport], rl: &str) -> Result<Figure> {
    let mut p = Plot::new(&format!("MSD, R = {rl}"), "t [σ/v]", "δr²(t) [σ²]", true, true);
    p.series = per_density(pts, |q| q.msd.iter().map(|m| (m.t, m.msd, m.msd_err)).collect());
    draw_or_skip(
        dir,
        format!("fig5_msd_R{rl}"),
        "Fig. 5a,b",
        format!(
            "Time-averaged MSD vs t at R = {rl}, one curve per density, with standard errors across tasks (independent disorder realisations; none for a point with one task).{}",
            partial_note(pts)
        ),
        p,
        "no positive MSD values at this radius",
        pts,
    )
}

/// Fig. 5c,d: the time-dependent diffusivity D(t) of radius `rl`'s points.
fn diffusivity_t_figure(dir: &Path, pts: &[&PointReport], rl: &str) -> Result<Figure> {
    let mut p = Plot::new(&format!("D(t), R = {rl}"), "t [σ/v]", "D(t) = ¼ dδr²/dt [σv]", true, true);
    p.series = per_density(pts, |q| q.diffusivity.iter().map(|d| (d.t, d.d, d.d_err)).collect());
    draw_or_skip(
        dir,
        format!("fig5_dt_R{rl}"),
        "Fig. 5c,d",
        format!(
            "Time-dependent diffusivity at R = {rl} (negative values, e.g. of orbit oscillations, cannot be shown on the log scale and are left out).{}",
            partial_note(pts)
        ),
        p,
        "no positive D(t) values at this radius",
        pts,
    )
}

/// Fig. 6a: the local exponent γ(t) of radius `rl`'s points, with the magnetotransport guide.
fn gamma_figure(dir: &Path, pts: &[&PointReport], rl: &str) -> Result<Figure> {
    let mut p =
        Plot::new(&format!("local exponent γ(t), R = {rl}"), "t [σ/v]", "γ(t) = d log δr² / d log t", true, false);
    p.series = per_density(pts, |q| q.gamma.iter().map(|g| (g.t, g.gamma, g.gamma_err)).collect());
    p.hlines.push((GAMMA_MAGNETO, "2/z = 0.581 (magnetotransport)".into()));
    draw_or_skip(
        dir,
        format!("fig6a_gamma_R{rl}"),
        "Fig. 6a",
        format!(
            "Local exponent from half-decade log windows (4 per decade) at R = {rl}, with its standard error; guide: the magnetotransport value 0.581.{}",
            partial_note(pts)
        ),
        p,
        "no local exponent could be computed at this radius",
        pts,
    )
}

/// Fig. 6b (subset): the TA MSD over the mobile tasks of radius `rl`'s points.
fn mobile_msd_figure(dir: &Path, pts: &[&PointReport], rl: &str) -> Result<Figure> {
    let mut p = Plot::new(&format!("MSD of mobile tasks, R = {rl}"), "t [σ/v]", "δr²∞(t) [σ²]", true, true);
    p.series = per_density(pts, |q| {
        q.subsets.as_ref().map_or(Vec::new(), |s| s.mobile_msd.iter().map(|m| (m.t, m.msd, m.msd_err)).collect())
    });
    draw_or_skip(
        dir,
        format!("fig6b_msd_mobile_R{rl}"),
        "Fig. 6b (subset)",
        format!(
            "TA MSD averaged over the mobile tasks only (the infinite-cluster average) at R = {rl}; error from the spread across tasks."
        ),
        p,
        "no mobile task at this radius",
        &[],
    )
}

/// Fig. 6b: the local exponent γ∞(t) of the mobile-task MSD of radius `rl`'s points.
fn mobile_gamma_figure(dir: &Path, pts: &[&PointReport], rl: &str) -> Result<Figure> {
    let mut p = Plot::new(&format!("γ∞(t) of mobile tasks, R = {rl}"), "t [σ/v]", "γ∞(t)", true, false);
    p.series = per_density(pts, |q| {
        q.subsets.as_ref().map_or(Vec::new(), |s| s.gamma_inf.iter().map(|g| (g.t, g.gamma, g.gamma_err)).collect())
    });
    p.hlines.push((GAMMA_MAGNETO, "0.581".into()));
    draw_or_skip(
        dir,
        format!("fig6b_gamma_inf_R{rl}"),
        "Fig. 6b",
        format!("Local exponent γ∞(t) of the mobile-task MSD at R = {rl}."),
        p,
        "no mobile task at this radius",
        &[],
    )
}

/// Fig. 4: the long-time D of the diffusive points against n*, one curve per radius of `rs`.
fn d_vs_density_figure(dir: &Path, points: &[PointReport], rs: &[Radius]) -> Result<Figure> {
    let mut p = Plot::new("long-time diffusivity D vs n*", "n*", "D [σv]", false, true);
    p.markers = true;
    p.vlines.push((N_C, format!("n*c = {N_C}")));
    for (i, &r) in rs.iter().enumerate() {
        let pts = points_of(points, r);
        p.series.extend(split_partial(format!("R = {}", radius_label(r)), category_color(i), &pts, |q| {
            q.diffusive_d().map(|(d, e)| (q.density, d, e))
        }));
    }
    let hollow = if points.iter().any(|q| q.partial && q.diffusive_d().is_some()) {
        " Hollow markers, pale: points that include unfinished tasks' partial snapshots."
    } else {
        ""
    };
    draw_or_skip(
        dir,
        "fig4_d_vs_density".into(),
        "Fig. 4",
        format!(
            "Long-time D (fit MSD = 4Dt + c over the automatic window) of the diffusive points, one curve per radius; the vertical line is n*c.{hollow}"
        ),
        p,
        "no grid point is diffusive",
        &[],
    )
}

/// Fig. 3: log10 D over (n*, σ/R).
struct MapDrawing {
    densities: Vec<f64>,
    inv_r: Vec<f64>,
    /// (density index, 1/R index, state, log10 D, partial)
    cells: Vec<(usize, usize, MotionState, Option<f64>, bool)>,
    vmin: f64,
    vmax: f64,
    /// The plotted ranges: the cells, and n*c when it is near them.
    x: (f64, f64),
    y: (f64, f64),
    /// Whether the n*c line is inside the x range (else left out, said in the legend).
    nc_drawn: bool,
    /// The n*m(R) line's points inside the plot (fewer than 2: left out, said so).
    meandering: Vec<(f64, f64)>,
    /// Legend lines for what is left out.
    notes: Vec<String>,
}

/// The map's x range and whether n*c is in it: the cells' edges, extended to n*c
/// (with a margin, so its line is not on the edge) when that adds at most half the
/// grid's width; beyond, the line is left out.
fn map_x_range(xe: &[f64]) -> ((f64, f64), bool) {
    let (x0, x1) = (xe[0].max(0.0), xe[xe.len() - 1]);
    let w = x1 - x0;
    if N_C <= x1 - 0.01 * w {
        ((x0, x1), N_C >= x0)
    } else if N_C <= x1 + 0.5 * w {
        ((x0, x1.max(N_C + 0.04 * w)), true)
    } else {
        ((x0, x1), false)
    }
}

/// The n*m(R) = n*c (σ/R)² / (1 + σ/R)² line over `y` = σ/R, kept inside `x`.
fn meandering_curve(x: (f64, f64), y: (f64, f64)) -> Vec<(f64, f64)> {
    (0..=400)
        .map(|k| {
            let v = y.0 + (y.1 - y.0) * k as f64 / 400.0;
            (analysis::meandering_density(N_C, 1.0 / v), v)
        })
        .filter(|&(n, _)| n >= x.0 && n <= x.1)
        .collect()
}

fn edges(v: &[f64]) -> Vec<f64> {
    let n = v.len();
    let mut e = Vec::with_capacity(n + 1);
    let step0 = if n > 1 { v[1] - v[0] } else { 1.0 };
    e.push(v[0] - 0.5 * step0);
    for i in 0..n - 1 {
        e.push(0.5 * (v[i] + v[i + 1]));
    }
    let step1 = if n > 1 { v[n - 1] - v[n - 2] } else { 1.0 };
    e.push(v[n - 1] + 0.5 * step1);
    e
}

fn unique_sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v.dedup_by(|a, b| (*a - *b).abs() <= 1e-12 * a.abs().max(b.abs()));
    v
}

fn index_of(v: &[f64], x: f64) -> usize {
    v.iter().position(|y| (y - x).abs() <= 1e-12 * x.abs().max(y.abs())).unwrap_or(0)
}

fn state_grey(s: MotionState) -> RGBColor {
    match s {
        MotionState::Localised => RGBColor(90, 90, 90),
        MotionState::Orbiting => RGBColor(185, 185, 185),
        _ => RGBColor(245, 245, 245),
    }
}

/// A cell's lower-left and upper-right corners, in data units.
type CellRect = ((f64, f64), (f64, f64));

/// The map's chart: n* across, σ/R up.
type MapChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

impl Drawing for MapDrawing {
    /// The map on the left (cells, partial tags, guide lines, legend), its colour bar
    /// on the right.
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, _page: Page) -> Result<()> {
        area.fill(&WHITE).map_err(err)?;
        let (w, _) = area.dim_in_pixel();
        let (main, bar) = area.split_horizontally(w.saturating_sub(130));
        let mut chart = self.chart(&main)?;
        let rects = self.cell_rects();
        self.draw_cells(&mut chart, &rects)?;
        self.draw_partial_tags(&mut chart, &rects)?;
        self.draw_transition_lines(&mut chart)?;
        self.draw_notes(&mut chart)?;
        self.draw_legend(&mut chart)?;
        self.draw_colour_bar(&bar)
    }
}

impl MapDrawing {
    /// The colour scale's span (never zero).
    fn span(&self) -> f64 {
        (self.vmax - self.vmin).max(1e-12)
    }

    /// The map's axes over the plotted ranges, without a mesh.
    fn chart<'a, DB: DrawingBackend>(&self, main: &'a DrawingArea<DB, Shift>) -> Result<MapChart<'a, DB>> {
        let ((x0, x1), (y0, y1)) = (self.x, self.y);
        let mut chart = ChartBuilder::on(main)
            .caption("diffusivity map log₁₀ D", ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("n*")
            .y_desc("σ/R")
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .draw()
            .map_err(err)?;
        Ok(chart)
    }

    /// Each cell's rectangle (corners in data units), cut to the plotted ranges.
    fn cell_rects(&self) -> Vec<CellRect> {
        let xe = edges(&self.densities);
        let ye = edges(&self.inv_r);
        let ((x0, x1), (y0, y1)) = (self.x, self.y);
        self.cells
            .iter()
            .map(|&(i, j, ..)| ((xe[i].max(x0), ye[j].max(y0)), (xe[i + 1].min(x1), ye[j + 1].min(y1))))
            .collect()
    }

    /// The cells: coloured by log10 D, or grey by state where there is no D.
    fn draw_cells<DB: DrawingBackend>(&self, chart: &mut MapChart<DB>, rects: &[CellRect]) -> Result<()> {
        let span = self.span();
        chart
            .draw_series(self.cells.iter().zip(rects).map(|(&(_, _, s, v, _), &(a, b))| {
                let c = match v {
                    Some(v) => viridis((v - self.vmin) / span),
                    None => state_grey(s),
                };
                Rectangle::new([a, b], c.filled())
            }))
            .map_err(err)?;
        Ok(())
    }

    /// A cell drawn from partial snapshots says so, on a white tag.
    fn draw_partial_tags<DB: DrawingBackend>(&self, chart: &mut MapChart<DB>, rects: &[CellRect]) -> Result<()> {
        let ((x0, x1), (y0, y1)) = (self.x, self.y);
        for (&(.., partial), &((a0, b0), (a1, b1))) in self.cells.iter().zip(rects) {
            if !partial {
                continue;
            }
            let (cx, cy) = (0.5 * (a0 + a1), 0.5 * (b0 + b1));
            let (hw, hh) = ((0.3 * (a1 - a0)).min(0.045 * (x1 - x0)), (0.3 * (b1 - b0)).min(0.025 * (y1 - y0)));
            chart
                .draw_series(std::iter::once(Rectangle::new([(cx - hw, cy - hh), (cx + hw, cy + hh)], WHITE.filled())))
                .map_err(err)?;
            let style = TextStyle::from(("sans-serif", 13).into_font()).pos(Pos::new(HPos::Center, VPos::Center));
            chart.draw_series(std::iter::once(Text::new("partial", (cx, cy), style))).map_err(err)?;
        }
        Ok(())
    }

    /// The n*c line (black) and the n*m(R) curve (red), each where it is inside the plot.
    fn draw_transition_lines<DB: DrawingBackend>(&self, chart: &mut MapChart<DB>) -> Result<()> {
        let (y0, y1) = self.y;
        if self.nc_drawn {
            let line = ShapeStyle::from(&BLACK).stroke_width(3);
            chart
                .draw_series(std::iter::once(PathElement::new(vec![(N_C, y0), (N_C, y1)], line)))
                .map_err(err)?
                .label(format!("n*c = {N_C}"))
                .legend(move |(x, y)| Rectangle::new([(x, y - 1), (x + 16, y + 1)], BLACK.filled()));
        }
        if self.meandering.len() >= 2 {
            let red = RGBColor(200, 30, 30);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    self.meandering.clone(),
                    ShapeStyle::from(&red).stroke_width(3),
                )))
                .map_err(err)?
                .label("n*m(R) = n*c/(1+R)²")
                .legend(move |(x, y)| Rectangle::new([(x, y - 1), (x + 16, y + 1)], red.filled()));
        }
        Ok(())
    }

    /// The legend lines saying what is left out (entries without a mark).
    fn draw_notes<'a, DB: DrawingBackend + 'a>(&self, chart: &mut MapChart<'a, DB>) -> Result<()> {
        for note in &self.notes {
            chart
                .draw_series(std::iter::empty::<EmptyElement<(f64, f64), DB>>())
                .map_err(err)?
                .label(note.as_str())
                .legend(|(x, y)| EmptyElement::at((x, y)));
        }
        Ok(())
    }

    /// The legend, in the upper corner away from the n*c line.
    fn draw_legend<'a, DB: DrawingBackend + 'a>(&self, chart: &mut MapChart<'a, DB>) -> Result<()> {
        let (x0, x1) = self.x;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.9))
            .border_style(RGBColor(180, 180, 180))
            .label_font(("sans-serif", 13))
            // Away from the n*c line, which is on the right when drawn.
            .position(if self.nc_drawn && N_C > 0.5 * (x0 + x1) {
                SeriesLabelPosition::UpperLeft
            } else {
                SeriesLabelPosition::UpperRight
            })
            .draw()
            .map_err(err)?;
        Ok(())
    }

    /// The colour bar, in the paper's units.
    fn draw_colour_bar<DB: DrawingBackend>(&self, bar: &DrawingArea<DB, Shift>) -> Result<()> {
        let span = self.span();
        let mut cb = ChartBuilder::on(bar)
            .margin_top(44)
            .margin_bottom(60)
            .margin_right(10)
            .y_label_area_size(68)
            .build_cartesian_2d(0.0..1.0, self.vmin..self.vmin + span)
            .map_err(err)?;
        cb.configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_desc("log₁₀ (D / σv)")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(err)?;
        let steps = 64;
        cb.draw_series((0..steps).map(|k| {
            let a = self.vmin + span * k as f64 / steps as f64;
            let b = self.vmin + span * (k + 1) as f64 / steps as f64;
            Rectangle::new([(0.0, a), (1.0, b)], viridis((k as f64 + 0.5) / steps as f64).filled())
        }))
        .map_err(err)?;
        Ok(())
    }
}

fn map_figure(dir: &Path, points: &[PointReport]) -> Result<Figure> {
    let id = "fig3_diffusivity_map".to_string();
    let mut caption = "log₁₀ of the long-time D in units of σv over (n*, σ/R); cells without a D are grey by state (dark: localised, light: orbiting, near-white: undetermined or no results yet). Black: n*c; red: n*m(R) = n*c/(1+R)².".to_string();
    let densities = unique_sorted(points.iter().map(|p| p.density).collect());
    let inv_r = unique_sorted(points.iter().map(|p| 1.0 / p.radius.value()).collect());
    if densities.len() < 2 || inv_r.len() < 2 {
        return Ok(Figure {
            id,
            paper: "Fig. 3".into(),
            caption,
            curves: 0,
            files: None,
            skipped: Some(format!(
                "the grid has {} densities and {} radii: a map needs at least 2 of each",
                densities.len(),
                inv_r.len()
            )),
        });
    }
    let cells: Vec<_> = points
        .iter()
        .map(|p| {
            (
                index_of(&densities, p.density),
                index_of(&inv_r, 1.0 / p.r()),
                p.state,
                p.diffusive_d().filter(|(d, _)| *d > 0.0).map(|(d, _)| d.log10()),
                p.partial && !p.no_data(),
            )
        })
        .collect();
    let (vmin, vmax) = padded_range(cells.iter().filter_map(|c| c.3), true);
    let xe = edges(&densities);
    let ye = edges(&inv_r);
    let (x, nc_drawn) = map_x_range(&xe);
    let y = (ye[0].max(0.0), ye[ye.len() - 1]);
    let meandering = meandering_curve(x, y);
    let mut notes = Vec::new();
    if !nc_drawn {
        let n = format!("n*c = {N_C} is beyond this grid's densities: not drawn");
        caption.push_str(&format!(" Here {n}."));
        notes.push(n);
    }
    if meandering.len() < 2 {
        let (lo, hi) = (analyse_nm(y.0), analyse_nm(y.1));
        let n = format!(
            "n*m(R) (from {lo:.3} to {hi:.3} over this σ/R range) is outside the grid's densities ({:.3} to {:.3}): not drawn",
            x.0, x.1
        );
        caption.push_str(&format!(" Here {n}."));
        notes.push("n*m(R) = n*c/(1+R)² is outside this grid: not drawn".into());
    }
    if cells.iter().any(|c| c.4) {
        caption.push_str(" Cells tagged \"partial\" include unfinished tasks' partial snapshots.");
    }
    let m = MapDrawing { densities, inv_r, cells, vmin, vmax, x, y, nc_drawn, meandering, notes };
    let files = render(dir, &id, (940, 640), &m)?;
    Ok(Figure { id, paper: "Fig. 3".into(), caption, curves: 0, files: Some(files), skipped: None })
}

/// n*m at σ/R = `v`.
fn analyse_nm(v: f64) -> f64 {
    analysis::meandering_density(N_C, 1.0 / v)
}

/// Fig. 7: two panels of rectified data.
pub(crate) struct Rectification {
    pub(crate) left: Plot,
    pub(crate) right: Plot,
}

impl Drawing for Rectification {
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, page: Page) -> Result<()> {
        let panels = area.split_evenly((1, 2));
        super::plot::draw_plot(&panels[0], &self.left, page)?;
        super::plot::draw_plot(&panels[1], &self.right, page)
    }
}

fn power_with_err(v: f64, e: f64, p: f64) -> (f64, f64) {
    let y = v.powf(p);
    (y, (p * v.powf(p - 1.0) * e).abs())
}

fn rectification_figure(dir: &Path, points: &[PointReport], ex: &Exponents) -> Result<Figure> {
    let id = "fig7_rectification".to_string();
    let a = 2.0 * ex.nu - ex.beta;
    let caption = format!(
        "Rectification near the meandering transition, ε = (n* − n*m)/n*m. Left: ℓ^(−2/(2ν−β)) = (ℓ²)^(−1/{a:.4}) of saturated points at ε < 0, which vanishes linearly as ε → 0⁻ if ℓ² ~ (−ε)^−(2ν−β) (the paper's text writes the exponent without its sign). Right: D^(1/μ) of diffusive points at ε > 0, linear if D ~ ε^μ. ν = 4/3, β = 5/36 (2D percolation), μ = {} (the paper's value for the wall-follow rule; 1.82 for magnetotransport).",
        ex.mu
    );
    let mut left = Plot::new("ℓ^(−2/(2ν−β)) vs ε < 0", "ε", "ℓ^(−2/(2ν−β))", false, false);
    let mut right = Plot::new("D^(1/μ) vs ε > 0", "ε", "D^(1/μ)", false, false);
    left.markers = true;
    right.markers = true;
    for (i, &r) in radii(points).iter().enumerate() {
        if !r.value().is_finite() {
            continue;
        }
        let pts = points_of(points, r);
        let label = format!("R = {}", radius_label(r));
        left.series.extend(split_partial(label.clone(), category_color(i), &pts, |q| {
            let eps = q.epsilon.filter(|&e| e < 0.0)?;
            let (l2, e) = q.saturated_l2()?;
            (l2 > 0.0).then(|| {
                let (y, ye) = power_with_err(l2, e, -1.0 / a);
                (eps, y, ye)
            })
        }));
        right.series.extend(split_partial(label, category_color(i), &pts, |q| {
            let eps = q.epsilon.filter(|&e| e > 0.0)?;
            let (d, e) = q.diffusive_d()?;
            (d > 0.0).then(|| {
                let (y, ye) = power_with_err(d, e, 1.0 / ex.mu);
                (eps, y, ye)
            })
        }));
    }
    // An empty panel says why inside the figure.
    left.empty_x = (-1.0, 0.0);
    if left.curve_count() == 0 {
        left.notes.push("no saturated (localised or orbiting) point".into());
        left.notes.push("at ε < 0 in this grid".into());
    }
    if right.curve_count() == 0 {
        right.notes.push("no diffusive point at ε > 0".into());
        right.notes.push("in this grid".into());
    }
    let curves = left.curve_count() + right.curve_count();
    if curves == 0 {
        return Ok(Figure {
            id,
            paper: "Fig. 7".into(),
            caption,
            curves: 0,
            files: None,
            skipped: Some("no saturated point below n*m and no diffusive point above it at a finite radius".into()),
        });
    }
    let mut caption = caption;
    if points.iter().any(|q| q.partial && !q.no_data()) {
        caption.push_str(" Hollow markers, pale: points that include unfinished tasks' partial snapshots.");
    }
    let files = render(dir, &id, (1200, 520), &Rectification { left, right })?;
    Ok(Figure { id, paper: "Fig. 7".into(), caption, curves, files: Some(files), skipped: None })
}

#[cfg(test)]
mod tests {
    use super::super::analyse::meandering_density;
    use super::*;

    #[test]
    fn meandering_line_values() {
        assert!((meandering_density(0.5) - 0.159592).abs() < 1e-6);
        assert!((meandering_density(2.0) - 0.039898).abs() < 1e-6);
    }

    #[test]
    fn cell_edges_are_midpoints() {
        assert_eq!(edges(&[1.0, 2.0, 4.0]), vec![0.5, 1.5, 3.0, 5.0]);
        assert_eq!(edges(&[3.0]), vec![2.5, 3.5]);
    }

    #[test]
    fn the_map_reaches_n_c_when_the_grid_stops_short_of_it() {
        // Densities 0.2, 0.3 (cells end at 0.35): the range goes on past n*c, whose
        // line is drawn inside it, not clamped to the edge at 0.35.
        let ((x0, x1), drawn) = map_x_range(&edges(&[0.2, 0.3]));
        assert!(drawn && (x0 - 0.15).abs() < 1e-12 && x1 > N_C + 0.001, "{x1}");
        // A grid far below n*c: the line is left out (and said so), not clamped.
        let ((_, x1), drawn) = map_x_range(&edges(&[0.02, 0.04]));
        assert!(!drawn && (x1 - 0.05).abs() < 1e-12);
        // A grid across n*c: unchanged.
        let ((_, x1), drawn) = map_x_range(&edges(&[0.3, 0.4]));
        assert!(drawn && (x1 - 0.45).abs() < 1e-12);
    }

    #[test]
    fn the_meandering_line_outside_the_grid_has_no_points() {
        // Densities 0.2-0.3 at sigma/R up to 1.4: n*m <= 0.12, left of the grid.
        assert!(meandering_curve((0.15, 0.37), (0.0, 1.4)).is_empty());
        let c = meandering_curve((0.0, 0.37), (0.0, 2.5));
        assert!(c.len() > 100 && c.iter().all(|&(n, _)| (0.0..=0.37).contains(&n)));
    }
}
