//! The coordinator's HTTP protocol (JSON bodies) and the documents it carries.
//!
//! Routes (all but `GET /health` need `Authorization: Bearer <token>`):
//! - `POST /v1/lease` [`LeaseRequest`] -> 200 [`LeaseResponse`], or 204 when nothing
//!   is leasable now. Every answer has the header [`CAMPAIGN_HEADER`]: `done` (no
//!   task queued or running: a worker may exit) or `pending`.
//! - `POST /v1/report` [`ReportRequest`] -> 200 [`ReportResponse`]; 409 for a stale
//!   lease, a seq that does not advance or a snapshot whose simulated time goes back.
//! - `POST /v1/heartbeat` [`HeartbeatRequest`] -> 200 [`HeartbeatResponse`] / 409.
//! - `POST /v1/release` [`ReleaseRequest`] -> 200 [`OkResponse`]: the task goes back
//!   to the queue with its latest checkpoint (send the final report first).
//! - `POST /v1/fail` [`FailRequest`] -> 200 [`OkResponse`]: one attempt used; after
//!   `max_attempts` the task is failed with the reason.
//! - `GET /v1/status` -> the `meander.status/1` document.
//! - `GET /v1/task-counts` -> `{queued, running, done, failed}`: that document's
//!   `tasks` alone (what `meander slurm autoscale` reads at each look).
//! - `GET /v1/results` -> the `meander.results/2` document (as `meander results
//!   --format json` prints it).
//! - `GET /v1/slurm-jobs` -> `[{job_id, kind, array_size}]`, the recorded SLURM jobs,
//!   oldest first; `POST /v1/slurm-jobs` records one that `meander slurm` submitted
//!   (200 [`OkResponse`], 400 for an unknown kind).
//! - `POST /v1/stop` [`StopRequest`] -> 200 [`OkResponse`]: the coordinator stops
//!   (drained first, or at once), as on SIGUSR2 or SIGTERM (`meander stop`).
//! - Errors: [`ErrorResponse`] with 400 (bad JSON, schema mismatch, a checkpoint
//!   that is not this task's or is damaged), 401 (token), 404, 409, 413 (body over
//!   [`MAX_BODY_BYTES`]).

use crate::{CheckpointSchema, SnapshotSchema, task_tracer_seeds};
use serde::{Deserialize, Serialize};
use sim_core::histogram::json_bound;
use sim_core::math::Time;
use sim_core::observables::Sampler;
use sim_core::{CellCache, MsdAccumulator, ObstacleSource, Params, Radius, SimError, StateError, Tracer};

/// The response header telling a worker whether the campaign is over.
pub const CAMPAIGN_HEADER: &str = "x-meander-campaign";
/// Largest request body the coordinator reads.
pub const MAX_BODY_BYTES: usize = 32 * 1024 * 1024;

/// Everything a worker needs to run a task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    pub task_id: u64,
    pub density: f64,
    pub radius: Radius,
    pub seed_index: u32,
    pub params: Params,
    /// Tracers in this task; tracer `j` has seeds `task_tracer_seeds(disorder_seed, j)`.
    pub tracers: u32,
    pub disorder_seed: u64,
    pub checkpoint_every_ms: u64,
}

impl TaskSpec {
    /// Tracer `j` of this task at its start, with its obstacle cache.
    pub fn new_tracer(&self, j: u32) -> Result<(Tracer, CellCache), SimError> {
        let seeds = task_tracer_seeds(self.disorder_seed, j);
        let mut cache = CellCache::new(Tracer::disorder_for(&self.params, &seeds));
        let tracer = Tracer::new(self.params, seeds, &mut cache)?;
        Ok((tracer, cache))
    }

    /// The obstacle cache of a (resumed) tracer of this task.
    pub fn cache_for(&self, tracer: &Tracer) -> CellCache {
        CellCache::new(Tracer::disorder_for(tracer.params(), tracer.seeds()))
    }
}

/// Why a checkpoint is not acceptable for a task.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint does not parse: {0}")]
    Parse(String),
    #[error("checkpoint is for task {found}, not task {expected}")]
    WrongTask { expected: u64, found: u64 },
    #[error("checkpoint has {found} tracers, the task has {expected}")]
    TracerCount { expected: u32, found: usize },
    #[error("checkpoint tracer {0} has other parameters or seeds than the task")]
    WrongTracer(usize),
    #[error(
        "checkpoint tracer {tracer} is damaged ({error}), so it cannot be resumed: the worker that made it, or \
         this copy, is faulty; the task runs again from its last accepted checkpoint, and if that is the damaged \
         one and the task fails for good, `meander retry --dir D --from-scratch` runs it again from the start"
    )]
    Damaged { tracer: usize, error: StateError },
}

/// A task's full state: every tracer, resumable bit for bit. Stored by the
/// coordinator as an opaque string and handed back verbatim.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskCheckpoint {
    pub schema: CheckpointSchema,
    pub task_id: u64,
    pub tracers: Vec<Tracer>,
}

impl TaskCheckpoint {
    pub fn new(task_id: u64, tracers: Vec<Tracer>) -> TaskCheckpoint {
        TaskCheckpoint { schema: CheckpointSchema, task_id, tracers }
    }

    /// Typed serialisation straight to a string (keeps the u128 RNG states exact).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a checkpoint always serialises")
    }

    /// Parses a checkpoint (no task check).
    pub fn from_json(s: &str) -> Result<TaskCheckpoint, CheckpointError> {
        serde_json::from_str(s).map_err(|e| CheckpointError::Parse(e.to_string()))
    }

    /// Parses a checkpoint and checks it belongs to `task`: same id, tracer count,
    /// parameters, seeds and lag grid.
    pub fn from_json_for(s: &str, task: &TaskSpec) -> Result<TaskCheckpoint, CheckpointError> {
        let c = TaskCheckpoint::from_json(s)?;
        c.check(task)?;
        Ok(c)
    }

    /// Every tracer is validated against its obstacles ([`Tracer::validate`]):
    /// merging the tracers' MSD sums ([`TaskSnapshot::of`]), reading them out and
    /// resuming the tracers cannot panic, overflow or run away for a checkpoint that
    /// passes, whatever its numbers.
    pub fn check(&self, task: &TaskSpec) -> Result<(), CheckpointError> {
        if self.task_id != task.task_id {
            return Err(CheckpointError::WrongTask { expected: task.task_id, found: self.task_id });
        }
        if self.tracers.len() != task.tracers as usize {
            return Err(CheckpointError::TracerCount { expected: task.tracers, found: self.tracers.len() });
        }
        // The tracers of a task share its disorder, and so one obstacle cache.
        let mut cache: Option<CellCache> = None;
        for (j, t) in self.tracers.iter().enumerate() {
            if *t.params() != task.params || *t.seeds() != task_tracer_seeds(task.disorder_seed, j as u32) {
                return Err(CheckpointError::WrongTracer(j));
            }
            let disorder = Tracer::disorder_for(t.params(), t.seeds());
            let cache = match cache.take() {
                Some(c) if *c.disorder() == disorder => cache.insert(c),
                _ => cache.insert(CellCache::new(disorder)),
            };
            t.validate(cache).map_err(|error| CheckpointError::Damaged { tracer: j, error })?;
        }
        Ok(())
    }

    pub fn all_finished(&self) -> bool {
        self.tracers.iter().all(Tracer::is_finished)
    }
}

/// Upper bounds on the bytes a task's reports take: a [`ReportRequest`] body carries
/// every tracer's state (its checkpoint, escaped as a JSON string) and the task's
/// merged sums, both growing with the lags; `meander init` refuses tasks whose
/// reports could not be sent (larger than [`MAX_BODY_BYTES`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ReportSize {
    /// Per tracer, in the checkpoint string.
    pub per_tracer: u64,
    /// The snapshot and the rest of the body, once per report (but for the
    /// snapshot's histograms, which grow with the tracers).
    pub fixed: u64,
    histograms: Option<HistogramBound>,
}

/// What bounds the counts of a snapshot's displacement histograms: the lags, and at
/// most how many pairs one tracer counts at each.
#[derive(Clone, Debug, PartialEq)]
struct HistogramBound {
    bins_per_decade: u32,
    taus: Vec<f64>,
    ea_pairs: Vec<u64>,
    ta_pairs: Vec<u64>,
}

impl HistogramBound {
    /// Of the histograms of `tracers` tracers' pairs: EA and TA, or one tracer's when
    /// `tracers` is 1, `(bytes, quotes)`.
    fn of(&self, tracers: u64) -> (u64, u64) {
        let times = |pairs: &[u64]| pairs.iter().map(|p| p.saturating_mul(tracers)).collect::<Vec<u64>>();
        let (ea, ea_quotes) = json_bound(self.bins_per_decade, &self.taus, &times(&self.ea_pairs));
        let (ta, ta_quotes) = json_bound(self.bins_per_decade, &self.taus, &times(&self.ta_pairs));
        (ea + ta, ea_quotes + ta_quotes)
    }
}

/// What a state's JSON holds besides its numbers and quotes: room for the
/// longest segment (a slide names its disc) and the report's own fields.
const REPORT_SLACK: u64 = 1024;

impl ReportSize {
    /// The bounds at `params` (valid parameters). The layout of a tracer's state is
    /// at its largest at its start (the lag grid, and every sampling stream queued;
    /// more lags are sampled in long streams, which hold positions, at higher
    /// density), and its numbers change length: each is counted here at its longest
    /// (24 characters for an f64, 39 for the RNG's u128 words). The displacement
    /// histograms, empty at the start, are bounded by the pairs each lag counts
    /// ([`json_bound`]): one per lag in a tracer's EA, at most what its streams take
    /// in its TA, and the tracers' sums in the snapshot.
    pub fn of(params: &Params) -> ReportSize {
        let text = |json: Result<String, serde_json::Error>| json_text_bound(&json.expect("a state always serialises"));
        let fresh = Sampler::new(params, Time::ZERO);
        let sampler = text(serde_json::to_string(&fresh));
        // The rest of a tracer's state, from one in an empty plane (which always has
        // a start) with its own sampler taken out.
        let empty = Params { density: 0.0, geometry: sim_core::Geometry::Plane, ..*params };
        let seeds = task_tracer_seeds(0, 0);
        let mut cache = CellCache::new(Tracer::disorder_for(&empty, &seeds));
        let rest = Tracer::new(empty, seeds, &mut cache).map_or(TextBound { bytes: 0, quotes: 0 }, |t| {
            let own = text(serde_json::to_string(t.sampler()));
            let whole = text(serde_json::to_string(&t));
            TextBound { bytes: whole.bytes - own.bytes, quotes: whole.quotes - own.quotes }
        });
        let histograms = (params.hist_bins_per_decade > 0).then(|| HistogramBound {
            bins_per_decade: params.hist_bins_per_decade,
            taus: fresh.ta.taus.clone(),
            ea_pairs: vec![1; fresh.ta.taus.len()],
            ta_pairs: fresh.ta_pairs_left(),
        });
        // In the report the checkpoint is a JSON string: every quote gains a backslash.
        let (counts, count_quotes) = histograms.as_ref().map_or((0, 0), |h| h.of(1));
        let per_tracer =
            rest.bytes + rest.quotes + sampler.bytes + sampler.quotes + counts + count_quotes + REPORT_SLACK;
        // The snapshot: the sampler's two accumulators (within its bound) and counters.
        let fixed = sampler.bytes + 2 * REPORT_SLACK;
        ReportSize { per_tracer, fixed, histograms }
    }

    /// The bound on a report of `tracers` tracers.
    pub fn body(&self, tracers: u32) -> u64 {
        let snapshot_counts = self.histograms.as_ref().map_or(0, |h| h.of(u64::from(tracers)).0);
        self.fixed + snapshot_counts + u64::from(tracers) * self.per_tracer
    }

    /// The most tracers whose reports fit in [`MAX_BODY_BYTES`] (the bound grows with
    /// them: found by bisection).
    pub fn max_tracers(&self) -> u64 {
        let fits = |n: u64| self.body(u32::try_from(n).unwrap_or(u32::MAX)) <= MAX_BODY_BYTES as u64;
        // Each tracer takes at least `per_tracer`: more than that many never fit.
        let (mut lo, mut hi) = (0u64, MAX_BODY_BYTES as u64 / self.per_tracer.max(1) + 1);
        // fits(lo), and not fits(hi).
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if fits(mid) { lo = mid } else { hi = mid }
        }
        lo
    }
}

/// A bound on a JSON text's length when each of its numbers is as long as it can
/// be, and its count of quotes.
#[derive(Clone, Copy, Debug, PartialEq)]
struct TextBound {
    bytes: u64,
    quotes: u64,
}

fn json_text_bound(json: &str) -> TextBound {
    /// The longest f64 serde_json writes (`-2.2250738585072014e-308`).
    const LONGEST_FLOAT: u64 = 24;
    /// The longest integer (a u128).
    const LONGEST_INTEGER: u64 = 39;
    let (mut bytes, mut quotes, mut number, mut in_string, mut escaped) = (0u64, 0u64, 0u64, false, false);
    let end_number = |number: &mut u64, bytes: &mut u64| {
        if *number > 0 {
            *bytes += if *number > LONGEST_FLOAT { LONGEST_INTEGER } else { LONGEST_FLOAT };
            *number = 0;
        }
    };
    for c in json.bytes() {
        if in_string {
            bytes += 1;
            match (escaped, c) {
                (true, _) => escaped = false,
                (false, b'\\') => escaped = true,
                (false, b'"') => {
                    in_string = false;
                    quotes += 1;
                }
                _ => {}
            }
        } else if matches!(c, b'0'..=b'9' | b'-') || number > 0 && matches!(c, b'+' | b'.' | b'e' | b'E') {
            number += 1;
        } else {
            end_number(&mut number, &mut bytes);
            bytes += 1;
            if c == b'"' {
                in_string = true;
                quotes += 1;
            }
        }
    }
    end_number(&mut number, &mut bytes);
    TextBound { bytes, quotes }
}

/// Counters summed over a task's tracers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SnapshotCounters {
    pub collisions: u64,
    /// Tracers that never hit an obstacle (so far).
    pub never_collided: u32,
    /// Time spent sliding on walls, summed.
    pub wall_time: f64,
    pub tracers: u32,
    /// Tracers that reached the end of their run.
    pub finished: u32,
}

/// A task's partial (or, when done, final) result: what the coordinator merges.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSnapshot {
    pub schema: SnapshotSchema,
    pub task_id: u64,
    /// Sum over tracers of the simulated time reached (including equilibration).
    pub simulated_time: f64,
    /// Events summed over tracers.
    pub events: u64,
    /// EA and TA MSD sums, merged over the tracers in tracer order.
    pub ea: MsdAccumulator,
    pub ta: MsdAccumulator,
    pub counters: SnapshotCounters,
}

/// Why tracers make no snapshot.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SnapshotError {
    #[error("a snapshot needs at least one tracer")]
    NoTracers,
    #[error("tracer {0} has MSD sums over another lag grid than tracer 0")]
    LagGrid(usize),
}

impl TaskSnapshot {
    /// The snapshot of a task's tracers (merged in tracer order). The tracers of a
    /// checked checkpoint ([`TaskCheckpoint::check`]) always make one.
    pub fn of(task_id: u64, tracers: &[Tracer]) -> Result<TaskSnapshot, SnapshotError> {
        let first = tracers.first().ok_or(SnapshotError::NoTracers)?;
        let mut ea = first.sampler().ea.clone();
        let mut ta = first.sampler().ta.clone();
        for (i, t) in tracers.iter().enumerate().skip(1) {
            ea.merge(&t.sampler().ea).map_err(|_| SnapshotError::LagGrid(i))?;
            ta.merge(&t.sampler().ta).map_err(|_| SnapshotError::LagGrid(i))?;
        }
        let mut counters = SnapshotCounters { tracers: tracers.len() as u32, ..SnapshotCounters::default() };
        let mut events = 0;
        let mut simulated_time = 0.0;
        for t in tracers {
            let c = t.counters();
            counters.collisions += c.collisions;
            counters.never_collided += u32::from(!c.ever_collided());
            counters.wall_time += c.wall_time;
            counters.finished += u32::from(t.is_finished());
            events += c.events;
            simulated_time += t.time();
        }
        Ok(TaskSnapshot { schema: SnapshotSchema, task_id, simulated_time, events, ea, ta, counters })
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a snapshot always serialises")
    }

    pub fn from_json(s: &str) -> Result<TaskSnapshot, serde_json::Error> {
        serde_json::from_str(s)
    }
}

/// `POST /v1/lease`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaseRequest {
    /// Free-form worker id (host:pid, SLURM job id, ...), for status and logs.
    pub worker: String,
    /// Threads the worker will put on the task.
    pub threads: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaseResponse {
    pub lease_id: String,
    pub task: TaskSpec,
    /// The task's latest accepted checkpoint (a [`TaskCheckpoint`] JSON string), to
    /// resume from; `None`: start the tracers afresh.
    pub checkpoint: Option<String>,
    /// The lease ends this long after the last report or heartbeat.
    pub lease_timeout_ms: u64,
    /// Send a heartbeat at least this often.
    pub heartbeat_ms: u64,
}

/// `POST /v1/report`: progress of a leased task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReportRequest {
    pub lease_id: String,
    pub task_id: u64,
    /// Strictly increasing per lease.
    pub seq: u64,
    pub snapshot: TaskSnapshot,
    /// A [`TaskCheckpoint`] JSON string matching the snapshot.
    pub checkpoint: String,
    /// The task is finished: the snapshot is final and the lease ends.
    pub done: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReportResponse {
    pub accepted: bool,
    /// Milliseconds from now until the lease expires (relative: clocks need not
    /// agree); 0 once the task is done.
    pub lease_expires_ms: u64,
}

/// `POST /v1/heartbeat`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeartbeatRequest {
    pub lease_id: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeartbeatResponse {
    /// Milliseconds from now until the lease expires.
    pub lease_expires_ms: u64,
}

/// `POST /v1/release`: give a task back (shutdown, walltime).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReleaseRequest {
    pub lease_id: String,
    pub task_id: u64,
    /// A checkpoint newer than the last report (kept only if `seq` advances and it
    /// parses as this task's); usually `None`: send the final report first.
    #[serde(default)]
    pub checkpoint: Option<String>,
    pub seq: u64,
}

/// `POST /v1/fail`: the task cannot run here (simulation error, ...).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FailRequest {
    pub lease_id: String,
    pub task_id: u64,
    pub reason: String,
}

/// `POST /v1/stop`: what `meander stop` asks of the coordinator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StopRequest {
    /// Drain first (lease nothing more, wait for the running leases' last reports
    /// and releases), as on SIGUSR2; false: stop at once, as on SIGTERM.
    pub drain: bool,
}

/// The body of 200 answers to release and fail.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OkResponse {
    pub ok: bool,
}

/// The body of every 4xx/5xx answer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorResponse {
    pub error: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CampaignSpec;
    use sim_core::{NoObserver, RunLimit};

    fn task() -> TaskSpec {
        let spec = CampaignSpec::from_toml(
            "name='t'\nrule='wall-follow'\ntime=200\n[grid]\ndensity=[0.2]\nradius=[1.5]\nseeds=1\n[run]\ntracers_per_task=3\n",
        )
        .unwrap();
        spec.task_spec(0, spec.points()[0], 0)
    }

    #[test]
    fn checkpoint_round_trip_resumes_bit_for_bit() {
        let task = task();
        let mut pairs: Vec<(Tracer, CellCache)> = (0..task.tracers).map(|j| task.new_tracer(j).unwrap()).collect();
        for (t, c) in pairs.iter_mut() {
            t.run(c, RunLimit { until: Some(37.5), max_events: None }, &mut NoObserver);
        }
        let cp = TaskCheckpoint::new(task.task_id, pairs.iter().map(|p| p.0.clone()).collect());
        let text = cp.to_json();
        let back = TaskCheckpoint::from_json_for(&text, &task).unwrap();
        assert_eq!(back, cp);
        assert_eq!(back.to_json(), text);
        // Continue both: the uninterrupted and the deserialised, same bits.
        let mut resumed: Vec<(Tracer, CellCache)> = back
            .tracers
            .into_iter()
            .map(|t| {
                let c = task.cache_for(&t);
                (t, c)
            })
            .collect();
        for set in [&mut pairs, &mut resumed] {
            for (t, c) in set.iter_mut() {
                t.run(c, RunLimit::default(), &mut NoObserver);
            }
        }
        let a: Vec<Tracer> = pairs.into_iter().map(|p| p.0).collect();
        let b: Vec<Tracer> = resumed.into_iter().map(|p| p.0).collect();
        assert_eq!(a, b);
        assert!(a.iter().all(Tracer::is_finished));
        let sa = TaskSnapshot::of(0, &a).expect("snapshot");
        let sb = TaskSnapshot::of(0, &b).expect("snapshot");
        assert_eq!(sa.to_json(), sb.to_json());
        assert_eq!(sa.counters.finished, 3);
        assert!((sa.simulated_time - 600.0).abs() < 1e-9);
        assert_eq!(TaskSnapshot::from_json(&sa.to_json()).unwrap(), sa);
    }

    #[test]
    fn snapshot_of_no_tracers_or_of_mixed_lag_grids_is_an_error() {
        assert_eq!(TaskSnapshot::of(0, &[]), Err(SnapshotError::NoTracers));
        let mut other = task();
        other.params.time = 2e4; // another run length: another lag grid
        let tracers = vec![task().new_tracer(0).unwrap().0, other.new_tracer(1).unwrap().0];
        assert_eq!(TaskSnapshot::of(0, &tracers), Err(SnapshotError::LagGrid(1)));
    }

    #[test]
    fn checkpoints_are_checked_against_the_task() {
        let task = task();
        let tracers: Vec<Tracer> = (0..3).map(|j| task.new_tracer(j).unwrap().0).collect();
        let good = TaskCheckpoint::new(0, tracers.clone()).to_json();
        assert!(matches!(
            TaskCheckpoint::from_json_for(&good[..good.len() / 2], &task),
            Err(CheckpointError::Parse(_))
        ));
        let other = TaskCheckpoint::new(7, tracers.clone()).to_json();
        assert!(matches!(TaskCheckpoint::from_json_for(&other, &task), Err(CheckpointError::WrongTask { .. })));
        let short = TaskCheckpoint::new(0, tracers[..2].to_vec()).to_json();
        assert!(matches!(TaskCheckpoint::from_json_for(&short, &task), Err(CheckpointError::TracerCount { .. })));
        let swapped =
            TaskCheckpoint::new(0, vec![tracers[1].clone(), tracers[0].clone(), tracers[2].clone()]).to_json();
        assert_eq!(TaskCheckpoint::from_json_for(&swapped, &task), Err(CheckpointError::WrongTracer(0)));
        // One tracer's TA sums over a lag grid without the first lag: refused (merging
        // or reading them out would index past the end).
        let key = "\"ta\":{\"taus\":[";
        let at = good.rfind(key).unwrap() + key.len();
        let comma = good[at..].find(',').unwrap();
        let mut short_grid = good.clone();
        short_grid.replace_range(at..at + comma + 1, "");
        let refusal = TaskCheckpoint::from_json_for(&short_grid, &task).unwrap_err();
        assert!(
            matches!(&refusal, CheckpointError::Damaged { tracer: 2, error } if error.field == "sampler.ta"),
            "{refusal}"
        );
        let v9 = good.replace("meander.checkpoint/1", "meander.checkpoint/9");
        let e = TaskCheckpoint::from_json(&v9).unwrap_err().to_string();
        assert!(e.contains("unsupported schema version \"meander.checkpoint/9\""), "{e}");
    }

    #[test]
    fn wire_types_refuse_unknown_fields() {
        let e = serde_json::from_str::<LeaseRequest>(r#"{"worker":"a","threads":2,"x":1}"#).unwrap_err().to_string();
        assert!(e.contains("unknown field `x`"), "{e}");
        let ok: LeaseRequest = serde_json::from_str(r#"{"worker":"a","threads":2}"#).unwrap();
        assert_eq!(ok.threads, 2);
        let r: ReleaseRequest = serde_json::from_str(r#"{"lease_id":"l","task_id":1,"seq":3}"#).unwrap();
        assert_eq!(r.checkpoint, None);
    }
}
