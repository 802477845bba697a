//! One leased task: its tracers (new or from a checkpoint), advanced in short slices
//! of wall time on a rayon pool, and the snapshot and checkpoint it reports.
//!
//! Results do not depend on where the slices end: a tracer paused anywhere and resumed
//! (in this process or, from its checkpoint, in another) gives the same bits.
//! It knows nothing of the coordinator: [`crate::run`] sends what it builds.

use crate::protocol::{SnapshotError, TaskCheckpoint, TaskSnapshot, TaskSpec, task_tracer_seeds};
use rayon::prelude::*;
use sim_core::{CellCache, NoObserver, RunLimit, Tracer};
use std::time::{Duration, Instant};

/// Events a tracer runs in its first slice, before its speed is known.
const FIRST_SLICE_EVENTS: f64 = 2_000.0;
/// A slice grows at most this much over the last one.
const MAX_GROWTH: f64 = 4.0;

struct Slot {
    tracer: Tracer,
    cache: CellCache,
    /// Measured events and simulated time per wall second (None until measured).
    events_per_sec: Option<f64>,
    time_per_sec: Option<f64>,
    last_events: f64,
    last_time: f64,
}

/// Why a task could not start.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    #[error(transparent)]
    Checkpoint(#[from] schemas::CheckpointError),
    #[error("cannot start tracer {index}: {source}")]
    Tracer { index: usize, source: sim_core::SimError },
    #[error(
        "the task has {0} tracers, more than the {max} a task may have (its reports could never be sent); \
         make a campaign with fewer tracers_per_task",
        max = schemas::spec::MAX_TRACERS_PER_TASK
    )]
    TooManyTracers(u32),
}

pub struct TaskRunner {
    task_id: u64,
    slots: Vec<Slot>,
}

impl TaskRunner {
    /// The task's tracers: from `checkpoint` (a TaskCheckpoint JSON string) when given,
    /// else new ones. Built on the current rayon pool.
    pub fn new(spec: &TaskSpec, checkpoint: Option<&str>) -> Result<TaskRunner, TaskError> {
        // `meander init` refuses such specs; a campaign database that holds one anyway
        // fails the task here, with the reason, instead of every worker aborting on the
        // allocation.
        if spec.tracers > schemas::spec::MAX_TRACERS_PER_TASK {
            return Err(TaskError::TooManyTracers(spec.tracers));
        }
        let seeds: Vec<sim_core::Seeds> = (0..spec.tracers).map(|j| task_tracer_seeds(spec.disorder_seed, j)).collect();
        let tracers: Vec<Option<Tracer>> = match checkpoint {
            Some(text) => {
                let cp = TaskCheckpoint::from_json_for(text, spec)?;
                cp.tracers.into_iter().map(Some).collect()
            }
            None => vec![None; seeds.len()],
        };
        let slots: Result<Vec<Slot>, TaskError> = tracers
            .into_par_iter()
            .zip(seeds.par_iter())
            .enumerate()
            .map(|(index, (tracer, seeds))| {
                let mut cache = CellCache::new(Tracer::disorder_for(&spec.params, seeds));
                let tracer = match tracer {
                    Some(t) => t,
                    None => Tracer::new(spec.params, *seeds, &mut cache)
                        .map_err(|source| TaskError::Tracer { index, source })?,
                };
                Ok(Slot {
                    tracer,
                    cache,
                    events_per_sec: None,
                    time_per_sec: None,
                    last_events: FIRST_SLICE_EVENTS,
                    last_time: f64::INFINITY,
                })
            })
            .collect();
        Ok(TaskRunner { task_id: spec.task_id, slots: slots? })
    }

    pub fn is_finished(&self) -> bool {
        self.slots.iter().all(|s| s.tracer.is_finished())
    }

    /// Simulated time reached, summed over the tracers.
    pub fn simulated_time(&self) -> f64 {
        self.slots.iter().map(|s| s.tracer.time()).sum()
    }

    /// Total simulated time the task needs, summed over the tracers.
    pub fn total_time(&self) -> f64 {
        self.slots.iter().map(|s| s.tracer.total_time()).sum()
    }

    pub fn events(&self) -> u64 {
        self.slots.iter().map(|s| s.tracer.counters().events).sum()
    }

    /// Advances every unfinished tracer by about `target` of wall time in all (the
    /// tracers share `threads` threads of the current pool).
    pub fn advance(&mut self, target: Duration, threads: usize) {
        let active = self.slots.iter().filter(|s| !s.tracer.is_finished()).count();
        if active == 0 {
            return;
        }
        // Each tracer gets its share of the threads' time.
        let share = (target.as_secs_f64() * threads as f64 / active as f64).min(target.as_secs_f64()).max(1e-3);
        self.slots.par_iter_mut().filter(|s| !s.tracer.is_finished()).for_each(|slot| slot.advance(share));
    }

    /// The snapshot (accumulators merged in tracer order) and the matching
    /// checkpoint JSON string (typed serialisation: the PCG state is a u128).
    pub fn report_parts(&self) -> Result<(TaskSnapshot, String), SnapshotError> {
        let tracers: Vec<Tracer> = self.slots.iter().map(|s| s.tracer.clone()).collect();
        let snapshot = TaskSnapshot::of(self.task_id, &tracers)?;
        Ok((snapshot, TaskCheckpoint::new(self.task_id, tracers).to_json()))
    }
}

impl Slot {
    /// Runs for about `wall` seconds: as many events and as much simulated time as the
    /// last slice's speed says fit, whichever comes first.
    fn advance(&mut self, wall: f64) {
        let max_events = match self.events_per_sec {
            Some(r) => (r * wall).min(self.last_events * MAX_GROWTH),
            None => FIRST_SLICE_EVENTS,
        }
        .max(100.0) as u64;
        // The smallest step the clock can take: ~4.5 ulps of it (an absolute floor
        // rounded back to the clock late in a run, and a slice that made no progress
        // then never made any again).
        let least_step = (self.tracer.time() * 1e-15).max(1e-9);
        let until =
            self.time_per_sec.map(|r| self.tracer.time() + (r * wall).min(self.last_time * MAX_GROWTH).max(least_step));
        let (t0, e0) = (self.tracer.time(), self.tracer.counters().events);
        let started = Instant::now();
        self.tracer.run(&mut self.cache, RunLimit { until, max_events: Some(max_events) }, &mut NoObserver);
        let secs = started.elapsed().as_secs_f64();
        let de = (self.tracer.counters().events - e0) as f64;
        let dt = self.tracer.time() - t0;
        self.last_events = de.max(100.0);
        self.last_time = dt.max(least_step);
        if secs > 1e-4 {
            self.events_per_sec = Some((de / secs).max(100.0));
            self.time_per_sec = Some((dt / secs).max(1e-6));
        } else {
            // Too quick to measure: let it grow.
            self.events_per_sec = Some(self.last_events * MAX_GROWTH / wall.max(1e-3));
            self.time_per_sec = Some(self.last_time * MAX_GROWTH / wall.max(1e-3));
        }
    }
}

/// Human-readable wall time left for a task, from its progress rate.
pub fn eta(done: f64, total: f64, rate: f64) -> Option<Duration> {
    (rate > 0.0 && total >= done).then(|| Duration::from_secs_f64((total - done) / rate))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_core::{Params, Radius, Rule};

    /// Task 0 of `tracers` tracers at `params`.
    fn task(params: Params, tracers: u32) -> TaskSpec {
        TaskSpec {
            task_id: 0,
            density: params.density,
            radius: params.radius,
            seed_index: 0,
            params,
            tracers,
            disorder_seed: 1,
            checkpoint_every_ms: 1000,
        }
    }

    #[test]
    fn a_task_with_more_tracers_than_allowed_is_refused_before_anything_is_built() {
        let params = Params::new(Rule::WallFollow, 0.3, Radius::Finite(1.0), 10.0);
        let spec = |tracers| task(params, tracers);
        let e = TaskRunner::new(&spec(4_000_000_000), None).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("4000000000 tracers, more than the 100000") && e.contains("fewer tracers_per_task"), "{e}");
        assert!(TaskRunner::new(&spec(2), None).is_ok());
    }

    /// A slice that made no progress (a suspended worker whose measured rate fell to
    /// nothing, say) late in a run: the next ones still do. With an absolute floor of
    /// 1e-9 on the step, `time() + step` rounded back to the clock beyond t ~ 1e7 and
    /// the slot spun without ever advancing.
    #[test]
    fn a_slot_whose_slice_made_no_progress_advances_again() {
        let spec = task(Params::new(Rule::WallFollow, 3e-4, Radius::Infinite, 1e9), 1);
        let Ok(mut runner) = TaskRunner::new(&spec, None) else { panic!("a start") };
        let slot = &mut runner.slots[0];
        slot.tracer.run(&mut slot.cache, RunLimit { until: Some(1e8), max_events: None }, &mut NoObserver);
        let t0 = slot.tracer.time();
        // What a slice that measured dt = 0 leaves.
        slot.last_time = 0.0;
        slot.last_events = 100.0;
        slot.time_per_sec = Some(1e-9);
        slot.events_per_sec = Some(1000.0);
        for _ in 0..15 {
            slot.advance(0.1);
        }
        assert!(slot.tracer.time() > t0 + 1.0, "15 slices went from t = {t0} to {}", slot.tracer.time());
    }
}
