//! The two event searches of the dynamics, as pure functions of the obstacles:
//! where a free orbit next hits a disc, and where a slide on a disc's wall ends
//! (at its exit angle, or earlier at a corner with a neighbouring disc).

use crate::disorder::{Aabb, NO_OBSTACLE, Obstacle, ObstacleId, ObstacleSource, SlideMemo, floor_i64};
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
    if orbit.curvature == 0.0 {
        walk_line(source, orbit, limit, may_hit, &mut earliest, caged);
        if let Some(b) = earliest.best()
            && orbit.arc_length_at_key(b.0) <= limit
        {
            return hit(b);
        }
    } else if (r + 1.0) * (r + 1.0) <= 0.5 * (h + 2.0) * (h + 2.0) {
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

/// Offers `earliest` every disc a straight flight can meet within `limit` (and
/// others), cell by cell along it: column after column of cells across its major
/// axis (the one it moves along faster), each column's rows those that the strip
/// of half-width 1 around the line crosses there, until no disc of the columns
/// ahead can be met before the earliest contact found. A disc is met at most 1
/// before the foot of its centre on the line, so that is where each column's
/// discs can first be met. Only the cells visited differ from a search in boxes:
/// every disc that can be met first is offered, so the flight ends where it would.
fn walk_line<S: ObstacleSource>(
    source: &mut S,
    orbit: &Orbit,
    limit: f64,
    may_hit: impl Fn(Vec2) -> bool + Copy,
    earliest: &mut Earliest,
    caged: bool,
) {
    let h = source.disorder().cell_size();
    let (p, v) = (orbit.start, orbit.velocity);
    let swap = v.y.abs() > v.x.abs();
    let (pa, pb, va, vb) = if swap { (p.y, p.x, v.y, v.x) } else { (p.x, p.y, v.x, v.y) };
    // Far above the rounding of what follows, which grows with the coordinates.
    let w = 1.0 + 1e-6 + 1e-14 * (pa.abs() + pb.abs());
    // A centre within w of the line has its foot within `ex` of it along the major
    // axis, and lies within `ey` of the line along the other.
    let (ex, ey) = (w * vb.abs(), w * va.abs());
    let slope = vb / va;
    let cell = |u: f64| floor_i64(u / h);
    let step: i64 = if va > 0.0 { 1 } else { -1 };
    // From the column of the centres whose feet lie w behind the start (a disc
    // met at once, or the one just left).
    let mut column = cell(pa - w * va - step as f64 * ex);
    loop {
        let (lo, hi) = (column as f64 * h - ex, (column + 1) as f64 * h + ex);
        let (b0, b1) = (pb + (lo - pa) * slope, pb + (hi - pa) * slope);
        let (r0, r1) = (cell(b0.min(b1) - ey), cell(b0.max(b1) + ey));
        let cells = if swap { (r0, r1, column, column) } else { (column, column, r0, r1) };
        source.visit_cells_where(cells, may_hit, |o: &Obstacle| earliest.consider_as(caged, o));
        // The nearest foot of a centre in the columns ahead.
        let foot = if step > 0 { (column + 1) as f64 * h - ex } else { column as f64 * h + ex };
        let reached = (foot - pa) / va - w;
        if earliest.best().is_some_and(|(key, _)| orbit.arc_length_at_key(key) < reached) || reached > limit {
            return;
        }
        column += step;
    }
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
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub enum SlideEnd {
    /// Leaves the disc at polar direction `at` (unit vector from its centre).
    Exit { at: Vec2 },
    /// Reaches the neighbour `next` first, continuing on it from polar direction `from`.
    /// `via` is the corner's place in the list of the disc slid on: a hint for the
    /// next slide's memo, checked before use, so not part of the state (neither
    /// compared nor saved).
    Corner {
        next: Obstacle,
        from: Vec2,
        #[serde(skip, default = "no_hint")]
        via: u32,
    },
}

fn no_hint() -> u32 {
    u32::MAX
}

impl PartialEq for SlideEnd {
    fn eq(&self, other: &SlideEnd) -> bool {
        match (self, other) {
            (SlideEnd::Exit { at: a }, SlideEnd::Exit { at: b }) => a == b,
            (SlideEnd::Corner { next: n, from: f, .. }, SlideEnd::Corner { next: m, from: g, .. }) => n == m && f == g,
            _ => false,
        }
    }
}

/// The corner a slide starts at: the disc the swimmer came from and the corner's
/// place in that disc's list (a hint; see [`SlideEnd::Corner`]).
#[derive(Clone, Copy, Debug)]
pub struct Arrival {
    pub disc: Obstacle,
    pub via: u32,
}

/// Pseudo-angle `pa` measured counter-clockwise from pseudo-angle `pa_from`, in `[0, 4)`.
#[inline]
fn relative_pa(pa: f64, pa_from: f64) -> f64 {
    let d = pa - pa_from;
    d + if d < 0.0 { 4.0 } else { 0.0 }
}

/// Whether a slide on `disc` from polar direction `from` that ends after `duration`
/// at `end` is one [`find_slide_end`] gives for some arrival and either
/// `allow_immediate`, so that it passes no corner (never enters another disc): a
/// corner end is a corner of the disc, reached after the angle to it with no corner
/// before it, or at once if it lies a roundoff behind `from`; an exit comes after
/// the angle to it, before every corner. A corner a roundoff behind `from` never
/// counts as before (it may lead back to the disc the slide came from). For checking
/// a resumed slide; `Err` says what is wrong.
pub fn check_slide_end<S: ObstacleSource>(
    source: &mut S,
    disc: &Obstacle,
    from: Vec2,
    duration: f64,
    end: &SlideEnd,
) -> Result<(), &'static str> {
    let pa_from = pseudo_angle(from);
    let relative = |pa: f64| relative_pa(pa, pa_from);
    let behind = |pa: f64| pa > 4.0 - BEHIND_TOLERANCE;
    let corners = source.corners(disc);
    let (reach, angle) = match *end {
        SlideEnd::Exit { at } => (relative(pseudo_angle(at)), ccw_angle(from, at)),
        SlideEnd::Corner { next, from: continue_from, .. } => {
            let Some(c) = corners.iter().find(|c| c.next == next && c.continue_from == continue_from) else {
                return Err("ends at a corner that the disc does not have");
            };
            let pa = relative(c.entry_pa);
            if duration == 0.0 && behind(pa) {
                return Ok(());
            }
            (pa, ccw_angle(from, c.entry))
        }
    };
    if duration.to_bits() != angle.to_bits() {
        return Err("lasts another angle than the one to its end");
    }
    // An exit comes strictly before every corner, a corner no later than any other.
    let exit = matches!(end, SlideEnd::Exit { .. });
    let passed = |pa: f64| !behind(pa) && if exit { pa <= reach } else { pa < reach };
    if corners.iter().any(|c| passed(relative(c.entry_pa))) {
        return Err("passes a corner before its end");
    }
    Ok(())
}

/// Where the counter-clockwise slide on `disc`, from polar direction `from`,
/// aiming at polar direction `target`, ends, and after which angle (= time).
/// `arrival` is the corner the slide starts at, if it starts at one: the disc it
/// came from is never taken as "already behind", and the source's memo of what such
/// a slide meets first is used and kept. `allow_immediate` permits a zero-length
/// slide.
/// Long on purpose: the innermost loop of a slide, kept whole so that it inlines into the event loop.
pub fn find_slide_end<S: ObstacleSource>(
    source: &mut S,
    disc: &Obstacle,
    from: Vec2,
    target: Vec2,
    arrival: Option<Arrival>,
    allow_immediate: bool,
) -> (f64, SlideEnd) {
    // Angular order counter-clockwise from `from` is the order of pseudo-angles
    // measured from `pseudo_angle(from)` modulo 4 (the pseudo-angle is a strictly
    // increasing map of the polar angle onto [0, 4)). The slide ends at the first
    // corner in that order (ties to the smaller neighbour id) unless the target comes
    // strictly before it. The first corner does not depend on the target, so for a
    // slide from a corner it is memoised; which corner comes first is unpredictable,
    // so the search selects without branching; exact ties and roundoff contacts
    // behind the start are rare.
    let pa_from = pseudo_angle(from);
    let relative = |pa: f64| relative_pa(pa, pa_from);
    let pa_target = relative(pseudo_angle(target));
    let arrived_from = arrival.map(|a| a.disc.id);
    // The memo is only valid for the slides it was made for: from this corner, with
    // immediate contacts allowed.
    let memo = match arrival {
        Some(a) if allow_immediate => source.slide_memo(&a.disc, a.via, disc.id, from),
        _ => None,
    };
    if let Some((at, m)) = memo
        && m.is_known()
    {
        // Unless the first corner comes no later than the target, an exit: the
        // exact negation of the full search's test below (a NaN target included).
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(m.relative_pa <= pa_target) {
            return (ccw_angle(from, target), SlideEnd::Exit { at: target });
        }
        if let Some(c) = source.corners(disc).get(m.place as usize).copied()
            && c.next.id == m.next
        {
            let duration = if m.duration.is_nan() {
                // The first slide from here to end at this corner (the memo was made
                // by one that exited before it).
                let d = ccw_angle(from, c.entry);
                source.set_slide_memo(at, SlideMemo { duration: d, ..m });
                d
            } else {
                m.duration
            };
            return (duration, SlideEnd::Corner { next: c.next, from: c.continue_from, via: m.place });
        }
    }
    let mut best_pa = f64::INFINITY;
    let mut best: Option<(usize, bool)> = None;
    let corners = source.corners(disc);
    for (i, c) in corners.iter().enumerate() {
        let mut pa = relative(c.entry_pa);
        let mut forced = false;
        if pa > 4.0 - BEHIND_TOLERANCE && Some(c.next.id) != arrived_from && allow_immediate {
            pa = 0.0;
            forced = true;
        }
        if pa == best_pa {
            if best.is_none_or(|(b, _)| c.next.id < corners[b].next.id) {
                best = Some((i, forced));
            }
            continue;
        }
        let earlier = pa < best_pa;
        best_pa = if earlier { pa } else { best_pa };
        best = if earlier { Some((i, forced)) } else { best };
    }
    let first = best.map(|(i, forced)| (i, forced, corners[i]));
    let ends_at_corner = best_pa <= pa_target;
    let (duration, end) = match first {
        Some((i, forced, c)) if ends_at_corner => {
            let duration = if forced { 0.0 } else { ccw_angle(from, c.entry) };
            (duration, SlideEnd::Corner { next: c.next, from: c.continue_from, via: i as u32 })
        }
        _ => (ccw_angle(from, target), SlideEnd::Exit { at: target }),
    };
    if let Some((at, _)) = memo {
        let m = match first {
            Some((i, forced, c)) => SlideMemo {
                relative_pa: best_pa,
                duration: if forced {
                    0.0
                } else if ends_at_corner {
                    duration
                } else {
                    f64::NAN
                },
                place: i as u32,
                next: c.next.id,
            },
            None => SlideMemo { relative_pa: f64::INFINITY, ..SlideMemo::UNKNOWN },
        };
        source.set_slide_memo(at, m);
    }
    (duration, end)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::disorder::{BruteForce, CellCache, Disorder};
    use crate::params::Geometry;
    use crate::seeds::SplitMix64;

    /// The slide's end as the model states it, written plainly on a given corner
    /// list: the first corner counter-clockwise from `from` (a corner a roundoff
    /// behind the start counts as at the start, unless it leads back to the disc
    /// the slide came from or immediate contacts are refused), ties to the smaller
    /// neighbour id; the slide ends there unless the target comes strictly first.
    /// The same arithmetic as the search, so its bits are comparable.
    fn slide_end_by_the_definition(
        corners: &[crate::disorder::Corner],
        from: Vec2,
        target: Vec2,
        arrived_from: Option<ObstacleId>,
        allow_immediate: bool,
    ) -> (f64, Option<(Obstacle, Vec2)>) {
        let pa_from = pseudo_angle(from);
        let relative = |pa: f64| relative_pa(pa, pa_from);
        let first = corners
            .iter()
            .map(|c| {
                let pa = relative(c.entry_pa);
                let behind = pa > 4.0 - BEHIND_TOLERANCE && Some(c.next.id) != arrived_from && allow_immediate;
                (if behind { 0.0 } else { pa }, behind, c)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.2.next.id.cmp(&b.2.next.id)));
        match first {
            Some((pa, behind, c)) if pa <= relative(pseudo_angle(target)) => {
                (if behind { 0.0 } else { ccw_angle(from, c.entry) }, Some((c.next, c.continue_from)))
            }
            _ => (ccw_angle(from, target), None),
        }
    }

    #[test]
    fn a_memoised_slide_ends_where_a_full_search_does() {
        // Slides from every corner of the discs near the origin, each with many exit
        // targets, some exactly at one of the disc's corners (a tie, which goes to
        // the corner), some with immediate contacts refused, and every so often the
        // whole cache evicted (lists rebuilt, memos lost): with the memo hint (the
        // first slide makes the memo, the others use it), with a wrong hint (another
        // of the arrival disc's corners, which the check must refuse), with the hint
        // withheld (a full search), and by the definition. The same duration, bit for
        // bit, and the same end.
        for density in [0.2, 0.4, 0.7] {
            let mut cache = CellCache::new(Disorder::new(42, density, Geometry::Plane));
            let mut rng = SplitMix64::new(3);
            let mut discs = Vec::new();
            cache.visit(Aabb::around(Vec2::new(0.0, 0.0), 8.0), None, |o: &Obstacle| discs.push(*o));
            let (mut slides, mut memo_used, mut ends_at_corner, mut evictions) = (0, 0, 0, 0);
            for a in &discs {
                let arrivals = cache.corners(a).to_vec();
                for (k, c) in arrivals.iter().enumerate() {
                    let (disc, from) = (c.next, c.continue_from);
                    for j in 0..24 {
                        let corners = cache.corners(&disc).to_vec();
                        let target = if j % 4 == 3 && !corners.is_empty() {
                            corners[(j / 4) % corners.len()].entry
                        } else {
                            Vec2::from_angle(TAU * rng.next_f64())
                        };
                        let allow = j % 5 != 4;
                        let known = cache.slide_memo(a, k as u32, disc.id, from).is_some_and(|(_, m)| m.is_known());
                        let reference = slide_end_by_the_definition(&corners, from, target, Some(a.id), allow);
                        let wrong = (k + 1) % arrivals.len();
                        for via in [k as u32, wrong as u32, u32::MAX] {
                            let hint = Arrival { disc: *a, via };
                            let (duration, end) = find_slide_end(&mut cache, &disc, from, target, Some(hint), allow);
                            let what = format!("n* {density}: disc {:?} from corner {k}, hint {via}", a.id);
                            assert_eq!(duration.to_bits(), reference.0.to_bits(), "{what}");
                            match (end, reference.1) {
                                (SlideEnd::Corner { next, from, via }, Some((n, f))) => {
                                    assert_eq!((next, from), (n, f), "{what}");
                                    assert_eq!(cache.corners(&disc).get(via as usize).map(|c| c.next.id), Some(n.id));
                                    ends_at_corner += 1;
                                }
                                (SlideEnd::Exit { at }, None) => assert_eq!(at, target, "{what}"),
                                _ => panic!("{what}: one ends at a corner, the other exits"),
                            }
                        }
                        slides += 1;
                        memo_used += usize::from(known && allow);
                        if slides % 211 == 0 {
                            // Far away: every slot refilled.
                            cache.visit(Aabb::around(Vec2::new(1e4, 0.0), 60.0), None, |_: &Obstacle| {});
                            evictions += 1;
                        }
                    }
                }
            }
            assert!(
                memo_used > slides / 8 && ends_at_corner > slides / 10 && evictions > 10,
                "n* {density}: {memo_used} of {slides} slides used a memo, {ends_at_corner} ended at a corner, {evictions} evictions"
            );
        }
    }

    #[test]
    fn a_memo_made_at_a_roundoff_corner_is_not_used_when_immediate_contacts_are_refused() {
        // Three discs placed by hand: the swimmer slides on P into A, and a third disc
        // Q passes through that corner a roundoff behind it on A, so with immediate
        // contacts allowed the slide on A ends at once at Q (a forced corner, kept in
        // the memo), and refused, it must not. Random discs never make this shape.
        let mut cache = CellCache::new(Disorder::new(1, 1e-12, Geometry::Plane));
        let h = cache.disorder().cell_size();
        let a = Vec2::new(0.5 * h, 0.5 * h);
        let p = a + Vec2::new(1.2, 0.0);
        let [disc_a, disc_p] = cache.replace_cell(0, 0, &[a, p])[..] else { unreachable!() };
        let from = cache.corners(&disc_p).iter().find(|c| c.next.id == disc_a.id).map(|c| c.continue_from);
        let from = from.expect("P overlaps A");
        let epsilon = 2e-11;
        let q = a + Vec2::from_angle(crate::math::atan2(from.y, from.x) - epsilon + libm::acos(0.65)) * 1.3;
        let discs = cache.replace_cell(0, 0, &[a, p, q]);
        let (disc_a, disc_p, disc_q) = (discs[0], discs[1], discs[2]);
        let via = cache.corners(&disc_p).iter().position(|c| c.next.id == disc_a.id).expect("P overlaps A") as u32;
        let corners = cache.corners(&disc_a).to_vec();
        let behind = corners.iter().find(|c| c.next.id == disc_q.id).map(|c| c.entry_pa - pseudo_angle(from));
        assert!(
            behind.is_some_and(|b| b < 0.0 && b > -BEHIND_TOLERANCE),
            "Q's corner is not a roundoff behind: {behind:?}"
        );
        let arrival = Some(Arrival { disc: disc_p, via });
        let mut forced = 0;
        for (k, allow) in [true, false, true, false].into_iter().enumerate() {
            for target in [from.rotate_by(-0.3), from.rotate_by(2.0), from.rotate_by(-2.5)] {
                let reference = slide_end_by_the_definition(&corners, from, target, Some(disc_p.id), allow);
                let (duration, end) = find_slide_end(&mut cache, &disc_a, from, target, arrival, allow);
                let what = format!("slide {k}, immediate contacts allowed: {allow}");
                assert_eq!(duration.to_bits(), reference.0.to_bits(), "{what}");
                match (end, reference.1) {
                    (SlideEnd::Corner { next, from, .. }, Some((n, f))) => assert_eq!((next, from), (n, f), "{what}"),
                    (SlideEnd::Exit { at }, None) => assert_eq!(at, target, "{what}"),
                    _ => panic!("{what}: one ends at a corner, the other exits"),
                }
                if allow {
                    assert_eq!((duration, reference.1.map(|(n, _)| n.id)), (0.0, Some(disc_q.id)), "{what}");
                    forced += 1;
                } else {
                    assert!(duration > 0.0, "{what}: an immediate contact although refused");
                }
            }
        }
        let memo = cache.slide_memo(&disc_p, via, disc_a.id, from).map(|(_, m)| m);
        assert_eq!(memo.map(|m| (m.next, m.duration)), Some((disc_q.id, 0.0)), "the forced corner was not memoised");
        assert_eq!(forced, 6);
    }

    #[test]
    fn a_straight_flight_ends_where_a_search_of_every_disc_says() {
        // Lines from random points (some on a disc's boundary, leaving it, as after an
        // exit or a reflection) in every direction, the axes and diagonals exactly
        // among them, at densities whose cells hold from a fraction of a disc to
        // several: the walk along the cells must find the hit that a search of
        // every disc finds, bit for bit, or none within the horizon when it does not.
        let mut rng = SplitMix64::new(24);
        let (mut hits, mut beyond) = (0, 0);
        for (k, density) in [0.005f64, 0.05, 0.3, 1.2].into_iter().enumerate() {
            // Long enough that almost every flight meets a disc (40 mean free paths).
            let longest = (20.0 / density).min(1000.0);
            let disorder = Disorder::new(70 + k as u64, density, Geometry::Plane);
            let mut cache = CellCache::new(disorder.clone());
            let mut brute = BruteForce::new(disorder, 55.0 + 2.0 * longest);
            let discs = {
                let mut d = Vec::new();
                brute.visit(Aabb::around(Vec2::new(0.0, 0.0), 60.0), None, |o: &Obstacle| d.push(*o));
                d
            };
            for case in 0..3000 {
                let angle = match case % 6 {
                    0 => (case / 6 % 8) as f64 * TAU / 8.0,
                    _ => TAU * rng.next_f64(),
                };
                let velocity = Vec2::from_angle(angle);
                let (start, departed) = if case % 3 == 0 && !discs.is_empty() {
                    // On a disc's boundary, moving out of it.
                    let o = discs[(rng.next_f64() * discs.len() as f64) as usize];
                    let normal = Vec2::from_angle(angle + (rng.next_f64() - 0.5) * 3.0);
                    (o.centre + normal, Some(o.id))
                } else {
                    (Vec2::new(rng.next_f64() * 100.0 - 50.0, rng.next_f64() * 100.0 - 50.0), None)
                };
                if departed.is_none() && !Disorder::is_void(&mut brute, start) {
                    continue;
                }
                let orbit = Orbit::new(start, velocity, 0.0);
                let horizon = if case % 5 == 0 { longest / 20.0 * rng.next_f64() } else { longest };
                let allow = case % 7 != 0;
                let walked = find_free_end(&mut cache, &orbit, departed, horizon, allow);
                // The definition: the earliest contact of all the discs.
                let mut earliest = Earliest::new(&orbit, departed, allow);
                brute.visit(Aabb::around(start, longest + 2.0), None, |o: &Obstacle| earliest.consider_as(false, o));
                let searched = match earliest.best() {
                    Some((key, obstacle)) if orbit.arc_length_at_key(key) <= horizon => {
                        let (point, velocity) = orbit.state_at_key(key);
                        FreeEnd::Hit { obstacle, duration: orbit.arc_length_at_key(key), point, velocity }
                    }
                    _ => FreeEnd::Beyond,
                };
                assert_eq!(walked, searched, "n* {density}, case {case}");
                match walked {
                    FreeEnd::Hit { .. } => hits += 1,
                    _ => beyond += 1,
                }
            }
            assert!(!brute.left_window, "n* {density}: a flight left the brute-force window");
        }
        assert!(hits > 6000 && beyond > 500, "{hits} hits, {beyond} beyond: too few to test anything");
    }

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
