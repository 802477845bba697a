//! The coordinator's single writer, with group commit. It alone owns the lease core
//! and the SQLite connection: every request that changes the campaign reaches it as
//! a [`Job`] over a channel, once the HTTP handler has done every check that needs
//! no shared state (token, body, checkpoint, snapshot). It takes all the jobs queued
//! at that moment (at most [`MAX_BATCH`]) and, in arrival order, decides each against
//! the core as the earlier ones left it (a [`Tentative`] batch: a report of a seq
//! accepted earlier in the batch is refused, or, if it is that report's exact
//! replay, answered as accepted without being written again) and writes it, all in ONE SQLite
//! transaction. Once that commits it keeps the core's changes and answers every job:
//! acknowledged is durable, as no answer leaves before the commit. If a write or the
//! commit fails, the transaction is rolled back, the core's changes are undone and
//! every job of the batch gets an error (workers retry those): nothing is half
//! applied. A refused job changes nothing in either.
//!
//! Under load one transaction carries many reports, so its fixed costs (BEGIN, the
//! COMMIT with its WAL append, the frames of b-tree pages the reports share) are
//! paid once per batch, and the requests of a batch are decided in one go rather
//! than each waiting for a lock. A lone request is a batch of one: nothing waits
//! for a batch to fill.

use crate::lease_core::{Core, Ms, Refusal, Tentative, Watchdog};
use crate::queue::{self, ReportData};
use anyhow::{Context, Result};
use sqlx::{Connection, SqliteConnection};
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
/// thread closes the connection when it stops and returns the stats. Why not a task
/// on the server's runtime: each statement of a batch is a trip to sqlx's SQLite
/// thread and back, and on the shared runtime every return waited behind handlers
/// busy parsing large reports, which measured as the cap on throughput.
pub fn spawn(
    core: Core,
    conn: SqliteConnection,
    rx: mpsc::Receiver<Job>,
    allowed_gap_ms: Ms,
) -> Result<JoinHandle<Result<Stats>>> {
    let thread = std::thread::Builder::new().name("meander-writer".into()).spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        rt.block_on(async move {
            let (conn, stats) = Writer::new(core, conn, allowed_gap_ms).run(rx).await;
            conn.close().await?;
            Ok(stats)
        })
    })?;
    Ok(thread)
}

pub struct Writer {
    core: Core,
    conn: SqliteConnection,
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

impl Writer {
    pub fn new(core: Core, conn: SqliteConnection, allowed_gap_ms: Ms) -> Writer {
        let inherited = core.lease_ids().map(str::to_string).collect();
        Writer {
            core,
            conn,
            stats: Stats::default(),
            watchdog: Watchdog::new(allowed_gap_ms),
            started: Instant::now(),
            inherited,
            draining: false,
        }
    }

    /// Serves jobs until [`Job::Stop`] or until every sender is gone; returns the
    /// connection (to be closed) and the stats.
    pub async fn run(mut self, mut rx: mpsc::Receiver<Job>) -> (SqliteConnection, Stats) {
        let mut queued = Vec::with_capacity(MAX_BATCH);
        while rx.recv_many(&mut queued, MAX_BATCH).await > 0 {
            let stop = queued.iter().position(|j| matches!(j, Job::Stop));
            let batch: Vec<(Request, Option<Reply>)> = queued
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
        (self.conn, self.stats)
    }

    /// Decides and writes a batch in one transaction, then answers every job: with
    /// its outcome if the transaction committed, with [`JobError::NotPersisted`] if
    /// not (and then the core is as before the batch).
    pub async fn run_batch(&mut self, batch: Vec<(Request, Option<Reply>)>) {
        let Writer { core, conn, stats, watchdog, started, inherited, draining } = self;
        let now = queue::now_ms();
        let mono = started.elapsed().as_millis() as Ms;
        if let Some(gap) = watchdog.before_batch(now, mono) {
            core.grace(now);
            let running = core.counts().running;
            if running > 0 {
                tracing::warn!(
                    "nothing was persisted for {:.1} s (the coordinator was stopped or suspended, its clock \
                     stepped, or its database refused writes): the {running} running lease(s) get a full \
                     timeout to report again",
                    gap as f64 / 1000.0
                );
            }
        }
        let mut outcomes = Vec::with_capacity(batch.len());
        let mut logs = Vec::new();
        let mut t = core.tentative();
        let written: Result<()> = async {
            let mut tx = conn.begin().await?;
            for (k, (req, _)) in batch.iter().enumerate() {
                let outcome = step(&mut t, &mut tx, req, now, &mut logs, inherited, draining)
                    .await
                    .with_context(|| format!("request {} of {} ({})", k + 1, batch.len(), req.kind()))?;
                outcomes.push(outcome);
            }
            tx.commit().await?;
            Ok(())
        }
        .await;
        match written {
            Ok(()) => {
                t.commit();
                watchdog.after_batch(true);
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
                // Undo the core before anyone can see it; the transaction was dropped
                // uncommitted, so SQLite rolls it back.
                drop(t);
                watchdog.after_batch(false);
                stats.failed += 1;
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
}

/// Decides one request against the batch so far and, if it is accepted, writes it
/// and applies it to the batch. Outer error: the write failed (the batch must not
/// commit); inner: the request is refused and changed nothing.
async fn step(
    t: &mut Tentative<'_>,
    conn: &mut SqliteConnection,
    req: &Request,
    now: Ms,
    logs: &mut Vec<String>,
    inherited: &HashSet<String>,
    draining: &mut bool,
) -> Result<Result<Answer, Refusal>> {
    macro_rules! decided {
        ($d:expr) => {
            match $d {
                Ok(d) => d,
                Err(refusal) => return Ok(Err(refusal)),
            }
        };
    }
    let answer = match req {
        Request::Lease { .. } if *draining => Answer::Lease { leased: None, campaign_done: t.campaign_done() },
        Request::Lease { worker, lease_id } => match t.decide_lease(now, worker, lease_id) {
            None => Answer::Lease { leased: None, campaign_done: t.campaign_done() },
            Some(grant) => {
                let checkpoint = queue::apply_lease(conn, &grant, now).await?;
                t.apply_lease(&grant);
                Answer::Lease { leased: Some((grant.task_id, checkpoint)), campaign_done: t.campaign_done() }
            }
        },
        Request::Report(r) => {
            let accept = decided!(t.decide_report(now, &r.lease_id, r.task_id, r.seq, r.simulated_time, r.done));
            if accept.replay {
                // Its first copy was merged: only the lease's renewal is written.
                if !accept.done {
                    queue::apply_heartbeat(conn, accept.task_id, accept.expires_ms).await?;
                }
            } else {
                let data = ReportData {
                    snapshot: &r.snapshot,
                    checkpoint: &r.checkpoint,
                    events: r.events,
                    d_estimate: r.d_estimate,
                };
                queue::apply_report(conn, &accept, &data, now).await?;
            }
            t.apply_report(&accept, now);
            if accept.done && !accept.replay {
                persist_ended(t, conn, accept.task_id).await?;
            }
            Answer::Report { done: accept.done }
        }
        Request::Heartbeat { lease_id } => {
            let (id, expires) = decided!(t.decide_heartbeat(now, lease_id));
            queue::apply_heartbeat(conn, id, expires).await?;
            t.apply_heartbeat(id, expires);
            Answer::Ok
        }
        Request::Release { lease_id, task_id, seq, checkpoint } => {
            let d = decided!(t.decide_release(now, lease_id, *task_id, *seq, checkpoint.is_some()));
            if !d.replay {
                queue::apply_release(conn, &d, checkpoint.as_deref(), now).await?;
            }
            t.apply_release(&d, now);
            if !d.replay {
                persist_ended(t, conn, d.task_id).await?;
            }
            Answer::Ok
        }
        Request::Fail { lease_id, task_id, reason } => {
            let r = decided!(t.decide_fail(now, lease_id, *task_id, reason));
            queue::apply_requeues(conn, std::slice::from_ref(&r), now).await?;
            t.apply_requeue(&r);
            logs.push(match &r.failed {
                Some(why) => format!("task {} failed: {why}", r.task_id),
                None => format!("task {} failed (attempt {}), re-queued: {reason}", r.task_id, r.attempts),
            });
            Answer::Ok
        }
        Request::Expire => {
            let expired = t.decide_expire(now);
            if !expired.is_empty() {
                queue::apply_requeues(conn, &expired, now).await?;
            }
            for r in &expired {
                t.apply_requeue(r);
                logs.push(match &r.failed {
                    Some(why) => format!("task {} failed: {why}", r.task_id),
                    None => format!("task {}: lease expired (attempt {}), re-queued", r.task_id, r.attempts),
                });
            }
            // Ended leases remembered for replays, long enough.
            let forgotten = t.decide_forget(now);
            if !forgotten.is_empty() {
                queue::forget_ended(conn, &forgotten).await?;
            }
            for id in forgotten {
                t.apply_forget(id);
            }
            Answer::Ok
        }
        Request::RecordSlurmJob(job) => {
            queue::record_job(conn, job, now).await?;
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

/// Writes the ended lease the core has just remembered for `task_id` (a completion
/// or a release, applied to `t`), so that a restarted coordinator recognises its
/// replay too: the table then holds exactly what the core remembers.
async fn persist_ended(t: &Tentative<'_>, conn: &mut SqliteConnection, task_id: u64) -> Result<()> {
    let ended = t.ended(task_id).with_context(|| format!("task {task_id} ended, but its lease is not remembered"))?;
    queue::put_ended(conn, task_id, ended).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lease_core::TaskState;
    use schemas::CampaignSpec;

    /// A writer over a new 4-task campaign in a scratch folder.
    async fn writer(tag: &str) -> Writer {
        let dir = std::env::temp_dir().join(format!("meander-writer-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let spec = CampaignSpec::from_toml(
            "name = 'w'\nrule = 'wall-follow'\ntime = 10\n[grid]\ndensity = [0.1, 0.2]\nradius = [1.0]\nseeds = 2\n",
        )
        .unwrap();
        let mut conn = queue::open_rw(&dir.join(queue::DB_FILE), true, false).await.unwrap();
        queue::create_campaign(&mut conn, &spec).await.unwrap();
        let core = queue::load_core(&mut conn, spec.run.max_attempts, 60_000).await.unwrap();
        Writer::new(core, conn, 5_000)
    }

    /// Runs `reqs` as one batch; their answers, in order.
    async fn batch(w: &mut Writer, reqs: Vec<Request>) -> Vec<Result<Answer, JobError>> {
        let (jobs, answers): (Vec<_>, Vec<_>) = reqs
            .into_iter()
            .map(|r| {
                let (tx, rx) = oneshot::channel();
                ((r, Some(tx)), rx)
            })
            .unzip();
        w.run_batch(jobs).await;
        let mut out = Vec::new();
        for rx in answers {
            out.push(rx.await.unwrap());
        }
        out
    }

    fn lease(id: &str) -> Request {
        Request::Lease { worker: "w".into(), lease_id: id.into() }
    }

    fn report(lease: &str, task_id: u64, seq: u64, time: f64, done: bool, size: usize) -> Request {
        Request::Report(PreparedReport {
            lease_id: lease.into(),
            task_id,
            seq,
            done,
            simulated_time: time,
            events: seq,
            d_estimate: None,
            snapshot: format!("snapshot {lease} {seq} {}", "x".repeat(size)),
            checkpoint: format!("checkpoint {lease} {seq}"),
        })
    }

    fn leased(task: u64) -> Result<Answer, JobError> {
        Ok(Answer::Lease { leased: Some((task, None)), campaign_done: false })
    }

    /// (state, seq, simulated_time, snapshot, lease_id) of a task.
    type Row = (String, Option<i64>, f64, Option<String>, Option<String>);

    async fn row(w: &mut Writer, task: u64) -> Row {
        sqlx::query_as("SELECT state, seq, simulated_time, snapshot, lease_id FROM tasks WHERE task_id = ?")
            .bind(task as i64)
            .fetch_one(&mut w.conn)
            .await
            .unwrap()
    }

    #[tokio::test]
    async fn one_transaction_decides_in_order_and_keeps_each_report_once() {
        let mut w = writer("order").await;
        assert_eq!(batch(&mut w, vec![lease("a"), lease("b")]).await, vec![leased(0), leased(1)]);
        let stale = |got, last| Err(JobError::Refused(Refusal::StaleSeq { got, last }));
        let answers = batch(
            &mut w,
            vec![
                report("a", 0, 1, 1.0, false, 0),
                report("a", 0, 1, 1.0, false, 0), // a replay within the batch: accepted, not written
                report("a", 0, 1, 1.5, false, 0), // the same seq, not a replay
                report("b", 1, 1, 2.0, false, 0),
                report("a", 0, 3, 3.0, false, 0), // 3 overtakes 2
                report("a", 0, 2, 2.0, false, 0),
                report("b", 1, 2, 9.0, true, 0),
                report("b", 1, 3, 9.5, false, 0), // after completion
                Request::Heartbeat { lease_id: "a".into() },
                report("zz", 0, 9, 9.0, false, 0),
                Request::Expire,
            ],
        )
        .await;
        let ok = |done| Ok(Answer::Report { done });
        assert_eq!(
            answers,
            vec![
                ok(false),
                ok(false),
                stale(1, 1),
                ok(false),
                ok(false),
                stale(2, 3),
                ok(true),
                Err(JobError::Refused(Refusal::UnknownLease)),
                Ok(Answer::Ok),
                Err(JobError::Refused(Refusal::UnknownLease)),
                Ok(Answer::Ok),
            ]
        );
        assert_eq!(w.stats, Stats { transactions: 2, jobs: 13, largest: 11, failed: 0 });
        assert_eq!(
            row(&mut w, 0).await,
            ("running".into(), Some(3), 3.0, Some("snapshot a 3 ".into()), Some("a".into()))
        );
        assert_eq!(row(&mut w, 1).await, ("done".into(), Some(2), 9.0, Some("snapshot b 2 ".into()), None));
        assert_eq!(w.core.counts().done, 1);
    }

    /// A report or release sent again because its answer was lost: answered as the
    /// first copy was, and nothing written again but the lease's renewal.
    #[tokio::test]
    async fn replays_whose_answer_was_lost_are_answered_and_written_once() {
        let mut w = writer("replay").await;
        assert_eq!(batch(&mut w, vec![lease("a"), lease("b")]).await, vec![leased(0), leased(1)]);
        let ok = |done| Ok(Answer::Report { done });
        assert_eq!(batch(&mut w, vec![report("a", 0, 1, 1.0, false, 0)]).await, vec![ok(false)]);
        let expires = |w: &mut Writer| w.core.task(0).map(|t| t.state.clone());
        let first = expires(&mut w);
        let row_a = row(&mut w, 0).await;
        std::thread::sleep(std::time::Duration::from_millis(20));
        // The replay's body differs here only to show that it is not stored again.
        let mut replay = report("a", 0, 1, 1.0, false, 0);
        if let Request::Report(r) = &mut replay {
            r.snapshot = "not stored".into();
        }
        assert_eq!(batch(&mut w, vec![replay]).await, vec![ok(false)]);
        assert_eq!(row(&mut w, 0).await, row_a);
        assert_ne!(expires(&mut w), first, "the replay renews the lease");
        let stored: i64 = sqlx::query_scalar("SELECT lease_expires_ms FROM tasks WHERE task_id = 0")
            .fetch_one(&mut w.conn)
            .await
            .unwrap();
        assert!(matches!(expires(&mut w), Some(TaskState::Running(l)) if l.expires_ms == stored as u64));
        // Completion, release, and their replays.
        let rel = || Request::Release { lease_id: "b".into(), task_id: 1, seq: 1, checkpoint: None };
        assert_eq!(batch(&mut w, vec![report("a", 0, 2, 2.0, true, 0), rel()]).await, vec![ok(true), Ok(Answer::Ok)]);
        let (done_row, released_row) = (row(&mut w, 0).await, row(&mut w, 1).await);
        assert_eq!(batch(&mut w, vec![lease("c")]).await, vec![leased(1)]);
        let leased_row = row(&mut w, 1).await;
        assert_eq!(batch(&mut w, vec![report("a", 0, 2, 2.0, true, 0), rel()]).await, vec![ok(true), Ok(Answer::Ok)]);
        assert_eq!(row(&mut w, 0).await, done_row);
        assert_eq!(row(&mut w, 1).await, leased_row, "the replayed release left the new lease alone");
        assert_ne!(released_row, leased_row);
        assert_eq!(w.core.counts().done, 1);
    }

    /// (task_id, lease_id, seq, completed_at) of every persisted ended lease.
    async fn ended_rows(w: &mut Writer) -> Vec<(i64, String, i64, Option<f64>)> {
        sqlx::query_as("SELECT task_id, lease_id, seq, completed_at FROM ended_leases ORDER BY task_id")
            .fetch_all(&mut w.conn)
            .await
            .unwrap()
    }

    /// A new writer over the same database, as after a restart (the core reloaded).
    async fn restarted(w: Writer) -> Writer {
        let Writer { mut conn, .. } = w;
        let core = queue::load_core(&mut conn, 3, 60_000).await.unwrap();
        Writer::new(core, conn, 5_000)
    }

    /// The lease that completed a task and the one that released another are written
    /// with their ends, so a restarted coordinator answers their replays as the first
    /// copies were (they got a 409), changing nothing; once forgotten, the rows go.
    #[tokio::test]
    async fn ended_leases_are_persisted_recognised_after_a_restart_and_deleted_when_forgotten() {
        let mut w = writer("ended").await;
        assert_eq!(batch(&mut w, vec![lease("a"), lease("b")]).await, vec![leased(0), leased(1)]);
        let rel = |seq| Request::Release { lease_id: "b".into(), task_id: 1, seq, checkpoint: None };
        let ok = |done| Ok(Answer::Report { done });
        assert_eq!(batch(&mut w, vec![report("a", 0, 2, 9.0, true, 0), rel(1)]).await, vec![ok(true), Ok(Answer::Ok)]);
        assert_eq!(ended_rows(&mut w).await, vec![(0, "a".into(), 2, Some(9.0)), (1, "b".into(), 1, None)]);
        // Replays write nothing, not even the ended leases again.
        assert_eq!(batch(&mut w, vec![report("a", 0, 2, 9.0, true, 0), rel(1)]).await, vec![ok(true), Ok(Answer::Ok)]);
        let rows = (row(&mut w, 0).await, row(&mut w, 1).await);

        let mut w = restarted(w).await;
        let core = w.core.clone();
        let unknown = Err(JobError::Refused(Refusal::UnknownLease));
        let answers = batch(
            &mut w,
            vec![
                report("a", 0, 2, 9.0, true, 0),
                rel(1),
                report("a", 0, 3, 9.0, true, 0),
                report("a", 0, 2, 8.0, true, 0),
                report("a", 0, 2, 9.0, false, 0),
                report("b", 0, 2, 9.0, true, 0),
                rel(2),
            ],
        )
        .await;
        assert_eq!(
            answers,
            vec![
                ok(true),
                Ok(Answer::Ok),
                unknown.clone(),
                unknown.clone(),
                unknown.clone(),
                unknown.clone(),
                unknown.clone()
            ]
        );
        assert!(w.core == core, "a replay changed the core");
        assert_eq!((row(&mut w, 0).await, row(&mut w, 1).await), rows);
        assert_eq!(w.core.counts().done, 1);

        // An end older than the memory (as if the coordinator had been down that long):
        // forgotten at the first expiry tick, in the database too.
        let old = queue::now_ms() - crate::lease_core::ENDED_MEMORY_MS - 1_000;
        sqlx::query("UPDATE ended_leases SET ended_ms = ? WHERE task_id = 0")
            .bind(old as i64)
            .execute(&mut w.conn)
            .await
            .unwrap();
        let mut w = restarted(w).await;
        assert_eq!(batch(&mut w, vec![Request::Expire]).await, vec![Ok(Answer::Ok)]);
        assert_eq!(ended_rows(&mut w).await, vec![(1, "b".into(), 1, None)]);
        assert_eq!(batch(&mut w, vec![report("a", 0, 2, 9.0, true, 0), rel(1)]).await, vec![unknown, Ok(Answer::Ok)]);
    }

    #[tokio::test]
    async fn a_batch_that_cannot_be_written_changes_nothing_and_fails_every_job() {
        let mut w = writer("full").await;
        assert_eq!(batch(&mut w, vec![lease("a")]).await, vec![leased(0)]);
        // The database may not grow: a report that needs new pages fails with
        // SQLITE_FULL, as on a full disk.
        let pages: i64 = sqlx::query_scalar("PRAGMA page_count").fetch_one(&mut w.conn).await.unwrap();
        let set: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(format!("PRAGMA max_page_count = {pages}")))
            .fetch_one(&mut w.conn)
            .await
            .unwrap();
        assert_eq!(set, pages);
        let (core, task0, task1) = (w.core.clone(), row(&mut w, 0).await, row(&mut w, 1).await);
        // Written before the failing one: a heartbeat and a lease, both undone.
        let reqs = || {
            vec![
                Request::Heartbeat { lease_id: "a".into() },
                lease("b"),
                report("a", 0, 1, 1.0, false, 200_000),
                report("a", 0, 2, 2.0, false, 0),
            ]
        };
        let answers = batch(&mut w, reqs()).await;
        assert_eq!(answers.len(), 4);
        for a in &answers {
            let failed_at_the_report = |why: &str| why.contains("request 3 of 4 (report)") && why.contains("full");
            assert!(matches!(a, Err(JobError::NotPersisted(why)) if failed_at_the_report(why)), "{a:?}");
        }
        assert!(w.core == core, "the lease core kept part of a failed batch");
        assert_eq!((row(&mut w, 0).await, row(&mut w, 1).await), (task0, task1));
        assert_eq!(w.stats.failed, 1);
        // Room again: the same batch goes through whole.
        sqlx::query("PRAGMA max_page_count = 1000000").fetch_all(&mut w.conn).await.unwrap();
        let answers = batch(&mut w, reqs()).await;
        let ok = Ok(Answer::Report { done: false });
        assert_eq!(answers, vec![Ok(Answer::Ok), leased(1), ok.clone(), ok]);
        assert_eq!(row(&mut w, 0).await.1, Some(2));
        assert_eq!(row(&mut w, 1).await.0, "running");
    }
}
