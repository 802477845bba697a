//! `meander wait --dir D [--timeout DURATION]`: blocks until the campaign is done (no
//! task queued or running), looking at its task counts through its coordinator (or
//! its database) every `--interval`. Exit status 0 if every task is done; 1 if any
//! failed (the grid points that hold them are listed), or if nothing would finish
//! the campaign (no coordinator serves it and no coordinator job of it is queued or
//! running); 3 ([`host::TIMED_OUT`]) when the timeout passes first.

use crate::output::outln;
use anyhow::{Result, bail};
use coordinator::access::CampaignAccess;
use schemas::{RecordedJob, TaskCounts, duration};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct WaitArgs {
    /// The campaign folder.
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    /// Give up after this long, with exit status 3 (a duration: 90, 90s, 5m, 2h, 1d;
    /// or never).
    #[arg(long, default_value = "never", value_parser = duration::parse_or_never)]
    pub timeout: Duration,
    /// How often to look (a duration).
    #[arg(long, default_value = "5s", value_parser = duration::parse)]
    pub interval: Duration,
}

pub fn run(a: WaitArgs) -> Result<()> {
    crate::stop::require_campaign(&a.dir)?;
    let started = Instant::now();
    loop {
        let (counts, serving, recorded) = look(&a.dir)?;
        if counts.queued + counts.running == 0 {
            return finished(&a.dir, counts);
        }
        if !serving && !coordinator_job_active(&recorded) {
            bail!(
                "no coordinator serves {} and no coordinator job of it is queued or running: nothing would finish \
                 it ({} task(s) queued, {} running); start one (meander serve, meander run or meander slurm \
                 coordinator)",
                a.dir.display(),
                counts.queued,
                counts.running
            );
        }
        let waited = started.elapsed();
        if waited >= a.timeout {
            return Err(host::TimedOut(format!(
                "the campaign in {} is not done after {} s: {} task(s) queued, {} running, {} done, {} failed",
                a.dir.display(),
                waited.as_secs(),
                counts.queued,
                counts.running,
                counts.done,
                counts.failed
            ))
            .into());
        }
        std::thread::sleep(a.interval.min(a.timeout - waited));
    }
}

/// The task counts, whether a coordinator serves the folder, and its recorded SLURM
/// jobs; the folder let go before returning.
fn look(dir: &Path) -> Result<(TaskCounts, bool, Vec<RecordedJob>)> {
    let access = CampaignAccess::for_folder(dir)?;
    let serving = matches!(access, CampaignAccess::Coordinator(_));
    let counts = access.task_counts()?;
    let recorded = if serving { Vec::new() } else { access.recorded_jobs()? };
    Ok((counts, serving, recorded))
}

/// Whether a recorded coordinator job is queued or running (it serves once it starts).
fn coordinator_job_active(recorded: &[RecordedJob]) -> bool {
    let ids: Vec<u64> = recorded.iter().filter(|j| j.kind == "coordinator").map(|j| j.job_id).collect();
    if ids.is_empty() {
        return false;
    }
    use slurm::SlurmCommands;
    slurm::SlurmCli::new().squeue(&ids).is_ok_and(|q| q.iter().any(|e| e.state.is_active()))
}

/// The end of the wait: 0 if every task is done, else the grid points with failed
/// tasks.
fn finished(dir: &Path, counts: TaskCounts) -> Result<()> {
    if counts.failed == 0 {
        outln!("the campaign in {} is done: {} task(s) done", dir.display(), counts.done);
        return Ok(());
    }
    let status = CampaignAccess::for_folder(dir)?.status_doc()?;
    let points: Vec<String> = status
        .points
        .iter()
        .filter(|p| p.failed > 0)
        .map(|p| format!("{} at density {} radius {}", p.failed, p.density, p.radius))
        .collect();
    bail!(
        "the campaign in {d} is finished with {} failed task(s) ({}) and {} done: `meander status --dir {d}` says \
         more, `meander retry --dir {d}` queues them again",
        counts.failed,
        points.join(", "),
        counts.done,
        d = dir.display()
    )
}
