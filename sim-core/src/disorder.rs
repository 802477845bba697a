//! The random obstacles: a Poisson process of unit discs generated procedurally,
//! cell by cell, from `(disorder seed, cell index)`.
//!
//! The obstacle set is a pure function of the seed (and the density and geometry),
//! never stored: a checkpoint does not carry it and a resumed tracer regenerates
//! exactly the same discs. Two geometries share the code: the infinite plane, and a
//! periodic square box of side `L` whose images are translated copies (an image of a
//! canonical cell gets its own [`ObstacleId`], so the dynamics never needs to know
//! about wrapping, and positions stay unwrapped for the MSD).
//!
//! Queries go through [`ObstacleSource`]. [`CellCache`] is the fast one: a bounded,
//! direct-mapped cache of generated cells; since a cell's content is a pure function
//! of its index, the cache can only change speed, never a result. [`BruteForce`]
//! scans every obstacle and exists to prove that claim in tests.

use crate::geometry::corner;
use crate::math::{Vec2, exp, pseudo_angle};
use crate::params::Geometry;
use crate::seeds::SplitMix64;
use serde::{Deserialize, Serialize};

/// The name of one disc: the (unwrapped) generation cell it belongs to and its index
/// there. Ordered, so exact ties between events are broken the same way everywhere.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ObstacleId {
    pub cell_x: i32,
    pub cell_y: i32,
    pub index: u32,
}

/// One unit disc.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    pub centre: Vec2,
    pub id: ObstacleId,
}

/// What fills the unused inline places of a cache slot: a disc at a NaN centre,
/// which every `keep` test of [`ObstacleSource::visit_where`] rejects, so that a
/// cell's inline discs are tested in a loop of fixed length without branches. Also
/// the placeholder of any "no disc yet".
pub(crate) const NO_OBSTACLE: Obstacle =
    Obstacle { centre: Vec2 { x: f64::NAN, y: f64::NAN }, id: ObstacleId { cell_x: 0, cell_y: 0, index: 0 } };

/// An axis-aligned box `[lo, hi]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub lo: Vec2,
    pub hi: Vec2,
}

impl Aabb {
    pub fn around(centre: Vec2, half: f64) -> Aabb {
        Aabb { lo: Vec2::new(centre.x - half, centre.y - half), hi: Vec2::new(centre.x + half, centre.y + half) }
    }
    #[inline]
    pub fn contains(&self, p: Vec2) -> bool {
        p.x >= self.lo.x && p.x <= self.hi.x && p.y >= self.lo.y && p.y <= self.hi.y
    }
}

/// The generator of one disorder realisation.
#[derive(Clone, Debug, PartialEq)]
pub struct Disorder {
    seed: u64,
    density: f64,
    cell_size: f64,
    /// Periodic box: (side L, cells per side).
    periodic: Option<(f64, i64)>,
    mean_per_cell: f64,
    /// The Poisson CDF of a cell's count (see [`poisson_cdf`]).
    count_cdf: Vec<f64>,
}

/// Side of a generation cell in the plane. At least 2 (so the neighbours of a disc,
/// within distance 2, lie in at most 3x3 cells) and large enough at low density that
/// a cell holds about two discs, which keeps long free flights cheap to search.
pub fn plane_cell_size(density: f64) -> f64 {
    if density > 0.0 { (2.0 / density).sqrt().clamp(2.0, 1e4) } else { 2.0 }
}

impl Disorder {
    pub fn new(seed: u64, density: f64, geometry: Geometry) -> Disorder {
        let (cell_size, periodic) = match geometry {
            Geometry::Plane => (plane_cell_size(density), None),
            Geometry::Periodic { side } => {
                let cells = ((side / plane_cell_size(density)).floor() as i64).max(1);
                (side / cells as f64, Some((side, cells)))
            }
        };
        let mean_per_cell = density * cell_size * cell_size;
        Disorder { seed, density, cell_size, periodic, mean_per_cell, count_cdf: poisson_cdf(mean_per_cell) }
    }

    pub fn density(&self) -> f64 {
        self.density
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
    pub fn cell_size(&self) -> f64 {
        self.cell_size
    }
    pub fn is_empty(&self) -> bool {
        self.density == 0.0
    }
    /// The periodic box side, if any.
    pub fn box_side(&self) -> Option<f64> {
        self.periodic.map(|(l, _)| l)
    }

    /// The generation cell containing a point (unwrapped index).
    #[inline]
    pub fn cell_of(&self, p: Vec2) -> (i64, i64) {
        (floor_i64(p.x / self.cell_size), floor_i64(p.y / self.cell_size))
    }

    /// The discs of canonical cell `(cx, cy)` (inside the box, or any plane cell), in
    /// generation order: count ~ Poisson(n* h^2) by inversion, then uniform positions.
    pub fn generate_canonical(&self, cx: i64, cy: i64, mut emit: impl FnMut(u32, Vec2)) {
        let mut rng = SplitMix64::for_cell(self.seed, cx, cy);
        let count = if self.count_cdf.is_empty() { 0 } else { poisson_count(&self.count_cdf, rng.next_f64()) };
        let h = self.cell_size;
        for k in 0..count {
            let ux = rng.next_f64();
            let uy = rng.next_f64();
            emit(k, Vec2::new((cx as f64 + ux) * h, (cy as f64 + uy) * h));
        }
    }

    /// Maps an unwrapped cell to its canonical cell and image offset (in box sides).
    #[inline]
    pub fn canonical_cell(&self, x: i64, y: i64) -> ((i64, i64), (i64, i64)) {
        match self.periodic {
            None => ((x, y), (0, 0)),
            Some((_, n)) => ((x.rem_euclid(n), y.rem_euclid(n)), (x.div_euclid(n), y.div_euclid(n))),
        }
    }

    /// The disc of an image: a canonical disc translated by whole box sides. Both
    /// sources build images through this one function, so their positions agree bit
    /// for bit.
    #[inline]
    pub fn image(&self, canonical: Vec2, canonical_cell: (i64, i64), wrap: (i64, i64), index: u32) -> Obstacle {
        let (side, n) = self.periodic.unwrap_or((0.0, 0));
        let centre = Vec2::new(canonical.x + wrap.0 as f64 * side, canonical.y + wrap.1 as f64 * side);
        let id = ObstacleId {
            cell_x: clamp_i32(canonical_cell.0 + wrap.0 * n),
            cell_y: clamp_i32(canonical_cell.1 + wrap.1 * n),
            index,
        };
        Obstacle { centre, id }
    }

    /// All discs of an unwrapped cell.
    pub fn generate_cell(&self, x: i64, y: i64, mut emit: impl FnMut(Obstacle)) {
        let (canon, wrap) = self.canonical_cell(x, y);
        self.generate_canonical(canon.0, canon.1, |k, c| emit(self.image(c, canon, wrap, k)));
    }

    /// Whether a point is in the void (outside every disc).
    pub fn is_void<S: ObstacleSource>(source: &mut S, p: Vec2) -> bool {
        let mut free = true;
        source.visit(Aabb::around(p, 1.0 + 1e-9), None, &mut |o: &Obstacle| {
            if (o.centre - p).norm2() < 1.0 {
                free = false;
            }
        });
        free
    }
}

/// `v.floor() as i64`, without the libm call that `floor` is on baseline x86-64
/// (no SSE4.1): the same value for every input (saturating, NaN to 0).
#[inline]
pub fn floor_i64(v: f64) -> i64 {
    let i = v as i64;
    if (i as f64) > v { i.saturating_sub(1) } else { i }
}

#[inline]
fn clamp_i32(v: i64) -> i32 {
    v.clamp(i32::MIN as i64, i32::MAX as i64) as i32
}

/// The CDF of a Poisson count of mean `mean` at 0, 1, 2, ..., summed as inversion
/// does (`p_0 = e^-mean`, `p_k = p_{k-1} mean / k`), up to the first `p_k` that
/// underflows to 0 (or k = 10^4); empty for a mean of 0. Tabled once per disorder,
/// so that a cell's count costs a few comparisons instead of a division per step.
fn poisson_cdf(mean: f64) -> Vec<f64> {
    if mean <= 0.0 {
        return Vec::new();
    }
    let mut p = exp(-mean);
    let mut cdf = p;
    let mut table = vec![cdf];
    for k in 1..=10_000u32 {
        p *= mean / k as f64;
        cdf += p;
        table.push(cdf);
        if p == 0.0 {
            break;
        }
    }
    table
}

/// A Poisson count by inversion of a uniform `u` in `[0, 1)` (means here are at most
/// a few tens): the first `k` whose CDF reaches `u`, or the table's last (reachable
/// only by roundoff in the far tail).
#[inline]
fn poisson_count(cdf: &[f64], u: f64) -> u32 {
    let last = cdf.len() - 1;
    let mut k = 0;
    while k < last && u > cdf[k] {
        k += 1;
    }
    k as u32
}

/// Where a counter-clockwise slide on a disc meets an overlapping neighbour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    pub next: Obstacle,
    /// The corner as a unit vector from the disc's centre.
    pub entry: Vec2,
    /// The same point as a unit vector from the neighbour's centre.
    pub continue_from: Vec2,
    /// `pseudo_angle(entry)`, so that a slide orders its corners without
    /// recomputing it.
    pub entry_pa: f64,
}

/// What a slide that starts at a corner finds first, whatever its exit angle: the
/// first corner counter-clockwise from there on the disc slid on. The slide's only
/// other outcome is an exit before it, so with this memo a slide from a corner that
/// was met before needs neither the disc's corner list nor, when it ends at that
/// corner again, an `atan2`. Kept with the corner the slide starts at, which is
/// checked to be the slide's start before the memo is used (see
/// [`ObstacleSource::slide_memo`]); a cache, which never changes a result.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlideMemo {
    /// The first corner's pseudo-angle relative to the slide's start, as
    /// `find_slide_end` measures it (infinite for no corner, NaN while unknown).
    pub relative_pa: f64,
    /// The slide's duration when it ends at that corner; NaN until one has.
    pub duration: f64,
    /// The first corner's place in the list of the disc slid on, and its neighbour,
    /// which checks the place.
    pub place: u32,
    pub next: ObstacleId,
}

impl SlideMemo {
    pub const UNKNOWN: SlideMemo =
        SlideMemo { relative_pa: f64::NAN, duration: f64::NAN, place: u32::MAX, next: NO_OBSTACLE.id };
    pub fn is_known(&self) -> bool {
        !self.relative_pa.is_nan()
    }
}

/// Where a source keeps one [`SlideMemo`] (opaque to the dynamics).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoHandle {
    cell: (i64, i64),
    slot: u32,
    place: u32,
}

/// The corners of `disc` with every disc closer than 2, found by a scan and
/// appended to `out`.
pub fn scan_corners<S: ObstacleSource>(source: &mut S, disc: &Obstacle, out: &mut Vec<Corner>) {
    let centre = disc.centre;
    // The disc itself (and a coincident twin) has d2 == 0 exactly. `&` rather than
    // `&&`: both sides are cheap and a branch here would be unpredictable.
    let overlaps = |c: Vec2| {
        let d2 = (c - centre).norm2();
        (d2 < 4.0) & (d2 != 0.0)
    };
    source.visit_where(Aabb::around(centre, 2.0 + 1e-9), None, overlaps, |o: &Obstacle| {
        let offset = o.centre - centre;
        let (entry, continue_from) = corner(offset, offset.norm2().sqrt());
        out.push(Corner { next: *o, entry, continue_from, entry_pa: pseudo_angle(entry) });
    });
}

/// Where the dynamics gets its obstacles from.
pub trait ObstacleSource {
    fn disorder(&self) -> &Disorder;
    /// Calls `visit` for every disc whose centre lies in `region` (and possibly for
    /// others), except that discs already reported for `already_seen` may be skipped.
    fn visit(&mut self, region: Aabb, already_seen: Option<Aabb>, visit: impl FnMut(&Obstacle));
    /// Calls `visit` for exactly those discs that [`ObstacleSource::visit`] reports
    /// and whose centre passes `keep`. `keep` must be a pure test that is false for
    /// a NaN centre (any conjunction of ordered comparisons is); a source may call
    /// it on placeholders.
    fn visit_where(
        &mut self,
        region: Aabb,
        already_seen: Option<Aabb>,
        keep: impl Fn(Vec2) -> bool,
        mut visit: impl FnMut(&Obstacle),
    ) {
        self.visit(region, already_seen, |o: &Obstacle| {
            if keep(o.centre) {
                visit(o)
            }
        });
    }
    /// [`ObstacleSource::visit_where`] over the cells `x0..=x1` by `y0..=y1`: at least
    /// their discs whose centre passes `keep` (a source that is not made of cells may
    /// visit others nearby, as its `visit` may).
    fn visit_cells_where(
        &mut self,
        (x0, x1, y0, y1): (i64, i64, i64, i64),
        keep: impl Fn(Vec2) -> bool,
        visit: impl FnMut(&Obstacle),
    ) {
        let h = self.disorder().cell_size();
        let corner = |x: i64, y: i64| Vec2::new(x as f64 * h, y as f64 * h);
        self.visit_where(Aabb { lo: corner(x0, y0), hi: corner(x1 + 1, y1 + 1) }, None, keep, visit);
    }
    /// The corners of a disc with its overlapping neighbours, in any order.
    fn corners(&mut self, disc: &Obstacle) -> &[Corner];
    /// The [`SlideMemo`] kept with corner `k` of `disc`'s list and where it is, if
    /// this source keeps memos and still holds that list, and its corner `k` is the
    /// one into `next` that continues at `from` (so `k` is only a hint). `None`: no
    /// place for a memo.
    fn slide_memo(
        &mut self,
        _disc: &Obstacle,
        _k: u32,
        _next: ObstacleId,
        _from: Vec2,
    ) -> Option<(MemoHandle, SlideMemo)> {
        None
    }
    /// Stores `memo` at `at`, from [`ObstacleSource::slide_memo`] (if the list is still held).
    fn set_slide_memo(&mut self, _at: MemoHandle, _memo: SlideMemo) {}
    /// Whether the queries have been going round the same discs for a while (no
    /// new disc met), so that branches on the data repeat and are predicted. Only
    /// chooses between equal ways of computing the same answer.
    fn caged(&self) -> bool {
        false
    }
}

const INLINE: usize = 4;

#[derive(Clone)]
struct Slot {
    /// The cell held; an empty slot holds a key that maps to another slot, so it
    /// never matches.
    key: (i64, i64),
    len: u32,
    /// The first discs; the places beyond `len` hold [`NO_OBSTACLE`].
    inline: [Obstacle; INLINE],
    /// Their centres' coordinates, apart: the four places are tested side by side.
    inline_x: [f64; INLINE],
    inline_y: [f64; INLINE],
    overflow: Vec<Obstacle>,
    /// Corner lists of the cell's discs, computed on first use (a tracer slides on
    /// the same discs again and again), back to back; `spans[k]` says where disc
    /// `k`'s list is. Kept allocated across regenerations, so no list allocates.
    corners: Vec<Corner>,
    /// One slide memo per corner of `corners`, at the same places.
    memos: Vec<SlideMemo>,
    spans: Vec<Span>,
}

impl Slot {
    /// Empties the slot for cell `key`'s discs (their lists kept allocated).
    #[inline(always)]
    fn hold(&mut self, key: (i64, i64)) {
        self.key = key;
        self.len = 0;
        self.inline = [NO_OBSTACLE; INLINE];
        self.inline_x = [f64::NAN; INLINE];
        self.inline_y = [f64::NAN; INLINE];
        self.overflow.clear();
    }

    /// Adds the cell's next disc.
    #[inline(always)]
    fn push(&mut self, o: Obstacle) {
        if (self.len as usize) < INLINE {
            self.inline[self.len as usize] = o;
            self.inline_x[self.len as usize] = o.centre.x;
            self.inline_y[self.len as usize] = o.centre.y;
        } else {
            self.overflow.push(o);
        }
        self.len += 1;
    }

    /// The inline places whose centre passes `keep`, a bit each (the four tested
    /// side by side; the unused places' NaN fails every test).
    #[inline(always)]
    fn kept_inline(&self, keep: &impl Fn(Vec2) -> bool) -> u32 {
        let mut kept = 0;
        for (place, (&x, &y)) in self.inline_x.iter().zip(&self.inline_y).enumerate() {
            kept |= u32::from(keep(Vec2::new(x, y))) << place;
        }
        kept
    }

    /// Drops the corner lists and memos of the discs held before (their spans are
    /// made, all unknown, at the first scan: most cells of a long flight never have one).
    #[inline(always)]
    fn forget_lists(&mut self) {
        self.corners.clear();
        self.memos.clear();
        self.spans.clear();
    }
}

/// Where one disc's corner list lies in its slot's `corners`.
#[derive(Clone, Copy)]
struct Span {
    start: u32,
    len: u32,
}

impl Span {
    const UNKNOWN: Span = Span { start: u32::MAX, len: 0 };
}

/// A bounded direct-mapped cache of generated cells (`WIDTH x WIDTH` slots).
pub struct CellCache {
    disorder: Disorder,
    slots: Box<[Slot; WIDTH * WIDTH]>,
    scratch: Vec<Corner>,
    /// Cells generated (cache misses), for the benchmarks.
    pub misses: u64,
    /// Corner lists computed (corner-cache misses), for the benchmarks.
    pub corner_scans: u64,
    /// Queries since the last corner scan or cell generation: a measure of whether
    /// the tracer is exploring (new discs, unpredictable branches) or going round a
    /// cage (the same branches again and again, which the branch predictor learns).
    /// It only picks between two ways of computing the same answer.
    queries_since_news: u32,
}

const WIDTH: usize = 32;

impl CellCache {
    pub fn new(disorder: Disorder) -> CellCache {
        let slots: Vec<Slot> = (0..WIDTH * WIDTH)
            .map(|i| Slot {
                // Row i / WIDTH + 1 maps to a different slot row: never a hit.
                key: ((i / WIDTH + 1) as i64, (i % WIDTH) as i64),
                len: 0,
                inline: [NO_OBSTACLE; INLINE],
                inline_x: [f64::NAN; INLINE],
                inline_y: [f64::NAN; INLINE],
                overflow: Vec::new(),
                corners: Vec::new(),
                memos: Vec::new(),
                spans: Vec::new(),
            })
            .collect();
        let Ok(slots) = slots.into_boxed_slice().try_into() else { unreachable!("WIDTH * WIDTH slots") };
        CellCache { disorder, slots, scratch: Vec::new(), misses: 0, corner_scans: 0, queries_since_news: 0 }
    }

    /// The cache emptied for `disorder`, its lists' memory kept: for the next of
    /// many tracers run one after the other, which then allocates nothing.
    pub fn reset(&mut self, disorder: Disorder) {
        for (i, slot) in self.slots.iter_mut().enumerate() {
            slot.hold(((i / WIDTH + 1) as i64, (i % WIDTH) as i64));
            slot.forget_lists();
        }
        (self.disorder, self.misses, self.corner_scans, self.queries_since_news) = (disorder, 0, 0, 0);
    }

    /// Heap bytes held by the cache, corner lists included (for the memory figures
    /// in BENCHMARKS.md).
    pub fn memory_bytes(&self) -> usize {
        let held = |s: &Slot| {
            s.overflow.capacity() * std::mem::size_of::<Obstacle>()
                + s.corners.capacity() * std::mem::size_of::<Corner>()
                + s.memos.capacity() * std::mem::size_of::<SlideMemo>()
                + s.spans.capacity() * std::mem::size_of::<Span>()
        };
        self.slots.len() * std::mem::size_of::<Slot>() + self.slots.iter().map(held).sum::<usize>()
    }

    #[inline]
    fn slot_index(x: i64, y: i64) -> usize {
        ((x as usize) & (WIDTH - 1)) * WIDTH + ((y as usize) & (WIDTH - 1))
    }

    /// The slot of cell `(x, y)`, generated into it if it is not there.
    #[inline(always)]
    fn cell_index(&mut self, x: i64, y: i64) -> usize {
        let index = Self::slot_index(x, y);
        if self.slots[index].key != (x, y) {
            self.fill(index, x, y);
        }
        index
    }

    /// Generates cell `(x, y)` into slot `index` (a cache miss).
    #[cold]
    #[inline(never)]
    fn fill(&mut self, index: usize, x: i64, y: i64) {
        self.misses += 1;
        self.queries_since_news = 0;
        let slot = &mut self.slots[index];
        slot.hold((x, y));
        self.disorder.generate_cell(x, y, |o| slot.push(o));
        slot.forget_lists();
    }

    /// Puts discs at `centres` in cell `(x, y)` in place of the generated ones, and
    /// returns them: for tests of shapes that random discs (almost) never make. They
    /// last until the slot is refilled.
    #[cfg(test)]
    pub(crate) fn replace_cell(&mut self, x: i64, y: i64, centres: &[Vec2]) -> Vec<Obstacle> {
        let index = self.cell_index(x, y);
        let discs: Vec<Obstacle> = centres
            .iter()
            .enumerate()
            .map(|(k, &centre)| Obstacle {
                centre,
                id: ObstacleId { cell_x: x as i32, cell_y: y as i32, index: k as u32 },
            })
            .collect();
        let slot = &mut self.slots[index];
        slot.hold((x, y));
        for &o in &discs {
            slot.push(o);
        }
        slot.forget_lists();
        discs
    }

    /// Computes and stores the corner list of disc `k` of cell `(x, y)` (in slot
    /// `index`): a corner-cache miss.
    #[cold]
    #[inline(never)]
    fn scan_into_slot(&mut self, index: usize, disc: &Obstacle, (x, y): (i64, i64), k: usize) -> &[Corner] {
        self.corner_scans += 1;
        self.queries_since_news = 0;
        let slot = &mut self.slots[index];
        if slot.spans.is_empty() {
            slot.spans.resize(slot.len as usize, Span::UNKNOWN);
        }
        let mut arena = std::mem::take(&mut slot.corners);
        let start = arena.len();
        scan_corners(self, disc, &mut arena);
        // The scan only touches cells next to this one, which live in other slots,
        // so the slot still holds this cell; if it did not, the list is handed out
        // from the scratch buffer and nothing is stored.
        let slot = &mut self.slots[index];
        let stored = slot.key == (x, y) && k < slot.spans.len();
        if stored {
            slot.spans[k] = Span { start: start as u32, len: (arena.len() - start) as u32 };
        } else {
            self.scratch.clear();
            self.scratch.extend_from_slice(&arena[start..]);
            arena.truncate(start);
            if slot.key != (x, y) {
                // Refilled meanwhile: every span is unknown again.
                arena.clear();
            }
        }
        slot.corners = arena;
        slot.memos.resize(slot.corners.len(), SlideMemo::UNKNOWN);
        if stored { &self.slots[index].corners[start..] } else { &self.scratch }
    }

    /// The slot holding `disc`'s cell and where its corner list lies there, if the
    /// slot holds that cell and the list has been computed. Generates nothing.
    #[inline(always)]
    fn held_list(&self, disc: &Obstacle) -> Option<(usize, Span)> {
        let (x, y) = (disc.id.cell_x as i64, disc.id.cell_y as i64);
        let index = Self::slot_index(x, y);
        let slot = &self.slots[index];
        if slot.key != (x, y) {
            return None;
        }
        let span = *slot.spans.get(disc.id.index as usize)?;
        (span.start != Span::UNKNOWN.start).then_some((index, span))
    }

    /// Calls `per_cell` with the slot index of every cell of `cells` (a region's
    /// [`cell_range`]), except those of `already_seen`'s cells.
    #[inline(always)]
    fn for_cells(
        &mut self,
        (x0, x1, y0, y1): (i64, i64, i64, i64),
        already_seen: Option<Aabb>,
        mut per_cell: impl FnMut(&mut Self, usize),
    ) {
        if self.disorder.is_empty() {
            return;
        }
        // An empty range when nothing was seen before.
        let (sx0, sx1, sy0, sy1) = already_seen.map_or((1, 0, 1, 0), |b| cell_range(&self.disorder, &b));
        // One flat loop over the cells, the next cell chosen without a branch: the
        // 2 or 3 cells per axis of a typical query are a coin toss for the branch
        // predictor, so nested loops would mispredict at every row's end.
        let (mut x, mut y) = (x0, y0);
        loop {
            let seen = (x >= sx0) & (x <= sx1) & (y >= sy0) & (y <= sy1);
            if !seen {
                let index = self.cell_index(x, y);
                per_cell(self, index);
            }
            if (x >= x1) & (y >= y1) {
                return;
            }
            let wrap = y >= y1;
            x += wrap as i64;
            y = if wrap { y0 } else { y + 1 };
        }
    }
}

/// A disc in the cache, as its slot index and its place in the slot.
#[derive(Clone, Copy, Default)]
struct Handle(u32);

const SLOT_BITS: u32 = (WIDTH * WIDTH).trailing_zeros();

impl Handle {
    #[inline(always)]
    fn new(slot: usize, place: usize) -> Handle {
        Handle(slot as u32 | (place as u32) << SLOT_BITS)
    }
}

/// Queries without a corner scan or a new cell after which a tracer counts as
/// caged (see `CellCache::queries_since_news`): an exploring tracer at n* = 0.3
/// scans every ~5 events.
const CAGED_AFTER: u32 = 64;

/// Discs gathered by [`CellCache::visit_where`] before they are visited.
const GATHERED: usize = 64;

/// For each set of inline places (a bit per place), those places in order.
const KEPT_PLACES: [[u8; INLINE]; 1 << INLINE] = {
    let mut table = [[0; INLINE]; 1 << INLINE];
    let mut set = 0;
    while set < 1 << INLINE {
        let (mut place, mut n) = (0, 0);
        while place < INLINE {
            if set & (1 << place) != 0 {
                table[set][n] = place as u8;
                n += 1;
            }
            place += 1;
        }
        set += 1;
    }
    table
};

fn cell_range(d: &Disorder, b: &Aabb) -> (i64, i64, i64, i64) {
    let (x0, y0) = d.cell_of(b.lo);
    let (x1, y1) = d.cell_of(b.hi);
    (x0, x1, y0, y1)
}

impl ObstacleSource for CellCache {
    fn disorder(&self) -> &Disorder {
        &self.disorder
    }

    fn corners(&mut self, disc: &Obstacle) -> &[Corner] {
        if let Some((index, span)) = self.held_list(disc) {
            return &self.slots[index].corners[span.start as usize..][..span.len as usize];
        }
        let (x, y) = (disc.id.cell_x as i64, disc.id.cell_y as i64);
        let index = self.cell_index(x, y);
        self.scan_into_slot(index, disc, (x, y), disc.id.index as usize)
    }

    fn slide_memo(&mut self, disc: &Obstacle, k: u32, next: ObstacleId, from: Vec2) -> Option<(MemoHandle, SlideMemo)> {
        let (index, span) = self.held_list(disc)?;
        if k >= span.len {
            return None;
        }
        let slot = &self.slots[index];
        let place = (span.start + k) as usize;
        let c = slot.corners.get(place)?;
        if c.next.id != next || c.continue_from != from {
            return None;
        }
        let memo = *slot.memos.get(place)?;
        Some((MemoHandle { cell: slot.key, slot: index as u32, place: place as u32 }, memo))
    }

    fn set_slide_memo(&mut self, at: MemoHandle, memo: SlideMemo) {
        // Between `slide_memo` and this, the slide only reads or scans the list of the
        // disc slid on. That scan covers at most 4 cells per axis (cells are at least
        // 2 wide), which all have slots of their own, and one of them is the arrival
        // disc's cell (the two discs overlap), so its slot is not refilled meanwhile.
        // Were it refilled, its memos would be empty and nothing stored.
        if let Some(slot) = self.slots.get_mut(at.slot as usize)
            && slot.key == at.cell
            && let Some(m) = slot.memos.get_mut(at.place as usize)
        {
            *m = memo;
        }
    }

    fn caged(&self) -> bool {
        self.queries_since_news > CAGED_AFTER
    }

    fn visit(&mut self, region: Aabb, already_seen: Option<Aabb>, visit: impl FnMut(&Obstacle)) {
        let cells = cell_range(&self.disorder, &region);
        self.visit_cells(cells, already_seen, visit);
    }

    // Inlined into the flight search, so that its two closures fold into the cell loop:
    // 3-10 % fewer instructions per event (BENCHMARKS.md, "inlining the cell visit").
    #[inline(always)]
    fn visit_where(
        &mut self,
        region: Aabb,
        already_seen: Option<Aabb>,
        keep: impl Fn(Vec2) -> bool,
        visit: impl FnMut(&Obstacle),
    ) {
        let cells = cell_range(&self.disorder, &region);
        self.visit_cells_except(cells, already_seen, keep, visit);
    }

    #[inline(always)]
    fn visit_cells_where(
        &mut self,
        cells: (i64, i64, i64, i64),
        keep: impl Fn(Vec2) -> bool,
        visit: impl FnMut(&Obstacle),
    ) {
        self.visit_cells_except(cells, None, keep, visit);
    }
}

impl CellCache {
    /// [`ObstacleSource::visit`] over the cells `cells` except those of `already_seen`.
    #[inline(always)]
    fn visit_cells(
        &mut self,
        cells: (i64, i64, i64, i64),
        already_seen: Option<Aabb>,
        mut visit: impl FnMut(&Obstacle),
    ) {
        self.for_cells(cells, already_seen, |cache, index| {
            let slot = &cache.slots[index];
            let n = slot.len as usize;
            if n <= INLINE {
                for o in &slot.inline[..n] {
                    visit(o);
                }
            } else {
                for o in slot.inline.iter().chain(&slot.overflow) {
                    visit(o);
                }
            }
        });
    }

    /// [`ObstacleSource::visit_where`] over the cells `(x0, x1, y0, y1)` except those
    /// of `already_seen`.
    #[inline(always)]
    fn visit_cells_except(
        &mut self,
        cells @ (x0, x1, y0, y1): (i64, i64, i64, i64),
        already_seen: Option<Aabb>,
        keep: impl Fn(Vec2) -> bool,
        mut visit: impl FnMut(&Obstacle),
    ) {
        self.queries_since_news = self.queries_since_news.saturating_add(1);
        if self.caged() || x1.saturating_sub(x0) >= WIDTH as i64 || y1.saturating_sub(y0) >= WIDTH as i64 {
            // In a cage the plain loop's branches repeat and are predicted, and it
            // does less work than gathering. And in a region of WIDTH cells or more,
            // cells may share slots, so a disc gathered from one could be gone by
            // the time it is visited. Either way: test and visit cell by cell.
            return self.for_cells(cells, already_seen, |cache, index| {
                let slot = &cache.slots[index];
                let mut kept = slot.kept_inline(&keep);
                while kept != 0 {
                    visit(&slot.inline[kept.trailing_zeros() as usize]);
                    kept &= kept - 1;
                }
                if slot.len as usize > INLINE {
                    for o in &slot.overflow {
                        if keep(o.centre) {
                            visit(o)
                        }
                    }
                }
            });
        }
        // Whether a disc is near is a coin toss the branch predictor loses, and so
        // is how many are near in each cell. So every inline place is tested (the
        // unused ones hold NaN placeholders, which `keep` rejects), the kept ones
        // are gathered from all cells without a branch, and visited in one loop.
        let mut gathered = [Handle::default(); GATHERED];
        let mut m = 0;
        fn flush(cache: &CellCache, gathered: &[Handle], visit: &mut impl FnMut(&Obstacle)) {
            for &Handle(h) in gathered {
                let slot = &cache.slots[(h & ((1 << SLOT_BITS) - 1)) as usize];
                let place = (h >> SLOT_BITS) as usize;
                match slot.inline.get(place) {
                    Some(o) => visit(o),
                    None => {
                        if let Some(o) = slot.overflow.get(place - INLINE) {
                            visit(o)
                        }
                    }
                }
            }
        }
        self.for_cells(cells, already_seen, |cache, index| {
            let slot = &cache.slots[index];
            if m + INLINE > GATHERED {
                flush(cache, &gathered[..m], &mut visit);
                m = 0;
            }
            let kept = slot.kept_inline(&keep);
            // The kept places first, in order; the rest is overwritten later.
            for (g, &place) in gathered[m..m + INLINE].iter_mut().zip(&KEPT_PLACES[kept as usize]) {
                *g = Handle::new(index, place as usize);
            }
            m += kept.count_ones() as usize;
            if slot.len as usize > INLINE {
                for (i, o) in slot.overflow.iter().enumerate() {
                    if m == GATHERED {
                        flush(cache, &gathered[..m], &mut visit);
                        m = 0;
                    }
                    gathered[m] = Handle::new(index, INLINE + i);
                    m += keep(o.centre) as usize;
                }
            }
        });
        flush(self, &gathered[..m], &mut visit);
    }
}

/// Every obstacle of a finite region, scanned in full on every query: slow and
/// obviously right, the reference the cell cache is tested against.
pub struct BruteForce {
    disorder: Disorder,
    /// Canonical discs with their canonical cell.
    discs: Vec<(Vec2, (i64, i64), u32)>,
    /// Plane only: the window the discs were generated in.
    window: Option<Aabb>,
    /// Set when a query reached outside the window (the test is then invalid).
    pub left_window: bool,
    scratch: Vec<Corner>,
}

impl BruteForce {
    /// All discs of the box (periodic geometry), or of the plane cells covering
    /// `[-half_width, half_width]^2`.
    pub fn new(disorder: Disorder, half_width: f64) -> BruteForce {
        let mut discs = Vec::new();
        let window = match disorder.periodic {
            Some((_, n)) => {
                for x in 0..n {
                    for y in 0..n {
                        disorder.generate_canonical(x, y, |k, c| discs.push((c, (x, y), k)));
                    }
                }
                None
            }
            None => {
                let b = Aabb::around(Vec2::new(0.0, 0.0), half_width);
                let (x0, x1, y0, y1) = cell_range(&disorder, &b);
                for x in x0..=x1 {
                    for y in y0..=y1 {
                        disorder.generate_canonical(x, y, |k, c| discs.push((c, (x, y), k)));
                    }
                }
                let h = disorder.cell_size();
                Some(Aabb {
                    lo: Vec2::new(x0 as f64 * h, y0 as f64 * h),
                    hi: Vec2::new((x1 + 1) as f64 * h, (y1 + 1) as f64 * h),
                })
            }
        };
        BruteForce { disorder, discs, window, left_window: false, scratch: Vec::new() }
    }

    pub fn len(&self) -> usize {
        self.discs.len()
    }
    pub fn is_empty(&self) -> bool {
        self.discs.is_empty()
    }
}

impl ObstacleSource for BruteForce {
    fn disorder(&self) -> &Disorder {
        &self.disorder
    }

    fn corners(&mut self, disc: &Obstacle) -> &[Corner] {
        let mut list = std::mem::take(&mut self.scratch);
        list.clear();
        scan_corners(self, disc, &mut list);
        self.scratch = list;
        &self.scratch
    }

    fn visit(&mut self, region: Aabb, already_seen: Option<Aabb>, mut visit: impl FnMut(&Obstacle)) {
        if let Some(w) = self.window
            && !(w.contains(region.lo) && w.contains(region.hi))
        {
            self.left_window = true;
        }
        let side = self.disorder.box_side();
        for &(c, cell, k) in &self.discs {
            let wraps = match side {
                None => (0..=0, 0..=0),
                Some(l) => (
                    ((region.lo.x - c.x) / l).ceil() as i64 - 1..=((region.hi.x - c.x) / l).floor() as i64 + 1,
                    ((region.lo.y - c.y) / l).ceil() as i64 - 1..=((region.hi.y - c.y) / l).floor() as i64 + 1,
                ),
            };
            for wx in wraps.0.clone() {
                for wy in wraps.1.clone() {
                    let o = self.disorder.image(c, cell, (wx, wy), k);
                    if region.contains(o.centre) && !already_seen.is_some_and(|s| s.contains(o.centre)) {
                        visit(&o);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_are_poisson_with_the_right_mean() {
        // Mean and variance of the count per unit area over many cells, with a 5 sigma bound.
        for &n in &[0.05, 0.3, 0.45] {
            let d = Disorder::new(11, n, Geometry::Plane);
            let lam = d.mean_per_cell;
            let cells = 40_000;
            let (mut s1, mut s2) = (0.0, 0.0);
            for x in 0..200 {
                for y in 0..200 {
                    let mut c = 0.0;
                    d.generate_canonical(x, y, |_, _| c += 1.0);
                    s1 += c;
                    s2 += c * c;
                }
            }
            let mean = s1 / cells as f64;
            let var = s2 / cells as f64 - mean * mean;
            let se = (lam / cells as f64).sqrt();
            assert!((mean - lam).abs() < 5.0 * se, "n={n}: mean {mean} vs {lam}");
            // Var of the sample variance of a Poisson is about (lam + 2 lam^2)/cells.
            let se_var = ((lam + 2.0 * lam * lam) / cells as f64).sqrt();
            assert!((var - lam).abs() < 5.0 * se_var, "n={n}: var {var} vs {lam}");
        }
    }

    #[test]
    fn tabled_counts_are_those_of_inversion_step_by_step() {
        // Inversion as a loop, one division per step: the table must give the same
        // count for every uniform, at the CDF's own values and an ulp either side
        // of them included, and in the far tail where the steps underflow.
        fn by_steps(mean: f64, u: f64) -> u32 {
            let (mut k, mut p) = (0u32, exp(-mean));
            let mut cdf = p;
            while u > cdf && k < 10_000 {
                k += 1;
                p *= mean / k as f64;
                cdf += p;
                if p == 0.0 && cdf < u {
                    break;
                }
            }
            k
        }
        let mut rng = SplitMix64::new(17);
        let mut checked = 0;
        for mean in [1e-9, 0.03, 0.5, 2.0, 2.0 / 3.0 * 4.0, 8.0, 31.7, 700.0, 800.0] {
            let table = poisson_cdf(mean);
            let mut us: Vec<f64> = (0..20_000).map(|_| rng.next_f64()).collect();
            for &c in &table {
                us.extend([c, c.next_down(), c.next_up()].into_iter().filter(|u| (0.0..1.0).contains(u)));
            }
            us.extend([0.0, 1.0f64.next_down()]);
            for u in us {
                assert_eq!(poisson_count(&table, u), by_steps(mean, u), "mean {mean}, u {u}");
                checked += 1;
            }
        }
        assert!(poisson_cdf(0.0).is_empty());
        assert!(checked > 180_000, "{checked}");
    }

    #[test]
    fn positions_are_uniform_in_their_cell() {
        let d = Disorder::new(5, 0.3, Geometry::Plane);
        let h = d.cell_size();
        let mut bins = [0u32; 10];
        let mut total = 0;
        for x in -50..50 {
            for y in -50..50 {
                d.generate_canonical(x, y, |_, c| {
                    let fx = c.x / h - x as f64;
                    assert!((0.0..1.0).contains(&fx));
                    bins[(fx * 10.0) as usize] += 1;
                    total += 1;
                });
            }
        }
        let expect = total as f64 / 10.0;
        let chi2: f64 = bins.iter().map(|&b| (b as f64 - expect).powi(2) / expect).sum();
        // 9 degrees of freedom: P(chi2 > 33) < 1e-4.
        assert!(chi2 < 33.0, "chi2 {chi2}");
    }

    #[test]
    fn visit_where_reports_exactly_the_kept_discs_of_visit() {
        // Small regions (the gathering path), regions of more than WIDTH cells (the
        // cell-by-cell path), with and without an already seen region; the keep
        // test an annulus, as the flight search uses. Then small regions again in a
        // patch the cache already holds: no new cell, no corner scan, so after
        // CAGED_AFTER queries the cache counts as caged and takes the cell-by-cell
        // path for small regions too. Every query is compared with `visit`.
        fn compare(cache: &mut CellCache, case: u32, c: Vec2, half: f64, with_seen: bool) -> usize {
            let region = Aabb::around(c, half);
            let seen = with_seen.then(|| Aabb::around(c + Vec2::new(half, 0.0), half));
            let (inner, outer) = (half * 0.2, half * 0.8);
            let keep = |p: Vec2| {
                let d2 = (p - c).norm2();
                (d2 >= inner * inner) & (d2 <= outer * outer)
            };
            let mut want = Vec::new();
            cache.visit(region, seen, |o: &Obstacle| {
                if keep(o.centre) {
                    want.push((o.id, o.centre.x.to_bits(), o.centre.y.to_bits()))
                }
            });
            let mut got = Vec::new();
            cache.visit_where(region, seen, keep, |o: &Obstacle| {
                assert!(!o.centre.x.is_nan(), "a placeholder was visited");
                got.push((o.id, o.centre.x.to_bits(), o.centre.y.to_bits()))
            });
            want.sort();
            got.sort();
            assert_eq!(got, want, "case {case}");
            got.len()
        }
        for geometry in [Geometry::Plane, Geometry::Periodic { side: 23.0 }] {
            let mut cache = CellCache::new(Disorder::new(21, 0.3, geometry));
            let mut seed = SplitMix64::new(3);
            let mut kept = [0, 0];
            assert!(!cache.caged());
            for case in 0..600 {
                let c = Vec2::new(seed.next_f64() * 200.0 - 100.0, seed.next_f64() * 200.0 - 100.0);
                let half = if case % 10 == 0 { 60.0 + 40.0 * seed.next_f64() } else { 0.5 + 6.0 * seed.next_f64() };
                kept[0] += compare(&mut cache, case, c, half, case % 3 == 0);
            }
            // A 30 x 30 patch: 12 x 12 cells, all held at once by the 32 x 32 slots.
            for case in 0..800 {
                let c = Vec2::new(seed.next_f64() * 20.0, seed.next_f64() * 20.0);
                kept[1] += compare(&mut cache, case, c, 0.5 + 4.5 * seed.next_f64(), case % 3 == 0);
            }
            assert!(cache.caged());
            assert!(kept[0] > 10_000 && kept[1] > 1_000, "too few discs kept to test anything ({kept:?})");
        }
    }

    #[test]
    fn periodic_images_are_translated_copies() {
        let d = Disorder::new(3, 0.3, Geometry::Periodic { side: 20.0 });
        let (_, n) = d.periodic.unwrap_or((0.0, 1));
        let mut a = Vec::new();
        d.generate_cell(1, 2, |o| a.push(o));
        let mut b = Vec::new();
        d.generate_cell(1 + n, 2 - 2 * n, |o| b.push(o));
        assert_eq!(a.len(), b.len());
        for (p, q) in a.iter().zip(&b) {
            assert!((q.centre.x - p.centre.x - 20.0).abs() < 1e-12);
            assert!((q.centre.y - p.centre.y + 40.0).abs() < 1e-12);
            assert_ne!(p.id, q.id);
        }
    }

    #[test]
    fn cache_and_brute_force_report_the_same_discs_in_a_box() {
        for geometry in [Geometry::Plane, Geometry::Periodic { side: 17.0 }] {
            let d = Disorder::new(8, 0.3, geometry);
            let mut cache = CellCache::new(d.clone());
            let mut brute = BruteForce::new(d, 60.0);
            let mut seed = SplitMix64::new(1);
            for _ in 0..200 {
                let c = Vec2::new(seed.next_f64() * 80.0 - 40.0, seed.next_f64() * 80.0 - 40.0);
                let region = Aabb::around(c, 0.5 + 8.0 * seed.next_f64());
                let mut from_cache = Vec::new();
                cache.visit(region, None, &mut |o: &Obstacle| {
                    if region.contains(o.centre) {
                        from_cache.push((o.id, o.centre.x.to_bits(), o.centre.y.to_bits()))
                    }
                });
                let mut from_brute = Vec::new();
                brute.visit(region, None, &mut |o: &Obstacle| {
                    from_brute.push((o.id, o.centre.x.to_bits(), o.centre.y.to_bits()))
                });
                from_cache.sort();
                from_brute.sort();
                assert_eq!(from_cache, from_brute);
            }
            assert!(!brute.left_window);
        }
    }
}
