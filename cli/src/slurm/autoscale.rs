//! `meander slurm autoscale`: the loop that feeds the campaign's task counts and its
//! worker jobs' states to [`slurm::Autoscaler`] and submits what it decides.
//!
//! The decisions are the autoscaler's: this loop observes, submits and records, and
//! decides nothing.

use super::submit::submit_scripts;
use super::{
    AutoscaleArgs, absolute, campaign_dir, coordinator_for_workers, default_worker, max_array_size, worker_spec,
};
use anyhow::{Context, Result, bail};
use coordinator::access::CampaignAccess;
use coordinator::queue;
use host::{refuse, refused};
use slurm::{
    AutoscalePolicy, Autoscaler, Decision, Observation, SlurmCommands, WaitReason, WorkerJobSpec, count_workers,
    render_worker_script,
};
use std::collections::HashSet;
use std::path::Path;
use std::time::Duration;

/// One look of the autoscale loop: observe, decide, act. Returns the decision.
pub fn autoscale_step(
    dir: &Path,
    spec: &WorkerJobSpec,
    scaler: &mut Autoscaler,
    slurm: &dyn SlurmCommands,
    seen_failed: &mut HashSet<String>,
) -> Result<Decision> {
    // The counts alone, not the status document (whose per-point pass over every
    // task would run at each look); the database let go before SLURM is asked.
    let (tasks, recorded, serving) = {
        let access = CampaignAccess::for_folder(dir)?;
        let serving = matches!(access, CampaignAccess::Coordinator(_));
        (access.task_counts()?, access.recorded_jobs()?, serving)
    };
    let ids: Vec<u64> = recorded.iter().filter(|j| j.kind == "worker").map(|j| j.job_id).collect();
    let entries = slurm.squeue(&ids).context("squeue failed")?;
    let (active, newly_failed) = count_workers(&entries, seen_failed);
    let obs = Observation {
        now_ms: queue::now_ms(),
        queued_tasks: tasks.queued,
        running_tasks: tasks.running,
        active_workers: active,
        newly_failed_workers: newly_failed,
    };
    let mut decision = scaler.decide(&obs);
    let mut no_coordinator = None;
    if matches!(decision, Decision::Submit { .. })
        && let Err(why) = coordinator_for_workers(dir, serving, &recorded, slurm)
    {
        // Not a failed submission: no back-off, and it submits once one is there.
        no_coordinator = Some(why);
        decision = Decision::Wait(WaitReason::NoCoordinator);
    }
    if let Decision::Submit { workers } = decision {
        let script = render_worker_script(spec, (0, workers - 1))?;
        let result = submit_scripts(
            dir,
            slurm,
            &[(workers, script)],
            spec.resources.time_limit,
            "autoscale",
            &mut std::io::sink(),
        );
        scaler.submitted(queue::now_ms(), result.is_ok());
        if let Err(e) = result {
            tracing::warn!("submission failed ({} in a row): {e:#}", scaler.consecutive_failures());
        }
    }
    tracing::info!(
        "{} queued, {} running task(s); {active} active worker job(s): {}",
        tasks.queued,
        tasks.running,
        decision.describe(queue::now_ms())
    );
    if let Some(why) = no_coordinator {
        tracing::warn!(
            "{why}: start `meander slurm coordinator --dir {d} --walltime ...` or `meander serve \
             --dir {d}`",
            d = dir.display()
        );
    }
    Ok(decision)
}

pub(super) fn autoscale(a: &AutoscaleArgs, slurm: &dyn SlurmCommands) -> Result<()> {
    if a.workers == 0 {
        refuse!("--workers: at least 1");
    }
    if a.max_submit_rate == 0 {
        refuse!("--max-submit-rate: at least 1");
    }
    let ms = |d: Duration| u64::try_from(d.as_millis()).unwrap_or(u64::MAX);
    let (interval, max_backoff) = (ms(a.interval), ms(a.max_backoff));
    let dir = campaign_dir(&a.job.dir)?;
    let worker = match &a.job.worker {
        Some(w) => absolute(w)?,
        None => default_worker()?,
    };
    if !worker.exists() {
        bail!("{} does not exist: build it or give --worker PATH", worker.display());
    }
    let spec = worker_spec(&a.job, &dir, worker, 1)?;
    render_worker_script(&spec, (0, 0)).map_err(refused)?; // refuse bad options before looping
    std::fs::create_dir_all(&spec.log_dir).with_context(|| format!("cannot create {}", spec.log_dir.display()))?;
    let max = max_array_size(slurm, false)?;
    let mut scaler = Autoscaler::new(AutoscalePolicy {
        max_jobs: a.workers,
        max_submissions_per_minute: a.max_submit_rate,
        max_array_size: max,
        backoff_initial_ms: interval.max(1000),
        backoff_max_ms: max_backoff.max(interval),
    });
    let mut seen_failed = HashSet::new();
    loop {
        match autoscale_step(&dir, &spec, &mut scaler, slurm, &mut seen_failed) {
            Ok(Decision::Finished) => {
                let failed = CampaignAccess::for_folder(&dir)?.task_counts()?.failed;
                if failed > 0 {
                    crate::output::outln!("meander slurm autoscale: no task left to run ({failed} failed); stopping");
                } else {
                    crate::output::outln!("meander slurm autoscale: the campaign is done; stopping");
                }
                return Ok(());
            }
            Ok(_) => {}
            // A look that fails (squeue or the database busy) is retried next time.
            Err(e) => tracing::warn!("{e:#}"),
        }
        std::thread::sleep(Duration::from_millis(interval));
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{campaign, job_args, record_running_coordinator};
    use super::super::worker_spec;
    use super::*;
    use coordinator::access::runtime;
    use slurm::fake::{FakeSlurm, queue_entry as entry};
    use sqlx::Connection;
    use std::path::PathBuf;

    #[test]
    fn autoscale_step_submits_then_waits_then_finishes() {
        let dir = campaign("autoscale");
        let fake = FakeSlurm { max_array_size: Some(1001), ..Default::default() };
        let spec = worker_spec(&job_args(&dir), &dir, PathBuf::from("/bin/true"), 1).expect("spec");
        let mut scaler = Autoscaler::new(slurm::fake::autoscale_policy(2));
        let rt = runtime().expect("rt");
        let mut seen = HashSet::new();
        // No coordinator: it waits for one, submitting nothing, and does not back off.
        let d = autoscale_step(&dir, &spec, &mut scaler, &fake, &mut seen).expect("step");
        assert_eq!(d, Decision::Wait(WaitReason::NoCoordinator));
        assert!(fake.scripts.borrow().is_empty());
        assert_eq!(scaler.consecutive_failures(), 0);
        record_running_coordinator(&dir, &fake);
        // 3 queued tasks, at most 2 workers.
        let d = autoscale_step(&dir, &spec, &mut scaler, &fake, &mut seen).expect("step");
        assert_eq!(d, Decision::Submit { workers: 2 });
        assert_eq!(fake.scripts.borrow().len(), 1);
        assert!(fake.scripts.borrow()[0].contains("#SBATCH --array=0-1\n"));
        fake.queue.borrow_mut().push(entry("100_[0-1]", "PENDING"));
        let d = autoscale_step(&dir, &spec, &mut scaler, &fake, &mut seen).expect("step");
        assert_eq!(d, Decision::Wait(WaitReason::Enough));
        // One element failed at once: back off rather than resubmit.
        *fake.queue.borrow_mut() = vec![entry("99", "RUNNING"), entry("100_0", "FAILED"), entry("100_1", "RUNNING")];
        let d = autoscale_step(&dir, &spec, &mut scaler, &fake, &mut seen).expect("step");
        assert!(matches!(d, Decision::Wait(WaitReason::BackingOff { .. })), "{d:?}");
        assert_eq!(fake.scripts.borrow().len(), 1);
        // Every task done: finished.
        rt.block_on(async {
            let mut c = queue::open_rw(&dir.join(queue::DB_FILE), false, true).await?;
            sqlx::query("UPDATE tasks SET state = 'done'").execute(&mut c).await?;
            c.close().await?;
            anyhow::Ok(())
        })
        .expect("mark done");
        let d = autoscale_step(&dir, &spec, &mut scaler, &fake, &mut seen).expect("step");
        assert_eq!(d, Decision::Finished);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
