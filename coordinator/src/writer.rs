//! The coordinator's single writer, with group commit: a reactor over the lease
//! core that reaches storage only through a [`Store`]. It alone owns the core and
//! the store: every request that changes the campaign reaches it as a [`Job`] over
//! a channel, once the HTTP handler has done every check that needs no shared state
//! (token, body, checkpoint, snapshot). It takes all the jobs queued at that moment
//! (at most [`MAX_BATCH`]) and, in arrival order, decides each against the core as
//! the earlier ones left it (a [`Tentative`] batch: a report of a seq accepted
//! earlier in the batch is refused, or, if it is that report's exact replay,
//! answered as accepted without being written again) and writes it, all in ONE
//! batch of the store (a SQLite transaction). Once that commits it keeps the core's
//! changes and answers every job: acknowledged is durable, as no answer leaves
//! before the commit. If a write or the commit fails, the batch is dropped, the
//! core's changes are undone and every job of the batch gets an error (workers
//! retry those): nothing is half applied. A refused job changes nothing in either.
//!
//! Under load one transaction carries many reports, so its fixed costs (BEGIN, the
//! COMMIT with its WAL append, the frames of b-tree pages the reports share) are
//! paid once per batch, and the requests of a batch are decided in one go rather
//! than each waiting for a lock. A lone request is a batch of one: nothing waits
//! for a batch to fill.
//!
//! The store is [`SqliteStore`] when serving; [`MemoryStore`] is a fake with the
//! same transaction semantics, on which (and on SQLite) the writer's tests run.

pub mod memory_store;
pub mod store;
#[cfg(test)]
mod tests;

pub use memory_store::MemoryStore;
pub use store::{SqliteStore, Store, WriteBatch};

use crate::lease_core::{Core, Ms, Refusal, Tentative, Watchdog};
use crate::queue::{self, ReportData};
use anyhow::{Context, Result};
use std::collections::HashSet;
use std::thread::JoinHandle;
use std::time::Instant;
use tokio::sync::{mpsc, oneshot};

/// Most jobs in one transaction: bounds its size (a report writes ~35 kB) and how
/// long the first job of a batch waits for the last.
pub const MAX_BATCH: usize = 128;

/// A request that changes the campaign.
#[derive(Debug)]
pub enum Request {
    Lease {
        worker: String,
        lease_id: String,
    },
    Report(PreparedReport),
    Heartbeat {
        lease_id: String,
    },
    Release {
        lease_id: String,
        task_id: u64,
        seq: u64,
        checkpoint: Option<String>,
    },
    Fail {
        lease_id: String,
        task_id: u64,
        reason: String,
    },
    /// The once-a-second re-queue of expired leases.
    Expire,
    /// A SLURM job `meander slurm` submitted (checked: it cannot fail a constraint).
    RecordSlurmJob(schemas::SlurmJobRecord),
    /// The coordinator is stopping once its workers have given their tasks back:
    /// lease nothing from now on; answers how many leases granted since it started
    /// are still running.
    Drain,
}

impl Request {
    fn kind(&self) -> &'static str {
        match self {
            Request::Lease { .. } => "lease",
            Request::Report(_) => "report",
            Request::Heartbeat { .. } => "heartbeat",
            Request::Release { .. } => "release",
            Request::Fail { .. } => "fail",
            Request::Expire => "expiry",
            Request::RecordSlurmJob(_) => "slurm job record",
            Request::Drain => "drain",
        }
    }
}

/// A report its handler has checked (the checkpoint is this task's, the snapshot
/// exactly its tracers'): what is left is the decision against the lease.
#[derive(Debug)]
pub struct PreparedReport {
    pub lease_id: String,
    pub task_id: u64,
    pub seq: u64,
    pub done: bool,
    pub simulated_time: f64,
    pub events: u64,
    pub d_estimate: Option<f64>,
    /// Stored verbatim.
    pub snapshot: String,
    pub checkpoint: String,
}

/// The answer to a job whose batch committed.
#[derive(Clone, Debug, PartialEq)]
pub enum Answer {
    /// `leased`: the task and its latest checkpoint; `None`: nothing to lease now.
    Lease {
        leased: Option<(u64, Option<String>)>,
        campaign_done: bool,
    },
    Report {
        done: bool,
    },
    /// To [`Request::Drain`]: leases granted by this coordinator still running.
    Draining {
        running: u64,
    },
    Ok,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum JobError {
    #[error(transparent)]
    Refused(Refusal),
    /// The batch holding the job did not commit: nothing of it was kept.
    #[error("not persisted (the coordinator's database write failed; retry): {0}")]
    NotPersisted(String),
}

pub type Reply = oneshot::Sender<Result<Answer, JobError>>;

pub enum Job {
    /// `reply`: `None` for the writer's own jobs (expiry).
    Do(Request, Option<Reply>),
    /// Finish the jobs queued before this one, then stop.
    Stop,
}

/// How the jobs were grouped (printed when the coordinator stops).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stats {
    /// Committed transactions and the jobs they carried.
    pub transactions: u64,
    pub jobs: u64,
    pub largest: usize,
    /// Batches that did not commit.
    pub failed: u64,
}

impl std::fmt::Display for Stats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} requests in {} transactions ({:.1} per transaction, largest {}), {} failed",
            self.jobs,
            self.transactions,
            self.jobs as f64 / self.transactions.max(1) as f64,
            self.largest,
            self.failed
        )
    }
}

/// Starts the writer on a thread of its own with a single-threaded runtime; the
/// thread closes the store when it stops and returns the stats. Why not a task on
/// the server's runtime: each statement of a batch is a trip to sqlx's SQLite
/// thread and back, and on the shared runtime every return waited behind handlers
/// busy parsing large reports, which measured as the cap on throughput.
pub fn spawn<S: Store + Send + 'static>(
    core: Core,
    store: S,
    rx: mpsc::Receiver<Job>,
    allowed_gap_ms: Ms,
) -> Result<JoinHandle<Result<Stats>>> {
    let thread = std::thread::Builder::new().name("meander-writer".into()).spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        rt.block_on(async move {
            let (store, stats) = Writer::new(core, store, allowed_gap_ms).run(rx).await;
            store.close().await?;
            Ok(stats)
        })
    })?;
    Ok(thread)
}

/// A job taken off the queue: its request and where its answer goes.
pub type Queued = (Request, Option<Reply>);

pub struct Writer<S> {
    core: Core,
    store: S,
    stats: Stats,
    watchdog: Watchdog,
    /// The origin of the monotonic clock the watchdog reads.
    started: Instant,
    /// The leases that were running when this coordinator started (granted by an
    /// earlier one): a drain does not wait for them.
    inherited: HashSet<String>,
    /// After [`Request::Drain`]: nothing is leased any more.
    draining: bool,
}

impl<S: Store> Writer<S> {
    pub fn new(core: Core, store: S, allowed_gap_ms: Ms) -> Writer<S> {
        let inherited = core.lease_ids().map(str::to_string).collect();
        Writer {
            core,
            store,
            stats: Stats::default(),
            watchdog: Watchdog::new(allowed_gap_ms),
            started: Instant::now(),
            inherited,
            draining: false,
        }
    }

    /// Serves jobs until [`Job::Stop`] or until every sender is gone; returns the
    /// store (to be closed) and the stats.
    pub async fn run(mut self, mut rx: mpsc::Receiver<Job>) -> (S, Stats) {
        let mut queued = Vec::with_capacity(MAX_BATCH);
        while rx.recv_many(&mut queued, MAX_BATCH).await > 0 {
            let stop = queued.iter().position(|j| matches!(j, Job::Stop));
            let batch: Vec<Queued> = queued
                .drain(..)
                .take(stop.unwrap_or(usize::MAX))
                .filter_map(|j| match j {
                    Job::Do(req, reply) => Some((req, reply)),
                    Job::Stop => None,
                })
                .collect();
            if !batch.is_empty() {
                self.run_batch(batch).await;
            }
            if stop.is_some() {
                break;
            }
        }
        (self.store, self.stats)
    }

    /// [`Writer::run_batch_at`] now, on the wall clock and the writer's monotonic one.
    pub async fn run_batch(&mut self, batch: Vec<Queued>) {
        let mono = self.started.elapsed().as_millis() as Ms;
        self.run_batch_at(batch, queue::now_ms(), mono).await;
    }

    /// Decides and writes a batch in one transaction of the store, at wall time
    /// `now` and monotonic time `mono` (the clocks are arguments so that tests can
    /// step them), then answers every job: with its outcome if the transaction
    /// committed, with [`JobError::NotPersisted`] if not (and then the core is as
    /// before the batch).
    pub async fn run_batch_at(&mut self, batch: Vec<Queued>, now: Ms, mono: Ms) {
        self.notice_absence(now, mono);
        let mut logs = Vec::new();
        let Writer { core, store, inherited, draining, .. } = self;
        let mut t = core.tentative();
        match write_batch(store, &mut t, &batch, now, &mut logs, inherited, draining).await {
            Ok(outcomes) => {
                t.commit();
                self.watchdog.after_batch(true);
                let stats = &mut self.stats;
                stats.transactions += 1;
                stats.jobs += batch.len() as u64;
                stats.largest = stats.largest.max(batch.len());
                for line in logs {
                    tracing::info!("{line}");
                }
                for ((_, reply), outcome) in batch.into_iter().zip(outcomes) {
                    if let Some(reply) = reply {
                        // The handler may be gone (client hung up): the job stays done.
                        let _ = reply.send(outcome.map_err(JobError::Refused));
                    }
                }
            }
            Err(e) => {
                // Undo the core before anyone can see it; the store's batch was
                // dropped uncommitted, so it kept nothing either.
                drop(t);
                self.watchdog.after_batch(false);
                self.stats.failed += 1;
                let why = format!("{e:#}");
                tracing::error!("a batch of {} requests was not persisted: {why}", batch.len());
                for (_, reply) in batch {
                    if let Some(reply) = reply {
                        let _ = reply.send(Err(JobError::NotPersisted(why.clone())));
                    }
                }
            }
        }
    }

    /// Gives every running lease a full timeout if the coordinator was away since
    /// the last batch ([`Watchdog`]).
    fn notice_absence(&mut self, now: Ms, mono: Ms) {
        let Some(gap) = self.watchdog.before_batch(now, mono) else { return };
        self.core.grace(now);
        let running = self.core.counts().running;
        if running > 0 {
            tracing::warn!(
                "nothing was persisted for {:.1} s (the coordinator was stopped or suspended, its clock \
                 stepped, or its database refused writes): the {running} running lease(s) get a full \
                 timeout to report again",
                gap as f64 / 1000.0
            );
        }
    }
}

/// Decides and writes every request of `batch` in one batch of the store and
/// commits it; the outcomes, in order. An error: nothing was kept.
async fn write_batch<S: Store>(
    store: &mut S,
    t: &mut Tentative<'_>,
    batch: &[Queued],
    now: Ms,
    logs: &mut Vec<String>,
    inherited: &HashSet<String>,
    draining: &mut bool,
) -> Result<Vec<Result<Answer, Refusal>>> {
    let mut tx = store.begin().await?;
    let mut outcomes = Vec::with_capacity(batch.len());
    for (k, (req, _)) in batch.iter().enumerate() {
        let outcome = step(t, &mut tx, req, now, logs, inherited, draining)
            .await
            .with_context(|| format!("request {} of {} ({})", k + 1, batch.len(), req.kind()))?;
        outcomes.push(outcome);
    }
    tx.commit().await?;
    Ok(outcomes)
}

/// Outer error: a write failed (the batch must not commit); inner: the request is
/// refused and changed nothing.
type Step = Result<Result<Answer, Refusal>>;

/// A decision of the core, or its refusal returned as the [`Step`]'s answer.
macro_rules! decided {
    ($decision:expr) => {
        match $decision {
            Ok(d) => d,
            Err(refusal) => return Ok(Err(refusal)),
        }
    };
}

/// Decides one request against the batch so far and, if it is accepted, writes it
/// and applies it to the batch.
async fn step<B: WriteBatch>(
    t: &mut Tentative<'_>,
    tx: &mut B,
    req: &Request,
    now: Ms,
    logs: &mut Vec<String>,
    inherited: &HashSet<String>,
    draining: &mut bool,
) -> Step {
    let answer = match req {
        Request::Lease { .. } if *draining => Answer::Lease { leased: None, campaign_done: t.campaign_done() },
        Request::Lease { worker, lease_id } => match t.decide_lease(now, worker, lease_id) {
            None => Answer::Lease { leased: None, campaign_done: t.campaign_done() },
            Some(grant) => {
                let checkpoint = tx.lease(&grant, now).await?;
                t.apply_lease(&grant);
                Answer::Lease { leased: Some((grant.task_id, checkpoint)), campaign_done: t.campaign_done() }
            }
        },
        Request::Report(r) => return report(t, tx, r, now).await,
        Request::Heartbeat { lease_id } => {
            let (id, expires) = decided!(t.decide_heartbeat(now, lease_id));
            tx.heartbeat(id, expires).await?;
            t.apply_heartbeat(id, expires);
            Answer::Ok
        }
        Request::Release { lease_id, task_id, seq, checkpoint } => {
            let d = decided!(t.decide_release(now, lease_id, *task_id, *seq, checkpoint.is_some()));
            if !d.replay {
                tx.release(&d, checkpoint.as_deref(), now).await?;
            }
            t.apply_release(&d, now);
            if !d.replay {
                persist_ended(t, tx, d.task_id).await?;
            }
            Answer::Ok
        }
        Request::Fail { lease_id, task_id, reason } => {
            let r = decided!(t.decide_fail(now, lease_id, *task_id, reason));
            tx.requeue(std::slice::from_ref(&r), now).await?;
            t.apply_requeue(&r);
            logs.push(match &r.failed {
                Some(why) => format!("task {} failed: {why}", r.task_id),
                None => format!("task {} failed (attempt {}), re-queued: {reason}", r.task_id, r.attempts),
            });
            Answer::Ok
        }
        Request::Expire => {
            expire(t, tx, now, logs).await?;
            Answer::Ok
        }
        Request::RecordSlurmJob(job) => {
            tx.record_job(job, now).await?;
            Answer::Ok
        }
        Request::Drain => {
            // Not undone with a failed batch: a stop is not the campaign's state.
            *draining = true;
            Answer::Draining { running: t.lease_ids().filter(|l| !inherited.contains(*l)).count() as u64 }
        }
    };
    Ok(Ok(answer))
}

/// A report: merged (its snapshot and checkpoint written), or, if it is a replay,
/// only its lease renewed.
async fn report<B: WriteBatch>(t: &mut Tentative<'_>, tx: &mut B, r: &PreparedReport, now: Ms) -> Step {
    let accept = decided!(t.decide_report(now, &r.lease_id, r.task_id, r.seq, r.simulated_time, r.done));
    if accept.replay {
        // Its first copy was merged: only the lease's renewal is written.
        if !accept.done {
            tx.heartbeat(accept.task_id, accept.expires_ms).await?;
        }
    } else {
        let data =
            ReportData { snapshot: &r.snapshot, checkpoint: &r.checkpoint, events: r.events, d_estimate: r.d_estimate };
        tx.report(&accept, &data, now).await?;
    }
    t.apply_report(&accept, now);
    if accept.done && !accept.replay {
        persist_ended(t, tx, accept.task_id).await?;
    }
    Ok(Ok(Answer::Report { done: accept.done }))
}

/// The expiry tick: re-queues the expired leases and forgets the ended leases
/// remembered long enough for replays.
async fn expire<B: WriteBatch>(t: &mut Tentative<'_>, tx: &mut B, now: Ms, logs: &mut Vec<String>) -> Result<()> {
    let expired = t.decide_expire(now);
    if !expired.is_empty() {
        tx.requeue(&expired, now).await?;
    }
    for r in &expired {
        t.apply_requeue(r);
        logs.push(match &r.failed {
            Some(why) => format!("task {} failed: {why}", r.task_id),
            None => format!("task {}: lease expired (attempt {}), re-queued", r.task_id, r.attempts),
        });
    }
    let forgotten = t.decide_forget(now);
    if !forgotten.is_empty() {
        tx.forget_ended(&forgotten).await?;
    }
    for id in forgotten {
        t.apply_forget(id);
    }
    Ok(())
}

/// Writes the ended lease the core has just remembered for `task_id` (a completion
/// or a release, applied to `t`), so that a restarted coordinator recognises its
/// replay too: the store then holds exactly what the core remembers.
async fn persist_ended<B: WriteBatch>(t: &Tentative<'_>, tx: &mut B, task_id: u64) -> Result<()> {
    let ended = t.ended(task_id).with_context(|| format!("task {task_id} ended, but its lease is not remembered"))?;
    tx.put_ended(task_id, ended).await
}
