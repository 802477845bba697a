//! The writer's decisions, written once over any [`Store`] and run on both the
//! in-memory fake and SQLite (`on_memory::*`, `on_sqlite::*`): the same answers,
//! the same rows. The clocks are the tests' own ([`Writer::run_batch_at`]), so
//! expiry, the memory of ended leases and the watchdog are stepped, not waited for.
//! The core's own rules are `lease_core`'s tests.

use super::*;
use crate::lease_core::{ENDED_MEMORY_MS, Ended, TaskState};
use crate::queue::StoredTask;
use schemas::CampaignSpec;

const MAX_ATTEMPTS: u32 = 3;
const LEASE_TIMEOUT_MS: Ms = 10_000;
const ALLOWED_GAP_MS: Ms = 5_000;

/// A campaign of 4 tasks.
fn spec() -> CampaignSpec {
    CampaignSpec::from_toml(
        "name = 'w'\nrule = 'wall-follow'\ntime = 10\n[grid]\ndensity = [0.1, 0.2]\nradius = [1.0]\nseeds = 2\n",
    )
    .unwrap()
}

/// What the tests need of a store besides [`Store`]: a new campaign, and a disk
/// that fills up.
trait Fixture: Store + Sized {
    /// A store holding a new campaign of [`spec`]; `tag` names its files, if any.
    async fn campaign(tag: &str) -> Self;
    /// From now on a write that needs more than a little new room fails, as on a
    /// full disk (small updates in place still succeed).
    async fn fill_disk(&mut self);
    async fn free_disk(&mut self);
}

impl Fixture for MemoryStore {
    async fn campaign(_: &str) -> Self {
        MemoryStore::new(&spec())
    }

    async fn fill_disk(&mut self) {
        // About the free space of a page, which SQLite can still use.
        self.set_room(Some(4096));
    }

    async fn free_disk(&mut self) {
        self.set_room(None);
    }
}

impl Fixture for SqliteStore {
    async fn campaign(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("meander-writer-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut conn = queue::open_rw(&dir.join(queue::DB_FILE), true, false).await.unwrap();
        queue::create_campaign(&mut conn, &spec()).await.unwrap();
        SqliteStore::new(conn)
    }

    async fn fill_disk(&mut self) {
        queue::freeze_size(self.connection(), true).await.unwrap();
    }

    async fn free_disk(&mut self) {
        queue::freeze_size(self.connection(), false).await.unwrap();
    }
}

/// A writer and its clocks, which only the test moves.
struct Farm<S> {
    w: Writer<S>,
    wall: Ms,
    mono: Ms,
}

/// (state, seq, simulated_time, snapshot, lease_id) of a task: what its leases and
/// reports change, but for the lease's expiry.
type Row = (String, Option<u64>, f64, Option<String>, Option<String>);

impl<S: Fixture> Farm<S> {
    /// A writer over a new campaign, at an arbitrary wall time.
    async fn new(tag: &str) -> Farm<S> {
        Farm::over(S::campaign(tag).await, 1_800_000_000_000, 0).await
    }

    async fn over(mut store: S, wall: Ms, mono: Ms) -> Farm<S> {
        let core = store.load_core(MAX_ATTEMPTS, LEASE_TIMEOUT_MS).await.unwrap();
        Farm { w: Writer::new(core, store, ALLOWED_GAP_MS), wall, mono }
    }

    /// A new writer over the same store, as after a restart (the core reloaded).
    async fn restarted(self) -> Farm<S> {
        Farm::over(self.w.store, self.wall, self.mono).await
    }

    fn advance(&mut self, ms: Ms) {
        self.wall += ms;
        self.mono += ms;
    }

    /// Runs `reqs` as one batch, now; their answers, in order.
    async fn batch(&mut self, reqs: Vec<Request>) -> Vec<Result<Answer, JobError>> {
        let (jobs, answers): (Vec<_>, Vec<_>) = reqs
            .into_iter()
            .map(|r| {
                let (tx, rx) = oneshot::channel();
                ((r, Some(tx)), rx)
            })
            .unzip();
        self.w.run_batch_at(jobs, self.wall, self.mono).await;
        let mut out = Vec::new();
        for rx in answers {
            out.push(rx.await.unwrap());
        }
        out
    }

    /// The expiry tick once a second, as the server sends it, for `ms`.
    async fn tick_for(&mut self, ms: Ms) {
        for _ in 0..ms / 1000 {
            self.advance(1000);
            assert_eq!(self.batch(vec![Request::Expire]).await, vec![Ok(Answer::Ok)]);
        }
    }

    async fn stored(&mut self, task: u64) -> StoredTask {
        self.w.store.stored_task(task).await.unwrap().expect("the task exists")
    }

    async fn row(&mut self, task: u64) -> Row {
        let t = self.stored(task).await;
        (t.state, t.seq, t.simulated_time, t.snapshot, t.lease_id)
    }

    async fn ended(&mut self) -> Vec<(u64, Ended)> {
        self.w.store.ended_leases().await.unwrap()
    }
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

fn release(lease: &str, task_id: u64, seq: u64, checkpoint: Option<&str>) -> Request {
    Request::Release { lease_id: lease.into(), task_id, seq, checkpoint: checkpoint.map(str::to_string) }
}

fn leased(task: u64) -> Result<Answer, JobError> {
    Ok(Answer::Lease { leased: Some((task, None)), campaign_done: false })
}

fn reported(done: bool) -> Result<Answer, JobError> {
    Ok(Answer::Report { done })
}

const UNKNOWN: Result<Answer, JobError> = Err(JobError::Refused(Refusal::UnknownLease));

/// Each test, on each store.
macro_rules! on_each_store {
    ($($test:ident),* $(,)?) => {
        mod on_memory {
            $(#[tokio::test]
            async fn $test() {
                super::$test::<crate::writer::MemoryStore>(stringify!($test)).await
            })*
        }
        mod on_sqlite {
            $(#[tokio::test]
            async fn $test() {
                super::$test::<crate::writer::SqliteStore>(stringify!($test)).await
            })*
        }
    };
}

on_each_store!(
    one_transaction_decides_in_order_and_keeps_each_report_once,
    replays_whose_answer_was_lost_are_answered_and_written_once,
    ended_leases_are_persisted_recognised_after_a_restart_and_deleted_when_forgotten,
    a_batch_that_cannot_be_written_changes_nothing_and_fails_every_job,
    expired_and_failed_leases_are_stored_requeued_then_failed,
    a_coordinator_away_or_unable_to_write_gives_running_leases_a_full_timeout,
    a_drain_leases_nothing_more_and_waits_only_for_its_own_leases,
    a_lease_hands_out_the_latest_checkpoint_kept,
    queued_jobs_are_written_in_batches_of_at_most_max_batch_until_stop,
);

async fn one_transaction_decides_in_order_and_keeps_each_report_once<S: Fixture>(tag: &str) {
    let mut f = Farm::<S>::new(tag).await;
    assert_eq!(f.batch(vec![lease("a"), lease("b")]).await, vec![leased(0), leased(1)]);
    let stale = |got, last| Err(JobError::Refused(Refusal::StaleSeq { got, last }));
    let answers = f
        .batch(vec![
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
        ])
        .await;
    assert_eq!(
        answers,
        vec![
            reported(false),
            reported(false),
            stale(1, 1),
            reported(false),
            reported(false),
            stale(2, 3),
            reported(true),
            UNKNOWN,
            Ok(Answer::Ok),
            UNKNOWN,
            Ok(Answer::Ok),
        ]
    );
    assert_eq!(f.w.stats, Stats { transactions: 2, jobs: 13, largest: 11, failed: 0 });
    assert_eq!(f.row(0).await, ("running".into(), Some(3), 3.0, Some("snapshot a 3 ".into()), Some("a".into())));
    assert_eq!(f.row(1).await, ("done".into(), Some(2), 9.0, Some("snapshot b 2 ".into()), None));
    assert_eq!(f.w.core.counts().done, 1);
}

/// A report or release sent again because its answer was lost: answered as the
/// first copy was, and nothing written again but the lease's renewal.
async fn replays_whose_answer_was_lost_are_answered_and_written_once<S: Fixture>(tag: &str) {
    let mut f = Farm::<S>::new(tag).await;
    assert_eq!(f.batch(vec![lease("a"), lease("b")]).await, vec![leased(0), leased(1)]);
    assert_eq!(f.batch(vec![report("a", 0, 1, 1.0, false, 0)]).await, vec![reported(false)]);
    let lease_of = |f: &Farm<S>| f.w.core.task(0).map(|t| t.state.clone());
    let first = lease_of(&f);
    let row_a = f.row(0).await;
    f.advance(20);
    // The replay's body differs here only to show that it is not stored again.
    let mut replay = report("a", 0, 1, 1.0, false, 0);
    if let Request::Report(r) = &mut replay {
        r.snapshot = "not stored".into();
    }
    assert_eq!(f.batch(vec![replay]).await, vec![reported(false)]);
    assert_eq!(f.row(0).await, row_a);
    assert_ne!(lease_of(&f), first, "the replay renews the lease");
    let stored = f.stored(0).await.lease_expires_ms;
    assert!(matches!(lease_of(&f), Some(TaskState::Running(l)) if Some(l.expires_ms) == stored));
    // Completion, release, and their replays.
    let rel = || release("b", 1, 1, None);
    let answers = f.batch(vec![report("a", 0, 2, 2.0, true, 0), rel()]).await;
    assert_eq!(answers, vec![reported(true), Ok(Answer::Ok)]);
    let (done_row, released_row) = (f.row(0).await, f.row(1).await);
    assert_eq!(f.batch(vec![lease("c")]).await, vec![leased(1)]);
    let leased_row = f.row(1).await;
    let answers = f.batch(vec![report("a", 0, 2, 2.0, true, 0), rel()]).await;
    assert_eq!(answers, vec![reported(true), Ok(Answer::Ok)]);
    assert_eq!(f.row(0).await, done_row);
    assert_eq!(f.row(1).await, leased_row, "the replayed release left the new lease alone");
    assert_ne!(released_row, leased_row);
    assert_eq!(f.w.core.counts().done, 1);
}

/// The lease that completed a task and the one that released another are written
/// with their ends, so a restarted coordinator answers their replays as the first
/// copies were (they got a 409), changing nothing; once forgotten, the rows go.
async fn ended_leases_are_persisted_recognised_after_a_restart_and_deleted_when_forgotten<S: Fixture>(tag: &str) {
    let mut f = Farm::<S>::new(tag).await;
    assert_eq!(f.batch(vec![lease("a"), lease("b")]).await, vec![leased(0), leased(1)]);
    let rel = |seq| release("b", 1, seq, None);
    assert_eq!(f.batch(vec![report("a", 0, 2, 9.0, true, 0)]).await, vec![reported(true)]);
    let completed_ms = f.wall;
    f.advance(1_000);
    assert_eq!(f.batch(vec![rel(1)]).await, vec![Ok(Answer::Ok)]);
    let ended = |lease: &str, seq, completed_at, at_ms| Ended { lease_id: lease.into(), seq, completed_at, at_ms };
    let both = vec![(0, ended("a", 2, Some(9.0), completed_ms)), (1, ended("b", 1, None, completed_ms + 1_000))];
    assert_eq!(f.ended().await, both);
    // Replays write nothing, not even the ended leases again.
    f.advance(1_000);
    let answers = f.batch(vec![report("a", 0, 2, 9.0, true, 0), rel(1)]).await;
    assert_eq!(answers, vec![reported(true), Ok(Answer::Ok)]);
    assert_eq!(f.ended().await, both);
    let rows = (f.row(0).await, f.row(1).await);

    let mut f = f.restarted().await;
    let core = f.w.core.clone();
    let answers = f
        .batch(vec![
            report("a", 0, 2, 9.0, true, 0),
            rel(1),
            report("a", 0, 3, 9.0, true, 0),
            report("a", 0, 2, 8.0, true, 0),
            report("a", 0, 2, 9.0, false, 0),
            report("b", 0, 2, 9.0, true, 0),
            rel(2),
        ])
        .await;
    assert_eq!(answers, vec![reported(true), Ok(Answer::Ok), UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN]);
    assert!(f.w.core == core, "a replay changed the core");
    assert_eq!((f.row(0).await, f.row(1).await), rows);
    assert_eq!(f.w.core.counts().done, 1);

    // Restarted again after being down until the completion is past the memory but
    // the release is not: the first expiry tick forgets the one, in the store too.
    let mut f = f.restarted().await;
    f.advance(completed_ms + ENDED_MEMORY_MS + 500 - f.wall);
    assert_eq!(f.batch(vec![Request::Expire]).await, vec![Ok(Answer::Ok)]);
    assert_eq!(f.ended().await, both[1..]);
    assert_eq!(f.batch(vec![report("a", 0, 2, 9.0, true, 0), rel(1)]).await, vec![UNKNOWN, Ok(Answer::Ok)]);
}

async fn a_batch_that_cannot_be_written_changes_nothing_and_fails_every_job<S: Fixture>(tag: &str) {
    let mut f = Farm::<S>::new(tag).await;
    assert_eq!(f.batch(vec![lease("a")]).await, vec![leased(0)]);
    // A report that needs new room fails, as on a full disk.
    f.w.store.fill_disk().await;
    let (core, task0, task1) = (f.w.core.clone(), f.stored(0).await, f.stored(1).await);
    // Written before the failing one: a heartbeat and a lease, both undone.
    let reqs = || {
        vec![
            Request::Heartbeat { lease_id: "a".into() },
            lease("b"),
            report("a", 0, 1, 1.0, false, 200_000),
            report("a", 0, 2, 2.0, false, 0),
        ]
    };
    f.advance(20);
    let answers = f.batch(reqs()).await;
    assert_eq!(answers.len(), 4);
    for a in &answers {
        let failed_at_the_report = |why: &str| why.contains("request 3 of 4 (report)") && why.contains("full");
        assert!(matches!(a, Err(JobError::NotPersisted(why)) if failed_at_the_report(why)), "{a:?}");
    }
    assert!(f.w.core == core, "the lease core kept part of a failed batch");
    assert_eq!((f.stored(0).await, f.stored(1).await), (task0, task1));
    assert_eq!(f.w.stats.failed, 1);
    // Room again: the same batch goes through whole.
    f.w.store.free_disk().await;
    let answers = f.batch(reqs()).await;
    assert_eq!(answers, vec![Ok(Answer::Ok), leased(1), reported(false), reported(false)]);
    assert_eq!(f.row(0).await.1, Some(2));
    assert_eq!(f.row(1).await.0, "running");
}

/// The expiry tick re-queues a lease one timeout after its last sign of life, and a
/// failure report re-queues at once; each costs an attempt, and the last one fails
/// the task for good, in the store as in the core.
async fn expired_and_failed_leases_are_stored_requeued_then_failed<S: Fixture>(tag: &str) {
    let mut f = Farm::<S>::new(tag).await;
    assert_eq!(f.batch(vec![lease("a")]).await, vec![leased(0)]);
    f.tick_for(LEASE_TIMEOUT_MS).await;
    assert_eq!(f.row(0).await.0, "running", "expired only after a full timeout");
    f.tick_for(1_000).await;
    let t = f.stored(0).await;
    assert_eq!((t.state.as_str(), t.attempts, t.reason), ("queued", 1, None));
    assert_eq!((t.lease_id, t.worker, t.lease_expires_ms, t.seq), (None, None, None, None));
    assert_eq!(f.batch(vec![report("a", 0, 1, 1.0, false, 0)]).await, vec![UNKNOWN]);

    let fail = |lease: &str| Request::Fail { lease_id: lease.into(), task_id: 0, reason: "boom".into() };
    assert_eq!(f.batch(vec![lease("b"), fail("b")]).await, vec![leased(0), Ok(Answer::Ok)]);
    let t = f.stored(0).await;
    assert_eq!((t.state.as_str(), t.attempts, t.lease_id), ("queued", 2, None));

    assert_eq!(f.batch(vec![lease("c")]).await, vec![leased(0)]);
    f.tick_for(LEASE_TIMEOUT_MS + 1_000).await;
    let t = f.stored(0).await;
    let failed = "lease expired 3 times";
    assert_eq!((t.state.as_str(), t.attempts, t.reason.as_deref()), ("failed", 3, Some(failed)));
    assert_eq!(f.w.core.task(0).unwrap().state, TaskState::Failed { reason: failed.into() });
    assert_eq!(f.batch(vec![lease("d")]).await, vec![leased(1)], "a failed task is not leased again");
}

/// When no batch ran for longer than allowed (the coordinator stopped, or its clock
/// stepped) or the last one was not persisted, no worker could have kept its lease
/// alive meanwhile: every running lease gets a full timeout instead of expiring at
/// the next tick.
async fn a_coordinator_away_or_unable_to_write_gives_running_leases_a_full_timeout<S: Fixture>(tag: &str) {
    let mut f = Farm::<S>::new(tag).await;
    assert_eq!(f.batch(vec![lease("a")]).await, vec![leased(0)]);
    f.advance(3 * LEASE_TIMEOUT_MS);
    assert_eq!(f.batch(vec![Request::Expire]).await, vec![Ok(Answer::Ok)]);
    assert_eq!(f.row(0).await.4.as_deref(), Some("a"), "not expired after an absence");
    assert_eq!(f.batch(vec![report("a", 0, 1, 1.0, false, 0)]).await, vec![reported(false)]);
    // With the tick running, the lease expires one timeout after the report.
    f.tick_for(LEASE_TIMEOUT_MS + 1_000).await;
    assert_eq!(f.stored(0).await.attempts, 1);

    // A lease at its last moment whose batch fails (its heartbeats could not be
    // written either): the next tick, a second later, gives it a full timeout.
    let resumed = Ok(Answer::Lease { leased: Some((0, Some("checkpoint a 1".into()))), campaign_done: false });
    assert_eq!(f.batch(vec![lease("b")]).await, vec![resumed]);
    f.tick_for(LEASE_TIMEOUT_MS).await;
    f.w.store.fill_disk().await;
    assert!(matches!(
        &f.batch(vec![report("b", 0, 1, 2.0, false, 200_000)]).await[..],
        [Err(JobError::NotPersisted(_))]
    ));
    f.w.store.free_disk().await;
    f.tick_for(1_000).await;
    assert_eq!(f.row(0).await.4.as_deref(), Some("b"), "not expired after a failed batch");
    f.tick_for(LEASE_TIMEOUT_MS + 1_000).await;
    assert_eq!(f.stored(0).await.attempts, 2, "expired a timeout later");
}

/// After a drain nothing more is leased, a batch that fails does not undo it, and
/// it counts only the running leases this coordinator granted (not those it found
/// at its start), while their reports and releases go on being taken.
async fn a_drain_leases_nothing_more_and_waits_only_for_its_own_leases<S: Fixture>(tag: &str) {
    let mut f = Farm::<S>::new(tag).await;
    assert_eq!(f.batch(vec![lease("a"), lease("b")]).await, vec![leased(0), leased(1)]);
    let mut f = f.restarted().await;
    assert_eq!(f.batch(vec![lease("c")]).await, vec![leased(2)]);
    f.w.store.fill_disk().await;
    let answers = f.batch(vec![Request::Drain, report("c", 2, 1, 1.0, false, 200_000)]).await;
    assert!(answers.iter().all(|a| matches!(a, Err(JobError::NotPersisted(_)))), "{answers:?}");
    f.w.store.free_disk().await;
    let nothing = Ok(Answer::Lease { leased: None, campaign_done: false });
    assert_eq!(f.batch(vec![lease("d")]).await, vec![nothing.clone()]);
    assert_eq!(f.row(3).await.0, "queued");
    assert_eq!(f.batch(vec![Request::Drain]).await, vec![Ok(Answer::Draining { running: 1 })]);
    let answers = f.batch(vec![report("c", 2, 1, 1.0, false, 0), release("c", 2, 1, None), lease("e")]).await;
    assert_eq!(answers, vec![reported(false), Ok(Answer::Ok), nothing]);
    assert_eq!(f.batch(vec![Request::Drain]).await, vec![Ok(Answer::Draining { running: 0 })]);
    assert_eq!(f.w.core.counts().running, 2, "the inherited leases still run");
}

/// A lease answers with the task's latest checkpoint: a report's, or a release's
/// when it goes past the lease's last report.
async fn a_lease_hands_out_the_latest_checkpoint_kept<S: Fixture>(tag: &str) {
    let mut f = Farm::<S>::new(tag).await;
    let leased_from = |checkpoint: &str| {
        vec![Ok(Answer::Lease { leased: Some((0, Some(checkpoint.to_string()))), campaign_done: false })]
    };
    assert_eq!(f.batch(vec![lease("a")]).await, vec![leased(0)]);
    let answers = f.batch(vec![report("a", 0, 1, 1.0, false, 0), release("a", 0, 1, Some("release a 1"))]).await;
    assert_eq!(answers, vec![reported(false), Ok(Answer::Ok)]);
    assert_eq!(f.batch(vec![lease("b")]).await, leased_from("checkpoint a 1"), "not past the report");
    assert_eq!(f.batch(vec![release("b", 0, 1, Some("release b 1"))]).await, vec![Ok(Answer::Ok)]);
    assert_eq!(f.batch(vec![lease("c")]).await, leased_from("release b 1"));
    assert_eq!(f.batch(vec![release("c", 0, 1, None)]).await, vec![Ok(Answer::Ok)]);
    assert_eq!(f.batch(vec![lease("d")]).await, leased_from("release b 1"), "a release without one keeps it");
}

/// [`Writer::run`] takes what is queued, at most [`MAX_BATCH`] jobs to a
/// transaction, answers each, and stops at [`Job::Stop`]: a job queued after it is
/// not done (its sender learns that the writer is gone).
async fn queued_jobs_are_written_in_batches_of_at_most_max_batch_until_stop<S: Fixture>(tag: &str) {
    let mut store = S::campaign(tag).await;
    let core = store.load_core(MAX_ATTEMPTS, LEASE_TIMEOUT_MS).await.unwrap();
    let (tx, rx) = mpsc::channel(4 * MAX_BATCH);
    let mut answers = Vec::new();
    let mut send = |req| {
        let (reply, answer) = oneshot::channel();
        tx.try_send(Job::Do(req, Some(reply))).unwrap();
        answers.push(answer);
    };
    send(lease("a"));
    for _ in 1..200 {
        send(Request::Heartbeat { lease_id: "a".into() });
    }
    tx.try_send(Job::Stop).unwrap();
    send(lease("b"));
    let (mut store, stats) = Writer::new(core, store, ALLOWED_GAP_MS).run(rx).await;
    assert_eq!(stats, Stats { transactions: 2, jobs: 200, largest: MAX_BATCH, failed: 0 });
    let after_stop = answers.pop().unwrap();
    assert!(after_stop.await.is_err(), "a job after the stop was answered");
    assert_eq!(answers.remove(0).await.unwrap(), leased(0));
    for a in answers {
        assert_eq!(a.await.unwrap(), Ok(Answer::Ok));
    }
    assert_eq!(store.stored_task(1).await.unwrap().unwrap().state, "queued");
}

/// A commit that fails (as when the disk refuses the fsync) keeps nothing of its
/// batch, in the store or the core, and fails every job; SQLite offers no way to
/// make its commit fail on demand.
#[tokio::test]
async fn a_commit_that_fails_keeps_nothing() {
    let mut f = Farm::<MemoryStore>::new("").await;
    let job = schemas::SlurmJobRecord {
        job_id: 7,
        kind: "worker".into(),
        array_size: 4,
        submitted_by: "submit".into(),
        time_limit: "1:00:00".into(),
        cluster: None,
        script: "#!/bin/sh\n".into(),
    };
    let reqs = || vec![lease("a"), report("a", 0, 1, 1.0, true, 0), Request::RecordSlurmJob(job.clone())];
    let (core, task0) = (f.w.core.clone(), f.stored(0).await);
    f.w.store.fail_commits(true);
    let answers = f.batch(reqs()).await;
    assert!(
        answers.iter().all(|a| matches!(a, Err(JobError::NotPersisted(why)) if why.contains("I/O"))),
        "{answers:?}"
    );
    assert!(f.w.core == core, "the lease core kept part of a failed batch");
    assert_eq!(f.stored(0).await, task0);
    assert_eq!((f.ended().await, f.w.store.jobs().count()), (vec![], 0));
    f.w.store.fail_commits(false);
    assert_eq!(f.batch(reqs()).await, vec![leased(0), reported(true), Ok(Answer::Ok)]);
    assert_eq!(f.row(0).await.0, "done");
    assert_eq!(f.ended().await.len(), 1);
    assert_eq!(f.w.store.jobs().map(|(j, _)| j.job_id).collect::<Vec<_>>(), vec![7]);
}
