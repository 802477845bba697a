//! Mean-square displacement observables: the lag grid, mergeable per-lag
//! accumulators, the sampler that feeds them from a trajectory, and the statistics
//! across groups of tracers.
//!
//! Every pair counted uses two exact positions of the trajectory (no block
//! averaging). The time average (TA) uses, for each lag `tau`:
//! * long lags (`tau >= M B`): origins every `tau / M`, so a lag costs `M T / tau`
//!   samples and a ring of `M` positions, whatever the run length;
//! * short lags: "bursts" of origins every `B` time units, each followed by one
//!   sample per short lag, but for the pairs whose two ends lie on the arc the
//!   origin is on: their `r^2` is a chord of that circle, added without a sample.
//!
//! The whole sampler holds O(number of lags) = O(log T) positions, and its cost
//! is about `(short lags + 5) / B` samples per unit time, a bounded fraction of the
//! events (B grows with the mean free time at low density). The ensemble average
//! (EA) samples each lag once, from the measurement start.
//!
//! A tracer found on a free circle that it will orbit for ever is fast-forwarded:
//! pairs with their origin on that circle all have `r^2 = 4R^2 sin^2(tau/2R)`, so
//! they are *counted* (`orbit_pairs`) rather than sampled, and folded in at readout.

use crate::histogram::{DisplacementHistogram, HistogramError};
use crate::math::{CompensatedSum, Time, Vec2, pow10};
use crate::params::{Params, Radius, SHORTEST_LAG};
use crate::state_error::StateError;
use serde::{Deserialize, Serialize};
use std::cmp::{Ordering, Reverse};
use std::collections::BinaryHeap;
use std::collections::binary_heap::PeekMut;

/// Origins per lag for the long-lag TA streams.
pub const ORIGINS_PER_LAG: u64 = 4;

/// The log-spaced lags `0.01 * 10^(k/K)` up to `t_max`.
pub fn lag_grid(lags_per_decade: u32, t_max: f64) -> Vec<f64> {
    let mut taus = Vec::new();
    for k in 0u32.. {
        let tau = SHORTEST_LAG * pow10(k as f64 / lags_per_decade as f64);
        if tau > t_max * (1.0 + 1e-12) || k > 100_000 {
            break;
        }
        taus.push(tau.min(t_max));
    }
    taus
}

/// Burst spacing B: about 256 mean free times (at least 256), and at most T/1024
/// so that even short runs average over 1000 origins.
pub fn burst_spacing(params: &Params) -> f64 {
    let free_time_scale = if params.density > 0.0 { (0.5 / params.density).max(1.0) } else { f64::INFINITY };
    (256.0 * free_time_scale).min(params.time / 1024.0)
}

/// Sums for one lag. `merge` is a plain sum, so partial results combine in any
/// grouping (up to rounding in the compensated sums, which are merged in a fixed
/// order by every caller).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LagSums {
    pub count: u64,
    pub sum_r2: CompensatedSum,
    pub sum_r4: CompensatedSum,
    /// Pairs on an eternal free orbit, each with `r^2 = orbit_r2` of its lag.
    pub orbit_pairs: u64,
}

impl LagSums {
    #[inline]
    pub fn add(&mut self, r2: f64) {
        self.count += 1;
        self.sum_r2.add(r2);
        self.sum_r4.add(r2 * r2);
    }
    pub fn merge(&mut self, o: &LagSums) {
        self.count += o.count;
        self.sum_r2.merge(&o.sum_r2);
        self.sum_r4.merge(&o.sum_r4);
        self.orbit_pairs += o.orbit_pairs;
    }
}

/// Per-lag sums over a set of pairs (one tracer, a task, or any union of them), and
/// their displacement histogram when one is kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MsdAccumulator {
    pub taus: Vec<f64>,
    /// `r^2` of a pair on an eternal circle at each lag (0 for straight lines).
    pub orbit_r2: Vec<f64>,
    pub lags: Vec<LagSums>,
    /// The same pairs (orbit pairs included) counted by displacement length.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hist: Option<DisplacementHistogram>,
}

/// A squared displacement and its histogram bin (0 without a histogram).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Binned {
    r2: f64,
    bin: u32,
}

/// Totals of one lag after folding in the orbit pairs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LagTotals {
    pub count: u64,
    pub sum_r2: f64,
    pub sum_r4: f64,
}

/// Accumulators of different lag grids, or histograms, were merged.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LagGridMismatch {
    #[error("cannot merge MSD accumulators with different lag grids ({0} vs {1} lags)")]
    Lags(usize, usize),
    #[error("cannot merge MSD accumulators with and without displacement histograms")]
    Histogram,
    #[error(transparent)]
    HistogramGrid(#[from] HistogramError),
}

impl MsdAccumulator {
    pub fn new(taus: Vec<f64>, radius: Radius) -> MsdAccumulator {
        let orbit_r2 = taus
            .iter()
            .map(|&t| match radius {
                Radius::Finite(r) => chord2(t, r),
                Radius::Infinite => 0.0,
            })
            .collect();
        let lags = vec![LagSums::default(); taus.len()];
        MsdAccumulator { taus, orbit_r2, lags, hist: None }
    }

    /// With a displacement histogram of `bins_per_decade` (none for 0).
    pub fn with_histogram(mut self, bins_per_decade: u32) -> MsdAccumulator {
        self.hist = (bins_per_decade > 0).then(|| DisplacementHistogram::new(bins_per_decade, self.taus.len()));
        self
    }

    /// Counts a pair of lag `k` with squared displacement `r2`.
    #[inline]
    pub fn add(&mut self, k: usize, r2: f64) {
        self.lags[k].add(r2);
        if let Some(h) = &mut self.hist {
            h.add(k, r2);
        }
    }

    /// `r2` with its histogram bin found once, for [`MsdAccumulator::add_binned`].
    pub(crate) fn binned(&self, r2: f64) -> Binned {
        Binned { r2, bin: self.hist.as_ref().map_or(0, |h| h.edges().bin_of(r2) as u32) }
    }

    /// [`MsdAccumulator::add`] of a displacement binned by this accumulator's
    /// [`MsdAccumulator::binned`]: the same counts, without the bin search.
    #[inline]
    pub(crate) fn add_binned(&mut self, k: usize, pair: Binned) {
        self.lags[k].add(pair.r2);
        if let Some(h) = &mut self.hist {
            debug_assert_eq!(pair.bin as usize, h.edges().bin_of(pair.r2), "binned by another histogram");
            h.add_many_in_bin(k, pair.bin, 1);
        }
    }

    /// Counts `n` pairs of lag `k` on an eternal orbit (each `r^2 = orbit_r2[k]`).
    pub fn add_orbit_pairs(&mut self, k: usize, n: u64) {
        self.lags[k].orbit_pairs += n;
        if let Some(h) = &mut self.hist {
            h.add_many(k, self.orbit_r2[k], n);
        }
    }

    pub fn merge(&mut self, o: &MsdAccumulator) -> Result<(), LagGridMismatch> {
        if self.taus != o.taus || self.orbit_r2 != o.orbit_r2 {
            return Err(LagGridMismatch::Lags(self.taus.len(), o.taus.len()));
        }
        match (&mut self.hist, &o.hist) {
            (Some(a), Some(b)) => a.merge(b)?,
            (None, None) => {}
            _ => return Err(LagGridMismatch::Histogram),
        }
        for (a, b) in self.lags.iter_mut().zip(&o.lags) {
            a.merge(b);
        }
        Ok(())
    }

    pub fn totals(&self, k: usize) -> LagTotals {
        let l = &self.lags[k];
        let c2 = self.orbit_r2[k];
        let n = l.orbit_pairs as f64;
        LagTotals {
            count: l.count + l.orbit_pairs,
            sum_r2: l.sum_r2.value() + n * c2,
            sum_r4: l.sum_r4.value() + n * c2 * c2,
        }
    }

    /// The mean of `r^2` at each lag (NaN where nothing was counted).
    pub fn msd(&self) -> Vec<f64> {
        (0..self.taus.len())
            .map(|k| {
                let t = self.totals(k);
                if t.count == 0 { f64::NAN } else { t.sum_r2 / t.count as f64 }
            })
            .collect()
    }
}

/// One line of an MSD table: lag, pairs, mean, standard error across groups, and
/// the non-Gaussian parameter `alpha_2 = <r^4> / (2 <r^2>^2) - 1` (2D).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MsdRow {
    pub t: f64,
    pub count: u64,
    /// NaN without pairs (JSON has no NaN: it is written `null`, and read back as NaN).
    #[serde(deserialize_with = "nan_if_null")]
    pub msd: f64,
    /// `None` with fewer than two groups.
    pub msd_err: Option<f64>,
    pub alpha2: Option<f64>,
}

/// An `f64` that JSON may carry as `null` (serde_json's spelling of NaN).
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Pooled MSD over groups (tracers, or tasks), with the standard error of the mean
/// from the spread of the groups' own MSDs.
pub fn ensemble_rows(groups: &[&MsdAccumulator]) -> Vec<MsdRow> {
    let Some(first) = groups.first() else {
        return Vec::new();
    };
    (0..first.taus.len())
        .map(|k| {
            let (mut count, mut r2, mut r4) = (0u64, 0.0, 0.0);
            let mut means = Vec::with_capacity(groups.len());
            for g in groups {
                let t = g.totals(k);
                count += t.count;
                r2 += t.sum_r2;
                r4 += t.sum_r4;
                if t.count > 0 {
                    means.push(t.sum_r2 / t.count as f64);
                }
            }
            let msd = if count > 0 { r2 / count as f64 } else { f64::NAN };
            let msd_err = standard_error(&means);
            let alpha2 =
                if count > 0 && msd > 0.0 { Some((r4 / count as f64) / (2.0 * msd * msd) - 1.0) } else { None };
            MsdRow { t: first.taus[k], count, msd, msd_err, alpha2 }
        })
        .collect()
}

/// Standard error of the mean of the values (None for fewer than two).
pub fn standard_error(values: &[f64]) -> Option<f64> {
    let n = values.len();
    if n < 2 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1) as f64;
    Some((var / n as f64).sqrt())
}

/// A `Time` with a total order, for the sampler's queue.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
struct QueueKey(Time, u32);
impl Eq for QueueKey {}
impl PartialOrd for QueueKey {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for QueueKey {
    #[inline]
    fn cmp(&self, o: &Self) -> Ordering {
        if self.0.lt(o.0) {
            Ordering::Less
        } else if o.0.lt(self.0) {
            Ordering::Greater
        } else {
            self.1.cmp(&o.1)
        }
    }
}

/// A long-lag TA stream: samples every `spacing = tau/M`, pairs `M` apart.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct LongStream {
    lag: usize,
    spacing: f64,
    next: u64,
    ring: Vec<Vec2>,
}

/// The piece of trajectory a sample is taken on, for the short-lag pairs that start
/// there: it lasts until `until` (its event; `None`: past the end of the run), on a
/// wall (a unit circle) or in flight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arc {
    pub until: Option<Time>,
    pub on_wall: bool,
}

/// `r^2` of a pair `tau` apart on one circle of radius `r` at unit speed (a chord).
pub fn chord2(tau: f64, r: f64) -> f64 {
    let s = libm::sin(tau / (2.0 * r));
    4.0 * r * r * s * s
}

/// Bursts whose short-lag samples may be pending at once: a burst's short lags end
/// within `M B` of its origin, so bursts `j - M..=j` at most, and the one whose
/// origin is being taken.
const BURSTS: usize = ORIGINS_PER_LAG as usize + 2;

/// The streams of sample times a trajectory must be evaluated at, and the
/// accumulators they feed.
///
/// A burst's short-lag pairs whose two ends lie on the arc its origin is on (before
/// that arc's event) have `r^2` = [`chord2`] of the lag on that circle: they are
/// added when the origin is taken, without positions, and only the others are
/// sampled, in lag order, one burst stream per place of the `origins` ring.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Sampler {
    origin: Time,
    end: Time,
    burst: f64,
    taus: Vec<f64>,
    ea_next: usize,
    ea_origin: Vec2,
    /// Burst origins: next index to record and a ring of the last `BURSTS`.
    origins_next: u64,
    origins: Vec<Vec2>,
    /// Per place of the ring: the next short lag whose end sample the burst there
    /// takes (all short lags: none).
    short_next: Vec<u32>,
    long: Vec<LongStream>,
    queue: BinaryHeap<Reverse<QueueKey>>,
    pub ea: MsdAccumulator,
    pub ta: MsdAccumulator,
    finished: bool,
    /// Per short lag: [`chord2`] on a wall and in flight, binned for `ta` (see
    /// [`Sampler::prepare`]).
    #[serde(skip)]
    chords: Vec<[Binned; 2]>,
}

impl PartialEq for Sampler {
    fn eq(&self, o: &Self) -> bool {
        // The queue's internal layout depends on its history; compare its content.
        self.origin == o.origin
            && self.end == o.end
            && self.burst == o.burst
            && self.taus == o.taus
            && self.ea_next == o.ea_next
            && self.ea_origin == o.ea_origin
            && self.origins_next == o.origins_next
            && self.origins == o.origins
            && self.short_next == o.short_next
            && self.long == o.long
            && self.queue.clone().into_sorted_vec() == o.queue.clone().into_sorted_vec()
            && self.ea == o.ea
            && self.ta == o.ta
            && self.finished == o.finished
    }
}

const EA_STREAM: u32 = 0;
const ORIGIN_STREAM: u32 = 1;
/// Burst streams, one per place of the origins ring, then the long-lag streams.
const FIRST_BURST: u32 = 2;
const FIRST_LONG: u32 = FIRST_BURST + BURSTS as u32;

impl Sampler {
    /// A sampler measuring over `[origin, origin + params.time]`.
    pub fn new(params: &Params, origin: Time) -> Sampler {
        let taus = lag_grid(params.lags_per_decade, params.time);
        let burst = burst_spacing(params);
        let split = ORIGINS_PER_LAG as f64 * burst;
        let n_short = taus.iter().take_while(|&&t| t < split).count();
        let long = taus[n_short..]
            .iter()
            .enumerate()
            .map(|(i, &tau)| LongStream {
                lag: n_short + i,
                spacing: tau / ORIGINS_PER_LAG as f64,
                next: 0,
                ring: vec![Vec2::default(); ORIGINS_PER_LAG as usize],
            })
            .collect();
        let mut s = Sampler {
            origin,
            end: origin.add_f64(params.time),
            burst,
            ea_next: 0,
            ea_origin: Vec2::default(),
            origins_next: 0,
            origins: vec![Vec2::default(); BURSTS],
            short_next: vec![n_short as u32; BURSTS],
            long,
            queue: BinaryHeap::new(),
            ea: MsdAccumulator::new(taus.clone(), params.radius).with_histogram(params.hist_bins_per_decade),
            ta: MsdAccumulator::new(taus.clone(), params.radius).with_histogram(params.hist_bins_per_decade),
            taus,
            finished: false,
            chords: Vec::new(),
        };
        s.prepare(params.radius.curvature());
        for id in [EA_STREAM, ORIGIN_STREAM].into_iter().chain((0..s.long.len() as u32).map(|i| FIRST_LONG + i)) {
            s.schedule(id);
        }
        s
    }

    pub fn end(&self) -> Time {
        self.end
    }

    /// Positions held by the sampler (a measure of its memory).
    pub fn stored_positions(&self) -> usize {
        self.origins.len() + self.long.iter().map(|l| l.ring.len()).sum::<usize>()
    }

    /// At most how many pairs each TA lag has yet to count (a fresh sampler's: over
    /// the whole run). A long lag's first samples only fill its ring, so they are
    /// counted here too: an upper bound.
    pub fn ta_pairs_left(&self) -> Vec<u64> {
        let mut left: Vec<u64> = (0..self.n_short()).map(|k| self.short_pairs(k).1).collect();
        left.resize(self.taus.len(), 0);
        for id in FIRST_LONG..FIRST_LONG + self.long.len() as u32 {
            let (lag, n) = self.remaining_pairs(id);
            left[lag] = n;
        }
        left
    }

    fn n_short(&self) -> usize {
        self.taus.len() - self.long.len()
    }

    fn burst_time(&self, j: u64) -> Time {
        self.origin.plus(Time::product(j as f64, self.burst))
    }

    /// The burst at place `place` of the origins ring, if one has been taken there.
    #[inline]
    fn burst_at(&self, place: usize) -> Option<u64> {
        let newest = self.origins_next.checked_sub(1)?;
        newest.checked_sub((newest - place as u64) % BURSTS as u64).filter(|_| place as u64 <= newest)
    }

    /// The time of stream `id`'s pending sample (`None`: the stream has none, or
    /// it lies past the end of the run).
    #[inline]
    fn stream_time(&self, id: u32) -> Option<Time> {
        let t = match id {
            EA_STREAM => self.origin.add_f64(*self.taus.get(self.ea_next)?),
            ORIGIN_STREAM => self.burst_time(self.origins_next),
            _ if id < FIRST_LONG => {
                let place = (id - FIRST_BURST) as usize;
                let lag = *self.taus[..self.n_short()].get(self.short_next[place] as usize)?;
                self.burst_time(self.burst_at(place)?).add_f64(lag)
            }
            _ => {
                let l = &self.long[(id - FIRST_LONG) as usize];
                self.origin.plus(Time::product(l.next as f64, l.spacing))
            }
        };
        t.le(self.end).then_some(t)
    }

    fn schedule(&mut self, id: u32) {
        if let Some(t) = self.stream_time(id) {
            self.queue.push(Reverse(QueueKey(t, id)));
        }
    }

    /// The earliest pending sample time.
    #[inline]
    pub fn next_time(&self) -> Option<Time> {
        if self.finished {
            return None;
        }
        self.queue.peek().map(|Reverse(QueueKey(t, _))| *t)
    }

    /// Records the position at [`Sampler::next_time`], on `arc`.
    pub fn record(&mut self, x: Vec2, arc: Arc) {
        let Some(&Reverse(QueueKey(_, id))) = self.queue.peek() else {
            return;
        };
        self.apply(id, x, Some(arc));
        // The stream's next sample replaces it at the top: one sift-down instead of
        // a pop and a push.
        let next = self.stream_time(id);
        if let Some(mut top) = self.queue.peek_mut() {
            match next {
                Some(t) => *top = Reverse(QueueKey(t, id)),
                None => {
                    PeekMut::pop(top);
                }
            }
        }
        if id == ORIGIN_STREAM {
            self.schedule(self.new_burst_stream());
        }
    }

    /// The burst stream of the burst whose origin was taken last.
    fn new_burst_stream(&self) -> u32 {
        FIRST_BURST + ((self.origins_next - 1) % BURSTS as u64) as u32
    }

    /// Takes stream `id`'s pending sample at `x`. A burst origin taken on `arc`
    /// counts the pairs that end on it; without one (on an eternal orbit, whose
    /// pairs are counted otherwise), none.
    fn apply(&mut self, id: u32, x: Vec2, arc: Option<Arc>) {
        match id {
            EA_STREAM => {
                let r2 = (x - self.ea_origin).norm2();
                self.ea.add(self.ea_next, r2);
                self.ea_next += 1;
            }
            ORIGIN_STREAM => {
                let j = self.origins_next;
                if j == 0 {
                    self.ea_origin = x;
                }
                let place = (j % BURSTS as u64) as usize;
                self.origins[place] = x;
                self.origins_next += 1;
                let mut k = 0;
                if let Some(arc) = arc {
                    let t = self.burst_time(j);
                    let on_arc = arc.until.map_or(f64::INFINITY, |e| e.minus(t));
                    let kind = usize::from(!arc.on_wall);
                    while k < self.chords.len() && self.taus[k] < on_arc && t.add_f64(self.taus[k]).le(self.end) {
                        self.ta.add_binned(k, self.chords[k][kind]);
                        k += 1;
                    }
                }
                self.short_next[place] = k as u32;
            }
            _ if id < FIRST_LONG => {
                let place = (id - FIRST_BURST) as usize;
                let lag = self.short_next[place] as usize;
                self.ta.add(lag, (x - self.origins[place]).norm2());
                self.short_next[place] += 1;
            }
            _ => {
                let l = &mut self.long[(id - FIRST_LONG) as usize];
                let slot = (l.next % ORIGINS_PER_LAG) as usize;
                if l.next >= ORIGINS_PER_LAG {
                    let r2 = (x - l.ring[slot]).norm2();
                    self.ta.add(l.lag, r2);
                }
                l.ring[slot] = x;
                l.next += 1;
            }
        }
    }

    /// Makes the short lags' chords, for a tracer whose flights have curvature
    /// `curvature` (0: lines), unless made (a deserialised sampler has none). Their
    /// bins are `ta`'s histogram's, so `ta` must not be replaced afterwards.
    pub fn prepare(&mut self, curvature: f64) {
        if self.chords.len() == self.n_short() {
            return;
        }
        let in_flight = |tau: f64| if curvature > 0.0 { chord2(tau, 1.0 / curvature) } else { tau * tau };
        let ta = &self.ta;
        self.chords = self.taus[..self.n_short()]
            .iter()
            .map(|&tau| [ta.binned(chord2(tau, 1.0)), ta.binned(in_flight(tau))])
            .collect();
    }

    /// The tracer is on a free circle from `since` to the end of the run, with
    /// positions given by `position`: samples whose pair starts before `since` are
    /// taken now; every later pair lies on the circle and is only counted.
    pub fn finish_on_orbit(&mut self, since: Time, position: impl Fn(Time) -> Vec2) {
        // Sample, in time order, everything that still needs an explicit position:
        // EA samples, and TA pairs whose origin is before `since`.
        while let Some(&Reverse(QueueKey(t, id))) = self.queue.peek() {
            let needed = match id {
                EA_STREAM => true,
                // Only the first origin is still needed: it is the EA origin.
                ORIGIN_STREAM => self.origins_next == 0,
                _ if id < FIRST_LONG => {
                    let place = (id - FIRST_BURST) as usize;
                    self.burst_at(place).is_some_and(|j| self.burst_time(j).lt(since))
                }
                _ => {
                    let l = &self.long[(id - FIRST_LONG) as usize];
                    l.next < ORIGINS_PER_LAG
                        || self.origin.plus(Time::product((l.next - ORIGINS_PER_LAG) as f64, l.spacing)).lt(since)
                }
            };
            self.queue.pop();
            if needed {
                self.apply(id, position(t), None);
                self.schedule(id);
                if id == ORIGIN_STREAM {
                    self.schedule(self.new_burst_stream());
                }
            } else if id == ORIGIN_STREAM {
                for (k, &first) in self.first_burst_after_ring().iter().enumerate() {
                    self.ta.add_orbit_pairs(k, first);
                }
            } else if id < FIRST_LONG {
                let place = (id - FIRST_BURST) as usize;
                for k in self.short_next[place] as usize..self.n_short() {
                    self.ta.add_orbit_pairs(k, u64::from(self.burst_pair_within(place, k)));
                }
            } else {
                let (lag, pairs) = self.remaining_pairs(id);
                self.ta.add_orbit_pairs(lag, pairs);
            }
        }
        self.finished = true;
    }

    /// Whether the pair of the burst at `place` at short lag `k` ends within the run.
    fn burst_pair_within(&self, place: usize, k: usize) -> bool {
        self.burst_at(place).is_some_and(|j| self.burst_time(j).add_f64(self.taus[k]).le(self.end))
    }

    /// Short lag `k`'s pairs within the run: how many the bursts have taken (sampled
    /// or counted on their arc) and how many are left. Bursts before the ring took
    /// all theirs; those in it, their lags before their next.
    fn short_pairs(&self, k: usize) -> (u64, u64) {
        let within = self.bursts_within(k);
        let before_ring = within.min(self.origins_next.saturating_sub(BURSTS as u64));
        let (mut taken, mut left) = (before_ring, within.saturating_sub(self.origins_next));
        for j in self.origins_next.saturating_sub(BURSTS as u64)..self.origins_next {
            let place = (j % BURSTS as u64) as usize;
            if self.burst_pair_within(place, k) {
                if k < self.short_next[place] as usize { taken += 1 } else { left += 1 }
            }
        }
        (taken, left)
    }

    /// Per short lag, how many bursts from `origins_next` on (none taken yet) have
    /// their pair at that lag within the run.
    fn first_burst_after_ring(&self) -> Vec<u64> {
        (0..self.n_short()).map(|k| self.bursts_within(k).saturating_sub(self.origins_next)).collect()
    }

    /// How many bursts have their pair at short lag `k` within the run (bursts
    /// `0..n`): estimated, then settled with the exact comparisons the sampling uses.
    fn bursts_within(&self, k: usize) -> u64 {
        let pair_time = |j: u64| self.burst_time(j).add_f64(self.taus[k]);
        let span = self.end.minus(self.origin) - self.taus[k];
        let mut n = (span / self.burst).floor().max(-1.0) as i64 + 1;
        while pair_time(n as u64).le(self.end) {
            n += 1;
        }
        while n > 0 && !pair_time(n as u64 - 1).le(self.end) {
            n -= 1;
        }
        n as u64
    }

    /// The TA lag of long stream `id` and how many of its pairs lie between its
    /// pending one and the end of the run.
    fn remaining_pairs(&self, id: u32) -> (usize, u64) {
        let l = &self.long[(id - FIRST_LONG) as usize];
        let time_of = |j: u64| self.origin.plus(Time::product(j as f64, l.spacing));
        // The last index within the run: estimate, then settle it with the exact
        // comparisons the sampling itself uses.
        let span = self.end.minus(self.origin);
        let mut last = (span / l.spacing).floor().max(0.0) as u64;
        while time_of(last + 1).le(self.end) {
            last += 1;
        }
        while last > 0 && !time_of(last).le(self.end) {
            last -= 1;
        }
        let first = l.next;
        if time_of(last).le(self.end) && last >= first { (l.lag, last - first + 1) } else { (l.lag, 0) }
    }

    /// True when every sample of the run has been taken or counted.
    pub fn is_finished(&self) -> bool {
        self.finished || self.queue.is_empty()
    }

    /// Checks a deserialised sampler (a checkpoint's) of a tracer at time `now` whose
    /// positions lie within `max_coordinate` of the origin on each axis: its fixed
    /// parts (run window, burst spacing, lag grid, stream and ring sizes) are those
    /// of the sampler `params` make; every stream's index lies within the run and its
    /// samples taken are exactly those before its pending ones, all at or before
    /// `now` and those pending at or after it; the queue holds exactly the streams'
    /// pending samples; the pair counts are the streams' own (and the orbit pairs
    /// those left at the end of an eternal orbit), and so are, lag by lag, the
    /// displacement histograms' (over the parameters' bins); the sums are finite and within
    /// what pairs of such positions give. So resuming it indexes nothing out of
    /// range, samples nothing in the past, and merging its sums cannot overflow.
    /// O(lags).
    /// Long on purpose: one flat list of independent checks, each a few lines, read top to bottom.
    pub(crate) fn check(&self, params: &Params, now: Time, max_coordinate: f64) -> Result<(), StateError> {
        let fresh = Sampler::new(params, Time::from_f64(params.equilibrate));
        let fixed = |field: &str, same: bool| {
            if same { Ok(()) } else { Err(StateError::new(field, "is not what the tracer's parameters give")) }
        };
        fixed("sampler.origin", self.origin == fresh.origin)?;
        fixed("sampler.end", self.end == fresh.end)?;
        fixed("sampler.burst", self.burst.to_bits() == fresh.burst.to_bits())?;
        fixed("sampler.taus", self.taus == fresh.taus)?;
        fixed("sampler.origins", self.origins.len() == fresh.origins.len())?;
        fixed("sampler.short_next", self.short_next.len() == fresh.short_next.len())?;
        fixed("sampler.long", self.long.len() == fresh.long.len())?;
        for (i, (l, f)) in self.long.iter().zip(&fresh.long).enumerate() {
            let same = l.lag == f.lag && l.spacing.to_bits() == f.spacing.to_bits() && l.ring.len() == f.ring.len();
            fixed(&format!("sampler.long[{i}]"), same)?;
        }
        for (name, sums, f) in [("sampler.ea", &self.ea, &fresh.ea), ("sampler.ta", &self.ta, &fresh.ta)] {
            if !(sums.taus == f.taus && sums.orbit_r2 == f.orbit_r2 && sums.lags.len() == f.lags.len()) {
                return Err(StateError::new(name, "sums over another lag grid than the tracer's parameters give"));
            }
            let grid = |h: &DisplacementHistogram| (h.bins_per_decade(), h.lags());
            if sums.hist.as_ref().map(grid) != f.hist.as_ref().map(grid) {
                return Err(StateError::new(
                    format!("{name}.hist"),
                    "is not a histogram over the bins and lags the tracer's parameters give",
                ));
            }
        }
        let n_short = self.n_short();
        if let Some(place) = self.short_next.iter().position(|&k| k as usize > n_short) {
            return Err(StateError::new(format!("sampler.short_next[{place}]"), "is past the last short lag"));
        }
        // The sizes are right: every index below is in range.
        let streams = FIRST_LONG + self.long.len() as u32;
        let mut taken_last: Option<QueueKey> = None;
        let mut pending = Vec::new();
        for id in 0..streams {
            let field = || match id {
                EA_STREAM => "sampler.ea_next".to_string(),
                ORIGIN_STREAM => "sampler.origins_next".to_string(),
                _ if id < FIRST_LONG => format!("sampler.short_next[{}]", id - FIRST_BURST),
                _ => format!("sampler.long[{}].next", id - FIRST_LONG),
            };
            // The last sample taken: a burst's counted pairs end on its origin's arc,
            // possibly after `now`, so of a burst only its origin is known taken.
            let last = match id {
                EA_STREAM => self.ea_next.checked_sub(1).map(|j| self.taus.get(j).map(|&t| self.origin.add_f64(t))),
                ORIGIN_STREAM => self.origins_next.checked_sub(1).map(|j| Some(self.burst_time(j))),
                _ if id < FIRST_LONG => None,
                _ => {
                    let l = &self.long[(id - FIRST_LONG) as usize];
                    l.next.checked_sub(1).map(|j| Some(self.origin.plus(Time::product(j as f64, l.spacing))))
                }
            };
            match last {
                None => {}
                Some(Some(t)) if t.le(self.end) && t.le(now) => {
                    let key = QueueKey(t, id);
                    taken_last = Some(taken_last.map_or(key, |k| k.max(key)));
                }
                Some(_) => return Err(StateError::new(field(), "counts samples after the tracer's time")),
            }
            // A sampler finished on an eternal orbit counted the rest instead.
            if let Some(t) = self.stream_time(id).filter(|_| !self.finished) {
                if t.lt(now) {
                    return Err(StateError::new(field(), "leaves a sample before the tracer's time"));
                }
                pending.push(QueueKey(t, id));
            }
        }
        pending.sort();
        let queued: Vec<QueueKey> =
            self.queue.clone().into_sorted_vec().into_iter().map(|Reverse(k)| k).rev().collect();
        if self.finished {
            if !queued.is_empty() {
                return Err(StateError::new("sampler.queue", "is not empty although the sampler has finished"));
            }
        } else {
            if queued != pending {
                return Err(StateError::new("sampler.queue", "is not the streams' pending samples"));
            }
            if let (Some(last), Some(first)) = (taken_last, pending.first())
                && last >= *first
            {
                return Err(StateError::new("sampler", "has taken a sample after one it has not taken yet"));
            }
        }
        self.check_sums(max_coordinate)?;
        let positions =
            [("sampler.ea_origin", std::slice::from_ref(&self.ea_origin)), ("sampler.origins", &self.origins)]
                .into_iter()
                .chain(self.long.iter().map(|l| ("sampler.long.ring", &l.ring[..])));
        for (field, xs) in positions {
            if !xs.iter().all(|x| x.x.abs() <= max_coordinate && x.y.abs() <= max_coordinate) {
                return Err(StateError::new(field, "holds a position the tracer cannot have reached"));
            }
        }
        Ok(())
    }

    /// The pair counts and sums of [`Sampler::check`] (its sizes already checked).
    fn check_sums(&self, max_coordinate: f64) -> Result<(), StateError> {
        for (k, l) in self.ea.lags.iter().enumerate() {
            let field = || format!("sampler.ea.lags[{k}]");
            if l.count != u64::from(k < self.ea_next) || l.orbit_pairs != 0 {
                return Err(StateError::new(field(), "counts other pairs than the EA stream took"));
            }
        }
        // Per lag: (pairs taken, pairs left to the end of an eternal orbit).
        let mut expected = vec![(0u64, 0u64); self.ta.lags.len()];
        for (k, e) in expected.iter_mut().enumerate().take(self.n_short()) {
            let (taken, left) = self.short_pairs(k);
            *e = (taken, if self.finished { left } else { 0 });
        }
        for id in FIRST_LONG..FIRST_LONG + self.long.len() as u32 {
            let (lag, left) = self.remaining_pairs(id);
            let taken = self.long[(id - FIRST_LONG) as usize].next.saturating_sub(ORIGINS_PER_LAG);
            expected[lag] = (taken, if self.finished { left } else { 0 });
        }
        // r^2 of a pair of positions within `max_coordinate` on each axis.
        let r2_max = 8.0 * max_coordinate * max_coordinate;
        for (name, sums) in [("ea", &self.ea), ("ta", &self.ta)] {
            for (k, l) in sums.lags.iter().enumerate() {
                let field = || format!("sampler.{name}.lags[{k}]");
                if name == "ta" && (l.count, l.orbit_pairs) != expected[k] {
                    return Err(StateError::new(field(), "counts other pairs than its stream took"));
                }
                if let Some(h) = &sums.hist
                    && h.total(k) != u128::from(l.count) + u128::from(l.orbit_pairs)
                {
                    return Err(StateError::new(
                        format!("sampler.{name}.hist"),
                        format!("counts {} pairs at lag {k}, its sums {}", h.total(k), l.count + l.orbit_pairs),
                    ));
                }
                let n = l.count as f64;
                for (sum, most) in [(&l.sum_r2, n * r2_max), (&l.sum_r4, n * r2_max * r2_max)] {
                    let within = |x: f64| x.abs() <= most;
                    if !(sum.sum >= 0.0 && within(sum.sum) && within(sum.compensation)) {
                        return Err(StateError::new(field(), "holds a sum that its pairs cannot give"));
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::TAU;
    use crate::params::Rule;

    #[test]
    fn a_row_without_pairs_survives_json() {
        let rows = [
            MsdRow { t: 1e3, count: 0, msd: f64::NAN, msd_err: None, alpha2: None },
            MsdRow { t: 0.01, count: 7, msd: 1e-4, msd_err: Some(3e-6), alpha2: Some(-0.25) },
        ];
        let text = serde_json::to_string(&rows).unwrap();
        assert!(text.contains(r#""msd":null"#), "{text}");
        let back: Vec<MsdRow> = serde_json::from_str(&text).unwrap();
        assert!(back[0].msd.is_nan() && back[0].count == 0);
        assert_eq!(back[1], rows[1]);
    }

    #[test]
    fn lag_grid_is_log_spaced_and_ends_at_t() {
        let g = lag_grid(10, 1000.0);
        assert_eq!(g.len(), 51);
        assert!((g[0] - 0.01).abs() < 1e-15);
        assert!((g[50] - 1000.0).abs() < 1e-9);
        for w in g.windows(2) {
            assert!((w[1] / w[0] - 10f64.powf(0.1)).abs() < 1e-12);
        }
    }

    /// A path of circular arcs with kinks between them, alternately on a wall (unit
    /// circle) and in flight (radius 2), fed to two samplers: one told each arc's
    /// end, which adds the pairs that end on their origin's arc without sampling
    /// them, and one told that every arc ends at once, which samples every pair. The
    /// same pairs at every lag, the same sums up to rounding, and the same
    /// displacement histograms, each pair in it once.
    #[test]
    fn pairs_counted_on_their_arc_are_those_sampled() {
        let params = Params::new(Rule::WallFollow, 0.3, Radius::Finite(2.0), 3000.0);
        assert!(params.hist_bins_per_decade > 0, "the test needs histograms on");
        let mut rng = crate::seeds::SplitMix64::new(8);
        // Arcs: (start time, centre, start direction from the centre, radius).
        let mut arcs = vec![(0.0, Vec2::new(0.0, 1.0), Vec2::new(0.0, -1.0), 1.0)];
        let mut t = 0.0;
        while t < 3100.0 {
            let (t0, c, u, r) = *arcs.last().unwrap_or(&arcs[0]);
            t += 0.05 - 0.5 * rng.next_f64().ln();
            let at = c + u.rotate_by((t - t0) / r) * r;
            let heading = Vec2::from_angle(TAU * rng.next_f64());
            let r = if r == 1.0 { 2.0 } else { 1.0 };
            let centre = at + heading.perp() * r;
            arcs.push((t, centre, (at - centre) * (1.0 / r), r));
        }
        let (mut told, mut untold) = (Sampler::new(&params, Time::ZERO), Sampler::new(&params, Time::ZERO));
        for (s, tell) in [(&mut told, true), (&mut untold, false)] {
            let mut i = 0;
            while let Some(t) = s.next_time() {
                let t64 = t.to_f64();
                while arcs[i + 1].0 <= t64 {
                    i += 1;
                }
                let (t0, c, u, r) = arcs[i];
                let until = if tell { Time::from_f64(arcs[i + 1].0) } else { t };
                s.record(c + u.rotate_by((t64 - t0) / r) * r, Arc { until: Some(until), on_wall: r == 1.0 });
            }
        }
        // The sampled positions are off by the rounding of t (~5e-13 at t = 3000),
        // which puts r^2 at a lag of 0.01 off by ~1e-10 of itself.
        let mut counted = 0;
        for (k, (a, b)) in told.ta.lags.iter().zip(&untold.ta.lags).enumerate() {
            assert_eq!(a.count, b.count, "lag {k}");
            for (x, y) in [(a.sum_r2.value(), b.sum_r2.value()), (a.sum_r4.value(), b.sum_r4.value())] {
                assert!((x - y).abs() <= 1e-9 * y.abs(), "lag {k}: {x} against {y}");
            }
            counted += usize::from(a.sum_r2 != b.sum_r2);
        }
        assert!(counted > 20, "only {counted} lags have pairs counted on their arc");
        // No chord lies within rounding of a bin's edge here, so the bins are equal.
        let (a, b) = (told.ta.hist.as_ref().unwrap(), untold.ta.hist.as_ref().unwrap());
        assert_eq!(a, b, "the counted pairs' histogram is not the sampled pairs'");
        for (k, l) in told.ta.lags.iter().enumerate() {
            assert_eq!(a.total(k), u128::from(l.count + l.orbit_pairs), "lag {k}");
        }
    }

    /// Feeds a known trajectory x(t) = (t, 0) through the sampler, as straight
    /// flights with an event every 0.37: every pair, sampled or counted on its flight,
    /// must give r^2 = tau^2 exactly (up to rounding), and the counts must match the
    /// design.
    #[test]
    fn sampler_pairs_exact_positions_at_every_lag() {
        let params = Params::new(Rule::WallFollow, 0.3, Radius::Infinite, 50_000.0);
        let mut s = Sampler::new(&params, Time::from_f64(0.0));
        let mut samples = 0u64;
        while let Some(t) = s.next_time() {
            let until = Time::from_f64(0.37 * ((t.to_f64() / 0.37).floor() + 1.0));
            s.record(Vec2::new(t.to_f64(), 0.0), Arc { until: Some(until), on_wall: false });
            samples += 1;
        }
        // The short lags below 0.37 end on their origin's flight at least some of the
        // time: those pairs are counted without a sample.
        let pairs: u64 = s.ta.lags.iter().map(|l| l.count).sum();
        assert!(samples < pairs, "{samples} samples for {pairs} pairs: none counted on their flight");

        let taus = lag_grid(10, 50_000.0);
        let b = burst_spacing(&params);
        for (k, tau) in taus.iter().enumerate() {
            let ta = s.ta.totals(k);
            let ea = s.ea.totals(k);
            assert_eq!(ea.count, 1);
            assert!((ea.sum_r2 - tau * tau).abs() < 1e-9 * tau * tau);
            assert!(ta.count > 0, "lag {tau}");
            let mean = ta.sum_r2 / ta.count as f64;
            assert!((mean - tau * tau).abs() < 1e-9 * tau * tau, "lag {tau}: {mean}");
            let expected = if *tau < 4.0 * b {
                ((50_000.0 - tau) / b).floor() as u64 + 1
            } else {
                ((50_000.0 / (tau / 4.0)).floor() as u64 + 1).saturating_sub(4)
            };
            assert!(ta.count.abs_diff(expected) <= 1, "lag {tau}: {} vs {expected}", ta.count);
        }
        // The sampling cost is what the design says: (short lags + ~5) per burst.
        let short = taus.iter().filter(|&&t| t < 4.0 * b).count() as f64;
        let bound = 50_000.0 / b * (short + 6.0) + taus.len() as f64 + 10.0;
        assert!((samples as f64) < bound, "{samples} samples, bound {bound}");
    }
}
