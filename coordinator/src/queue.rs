//! The queue: the campaign database, and all of meander's SQL. Opening it (WAL,
//! busy timeout, embedded migrations), making and extending a campaign's tasks,
//! loading the lease core, the writes that persist the core's decisions, the reads
//! behind status and results, and the SLURM job records. Runtime queries only (no
//! build-time DATABASE_URL).

use crate::lease_core::{Core, Ended, Lease, LeaseGrant, ReleaseDecision, ReportAccept, Requeue, TaskEntry, TaskState};
use crate::merge::{self, TaskRow};
use anyhow::{Context, Result, bail};
use schemas::{
    CampaignSpec, GridPoint, PointExtra, RecordedJob, ResultPoint, ResultsDoc, SlurmJobRecord, StatusDoc, TaskCounts,
    TaskCurve, TaskKey,
};
use sim_core::Radius;
use sqlx::migrate::{Migration, MigrationType, Migrator};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqliteSynchronous};
use sqlx::{ConnectOptions, Connection, QueryBuilder, Row, SqlStr, Sqlite, SqliteConnection};
use std::borrow::Cow;
use std::path::Path;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

pub const DB_FILE: &str = "campaign.db";

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0)
}

fn migrator() -> Migrator {
    Migrator::with_migrations(vec![
        Migration::new(
            1,
            Cow::Borrowed("campaign"),
            MigrationType::Simple,
            SqlStr::from_static(include_str!("../migrations/0001_campaign.sql")),
            false,
        ),
        Migration::new(
            2,
            Cow::Borrowed("tasks_by_state"),
            MigrationType::Simple,
            SqlStr::from_static(include_str!("../migrations/0002_tasks_by_state.sql")),
            false,
        ),
        Migration::new(
            3,
            Cow::Borrowed("ended_leases"),
            MigrationType::Simple,
            SqlStr::from_static(include_str!("../migrations/0003_ended_leases.sql")),
            false,
        ),
        Migration::new(
            100,
            Cow::Borrowed("slurm_jobs"),
            MigrationType::Simple,
            SqlStr::from_static(include_str!("../migrations/0100_slurm_jobs.sql")),
            false,
        ),
    ])
}

/// Opens (or creates) the database for writing, migrated. `full_sync`: fsync the
/// WAL at every commit (survives power loss); otherwise SQLite's `NORMAL` in WAL
/// mode: every commit survives a crash or SIGKILL of the process, and the WAL is
/// fsynced at checkpoints (a power loss may roll back the last commits).
pub async fn open_rw(path: &Path, create: bool, full_sync: bool) -> Result<SqliteConnection> {
    let sync = if full_sync { SqliteSynchronous::Full } else { SqliteSynchronous::Normal };
    open_with(path, create, SqliteJournalMode::Wal, sync).await
}

/// WAL pages between automatic checkpoints on the coordinator's connection
/// (SQLite's default is 1000). A report writes ~10 pages, so the default
/// checkpointed after nearly every batch of reports, each time with two fsyncs and a
/// pass over the WAL; at 10,000 (a WAL of up to ~40 MB, which the next start reads
/// back after a crash) its SQLite thread used ~15% less CPU in `bench-farm`.
const SERVE_WAL_AUTOCHECKPOINT: &str = "PRAGMA wal_autocheckpoint = 10000";

/// [`open_rw`] for `meander serve`, the one long-running writer.
pub async fn open_serving(path: &Path, full_sync: bool) -> Result<SqliteConnection> {
    let mut conn = open_rw(path, false, full_sync).await?;
    sqlx::query(SERVE_WAL_AUTOCHECKPOINT).execute(&mut conn).await?;
    Ok(conn)
}

/// Opens a new database for a one-shot bulk build in a scratch folder (no journal,
/// no fsync until [`finish_build`]: a crash leaves only the scratch folder, which
/// is discarded).
pub async fn open_build(path: &Path) -> Result<SqliteConnection> {
    open_with(path, true, SqliteJournalMode::Off, SqliteSynchronous::Off).await
}

/// Switches a built database to WAL and syncs it to disk.
pub async fn finish_build(mut conn: SqliteConnection) -> Result<()> {
    sqlx::query("PRAGMA journal_mode = WAL").execute(&mut conn).await?;
    sqlx::query("PRAGMA synchronous = FULL").execute(&mut conn).await?;
    conn.close().await?;
    Ok(())
}

async fn open_with(
    path: &Path,
    create: bool,
    journal: SqliteJournalMode,
    sync: SqliteSynchronous,
) -> Result<SqliteConnection> {
    let base =
        SqliteConnectOptions::new().filename(path).busy_timeout(Duration::from_secs(10)).disable_statement_logging();
    if !create {
        // Looked at first on a connection that sets no journal mode: the one below
        // switches the file to WAL as it connects (rewriting another program's
        // database's header, or making an empty file a database), and its
        // migrations would turn an empty file into an empty campaign.
        let mut probe = base.clone().connect().await.map_err(|e| cannot_open(path, &e))?;
        let checked = check_is_campaign(&mut probe, path).await;
        let _ = probe.close().await;
        checked?;
    }
    let opts = base.create_if_missing(create).journal_mode(journal).synchronous(sync).foreign_keys(true);
    let mut conn = opts.connect().await.map_err(|e| cannot_open(path, &e))?;
    let migrator = migrator();
    // sqlx takes no lock around SQLite migrations, so two writers opening a campaign
    // that lacks one (a `serve` starting while `meander slurm coordinator` records its
    // job) both apply it, and the later fails ("index ... already exists", or busy).
    // It looks again: by then the migration is applied and there is nothing to do.
    if migrator.run_direct(None, &mut conn, false).await.is_err() {
        migrator
            .run_direct(None, &mut conn, false)
            .await
            .with_context(|| format!("cannot migrate {}", path.display()))?;
    }
    Ok(conn)
}

/// Refuses a folder that holds no campaign (missing, not a folder, or without its
/// database), before anything is created in it.
pub fn require_campaign(dir: &Path) -> Result<()> {
    if !dir.join(DB_FILE).is_file() {
        host::refuse!("no campaign in {}: create it with `meander init SPEC --dir {}`", dir.display(), dir.display());
    }
    Ok(())
}

/// Opens the database for reading only (works beside a running coordinator).
pub async fn open_ro(path: &Path) -> Result<SqliteConnection> {
    require_campaign(path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")))?;
    let base =
        SqliteConnectOptions::new().filename(path).busy_timeout(Duration::from_secs(10)).disable_statement_logging();
    // A WAL database whose -shm file is gone (no coordinator running) cannot be read
    // read-only; opening it read-write only recreates that file. In a folder that
    // cannot be written (a read-only mount of a finished campaign) no writer can be at
    // work either, so the file is then read as immutable, which ignores the WAL: only
    // when that holds nothing (else the last commits would be silently missing).
    let wal = path.with_file_name(format!("{}-wal", DB_FILE));
    let wal_has_commits = std::fs::metadata(&wal).is_ok_and(|m| m.len() > 0);
    let attempts = [base.clone().read_only(true), base.clone(), base.read_only(true).immutable(true)];
    let mut last = None;
    for (i, opts) in attempts.into_iter().enumerate() {
        if i == 2 && wal_has_commits {
            bail!(
                "{} cannot be read here: its folder cannot be written, and {} holds commits that were never \
                 checkpointed, which SQLite reads only with a {}-shm file it must create; copy the folder somewhere \
                 writable and read it there",
                path.display(),
                wal.display(),
                DB_FILE
            );
        }
        let opened = match opts.connect().await {
            Ok(mut conn) => check_is_campaign(&mut conn, path).await.map(|()| conn),
            Err(e) => Err(cannot_open(path, &e)),
        };
        match opened {
            Ok(conn) => return Ok(conn),
            // A file that is not a campaign is that, however it is opened.
            Err(e) if e.is::<NotACampaign>() => return Err(e),
            Err(e) if i == 2 || (i == 1 && folder_is_writable(path)) => return Err(e),
            Err(e) => last = Some(e),
        }
    }
    Err(last.unwrap_or_else(|| anyhow::anyhow!("cannot open {}", path.display())))
}

/// Whether the folder holding `path` can be written (so SQLite could make its -shm).
fn folder_is_writable(path: &Path) -> bool {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::ffi::CString::new(dir.as_os_str().as_encoded_bytes())
        // SAFETY: access only reads the NUL-terminated path.
        .is_ok_and(|c| unsafe { libc::access(c.as_ptr(), libc::W_OK) } == 0)
}

/// SQLite's reason, once (sqlx's error repeats it as its source).
fn sqlite_reason(e: &sqlx::Error) -> String {
    match e {
        sqlx::Error::Database(d) => d.message().to_string(),
        other => other.to_string(),
    }
}

/// A campaign.db that cannot be used, with what to do about it.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct NotACampaign(String);

fn not_a_campaign(path: &Path, why: &str) -> anyhow::Error {
    let dir = path.parent().map(|p| p.display().to_string()).unwrap_or_default();
    NotACampaign(format!(
        "{} is not a usable campaign database ({why}): restore it from a backup if it was damaged, or move it \
         aside and create the campaign again with `meander init SPEC --dir {dir}`",
        path.display()
    ))
    .into()
}

fn cannot_open(path: &Path, e: &sqlx::Error) -> anyhow::Error {
    let why = sqlite_reason(e);
    if why.contains("malformed") || why.contains("not a database") {
        not_a_campaign(path, &why)
    } else {
        anyhow::anyhow!("cannot open {}: {why}", path.display())
    }
}

/// Refuses a database without a campaign's tables. SQLite reads a file only at the
/// first query: asked at once, a file that is not a campaign is named as such instead
/// of failing some query later.
async fn check_is_campaign(conn: &mut SqliteConnection, path: &Path) -> Result<()> {
    let tables = sqlx::query_scalar::<_, i64>(
        "SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name IN ('meta', 'points', 'tasks')",
    )
    .fetch_one(&mut *conn)
    .await;
    match tables {
        Ok(3) => Ok(()),
        Ok(0) => Err(not_a_campaign(path, "empty, or another SQLite database: it has none of a campaign's tables")),
        Ok(_) => Err(not_a_campaign(path, "some of a campaign's tables are missing")),
        Err(e) => Err(cannot_open(path, &e)),
    }
}

pub async fn get_meta(conn: &mut SqliteConnection, key: &'static str) -> Result<Option<String>> {
    Ok(sqlx::query_scalar::<_, String>("SELECT value FROM meta WHERE key = ?")
        .bind(key)
        .fetch_optional(&mut *conn)
        .await?)
}

/// The campaign's spec as stored.
pub async fn load_spec(conn: &mut SqliteConnection) -> Result<CampaignSpec> {
    let text =
        get_meta(conn, "spec").await?.context("the database has no campaign spec (was `meander init` interrupted?)")?;
    CampaignSpec::from_stored_toml(&text).context("the stored campaign spec does not parse")
}

/// Grid points by point id (index).
pub async fn load_points(conn: &mut SqliteConnection) -> Result<Vec<GridPoint>> {
    let rows =
        sqlx::query_as::<_, (i64, f64, String)>("SELECT point_id, density, radius FROM points ORDER BY point_id")
            .fetch_all(&mut *conn)
            .await?;
    rows.into_iter()
        .enumerate()
        .map(|(i, (id, density, radius))| {
            if id != i as i64 {
                bail!("point ids are not contiguous at {id}");
            }
            let radius = Radius::parse(&radius).map_err(|e| anyhow::anyhow!("point {id}: {e:?}"))?;
            Ok(GridPoint { density, radius })
        })
        .collect()
}

const BATCH: usize = 5000;

async fn insert_points(conn: &mut SqliteConnection, points: &[(usize, GridPoint)]) -> Result<()> {
    for chunk in points.chunks(BATCH) {
        let mut qb: QueryBuilder<Sqlite> = QueryBuilder::new("INSERT INTO points (point_id, density, radius) ");
        qb.push_values(chunk, |mut b, (id, p)| {
            b.push_bind(*id as i64).push_bind(p.density).push_bind(p.radius.to_string());
        });
        qb.build().execute(&mut *conn).await?;
    }
    Ok(())
}

async fn insert_tasks(conn: &mut SqliteConnection, tasks: &[TaskKey]) -> Result<()> {
    for chunk in tasks.chunks(BATCH) {
        let mut qb: QueryBuilder<Sqlite> = QueryBuilder::new("INSERT INTO tasks (task_id, point_id, seed_index) ");
        qb.push_values(chunk, |mut b, t| {
            b.push_bind(t.task_id as i64).push_bind(t.point as i64).push_bind(t.seed_index as i64);
        });
        qb.build().execute(&mut *conn).await?;
    }
    Ok(())
}

async fn put_spec(conn: &mut SqliteConnection, spec: &CampaignSpec) -> Result<()> {
    for (k, v) in
        [("spec", spec.to_toml()), ("name", spec.name.clone()), ("schema", schemas::CAMPAIGN_DB_SCHEMA.to_string())]
    {
        sqlx::query(
            "INSERT INTO meta (key, value) VALUES (?, ?) ON CONFLICT (key) DO UPDATE SET value = excluded.value",
        )
        .bind(k)
        .bind(v)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

/// Writes a new campaign: spec, points and every task, in one transaction. The
/// tasks are generated inside SQLite with the formula of
/// [`schemas::enumerate_tasks`] (`task_id = seed_index * points + point`): 10^6
/// rows without a million bound parameters.
pub async fn create_campaign(conn: &mut SqliteConnection, spec: &CampaignSpec) -> Result<u64> {
    let points = spec.points();
    let count = spec.task_count();
    let mut tx = conn.begin().await?;
    put_spec(&mut tx, spec).await?;
    let indexed: Vec<(usize, GridPoint)> = points.iter().copied().enumerate().collect();
    insert_points(&mut tx, &indexed).await?;
    sqlx::query(
        "INSERT INTO tasks (task_id, point_id, seed_index)
         WITH RECURSIVE n(i) AS (SELECT 0 UNION ALL SELECT i + 1 FROM n WHERE i + 1 < ?1)
         SELECT i, i % ?2, i / ?2 FROM n WHERE ?1 > 0",
    )
    .bind(count as i64)
    .bind(points.len() as i64)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(count)
}

/// Adds the new points and seeds of `new` (an extension of the stored spec), in one
/// transaction. New tasks get the next ids, in the same seed-major order.
pub async fn extend_campaign(conn: &mut SqliteConnection, new: &CampaignSpec) -> Result<(u64, u64)> {
    let mut tx = conn.begin().await?;
    let mut points = load_points(&mut tx).await?;
    let mut added_points = Vec::new();
    for p in new.points() {
        if !points.iter().any(|q| p.is_stored_as(q)) {
            added_points.push((points.len(), p));
            points.push(p);
        }
    }
    insert_points(&mut tx, &added_points).await?;
    let existing: Vec<(i64, i64)> =
        sqlx::query_as("SELECT point_id, seed_index FROM tasks").fetch_all(&mut *tx).await?;
    let have: std::collections::HashSet<(i64, i64)> = existing.into_iter().collect();
    let mut next: u64 = sqlx::query_scalar::<_, i64>("SELECT COALESCE(MAX(task_id) + 1, 0) FROM tasks")
        .fetch_one(&mut *tx)
        .await? as u64;
    let wanted: Vec<usize> =
        new.points().iter().map(|p| points.iter().position(|q| p.is_stored_as(q)).expect("just added")).collect();
    let mut tasks = Vec::new();
    for seed_index in 0..new.grid.seeds {
        for &point in &wanted {
            if !have.contains(&(point as i64, seed_index as i64)) {
                tasks.push(TaskKey { task_id: next, point, seed_index });
                next += 1;
            }
        }
    }
    insert_tasks(&mut tx, &tasks).await?;
    put_spec(&mut tx, new).await?;
    tx.commit().await?;
    Ok((added_points.len() as u64, tasks.len() as u64))
}

/// The lease core as the database has it (task id = index).
pub async fn load_core(conn: &mut SqliteConnection, max_attempts: u32, lease_timeout_ms: u64) -> Result<Core> {
    let rows = sqlx::query_as::<_, (i64, i64, i64, String, i64, f64)>(
        "SELECT task_id, point_id, seed_index, state, attempts, simulated_time FROM tasks ORDER BY task_id",
    )
    .fetch_all(&mut *conn)
    .await?;
    let mut leases: std::collections::HashMap<i64, Lease> =
        sqlx::query_as::<_, (i64, String, Option<String>, Option<i64>, Option<i64>)>(
            "SELECT task_id, lease_id, worker, lease_expires_ms, seq FROM tasks WHERE state = 'running'",
        )
        .fetch_all(&mut *conn)
        .await?
        .into_iter()
        .map(|(id, lease_id, worker, expires, seq)| {
            let lease = Lease {
                lease_id,
                worker: worker.unwrap_or_default(),
                expires_ms: expires.unwrap_or(0) as u64,
                seq: seq.map(|s| s as u64),
            };
            (id, lease)
        })
        .collect();
    let mut reasons: std::collections::HashMap<i64, String> =
        sqlx::query_as::<_, (i64, Option<String>)>("SELECT task_id, reason FROM tasks WHERE state = 'failed'")
            .fetch_all(&mut *conn)
            .await?
            .into_iter()
            .map(|(id, r)| (id, r.unwrap_or_default()))
            .collect();
    let mut entries = Vec::with_capacity(rows.len());
    for (i, (id, point, seed_index, state, attempts, time)) in rows.into_iter().enumerate() {
        if id != i as i64 {
            bail!("task ids are not contiguous at {id}");
        }
        let state = match state.as_str() {
            "queued" => TaskState::Queued,
            "running" => TaskState::Running(leases.remove(&id).context("a running task without lease")?),
            "done" => TaskState::Done,
            _ => TaskState::Failed { reason: reasons.remove(&id).unwrap_or_default() },
        };
        entries.push(TaskEntry {
            state,
            attempts: attempts as u32,
            simulated_time: time,
            seed_index: seed_index as u32,
            point: point as u32,
        });
    }
    let mut core = Core::new(entries, max_attempts, lease_timeout_ms);
    // Every row, however old: those past the memory are forgotten (and deleted) at
    // the first expiry tick, by the rule that forgets them in a running coordinator.
    for (id, e) in ended_leases(conn).await? {
        if !core.remember(id, e) {
            bail!("campaign.db is inconsistent: an ended lease of task {id}, which does not exist");
        }
    }
    Ok(core)
}

/// Every persisted ended lease, by task id.
pub async fn ended_leases(conn: &mut SqliteConnection) -> Result<Vec<(u64, Ended)>> {
    let rows = sqlx::query_as::<_, (i64, String, i64, Option<f64>, i64)>(
        "SELECT task_id, lease_id, seq, completed_at, ended_ms FROM ended_leases ORDER BY task_id",
    )
    .fetch_all(&mut *conn)
    .await?;
    Ok(rows
        .into_iter()
        .map(|(id, lease_id, seq, completed_at, ended_ms)| {
            (id as u64, Ended { lease_id, seq: seq as u64, completed_at, at_ms: ended_ms as u64 })
        })
        .collect())
}

/// A task's row as stored: every column but its key. Read whole only to look at
/// what the writer wrote (its tests compare it across stores); serving never does.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredTask {
    pub point_id: u32,
    pub seed_index: u32,
    /// `queued`, `running`, `done` or `failed`.
    pub state: String,
    pub attempts: u32,
    pub lease_id: Option<String>,
    pub worker: Option<String>,
    pub lease_expires_ms: Option<u64>,
    pub seq: Option<u64>,
    pub reason: Option<String>,
    pub simulated_time: f64,
    pub events: u64,
    pub d_estimate: Option<f64>,
    pub snapshot: Option<String>,
    pub checkpoint: Option<String>,
    pub updated_ms: Option<u64>,
}

/// Task `task_id`'s whole row, if there is one.
pub async fn stored_task(conn: &mut SqliteConnection, task_id: u64) -> Result<Option<StoredTask>> {
    let row = sqlx::query(
        "SELECT point_id, seed_index, state, attempts, lease_id, worker, lease_expires_ms, seq, reason,
           simulated_time, events, d_estimate, snapshot, checkpoint, updated_ms
         FROM tasks WHERE task_id = ?",
    )
    .bind(task_id as i64)
    .fetch_optional(&mut *conn)
    .await?;
    let Some(r) = row else { return Ok(None) };
    let ms = |v: Option<i64>| v.map(|v| v as u64);
    Ok(Some(StoredTask {
        point_id: r.try_get::<i64, _>(0)? as u32,
        seed_index: r.try_get::<i64, _>(1)? as u32,
        state: r.try_get(2)?,
        attempts: r.try_get::<i64, _>(3)? as u32,
        lease_id: r.try_get(4)?,
        worker: r.try_get(5)?,
        lease_expires_ms: ms(r.try_get(6)?),
        seq: ms(r.try_get(7)?),
        reason: r.try_get(8)?,
        simulated_time: r.try_get(9)?,
        events: r.try_get::<i64, _>(10)? as u64,
        d_estimate: r.try_get(11)?,
        snapshot: r.try_get(12)?,
        checkpoint: r.try_get(13)?,
        updated_ms: ms(r.try_get(14)?),
    }))
}

/// For tests of a full disk: `frozen`, the database may not grow past the pages it
/// has now (a write that needs a new page fails with SQLITE_FULL, as on a full
/// disk); otherwise up to SQLite's limit. For this connection only.
#[cfg(test)]
pub(crate) async fn freeze_size(conn: &mut SqliteConnection, frozen: bool) -> Result<()> {
    let pages: i64 = if frozen {
        sqlx::query_scalar("PRAGMA page_count").fetch_one(&mut *conn).await?
    } else {
        // SQLite lowers it to the largest it allows.
        i64::from(u32::MAX)
    };
    let set: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(format!("PRAGMA max_page_count = {pages}")))
        .fetch_one(&mut *conn)
        .await?;
    if frozen && set != pages {
        bail!("max_page_count is {set}, not the {pages} pages asked for");
    }
    Ok(())
}

/// Persists a task's ended lease (its completion or release), in the caller's
/// transaction, replacing the one before.
pub async fn put_ended(conn: &mut SqliteConnection, task_id: u64, e: &Ended) -> Result<()> {
    sqlx::query(
        "INSERT INTO ended_leases (task_id, lease_id, seq, completed_at, ended_ms) VALUES (?, ?, ?, ?, ?)
         ON CONFLICT (task_id) DO UPDATE SET lease_id = excluded.lease_id, seq = excluded.seq,
           completed_at = excluded.completed_at, ended_ms = excluded.ended_ms",
    )
    .bind(task_id as i64)
    .bind(&e.lease_id)
    .bind(e.seq as i64)
    .bind(e.completed_at)
    .bind(e.at_ms as i64)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// Deletes the ended leases of `task_ids` (forgotten), in the caller's transaction.
pub async fn forget_ended(conn: &mut SqliteConnection, task_ids: &[u64]) -> Result<()> {
    for &id in task_ids {
        sqlx::query("DELETE FROM ended_leases WHERE task_id = ?").bind(id as i64).execute(&mut *conn).await?;
    }
    Ok(())
}

/// Persists a lease; returns the task's latest checkpoint.
pub async fn apply_lease(conn: &mut SqliteConnection, g: &LeaseGrant, now: u64) -> Result<Option<String>> {
    let cp = sqlx::query_scalar::<_, Option<String>>(
        "UPDATE tasks SET state = 'running', lease_id = ?, worker = ?, lease_expires_ms = ?, seq = NULL, updated_ms = ? WHERE task_id = ? RETURNING checkpoint",
    )
    .bind(&g.lease.lease_id)
    .bind(&g.lease.worker)
    .bind(g.lease.expires_ms as i64)
    .bind(now as i64)
    .bind(g.task_id as i64)
    .fetch_one(&mut *conn)
    .await?;
    Ok(cp)
}

/// What an accepted report stores besides the decision.
pub struct ReportData<'a> {
    pub snapshot: &'a str,
    pub checkpoint: &'a str,
    pub events: u64,
    pub d_estimate: Option<f64>,
}

/// Persists an accepted report: snapshot, checkpoint and lease renewal (or
/// completion) in one statement (in the caller's transaction). It sets every
/// column a report owns, so a later report of the same task overwrites it whole.
pub async fn apply_report(
    conn: &mut SqliteConnection,
    r: &ReportAccept,
    data: &ReportData<'_>,
    now: u64,
) -> Result<()> {
    sqlx::query(
        "UPDATE tasks SET snapshot = ?, checkpoint = ?, simulated_time = ?, events = ?, d_estimate = ?, seq = ?, updated_ms = ?,
           state = CASE WHEN ? THEN 'done' ELSE state END,
           lease_id = CASE WHEN ? THEN NULL ELSE lease_id END,
           lease_expires_ms = CASE WHEN ? THEN NULL ELSE ? END
         WHERE task_id = ?",
    )
    .bind(data.snapshot)
    .bind(data.checkpoint)
    .bind(r.simulated_time)
    .bind(data.events as i64)
    .bind(data.d_estimate)
    .bind(r.seq as i64)
    .bind(now as i64)
    .bind(r.done)
    .bind(r.done)
    .bind(r.done)
    .bind(r.expires_ms as i64)
    .bind(r.task_id as i64)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

pub async fn apply_heartbeat(conn: &mut SqliteConnection, task_id: u64, expires_ms: u64) -> Result<()> {
    sqlx::query("UPDATE tasks SET lease_expires_ms = ? WHERE task_id = ?")
        .bind(expires_ms as i64)
        .bind(task_id as i64)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

pub async fn apply_release(
    conn: &mut SqliteConnection,
    r: &ReleaseDecision,
    checkpoint: Option<&str>,
    now: u64,
) -> Result<()> {
    sqlx::query(
        "UPDATE tasks SET state = 'queued', lease_id = NULL, worker = NULL, lease_expires_ms = NULL, seq = NULL, updated_ms = ?,
           checkpoint = CASE WHEN ? THEN ? ELSE checkpoint END
         WHERE task_id = ?",
    )
    .bind(now as i64)
    .bind(r.keep_checkpoint && checkpoint.is_some())
    .bind(checkpoint)
    .bind(r.task_id as i64)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// Puts every failed task back in the queue with no attempts spent (`meander
/// retry`); returns how many. Their checkpoints are kept.
pub async fn requeue_failed(conn: &mut SqliteConnection, now: u64, from_scratch: bool) -> Result<u64> {
    // From scratch, the task's latest accepted snapshot goes with its checkpoint: the
    // merged results count each task's latest snapshot, and it would stand for work
    // that is to be done again.
    let done = sqlx::query(
        "UPDATE tasks SET state = 'queued', reason = NULL, attempts = 0,
           lease_id = NULL, worker = NULL, lease_expires_ms = NULL, seq = NULL, updated_ms = ?1,
           checkpoint = CASE WHEN ?2 THEN NULL ELSE checkpoint END,
           snapshot = CASE WHEN ?2 THEN NULL ELSE snapshot END,
           simulated_time = CASE WHEN ?2 THEN 0 ELSE simulated_time END,
           events = CASE WHEN ?2 THEN 0 ELSE events END,
           d_estimate = CASE WHEN ?2 THEN NULL ELSE d_estimate END
         WHERE state = 'failed'",
    )
    .bind(now as i64)
    .bind(from_scratch)
    .execute(&mut *conn)
    .await?;
    Ok(done.rows_affected())
}

/// Persists re-queues (expired leases, failures), in the caller's transaction.
pub async fn apply_requeues(conn: &mut SqliteConnection, rs: &[Requeue], now: u64) -> Result<()> {
    for r in rs {
        sqlx::query(
            "UPDATE tasks SET state = CASE WHEN ? IS NULL THEN 'queued' ELSE 'failed' END, reason = ?, attempts = ?,
               lease_id = NULL, worker = NULL, lease_expires_ms = NULL, seq = NULL, updated_ms = ?
             WHERE task_id = ?",
        )
        .bind(r.failed.as_deref())
        .bind(r.failed.as_deref())
        .bind(r.attempts as i64)
        .bind(now as i64)
        .bind(r.task_id as i64)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

/// `points` is the number of grid points: a task naming any other point is refused
/// (a database edited or damaged by hand: the sqlite3 shell, unlike meander, does not
/// enforce foreign keys).
pub async fn task_rows(conn: &mut SqliteConnection, points: usize, with_snapshots: bool) -> Result<Vec<TaskRow>> {
    let sql: &'static str = if with_snapshots {
        "SELECT task_id, point_id, state, simulated_time, d_estimate, snapshot FROM tasks ORDER BY task_id"
    } else {
        "SELECT task_id, point_id, state, simulated_time, d_estimate, NULL FROM tasks ORDER BY task_id"
    };
    let rows = sqlx::query(sql).fetch_all(&mut *conn).await?;
    rows.iter().map(|r| task_row(r, points)).collect()
}

/// A row of `task_id, point_id, state, simulated_time, d_estimate, snapshot`, its
/// point checked against the campaign's `points`.
fn task_row(r: &sqlx::sqlite::SqliteRow, points: usize) -> Result<TaskRow> {
    let task_id = r.try_get::<i64, _>(0)? as u64;
    Ok(TaskRow {
        task_id,
        point_id: checked_point(task_id, r.try_get(1)?, points)?,
        state: r.try_get(2)?,
        simulated_time: r.try_get(3)?,
        d_estimate: r.try_get(4)?,
        snapshot: r.try_get(5)?,
    })
}

/// The grid point `point` of task `task_id`, or why the database is inconsistent.
fn checked_point(task_id: u64, point: i64, points: usize) -> Result<usize> {
    usize::try_from(point).ok().filter(|&p| p < points).with_context(|| {
        format!(
            "campaign.db is inconsistent: task {task_id} belongs to grid point {point}, but the campaign has \
             {points} points (0 to {}); the database was edited or damaged: restore the campaign folder from a copy",
            points.saturating_sub(1)
        )
    })
}

/// A read-only connection in one read transaction, and the merged results' reader
/// over it: every point of the same moment, however long the reading takes
/// ([`end_results_read`] ends it).
pub async fn begin_results_read(db_path: &Path) -> Result<(SqliteConnection, PointReader)> {
    let mut conn = open_ro(db_path).await?;
    sqlx::query("BEGIN").execute(&mut conn).await?;
    let points = PointReader::new(&mut conn).await?;
    Ok((conn, points))
}

/// Ends [`begin_results_read`]'s transaction and closes its connection.
pub async fn end_results_read(mut conn: SqliteConnection) {
    let _ = sqlx::query("ROLLBACK").execute(&mut conn).await;
    let _ = conn.close().await;
}

/// A read of the merged results one grid point at a time, in the documents' point
/// order: it holds the grid and each point's task ids (a few bytes a task), and
/// reads one point's snapshots at a time, so that memory stays that of one point
/// however large the campaign. Use it inside one read transaction (`BEGIN` on the
/// connection) so that every point describes the same moment.
pub struct PointReader {
    pub campaign: String,
    points: Vec<GridPoint>,
    order: std::vec::IntoIter<usize>,
    /// Per point: its tasks that have a snapshot, in task-id order.
    with_snapshot: Vec<Vec<i64>>,
    done: Vec<u64>,
}

/// How many task ids one query of a point's snapshots binds (SQLite's limit on bound
/// parameters is 32766; a point's seeds may be more).
const IDS_PER_QUERY: usize = 500;

impl PointReader {
    /// Reads the grid and which task of which point has a snapshot (no snapshot yet).
    pub async fn new(conn: &mut SqliteConnection) -> Result<PointReader> {
        let points = load_points(conn).await?;
        let campaign = campaign_name(conn).await?;
        let mut with_snapshot = vec![Vec::new(); points.len()];
        let mut done = vec![0u64; points.len()];
        let sql = "SELECT task_id, point_id, state = 'done', snapshot IS NOT NULL FROM tasks ORDER BY task_id";
        let rows: Vec<(i64, i64, bool, bool)> = sqlx::query_as(sql).fetch_all(&mut *conn).await?;
        for (task_id, point, is_done, has_snapshot) in rows {
            let p = checked_point(task_id as u64, point, points.len())?;
            done[p] += is_done as u64;
            if has_snapshot {
                with_snapshot[p].push(task_id);
            }
        }
        let order = merge::point_order(&points).into_iter();
        Ok(PointReader { campaign, points, order, with_snapshot, done })
    }

    /// The grid points, in the database's order (`point_id`).
    pub fn points(&self) -> &[GridPoint] {
        &self.points
    }

    /// The next point (in the documents' order): its index in [`Self::points`] and
    /// its tasks' rows with their snapshots parsed, in task-id order.
    pub async fn next_tasks(
        &mut self,
        conn: &mut SqliteConnection,
    ) -> Result<Option<(usize, Vec<(TaskRow, schemas::TaskSnapshot)>)>> {
        let Some(i) = self.order.next() else { return Ok(None) };
        let mut rows = Vec::new();
        for ids in std::mem::take(&mut self.with_snapshot[i]).chunks(IDS_PER_QUERY) {
            let mut qb: QueryBuilder<Sqlite> = QueryBuilder::new(
                "SELECT task_id, point_id, state, simulated_time, d_estimate, snapshot FROM tasks WHERE task_id IN (",
            );
            let mut list = qb.separated(", ");
            for id in ids {
                list.push_bind(*id);
            }
            qb.push(") ORDER BY task_id");
            for r in qb.build().fetch_all(&mut *conn).await? {
                rows.push(task_row(&r, self.points.len())?);
            }
        }
        Ok(Some((i, merge::snapshots(rows)?)))
    }

    /// The next point of the merged results ([`merge::result_point`]).
    pub async fn next_point(&mut self, conn: &mut SqliteConnection) -> Result<Option<ResultPoint>> {
        let Some((i, tasks)) = self.next_tasks(conn).await? else { return Ok(None) };
        let snaps: Vec<schemas::TaskSnapshot> = tasks.into_iter().map(|(_, s)| s).collect();
        Ok(Some(merge::result_point(self.points[i], self.done[i], &snaps)?))
    }
}

pub(crate) const TASK_COUNTS_SQL: &str = "SELECT state, COUNT(*) FROM tasks GROUP BY state";

/// The campaign's tasks by state, in one `GROUP BY` (what `meander slurm autoscale`
/// needs at each look, without the per-task pass of [`status_doc`]); it reads the
/// `tasks_by_state` index alone.
pub async fn task_counts(conn: &mut SqliteConnection) -> Result<TaskCounts> {
    let rows: Vec<(String, i64)> = sqlx::query_as(TASK_COUNTS_SQL).fetch_all(&mut *conn).await?;
    let mut counts = TaskCounts::default();
    for (state, n) in rows {
        counts.add(&state, n.max(0) as u64);
    }
    Ok(counts)
}

async fn campaign_name(conn: &mut SqliteConnection) -> Result<String> {
    Ok(get_meta(conn, "name").await?.unwrap_or_default())
}

/// The progress document, its reads in one read transaction so that the totals and
/// the points describe the same moment while a coordinator writes beside it.
pub async fn status_doc(conn: &mut SqliteConnection) -> Result<StatusDoc> {
    let mut tx = conn.begin().await?;
    let points = load_points(&mut tx).await?;
    let rows = task_rows(&mut tx, points.len(), false).await?;
    let events: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(events), 0) FROM tasks").fetch_one(&mut *tx).await?;
    let doc = merge::status_doc(campaign_name(&mut tx).await?, &points, &rows, events.max(0) as u64);
    tx.rollback().await?;
    Ok(doc)
}

/// The merged results as one document ([`PointReader`], collected): for tests and
/// small campaigns; the commands and the API stream them point by point.
pub async fn results_doc(conn: &mut SqliteConnection) -> Result<ResultsDoc> {
    let mut tx = conn.begin().await?;
    let mut reader = PointReader::new(&mut tx).await?;
    let mut points = Vec::new();
    while let Some(p) = reader.next_point(&mut tx).await? {
        points.push(p);
    }
    tx.rollback().await?;
    Ok(ResultsDoc { schema: ResultsDoc::SCHEMA.to_string(), campaign: reader.campaign, points, provenance: None })
}

/// What `meander report --dir` reads from a campaign database.
pub struct CampaignData {
    /// The merged results, as `meander results --format json` prints them.
    pub results: ResultsDoc,
    /// Each task's TA curve, in task-id order.
    pub curves: Vec<TaskCurve>,
    pub never_collided: Vec<PointExtra>,
    /// The progress per grid point (its tasks in all states), from the same read.
    pub status: StatusDoc,
}

/// The merged results, per-task curves and progress, in one read transaction, each
/// task's snapshot read and parsed once, one grid point at a time.
pub async fn campaign_data(conn: &mut SqliteConnection) -> Result<CampaignData> {
    let mut tx = conn.begin().await?;
    let mut reader = PointReader::new(&mut tx).await?;
    let name = reader.campaign.clone();
    let rows = task_rows(&mut tx, reader.points().len(), false).await?;
    let events: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(events), 0) FROM tasks").fetch_one(&mut *tx).await?;
    let status = merge::status_doc(name.clone(), reader.points(), &rows, events.max(0) as u64);
    let (mut points, mut curves, mut never_collided) = (Vec::new(), Vec::new(), Vec::new());
    while let Some((i, tasks)) = reader.next_tasks(&mut tx).await? {
        let p = reader.points[i];
        let (mut c, never) = merge::point_curves(p, &tasks);
        curves.append(&mut c);
        never_collided.extend(merge::point_extra(p, never));
        let snaps: Vec<schemas::TaskSnapshot> = tasks.into_iter().map(|(_, s)| s).collect();
        points.push(merge::result_point(p, reader.done[i], &snaps)?);
    }
    curves.sort_by_key(|c| c.task_id);
    tx.rollback().await?;
    let results = ResultsDoc { schema: ResultsDoc::SCHEMA.to_string(), campaign: name, points, provenance: None };
    Ok(CampaignData { results, curves, never_collided, status })
}

/// Records a submitted SLURM job (a job submitted again replaces its record).
pub async fn record_job(conn: &mut SqliteConnection, j: &SlurmJobRecord, submitted_ms: u64) -> Result<()> {
    sqlx::query(
        "INSERT OR REPLACE INTO slurm_jobs (job_id, kind, array_size, submitted_by, submitted_ms, time_limit, cluster, script)
         VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
    )
    .bind(j.job_id as i64)
    .bind(&j.kind)
    .bind(j.array_size as i64)
    .bind(&j.submitted_by)
    .bind(submitted_ms as i64)
    .bind(&j.time_limit)
    .bind(j.cluster.as_deref())
    .bind(&j.script)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// The campaign's recorded jobs, oldest first; none if the table does not exist yet (a
/// database not opened for writing since migration 0100).
pub async fn recorded_jobs(conn: &mut SqliteConnection) -> Result<Vec<RecordedJob>> {
    let has_table: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name = 'slurm_jobs'")
            .fetch_one(&mut *conn)
            .await?;
    if has_table == 0 {
        return Ok(Vec::new());
    }
    let rows = sqlx::query_as::<_, (i64, String, i64)>(
        "SELECT job_id, kind, array_size FROM slurm_jobs ORDER BY submitted_ms, job_id",
    )
    .fetch_all(&mut *conn)
    .await?;
    Ok(rows.into_iter().map(|(id, kind, n)| RecordedJob { job_id: id as u64, kind, array_size: n as u64 }).collect())
}

#[cfg(test)]
mod tests {
    /// The SHA-384 checksums, as sqlx records them in `_sqlx_migrations`, of the
    /// migrations released so far.
    const RELEASED: &[(i64, &str)] = &[
        (1, "c8961390002628b0a73b854be1b576e127be140ca77c10e8c4f64109a06068f92ada1b63a6ad3d243de82dd4b0487f54"),
        (2, "227994d9b2b3fb9a2b87ad2ef70281160a86412cf0d964da454c4ee65541634503008f507024132f0cc933e1754d69fc"),
        (3, "2375a5d94df973d2278a584e8143b2c17d78e60b6b100d980f5e04fbc0151ccd565a17cb564a8837081b445267b33b73"),
        (100, "e1509e6db492eaacd22962577a40292eeb9de545c02b6efc39ba62dc0fce83783dc37f5b42ba28ab4aaddeffdf6ba16f"),
    ];

    #[test]
    fn released_migrations_are_never_edited() {
        // A campaign migrated by a released migration keeps its checksum, and sqlx
        // refuses to open it ("previously applied but has been modified") once the
        // file's text differs by a byte, a comment's included.
        let migrator = super::migrator();
        for &(version, released) in RELEASED {
            let migration = migrator.iter().find(|m| m.version == version);
            let checksum: Option<String> = migration.map(|m| m.checksum.iter().map(|b| format!("{b:02x}")).collect());
            assert_eq!(
                checksum.as_deref(),
                Some(released),
                "migration {version} is gone or its text changed, so every campaign it has migrated would be \
                 refused: restore coordinator/migrations/ from git and put the change in a new migration"
            );
        }
        assert_eq!(migrator.iter().count(), RELEASED.len(), "a new migration: add its checksum to RELEASED");
    }

    /// A campaign made before `ended_leases` (migrations 1, 2 and 100 applied, one
    /// task done and one running) opens with it added and nothing else changed.
    #[tokio::test]
    async fn a_campaign_made_before_the_ended_leases_table_migrates_cleanly() {
        use sqlx::ConnectOptions;
        let dir = std::env::temp_dir().join(format!("meander-db-migrate-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(super::DB_FILE);
        let spec = schemas::CampaignSpec::from_toml(
            "name = 'm'\nrule = 'wall-follow'\ntime = 10\n[grid]\ndensity = [0.1, 0.2]\nradius = [1.0]\nseeds = 2\n",
        )
        .unwrap();
        {
            let old = sqlx::migrate::Migrator::with_migrations(
                super::migrator().iter().filter(|m| m.version != 3).cloned().collect(),
            );
            let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
                .filename(&path)
                .create_if_missing(true)
                .journal_mode(sqlx::sqlite::SqliteJournalMode::Wal)
                .connect()
                .await
                .unwrap();
            old.run_direct(None, &mut conn, false).await.unwrap();
            super::create_campaign(&mut conn, &spec).await.unwrap();
            // A campaign as a coordinator at the previous migration leaves it: one task done, one running.
            sqlx::query(
                "UPDATE tasks SET state = 'done', seq = 3, simulated_time = 20, lease_id = NULL WHERE task_id = 0",
            )
            .execute(&mut conn)
            .await
            .unwrap();
            sqlx::query(
                "UPDATE tasks SET state = 'running', lease_id = 'r', seq = 1, lease_expires_ms = 5 WHERE task_id = 1",
            )
            .execute(&mut conn)
            .await
            .unwrap();
            sqlx::Connection::close(conn).await.unwrap();
        }
        let mut conn = super::open_rw(&path, false, false).await.unwrap();
        let versions: Vec<i64> = sqlx::query_scalar("SELECT version FROM _sqlx_migrations ORDER BY version")
            .fetch_all(&mut conn)
            .await
            .unwrap();
        assert_eq!(versions, vec![1, 2, 3, 100]);
        let rows: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM ended_leases").fetch_one(&mut conn).await.unwrap();
        assert_eq!(rows, 0);
        let core = super::load_core(&mut conn, 3, 1000).await.unwrap();
        assert_eq!(core.counts(), crate::lease_core::TaskCounts { queued: 2, running: 1, done: 1, failed: 0 });
        assert_eq!(core.ended(0), None, "nothing recorded the old completion's lease");
        assert!(matches!(&core.task(1).unwrap().state, super::TaskState::Running(l) if l.lease_id == "r"));
        // Opened again: nothing left to apply.
        sqlx::Connection::close(conn).await.unwrap();
        super::open_rw(&path, false, false).await.unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }
}
