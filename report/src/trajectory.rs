//! The obstacles and the path of one swimmer, as in the paper's Fig. 2: free arcs
//! thin and blue, wall episodes thick and red.
//!
//! The path is exact (from the tracer's segments, `Segment::position_at`) and drawn as
//! polylines with a bounded error: each arc is sampled so that the chord deviates by at
//! most `tol`, then a point closer than `tol` to the last kept point is dropped (so the
//! drawn path stays within about `tol` of the true one). `tol` starts at half a pixel
//! and is doubled until at most `max_points` points remain. A free circle is periodic,
//! so at most one full turn of it is drawn. Only the discs near the path are drawn
//! (centre within about 4 of a point of the path, at most `max_discs`, the discs the
//! swimmer touched first).

use crate::plot::{Drawing, Page, err, render_to, thick_line_pieces};
use anyhow::Result;
use host::{refuse, refused};
use plotters::coord::Shift;
use plotters::prelude::*;
use sim_core::disorder::Aabb;
use sim_core::math::{Time, Vec2};
use sim_core::tracer::{EventKind, Segment};
use sim_core::{CellCache, Observer, Obstacle, ObstacleSource, Params, RunLimit, RunStatus, Seeds, Tracer};
use std::collections::{BTreeSet, HashSet};
use std::f64::consts::TAU;

/// How much of the picture may be drawn.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Most points of the drawn path (at least 2).
    pub max_points: usize,
    /// Most discs drawn.
    pub max_discs: usize,
    /// Image side in pixels.
    pub size: u32,
}

/// What was drawn.
#[derive(Clone, Debug, PartialEq)]
pub struct Drawn {
    pub segments: usize,
    pub points: usize,
    /// The tolerance the path was drawn with.
    pub tolerance: f64,
    pub discs: usize,
    /// Discs near the path not drawn (over `max_discs`).
    pub dropped: usize,
    pub collisions: u64,
}

/// The most segments (events) of a drawn path.
const MAX_SEGMENTS: u64 = 1_000_000;

/// A segment as drawn: wall or free, and its time span.
#[derive(Clone, Copy)]
struct Piece {
    seg: Segment,
    wall: bool,
    t0: Time,
    duration: f64,
    /// Radius of curvature of the piece (infinity for straight lines).
    radius: f64,
}

struct Recorder {
    end: Time,
    free_radius: f64,
    pieces: Vec<Piece>,
    touched: Vec<Obstacle>,
}

impl Recorder {
    fn piece(&self, seg: &Segment) -> Piece {
        let t0 = seg.start_time();
        let end = seg.end_time().map_or(self.end, |e| e.min(self.end));
        let mut duration = end.minus(t0).max(0.0);
        let wall = matches!(seg, Segment::Slide { .. });
        let radius = if wall { 1.0 } else { self.free_radius };
        if !wall && radius.is_finite() {
            // A free circle repeats after one turn.
            duration = duration.min(TAU * radius);
        }
        Piece { seg: *seg, wall, t0, duration, radius }
    }
}

impl Observer for Recorder {
    fn segment(&mut self, seg: &Segment) {
        let p = self.piece(seg);
        self.pieces.push(p);
    }
    fn event(&mut self, _t: Time, _at: Vec2, kind: EventKind, obstacle: Option<&Obstacle>) {
        if let (EventKind::Collision | EventKind::Corner, Some(o)) = (kind, obstacle) {
            self.touched.push(*o);
        }
    }
}

/// Positions along a piece with chord error at most `tol` (and at most `max_step` apart
/// along the path, if given).
fn sample_piece(p: &Piece, kappa: f64, tol: f64, max_step: Option<f64>, mut f: impl FnMut(Vec2)) {
    let mut step = if p.radius.is_finite() {
        // Sagitta r (1 - cos(dtheta / 2)) <= tol.
        let c = (1.0 - tol / p.radius).clamp(-1.0, 1.0);
        (2.0 * c.acos() * p.radius).min(0.5 * p.radius)
    } else {
        f64::INFINITY
    };
    if let Some(m) = max_step {
        step = step.min(m);
    }
    let n = if step.is_finite() { ((p.duration / step).ceil() as usize).max(1) } else { 1 };
    for k in 0..=n {
        let t = p.t0.add_f64(p.duration * k as f64 / n as f64);
        f(p.seg.position_at(t, kappa));
    }
}

/// Decimated polylines: runs of equal kind (wall or free), consecutive runs joined.
struct Polyline {
    lines: Vec<(bool, Vec<(f64, f64)>)>,
    points: usize,
}

/// One stream of points along the whole path; a point closer than `tol` to the last
/// kept one is dropped, whatever its kind, so the count is bounded by the path's
/// extent over `tol`, not by its number of segments. The stretch between two kept
/// points takes the kind of the later one.
fn decimate(pieces: &[Piece], kappa: f64, tol: f64) -> Polyline {
    let mut lines: Vec<(bool, Vec<(f64, f64)>)> = Vec::new();
    let mut points = 0;
    let mut last: Option<(f64, f64)> = None;
    for p in pieces {
        sample_piece(p, kappa, tol, None, |x| {
            let q = (x.x, x.y);
            if last.is_some_and(|l| (l.0 - q.0).hypot(l.1 - q.1) <= tol) {
                return;
            }
            points += 1;
            match lines.last_mut() {
                Some((w, line)) if *w == p.wall => line.push(q),
                _ => {
                    lines.push((p.wall, last.into_iter().chain([q]).collect()));
                }
            }
            last = Some(q);
        });
    }
    Polyline { lines, points }
}

struct TrajectoryDrawing {
    title: String,
    view: (f64, f64, f64),
    discs: Vec<Vec2>,
    path: Polyline,
}

impl Drawing for TrajectoryDrawing {
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, page: Page) -> Result<()> {
        area.fill(&WHITE).map_err(err)?;
        let (cx, cy, half) = self.view;
        let mut chart = ChartBuilder::on(area)
            .caption(&self.title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(40)
            .right_y_label_area_size(40)
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
            .map_err(err)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("x [σ]")
            .y_desc("y [σ]")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(err)?;
        let (pw, _) = chart.plotting_area().dim_in_pixel();
        let r_px = (f64::from(pw) / (2.0 * half)).max(1.0);
        let grey = RGBColor(200, 200, 200);
        chart.draw_series(self.discs.iter().map(|c| Circle::new((c.x, c.y), r_px, grey.filled()))).map_err(err)?;
        let free = ShapeStyle::from(&RGBColor(31, 90, 200)).stroke_width(1);
        let wall = ShapeStyle::from(&RGBColor(215, 30, 30)).stroke_width(3);
        for (is_wall, line) in &self.path.lines {
            let s = if *is_wall { wall } else { free };
            let pieces = thick_line_pieces(line, page, |p| chart.backend_coord(&p));
            chart.draw_series(pieces.into_iter().map(|p| PathElement::new(p.to_vec(), s))).map_err(err)?;
        }
        let first = self.path.lines.first().and_then(|(_, l)| l.first());
        let last = self.path.lines.last().and_then(|(_, l)| l.last());
        if let (Some(a), Some(b)) = (first, last) {
            chart
                .draw_series([Circle::new(*a, 5.0, RGBColor(0, 150, 0).filled()), Circle::new(*b, 5.0, BLACK.filled())])
                .map_err(err)?;
        }
        Ok(())
    }
}

/// Simulates the swimmer of `seeds` for `params.time` and draws its path and the
/// discs near it into `out` (.svg or .png), titled `title(collisions)`.
pub fn draw(
    params: Params,
    seeds: Seeds,
    limits: Limits,
    title: impl FnOnce(u64) -> String,
    out: &std::path::Path,
) -> Result<Drawn> {
    let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
    let (tracer, rec) = record(params, seeds, &mut cache)?;
    let kappa = params.radius.curvature();
    let view = view_of(&rec.pieces, kappa);
    let (discs, dropped) = discs_near(&rec, &mut cache, view, kappa, limits);
    let (path, tolerance) = fit_path(&rec.pieces, kappa, view.2, limits);
    let collisions = tracer.counters().collisions;
    let d = TrajectoryDrawing { title: title(collisions), view, discs, path };
    render_to(out, (limits.size, limits.size), &d)?;
    Ok(Drawn {
        segments: rec.pieces.len(),
        points: d.path.points,
        tolerance,
        discs: d.discs.len(),
        dropped,
        collisions,
    })
}

/// Runs the tracer, keeping every segment until the picture's extent is known:
/// bounded, so that a long time is refused rather than exhausting the memory (~220 B
/// a segment, bookkeeping included).
fn record(params: Params, seeds: Seeds, cache: &mut CellCache) -> Result<(Tracer, Recorder)> {
    // Valid parameters leave one refusal: no void to start in (lower the density).
    let mut tracer = Tracer::new(params, seeds, cache).map_err(refused)?;
    let free_radius = params.radius.value();
    let mut rec = Recorder { end: Time::from_f64(params.time), free_radius, pieces: Vec::new(), touched: Vec::new() };
    let first = rec.piece(tracer.segment());
    rec.pieces.push(first);
    let status = tracer.run(cache, RunLimit { until: None, max_events: Some(MAX_SEGMENTS) }, &mut rec);
    if status == RunStatus::Paused {
        refuse!(
            "the path has more than {MAX_SEGMENTS} segments by t = {:.4e}: draw a shorter --time (at most about that; \
             a path of that many segments is no longer readable anyway)",
            tracer.time()
        );
    }
    Ok((tracer, rec))
}

/// The square view (centre x, centre y, half side) around the points within 0.05
/// of the path (a straight piece gives two).
fn view_of(pieces: &[Piece], kappa: f64) -> (f64, f64, f64) {
    let (mut lo, mut hi) = (Vec2::new(f64::MAX, f64::MAX), Vec2::new(f64::MIN, f64::MIN));
    for p in pieces {
        sample_piece(p, kappa, 0.05, None, |x| {
            lo = Vec2::new(lo.x.min(x.x), lo.y.min(x.y));
            hi = Vec2::new(hi.x.max(x.x), hi.y.max(x.y));
        });
    }
    let half = (0.5 * (hi.x - lo.x).max(hi.y - lo.y) + 2.0).max(4.0);
    (0.5 * (lo.x + hi.x), 0.5 * (lo.y + hi.y), half)
}

/// The discs to draw: those the swimmer touched first, then those of the cells
/// (side 2) the path passes through and their neighbours, looked at every unit of
/// path or every pixel, whichever is longer (a disc is then at most a pixel): work
/// bounded by the picture, not by the path's length or the view's area. Returns
/// them and how many more were not drawn.
fn discs_near(
    rec: &Recorder,
    cache: &mut CellCache,
    view: (f64, f64, f64),
    kappa: f64,
    limits: Limits,
) -> (Vec<Vec2>, usize) {
    let half = view.2;
    let step = (2.0 * half / f64::from(limits.size)).max(1.0);
    let mut cells: BTreeSet<(i64, i64)> = BTreeSet::new();
    for p in &rec.pieces {
        sample_piece(p, kappa, 0.05, Some(step), |x| {
            cells.insert(((x.x / 2.0).floor() as i64, (x.y / 2.0).floor() as i64));
        });
    }
    let mut discs: Vec<Vec2> = Vec::new();
    let mut seen: HashSet<(u64, u64)> = HashSet::new();
    let key = |c: Vec2| (c.x.to_bits(), c.y.to_bits());
    for o in &rec.touched {
        if discs.len() < limits.max_discs && seen.insert(key(o.centre)) {
            discs.push(o.centre);
        }
    }
    let mut dropped = 0usize;
    // Discs reaching into the view: centres within a radius of it.
    let (v_lo, v_hi) =
        (Vec2::new(view.0 - half - 1.0, view.1 - half - 1.0), Vec2::new(view.0 + half + 1.0, view.1 + half + 1.0));
    for &(i, j) in &cells {
        // The cell's neighbourhood, as far as it reaches into the view.
        let near = Aabb {
            lo: Vec2::new((2.0 * (i - 1) as f64).max(v_lo.x), (2.0 * (j - 1) as f64).max(v_lo.y)),
            hi: Vec2::new((2.0 * (i + 2) as f64).min(v_hi.x), (2.0 * (j + 2) as f64).min(v_hi.y)),
        };
        cache.visit(near, None, |o| {
            // `visit` also gives discs that only reach into the box: by centre, as the
            // cells are. Neighbourhoods overlap: each disc is taken (or counted as
            // dropped) once.
            let c = o.centre;
            let inside = c.x >= near.lo.x && c.x < near.hi.x && c.y >= near.lo.y && c.y < near.hi.y;
            if !inside || !seen.insert(key(c)) {
                return;
            }
            if discs.len() < limits.max_discs {
                discs.push(o.centre);
            } else {
                dropped += 1;
            }
        });
    }
    (discs, dropped)
}

/// The path with at most `max_points` points: the tolerance starts at half a pixel
/// and doubles until it fits.
fn fit_path(pieces: &[Piece], kappa: f64, half: f64, limits: Limits) -> (Polyline, f64) {
    let mut tol = half / f64::from(limits.size);
    let mut path = decimate(pieces, kappa, tol);
    while path.points > limits.max_points && tol < half {
        tol *= 2.0;
        path = decimate(pieces, kappa, tol);
    }
    (path, tol)
}
