//! One swimmer: its whole state (position, phase, RNG, sampler with all its
//! accumulators, counters) in one serde struct, and the event loop that advances it.
//!
//! Everything the loop needs lives in the struct, and the next event is decided when
//! a segment starts and stored with it, so a tracer serialised at any point
//! (mid-flight, mid-slide) and resumed produces the same bits as one never stopped.
//! The obstacles are not part of the state: they are regenerated from the seed.

use crate::disorder::{Aabb, Disorder, Obstacle, ObstacleId, ObstacleSource};
use crate::dynamics::{Arrival, FreeEnd, SlideEnd, check_slide_end, find_free_end, find_slide_end};
use crate::geometry::Orbit;
use crate::math::{TAU, Time, Vec2};
use crate::observables::{Arc, Sampler};
use crate::params::{Geometry, ParamError, Params, Rule};
use crate::seeds::tracer_rng;
use crate::state_error::StateError;
use rand::RngExt;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

/// The two seeds of a tracer: its disorder realisation and its start and exit angles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Seeds {
    pub disorder: u64,
    pub start: u64,
}

/// Counts over the measurement window `[T0, T0 + T]` (events: since the start).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Every event (collisions, corners, exits) since t = 0.
    pub events: u64,
    pub collisions: u64,
    pub corners: u64,
    /// Time spent sliding on walls.
    pub wall_time: f64,
    /// The tracer ended on an eternal free orbit.
    pub orbiting: bool,
}

impl Counters {
    pub fn ever_collided(&self) -> bool {
        self.collisions > 0
    }
}

/// The piece of trajectory the swimmer is on, and how it ends.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Segment {
    Free { start: Vec2, velocity: Vec2, t0: Time, departed: Option<ObstacleId>, end: FreeEnd },
    Slide { disc: Obstacle, from: Vec2, theta: Vec2, t0: Time, duration: f64, end: SlideEnd },
}

impl Segment {
    /// When the segment's event happens, if ever.
    pub fn end_time(&self) -> Option<Time> {
        match self {
            Segment::Free { t0, end: FreeEnd::Hit { duration, .. }, .. } => Some(t0.add_f64(*duration)),
            Segment::Free { .. } => None,
            Segment::Slide { t0, duration, .. } => Some(t0.add_f64(*duration)),
        }
    }

    pub fn start_time(&self) -> Time {
        match self {
            Segment::Free { t0, .. } | Segment::Slide { t0, .. } => *t0,
        }
    }

    /// The exact position at time `t` within the segment.
    #[inline]
    pub fn position_at(&self, t: Time, curvature: f64) -> Vec2 {
        match self {
            // Past a full turn only on an eternal orbit, sampled at any later time.
            Segment::Free { start, velocity, t0, .. } => {
                Orbit::new(*start, *velocity, curvature).position(t.minus_turns(*t0, curvature))
            }
            Segment::Slide { disc, from, t0, .. } => disc.centre + from.rotate_by(t.minus(*t0)),
        }
    }
}

/// What happened at an event, for observers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum EventKind {
    Collision,
    Corner,
    Exit,
    /// The swimmer starts an eternal free orbit.
    Orbiting,
}

/// Hooks into the event loop (tests check invariants here; production uses
/// [`NoObserver`], which compiles away).
pub trait Observer {
    fn event(&mut self, _t: Time, _at: Vec2, _kind: EventKind, _obstacle: Option<&Obstacle>) {}
    fn sample(&mut self, _t: Time, _at: Vec2) {}
    fn segment(&mut self, _segment: &Segment) {}
}

pub struct NoObserver;
impl Observer for NoObserver {}

/// How far [`Tracer::run`] may go in one call.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RunLimit {
    /// Stop at this simulated time (absolute, including equilibration).
    pub until: Option<f64>,
    /// Stop after this many events.
    pub max_events: Option<u64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunStatus {
    Finished,
    Paused,
}

/// Why a tracer could not be created.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Params(#[from] ParamError),
    #[error("no void point found for the start after {tries} tries at density {density}: lower the density")]
    NoVoid { tries: u32, density: f64 },
}

/// The side of the largest square a start point is searched in, in the plane.
const LARGEST_START_SQUARE: f64 = 1024.0;

/// Most events a resumed tracer may have counted: 2^53, decades of a core's time, so
/// that sums over tracers and tasks stay exact and never overflow.
pub const MAX_EVENTS: u64 = 1 << 53;

/// How far inside a disc a resumed position may lie, near the origin: far above the
/// roundoff of the dynamics there (~1e-11), so that no state a run produces is
/// refused.
const RESUME_TOLERANCE: f64 = 1e-6;
/// And per unit of the position's size: positions are not wrapped, and at |x| ~ 1e10
/// (a ballistic run of T = 1e10) one ulp of a coordinate is 1.9e-6, so a hit point
/// `centre + normal` lies up to about half that inside its disc by roundoff alone.
/// 4e-15 is ~18 ulps: room for the roundoff, and still a check at |x| ~ 1e15 (0.1 of
/// a radius there is 250 times this).
const RESUME_TOLERANCE_PER_SIZE: f64 = 4e-15;

/// Consecutive zero-length events after which roundoff contacts are no longer taken
/// immediately (a guard against cycling at an exact multiple-disc corner).
const ZERO_CHAIN_LIMIT: u32 = 64;

/// One swimmer and everything needed to continue it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tracer {
    params: Params,
    seeds: Seeds,
    time: Time,
    segment: Segment,
    rng: Pcg64,
    sampler: Sampler,
    counters: Counters,
    zero_chain: u32,
    finished: bool,
}

impl Tracer {
    /// The disorder realisation of these parameters and seeds.
    pub fn disorder_for(params: &Params, seeds: &Seeds) -> Disorder {
        Disorder::new(seeds.disorder, params.density, params.geometry)
    }

    /// A tracer at a uniform random void point with a uniform random direction.
    pub fn new<S: ObstacleSource>(params: Params, seeds: Seeds, source: &mut S) -> Result<Tracer, SimError> {
        params.validate()?;
        let mut rng = tracer_rng(seeds.start);
        // In the plane, squares [0, L]^2 of growing side: at high density the first
        // may hold no void at all (at n* = 2 it holds ~0.5 of void area). The first is
        // searched first, so a start point found in it does not depend on the others.
        let squares: &[f64] = match params.geometry {
            Geometry::Plane => &[16.0, 64.0, 256.0, LARGEST_START_SQUARE],
            Geometry::Periodic { side } => &[side],
        };
        const TRIES: u32 = 1_000_000;
        let mut start = None;
        'search: for &size in squares {
            for _ in 0..TRIES {
                let p = Vec2::new(size * rng.random::<f64>(), size * rng.random::<f64>());
                if Disorder::is_void(source, p) {
                    start = Some(p);
                    break 'search;
                }
            }
        }
        let Some(start) = start else {
            return Err(SimError::NoVoid { tries: TRIES * squares.len() as u32, density: params.density });
        };
        let velocity = Vec2::from_angle(TAU * rng.random::<f64>());
        let sampler = Sampler::new(&params, Time::from_f64(params.equilibrate));
        let placeholder = Segment::Free { start, velocity, t0: Time::ZERO, departed: None, end: FreeEnd::Beyond };
        let mut tracer = Tracer {
            params,
            seeds,
            time: Time::ZERO,
            segment: placeholder,
            rng,
            sampler,
            counters: Counters::default(),
            zero_chain: 0,
            finished: false,
        };
        tracer.start_free(source, start, velocity, None, Time::ZERO, &mut NoObserver);
        Ok(tracer)
    }

    pub fn params(&self) -> &Params {
        &self.params
    }
    pub fn seeds(&self) -> &Seeds {
        &self.seeds
    }
    pub fn sampler(&self) -> &Sampler {
        &self.sampler
    }
    pub fn counters(&self) -> &Counters {
        &self.counters
    }
    pub fn segment(&self) -> &Segment {
        &self.segment
    }
    pub fn is_finished(&self) -> bool {
        self.finished
    }
    /// Simulated time reached (including equilibration).
    pub fn time(&self) -> f64 {
        self.time.to_f64()
    }
    /// The clock itself, in double-double ([`Tracer::time`] is it rounded).
    pub fn clock(&self) -> Time {
        self.time
    }
    /// Total simulated time of the run (equilibration + measurement).
    pub fn total_time(&self) -> f64 {
        self.sampler.end().to_f64()
    }
    fn curvature(&self) -> f64 {
        self.params.radius.curvature()
    }

    /// Advances the tracer until it finishes or reaches the limit.
    pub fn run<S: ObstacleSource, O: Observer>(&mut self, source: &mut S, limit: RunLimit, obs: &mut O) -> RunStatus {
        self.sampler.prepare(self.curvature());
        let end = self.sampler.end();
        // A pause at or before the clock (`time() + step` rounds to an f64, which can
        // fall below the double-double clock) is a pause now: never a step back.
        let pause_at = limit.until.map(|u| Time::from_f64(u).max(self.time)).filter(|u| u.lt(end));
        let mut events_left = limit.max_events.unwrap_or(u64::MAX);
        let kappa = self.curvature();
        loop {
            if self.finished {
                return RunStatus::Finished;
            }
            let event_time = self.segment.end_time().filter(|e| e.le(end));
            let arc = Arc { until: event_time, on_wall: matches!(self.segment, Segment::Slide { .. }) };
            // Samples in this segment: before its event (that instant belongs to the
            // next segment), or up to the end of the run if it is the last one.
            while let Some(t) = self.sampler.next_time() {
                let in_segment = match event_time {
                    Some(e) => t.lt(e),
                    None => t.le(end),
                };
                if !in_segment || pause_at.is_some_and(|u| !t.lt(u)) {
                    break;
                }
                let x = self.segment.position_at(t, kappa);
                obs.sample(t, x);
                self.sampler.record(x, arc);
            }
            match (event_time, pause_at) {
                (None, Some(u)) => {
                    self.time = u;
                    return RunStatus::Paused;
                }
                (None, None) => {
                    self.close_wall_time(end);
                    self.time = end;
                    self.finished = true;
                    return RunStatus::Finished;
                }
                (Some(e), Some(u)) if u.le(e) => {
                    self.time = u;
                    return RunStatus::Paused;
                }
                (Some(e), _) => {
                    if events_left == 0 {
                        self.time = e;
                        return RunStatus::Paused;
                    }
                    events_left -= 1;
                    self.time = e;
                    self.transition(source, e, obs);
                }
            }
        }
    }

    /// Adds the overlap of the current slide with the measurement window.
    fn close_wall_time(&mut self, until: Time) {
        if let Segment::Slide { t0, .. } = self.segment {
            let from = if t0.lt(Time::from_f64(self.params.equilibrate)) {
                Time::from_f64(self.params.equilibrate)
            } else {
                t0
            };
            if from.lt(until) {
                self.counters.wall_time += until.minus(from);
            }
        }
    }

    fn in_window(&self, t: Time) -> bool {
        Time::from_f64(self.params.equilibrate).le(t)
    }

    fn transition<S: ObstacleSource, O: Observer>(&mut self, source: &mut S, e: Time, obs: &mut O) {
        self.counters.events += 1;
        let counted = self.in_window(e);
        match self.segment {
            Segment::Free { end: FreeEnd::Hit { obstacle, point, velocity, .. }, .. } => {
                if counted {
                    self.counters.collisions += 1;
                }
                obs.event(e, point, EventKind::Collision, Some(&obstacle));
                let normal = (point - obstacle.centre).normalized();
                match self.params.rule {
                    Rule::WallFollow => self.start_slide(source, obstacle, normal, velocity, None, e, obs),
                    Rule::Specular => {
                        let reflected = (velocity - normal * (2.0 * velocity.dot(normal))).normalized();
                        self.start_free(source, point, reflected, Some(obstacle.id), e, obs);
                    }
                }
            }
            Segment::Free { .. } => {}
            Segment::Slide { disc, theta, end, .. } => {
                self.close_wall_time(e);
                match end {
                    SlideEnd::Exit { at } => {
                        let point = disc.centre + at;
                        obs.event(e, point, EventKind::Exit, Some(&disc));
                        self.start_free(source, point, theta, Some(disc.id), e, obs);
                    }
                    SlideEnd::Corner { next, from, via } => {
                        if counted {
                            self.counters.corners += 1;
                        }
                        obs.event(e, next.centre + from, EventKind::Corner, Some(&next));
                        self.start_slide(source, next, from, theta, Some(Arrival { disc, via }), e, obs);
                    }
                }
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn start_slide<S: ObstacleSource, O: Observer>(
        &mut self,
        source: &mut S,
        disc: Obstacle,
        from: Vec2,
        theta: Vec2,
        arrival: Option<Arrival>,
        t0: Time,
        obs: &mut O,
    ) {
        let delta = self.params.delta_max() * (2.0 * self.rng.random::<f64>() - 1.0);
        let target = theta.rotate_by(-delta);
        let allow = self.zero_chain < ZERO_CHAIN_LIMIT;
        let (duration, end) = find_slide_end(source, &disc, from, target, arrival, allow);
        self.note_length(duration);
        self.segment = Segment::Slide { disc, from, theta, t0, duration, end };
        obs.segment(&self.segment);
    }

    fn start_free<S: ObstacleSource, O: Observer>(
        &mut self,
        source: &mut S,
        start: Vec2,
        velocity: Vec2,
        departed: Option<ObstacleId>,
        t0: Time,
        obs: &mut O,
    ) {
        let orbit = Orbit::new(start, velocity, self.curvature());
        let horizon = self.sampler.end().minus(t0);
        let allow = self.zero_chain < ZERO_CHAIN_LIMIT;
        let end = find_free_end(source, &orbit, departed, horizon, allow);
        if let FreeEnd::Hit { duration, .. } = end {
            self.note_length(duration);
        }
        self.segment = Segment::Free { start, velocity, t0, departed, end };
        obs.segment(&self.segment);
        if end == FreeEnd::Orbiting {
            obs.event(t0, start, EventKind::Orbiting, None);
            self.counters.orbiting = true;
            let kappa = self.curvature();
            let segment = self.segment;
            self.sampler.finish_on_orbit(t0, |t| segment.position_at(t, kappa));
            self.time = self.sampler.end();
            self.finished = true;
        }
    }

    fn note_length(&mut self, duration: f64) {
        if duration == 0.0 { self.zero_chain += 1 } else { self.zero_chain = 0 }
    }

    /// Checks a deserialised tracer (a checkpoint's) before it is resumed or its sums
    /// are merged, against `source`, the obstacles of its own disorder: its
    /// parameters are valid; its times are ordered (`0 <= segment start <= time <=
    /// its event`, within the run) and its positions within reach of a start at unit
    /// speed; its counters possible; its sampler consistent with the parameters and
    /// with itself ([`Sampler`]'s check); and, unless it has finished, its segment
    /// is one the dynamics gives from where it starts: a flight's end is the first
    /// contact found again from its start, direction and departed disc, and a slide
    /// is on an existing disc, starts outside the others and passes no corner. So a
    /// tracer that passes resumes without panicking or running away, and never goes
    /// inside a disc. Cheap: O(lags) and one event search, outside the event loop.
    /// Long on purpose: one flat list of independent checks, each a few lines, read top to bottom.
    pub fn validate<S: ObstacleSource>(&self, source: &mut S) -> Result<(), StateError> {
        self.params.validate().map_err(|e| StateError::new("params", e.to_string()))?;
        if *source.disorder() != Tracer::disorder_for(&self.params, &self.seeds) {
            return Err(StateError::new("seeds", "are not those of the obstacles it is checked against"));
        }
        let end = self.sampler.end();
        let in_run = |t: Time| valid_time(t) && Time::ZERO.le(t) && t.le(end);
        if !in_run(self.time) {
            return Err(StateError::new("time", "is not a time within the run"));
        }
        // Unit speed from a start in [0, L]^2: each coordinate within L + t.
        let reach = |t: Time| {
            let start = match self.params.geometry {
                Geometry::Plane => LARGEST_START_SQUARE,
                Geometry::Periodic { side } => side,
            };
            (start + t.to_f64()) * (1.0 + 1e-9) + 2.0
        };
        self.sampler.check(&self.params, self.time, reach(self.time))?;
        let c = &self.counters;
        let window = (self.time.to_f64() - self.params.equilibrate).max(0.0);
        if c.events > MAX_EVENTS || c.collisions.saturating_add(c.corners) > c.events {
            return Err(StateError::new("counters", "count more collisions and corners than events, or over 2^53"));
        }
        if !(c.wall_time >= 0.0 && c.wall_time <= 2.0 * window + 1.0) {
            return Err(StateError::new("counters.wall_time", "exceeds the time measured"));
        }
        if u64::from(self.zero_chain) > c.events + 1 {
            return Err(StateError::new("zero_chain", "counts more zero-length events than there were events"));
        }
        if self.finished {
            if !(self.time == end && self.sampler.is_finished()) {
                return Err(StateError::new("finished", "is set before the end of the run"));
            }
            // Never run again: its segment no longer matters.
            return Ok(());
        }
        // (Its sampler may have taken its last sample: bursts B apart need not end at T.)
        if c.orbiting {
            return Err(StateError::new("finished", "is not set although the tracer orbits for ever"));
        }
        let t0 = self.segment.start_time();
        if !(in_run(t0) && t0.le(self.time)) {
            return Err(StateError::new("segment.t0", "is not a time of the run before the tracer's"));
        }
        if let Some(e) = self.segment.end_time()
            && !(valid_time(e) && (end.lt(e) || self.time.le(e)))
        {
            return Err(StateError::new("segment", "ends before the tracer's time"));
        }
        let within = |field: &str, p: Vec2, most: f64| {
            if p.x.abs() <= most && p.y.abs() <= most {
                Ok(())
            } else {
                Err(StateError::new(field, "is a position the tracer cannot have reached"))
            }
        };
        let unit = |field: &str, v: Vec2| {
            if (v.norm2() - 1.0).abs() <= 1e-9 { Ok(()) } else { Err(StateError::new(field, "is not a unit vector")) }
        };
        match self.segment {
            Segment::Free { start, velocity, t0, departed, end: free_end } => {
                within("segment.start", start, reach(t0))?;
                unit("segment.velocity", velocity)?;
                outside_discs(source, start, None).map_err(|d| StateError::new("segment.start", d))?;
                if free_end == FreeEnd::Orbiting {
                    return Err(StateError::new("segment.end", "is an eternal orbit, but the tracer has not finished"));
                }
                let orbit = Orbit::new(start, velocity, self.curvature());
                let horizon = end.minus(t0);
                // Immediate contacts were allowed or not, as the zero-length chain
                // before this flight (not kept) was.
                if ![true, false]
                    .iter()
                    .any(|&allow| find_free_end(source, &orbit, departed, horizon, allow) == free_end)
                {
                    return Err(StateError::new("segment.end", "is not where this flight first meets a disc"));
                }
            }
            Segment::Slide { disc, from, theta, t0, duration, end: slide_end } => {
                if self.params.rule != Rule::WallFollow {
                    return Err(StateError::new("segment", "is a slide, but the rule is specular"));
                }
                within("segment.disc.centre", disc.centre, reach(t0) + 1.0)?;
                let mut exists = false;
                source.visit(Aabb::around(disc.centre, 1e-9), None, |o: &Obstacle| exists |= *o == disc);
                if !exists {
                    return Err(StateError::new("segment.disc", "is not a disc of the tracer's disorder"));
                }
                unit("segment.from", from)?;
                unit("segment.theta", theta)?;
                let on_wall = disc.centre + from;
                outside_discs(source, on_wall, Some(disc.id)).map_err(|d| StateError::new("segment.from", d))?;
                check_slide_end(source, &disc, from, duration, &slide_end)
                    .map_err(|why| StateError::new("segment.end", why))?;
                if let SlideEnd::Exit { at } = slide_end
                    && at.dot(theta) < crate::math::sin_cos(self.params.delta_max()).1 - 1e-9
                {
                    return Err(StateError::new("segment.end", "exits further than Dmax from the impact direction"));
                }
            }
        }
        Ok(())
    }

    /// The position now (at [`Tracer::time`]).
    pub fn position(&self) -> Vec2 {
        self.segment.position_at(self.time, self.curvature())
    }

    /// Bytes of the tracer's own state (without the obstacle cache).
    pub fn memory_bytes(&self) -> usize {
        let histograms: usize =
            [&self.sampler.ea, &self.sampler.ta].iter().filter_map(|a| a.hist.as_ref()).map(|h| h.heap_bytes()).sum();
        std::mem::size_of::<Tracer>()
            + self.sampler.stored_positions() * std::mem::size_of::<Vec2>()
            + self.sampler.ea.taus.len() * 2 * 64
            + histograms
    }
}

/// A finite double-double time in normal form (its low part below half an ulp of the high).
fn valid_time(t: Time) -> bool {
    t.hi.is_finite() && t.lo.is_finite() && t.hi + t.lo == t.hi
}

/// `Ok` if `p` lies outside every disc but `except`, up to [`RESUME_TOLERANCE`] and
/// [`RESUME_TOLERANCE_PER_SIZE`] of `p`'s size.
fn outside_discs<S: ObstacleSource>(source: &mut S, p: Vec2, except: Option<ObstacleId>) -> Result<(), &'static str> {
    let tolerance = RESUME_TOLERANCE + RESUME_TOLERANCE_PER_SIZE * p.x.abs().max(p.y.abs());
    if clearance_except(source, p, except) < -tolerance { Err("lies inside a disc") } else { Ok(()) }
}

/// The minimum over nearby discs of (distance to centre - 1) at `p`: negative means
/// inside a disc. For invariant checks.
pub fn clearance<S: ObstacleSource>(source: &mut S, p: Vec2) -> f64 {
    clearance_except(source, p, None)
}

/// [`clearance`] over the nearby discs but `except` (the one a slide is on).
fn clearance_except<S: ObstacleSource>(source: &mut S, p: Vec2, except: Option<ObstacleId>) -> f64 {
    let mut worst = f64::INFINITY;
    source.visit(Aabb::around(p, 1.5), None, &mut |o: &Obstacle| {
        if Some(o.id) != except {
            worst = worst.min((o.centre - p).norm() - 1.0);
        }
    });
    worst
}
