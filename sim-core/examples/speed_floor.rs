//! An experiment, not the simulator: how fast could a redesigned event loop be?
//!
//! The wall-follow model (MODEL.md) stripped to its arithmetic: polar angles in
//! radians on the discs (a slide's duration is a subtraction, a corner's entry and
//! continuation angles come from one `atan2` and one `acos`, as MODEL.md states
//! them), each disc's corner list built once, and a flight searched over the discs
//! of the cells within R + 1 of its circle's centre, stored so that each row of cells
//! is one contiguous slice. All discs of a square box (side `--box`) are generated
//! before the clock starts, each tracer in a disorder of its own, as `meander
//! simulate` does. It keeps what costs time in the real loop (the double-double
//! clock, the real MSD `Sampler` on the lag grid of a run of `--time`, a Delta draw
//! per slide, the earliest-contact search with the annulus test and pseudo-angle
//! keys, eternal orbits finished analytically) and leaves out what the product
//! cannot: exact ties, roundoff contacts at corners, the infinite plane (a tracer
//! that comes near the box's edge stops there, and is counted), checkpoints, the
//! simulator's slide memos. Its MSD agrees with `meander simulate` within the error
//! bars (BENCHMARKS.md), so its events are the model's events.
//!
//! With `--vectors` the same loop runs on the simulator's representation instead
//! (one generic loop over [`Direction`]): directions as unit vectors, a corner's
//! entry and continuation built as `disorder.rs` builds them (`geometry::corner`: a
//! square root and a division) with the entry's pseudo-angle stored for ordering, a
//! slide's corners ordered by pseudo-angle, its duration `ccw_angle` (an `atan2`),
//! its exit target `theta.rotate_by(-delta)` (a `sin_cos`), a hit's normal and
//! velocity normalised vectors (a corner takes 48 bytes instead of 24). Only the
//! representation differs, so the two modes run the same model on the same discs,
//! with the same draws, but not the same bits.
//!
//! With `--prebuilt` every corner list exists before the clock starts (a fully
//! precomputed disorder, as fixed-box C++ codes have); without, a disc's list is
//! built when the tracer first meets it (an exploring tracer, like `meander bench`).
//!
//! ```sh
//! cargo run --release -p sim-core --example speed_floor -- [--vectors] [--prebuilt] [--msd] \
//!     [--density 0.3] [--radius 1] [--events 4000000] [--tracers 16] [--time 1e10] [--box 2000]
//! ```
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use sim_core::MsdAccumulator;
use sim_core::geometry::corner;
use sim_core::math::{Time, Vec2, atan2, ccw_angle, pseudo_angle, sin_cos};
use sim_core::observables::{Arc, Sampler, ensemble_rows};
use sim_core::params::{Params, Radius, Rule};
use std::f64::consts::{FRAC_PI_2, PI, TAU};
use std::process::ExitCode;
use std::time::Instant;

const NONE: u32 = u32::MAX;
const CELL: f64 = 2.0;

/// A direction in the plane (a polar position on a disc, or a heading) in one of
/// the two representations compared: radians (`f64`) or unit vectors (`Vec2`).
trait Direction: Copy {
    /// A corner's entry as its list stores it: the direction, and its ordering key.
    type Entry: Copy;
    /// One turn in units of the ordering key.
    const TURN: f64;
    fn from_radians(angle: f64) -> Self;
    /// The corner where a counter-clockwise slide on a disc enters the disc at
    /// offset (dx, dy), `d2 = dx^2 + dy^2` in (0, 4): its entry on this disc, and
    /// the same point seen from the other disc (where the slide continues).
    fn corner(dx: f64, dy: f64, d2: f64) -> (Self::Entry, Self);
    fn entry(entry: Self::Entry) -> Self;
    fn entry_key(entry: Self::Entry) -> f64;
    /// A key in [0, `TURN`) that increases strictly with the polar angle in [0, 2 pi).
    fn key(self) -> f64;
    /// The counter-clockwise angle from `self` to `to`, whose key lies `ahead` (in
    /// [0, `TURN`)) beyond `self`'s.
    fn angle_to(self, to: Self, ahead: f64) -> f64;
    /// `self` turned counter-clockwise by `angle` radians.
    fn turned(self, angle: f64) -> Self;
    /// [`Direction::turned`] as a unit vector (a sample's position).
    fn unit_turned(self, angle: f64) -> Vec2;
    fn unit(self) -> Vec2;
    /// The direction from a counter-clockwise circle's centre to its point where
    /// the motion has `heading`: `heading` turned by -pi/2, which the caller has as
    /// the unit vector `radial` already.
    fn radial(heading: Self, radial: Vec2) -> Self;
    /// A hit: the hit point's polar direction on the disc hit (`offset` from its
    /// centre), and the heading there, `turned` radians after `heading` at the
    /// point `w` (unit vector from the circle's centre).
    fn at_hit(heading: Self, turned: f64, w: Vec2, offset: Vec2) -> (Self, Self);
}

/// Radians, in [0, 2 pi) where they are compared.
impl Direction for f64 {
    type Entry = f64;
    const TURN: f64 = TAU;
    fn from_radians(angle: f64) -> f64 {
        angle
    }
    #[inline(always)]
    fn corner(dx: f64, dy: f64, d2: f64) -> (f64, f64) {
        let towards = atan2(dy, dx);
        let half = libm::acos(0.5 * d2.sqrt());
        (wrap(towards - half), wrap(towards + PI + half))
    }
    #[inline(always)]
    fn entry(entry: f64) -> f64 {
        entry
    }
    #[inline(always)]
    fn entry_key(entry: f64) -> f64 {
        entry
    }
    #[inline(always)]
    fn key(self) -> f64 {
        self
    }
    #[inline(always)]
    fn angle_to(self, _to: f64, ahead: f64) -> f64 {
        ahead
    }
    #[inline(always)]
    fn turned(self, angle: f64) -> f64 {
        wrap(self + angle)
    }
    #[inline(always)]
    fn unit_turned(self, angle: f64) -> Vec2 {
        (self + angle).unit()
    }
    #[inline(always)]
    fn unit(self) -> Vec2 {
        let (s, c) = sin_cos(self);
        Vec2::new(c, s)
    }
    #[inline(always)]
    fn radial(heading: f64, _radial: Vec2) -> f64 {
        heading - FRAC_PI_2
    }
    #[inline(always)]
    fn at_hit(heading: f64, turned: f64, _w: Vec2, offset: Vec2) -> (f64, f64) {
        (wrap(atan2(offset.y, offset.x)), wrap(heading + turned))
    }
}

/// A corner's entry as `disorder.rs` stores it: the unit vector and its pseudo-angle.
#[derive(Clone, Copy)]
struct Keyed {
    at: Vec2,
    pa: f64,
}

/// Unit vectors, as the simulator has them.
impl Direction for Vec2 {
    type Entry = Keyed;
    const TURN: f64 = 4.0;
    fn from_radians(angle: f64) -> Vec2 {
        Vec2::from_angle(angle)
    }
    #[inline(always)]
    fn corner(dx: f64, dy: f64, d2: f64) -> (Keyed, Vec2) {
        let (entry, continue_from) = corner(Vec2::new(dx, dy), d2.sqrt());
        (Keyed { at: entry, pa: pseudo_angle(entry) }, continue_from)
    }
    #[inline(always)]
    fn entry(entry: Keyed) -> Vec2 {
        entry.at
    }
    #[inline(always)]
    fn entry_key(entry: Keyed) -> f64 {
        entry.pa
    }
    #[inline(always)]
    fn key(self) -> f64 {
        pseudo_angle(self)
    }
    #[inline(always)]
    fn angle_to(self, to: Vec2, _ahead: f64) -> f64 {
        ccw_angle(self, to)
    }
    #[inline(always)]
    fn turned(self, angle: f64) -> Vec2 {
        self.rotate_by(angle)
    }
    #[inline(always)]
    fn unit_turned(self, angle: f64) -> Vec2 {
        self.rotate_by(angle)
    }
    #[inline(always)]
    fn unit(self) -> Vec2 {
        self
    }
    #[inline(always)]
    fn radial(_heading: Vec2, radial: Vec2) -> Vec2 {
        radial
    }
    #[inline(always)]
    fn at_hit(_heading: Vec2, _turned: f64, w: Vec2, offset: Vec2) -> (Vec2, Vec2) {
        (offset.normalized(), w.perp().normalized())
    }
}

/// Where a counter-clockwise slide on a disc meets a neighbour: the polar direction
/// on this disc, and the one on the neighbour to continue from.
#[derive(Clone, Copy)]
struct Corner<D: Direction> {
    entry: D::Entry,
    continue_at: D,
    next: u32,
}

/// Where a disc's corner list lies in the arena (`at == NONE`: not built yet).
#[derive(Clone, Copy)]
struct Span {
    at: u32,
    len: u32,
}

const UNBUILT: Span = Span { at: NONE, len: 0 };

struct World<D: Direction> {
    side: f64,
    cells_per_side: i64,
    radius: f64,
    /// Disc centres in cell order, row by row, so that the discs of a row of cells
    /// are one contiguous slice.
    x: Vec<f64>,
    y: Vec<f64>,
    cell_start: Vec<u32>,
    lists: Vec<Span>,
    corners: Vec<Corner<D>>,
    built: u64,
}

/// An angle brought into [0, 2 pi).
#[inline(always)]
fn wrap(angle: f64) -> f64 {
    let a = angle - TAU * (angle * (1.0 / TAU)).floor();
    if a >= TAU { a - TAU } else { a }
}

impl<D: Direction> World<D> {
    fn new(seed: u64, density: f64, radius: f64, side: f64) -> World<D> {
        let mut rng = Pcg64::seed_from_u64(seed);
        let n = (density * side * side).round() as usize;
        let cells_per_side = (side / CELL).ceil() as i64;
        let centres: Vec<(f64, f64)> =
            (0..n).map(|_| (side * rng.random::<f64>(), side * rng.random::<f64>())).collect();
        let cell_of = |(x, y): (f64, f64)| {
            let last = cells_per_side - 1;
            (((x / CELL) as i64).min(last) + ((y / CELL) as i64).min(last) * cells_per_side) as usize
        };
        let mut cell_start = vec![0u32; (cells_per_side * cells_per_side + 1) as usize];
        for &c in &centres {
            cell_start[cell_of(c) + 1] += 1;
        }
        for k in 1..cell_start.len() {
            cell_start[k] += cell_start[k - 1];
        }
        let mut order = vec![0usize; n];
        let mut next = cell_start.clone();
        for (i, &c) in centres.iter().enumerate() {
            let cell = cell_of(c);
            order[next[cell] as usize] = i;
            next[cell] += 1;
        }
        World {
            side,
            cells_per_side,
            radius,
            x: order.iter().map(|&i| centres[i].0).collect(),
            y: order.iter().map(|&i| centres[i].1).collect(),
            cell_start,
            lists: vec![UNBUILT; n],
            corners: Vec::new(),
            built: 0,
        }
    }

    /// Every disc whose cell meets the square of half-side `reach` around (px, py):
    /// one contiguous run of discs per row of cells.
    #[inline(always)]
    fn for_discs_near(&self, px: f64, py: f64, reach: f64, mut visit: impl FnMut(u32)) {
        let cell = |v: f64| ((v / CELL).floor() as i64).clamp(0, self.cells_per_side - 1);
        let (x0, x1) = (cell(px - reach), cell(px + reach));
        for cy in cell(py - reach)..=cell(py + reach) {
            let row = cy * self.cells_per_side;
            for i in self.cell_start[(row + x0) as usize]..self.cell_start[(row + x1 + 1) as usize] {
                visit(i)
            }
        }
    }

    /// Whether a tracer on disc or circle centre `c` is near enough the box's edge to
    /// miss discs beyond it.
    fn near_edge(&self, c: Vec2) -> bool {
        let margin = 2.0 * self.radius + 4.0;
        !(c.x > margin && c.y > margin && c.x < self.side - margin && c.y < self.side - margin)
    }

    #[cold]
    #[inline(never)]
    fn build(&mut self, o: u32) {
        self.built += 1;
        let (ox, oy) = (self.x[o as usize], self.y[o as usize]);
        let mut corners = std::mem::take(&mut self.corners);
        let at = corners.len() as u32;
        self.for_discs_near(ox, oy, 2.0, |n| {
            let (dx, dy) = (self.x[n as usize] - ox, self.y[n as usize] - oy);
            let d2 = dx * dx + dy * dy;
            if d2 < 4.0 && n != o {
                let (entry, continue_at) = D::corner(dx, dy, d2);
                corners.push(Corner { entry, continue_at, next: n });
            }
        });
        self.lists[o as usize] = Span { at, len: corners.len() as u32 - at };
        self.corners = corners;
    }

    #[inline(always)]
    fn corner_list(&mut self, o: u32) -> Span {
        if self.lists[o as usize].at == NONE {
            self.build(o);
        }
        self.lists[o as usize]
    }
}

#[derive(Clone, Copy)]
enum Segment<D: Direction> {
    /// On disc `o` from polar direction `from` with heading `theta`; ends at a
    /// corner into `next` (continuing at polar direction `end` there) or, `next ==
    /// NONE`, exits at `end`.
    Slide { o: u32, from: D, theta: D, next: u32, end: D },
    /// On the circle of centre `centre` from direction `psi0` around it; hits `hit`
    /// at its polar direction `hit_at`, with heading `theta_hit`.
    Flight { centre: Vec2, psi0: D, hit: u32, hit_at: D, theta_hit: D },
    /// A circle that meets nothing: orbited for ever (finished analytically).
    Orbiting { centre: Vec2, psi0: D },
    /// Not started yet, or stopped near the box's edge.
    Stopped,
}

struct Swimmer<D: Direction> {
    segment: Segment<D>,
    t0: Time,
    duration: f64,
    rng: Pcg64,
    delta_max: f64,
    events: u64,
    collisions: u64,
    wall_time: f64,
}

/// The earliest entry into a disc of the circle (centre `c`, radius `r`) starting at
/// `c + r u0`, by pseudo-angle key along it: the disc and the entry direction from
/// `c`. Only discs centred within r + 1 of `c` can be met.
#[inline(always)]
fn earliest_entry<D: Direction>(world: &World<D>, c: Vec2, u0: Vec2, r: f64) -> Option<(u32, Vec2)> {
    let outer = (r + 1.0) * (r + 1.0);
    let inner = if r > 1.0 { (r - 1.0) * (r - 1.0) } else { -1.0 };
    let (mut best_key, mut best_id, mut best_w) = (f64::INFINITY, NONE, Vec2::new(0.0, 0.0));
    world.for_discs_near(c.x, c.y, r + 1.0, |i| {
        let (dx, dy) = (world.x[i as usize] - c.x, world.y[i as usize] - c.y);
        let d2 = dx * dx + dy * dy;
        if (d2 <= outer) & (d2 >= inner) {
            let d = d2.sqrt();
            let cos_b = (r * r + d2 - 1.0) / (2.0 * r * d);
            let sin_b = (1.0 - cos_b * cos_b).max(0.0).sqrt();
            let (ex, ey) = (dx / d, dy / d);
            let w = Vec2::new(ex * cos_b + ey * sin_b, -ex * sin_b + ey * cos_b);
            let key = pseudo_angle(Vec2::new(w.dot(u0), u0.cross(w)));
            // The start point itself (the departed disc grazed): not an entry.
            let key = if key < 1e-9 { f64::INFINITY } else { key };
            let better = key < best_key;
            best_key = if better { key } else { best_key };
            best_id = if better { i } else { best_id };
            best_w = if better { w } else { best_w };
        }
    });
    (best_id != NONE).then_some((best_id, best_w))
}

/// The centre of disc `o`.
#[inline(always)]
fn disc<D: Direction>(world: &World<D>, o: u32) -> Vec2 {
    Vec2::new(world.x[o as usize], world.y[o as usize])
}

impl<D: Direction> Swimmer<D> {
    fn start_slide(&mut self, world: &mut World<D>, o: u32, from: D, theta: D) {
        let delta = self.delta_max * (2.0 * self.rng.random::<f64>() - 1.0);
        let target = theta.turned(-delta);
        let key_from = from.key();
        let ahead = |key: f64| {
            let d = key - key_from;
            d + if d < 0.0 { D::TURN } else { 0.0 }
        };
        let to_target = ahead(target.key());
        let list = world.corner_list(o);
        let (mut first, mut first_k) = (f64::INFINITY, NONE);
        let corners = &world.corners[list.at as usize..][..list.len as usize];
        for (k, corner) in corners.iter().enumerate() {
            let a = ahead(D::entry_key(corner.entry));
            let a = if a > D::TURN - 1e-10 { f64::INFINITY } else { a };
            let better = a < first;
            first = if better { a } else { first };
            first_k = if better { k as u32 } else { first_k };
        }
        if first <= to_target {
            let corner = corners[first_k as usize];
            self.segment = Segment::Slide { o, from, theta, next: corner.next, end: corner.continue_at };
            self.duration = from.angle_to(D::entry(corner.entry), first);
        } else {
            self.segment = Segment::Slide { o, from, theta, next: NONE, end: target };
            self.duration = from.angle_to(target, to_target);
        }
    }

    fn start_flight(&mut self, world: &World<D>, x: Vec2, theta: D) {
        let r = world.radius;
        let v = theta.unit();
        let centre = x + v.perp() * r;
        let u0 = Vec2::new(v.y, -v.x);
        let psi0 = D::radial(theta, u0);
        let Some((hit, w)) = earliest_entry(world, centre, u0, r) else {
            self.segment = Segment::Orbiting { centre, psi0 };
            self.duration = f64::INFINITY;
            return;
        };
        let turned = {
            let a = atan2(u0.cross(w), w.dot(u0));
            a + if a < 0.0 { TAU } else { 0.0 }
        };
        let p = centre + w * r;
        let (hit_at, theta_hit) = D::at_hit(theta, turned, w, p - disc(world, hit));
        self.segment = Segment::Flight { centre, psi0, hit, hit_at, theta_hit };
        self.duration = r * turned;
    }

    #[inline]
    fn position(&self, world: &World<D>, t: Time) -> Vec2 {
        let dt = t.minus(self.t0);
        match self.segment {
            Segment::Slide { o, from, .. } => disc(world, o) + from.unit_turned(dt),
            Segment::Flight { centre, psi0, .. } | Segment::Orbiting { centre, psi0 } => {
                centre + psi0.unit_turned(dt / world.radius) * world.radius
            }
            Segment::Stopped => Vec2::new(f64::NAN, f64::NAN),
        }
    }

    /// The centre of the disc or circle the tracer is on.
    fn centre(&self, world: &World<D>) -> Vec2 {
        match self.segment {
            Segment::Slide { o, .. } => disc(world, o),
            Segment::Flight { centre, .. } | Segment::Orbiting { centre, .. } => centre,
            Segment::Stopped => Vec2::new(f64::NAN, f64::NAN),
        }
    }

    fn next_event(&mut self, world: &mut World<D>) {
        self.events += 1;
        match self.segment {
            Segment::Slide { o, theta, next, end, .. } => {
                self.wall_time += self.duration;
                if next != NONE {
                    self.start_slide(world, next, end, theta);
                } else {
                    self.start_flight(world, disc(world, o) + end.unit(), theta);
                }
            }
            Segment::Flight { hit, hit_at, theta_hit, .. } => {
                self.collisions += 1;
                self.start_slide(world, hit, hit_at, theta_hit);
            }
            Segment::Orbiting { .. } | Segment::Stopped => {}
        }
    }
}

struct Options {
    density: f64,
    radius: f64,
    events: u64,
    tracers: u64,
    time: f64,
    side: f64,
    prebuilt: bool,
    vectors: bool,
    print_msd: bool,
}

fn parse_options() -> Result<Options, String> {
    let mut o = Options {
        density: 0.3,
        radius: 1.0,
        events: 4_000_000,
        tracers: 16,
        time: 1e10,
        side: 2000.0,
        prebuilt: false,
        vectors: false,
        print_msd: false,
    };
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        if flag == "--prebuilt" {
            o.prebuilt = true;
            continue;
        }
        if flag == "--vectors" {
            o.vectors = true;
            continue;
        }
        if flag == "--msd" {
            o.print_msd = true;
            continue;
        }
        let value = args.next().ok_or(format!("{flag} needs a value"))?;
        let number = || value.parse::<f64>().map_err(|_| format!("{flag} {value}: not a number"));
        match flag.as_str() {
            "--density" => o.density = number()?,
            "--radius" => o.radius = number()?,
            "--events" => o.events = number()? as u64,
            "--tracers" => o.tracers = number()? as u64,
            "--time" => o.time = number()?,
            "--box" => o.side = number()?,
            _ => return Err(format!("unknown flag {flag}: see the doc at the top of speed_floor.rs")),
        }
    }
    if !(o.density > 0.01 && o.density <= 0.5) {
        return Err(format!("--density {}: give 0.01 < n* <= 0.5", o.density));
    }
    if !(o.side >= 100.0 && o.density * o.side * o.side <= 1e8) {
        return Err(format!("--box {}: give a side of at least 100 and at most 1e8 discs (n* L^2)", o.side));
    }
    if !(o.radius >= 0.1 && o.radius <= 10.0) {
        return Err(format!("--radius {}: give 0.1 <= R <= 10 (finite: this loop has no straight lines)", o.radius));
    }
    if o.tracers == 0 || o.tracers > 1024 || o.events < o.tracers || !(o.time > 1.0 && o.time <= 1e15) {
        return Err("give --tracers from 1 to 1024, --events at least --tracers, and 1 < --time <= 1e15".into());
    }
    Ok(o)
}

fn main() -> ExitCode {
    let o = match parse_options() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("speed_floor: {e}");
            return ExitCode::from(2);
        }
    };
    if o.vectors {
        run::<Vec2>(&o)
    } else {
        run::<f64>(&o)
    }
    ExitCode::SUCCESS
}

/// The whole run, its summary line and (`--msd`) its MSD, in representation `D`.
/// Long on purpose: a benchmark's script, set-up, timed loop and summary, in order.
fn run<D: Direction>(o: &Options) {
    let params = Params::new(Rule::WallFollow, o.density, Radius::Finite(o.radius), o.time);
    let per_tracer = o.events / o.tracers;
    let (mut events, mut seconds, mut sim_time, mut collisions, mut wall_time, mut built) = (0, 0.0, 0.0, 0, 0.0, 0);
    let mut cpu_seconds = Some(0.0);
    let (mut orbiting, mut stopped) = (0, 0);
    let mut msd: Vec<MsdAccumulator> = Vec::new();
    for k in 0..o.tracers {
        let mut world = World::<D>::new(12345 + k, o.density, o.radius, o.side);
        if o.prebuilt {
            for disc in 0..world.x.len() as u32 {
                world.build(disc);
            }
            world.built = 0;
        }
        let mut rng = Pcg64::seed_from_u64(1000 + k);
        let middle = 0.5 * o.side;
        let start = loop {
            let p = Vec2::new(middle + 50.0 * rng.random::<f64>(), middle + 50.0 * rng.random::<f64>());
            let mut void = true;
            world.for_discs_near(p.x, p.y, 1.0, |i| {
                void &= (world.x[i as usize] - p.x).powi(2) + (world.y[i as usize] - p.y).powi(2) >= 1.0;
            });
            if void {
                break p;
            }
        };
        let theta = D::from_radians(TAU * rng.random::<f64>());
        let mut sampler = Sampler::new(&params, Time::ZERO);
        let end = sampler.end();
        let mut swimmer = Swimmer {
            segment: Segment::Stopped,
            t0: Time::ZERO,
            duration: 0.0,
            rng,
            delta_max: params.delta_max(),
            events: 0,
            collisions: 0,
            wall_time: 0.0,
        };
        swimmer.start_flight(&world, start, theta);
        let started = Instant::now();
        let cpu_started = thread_cpu_seconds();
        let mut last = Time::ZERO;
        while swimmer.events < per_tracer {
            if let Segment::Orbiting { .. } = swimmer.segment {
                sampler.finish_on_orbit(swimmer.t0, |t| swimmer.position(&world, t));
                orbiting += 1;
                last = swimmer.t0;
                break;
            }
            if world.near_edge(swimmer.centre(&world)) {
                swimmer.segment = Segment::Stopped;
                stopped += 1;
                break;
            }
            let e = swimmer.t0.add_f64(swimmer.duration);
            while let Some(t) = sampler.next_time() {
                if !t.lt(e) {
                    break;
                }
                let x = swimmer.position(&world, t);
                let on_wall = matches!(swimmer.segment, Segment::Slide { .. });
                sampler.record(x, Arc { until: Some(e), on_wall });
            }
            if !e.lt(end) {
                last = end;
                break;
            }
            swimmer.next_event(&mut world);
            swimmer.t0 = e;
            last = e;
        }
        seconds += started.elapsed().as_secs_f64();
        cpu_seconds = cpu_seconds.zip(cpu_started.zip(thread_cpu_seconds())).map(|(sum, (a, b))| sum + b - a);
        events += swimmer.events;
        sim_time += last.to_f64();
        collisions += swimmer.collisions;
        wall_time += swimmer.wall_time;
        built += world.built;
        msd.push(sampler.ta.clone());
    }
    println!(
        "n* {} R {}{}{}: {events} events in {seconds:.3} s: {:.3e} events/s, {:.1} ns/event; \
         {:.3} events per unit time, {:.3} collisions per event, {:.3} list builds per event, \
         wall-time fraction {:.3}; {orbiting} tracer(s) orbiting for ever, {stopped} stopped near the box's edge; {}",
        o.density,
        o.radius,
        if o.vectors { " (vectors)" } else { "" },
        if o.prebuilt { " (prebuilt)" } else { "" },
        events as f64 / seconds,
        1e9 * seconds / events as f64,
        events as f64 / sim_time,
        collisions as f64 / events as f64,
        built as f64 / events as f64,
        wall_time / sim_time,
        match cpu_seconds {
            Some(cpu) => format!("{cpu:.3} CPU-s: {:.3e} events per CPU-second", events as f64 / cpu),
            None => "no thread CPU clock".to_string(),
        }
    );
    if o.print_msd {
        let groups: Vec<&MsdAccumulator> = msd.iter().collect();
        for row in ensemble_rows(&groups).into_iter().filter(|r| r.count > 0) {
            println!("{:.4e} {:.6e} {}", row.t, row.msd, row.msd_err.unwrap_or(f64::NAN));
        }
    }
}

/// The CPU time this thread has run, from Linux's scheduler statistics (ns), so that
/// a loop's speed on a shared machine is its own, not the share of the wall clock it
/// got (`None` where /proc/thread-self/schedstat is missing).
fn thread_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = stat.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}
