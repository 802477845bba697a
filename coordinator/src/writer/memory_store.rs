//! An in-memory [`Store`], a fake for tests: the campaign's task rows, ended leases
//! and SLURM job records as plain values, each write doing to them what its SQL in
//! [`crate::queue`] does to the tables, column for column, with the same
//! transaction semantics: a batch stages its writes (and reads them back), commit
//! keeps them, dropping it discards them. A write can be made to fail as on a full
//! disk ([`MemoryStore::set_room`]) and a commit as on a failed fsync
//! ([`MemoryStore::fail_commits`]), so that the writer's rollback is tested. The
//! writer's tests run on it and on [`super::SqliteStore`] alike, which keeps the two
//! in step. Not for serving: nothing of it survives the process.
//!
//! Always compiled, not behind a feature: it is small and needs nothing the crate
//! does not already have, no binary links what it does not use, and tests of this
//! crate and of others (the server's, the `tests` crate's) can use it as they are.

use super::store::{Store, WriteBatch};
use crate::lease_core::{
    Core, Ended, Lease, LeaseGrant, Ms, ReleaseDecision, ReportAccept, Requeue, TaskEntry, TaskState,
};
use crate::queue::{ReportData, StoredTask};
use anyhow::{Context, Result, bail};
use schemas::{CampaignSpec, SlurmJobRecord};
use std::collections::{BTreeMap, HashMap};

/// A campaign held in memory.
#[derive(Clone, Debug, Default)]
pub struct MemoryStore {
    tasks: Vec<StoredTask>,
    ended: BTreeMap<u64, Ended>,
    /// By job id: the record and when it was submitted.
    jobs: BTreeMap<u64, (SlurmJobRecord, Ms)>,
    /// Bytes of text the store can still take; `None`: unlimited.
    room: Option<usize>,
    fail_commits: bool,
}

impl MemoryStore {
    /// A new campaign of `spec`'s tasks, all queued, as `queue::create_campaign`
    /// writes it.
    pub fn new(spec: &CampaignSpec) -> MemoryStore {
        let tasks = schemas::enumerate_tasks(spec)
            .into_iter()
            .map(|t| StoredTask {
                point_id: t.point as u32,
                seed_index: t.seed_index,
                state: "queued".into(),
                attempts: 0,
                lease_id: None,
                worker: None,
                lease_expires_ms: None,
                seq: None,
                reason: None,
                simulated_time: 0.0,
                events: 0,
                d_estimate: None,
                snapshot: None,
                checkpoint: None,
                updated_ms: None,
            })
            .collect();
        MemoryStore { tasks, ..MemoryStore::default() }
    }

    /// `Some(bytes)`: the store can take that many more bytes of text (snapshots,
    /// checkpoints, lease ids, reasons...); a write that would grow what it stores
    /// by more fails, as SQLite's do on a full disk ("database or disk is full"),
    /// and a failed batch uses none of it. `None`: no limit.
    pub fn set_room(&mut self, room: Option<usize>) {
        self.room = room;
    }

    /// Whether every commit fails from now on, as when the disk refuses the fsync.
    pub fn fail_commits(&mut self, fail: bool) {
        self.fail_commits = fail;
    }

    /// The committed SLURM job records, by job id, with when each was submitted.
    pub fn jobs(&self) -> impl Iterator<Item = (&SlurmJobRecord, Ms)> {
        self.jobs.values().map(|(j, at)| (j, *at))
    }
}

/// The bytes of text a task row stores.
fn text_bytes(t: &StoredTask) -> usize {
    [&t.lease_id, &t.worker, &t.reason, &t.snapshot, &t.checkpoint]
        .map(|s| s.as_deref().map_or(0, str::len))
        .iter()
        .sum()
}

/// The lease columns cleared, as when a lease ends.
fn end_lease(t: &mut StoredTask, now: Ms) {
    t.lease_id = None;
    t.worker = None;
    t.lease_expires_ms = None;
    t.seq = None;
    t.updated_ms = Some(now);
}

/// A batch: the rows it changed, copied on their first change.
pub struct MemoryBatch<'s> {
    store: &'s mut MemoryStore,
    tasks: HashMap<u64, StoredTask>,
    /// `None`: deleted.
    ended: BTreeMap<u64, Option<Ended>>,
    jobs: Vec<(SlurmJobRecord, Ms)>,
    room: Option<usize>,
}

impl MemoryBatch<'_> {
    /// Task `id`'s row as the batch has it.
    fn task(&self, id: u64) -> Option<&StoredTask> {
        self.tasks.get(&id).or_else(|| self.store.tasks.get(id as usize))
    }

    /// Takes `bytes` of room, or fails as a full disk does.
    fn grow(&mut self, bytes: usize) -> Result<()> {
        if let Some(room) = &mut self.room {
            *room = room.checked_sub(bytes).context("database or disk is full (the memory store's room is used up)")?;
        }
        Ok(())
    }

    /// `UPDATE tasks SET ... WHERE task_id = id`: changes nothing if there is no
    /// such task.
    fn update(&mut self, id: u64, change: impl FnOnce(&mut StoredTask)) -> Result<()> {
        let Some(old) = self.task(id) else { return Ok(()) };
        let mut new = old.clone();
        change(&mut new);
        self.grow(text_bytes(&new).saturating_sub(text_bytes(old)))?;
        self.tasks.insert(id, new);
        Ok(())
    }
}

impl Store for MemoryStore {
    type Batch<'s> = MemoryBatch<'s>;

    async fn begin(&mut self) -> Result<MemoryBatch<'_>> {
        let room = self.room;
        Ok(MemoryBatch { store: self, tasks: HashMap::new(), ended: BTreeMap::new(), jobs: Vec::new(), room })
    }

    async fn load_core(&mut self, max_attempts: u32, lease_timeout_ms: Ms) -> Result<Core> {
        let mut entries = Vec::with_capacity(self.tasks.len());
        for (id, t) in self.tasks.iter().enumerate() {
            let state = match t.state.as_str() {
                "queued" => TaskState::Queued,
                "running" => TaskState::Running(Lease {
                    lease_id: t.lease_id.clone().with_context(|| format!("task {id} runs without a lease"))?,
                    worker: t.worker.clone().unwrap_or_default(),
                    expires_ms: t.lease_expires_ms.unwrap_or(0),
                    seq: t.seq,
                }),
                "done" => TaskState::Done,
                _ => TaskState::Failed { reason: t.reason.clone().unwrap_or_default() },
            };
            let (attempts, simulated_time, seed_index, point) =
                (t.attempts, t.simulated_time, t.seed_index, t.point_id);
            entries.push(TaskEntry { state, attempts, simulated_time, seed_index, point });
        }
        let mut core = Core::new(entries, max_attempts, lease_timeout_ms);
        for (&id, e) in &self.ended {
            core.remember(id, e.clone());
        }
        Ok(core)
    }

    async fn stored_task(&mut self, task_id: u64) -> Result<Option<StoredTask>> {
        Ok(self.tasks.get(task_id as usize).cloned())
    }

    async fn ended_leases(&mut self) -> Result<Vec<(u64, Ended)>> {
        Ok(self.ended.iter().map(|(&id, e)| (id, e.clone())).collect())
    }

    async fn close(self) -> Result<()> {
        Ok(())
    }
}

impl WriteBatch for MemoryBatch<'_> {
    async fn lease(&mut self, g: &LeaseGrant, now: Ms) -> Result<Option<String>> {
        if self.task(g.task_id).is_none() {
            bail!("no task {} to lease", g.task_id);
        }
        self.update(g.task_id, |t| {
            t.state = "running".into();
            t.lease_id = Some(g.lease.lease_id.clone());
            t.worker = Some(g.lease.worker.clone());
            t.lease_expires_ms = Some(g.lease.expires_ms);
            t.seq = None;
            t.updated_ms = Some(now);
        })?;
        Ok(self.task(g.task_id).and_then(|t| t.checkpoint.clone()))
    }

    async fn report(&mut self, r: &ReportAccept, data: &ReportData<'_>, now: Ms) -> Result<()> {
        self.update(r.task_id, |t| {
            t.snapshot = Some(data.snapshot.to_string());
            t.checkpoint = Some(data.checkpoint.to_string());
            t.simulated_time = r.simulated_time;
            t.events = data.events;
            t.d_estimate = data.d_estimate;
            t.seq = Some(r.seq);
            t.updated_ms = Some(now);
            if r.done {
                t.state = "done".into();
                t.lease_id = None;
                t.lease_expires_ms = None;
            } else {
                t.lease_expires_ms = Some(r.expires_ms);
            }
        })
    }

    async fn heartbeat(&mut self, task_id: u64, expires_ms: Ms) -> Result<()> {
        self.update(task_id, |t| t.lease_expires_ms = Some(expires_ms))
    }

    async fn release(&mut self, r: &ReleaseDecision, checkpoint: Option<&str>, now: Ms) -> Result<()> {
        self.update(r.task_id, |t| {
            t.state = "queued".into();
            end_lease(t, now);
            if let (true, Some(cp)) = (r.keep_checkpoint, checkpoint) {
                t.checkpoint = Some(cp.to_string());
            }
        })
    }

    async fn requeue(&mut self, rs: &[Requeue], now: Ms) -> Result<()> {
        for r in rs {
            self.update(r.task_id, |t| {
                t.state = if r.failed.is_some() { "failed" } else { "queued" }.into();
                t.reason = r.failed.clone();
                t.attempts = r.attempts;
                end_lease(t, now);
            })?;
        }
        Ok(())
    }

    async fn put_ended(&mut self, task_id: u64, e: &Ended) -> Result<()> {
        if self.task(task_id).is_none() {
            bail!("FOREIGN KEY constraint failed (an ended lease of task {task_id}, which does not exist)");
        }
        let old = self.ended.get(&task_id).cloned().unwrap_or_else(|| self.store.ended.get(&task_id).cloned());
        self.grow(e.lease_id.len().saturating_sub(old.map_or(0, |o| o.lease_id.len())))?;
        self.ended.insert(task_id, Some(e.clone()));
        Ok(())
    }

    async fn forget_ended(&mut self, task_ids: &[u64]) -> Result<()> {
        for &id in task_ids {
            self.ended.insert(id, None);
        }
        Ok(())
    }

    async fn record_job(&mut self, job: &SlurmJobRecord, now: Ms) -> Result<()> {
        let text = [&job.kind, &job.submitted_by, &job.time_limit, &job.script].map(|s| s.len()).iter().sum::<usize>();
        self.grow(text + job.cluster.as_deref().map_or(0, str::len))?;
        self.jobs.push((job.clone(), now));
        Ok(())
    }

    async fn commit(self) -> Result<()> {
        let MemoryBatch { store, tasks, ended, jobs, room } = self;
        if store.fail_commits {
            bail!("disk I/O error (the memory store fails its commits)");
        }
        for (id, t) in tasks {
            store.tasks[id as usize] = t;
        }
        for (id, e) in ended {
            match e {
                Some(e) => store.ended.insert(id, e),
                None => store.ended.remove(&id),
            };
        }
        for (job, at) in jobs {
            store.jobs.insert(job.job_id, (job, at));
        }
        store.room = room;
        Ok(())
    }
}
