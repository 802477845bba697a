//! Mean-square displacement observables: the lag grid, mergeable per-lag
//! accumulators, the sampler that feeds them from a trajectory, and the statistics
//! across groups of tracers.
//!
//! Every pair counted uses two exact positions of the trajectory (no block
//! averaging). The time average (TA) uses, for each lag `tau`:
//! * long lags (`tau >= M B`): origins every `tau / M`, so a lag costs `M T / tau`
//!   samples and a ring of `M` positions, whatever the run length;
//! * short lags: "bursts" of origins every `B` time units, each followed by one
//!   sample per short lag.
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
                Radius::Finite(r) => {
                    let s = libm::sin(t / (2.0 * r));
                    4.0 * r * r * s * s
                }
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

/// The streams of sample times a trajectory must be evaluated at, and the
/// accumulators they feed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Sampler {
    origin: Time,
    end: Time,
    burst: f64,
    taus: Vec<f64>,
    ea_next: usize,
    ea_origin: Vec2,
    /// Burst origins: next index to record and a ring of the last few.
    origins_next: u64,
    origins: Vec<Vec2>,
    /// Short lags: for each, the burst index whose end sample is pending.
    short_next: Vec<u64>,
    long: Vec<LongStream>,
    queue: BinaryHeap<Reverse<QueueKey>>,
    pub ea: MsdAccumulator,
    pub ta: MsdAccumulator,
    finished: bool,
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
const FIRST_SHORT: u32 = 2;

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
            origins: vec![Vec2::default(); ORIGINS_PER_LAG as usize + 2],
            short_next: vec![0; n_short],
            long,
            queue: BinaryHeap::new(),
            ea: MsdAccumulator::new(taus.clone(), params.radius).with_histogram(params.hist_bins_per_decade),
            ta: MsdAccumulator::new(taus.clone(), params.radius).with_histogram(params.hist_bins_per_decade),
            taus,
            finished: false,
        };
        for id in 0..(FIRST_SHORT as usize + n_short + s.long.len()) as u32 {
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
        let mut left = vec![0; self.taus.len()];
        for id in FIRST_SHORT..FIRST_SHORT + (self.short_next.len() + self.long.len()) as u32 {
            let (lag, n) = self.remaining_pairs(id);
            left[lag] = n;
        }
        left
    }

    fn burst_time(&self, j: u64) -> Time {
        self.origin.plus(Time::product(j as f64, self.burst))
    }

    /// Stream `id`'s index: of its pending sample, and how many it has taken.
    #[inline]
    fn index(&self, id: u32) -> u64 {
        match id {
            EA_STREAM => self.ea_next as u64,
            ORIGIN_STREAM => self.origins_next,
            _ => {
                let s = (id - FIRST_SHORT) as usize;
                match self.short_next.get(s) {
                    Some(&j) => j,
                    None => self.long[s - self.short_next.len()].next,
                }
            }
        }
    }

    /// The time of stream `id`'s sample `j` (`None`: the EA stream has no lag `j`).
    #[inline]
    fn sample_time(&self, id: u32, j: u64) -> Option<Time> {
        Some(match id {
            EA_STREAM => self.origin.add_f64(*self.taus.get(usize::try_from(j).ok()?)?),
            ORIGIN_STREAM => self.burst_time(j),
            _ => self.pair_time(id, j),
        })
    }

    /// The time of pair stream `id`'s sample `j` (a short lag's end sample after
    /// burst `j`, or a long lag's sample `j`).
    #[inline]
    fn pair_time(&self, id: u32, j: u64) -> Time {
        let s = (id - FIRST_SHORT) as usize;
        if s < self.short_next.len() {
            self.burst_time(j).add_f64(self.taus[s])
        } else {
            let l = &self.long[s - self.short_next.len()];
            self.origin.plus(Time::product(j as f64, l.spacing))
        }
    }

    /// The time of stream `id`'s pending sample, if it is within the run.
    #[inline]
    fn stream_time(&self, id: u32) -> Option<Time> {
        self.sample_time(id, self.index(id)).filter(|t| t.le(self.end))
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

    /// Records the position at [`Sampler::next_time`].
    pub fn record(&mut self, x: Vec2) {
        let Some(&Reverse(QueueKey(_, id))) = self.queue.peek() else {
            return;
        };
        self.apply(id, x);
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
    }

    fn apply(&mut self, id: u32, x: Vec2) {
        match id {
            EA_STREAM => {
                let r2 = (x - self.ea_origin).norm2();
                self.ea.add(self.ea_next, r2);
                self.ea_next += 1;
            }
            ORIGIN_STREAM => {
                if self.origins_next == 0 {
                    self.ea_origin = x;
                }
                let n = self.origins.len() as u64;
                self.origins[(self.origins_next % n) as usize] = x;
                self.origins_next += 1;
            }
            _ => {
                let s = (id - FIRST_SHORT) as usize;
                if s < self.short_next.len() {
                    let n = self.origins.len() as u64;
                    let o = self.origins[(self.short_next[s] % n) as usize];
                    self.ta.add(s, (x - o).norm2());
                    self.short_next[s] += 1;
                } else {
                    let l = &mut self.long[s - self.short_next.len()];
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
                _ => {
                    let s = (id - FIRST_SHORT) as usize;
                    if s < self.short_next.len() {
                        self.burst_time(self.short_next[s]).lt(since)
                    } else {
                        let l = &self.long[s - self.short_next.len()];
                        l.next < ORIGINS_PER_LAG
                            || self.origin.plus(Time::product((l.next - ORIGINS_PER_LAG) as f64, l.spacing)).lt(since)
                    }
                }
            };
            self.queue.pop();
            if needed {
                self.apply(id, position(t));
                self.schedule(id);
            } else if id > ORIGIN_STREAM {
                self.count_orbit_pairs(id);
            }
        }
        self.finished = true;
    }

    /// Counts the remaining pairs of stream `id` (all on the orbit) up to the end.
    fn count_orbit_pairs(&mut self, id: u32) {
        let (lag, pairs) = self.remaining_pairs(id);
        self.ta.add_orbit_pairs(lag, pairs);
    }

    /// The TA lag of pair stream `id` and how many of its pairs lie between its
    /// pending one and the end of the run.
    fn remaining_pairs(&self, id: u32) -> (usize, u64) {
        let s = (id - FIRST_SHORT) as usize;
        let first = self.index(id);
        let lag = if s < self.short_next.len() { s } else { self.long[s - self.short_next.len()].lag };
        let time_of = |j: u64| self.pair_time(id, j);
        // The last index within the run: estimate, then settle it with the exact
        // comparisons the sampling itself uses.
        let (offset, spacing) = if s < self.short_next.len() {
            (self.taus[s], self.burst)
        } else {
            (0.0, self.long[s - self.short_next.len()].spacing)
        };
        let span = self.end.minus(self.origin) - offset;
        let mut last = (span / spacing).floor().max(0.0) as u64;
        while time_of(last + 1).le(self.end) {
            last += 1;
        }
        while last > 0 && !time_of(last).le(self.end) {
            last -= 1;
        }
        if time_of(last).le(self.end) && last >= first { (lag, last - first + 1) } else { (lag, 0) }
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
        // The sizes are right: every index below is in range.
        let streams = FIRST_SHORT + (self.short_next.len() + self.long.len()) as u32;
        let mut taken_last: Option<QueueKey> = None;
        let mut pending = Vec::new();
        for id in 0..streams {
            let j = self.index(id);
            let field = || match id {
                EA_STREAM => "sampler.ea_next".to_string(),
                ORIGIN_STREAM => "sampler.origins_next".to_string(),
                _ if ((id - FIRST_SHORT) as usize) < self.short_next.len() => {
                    format!("sampler.short_next[{}]", id - FIRST_SHORT)
                }
                _ => format!("sampler.long[{}].next", (id - FIRST_SHORT) as usize - self.short_next.len()),
            };
            if j > 0 {
                match self.sample_time(id, j - 1) {
                    Some(t) if t.le(self.end) && t.le(now) => {
                        let key = QueueKey(t, id);
                        taken_last = Some(taken_last.map_or(key, |k| k.max(key)));
                    }
                    _ => return Err(StateError::new(field(), format!("= {j} counts samples after the tracer's time"))),
                }
            }
            // A sampler finished on an eternal orbit counted the rest instead.
            if let Some(t) = self.stream_time(id).filter(|_| !self.finished) {
                if t.lt(now) {
                    return Err(StateError::new(field(), format!("= {j} leaves a sample before the tracer's time")));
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
        let n_short = self.short_next.len();
        for (k, l) in self.ea.lags.iter().enumerate() {
            let field = || format!("sampler.ea.lags[{k}]");
            if l.count != u64::from(k < self.ea_next) || l.orbit_pairs != 0 {
                return Err(StateError::new(field(), "counts other pairs than the EA stream took"));
            }
        }
        let mut expected = vec![(0u64, 0u64); self.ta.lags.len()];
        for id in FIRST_SHORT..FIRST_SHORT + (n_short + self.long.len()) as u32 {
            let s = (id - FIRST_SHORT) as usize;
            let (lag, left) = self.remaining_pairs(id);
            let taken = if s < n_short { self.index(id) } else { self.index(id).saturating_sub(ORIGINS_PER_LAG) };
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

    /// Feeds a known trajectory x(t) = (t, 0) through the sampler: every pair must
    /// give r^2 = tau^2 exactly (up to rounding), and the counts must match the design.
    #[test]
    fn sampler_pairs_exact_positions_at_every_lag() {
        let params = Params::new(Rule::WallFollow, 0.3, Radius::Finite(1.0), 50_000.0);
        let mut s = Sampler::new(&params, Time::from_f64(0.0));
        let mut samples = 0u64;
        while let Some(t) = s.next_time() {
            s.record(Vec2::new(t.to_f64(), 0.0));
            samples += 1;
        }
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
