//! Independent tracers run side by side (rayon) and combined: what `meander
//! simulate` reports. Tracer `i` gets its own disorder and start seeds derived from
//! `(seed, i)`, and results are combined in tracer order, so the numbers do not
//! depend on the number of threads.

use crate::disorder::CellCache;
use crate::histogram::DisplacementHistogram;
use crate::observables::{MsdAccumulator, MsdRow, ensemble_rows};
use crate::params::Params;
use crate::seeds::{derive, stream};
use crate::tracer::{Counters, NoObserver, RunLimit, Seeds, SimError, Tracer};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The seeds of tracer `index` of a `meander simulate` run.
pub fn simulation_seeds(seed: u64, index: u64) -> Seeds {
    Seeds { disorder: derive(seed, stream::DISORDER, index), start: derive(seed, stream::START, index) }
}

/// What one finished tracer leaves behind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TracerResult {
    pub ea: MsdAccumulator,
    pub ta: MsdAccumulator,
    pub counters: Counters,
}

impl TracerResult {
    pub fn of(tracer: &Tracer) -> TracerResult {
        TracerResult { ea: tracer.sampler().ea.clone(), ta: tracer.sampler().ta.clone(), counters: *tracer.counters() }
    }

    /// The memory one tracer's result takes until the ensemble is combined: its two
    /// accumulators (a lag time, an orbit term and the sums per lag) grow with the
    /// number of lags, ~128 bytes per lag (170 lags at T = 1e15 and 10 per decade).
    /// Its histograms are summed as tracers finish (one kept per run, not counted).
    pub fn bytes_for(params: &Params) -> usize {
        let lags = crate::observables::lag_grid(params.lags_per_decade, params.time).len();
        let per_lag = 2 * std::mem::size_of::<f64>() + std::mem::size_of::<crate::observables::LagSums>();
        std::mem::size_of::<TracerResult>() + 2 * lags * per_lag
    }
}

/// Runs one tracer from its start to the end.
pub fn run_tracer(params: &Params, seeds: Seeds) -> Result<TracerResult, SimError> {
    run_tracer_in(&mut CellCache::new(Tracer::disorder_for(params, &seeds)), params, seeds)
}

/// [`run_tracer`] in `cache`, reset for the tracer's disorder (a cache only changes
/// speed, never a result).
fn run_tracer_in(cache: &mut CellCache, params: &Params, seeds: Seeds) -> Result<TracerResult, SimError> {
    cache.reset(Tracer::disorder_for(params, &seeds));
    let mut tracer = Tracer::new(*params, seeds, cache)?;
    tracer.run(cache, RunLimit::default(), &mut NoObserver);
    Ok(TracerResult::of(&tracer))
}

/// Ensemble summary over tracers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TracersSummary {
    pub never_collided_fraction: f64,
    pub collisions_mean: f64,
    pub wall_time_fraction: f64,
}

/// The combined result of many tracers.
#[derive(Clone, Debug, PartialEq)]
pub struct EnsembleResult {
    pub ea: Vec<MsdRow>,
    pub ta: Vec<MsdRow>,
    /// The tracers' displacement histograms, summed (when the parameters keep them).
    pub ea_hist: Option<DisplacementHistogram>,
    pub ta_hist: Option<DisplacementHistogram>,
    pub summary: TracersSummary,
    pub events: u64,
    /// Per tracer, in tracer order (their histograms are summed above, not kept here).
    pub tracers: Vec<TracerResult>,
}

/// Finished tracers' results, in tracer order, with their histograms taken out and
/// summed: exact integer sums, so the grouping rayon picks does not matter, and a
/// run keeps one histogram in memory instead of one per tracer.
#[derive(Default)]
struct Collected {
    results: Vec<TracerResult>,
    ea_hist: Option<DisplacementHistogram>,
    ta_hist: Option<DisplacementHistogram>,
}

/// `sum += h` (the tracers of one run share their bins and lags).
fn add_histogram(sum: &mut Option<DisplacementHistogram>, h: Option<DisplacementHistogram>) {
    match (sum.as_mut(), h) {
        (Some(s), Some(h)) => s.merge(&h).expect("the tracers of one run share their bins and lags"),
        (None, h) => *sum = h,
        (Some(_), None) => {}
    }
}

impl Collected {
    fn push(mut self, mut r: TracerResult) -> Collected {
        add_histogram(&mut self.ea_hist, r.ea.hist.take());
        add_histogram(&mut self.ta_hist, r.ta.hist.take());
        self.results.push(r);
        self
    }

    fn append(mut self, o: Collected) -> Collected {
        add_histogram(&mut self.ea_hist, o.ea_hist);
        add_histogram(&mut self.ta_hist, o.ta_hist);
        self.results.extend(o.results);
        self
    }
}

/// Combines per-tracer results, in the order given.
fn combine(params: &Params, collected: Collected) -> EnsembleResult {
    let Collected { results, ea_hist, ta_hist } = collected;
    let ea: Vec<&MsdAccumulator> = results.iter().map(|r| &r.ea).collect();
    let ta: Vec<&MsdAccumulator> = results.iter().map(|r| &r.ta).collect();
    let n = results.len().max(1) as f64;
    let summary = TracersSummary {
        never_collided_fraction: results.iter().filter(|r| !r.counters.ever_collided()).count() as f64 / n,
        collisions_mean: results.iter().map(|r| r.counters.collisions as f64).sum::<f64>() / n,
        wall_time_fraction: results.iter().map(|r| r.counters.wall_time).sum::<f64>() / (n * params.time),
    };
    EnsembleResult {
        ea: ensemble_rows(&ea),
        ta: ensemble_rows(&ta),
        ea_hist,
        ta_hist,
        summary,
        events: results.iter().map(|r| r.counters.events).sum(),
        tracers: results,
    }
}

/// Runs `tracers` independent tracers on the current rayon pool.
pub fn simulate(params: &Params, tracers: u64, seed: u64) -> Result<EnsembleResult, SimError> {
    params.validate()?;
    // One cache per thread, reset for each tracer: a short tracer then allocates
    // nothing. Fold and reduce keep the tracers in order (each fold is a contiguous
    // run of them, and the reduction joins neighbours).
    let fresh = || CellCache::new(Tracer::disorder_for(params, &simulation_seeds(seed, 0)));
    let collected = (0..tracers)
        .into_par_iter()
        .map_init(fresh, |cache, i| run_tracer_in(cache, params, simulation_seeds(seed, i)))
        .try_fold(Collected::default, |c, r| r.map(|r| c.push(r)))
        .try_reduce(Collected::default, |a, b| Ok(a.append(b)))?;
    Ok(combine(params, collected))
}
