//! `meander slurm cancel --dir D [--kind workers|coordinator|all]`: scancels the
//! campaign's recorded jobs that SLURM still shows pending or running, and says
//! which. With `all`, the worker jobs go first and the coordinator's only once they
//! have left the queue (or [`WORKERS_WAIT`] has passed), so that the workers'
//! last reports and releases still reach it.

use anyhow::{Context, Result};
use coordinator::access::CampaignAccess;
use schemas::RecordedJob;
use slurm::{JobRef, SlurmCommands};
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The longest `cancel --kind all` waits for cancelled worker jobs to end before it
/// cancels the coordinator's job.
pub const WORKERS_WAIT: Duration = Duration::from_secs(60);

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum CancelKind {
    /// The worker array jobs.
    Workers,
    /// The coordinator's job.
    Coordinator,
    /// Both: the workers first.
    All,
}

#[derive(clap::Args, Debug)]
pub struct CancelArgs {
    /// The campaign folder.
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    /// Which of the campaign's jobs to cancel.
    #[arg(long, value_enum, default_value = "all")]
    pub kind: CancelKind,
}

/// `meander slurm cancel`: prints a line per job cancelled (or one saying that none is
/// pending or running).
pub fn cancel(a: &CancelArgs, slurm: &dyn SlurmCommands, out: &mut dyn Write) -> Result<()> {
    crate::stop::require_campaign(&a.dir)?;
    let recorded = CampaignAccess::for_folder(&a.dir)?.recorded_jobs()?;
    let of_kind = |kind: &str| recorded.iter().filter(|j| j.kind == kind).cloned().collect::<Vec<_>>();
    let mut cancelled = Vec::new();
    if a.kind != CancelKind::Coordinator {
        cancelled.extend(cancel_active(&of_kind("worker"), slurm, out)?);
    }
    if a.kind != CancelKind::Workers {
        if !cancelled.is_empty() {
            wait_until_ended(&cancelled, slurm);
        }
        cancelled.extend(cancel_active(&of_kind("coordinator"), slurm, out)?);
    }
    if cancelled.is_empty() {
        writeln!(out, "no {} job of {} is pending or running", kind_words(a.kind), a.dir.display())?;
    }
    Ok(())
}

fn kind_words(kind: CancelKind) -> &'static str {
    match kind {
        CancelKind::Workers => "worker",
        CancelKind::Coordinator => "coordinator",
        CancelKind::All => "SLURM",
    }
}

/// Cancels each of `jobs` that has an element pending or running (a whole array at
/// once), saying so on `out`; returns their ids.
fn cancel_active(jobs: &[RecordedJob], slurm: &dyn SlurmCommands, out: &mut dyn Write) -> Result<Vec<u64>> {
    let ids: Vec<u64> = jobs.iter().map(|j| j.job_id).collect();
    if ids.is_empty() {
        return Ok(Vec::new());
    }
    let queue = slurm.squeue(&ids).context("squeue failed: nothing was cancelled")?;
    let mut cancelled = Vec::new();
    for job in jobs {
        let active: Vec<String> = queue
            .iter()
            .filter(|q| q.job.job_id == job.job_id && q.state.is_active())
            .map(|q| format!("{} {}", q.job, q.state))
            .collect();
        if active.is_empty() {
            continue;
        }
        slurm.scancel(&[JobRef::job(job.job_id)]).with_context(|| format!("scancel {} failed", job.job_id))?;
        writeln!(out, "cancelled {} job {} ({})", job.kind, job.job_id, active.join(", "))?;
        cancelled.push(job.job_id);
    }
    Ok(cancelled)
}

/// Until SLURM shows none of `ids` pending or running, or [`WORKERS_WAIT`] has passed.
fn wait_until_ended(ids: &[u64], slurm: &dyn SlurmCommands) {
    let started = Instant::now();
    while started.elapsed() < WORKERS_WAIT {
        match slurm.squeue(ids) {
            Ok(q) if q.iter().all(|e| !e.state.is_active()) => return,
            Err(_) => return,
            Ok(_) => std::thread::sleep(Duration::from_millis(500)),
        }
    }
    tracing::warn!(
        "the cancelled worker jobs are still ending after {} s: cancelling the coordinator's job anyway",
        WORKERS_WAIT.as_secs()
    );
}

#[cfg(test)]
mod tests {
    use super::super::tests::{campaign, record_running_coordinator};
    use super::*;
    use slurm::fake::{FakeSlurm, queue_entry as entry};

    #[test]
    fn cancel_takes_the_active_jobs_of_its_kind_workers_first() {
        let dir = campaign("cancel");
        let fake = FakeSlurm::default();
        record_running_coordinator(&dir, &fake);
        let worker = |id: u64| schemas::SlurmJobRecord {
            job_id: id,
            kind: "worker".into(),
            array_size: 2,
            submitted_by: "submit".into(),
            time_limit: "00:10:00".into(),
            cluster: None,
            script: "#!/bin/bash\n".into(),
        };
        let access = CampaignAccess::for_folder(&dir).expect("access");
        for id in [100, 101] {
            access.record_job(&worker(id)).expect("record");
        }
        drop(access);
        // 100 still runs an element; 101 has ended.
        fake.queue.borrow_mut().extend([
            entry("100_0", "RUNNING"),
            entry("100_1", "COMPLETED"),
            entry("101_0", "FAILED"),
        ]);
        let args = |kind| CancelArgs { dir: dir.clone(), kind };
        let mut out = Vec::new();
        cancel(&args(CancelKind::Workers), &fake, &mut out).expect("cancel");
        assert_eq!(String::from_utf8_lossy(&out), "cancelled worker job 100 (100_0 RUNNING)\n");
        assert_eq!(fake.cancelled.borrow().iter().map(|j| j.to_string()).collect::<Vec<_>>(), ["100"]);
        // The fake's queue does not change: the worker is still shown running, so `all`
        // would wait for it; the coordinator alone is cancelled at once.
        let mut out = Vec::new();
        cancel(&args(CancelKind::Coordinator), &fake, &mut out).expect("cancel");
        assert_eq!(String::from_utf8_lossy(&out), "cancelled coordinator job 99 (99 RUNNING)\n");
        // Nothing active of a kind: said, and nothing cancelled.
        fake.queue.borrow_mut().clear();
        fake.cancelled.borrow_mut().clear();
        let mut out = Vec::new();
        cancel(&args(CancelKind::All), &fake, &mut out).expect("cancel");
        assert!(fake.cancelled.borrow().is_empty());
        assert!(String::from_utf8_lossy(&out).starts_with("no SLURM job of "), "{}", String::from_utf8_lossy(&out));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
