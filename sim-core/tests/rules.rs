//! Every event of whole runs checked against MODEL.md's rules by an independent
//! referee: its own obstacle list (straight from the per-cell generation, no cell
//! cache, no corner lists), its own trigonometry (std's sin, cos and atan2 in place of
//! the simulator's key and pseudo-angle arithmetic), and its own closed-form distance
//! of an arc to a disc centre.
//!
//! The other tests compare the simulator with itself (cache against brute force,
//! memo against full search, branch-free against case analysis) or check one
//! invariant. This one states the rules and checks each segment against them:
//! - a free segment ends at the first disc its orbit enters: the whole arc up to
//!   the hit keeps distance >= 1 from every disc, and the hit point is on the hit
//!   disc's boundary with the velocity pointing in; an orbit declared eternal is a
//!   full circle that meets no disc; one that ends "beyond" meets none before the
//!   run's end, which comes before a full turn;
//! - wall-follow: the slide is on the hit disc, from the contact point, with the
//!   impact direction frozen through every corner; its arc (angle = time, unit speed
//!   on a unit disc) passes through no other disc; it ends either at a corner, a
//!   point where the counter-clockwise motion enters the next disc, or at an exit at
//!   polar angle theta - Delta with |Delta| <= Dmax, leaving along theta;
//! - specular: the outgoing direction is the incoming one reflected in the normal;
//! - the per-tracer counters (collisions, corners, events, time on walls) of runs
//!   that finish agree with the referee's own count;
//! - on isolated discs (no neighbour closer than 2, so no corner can cut a slide)
//!   Delta is uniform on [-Dmax, Dmax]: a Kolmogorov-Smirnov test.
//!
//! Tolerance: the model's hard-core tolerance, 1e-9 (MODEL.md, "Exactness"), for
//! distances; positions and directions agree far better (roundoff of a few 1e-16
//! times lengths of order R).

use sim_core::CellCache;
use sim_core::dynamics::{FreeEnd, SlideEnd};
use sim_core::math::{Time, Vec2};
use sim_core::tracer::{EventKind, Segment};
use sim_core::{
    Disorder, Geometry, Observer, Obstacle, ObstacleId, Params, Radius, Rule, RunLimit, Tracer, simulation_seeds,
};
use std::collections::HashMap;
use std::f64::consts::{PI, TAU};

const TOL: f64 = 1e-9;

/// The discs of the realisation, generated cell by cell as the referee needs them.
struct Discs {
    disorder: Disorder,
    cells: HashMap<(i64, i64), Vec<Obstacle>>,
}

impl Discs {
    fn new(disorder: Disorder) -> Discs {
        Discs { disorder, cells: HashMap::new() }
    }

    /// Every disc whose centre lies in the box `[lo, hi]` grown by `margin`.
    fn near(&mut self, lo: Vec2, hi: Vec2, margin: f64) -> Vec<Obstacle> {
        let h = self.disorder.cell_size();
        let (x0, x1) = (((lo.x - margin) / h).floor() as i64, ((hi.x + margin) / h).floor() as i64);
        let (y0, y1) = (((lo.y - margin) / h).floor() as i64, ((hi.y + margin) / h).floor() as i64);
        assert!((x1 - x0 + 1) * (y1 - y0 + 1) <= 1_000_000, "referee: a segment's box spans too many cells");
        let mut out = Vec::new();
        for x in x0..=x1 {
            for y in y0..=y1 {
                let disorder = &self.disorder;
                let cell = self.cells.entry((x, y)).or_insert_with(|| {
                    let mut v = Vec::new();
                    disorder.generate_cell(x, y, |o| v.push(o));
                    v
                });
                out.extend(cell.iter().filter(|o| {
                    o.centre.x >= lo.x - margin
                        && o.centre.x <= hi.x + margin
                        && o.centre.y >= lo.y - margin
                        && o.centre.y <= hi.y + margin
                }));
            }
        }
        out
    }
}

fn angle_of(v: Vec2) -> f64 {
    v.y.atan2(v.x)
}

fn rotated(v: Vec2, a: f64) -> Vec2 {
    let (s, c) = a.sin_cos();
    Vec2::new(v.x * c - v.y * s, v.x * s + v.y * c)
}

/// An arc of the circle of centre `c` and radius `r`, counter-clockwise from polar
/// angle `a0` through `sweep` radians, or a straight piece (`r` infinite) from `p`
/// along `v` for `length`.
#[derive(Clone, Copy, Debug)]
enum Path {
    Arc { c: Vec2, r: f64, a0: f64, sweep: f64 },
    Line { p: Vec2, v: Vec2, length: f64 },
}

impl Path {
    /// The free orbit from `start` along unit `velocity` for arc length `s`.
    fn free(start: Vec2, velocity: Vec2, radius: Radius, s: f64) -> Path {
        match radius {
            Radius::Infinite => Path::Line { p: start, v: velocity, length: s },
            Radius::Finite(r) => {
                // The centre is on the left of the motion (counter-clockwise turning).
                let c = start + Vec2::new(-velocity.y, velocity.x) * r;
                Path::Arc { c, r, a0: angle_of(start - c), sweep: s / r }
            }
        }
    }

    fn end(&self) -> Vec2 {
        match *self {
            Path::Arc { c, r, a0, sweep } => c + rotated(Vec2::new(r, 0.0), a0 + sweep),
            Path::Line { p, v, length } => p + v * length,
        }
    }

    /// The direction of motion at the end.
    fn end_direction(&self) -> Vec2 {
        match *self {
            Path::Arc { a0, sweep, .. } => rotated(Vec2::new(0.0, 1.0), a0 + sweep),
            Path::Line { v, .. } => v,
        }
    }

    /// A box containing the whole path.
    fn bounds(&self) -> (Vec2, Vec2) {
        match *self {
            Path::Line { p, .. } => {
                let q = self.end();
                (Vec2::new(p.x.min(q.x), p.y.min(q.y)), Vec2::new(p.x.max(q.x), p.y.max(q.y)))
            }
            Path::Arc { c, r, sweep, .. } if sweep >= TAU => (Vec2::new(c.x - r, c.y - r), Vec2::new(c.x + r, c.y + r)),
            Path::Arc { c, r, a0, sweep } => {
                let p = c + rotated(Vec2::new(r, 0.0), a0);
                let q = self.end();
                let (mut lo, mut hi) = (Vec2::new(p.x.min(q.x), p.y.min(q.y)), Vec2::new(p.x.max(q.x), p.y.max(q.y)));
                for k in 0..4 {
                    let axis = k as f64 * PI / 2.0;
                    if (axis - a0).rem_euclid(TAU) <= sweep {
                        let e = c + rotated(Vec2::new(r, 0.0), axis);
                        lo = Vec2::new(lo.x.min(e.x), lo.y.min(e.y));
                        hi = Vec2::new(hi.x.max(e.x), hi.y.max(e.y));
                    }
                }
                (lo, hi)
            }
        }
    }

    /// The smallest distance from `q` to any point of the path, in closed form: on a
    /// circle the nearest point is along the ray from its centre to `q` if the arc
    /// covers that direction, else an end; on a segment the clamped projection.
    fn distance_to(&self, q: Vec2) -> f64 {
        match *self {
            Path::Arc { c, r, a0, sweep } => {
                let d = q - c;
                let toward = angle_of(d);
                if sweep >= TAU || (toward - a0).rem_euclid(TAU) <= sweep {
                    (d.norm() - r).abs()
                } else {
                    let p = c + rotated(Vec2::new(r, 0.0), a0);
                    (p - q).norm().min((self.end() - q).norm())
                }
            }
            Path::Line { p, v, length } => {
                let s = (q - p).dot(v).clamp(0.0, length);
                (p + v * s - q).norm()
            }
        }
    }
}

/// What the referee saw of one run, in order.
enum Record {
    Segment(Segment),
    Event { at: Vec2, kind: EventKind, obstacle: Option<Obstacle> },
}

#[derive(Default)]
struct Recorder {
    records: Vec<Record>,
}

impl Observer for Recorder {
    fn event(&mut self, _t: Time, at: Vec2, kind: EventKind, obstacle: Option<&Obstacle>) {
        self.records.push(Record::Event { at, kind, obstacle: obstacle.copied() });
    }
    fn segment(&mut self, segment: &Segment) {
        self.records.push(Record::Segment(*segment));
    }
}

/// What the referee checked, to show the test is not vacuous.
#[derive(Default, Debug)]
struct Tally {
    collisions: u64,
    corners: u64,
    exits: u64,
    orbiting: u64,
    beyond: u64,
    distance_checks: u64,
    /// The least distance of any path to any disc centre, minus 1.
    worst_clearance: f64,
    /// Delta of the slides on isolated discs (which always end at their target).
    isolated_deltas: Vec<f64>,
}

struct Referee<'a> {
    params: Params,
    discs: Discs,
    tally: &'a mut Tally,
    end_of_run: f64,
    case: String,
}

impl Referee<'_> {
    fn fail(&self, what: &str) -> ! {
        panic!("{}: {what}", self.case)
    }

    fn ensure(&self, ok: bool, what: impl FnOnce() -> String) {
        if !ok {
            self.fail(&what())
        }
    }

    /// No disc but those in `except` comes closer than 1 to any point of `path`.
    fn check_clear(&mut self, path: &Path, except: &[ObstacleId]) {
        let (lo, hi) = path.bounds();
        for o in self.discs.near(lo, hi, 1.0 + TOL) {
            if except.contains(&o.id) {
                continue;
            }
            let gap = path.distance_to(o.centre) - 1.0;
            self.tally.distance_checks += 1;
            self.tally.worst_clearance = self.tally.worst_clearance.min(gap);
            self.ensure(gap >= -TOL, || {
                format!("{path:?} passes inside disc {:?} at {:?} (by {gap:e})", o.id, o.centre)
            });
        }
    }

    fn check_free(&mut self, start: Vec2, velocity: Vec2, t0: Time, end: FreeEnd) {
        self.ensure((velocity.norm() - 1.0).abs() <= TOL, || format!("velocity {velocity:?} is not a unit vector"));
        match end {
            FreeEnd::Hit { obstacle, duration, point, velocity: arrival } => {
                self.ensure(duration >= 0.0, || format!("negative flight time {duration}"));
                let path = Path::free(start, velocity, self.params.radius, duration);
                self.ensure((path.end() - point).norm() <= TOL, || {
                    format!("the hit point {point:?} is not where the orbit is after {duration}: {:?}", path.end())
                });
                self.ensure((path.end_direction() - arrival).norm() <= TOL, || {
                    format!("the arrival direction {arrival:?} is not the orbit's {:?}", path.end_direction())
                });
                let radial = point - obstacle.centre;
                self.ensure((radial.norm() - 1.0).abs() <= TOL, || {
                    format!("the hit point {point:?} is {} from the hit disc's centre", radial.norm())
                });
                self.ensure(arrival.dot(radial) <= TOL, || {
                    format!("the swimmer hits {:?} moving outward", obstacle.id)
                });
                // The hit disc itself is touched only at the end: it is checked too.
                self.check_clear(&path, &[]);
                self.tally.collisions += 1;
            }
            FreeEnd::Orbiting => {
                let Radius::Finite(r) = self.params.radius else {
                    self.fail("a straight line declared an eternal orbit")
                };
                self.check_clear(&Path::free(start, velocity, self.params.radius, TAU * r), &[]);
                self.tally.orbiting += 1;
            }
            FreeEnd::Beyond => {
                let left = self.end_of_run - t0.to_f64();
                if let Radius::Finite(r) = self.params.radius {
                    self.ensure(left < TAU * r * (1.0 + 1e-12), || {
                        format!("no hit in {left} of flight, more than a full turn, yet not declared an eternal orbit")
                    });
                }
                self.check_clear(&Path::free(start, velocity, self.params.radius, left.max(0.0)), &[]);
                self.tally.beyond += 1;
            }
        }
    }

    /// Returns Delta if the slide exits.
    fn check_slide(&mut self, disc: Obstacle, from: Vec2, theta: Vec2, duration: f64, end: SlideEnd) -> Option<f64> {
        self.ensure((from.norm() - 1.0).abs() <= TOL, || {
            format!("slide start direction {from:?} is not a unit vector")
        });
        self.ensure((0.0..TAU).contains(&duration), || format!("slide angle {duration} is outside [0, 2 pi)"));
        // Unit speed on a unit disc: the angle slid is the time.
        let path = Path::Arc { c: disc.centre, r: 1.0, a0: angle_of(from), sweep: duration };
        let reached = path.end();
        self.check_clear(&path, &[disc.id]);
        match end {
            SlideEnd::Exit { at } => {
                self.ensure((disc.centre + at - reached).norm() <= TOL, || {
                    format!("the exit {at:?} is not where the slide of angle {duration} from {from:?} ends")
                });
                let delta = at.cross(theta).atan2(at.dot(theta));
                self.ensure(delta.abs() <= self.params.delta_max() + 1e-12, || {
                    format!("exit at Delta = {delta}, outside +-Dmax = {}", self.params.delta_max())
                });
                self.tally.exits += 1;
                Some(delta)
            }
            SlideEnd::Corner { next, from: onward, .. } => {
                self.ensure((next.centre + onward - reached).norm() <= TOL, || {
                    format!("the corner with {:?} is not where the slide ends", next.id)
                });
                self.ensure(((reached - next.centre).norm() - 1.0).abs() <= TOL, || {
                    format!("the corner is {} from the next disc's centre", (reached - next.centre).norm())
                });
                // Moving counter-clockwise on the disc, the swimmer enters the next one.
                let tangent = (reached - disc.centre).perp();
                self.ensure(tangent.dot(reached - next.centre) <= TOL, || {
                    format!("the slide leaves {:?} at the corner instead of entering it", next.id)
                });
                self.tally.corners += 1;
                None
            }
        }
    }

    fn is_isolated(&mut self, disc: &Obstacle) -> bool {
        let c = disc.centre;
        self.discs.near(c, c, 2.0).iter().all(|o| o.id == disc.id || (o.centre - c).norm() >= 2.0)
    }

    /// Walks one run's records: each segment against the rules, each event against
    /// its segment, each new segment against the event that started it.
    fn check_run(&mut self, first: Segment, records: &[Record]) {
        let mut current = first;
        let mut i = 0;
        while i < records.len() {
            match &records[i] {
                Record::Segment(s) => self.fail(&format!("segment {s:?} without an event before it")),
                Record::Event { at, kind, obstacle } => {
                    let next = match records.get(i + 1) {
                        Some(Record::Segment(s)) => Some(*s),
                        _ => None,
                    };
                    self.check_transition(current, *at, *kind, *obstacle, next);
                    match next {
                        Some(s) => {
                            current = s;
                            i += 2;
                        }
                        None => {
                            self.ensure(*kind == EventKind::Orbiting, || format!("event {kind:?} starts nothing"));
                            i += 1;
                        }
                    }
                }
            }
        }
        // The segment the run stopped on is checked as planned.
        if !matches!(records.last(), Some(Record::Event { kind: EventKind::Orbiting, .. })) {
            match current {
                Segment::Free { start, velocity, t0, end, .. } => self.check_free(start, velocity, t0, end),
                Segment::Slide { disc, from, theta, duration, end, .. } => {
                    self.check_slide(disc, from, theta, duration, end);
                }
            }
        }
    }

    /// Long on purpose: one case per kind of event, each checked against MODEL.md's rule.
    fn check_transition(
        &mut self,
        current: Segment,
        at: Vec2,
        kind: EventKind,
        obstacle: Option<Obstacle>,
        next: Option<Segment>,
    ) {
        match (current, kind) {
            (Segment::Free { start, velocity, t0, end, .. }, EventKind::Orbiting) => {
                self.ensure(end == FreeEnd::Orbiting, || format!("an Orbiting event ends a flight planned as {end:?}"));
                self.check_free(start, velocity, t0, end);
            }
            (Segment::Free { start, velocity, t0, end, .. }, EventKind::Collision) => {
                let FreeEnd::Hit { obstacle: hit, point, velocity: arrival, .. } = end else {
                    self.fail(&format!("a collision ends a flight planned as {end:?}"))
                };
                self.ensure(point == at && obstacle.map(|o| o.id) == Some(hit.id), || {
                    "the collision is not the planned hit".into()
                });
                self.check_free(start, velocity, t0, end);
                let normal = (point - hit.centre) * (1.0 / (point - hit.centre).norm());
                match (self.params.rule, next) {
                    (Rule::WallFollow, Some(Segment::Slide { disc, from, theta, t0: s0, .. })) => {
                        self.ensure(disc.id == hit.id, || "the slide is not on the disc hit".into());
                        self.ensure((from - normal).norm() <= TOL, || {
                            "the slide does not start at the contact point".into()
                        });
                        self.ensure(theta == arrival, || "the frozen direction is not the impact direction".into());
                        self.ensure(s0 == current.end_time().unwrap_or(s0), || {
                            "the slide does not start at the hit".into()
                        });
                    }
                    (Rule::Specular, Some(Segment::Free { start: p, velocity: v, departed: d, .. })) => {
                        let mirror = arrival - normal * (2.0 * arrival.dot(normal));
                        self.ensure(p == point, || "the reflected flight does not start at the hit point".into());
                        self.ensure((v - mirror).norm() <= TOL, || format!("{v:?} is not the mirror image {mirror:?}"));
                        self.ensure(d == Some(hit.id), || {
                            "the reflected flight does not depart from the disc hit".into()
                        });
                    }
                    (rule, s) => self.fail(&format!("{rule:?}: a collision followed by {s:?}")),
                }
            }
            (Segment::Slide { disc, from, theta, duration, end, .. }, EventKind::Exit) => {
                self.ensure(obstacle.map(|o| o.id) == Some(disc.id), || "the exit names another disc".into());
                let delta = self.check_slide(disc, from, theta, duration, end);
                let SlideEnd::Exit { at: polar } = end else { self.fail("an exit ends a slide planned to a corner") };
                self.ensure(at == disc.centre + polar, || "the exit event is not at the planned exit".into());
                // No corner can lead onto an isolated disc or cut a slide on it, so its
                // slides start at a collision and end at their first target.
                if let Some(delta) = delta
                    && self.is_isolated(&disc)
                {
                    self.tally.isolated_deltas.push(delta);
                }
                match next {
                    Some(Segment::Free { start, velocity, departed, .. }) => {
                        self.ensure(start == at && velocity == theta && departed == Some(disc.id), || {
                            "the flight after an exit does not leave from the exit along the frozen direction".into()
                        });
                    }
                    s => self.fail(&format!("an exit followed by {s:?}")),
                }
            }
            (Segment::Slide { disc, from, theta, duration, end, .. }, EventKind::Corner) => {
                self.check_slide(disc, from, theta, duration, end);
                let SlideEnd::Corner { next: onto, from: onward, .. } = end else {
                    self.fail("a corner ends a slide planned to an exit")
                };
                self.ensure(obstacle.map(|o| o.id) == Some(onto.id) && at == onto.centre + onward, || {
                    "the corner event is not the planned corner".into()
                });
                match next {
                    Some(Segment::Slide { disc: d, from: f, theta: th, .. }) => {
                        self.ensure(d.id == onto.id && f == onward && th == theta, || {
                            "the slide after a corner is not on the next disc with the same frozen direction".into()
                        });
                    }
                    s => self.fail(&format!("a corner followed by {s:?}")),
                }
            }
            (s, k) => self.fail(&format!("event {k:?} ends segment {s:?}")),
        }
    }
}

/// The Kolmogorov-Smirnov distance of a sample from the uniform law on [-a, a].
fn ks_distance_from_uniform(sample: &mut [f64], a: f64) -> f64 {
    sample.sort_by(f64::total_cmp);
    let n = sample.len() as f64;
    let mut d: f64 = 0.0;
    for (i, &x) in sample.iter().enumerate() {
        let cdf = ((x + a) / (2.0 * a)).clamp(0.0, 1.0);
        d = d.max((cdf - i as f64 / n).abs()).max(((i + 1) as f64 / n - cdf).abs());
    }
    d
}

/// The per-tracer counters of a finished run (no equilibration) against the
/// referee's own count of its events and its own sum of the time slid on walls.
fn check_counters(case: &str, counters: &sim_core::Counters, first: Segment, records: &[Record], end_of_run: f64) {
    let (mut collisions, mut corners, mut events, mut wall_time) = (0, 0, 0, 0.0);
    let mut last = first;
    for record in records {
        match record {
            Record::Segment(s) => last = *s,
            Record::Event { kind, .. } => {
                if let Segment::Slide { duration, .. } = last {
                    wall_time += duration;
                }
                match kind {
                    EventKind::Collision => collisions += 1,
                    EventKind::Corner => corners += 1,
                    EventKind::Exit => {}
                    EventKind::Orbiting => continue,
                }
                events += 1;
            }
        }
    }
    // A run that ends on a wall counts the slide up to the end.
    if let Segment::Slide { t0, .. } = last {
        wall_time += end_of_run - t0.to_f64();
    }
    assert_eq!(
        (counters.collisions, counters.corners, counters.events),
        (collisions, corners, events),
        "{case}: counters"
    );
    // Two sums of the same terms in different groupings: roundoff of order 1e-16
    // per term relative to the total.
    let tolerance = 1e-12 * end_of_run;
    assert!(
        (counters.wall_time - wall_time).abs() <= tolerance,
        "{case}: wall time {} counted, {wall_time} slid",
        counters.wall_time
    );
}

/// Runs `tracers` tracers of a case and referees every event.
fn referee_case(case: &str, params: Params, seed: u64, tracers: u64, max_events: u64) -> Tally {
    let mut tally = Tally { worst_clearance: f64::INFINITY, ..Tally::default() };
    for t in 0..tracers {
        let seeds = simulation_seeds(seed, t);
        let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
        let mut tracer = Tracer::new(params, seeds, &mut cache).expect("start");
        let first = *tracer.segment();
        let mut recorder = Recorder::default();
        tracer.run(&mut cache, RunLimit { until: None, max_events: Some(max_events) }, &mut recorder);
        let mut referee = Referee {
            params,
            discs: Discs::new(Tracer::disorder_for(&params, &seeds)),
            tally: &mut tally,
            end_of_run: params.equilibrate + params.time,
            case: format!("{case}, tracer {t}"),
        };
        referee.check_run(first, &recorder.records);
        if tracer.is_finished() {
            check_counters(&format!("{case}, tracer {t}"), tracer.counters(), first, &recorder.records, params.time);
        }
    }
    println!(
        "rules {case}: {} collisions, {} corners, {} exits, {} eternal orbits, {} flights beyond the end; \
         {} distance checks, worst clearance {:e}",
        tally.collisions,
        tally.corners,
        tally.exits,
        tally.orbiting,
        tally.beyond,
        tally.distance_checks,
        tally.worst_clearance
    );
    tally
}

fn case(rule: Rule, n: f64, r: Radius, time: f64, geometry: Geometry) -> Params {
    let mut p = Params::new(rule, n, r, time);
    p.geometry = geometry;
    p
}

#[test]
fn every_wall_follow_event_obeys_the_rules() {
    let plane = Geometry::Plane;
    let cases = [
        ("n*=0.3 R=1", case(Rule::WallFollow, 0.3, Radius::Finite(1.0), 1e5, plane)),
        ("n*=0.45 R=1 (localised)", case(Rule::WallFollow, 0.45, Radius::Finite(1.0), 1e5, plane)),
        ("n*=0.8 R=1 (dense, many triple corners)", case(Rule::WallFollow, 0.8, Radius::Finite(1.0), 1e5, plane)),
        ("n*=0.16 R=0.5 (orbiting)", case(Rule::WallFollow, 0.16, Radius::Finite(0.5), 1e4, plane)),
        ("n*=0.05 R=2", case(Rule::WallFollow, 0.05, Radius::Finite(2.0), 1e5, plane)),
        ("n*=0.2 R=0.1 (tiny orbits)", case(Rule::WallFollow, 0.2, Radius::Finite(0.1), 1e4, plane)),
        ("n*=0.1 R=30 (huge orbits)", case(Rule::WallFollow, 0.1, Radius::Finite(30.0), 1e5, plane)),
        ("n*=0.6 R=inf", case(Rule::WallFollow, 0.6, Radius::Infinite, 1e5, plane)),
        (
            "n*=0.3 R=1 box L=12",
            case(Rule::WallFollow, 0.3, Radius::Finite(1.0), 1e5, Geometry::Periodic { side: 12.0 }),
        ),
    ];
    let (mut corners, mut orbiting) = (0, 0);
    for (k, (name, params)) in cases.into_iter().enumerate() {
        let tally = referee_case(name, params, 900 + k as u64, 3, 15_000);
        assert!(tally.collisions > 0 && tally.exits > 0, "{name}: nothing refereed");
        corners += tally.corners;
        orbiting += tally.orbiting;
    }
    // Every kind of ending was met and checked somewhere.
    assert!(corners > 10_000, "too few corners refereed: {corners}");
    assert!(orbiting > 0, "no eternal orbit refereed");
}

#[test]
fn every_specular_event_obeys_the_rules() {
    let cases = [
        ("specular n*=0.05 R=inf", case(Rule::Specular, 0.05, Radius::Infinite, 1e6, Geometry::Plane)),
        ("specular n*=0.3 R=1", case(Rule::Specular, 0.3, Radius::Finite(1.0), 1e5, Geometry::Plane)),
        (
            "specular n*=0.2 R=3 box L=35",
            case(Rule::Specular, 0.2, Radius::Finite(3.0), 1e5, Geometry::Periodic { side: 35.0 }),
        ),
    ];
    for (k, (name, params)) in cases.into_iter().enumerate() {
        let tally = referee_case(name, params, 950 + k as u64, 3, 15_000);
        assert!(tally.collisions > 1_000, "{name}: too few collisions refereed: {}", tally.collisions);
        assert_eq!(tally.corners + tally.exits, 0, "{name}: specular swimmers never slide");
    }
}

/// Runs that end by time, not by an event budget: their last flights end "beyond"
/// the run, and the referee checks those meet no disc before the end (and, on a
/// circle, that the end comes before a full turn).
#[test]
fn flights_past_the_end_of_a_run_meet_no_disc_before_it() {
    let cases = [
        ("short runs, specular n*=0.05 R=inf", case(Rule::Specular, 0.05, Radius::Infinite, 30.0, Geometry::Plane)),
        ("short runs, n*=0.1 R=3", case(Rule::WallFollow, 0.1, Radius::Finite(3.0), 30.0, Geometry::Plane)),
    ];
    for (k, (name, params)) in cases.into_iter().enumerate() {
        // These runs end by time, so each one's counters are checked too.
        let tally = referee_case(name, params, 960 + k as u64, 60, 1_000_000);
        assert!(tally.beyond >= 10, "{name}: too few flights past the end refereed: {}", tally.beyond);
    }
}

/// Delta on discs no corner can cut is uniform on [-Dmax, Dmax], for the default and
/// a narrower Dmax. At the 0.1 % level the Kolmogorov-Smirnov distance of n draws
/// stays below 1.949 / sqrt(n); a Delta drawn on half the range, or a frozen
/// direction other than the impact one, moves it to order 0.1-0.5.
#[test]
fn exit_angles_on_isolated_discs_are_uniform_within_dmax() {
    for (k, frac) in [0.9, 0.5].into_iter().enumerate() {
        let mut params = case(Rule::WallFollow, 0.05, Radius::Finite(2.0), 1e6, Geometry::Plane);
        params.delta_max_frac = frac;
        let mut tally = referee_case(&format!("n*=0.05 R=2 Dmax={frac} pi/2"), params, 970 + k as u64, 4, 40_000);
        let n = tally.isolated_deltas.len();
        assert!(n >= 5_000, "too few slides on isolated discs: {n}");
        let d = ks_distance_from_uniform(&mut tally.isolated_deltas, params.delta_max());
        let critical = 1.949 / (n as f64).sqrt();
        println!("rules: Delta on {n} isolated discs, Dmax = {frac} pi/2: KS distance {d:.4} (critical {critical:.4})");
        assert!(d < critical, "Delta is not uniform on [-Dmax, Dmax]: KS distance {d} >= {critical} over {n} draws");
    }
}
