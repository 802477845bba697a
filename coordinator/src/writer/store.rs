//! What the writer needs from storage, as a trait: batches of writes that are kept
//! whole or not at all ([`Store::begin`], [`WriteBatch::commit`]; dropping a batch
//! uncommitted discards it), the write that persists each kind of decision of the
//! lease core, the core as stored (for a start or a restart) and, for tests, a
//! look at what was written. [`SqliteStore`] is the real one, over the campaign
//! database (its SQL stays in [`crate::queue`]); `memory_store` holds a fake for
//! tests. It decides nothing: what to write is the writer's and the core's.
//!
//! The futures are `Send`, so that a store can serve a writer on any runtime.

use crate::lease_core::{Core, Ended, LeaseGrant, Ms, ReleaseDecision, ReportAccept, Requeue};
use crate::queue::{self, ReportData, StoredTask};
use anyhow::Result;
use schemas::SlurmJobRecord;
use sqlx::{Connection, Sqlite, SqliteConnection, Transaction};
use std::future::Future;

/// The campaign's storage, as the writer uses it.
pub trait Store {
    type Batch<'s>: WriteBatch
    where
        Self: 's;

    /// Opens a batch of writes (a transaction): nothing of it is kept unless it
    /// commits, and it sees its own writes.
    fn begin(&mut self) -> impl Future<Output = Result<Self::Batch<'_>>> + Send;

    /// The lease core as stored (task id = index), with its ended leases.
    fn load_core(&mut self, max_attempts: u32, lease_timeout_ms: Ms) -> impl Future<Output = Result<Core>> + Send;

    /// Task `task_id`'s row as committed, if the task exists.
    fn stored_task(&mut self, task_id: u64) -> impl Future<Output = Result<Option<StoredTask>>> + Send;

    /// Every ended lease as committed, by task id.
    fn ended_leases(&mut self) -> impl Future<Output = Result<Vec<(u64, Ended)>>> + Send;

    /// Closes the store once the writer stops.
    fn close(self) -> impl Future<Output = Result<()>> + Send;
}

/// A batch of writes, one per decision of the core (each in the terms the core
/// decided it); an error means the batch must not commit.
pub trait WriteBatch {
    /// A lease granted; returns the task's latest checkpoint.
    fn lease(&mut self, g: &LeaseGrant, now: Ms) -> impl Future<Output = Result<Option<String>>> + Send;

    /// An accepted report (not a replay): its snapshot, checkpoint and the lease's
    /// renewal, or the task's completion.
    fn report(&mut self, r: &ReportAccept, data: &ReportData<'_>, now: Ms) -> impl Future<Output = Result<()>> + Send;

    /// A lease renewed until `expires_ms` (a heartbeat, or a report's replay).
    fn heartbeat(&mut self, task_id: u64, expires_ms: Ms) -> impl Future<Output = Result<()>> + Send;

    /// A lease given back (not a replay), with the release's checkpoint if any.
    fn release(
        &mut self,
        r: &ReleaseDecision,
        checkpoint: Option<&str>,
        now: Ms,
    ) -> impl Future<Output = Result<()>> + Send;

    /// Tasks back in the queue or failed for good (expired leases, failures).
    fn requeue(&mut self, rs: &[Requeue], now: Ms) -> impl Future<Output = Result<()>> + Send;

    /// The ended lease the core now remembers for `task_id`, replacing the one before.
    fn put_ended(&mut self, task_id: u64, e: &Ended) -> impl Future<Output = Result<()>> + Send;

    /// The ended leases of `task_ids`, forgotten.
    fn forget_ended(&mut self, task_ids: &[u64]) -> impl Future<Output = Result<()>> + Send;

    /// A SLURM job submitted at `now` (one submitted again replaces its record).
    fn record_job(&mut self, job: &SlurmJobRecord, now: Ms) -> impl Future<Output = Result<()>> + Send;

    /// Keeps every write of the batch, or none if it fails.
    fn commit(self) -> impl Future<Output = Result<()>> + Send;
}

/// The campaign database, through the coordinator's one read-write connection.
pub struct SqliteStore {
    conn: SqliteConnection,
}

impl SqliteStore {
    pub fn new(conn: SqliteConnection) -> SqliteStore {
        SqliteStore { conn }
    }

    #[cfg(test)]
    pub(crate) fn connection(&mut self) -> &mut SqliteConnection {
        &mut self.conn
    }
}

/// One SQLite transaction; dropped uncommitted, SQLite rolls it back.
pub struct SqliteBatch<'c>(Transaction<'c, Sqlite>);

impl Store for SqliteStore {
    type Batch<'s> = SqliteBatch<'s>;

    async fn begin(&mut self) -> Result<SqliteBatch<'_>> {
        Ok(SqliteBatch(self.conn.begin().await?))
    }

    async fn load_core(&mut self, max_attempts: u32, lease_timeout_ms: Ms) -> Result<Core> {
        queue::load_core(&mut self.conn, max_attempts, lease_timeout_ms).await
    }

    async fn stored_task(&mut self, task_id: u64) -> Result<Option<StoredTask>> {
        queue::stored_task(&mut self.conn, task_id).await
    }

    async fn ended_leases(&mut self) -> Result<Vec<(u64, Ended)>> {
        queue::ended_leases(&mut self.conn).await
    }

    async fn close(self) -> Result<()> {
        Ok(self.conn.close().await?)
    }
}

impl WriteBatch for SqliteBatch<'_> {
    async fn lease(&mut self, g: &LeaseGrant, now: Ms) -> Result<Option<String>> {
        queue::apply_lease(&mut self.0, g, now).await
    }

    async fn report(&mut self, r: &ReportAccept, data: &ReportData<'_>, now: Ms) -> Result<()> {
        queue::apply_report(&mut self.0, r, data, now).await
    }

    async fn heartbeat(&mut self, task_id: u64, expires_ms: Ms) -> Result<()> {
        queue::apply_heartbeat(&mut self.0, task_id, expires_ms).await
    }

    async fn release(&mut self, r: &ReleaseDecision, checkpoint: Option<&str>, now: Ms) -> Result<()> {
        queue::apply_release(&mut self.0, r, checkpoint, now).await
    }

    async fn requeue(&mut self, rs: &[Requeue], now: Ms) -> Result<()> {
        queue::apply_requeues(&mut self.0, rs, now).await
    }

    async fn put_ended(&mut self, task_id: u64, e: &Ended) -> Result<()> {
        queue::put_ended(&mut self.0, task_id, e).await
    }

    async fn forget_ended(&mut self, task_ids: &[u64]) -> Result<()> {
        queue::forget_ended(&mut self.0, task_ids).await
    }

    async fn record_job(&mut self, job: &SlurmJobRecord, now: Ms) -> Result<()> {
        queue::record_job(&mut self.0, job, now).await
    }

    async fn commit(self) -> Result<()> {
        Ok(self.0.commit().await?)
    }
}
