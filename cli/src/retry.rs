//! `meander retry --dir D`: puts a campaign's failed tasks (out of attempts: their
//! workers crashed or their leases expired `max_attempts` times) back in the queue
//! with their attempts reset, so that the next `meander serve` or `meander run`
//! runs them again, from their last accepted checkpoint (or, `--from-scratch`, from
//! the start, their checkpoints and partial results forgotten). Done and running
//! tasks are not touched. It writes the database directly, so a serving coordinator (which
//! holds the tasks in memory) must be stopped first.

use crate::output::outln;
use anyhow::Result;
use coordinator::folder;
use coordinator::queue;
use sqlx::Connection;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct RetryArgs {
    /// The campaign folder.
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    /// Also forget the failed tasks' checkpoints and partial results, so that they
    /// run again from t = 0: for a task whose stored checkpoint cannot be resumed
    /// (its reason says "is damaged"). The same seeds give the same bits.
    #[arg(long)]
    pub from_scratch: bool,
}

pub fn run(a: RetryArgs) -> Result<()> {
    queue::require_campaign(&a.dir)?;
    let db_path = a.dir.join(queue::DB_FILE);
    let _lock =
        folder::lock_advising(&a.dir, "stop it first (SIGTERM; its workers keep their checkpoints), then retry")?;
    let rt = coordinator::access::runtime()?;
    let retried = rt.block_on(async {
        let mut conn = queue::open_rw(&db_path, false, true).await?;
        let n = queue::requeue_failed(&mut conn, queue::now_ms(), a.from_scratch).await?;
        conn.close().await?;
        Ok::<u64, anyhow::Error>(n)
    })?;
    if retried == 0 {
        outln!("no failed task in {}", a.dir.display());
    } else {
        outln!(
            "{retried} failed task(s) of {} queued again, {}; run `meander serve --dir {}` or `meander run` to run them",
            a.dir.display(),
            if a.from_scratch { "from the start" } else { "from their last checkpoints" },
            a.dir.display()
        );
    }
    Ok(())
}
