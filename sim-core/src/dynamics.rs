//! The two event searches of the dynamics, as pure functions of the obstacles:
//! where a free orbit next hits a disc, and where a slide on a disc's wall ends
//! (at its exit angle, or earlier at a corner with a neighbouring disc).

use crate::disorder::{Aabb, Corner, NO_OBSTACLE, Obstacle, ObstacleId, ObstacleSource};
use crate::geometry::{Approach, Orbit};
use crate::math::{TAU, Vec2, ccw_angle, pseudo_angle};
use serde::{Deserialize, Serialize};

/// How a free orbit ends.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum FreeEnd {
    /// It reaches a disc after `duration`, at `point`, moving along `velocity`.
    Hit { obstacle: Obstacle, duration: f64, point: Vec2, velocity: Vec2 },
    /// It is a full circle that meets no disc: orbited for ever.
    Orbiting,
    /// No disc is met before the search horizon (the end of the run).
    Beyond,
}

/// Pseudo-angle tolerance: a neighbour whose entry corner lies this little *behind*
/// the current wall point contains it up to roundoff, so the corner is taken now.
const BEHIND_TOLERANCE: f64 = 1e-10;

/// The first disc hit by `orbit` within `horizon` (arc length), searching in chunks
/// of arc so that long flights only ever look at cells near their path. `departed`
/// is the disc the orbit starts on; `allow_immediate` permits a contact at the very
/// start (a start point inside a disc by roundoff).
pub fn find_free_end<S: ObstacleSource>(
    source: &mut S,
    orbit: &Orbit,
    departed: Option<ObstacleId>,
    horizon: f64,
    allow_immediate: bool,
) -> FreeEnd {
    // Cheap necessary conditions for a hit, before the exact test, with a relative
    // margin far above the rounding of either: a circle only meets discs whose centres
    // lie in the annulus R - 1 <= |O - C| <= R + 1 around its centre C; a line only
    // those within distance 1 of it, and not behind its start. Both tests are false
    // for a NaN centre, as `visit_where` requires, and use `&` so as not to branch.
    if orbit.curvature > 0.0 {
        let r = orbit.radius();
        let outer = (r + 1.0) * (r + 1.0) * (1.0 + 1e-9);
        let inner = if r > 1.0 { (r - 1.0) * (r - 1.0) * (1.0 - 1e-9) } else { f64::NEG_INFINITY };
        let centre = orbit.centre();
        search_free_end(source, orbit, departed, horizon, allow_immediate, |o: Vec2| {
            let d2 = (o - centre).norm2();
            (d2 <= outer) & (d2 >= inner)
        })
    } else {
        let (start, v) = (orbit.start, orbit.velocity);
        search_free_end(source, orbit, departed, horizon, allow_immediate, |o: Vec2| {
            let q = o - start;
            (q.cross(v).abs() <= 1.0 + 1e-9) & (q.dot(v) >= -1.0 - 1e-9)
        })
    }
}

fn search_free_end<S: ObstacleSource>(
    source: &mut S,
    orbit: &Orbit,
    departed: Option<ObstacleId>,
    horizon: f64,
    allow_immediate: bool,
    may_hit: impl Fn(Vec2) -> bool + Copy,
) -> FreeEnd {
    let full_turn = if orbit.curvature > 0.0 { TAU * orbit.radius() } else { f64::INFINITY };
    if source.disorder().is_empty() {
        return if full_turn <= horizon { FreeEnd::Orbiting } else { FreeEnd::Beyond };
    }
    let limit = full_turn.min(horizon);
    let mut earliest = Earliest::new(orbit, departed, allow_immediate);
    let caged = source.caged();
    let hit = |best: (f64, Obstacle)| {
        let (key, obstacle) = best;
        let (point, velocity) = orbit.state_at_key(key);
        FreeEnd::Hit { obstacle, duration: orbit.arc_length_at_key(key), point, velocity }
    };
    let h = source.disorder().cell_size();
    let r = orbit.radius();
    if (r + 1.0) * (r + 1.0) <= 0.5 * (h + 2.0) * (h + 2.0) {
        // A small circle: one box around all of it costs less than two chunks.
        source.visit_where(Aabb::around(orbit.centre(), r + 1.0 + 1e-9), None, may_hit, |o: &Obstacle| {
            earliest.consider_as(caged, o)
        });
        if let Some(b) = earliest.best()
            && orbit.arc_length_at_key(b.0) <= limit
        {
            return hit(b);
        }
    } else {
        let chunk = h;
        let mut s_from = 0.0;
        let mut seen: Option<Aabb> = None;
        loop {
            let s_to = (s_from + chunk).min(limit);
            let middle = orbit.position(0.5 * (s_from + s_to));
            let region = Aabb::around(middle, 0.5 * (s_to - s_from) + 1.0 + 1e-9);
            source.visit_where(region, seen, may_hit, |o: &Obstacle| earliest.consider_as(caged, o));
            if let Some(b) = earliest.best()
                && orbit.arc_length_at_key(b.0) <= s_to
            {
                return hit(b);
            }
            if s_to >= limit {
                break;
            }
            s_from = s_to;
            seen = Some(region);
        }
    }
    if full_turn <= horizon { FreeEnd::Orbiting } else { FreeEnd::Beyond }
}

/// The earliest contact of an orbit among the discs considered so far. Written
/// without branches on the data (which disc is the departed one, which key is
/// smaller), which the branch predictor cannot guess; exact ties are rare and
/// take a branch.
struct Earliest<'a> {
    orbit: &'a Orbit,
    departed: Option<ObstacleId>,
    allow_immediate: bool,
    key: f64,
    disc: Obstacle,
    found: bool,
}

impl<'a> Earliest<'a> {
    fn new(orbit: &'a Orbit, departed: Option<ObstacleId>, allow_immediate: bool) -> Self {
        Earliest { orbit, departed, allow_immediate, key: f64::INFINITY, disc: NO_OBSTACLE, found: false }
    }

    #[inline(always)]
    fn consider(&mut self, o: &Obstacle) {
        let is_departed = match self.departed {
            Some(d) => (o.id.cell_x == d.cell_x) & (o.id.cell_y == d.cell_y) & (o.id.index == d.index),
            None => false,
        };
        let mut key = self.orbit.contact_key_or_nan(o.centre, is_departed);
        if !self.allow_immediate {
            key = if key == f64::NEG_INFINITY { f64::NAN } else { key };
        }
        if self.found && key == self.key {
            if o.id < self.disc.id {
                self.disc = *o;
            }
            return;
        }
        // NaN (no contact) is never better; before the first contact any key is.
        let better = (key < self.key) | (!self.found & !key.is_nan());
        self.found |= better;
        self.key = self.key.min(key);
        self.disc = if better { *o } else { self.disc };
    }

    /// [`Earliest::consider`] by branches, for a tracer in a cage, where they are
    /// predicted and this does less work: the same result.
    #[inline(always)]
    fn consider_by_cases(&mut self, o: &Obstacle) {
        let approach = if Some(o.id) == self.departed { Approach::Departed } else { Approach::Fresh };
        if let Some(key) = self.orbit.contact_key_by_cases(o.centre, approach) {
            if key == f64::NEG_INFINITY && !self.allow_immediate {
                return;
            }
            if !self.found || key < self.key || (key == self.key && o.id < self.disc.id) {
                (self.key, self.disc, self.found) = (key, *o, true);
            }
        }
    }

    #[inline(always)]
    fn consider_as(&mut self, caged: bool, o: &Obstacle) {
        if caged { self.consider_by_cases(o) } else { self.consider(o) }
    }

    fn best(&self) -> Option<(f64, Obstacle)> {
        self.found.then_some((self.key, self.disc))
    }
}

/// How a slide on a wall ends.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum SlideEnd {
    /// Leaves the disc at polar direction `at` (unit vector from its centre).
    Exit { at: Vec2 },
    /// Reaches the neighbour `next` first, continuing on it from polar direction `from`.
    Corner { next: Obstacle, from: Vec2 },
}

/// Where the counter-clockwise slide on `disc`, from polar direction `from`,
/// aiming at polar direction `target`, ends, and after which angle (= time).
/// `arrived_from` is the disc the slide came from at a corner, which is never taken
/// as "already behind". `allow_immediate` permits a zero-length slide.
pub fn find_slide_end<S: ObstacleSource>(
    source: &mut S,
    disc: &Obstacle,
    from: Vec2,
    target: Vec2,
    arrived_from: Option<ObstacleId>,
    allow_immediate: bool,
) -> (f64, SlideEnd) {
    // Angular order counter-clockwise from `from` is the order of pseudo-angles
    // measured from `pseudo_angle(from)` modulo 4 (the pseudo-angle is a strictly
    // increasing map of the polar angle onto [0, 4)). Which corner comes first is
    // data-dependent and unpredictable, so the common path selects without
    // branching; exact ties and roundoff contacts behind the start are rare.
    let pa_from = pseudo_angle(from);
    let relative = |pa: f64| {
        let d = pa - pa_from;
        d + if d < 0.0 { 4.0 } else { 0.0 }
    };
    let mut best_pa = relative(pseudo_angle(target));
    let mut best: Option<(&Corner, bool)> = None;
    for c in source.corners(disc) {
        let mut pa = relative(c.entry_pa);
        let mut forced = false;
        if pa > 4.0 - BEHIND_TOLERANCE && Some(c.next.id) != arrived_from && allow_immediate {
            pa = 0.0;
            forced = true;
        }
        if pa == best_pa {
            if best.is_none_or(|(b, _)| c.next.id < b.next.id) {
                best = Some((c, forced));
            }
            continue;
        }
        let earlier = pa < best_pa;
        best_pa = if earlier { pa } else { best_pa };
        best = if earlier { Some((c, forced)) } else { best };
    }
    match best {
        Some((c, forced)) => {
            let duration = if forced { 0.0 } else { ccw_angle(from, c.entry) };
            (duration, SlideEnd::Corner { next: c.next, from: c.continue_from })
        }
        None => (ccw_angle(from, target), SlideEnd::Exit { at: target }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seeds::SplitMix64;

    #[test]
    fn both_ways_of_keeping_the_earliest_contact_agree() {
        // Random orbits among random discs, some containing the start (immediate
        // contacts), the departed disc among them, and exact twins (equal keys,
        // decided by id): the branch-free and the branching search must keep the
        // same key, bit for bit, and the same disc.
        let mut rng = SplitMix64::new(99);
        let mut uniform = |lo: f64, hi: f64| lo + (hi - lo) * rng.next_f64();
        let (mut hits, mut ties) = (0, 0);
        for case in 0..20_000u32 {
            let kappa = if case % 4 == 0 { 0.0 } else { uniform(0.05, 3.0) };
            let orbit = Orbit::new(Vec2::new(0.0, 0.0), Vec2::from_angle(uniform(0.0, TAU)), kappa);
            let mut discs: Vec<Obstacle> = (0..uniform(1.0, 12.0) as u32)
                .map(|index| {
                    let centre = Vec2::from_angle(uniform(0.0, TAU)) * uniform(0.0, 4.0);
                    Obstacle { centre, id: ObstacleId { cell_x: (index % 3) as i32, cell_y: 0, index } }
                })
                .collect();
            if case % 5 == 0 {
                let twin = Obstacle { id: ObstacleId { index: 100, ..discs[0].id }, ..discs[0] };
                discs.insert(0, twin);
                ties += 1;
            }
            let departed = (case % 3 == 0).then(|| discs[discs.len() - 1].id);
            for allow_immediate in [true, false] {
                let mut branch_free = Earliest::new(&orbit, departed, allow_immediate);
                let mut by_cases = Earliest::new(&orbit, departed, allow_immediate);
                for o in &discs {
                    branch_free.consider_as(false, o);
                    by_cases.consider_as(true, o);
                }
                let (a, b) = (branch_free.best(), by_cases.best());
                assert_eq!(a.map(|(k, o)| (k.to_bits(), o.id)), b.map(|(k, o)| (k.to_bits(), o.id)), "case {case}");
                hits += usize::from(a.is_some());
            }
        }
        assert!(hits > 10_000 && ties > 1000, "too few contacts ({hits}) or ties ({ties}) to test anything");
    }
}
