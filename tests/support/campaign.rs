//! Campaigns as the tests make and read them: a small spec, `meander init`, the
//! status and results documents, what a worker's log says of its progress, and reads
//! of the campaign database itself (read-only, beside no coordinator) for what no
//! command shows.

use crate::process::{meander_ok, run_ok};
use std::path::{Path, PathBuf};

/// A small campaign: 8 tasks of 2 tracers at 4 grid points, short enough to finish in
/// a moment. The tests change it by replacing its lines, and read positions in it.
pub const SPEC: &str = r#"
name = "farm-test"
rule = "wall-follow"
time = 50
box = "infinite"
[grid]
density = [0.1, 0.3]
radius  = [1.0, "inf"]
seeds   = 2
[run]
tracers_per_task = 2
checkpoint_every = "1s"
max_attempts = 2
"#;

/// `meander init SPEC --dir DIR`, which must succeed.
pub fn init_from(spec: &Path, dir: &Path) {
    run_ok(crate::process::meander_command().arg("init").arg(spec).arg("--dir").arg(dir));
}

/// `meander init` of `text`, written to `dir/spec.toml`, into `dir/camp`; returns the
/// campaign folder.
pub fn init(dir: &Path, text: &str) -> PathBuf {
    let spec = dir.join("spec.toml");
    crate::files::write(&spec, text);
    let camp = dir.join("camp");
    init_from(&spec, &camp);
    camp
}

/// `meander status --json` of the campaign, which must succeed.
pub fn status_json(camp: &Path) -> serde_json::Value {
    let out = meander_ok(&["status", "--dir", camp.to_str().unwrap(), "--json"]);
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("status JSON: {e}:\n{out}"))
}

/// `meander results --format json` of the campaign, which must succeed, as printed.
pub fn results_json(camp: &Path) -> String {
    meander_ok(&["results", "--dir", camp.to_str().unwrap(), "--format", "json"])
}

/// The percentage of a worker's progress line ("task 3: 12.5% (t = ..."), if `line`
/// is one.
pub fn progress_percent(line: &str) -> Option<f64> {
    let (head, _) = line.split_once("% (t = ")?;
    head.rsplit(' ').next()?.parse().ok()
}

/// Whether a worker's log shows a progress report below half way through a task.
/// The e2e tests signal a worker then, so that however fast the core, more than one
/// slice of simulation is left when the signal lands.
pub fn shows_progress_below_half(log: &str) -> bool {
    log.lines().any(|l| progress_percent(l).is_some_and(|p| p < 50.0))
}

/// Runs `f` on a read-only connection to the campaign database.
fn with_db<T>(camp: &Path, f: impl AsyncFnOnce(&mut sqlx::SqliteConnection) -> T) -> T {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        use sqlx::ConnectOptions;
        let mut c = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(camp.join("campaign.db"))
            .read_only(true)
            .connect()
            .await
            .unwrap();
        f(&mut c).await
    })
}

/// SQLite's `PRAGMA integrity_check` of the campaign database: "ok" if it is sound.
pub fn integrity(camp: &Path) -> String {
    with_db(camp, async |c| sqlx::query_scalar::<_, String>("PRAGMA integrity_check").fetch_one(c).await.unwrap())
}

/// A task's row: (state, seq, simulated_time, snapshot, checkpoint).
pub type TaskRow = (String, Option<i64>, f64, Option<String>, Option<String>);

pub fn task_row(camp: &Path, task_id: u64) -> TaskRow {
    with_db(camp, async |c| {
        sqlx::query_as("SELECT state, seq, simulated_time, snapshot, checkpoint FROM tasks WHERE task_id = ?")
            .bind(task_id as i64)
            .fetch_one(c)
            .await
            .unwrap()
    })
}

/// The reasons of the failed tasks, in task order.
pub fn failure_reasons(camp: &Path) -> Vec<String> {
    with_db(camp, async |c| {
        sqlx::query_scalar("SELECT reason FROM tasks WHERE state = 'failed' ORDER BY task_id")
            .fetch_all(c)
            .await
            .unwrap()
    })
}

/// Every task's attempts (crashes counted against it), in task order.
pub fn attempts(camp: &Path) -> Vec<i64> {
    with_db(camp, async |c| {
        sqlx::query_scalar("SELECT attempts FROM tasks ORDER BY task_id").fetch_all(c).await.unwrap()
    })
}

/// Every task's (state, attempts), in task order.
pub fn task_states(camp: &Path) -> Vec<(String, i64)> {
    with_db(camp, async |c| {
        sqlx::query_as("SELECT state, attempts FROM tasks ORDER BY task_id").fetch_all(c).await.unwrap()
    })
}

/// (task_id, point_id, seed_index) of every task, in task order.
pub fn task_keys(camp: &Path) -> Vec<(i64, i64, i64)> {
    with_db(camp, async |c| {
        sqlx::query_as("SELECT task_id, point_id, seed_index FROM tasks ORDER BY task_id").fetch_all(c).await.unwrap()
    })
}
