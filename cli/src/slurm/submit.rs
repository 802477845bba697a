//! `meander slurm submit` and `meander slurm coordinator`: worker array jobs and
//! the coordinator's job, each recorded in the campaign as soon as sbatch gives its id.
//!
//! The scripts are `slurm::script`'s: this module fills them in, submits and records;
//! it writes no shell.

use super::{CoordinatorArgs, SubmitArgs};
use super::{
    absolute, campaign_dir, coordinator_for_workers, default_worker, job_record, job_resources, max_array_size,
    worker_spec,
};
use anyhow::{Context, Result, bail};
use coordinator::access::CampaignAccess;
use coordinator::folder;
use host::{refuse, refused};
use slurm::{
    CoordinatorJobSpec, SlurmCommands, TimeLimit, render_coordinator_script, render_worker_script, split_array,
};
use std::io::Write;
use std::path::Path;

/// Why `slurm submit` would queue no worker jobs although the campaign could be read:
/// what a dry run warns of instead of refusing.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct WouldRefuse(String);

/// Before `slurm submit` queues worker jobs: refuses when they would have nothing to
/// do (no task queued or running) or no coordinator to work for (they would retry a
/// URL nobody answers and fail, their allocations spent), saying what to run
/// ([`WouldRefuse`]); any other error is the campaign's that could not be read.
fn check_work_and_coordinator(dir: &Path, slurm: &dyn SlurmCommands) -> Result<()> {
    let access = CampaignAccess::for_folder(dir)?;
    let serving = matches!(access, CampaignAccess::Coordinator(_));
    let (tasks, recorded) = (access.task_counts()?, access.recorded_jobs()?);
    drop(access);
    if tasks.queued + tasks.running == 0 {
        let retry = if tasks.failed > 0 {
            format!("; `meander retry --dir {}` queues the failed ones again", dir.display())
        } else {
            String::new()
        };
        return Err(WouldRefuse(format!(
            "no task of this campaign is queued or running ({} done, {} failed): worker jobs would have nothing to \
             do, so none was submitted{retry}",
            tasks.done, tasks.failed
        ))
        .into());
    }
    let why = match coordinator_for_workers(dir, serving, &recorded, slurm) {
        Ok(None) => return Ok(()),
        Ok(Some(job)) => {
            tracing::info!(
                "coordinator job {} is {} and has not served yet; worker jobs wait up to {} s for a \
                 missing {}, and retry an earlier coordinator's URL found there for their --unreachable-timeout \
                 (120 s), re-reading the file",
                job.job,
                job.state,
                slurm::script::URL_WAIT_SECONDS,
                folder::URL_FILE
            );
            return Ok(());
        }
        Err(why) => why,
    };
    Err(WouldRefuse(format!(
        "{why}: worker jobs would find no coordinator and fail. Start one first, `meander slurm coordinator --dir \
         {d} --walltime ...` (workers submitted while it is queued wait for it) or `meander serve --dir {d} --bind \
         0.0.0.0:PORT` where daemons may run, then submit; nothing was submitted",
        d = dir.display()
    ))
    .into())
}

/// The most worker jobs one `meander slurm submit` asks for (autoscale never asks
/// for more than the tasks left): beyond any cluster's queue limits, and far below
/// what would take gigabytes of scripts to render.
const MAX_JOBS: u64 = 100_000;

/// `meander slurm submit`: returns the job ids submitted (none for a dry run).
pub fn submit(a: &SubmitArgs, slurm: &dyn SlurmCommands, out: &mut dyn Write) -> Result<Vec<u64>> {
    if a.workers == 0 {
        refuse!("--workers: at least 1");
    }
    if a.workers > MAX_JOBS {
        refuse!("--workers {}: at most {MAX_JOBS} per submission (each job runs tasks until none is left)", a.workers);
    }
    let dir = campaign_dir(&a.job.dir)?;
    let worker = match &a.job.worker {
        Some(w) => absolute(w)?,
        None => default_worker()?,
    };
    if !worker.exists() {
        let msg = format!(
            "{} does not exist: build it (cargo build --release --workspace) or give --worker PATH",
            worker.display()
        );
        if a.dry_run {
            tracing::warn!("{msg}");
        } else {
            bail!(msg);
        }
    }
    let spec = worker_spec(&a.job, &dir, worker, a.workers)?;
    let max = max_array_size(slurm, a.dry_run)?;
    let ranges = split_array(a.workers, max)?;
    // Rendered first: a bad option is refused as given before the campaign is asked.
    let scripts: Vec<(u64, String)> = ranges
        .iter()
        .map(|&r| Ok((r.1 - r.0 + 1, render_worker_script(&spec, r).map_err(refused)?)))
        .collect::<Result<_>>()?;
    match check_work_and_coordinator(&dir, slurm) {
        Ok(()) => {}
        // A dry run shows the script a submission would queue, and what would stop
        // it; a campaign that cannot be read stops it as it would a submission.
        Err(e) if a.dry_run && e.is::<WouldRefuse>() => {
            tracing::warn!("{e:#} (the script follows all the same: this is a dry run)")
        }
        Err(e) => return Err(e),
    }
    if a.dry_run {
        for (i, (n, script)) in scripts.iter().enumerate() {
            if scripts.len() > 1 {
                writeln!(out, "# ---- submission {} of {}: {n} workers ----", i + 1, scripts.len())?;
            }
            out.write_all(script.as_bytes())?;
        }
        return Ok(Vec::new());
    }
    std::fs::create_dir_all(&spec.log_dir).with_context(|| format!("cannot create {}", spec.log_dir.display()))?;
    submit_scripts(&dir, slurm, &scripts, spec.resources.time_limit, "submit", out)
}

/// Submits the scripts in order, recording each job as soon as sbatch gives its id
/// (through the coordinator if one serves the campaign). The campaign is reached
/// before each sbatch and held until its job is recorded, so that no job is
/// submitted that could not then be recorded; between jobs it is let go, so a
/// coordinator waiting to start waits for one sbatch at most.
pub(super) fn submit_scripts(
    dir: &Path,
    slurm: &dyn SlurmCommands,
    scripts: &[(u64, String)],
    time_limit: TimeLimit,
    by: &'static str,
    out: &mut dyn Write,
) -> Result<Vec<u64>> {
    let mut ids = Vec::new();
    // For a failure after some jobs went in: which (they are recorded).
    let listed = |ids: &[u64]| ids.iter().map(u64::to_string).collect::<Vec<_>>().join(", ");
    for (n, script) in scripts {
        let access = match CampaignAccess::for_folder(dir) {
            Ok(a) => a,
            Err(e) if ids.is_empty() => return Err(e),
            Err(e) => {
                return Err(e).context(format!(
                    "cannot reach the campaign after submitting job(s) {} (recorded); nothing more was submitted",
                    listed(&ids)
                ));
            }
        };
        let job = match slurm.submit(script) {
            Ok(j) => j,
            Err(e) if ids.is_empty() => return Err(anyhow::Error::new(e).context("sbatch failed")),
            Err(e) => {
                return Err(anyhow::Error::new(e))
                    .context(format!("sbatch failed after submitting job(s) {} (recorded)", listed(&ids)));
            }
        };
        access
            .record_job(&job_record(&job, "worker", *n, by, time_limit, script))
            .with_context(|| format!("job {} was submitted but could not be recorded", job.job_id))?;
        tracing::info!("submitted array job {} ({n} workers)", job.job_id);
        writeln!(out, "{}", job.job_id)?;
        ids.push(job.job_id);
    }
    Ok(ids)
}

/// `meander slurm coordinator`: returns the job id (none for a dry run).
pub fn coordinator(a: &CoordinatorArgs, slurm: &dyn SlurmCommands, out: &mut dyn Write) -> Result<Option<u64>> {
    let dir = campaign_dir(&a.dir)?;
    let exe = std::env::current_exe().context("cannot find the meander executable")?;
    let exe = exe.canonicalize().unwrap_or(exe);
    let time = a.walltime.limit()?;
    let mut spec = CoordinatorJobSpec::for_campaign(&dir, exe, time);
    let name = spec.resources.job_name.clone();
    spec.resources = job_resources(&name, time, &a.where_, a.cpus_per_task, a.signal_lead, &a.extra);
    spec.port = a.port;
    let script = render_coordinator_script(&spec).map_err(refused)?;
    // Reached before sbatch (and in a dry run, which a database that cannot be read
    // stops as it would a submission): when no coordinator serves the folder, this
    // holds its lock shared until the job is recorded, so the job, if it starts at
    // once, waits for that instead of the recording waiting for it.
    let access = CampaignAccess::for_folder(&dir)?;
    // Read once before sbatch, so that a job is never queued for a database that
    // cannot be read (nor then recorded in it).
    access.task_counts()?;
    if a.dry_run {
        drop(access);
        out.write_all(script.as_bytes())?;
        return Ok(None);
    }
    std::fs::create_dir_all(&spec.log_dir).with_context(|| format!("cannot create {}", spec.log_dir.display()))?;
    let job = slurm.submit(&script).context("sbatch failed")?;
    access
        .record_job(&job_record(&job, "coordinator", 1, "coordinator", time, &script))
        .with_context(|| format!("job {} was submitted but could not be recorded", job.job_id))?;
    tracing::info!(
        "submitted coordinator job {}; it writes {} when it starts",
        job.job_id,
        dir.join(folder::URL_FILE).display()
    );
    writeln!(out, "{}", job.job_id)?;
    Ok(Some(job.job_id))
}

#[cfg(test)]
mod tests {
    use super::super::tests::{campaign, job_args, record_running_coordinator};
    use super::*;
    use coordinator::access::runtime;
    use coordinator::queue;
    use slurm::fake::FakeSlurm;
    use sqlx::Connection;
    use std::time::Duration;

    #[test]
    fn submit_splits_over_max_array_size_and_records_every_job() {
        let dir = campaign("split");
        std::fs::write(dir.join(folder::URL_FILE), "http://127.0.0.1:1\n").expect("url");
        let fake = FakeSlurm { max_array_size: Some(3), ..Default::default() };
        record_running_coordinator(&dir, &fake);
        let args = SubmitArgs { job: job_args(&dir), workers: 7, dry_run: false };
        let mut out = Vec::new();
        let ids = submit(&args, &fake, &mut out).expect("submit");
        assert_eq!(ids, vec![100, 101, 102]);
        assert_eq!(String::from_utf8_lossy(&out), "100\n101\n102\n");
        let arrays: Vec<String> = fake
            .scripts
            .borrow()
            .iter()
            .map(|s| s.lines().find(|l| l.starts_with("#SBATCH --array=")).unwrap_or("").to_owned())
            .collect();
        assert_eq!(arrays, ["#SBATCH --array=0-2", "#SBATCH --array=0-2", "#SBATCH --array=0-0"]);
        let recorded = runtime()
            .expect("rt")
            .block_on(async {
                let mut c = queue::open_ro(&dir.join(queue::DB_FILE)).await?;
                queue::recorded_jobs(&mut c).await
            })
            .expect("recorded");
        let sizes: Vec<(u64, u64)> =
            recorded.iter().filter(|j| j.kind == "worker").map(|j| (j.job_id, j.array_size)).collect();
        assert_eq!(sizes, vec![(100, 3), (101, 3), (102, 1)]);
        assert!(dir.join("slurm-logs").is_dir(), "the log folder is made before sbatch");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn submit_errors_are_clear() {
        let fake = FakeSlurm { max_array_size: Some(1001), ..Default::default() };
        let nowhere = std::env::temp_dir().join("meander-slurm-unit-no-campaign");
        let args = SubmitArgs { job: job_args(&nowhere), workers: 1, dry_run: false };
        let e = format!("{:#}", submit(&args, &fake, &mut Vec::new()).expect_err("no campaign"));
        assert!(e.contains("no campaign in") && e.contains("meander init"), "{e}");

        let dir = campaign("errors");
        // An option that cannot go into a script is refused as given (status 2)
        // before the campaign is asked whether workers would find a coordinator.
        let mut bad_option = SubmitArgs { job: job_args(&dir), workers: 1, dry_run: false };
        bad_option.job.signal_lead = Duration::from_secs(600);
        let e = submit(&bad_option, &fake, &mut Vec::new()).expect_err("bad option");
        assert!(format!("{e:#}").contains("not shorter than the time limit"), "{e:#}");
        assert_eq!(host::refusal::exit_status(&e), host::refusal::USAGE);

        let args = SubmitArgs { job: job_args(&dir), workers: 1, dry_run: false };
        let e = format!("{:#}", submit(&args, &fake, &mut Vec::new()).expect_err("no url"));
        assert!(e.contains("coordinator.url is missing") && e.contains("meander serve --dir"), "{e}");
        assert!(e.contains("meander slurm coordinator"), "{e}");

        // A URL file a stopped coordinator left, and no coordinator job: refused.
        std::fs::write(dir.join(folder::URL_FILE), "http://127.0.0.1:1\n").expect("url");
        let e = format!("{:#}", submit(&args, &fake, &mut Vec::new()).expect_err("stale url"));
        assert!(e.contains("no coordinator answers at http://127.0.0.1:1"), "{e}");
        assert!(e.contains("no coordinator job of this campaign is queued or running"), "{e}");
        assert!(e.contains("meander slurm coordinator --dir") && e.contains("nothing was submitted"), "{e}");
        assert!(fake.scripts.borrow().is_empty());

        record_running_coordinator(&dir, &fake);
        *fake.fail_submit.borrow_mut() = true;
        let e = format!("{:#}", submit(&args, &fake, &mut Vec::new()).expect_err("sbatch fails"));
        assert!(e.contains("sbatch failed") && e.contains("QOSMaxSubmitJobPerUserLimit"), "{e}");

        // A dry run says what a submission would refuse, and prints the script.
        let dry = SubmitArgs { job: job_args(&dir), workers: 1, dry_run: true };
        let mut out = Vec::new();
        assert_eq!(submit(&dry, &fake, &mut out).expect("dry run"), Vec::<u64>::new());
        assert!(String::from_utf8_lossy(&out).starts_with("#!"), "{}", String::from_utf8_lossy(&out));

        let mut bad = SubmitArgs { job: job_args(&dir), workers: 1, dry_run: true };
        bad.job.signal_lead = Duration::from_secs(600);
        let e = format!("{:#}", submit(&bad, &fake, &mut Vec::new()).expect_err("lead too long"));
        assert!(e.contains("not shorter than the time limit"), "{e}");

        // A finished campaign: no work for worker jobs.
        *fake.fail_submit.borrow_mut() = false;
        runtime()
            .expect("rt")
            .block_on(async {
                let mut c = queue::open_rw(&dir.join(queue::DB_FILE), false, true).await?;
                sqlx::query("UPDATE tasks SET state = 'done'").execute(&mut c).await?;
                c.close().await?;
                anyhow::Ok(())
            })
            .expect("mark done");
        let e = format!("{:#}", submit(&args, &fake, &mut Vec::new()).expect_err("done"));
        assert!(e.contains("no task of this campaign is queued or running (3 done, 0 failed)"), "{e}");
        assert!(fake.scripts.borrow().is_empty());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
