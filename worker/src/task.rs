//! One leased task: its tracers (new or from a checkpoint), advanced in short slices
//! of wall time on a rayon pool, and the snapshot and checkpoint it reports.
//!
//! Results do not depend on where the slices end: a tracer paused anywhere and resumed
//! (in this process or, from its checkpoint, in another) gives the same bits.

use crate::protocol::{
    CHECKPOINT_SCHEMA, SNAPSHOT_SCHEMA, SnapshotCounters, TaskCheckpoint, TaskSnapshot, TaskSpec,
    task_tracer_seeds,
};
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
    #[error("the checkpoint does not parse: {0}")]
    BadCheckpoint(String),
    #[error("the checkpoint does not belong to this task: {0}")]
    WrongCheckpoint(String),
    #[error("cannot start tracer {index}: {source}")]
    Tracer {
        index: usize,
        source: sim_core::SimError,
    },
}

pub struct TaskRunner {
    task_id: u64,
    slots: Vec<Slot>,
}

impl TaskRunner {
    /// The task's tracers: from `checkpoint` (a TaskCheckpoint JSON string) when given,
    /// else new ones. Built on the current rayon pool.
    pub fn new(spec: &TaskSpec, checkpoint: Option<&str>) -> Result<TaskRunner, TaskError> {
        let seeds: Vec<sim_core::Seeds> = (0..spec.tracers)
            .map(|j| task_tracer_seeds(spec.disorder_seed, j))
            .collect();
        let tracers: Vec<Option<Tracer>> = match checkpoint {
            Some(text) => {
                let cp: TaskCheckpoint = serde_json::from_str(text)
                    .map_err(|e| TaskError::BadCheckpoint(e.to_string()))?;
                check_checkpoint(spec, &seeds, &cp)?;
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
        Ok(TaskRunner {
            task_id: spec.task_id,
            slots: slots?,
        })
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
        let active = self
            .slots
            .iter()
            .filter(|s| !s.tracer.is_finished())
            .count();
        if active == 0 {
            return;
        }
        // Each tracer gets its share of the threads' time.
        let share = (target.as_secs_f64() * threads as f64 / active as f64)
            .min(target.as_secs_f64())
            .max(1e-3);
        self.slots
            .par_iter_mut()
            .filter(|s| !s.tracer.is_finished())
            .for_each(|slot| slot.advance(share));
    }

    /// The task's merged accumulators and counters now.
    pub fn snapshot(&self) -> TaskSnapshot {
        let mut ea = self.slots[0].tracer.sampler().ea.clone();
        let mut ta = self.slots[0].tracer.sampler().ta.clone();
        for s in &self.slots[1..] {
            ea.merge(&s.tracer.sampler().ea)
                .expect("the tracers of a task share their lag grid");
            ta.merge(&s.tracer.sampler().ta)
                .expect("the tracers of a task share their lag grid");
        }
        TaskSnapshot {
            schema: SNAPSHOT_SCHEMA.to_string(),
            task_id: self.task_id,
            simulated_time: self.simulated_time(),
            events: self.events(),
            ea,
            ta,
            counters: self.counters(),
        }
    }

    fn counters(&self) -> SnapshotCounters {
        let mut c = SnapshotCounters {
            tracers: self.slots.len() as u32,
            ..SnapshotCounters::default()
        };
        for s in &self.slots {
            let t = s.tracer.counters();
            c.collisions += t.collisions;
            c.never_collided += u32::from(!t.ever_collided());
            c.wall_time += t.wall_time;
            c.finished += u32::from(s.tracer.is_finished());
        }
        c
    }

    /// The checkpoint, as the JSON string the coordinator stores (serialised straight
    /// from the typed struct: the PCG state is a u128).
    pub fn checkpoint(&self) -> String {
        let cp = TaskCheckpoint {
            schema: CHECKPOINT_SCHEMA.to_string(),
            task_id: self.task_id,
            tracers: self.slots.iter().map(|s| s.tracer.clone()).collect(),
        };
        serde_json::to_string(&cp).expect("a tracer always serialises")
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
        let until = self
            .time_per_sec
            .map(|r| self.tracer.time() + (r * wall).min(self.last_time * MAX_GROWTH).max(1e-9));
        let (t0, e0) = (self.tracer.time(), self.tracer.counters().events);
        let started = Instant::now();
        self.tracer.run(
            &mut self.cache,
            RunLimit {
                until,
                max_events: Some(max_events),
            },
            &mut NoObserver,
        );
        let secs = started.elapsed().as_secs_f64();
        let de = (self.tracer.counters().events - e0) as f64;
        let dt = self.tracer.time() - t0;
        self.last_events = de.max(100.0);
        self.last_time = dt.max(1e-9);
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

fn check_checkpoint(
    spec: &TaskSpec,
    seeds: &[sim_core::Seeds],
    cp: &TaskCheckpoint,
) -> Result<(), TaskError> {
    if cp.schema != CHECKPOINT_SCHEMA {
        return Err(TaskError::WrongCheckpoint(format!(
            "schema {:?}, expected {CHECKPOINT_SCHEMA:?}",
            cp.schema
        )));
    }
    if cp.task_id != spec.task_id {
        return Err(TaskError::WrongCheckpoint(format!(
            "it is task {}'s, not task {}'s",
            cp.task_id, spec.task_id
        )));
    }
    if cp.tracers.len() != seeds.len() {
        return Err(TaskError::WrongCheckpoint(format!(
            "{} tracers, the task has {}",
            cp.tracers.len(),
            seeds.len()
        )));
    }
    for (j, (t, s)) in cp.tracers.iter().zip(seeds).enumerate() {
        if t.seeds() != s || *t.params() != spec.params {
            return Err(TaskError::WrongCheckpoint(format!(
                "tracer {j} has other seeds or parameters than the task's"
            )));
        }
    }
    Ok(())
}

/// Human-readable wall time left for a task, from its progress rate.
pub fn eta(done: f64, total: f64, rate: f64) -> Option<Duration> {
    (rate > 0.0 && total >= done).then(|| Duration::from_secs_f64((total - done) / rate))
}
