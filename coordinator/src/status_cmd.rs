//! `meander status` and `meander results`: the campaign's progress and merged
//! results, from its coordinator's API while one serves it, else read-only from the
//! database ([`crate::access`]); and the queries behind both.

use crate::access::CampaignAccess;
use crate::db;
use crate::output::outln;
use anyhow::{Context, Result, bail};
use schemas::{GridPoint, TaskSnapshot};
use serde::{Deserialize, Serialize};
use sim_core::observables::{ensemble_rows, standard_error};
use sim_core::{MsdAccumulator, MsdRow, Radius};
use sqlx::{Connection, SqliteConnection};
use std::cmp::Ordering;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    /// The campaign folder.
    #[arg(long)]
    pub dir: PathBuf,
    /// Print the `meander.status/1` JSON document instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResultsFormat {
    /// Merged EA and TA MSD per grid point, one row per lag.
    Csv,
    /// The `meander.results/1` document.
    Json,
    /// Each task's TA MSD and each point's never-collided fraction, as the
    /// `meander.task-curves/1` document `meander report --tasks` reads.
    TaskCurves,
}

#[derive(clap::Args, Debug)]
pub struct ResultsArgs {
    /// The campaign folder.
    #[arg(long)]
    pub dir: PathBuf,
    #[arg(long, value_enum, default_value = "csv")]
    pub format: ResultsFormat,
}

pub use crate::lease_core::TaskCounts;

impl TaskCounts {
    /// Counts `n` tasks in `state` (a state the database does not know is counted
    /// as failed, as the lease core loads it).
    fn add(&mut self, state: &str, n: u64) {
        match state {
            "queued" => self.queued += n,
            "running" => self.running += n,
            "done" => self.done += n,
            _ => self.failed += n,
        }
    }
}

const TASK_COUNTS_SQL: &str = "SELECT state, COUNT(*) FROM tasks GROUP BY state";

/// The campaign's tasks by state, in one `GROUP BY` (what `meander slurm autoscale`
/// needs at each look, without the per-point pass of [`status_doc`]).
/// Once migration 0002 has added the `tasks_by_state` index, the query reads that alone.
pub async fn task_counts(conn: &mut SqliteConnection) -> Result<TaskCounts> {
    let rows: Vec<(String, i64)> = sqlx::query_as(TASK_COUNTS_SQL).fetch_all(&mut *conn).await?;
    let mut counts = TaskCounts::default();
    for (state, n) in rows {
        counts.add(&state, n.max(0) as u64);
    }
    Ok(counts)
}

#[derive(Serialize, Deserialize, Debug)]
pub struct PointStatus {
    pub density: f64,
    pub radius: Radius,
    pub queued: u64,
    pub running: u64,
    pub done: u64,
    pub failed: u64,
    pub simulated_time: f64,
    pub d_estimate: Option<f64>,
    pub d_err: Option<f64>,
}

#[derive(Serialize, Deserialize, Debug)]
pub struct StatusDoc {
    pub schema: String,
    pub campaign: String,
    pub tasks: TaskCounts,
    /// Events simulated so far over all tasks (from their latest accepted snapshots):
    /// an addition to DESIGN.md's keys, for rates in progress displays.
    pub events: u64,
    pub points: Vec<PointStatus>,
    /// The campaign's SLURM jobs and their states (only when it has any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm_jobs: Option<Vec<crate::slurm_cmd::SlurmJobStatus>>,
}

/// The `meander.results/1` document: one definition, written here and read by
/// `meander report`.
pub use crate::report::input::{RESULTS_SCHEMA, ResultPoint as PointResult, ResultsDoc};

/// The long-time diffusion coefficient of one task: the mean of `MSD(t) / (4 t)`
/// over the TA lags in the last decade of lags that have data (`t >= t_last / 10`).
/// The campaign's estimate at a point is the mean over its tasks, and its error
/// the standard error of that mean across tasks (independent disorders).
pub fn long_time_d(ta: &MsdAccumulator) -> Option<f64> {
    let msd = ta.msd();
    let last = (0..msd.len()).rev().find(|&k| ta.totals(k).count > 0 && msd[k].is_finite())?;
    let t_last = ta.taus[last];
    let ds: Vec<f64> = (0..=last)
        .filter(|&k| ta.taus[k] >= t_last / 10.0 && ta.totals(k).count > 0 && msd[k].is_finite())
        .map(|k| msd[k] / (4.0 * ta.taus[k]))
        .collect();
    (!ds.is_empty()).then(|| ds.iter().sum::<f64>() / ds.len() as f64)
}

/// Point order of every output: by radius (inf last), then density.
fn point_order(points: &[GridPoint]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| {
        let (pa, pb) = (points[a], points[b]);
        pa.radius.value().total_cmp(&pb.radius.value()).then(pa.density.total_cmp(&pb.density)).then(Ordering::Equal)
    });
    order
}

async fn campaign_name(conn: &mut SqliteConnection) -> Result<String> {
    Ok(db::get_meta(conn, "name").await?.unwrap_or_default())
}

/// The `meander.status/1` document. Its reads share one read transaction, so that
/// the totals (from [`task_counts`]) and the points describe the same moment while a
/// coordinator writes beside it.
pub async fn status_doc(conn: &mut SqliteConnection) -> Result<StatusDoc> {
    let mut tx = conn.begin().await?;
    let doc = status_doc_in(&mut tx).await?;
    tx.rollback().await?;
    Ok(doc)
}

async fn status_doc_in(conn: &mut SqliteConnection) -> Result<StatusDoc> {
    let points = db::load_points(conn).await?;
    let rows = db::task_rows(conn, points.len(), false).await?;
    let mut counts = vec![TaskCounts::default(); points.len()];
    let mut time = vec![0.0f64; points.len()];
    let mut ds: Vec<Vec<f64>> = vec![Vec::new(); points.len()];
    for r in &rows {
        counts[r.point_id].add(&r.state, 1);
        time[r.point_id] += r.simulated_time;
        if let Some(d) = r.d_estimate {
            ds[r.point_id].push(d);
        }
    }
    let points = point_order(&points)
        .into_iter()
        .map(|i| {
            let p = points[i];
            let c = counts[i];
            let d = &ds[i];
            PointStatus {
                density: p.density,
                radius: p.radius,
                queued: c.queued,
                running: c.running,
                done: c.done,
                failed: c.failed,
                simulated_time: time[i],
                d_estimate: (!d.is_empty()).then(|| d.iter().sum::<f64>() / d.len() as f64),
                d_err: standard_error(d),
            }
        })
        .collect();
    let events: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(events), 0) FROM tasks").fetch_one(&mut *conn).await?;
    Ok(StatusDoc {
        schema: "meander.status/1".to_string(),
        campaign: campaign_name(conn).await?,
        tasks: task_counts(conn).await?,
        events: events.max(0) as u64,
        points,
        slurm_jobs: None,
    })
}

pub async fn results_doc(conn: &mut SqliteConnection) -> Result<ResultsDoc> {
    let points = db::load_points(conn).await?;
    let rows = db::task_rows(conn, points.len(), true).await?;
    let mut snaps: Vec<Vec<TaskSnapshot>> = (0..points.len()).map(|_| Vec::new()).collect();
    let mut done = vec![0u64; points.len()];
    for r in rows {
        if r.state == "done" {
            done[r.point_id] += 1;
        }
        if let Some(s) = r.snapshot {
            let snap = TaskSnapshot::from_json(&s)
                .with_context(|| format!("task {}: stored snapshot does not parse", r.task_id))?;
            snaps[r.point_id].push(snap);
        }
    }
    let out = point_order(&points)
        .into_iter()
        .map(|i| {
            let s = &snaps[i];
            let ea: Vec<&MsdAccumulator> = s.iter().map(|x| &x.ea).collect();
            let ta: Vec<&MsdAccumulator> = s.iter().map(|x| &x.ta).collect();
            PointResult {
                density: points[i].density,
                radius: points[i].radius,
                tasks_done: done[i],
                tracers: s.iter().map(|x| x.counters.tracers as u64).sum(),
                ea: ensemble_rows(&ea),
                ta: ensemble_rows(&ta),
            }
        })
        .collect();
    Ok(ResultsDoc { schema: RESULTS_SCHEMA.to_string(), campaign: campaign_name(conn).await?, points: out })
}

/// Per-task TA curves (each task's latest accepted snapshot, as one group) and, per
/// grid point, the fraction of tracers that never collided: what `meander report`
/// needs beyond the merged results.
pub struct TaskCurveRow {
    pub task_id: u64,
    pub density: f64,
    pub radius: Radius,
    pub ta: Vec<MsdRow>,
}

/// Per grid point: (density, radius, fraction of its tracers that never collided).
pub type NeverCollided = Vec<(f64, Radius, f64)>;

/// What `meander report --dir` reads from a campaign database.
pub struct CampaignData {
    /// The merged results, as `meander results --format json` prints them.
    pub results: ResultsDoc,
    pub curves: Vec<TaskCurveRow>,
    pub never_collided: NeverCollided,
    /// The progress per grid point (its tasks in all states), from the same read.
    pub status: StatusDoc,
}

pub async fn task_curves(conn: &mut SqliteConnection) -> Result<(Vec<TaskCurveRow>, NeverCollided)> {
    let points = db::load_points(conn).await?;
    let rows = db::task_rows(conn, points.len(), true).await?;
    let mut never = vec![(0u64, 0u64); points.len()];
    let mut curves = Vec::new();
    for r in rows {
        let Some(s) = r.snapshot else { continue };
        let snap = TaskSnapshot::from_json(&s)
            .with_context(|| format!("task {}: stored snapshot does not parse", r.task_id))?;
        let p = points[r.point_id];
        never[r.point_id].0 += snap.counters.never_collided as u64;
        never[r.point_id].1 += snap.counters.tracers as u64;
        curves.push(TaskCurveRow {
            task_id: r.task_id,
            density: p.density,
            radius: p.radius,
            ta: ensemble_rows(&[&snap.ta]),
        });
    }
    let extras = point_order(&points)
        .into_iter()
        .filter(|&i| never[i].1 > 0)
        .map(|i| (points[i].density, points[i].radius, never[i].0 as f64 / never[i].1 as f64))
        .collect();
    Ok((curves, extras))
}

/// The merged results (as `meander results --format json` prints them) and the
/// per-task curves of a campaign folder, read from its database: beside a running
/// coordinator if there is one (on its host: README), else holding the folder's lock
/// shared so that none starts on the database meanwhile.
pub fn campaign_results(dir: &std::path::Path) -> Result<CampaignData> {
    db::require_campaign(dir)?;
    let db_file = dir.join(db::DB_FILE);
    let _no_coordinator_meanwhile = crate::folder::lock_shared(dir)?;
    crate::access::read_database(&db_file, async |conn| {
        let doc = results_doc(conn).await?;
        let (curves, never_collided) = task_curves(conn).await?;
        let status = status_doc(conn).await?;
        Ok(CampaignData { results: doc, curves, never_collided, status })
    })
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.4e}")).unwrap_or_else(|| "-".into())
}

pub fn run_status(a: StatusArgs) -> Result<()> {
    // The campaign's state first, then SLURM and the printing, with the database
    // (and its lock, when no coordinator serves it) let go.
    let (mut doc, recorded) = {
        let access = CampaignAccess::for_folder(&a.dir)?;
        (access.status_doc()?, access.recorded_jobs()?)
    };
    let slurm = crate::slurm_cmd::status_section(&recorded);
    if let Some((jobs, err)) = &slurm {
        if let Some(e) = err {
            eprintln!("meander status: cannot ask SLURM for job states: {e}");
        }
        doc.slurm_jobs = Some(jobs.clone());
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    let t = doc.tasks;
    let all = t.queued + t.running + t.done + t.failed;
    outln!(
        "campaign {}: {} tasks: {} done, {} running, {} queued, {} failed",
        doc.campaign,
        all,
        t.done,
        t.running,
        t.queued,
        t.failed
    );
    outln!(
        "{:>10} {:>8} {:>7} {:>7} {:>7} {:>7} {:>12} {:>11} {:>10}",
        "density",
        "radius",
        "queued",
        "running",
        "done",
        "failed",
        "sim time",
        "D",
        "D err"
    );
    for p in &doc.points {
        outln!(
            "{:>10} {:>8} {:>7} {:>7} {:>7} {:>7} {:>12.4e} {:>11} {:>10}",
            p.density,
            p.radius.to_string(),
            p.queued,
            p.running,
            p.done,
            p.failed,
            p.simulated_time,
            opt(p.d_estimate),
            opt(p.d_err)
        );
    }
    if let Some((jobs, err)) = &slurm {
        for line in crate::slurm_cmd::status_lines(jobs, err.as_deref()) {
            outln!("{line}");
        }
    }
    Ok(())
}

pub fn run_results(a: ResultsArgs) -> Result<()> {
    let points = match a.format {
        ResultsFormat::TaskCurves => {
            let input = crate::report::load_campaign_results(&a.dir)?;
            outln!("{}", serde_json::to_string(&crate::report::input::TaskCurvesDoc::of(&input))?);
            input.results.points.len()
        }
        ResultsFormat::Json => {
            let doc = CampaignAccess::for_folder(&a.dir)?.results_doc()?;
            outln!("{}", serde_json::to_string(&doc)?);
            doc.points.len()
        }
        ResultsFormat::Csv => {
            let doc = CampaignAccess::for_folder(&a.dir)?.results_doc()?;
            let f = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
            outln!("density,radius,kind,t,count,msd,msd_err,alpha2,tasks_done,tracers");
            for p in &doc.points {
                for (kind, rows) in [("ea", &p.ea), ("ta", &p.ta)] {
                    for r in rows.iter() {
                        outln!(
                            "{},{},{kind},{},{},{},{},{},{},{}",
                            p.density,
                            p.radius,
                            r.t,
                            r.count,
                            if r.msd.is_finite() { r.msd.to_string() } else { String::new() },
                            f(r.msd_err),
                            f(r.alpha2),
                            p.tasks_done,
                            p.tracers
                        );
                    }
                }
            }
            doc.points.len()
        }
    };
    if points == 0 {
        bail!("the campaign has no grid points");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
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
        let rt = crate::access::runtime().expect("rt");
        rt.block_on(crate::init_cmd::init(&spec, &dir, false)).expect("init");
        let path = dir.join(db::DB_FILE);
        (rt, dir, path)
    }

    /// Runs `statements` on a writer's connection to `path` (opened, so migrated).
    fn write_sql(rt: &tokio::runtime::Runtime, path: &Path, statements: &[&'static str]) {
        rt.block_on(async {
            let mut c = db::open_rw(path, false, true).await?;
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
            let mut c = db::open_rw(&path, false, true).await?;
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
            crate::access::read_database(&path, async |c| task_curves(c).await).map(|_| ()).map_err(why),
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
                sqlx::query_as(sqlx::AssertSqlSafe(format!("EXPLAIN QUERY PLAN {TASK_COUNTS_SQL}")))
                    .fetch_all(c)
                    .await?;
            Ok(rows.into_iter().map(|r| r.3).collect::<Vec<_>>().join("; "))
        }
        // A reader does not migrate, so it shows the plan of the database as it is.
        let read_plan = || crate::access::read_database(&path, async |c| plan(c).await).expect("plan");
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
                            let rt = crate::access::runtime().map_err(|e| e.to_string())?;
                            rt.block_on(async {
                                let c = db::open_rw(&path, false, true).await?;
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

    #[test]
    fn d_from_a_diffusive_msd() {
        let taus: Vec<f64> = (0..30).map(|k| 0.01 * 10f64.powf(k as f64 / 5.0)).collect();
        let mut acc = MsdAccumulator::new(taus.clone(), Radius::Infinite);
        for (k, &t) in taus.iter().enumerate() {
            if t > 500.0 {
                continue; // lags beyond the run have no data
            }
            acc.lags[k].add(4.0 * 0.25 * t);
            acc.lags[k].add(4.0 * 0.25 * t);
        }
        let d = long_time_d(&acc).unwrap();
        assert!((d - 0.25).abs() < 1e-12, "{d}");
        assert_eq!(long_time_d(&MsdAccumulator::new(taus, Radius::Infinite)), None);
    }
}
