//! How the commands other than `meander serve` reach a campaign's state: through the
//! coordinator's HTTP API while one serves the folder, else by opening campaign.db
//! directly (nothing else has it open then).
//!
//! This keeps DESIGN.md's rule that only the coordinator opens the SQLite file while
//! it runs: it may be a SLURM job on another node with the folder on NFS or Lustre,
//! where SQLite's locks (and the shared memory of its WAL) do not reach across hosts,
//! so a `meander slurm submit` or `meander status` on the login node must not open
//! the file beside it.

use crate::client::{CoordinatorClient, HttpError, LOCK_HOLDER_WAIT};
use crate::folder;
use crate::queue::{self, CampaignData};
use anyhow::{Result, bail};
use schemas::{RecordedJob, ResultPoint, ResultsDoc, ResultsHead, SlurmJobRecord, StatusDoc, TaskCounts};
use sqlx::Connection;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Where a command reads and records a campaign's state.
pub enum CampaignAccess {
    /// A coordinator serves the folder: everything goes through its API.
    Coordinator(CoordinatorClient),
    /// None does: campaign.db is opened directly, with the folder's lock held shared
    /// while this value lives, so that no coordinator starts on the database beside it.
    Database { path: PathBuf, _lock: Option<folder::FolderLock> },
}

impl CampaignAccess {
    /// Through the coordinator if one serves `dir`, else its database, which no
    /// coordinator can then open until this value is dropped: so drop it as soon as
    /// the campaign's state is read or recorded (before calling SLURM or printing).
    pub fn for_folder(dir: &Path) -> Result<CampaignAccess> {
        queue::require_campaign(dir)?;
        let started = std::time::Instant::now();
        let limit = folder::READERS_WAIT + LOCK_HOLDER_WAIT;
        let mut told = false;
        loop {
            if let Some(c) = CoordinatorClient::serving(dir)? {
                return Ok(CampaignAccess::Coordinator(c));
            }
            if let Some(lock) = folder::lock_shared(dir)? {
                return Ok(CampaignAccess::Database { path: dir.join(queue::DB_FILE), _lock: Some(lock) });
            }
            // A coordinator (or an `init --extend`, a `retry`) waits for the readers
            // to finish, which takes it at most `READERS_WAIT`, or took the lock since
            // the look: look again until it answers.
            if started.elapsed() >= limit {
                bail!(
                    "a coordinator, an `init --extend` or a `retry` has waited to start on {} for {} s (it holds \
                     {}, waiting for other commands reading campaign.db), and no coordinator answers; campaign.db \
                     is not opened beside it. `fuser {}` lists it on this host (stopped, by Ctrl-Z or a suspended \
                     job?); try again once it has started or gone",
                    dir.display(),
                    limit.as_secs(),
                    dir.join(folder::GATE_FILE).display(),
                    dir.join(folder::GATE_FILE).display()
                );
            }
            if !told && folder::gate_is_closed(dir) {
                tracing::info!(
                    "a coordinator is about to start on {} once other commands reading campaign.db are done: \
                     waiting for it (at most {} s)",
                    dir.display(),
                    limit.as_secs()
                );
                told = true;
            }
            std::thread::sleep(Duration::from_millis(250));
        }
    }

    /// campaign.db at `path`, opened directly without the folder's lock (for tests).
    #[cfg(test)]
    pub fn unlocked_database(path: PathBuf) -> CampaignAccess {
        CampaignAccess::Database { path, _lock: None }
    }

    pub fn status_doc(&self) -> Result<StatusDoc> {
        match self {
            CampaignAccess::Coordinator(c) => c.get_json("/v1/status"),
            CampaignAccess::Database { path, .. } => read_database(path, async |c| queue::status_doc(c).await),
        }
    }

    /// The tasks by state alone: `GET /v1/task-counts`, or one `GROUP BY` on the
    /// database. A coordinator older than that route (404) is asked for its status
    /// document instead.
    pub fn task_counts(&self) -> Result<TaskCounts> {
        match self {
            CampaignAccess::Coordinator(c) => match c.get_json("/v1/task-counts") {
                Err(e) if e.downcast_ref::<HttpError>().is_some_and(|h| h.status == 404) => {
                    Ok(c.get_json::<StatusDoc>("/v1/status")?.tasks)
                }
                counts => counts,
            },
            CampaignAccess::Database { path, .. } => read_database(path, async |c| queue::task_counts(c).await),
        }
    }

    /// The merged results point by point, in the document's order, each to
    /// `on_point` as it is read (through the coordinator as its answer arrives,
    /// or from the database one grid point's snapshots at a time), then the
    /// document's head: memory stays that of one point however large the campaign.
    /// From the database the head has no provenance (the printing command adds it).
    pub fn results_stream(
        &self,
        mut on_point: impl FnMut(&ResultsHead, ResultPoint) -> Result<()>,
    ) -> Result<ResultsHead> {
        match self {
            CampaignAccess::Coordinator(c) => c.results_stream(on_point),
            CampaignAccess::Database { path, .. } => read_database(path, async |conn| {
                let mut tx = conn.begin().await?;
                let mut points = queue::PointReader::new(&mut tx).await?;
                let head = ResultsHead {
                    schema: ResultsDoc::SCHEMA.to_string(),
                    campaign: points.campaign.clone(),
                    provenance: None,
                };
                while let Some(p) = points.next_point(&mut tx).await? {
                    on_point(&head, p)?;
                }
                tx.rollback().await?;
                Ok(head)
            }),
        }
    }

    /// The merged results as one document ([`Self::results_stream`], collected).
    pub fn results_doc(&self) -> Result<ResultsDoc> {
        let mut points = Vec::new();
        let head = self.results_stream(|_, p| {
            points.push(p);
            Ok(())
        })?;
        Ok(ResultsDoc { schema: head.schema, campaign: head.campaign, points, provenance: head.provenance })
    }

    /// The campaign's recorded SLURM jobs, oldest first.
    pub fn recorded_jobs(&self) -> Result<Vec<RecordedJob>> {
        match self {
            CampaignAccess::Coordinator(c) => c.get_json("/v1/slurm-jobs"),
            CampaignAccess::Database { path, .. } => read_database(path, async |c| queue::recorded_jobs(c).await),
        }
    }

    /// Records a submitted SLURM job.
    pub fn record_job(&self, job: &SlurmJobRecord) -> Result<()> {
        match self {
            CampaignAccess::Coordinator(c) => c.post_json::<_, schemas::OkResponse>("/v1/slurm-jobs", job).map(|_| ()),
            CampaignAccess::Database { path, .. } => runtime()?.block_on(async {
                let mut conn = queue::open_rw(path, false, true).await?;
                queue::record_job(&mut conn, job, queue::now_ms()).await?;
                conn.close().await?;
                anyhow::Ok(())
            }),
        }
    }
}

/// The merged results, per-task curves and progress of a campaign folder, read from
/// its database: beside a running coordinator if there is one (on its host), else
/// holding the folder's lock shared so that none starts on the database meanwhile.
pub fn campaign_data(dir: &Path) -> Result<CampaignData> {
    queue::require_campaign(dir)?;
    let _no_coordinator_meanwhile = folder::lock_shared(dir)?;
    read_database(&dir.join(queue::DB_FILE), async |conn| queue::campaign_data(conn).await)
}

/// Runs `f` on a read-only connection to the database at `path`.
pub fn read_database<T>(path: &Path, f: impl AsyncFnOnce(&mut sqlx::SqliteConnection) -> Result<T>) -> Result<T> {
    runtime()?.block_on(async {
        let mut conn = queue::open_ro(path).await?;
        let out = f(&mut conn).await?;
        conn.close().await?;
        Ok(out)
    })
}

/// A runtime for the CLI's database work (sqlx is async).
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_current_thread().enable_all().build()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader, Write};

    /// A coordinator from before `GET /v1/task-counts`: 404 for every route but
    /// `/v1/status`, which answers `status`. Serves `n` requests, one per connection,
    /// and returns the paths asked for.
    fn old_coordinator(status: String, n: usize) -> (String, std::thread::JoinHandle<Vec<String>>) {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let addr = listener.local_addr().expect("address");
        let serve = std::thread::spawn(move || {
            let mut paths = Vec::new();
            for _ in 0..n {
                let (mut stream, _) = listener.accept().expect("accept");
                let mut reader = BufReader::new(stream.try_clone().expect("clone"));
                let mut line = String::new();
                reader.read_line(&mut line).expect("request line");
                loop {
                    let mut header = String::new();
                    if reader.read_line(&mut header).expect("header") == 0 || header == "\r\n" {
                        break;
                    }
                }
                let path = line.split_whitespace().nth(1).unwrap_or("").to_owned();
                let (code, body) = if path == "/v1/status" {
                    ("200 OK", status.clone())
                } else {
                    ("404 Not Found", r#"{"error":"no such route (see schemas::wire for the API)"}"#.to_owned())
                };
                write!(
                    stream,
                    "HTTP/1.1 {code}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                    body.len()
                )
                .expect("answer");
                paths.push(path);
            }
            paths
        });
        (format!("http://{addr}"), serve)
    }

    #[test]
    fn a_command_waits_behind_a_coordinator_that_waits_for_readers_and_reads_once_it_is_gone() {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, Ordering};
        let dir = folder::tests::scratch("access-gate");
        // A file by the database\'s name: these tests are about the lock, not its content.
        std::fs::write(dir.join(queue::DB_FILE), b"").unwrap();
        let first_reader = CampaignAccess::for_folder(&dir).expect("no coordinator: the database");
        let (first_done, coordinator_done) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
        let coordinator = {
            let (dir, first_done, coordinator_done) = (dir.clone(), first_done.clone(), coordinator_done.clone());
            std::thread::spawn(move || {
                let lock = folder::lock(&dir).map_err(|e| e.to_string());
                let after_the_reader = first_done.load(Ordering::SeqCst);
                std::thread::sleep(Duration::from_millis(800));
                coordinator_done.store(true, Ordering::SeqCst);
                drop(lock);
                after_the_reader
            })
        };
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while !folder::gate_is_closed(&dir) {
            assert!(std::time::Instant::now() < deadline, "the waiting coordinator never closed the gate");
            std::thread::sleep(Duration::from_millis(20));
        }
        let second_reader = {
            let (dir, coordinator_done) = (dir.clone(), coordinator_done.clone());
            std::thread::spawn(move || {
                let access = CampaignAccess::for_folder(&dir).map(|a| matches!(a, CampaignAccess::Database { .. }));
                (access.map_err(|e| e.to_string()), coordinator_done.load(Ordering::SeqCst))
            })
        };
        std::thread::sleep(Duration::from_millis(500));
        first_done.store(true, Ordering::SeqCst);
        drop(first_reader);
        assert!(coordinator.join().expect("coordinator thread"), "the coordinator got in beside the first reader");
        let (database, after_the_coordinator) = second_reader.join().expect("second reader thread");
        assert_eq!(database, Ok(true), "the second command did not read the database");
        assert!(after_the_coordinator, "the second command read the database beside the coordinator");
    }

    #[test]
    fn a_command_that_reads_the_database_holds_a_starting_coordinator_off_until_it_is_done() {
        use std::sync::atomic::{AtomicBool, Ordering};
        let dir = folder::tests::scratch("access-reader");
        // A file by the database\'s name: these tests are about the lock, not its content.
        std::fs::write(dir.join(queue::DB_FILE), b"").unwrap();
        let access = CampaignAccess::for_folder(&dir).expect("no coordinator: the database");
        assert!(matches!(access, CampaignAccess::Database { _lock: Some(_), .. }), "the database without the lock");
        let done_reading = std::sync::Arc::new(AtomicBool::new(false));
        let coordinator = {
            let (dir, done_reading) = (dir.clone(), done_reading.clone());
            std::thread::spawn(move || {
                let lock = folder::lock(&dir).map_err(|e| e.to_string());
                (done_reading.load(Ordering::SeqCst), lock)
            })
        };
        std::thread::sleep(Duration::from_millis(1000));
        done_reading.store(true, Ordering::SeqCst);
        drop(access);
        let (after_reading, lock) = coordinator.join().expect("coordinator thread");
        let lock = lock.expect("the coordinator was refused beside a reader instead of waiting");
        assert!(after_reading, "the coordinator started beside the reader");
        // And with the coordinator's lock held, the next command does not take the
        // database: it waits for the coordinator to answer (tested in tests/farm.rs).
        assert!(folder::lock_shared(&dir).expect("lock file").is_none());
        drop(lock);
    }

    #[test]
    fn an_older_coordinator_without_the_counts_route_is_asked_for_its_status() {
        let tasks = TaskCounts { queued: 3, running: 2, done: 7, failed: 1 };
        let doc = StatusDoc {
            schema: StatusDoc::SCHEMA.into(),
            campaign: "old".into(),
            tasks,
            events: 0,
            points: Vec::new(),
            slurm_jobs: None,
            provenance: None,
        };
        let (url, serve) = old_coordinator(serde_json::to_string(&doc).expect("json"), 2);
        let access = CampaignAccess::Coordinator(CoordinatorClient::new(&url, "t"));
        assert_eq!(access.task_counts().expect("counts"), tasks);
        assert_eq!(serve.join().expect("server"), ["/v1/task-counts", "/v1/status"]);
        // Any other route it lacks is an error that names the route and the status.
        let (url, serve) = old_coordinator(String::new(), 1);
        let e = CoordinatorClient::new(&url, "t").get_json::<TaskCounts>("/v1/results").expect_err("404");
        assert_eq!(e.downcast_ref::<HttpError>().map(|h| h.status), Some(404));
        assert_eq!(
            e.to_string(),
            format!("GET {url}/v1/results: HTTP 404: no such route (see schemas::wire for the API)")
        );
        serve.join().expect("server");
    }
}

#[cfg(test)]
mod database_tests {
    use super::*;
    use crate::queue;
    use sqlx::SqliteConnection;
    use std::path::Path;

    /// A fresh campaign `name` (3 seeds per point of `grid`, the `[grid]` table's
    /// density and radius lines) in a temporary folder: the runtime, the folder and
    /// its database's path.
    fn new_campaign(name: &str, grid: &str) -> (tokio::runtime::Runtime, PathBuf, PathBuf) {
        let dir = std::env::temp_dir().join(format!("meander-status-unit-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let spec = schemas::CampaignSpec::from_toml(&format!(
            "name = \"{name}\"\nrule = \"wall-follow\"\ntime = 10.0\nbox = \"infinite\"\n[grid]\n{grid}\nseeds = 3\n[run]\ntracers_per_task = 1\n"
        ))
        .expect("spec");
        let rt = runtime().expect("rt");
        rt.block_on(crate::campaign::init(&spec, &dir, false)).expect("init");
        let path = dir.join(queue::DB_FILE);
        (rt, dir, path)
    }

    /// Runs `statements` on a writer's connection to `path` (opened, so migrated).
    fn write_sql(rt: &tokio::runtime::Runtime, path: &Path, statements: &[&'static str]) {
        rt.block_on(async {
            let mut c = queue::open_rw(path, false, true).await?;
            for &sql in statements {
                sqlx::query(sql).execute(&mut c).await?;
            }
            c.close().await?;
            anyhow::Ok(())
        })
        .expect("sql");
    }

    /// What a campaign made before migration 0002 looks like.
    const MAKE_OLDER: [&str; 2] = ["DROP INDEX tasks_by_state", "DELETE FROM _sqlx_migrations WHERE version = 2"];

    /// On a real campaign database with tasks in every state, the counts read alone
    /// (as `meander slurm autoscale` reads them without a coordinator) are the status
    /// document's totals, which are the sums of its points.
    #[test]
    fn task_counts_are_the_status_documents_totals() {
        let (rt, dir, path) = new_campaign("counts", "density = [0.1, 0.2, 0.3]\nradius = [1.0, \"inf\"]");
        // 18 tasks: 4 running, 5 done, 2 failed, 7 queued, spread over the points.
        rt.block_on(async {
            let mut c = queue::open_rw(&path, false, true).await?;
            let states: [(&str, &[i64]); 3] =
                [("running", &[1, 4, 9, 16]), ("done", &[0, 2, 7, 11, 12]), ("failed", &[5, 17])];
            for (state, ids) in states {
                for &id in ids {
                    sqlx::query("UPDATE tasks SET state = ? WHERE task_id = ?")
                        .bind(state)
                        .bind(id)
                        .execute(&mut c)
                        .await?;
                }
            }
            c.close().await?;
            anyhow::Ok(())
        })
        .expect("mixed states");
        let access = CampaignAccess::unlocked_database(path.clone());
        let counts = access.task_counts().expect("task counts");
        assert_eq!(counts, TaskCounts { queued: 7, running: 4, done: 5, failed: 2 });
        let doc = access.status_doc().expect("status");
        assert_eq!(doc.tasks, counts);
        let sum = doc.points.iter().fold(TaskCounts::default(), |t, p| TaskCounts {
            queued: t.queued + p.queued,
            running: t.running + p.running,
            done: t.done + p.done,
            failed: t.failed + p.failed,
        });
        assert_eq!(sum, counts);
        // A task naming a grid point that does not exist (an edit in the sqlite3
        // shell, which does not enforce foreign keys): every reader refuses with
        // the reason, none panics.
        write_sql(&rt, &path, &["PRAGMA foreign_keys = OFF", "UPDATE tasks SET point_id = 99 WHERE task_id = 13"]);
        let why = |e: anyhow::Error| format!("{e:#}");
        for message in [
            access.status_doc().map(|_| ()).map_err(why),
            access.results_doc().map(|_| ()).map_err(why),
            read_database(&path, async |c| queue::campaign_data(c).await).map(|_| ()).map_err(why),
        ] {
            let message = message.expect_err("a damaged database is refused");
            assert!(message.contains("task 13 belongs to grid point 99, but the campaign has 6 points"), "{message}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Counting tasks reads the state index alone, not the task rows (whose MSD
    /// snapshots make them large), also in a campaign made before the index existed:
    /// a writer's next open adds it.
    #[test]
    fn task_counts_read_the_state_index_also_in_an_older_campaign() {
        let (rt, dir, path) = new_campaign("index", "density = [0.1]\nradius = [1.0]");
        async fn plan(c: &mut SqliteConnection) -> Result<String> {
            let rows: Vec<(i64, i64, i64, String)> =
                sqlx::query_as(sqlx::AssertSqlSafe(format!("EXPLAIN QUERY PLAN {}", queue::TASK_COUNTS_SQL)))
                    .fetch_all(c)
                    .await?;
            Ok(rows.into_iter().map(|r| r.3).collect::<Vec<_>>().join("; "))
        }
        // A reader does not migrate, so it shows the plan of the database as it is.
        let read_plan = || read_database(&path, async |c| plan(c).await).expect("plan");
        let new_plan = read_plan();
        write_sql(&rt, &path, &MAKE_OLDER);
        let old_plan = read_plan();
        write_sql(&rt, &path, &[]);
        let migrated_plan = read_plan();
        let counts = CampaignAccess::unlocked_database(path.clone()).task_counts().expect("counts");
        assert!(new_plan.contains("COVERING INDEX tasks_by_state"), "{new_plan}");
        assert!(!old_plan.contains("tasks_by_state"), "{old_plan}");
        assert!(migrated_plan.contains("COVERING INDEX tasks_by_state"), "{migrated_plan}");
        assert_eq!(counts, TaskCounts { queued: 3, ..TaskCounts::default() });
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Two writers opening a campaign that lacks a migration at the same moment (a
    /// `serve` starting while `meander slurm coordinator` records its job) both
    /// succeed: sqlx takes no lock on SQLite, so the later one meets the migration
    /// half done or done by the other, and must look again rather than fail.
    #[test]
    fn two_writers_migrating_an_older_campaign_at_once_both_open_it() {
        let seeds = "density = [0.1, 0.2, 0.3, 0.4]\nradius = [1.0, 2.0, 3.0, 4.0, 5.0]";
        let (rt, dir, path) = new_campaign("race", seeds);
        // Many tasks, so that building the index takes long enough to overlap.
        write_sql(
            &rt,
            &path,
            &["WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n WHERE i < 4000) \
                 INSERT INTO tasks (point_id, seed_index, snapshot) \
                 SELECT point_id, seed_index + 3 * i, printf('%.*c', 600, 'x') FROM tasks, n"],
        );
        write_sql(&rt, &path, &MAKE_OLDER);
        for round in 0..3 {
            let opened: Vec<std::result::Result<(), String>> = std::thread::scope(|scope| {
                let handles: Vec<_> = (0..2)
                    .map(|_| {
                        scope.spawn(|| {
                            let rt = runtime().map_err(|e| e.to_string())?;
                            rt.block_on(async {
                                let c = queue::open_rw(&path, false, true).await?;
                                c.close().await?;
                                anyhow::Ok(())
                            })
                            .map_err(|e| format!("{e:#}"))
                        })
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err("panicked".into()))).collect()
            });
            for r in &opened {
                assert!(r.is_ok(), "round {round}: {r:?}");
            }
            write_sql(&rt, &path, &MAKE_OLDER);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
