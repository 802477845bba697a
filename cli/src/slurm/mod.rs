//! `meander slurm submit | coordinator | autoscale`: workers (and the coordinator) as
//! SLURM jobs, recorded in the campaign database (table `slurm_jobs`, migration 0100)
//! so that `meander status` shows them and the autoscaler counts them.
//!
//! This module holds the clap definitions and what the subcommands share; each
//! subcommand is a module of its own. Everything that talks to SLURM goes through
//! [`slurm::SlurmCommands`], so the commands are tested with [`slurm::fake`]; the
//! autoscaler's decisions are the `slurm` crate's pure state machine.

mod autoscale;
mod submit;

use anyhow::{Context, Result};
use coordinator::{folder, queue};
use schemas::{RecordedJob, SlurmJobRecord};
use slurm::{JobResources, QueueEntry, SlurmCli, SlurmCommands, TimeLimit, WorkerJobSpec, shell_escape};
use std::path::{Path, PathBuf};

/// The worker binary's file name, looked for next to `meander`.
pub const WORKER_BIN: &str = "meander-worker";

#[derive(clap::Args, Debug)]
pub struct SlurmArgs {
    #[command(subcommand)]
    pub command: SlurmCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum SlurmCommand {
    /// Submit worker array jobs for a campaign (sbatch), recording their ids.
    Submit(SubmitArgs),
    /// Submit (or print) a job that runs the coordinator (`meander serve`) itself.
    Coordinator(CoordinatorArgs),
    /// Keep up to K worker jobs queued while tasks remain; stop when the campaign is done.
    Autoscale(AutoscaleArgs),
}

/// What a worker job asks SLURM for (shared by `submit` and `autoscale`).
#[derive(clap::Args, Debug, Clone)]
pub struct WorkerJobArgs {
    /// The campaign folder (made by `meander init`).
    #[arg(long)]
    pub dir: PathBuf,
    /// Time limit of each worker job (HH:MM:SS, D-HH:MM:SS, MM:SS or minutes).
    #[arg(long)]
    pub time: TimeLimit,
    /// CPUs per worker job (the worker runs that many simulation threads).
    #[arg(long)]
    pub cpus_per_task: u32,
    /// At most this many elements of one array run at once (`--array=0-N%K`).
    #[arg(long)]
    pub throttle: Option<u32>,
    #[command(flatten)]
    pub where_: Placement,
    /// Seconds before the time limit at which the worker is told (USR1) to checkpoint,
    /// release its task and exit (SLURM may signal up to a minute earlier).
    #[arg(long, default_value_t = slurm::script::DEFAULT_SIGNAL_LEAD_SECONDS)]
    pub signal_lead: u32,
    /// `--job-name` of the worker jobs.
    #[arg(long, default_value = "meander-worker")]
    pub job_name: String,
    /// The meander-worker binary as the compute nodes see it (default: the one next to
    /// this meander).
    #[arg(long)]
    pub worker: Option<PathBuf>,
    /// More sbatch options, after `--` (e.g. `-- --qos=long --constraint=avx2`).
    #[arg(last = true)]
    pub extra: Vec<String>,
}

/// Where a job runs and what it may use.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct Placement {
    /// `--partition` of the job(s).
    #[arg(long)]
    pub partition: Option<String>,
    /// `--account` to charge.
    #[arg(long)]
    pub account: Option<String>,
    /// Memory per job, e.g. 4G or 500M.
    #[arg(long)]
    pub mem: Option<String>,
}

#[derive(clap::Args, Debug)]
pub struct SubmitArgs {
    #[command(flatten)]
    pub job: WorkerJobArgs,
    /// How many workers (array elements) in all.
    #[arg(long)]
    pub jobs: u64,
    /// Print the sbatch script(s) and submit nothing.
    #[arg(long)]
    pub dry_run: bool,
}

#[derive(clap::Args, Debug)]
pub struct CoordinatorArgs {
    /// The campaign folder (made by `meander init`).
    #[arg(long)]
    pub dir: PathBuf,
    /// Time limit of the coordinator job: it should outlive the campaign.
    #[arg(long)]
    pub time: TimeLimit,
    #[command(flatten)]
    pub where_: Placement,
    #[arg(long, default_value_t = 1)]
    pub cpus_per_task: u32,
    /// The port to listen on (0: any free port; the URL goes to D/coordinator.url).
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    /// Seconds before the time limit at which the coordinator is told (TERM) to stop.
    #[arg(long, default_value_t = slurm::script::DEFAULT_SIGNAL_LEAD_SECONDS)]
    pub signal_lead: u32,
    /// Print the sbatch script and submit nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// More sbatch options, after `--`.
    #[arg(last = true)]
    pub extra: Vec<String>,
}

#[derive(clap::Args, Debug)]
pub struct AutoscaleArgs {
    #[command(flatten)]
    pub job: WorkerJobArgs,
    /// At most this many worker jobs (array elements) queued or running at once.
    #[arg(long)]
    pub max_jobs: u64,
    /// How often to look at the campaign and the queue.
    #[arg(long, default_value = "30s")]
    pub interval: String,
    /// At most this many sbatch calls per minute.
    #[arg(long, default_value_t = 4)]
    pub max_submit_rate: u32,
    /// The longest back-off after failed submissions (or worker jobs that failed).
    #[arg(long, default_value = "30m")]
    pub max_backoff: String,
}

pub fn run(a: SlurmArgs) -> Result<()> {
    let cli = SlurmCli::new();
    let stdout = &mut crate::output::Stdout;
    match a.command {
        SlurmCommand::Submit(s) => submit::submit(&s, &cli, stdout).map(|_| ()),
        SlurmCommand::Coordinator(c) => submit::coordinator(&c, &cli, stdout).map(|_| ()),
        SlurmCommand::Autoscale(s) => autoscale::autoscale(&s, &cli),
    }
}

/// The campaign folder as an absolute path (compute nodes do not share our cwd).
fn campaign_dir(dir: &Path) -> Result<PathBuf> {
    queue::require_campaign(dir)?;
    dir.canonicalize().with_context(|| format!("cannot resolve {}", dir.display()))
}

/// `meander-worker` next to the running `meander`, as an absolute path.
fn default_worker() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot find the meander executable")?;
    let exe = exe.canonicalize().unwrap_or(exe);
    Ok(exe.with_file_name(WORKER_BIN))
}

fn absolute(p: &Path) -> Result<PathBuf> {
    if p.is_absolute() { Ok(p.to_path_buf()) } else { Ok(std::env::current_dir()?.join(p)) }
}

/// `-- --qos long --constraint=avx2 '--comment=a b'` -> `--qos long`,
/// `--constraint=avx2`, `--comment='a b'`: a word that is not an option is the value of
/// the option before it. Values are quoted as the named options' are (sbatch reads an
/// `#SBATCH` line's words as a shell would: unquoted, `a b` would be two).
fn extra_lines(extra: &[String]) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for word in extra {
        match lines.last_mut() {
            Some(last) if !word.starts_with('-') => {
                last.push(' ');
                last.push_str(&shell_escape(word));
            }
            _ => lines.push(match word.split_once('=') {
                Some((name, value)) if word.starts_with("--") => format!("{name}={}", shell_escape(value)),
                _ => word.clone(),
            }),
        }
    }
    lines
}

/// The `#SBATCH` resources both kinds of job take from the command line.
fn job_resources(
    name: &str,
    time: TimeLimit,
    where_: &Placement,
    cpus_per_task: u32,
    signal_lead: u32,
    extra: &[String],
) -> JobResources {
    JobResources {
        partition: where_.partition.clone(),
        account: where_.account.clone(),
        mem: where_.mem.clone(),
        cpus_per_task,
        signal_lead_seconds: signal_lead,
        extra_sbatch_lines: extra_lines(extra),
        ..JobResources::new(name, time)
    }
}

/// The worker job spec for `total` workers of campaign `dir` (absolute).
fn worker_spec(job: &WorkerJobArgs, dir: &Path, worker: PathBuf, total: u64) -> WorkerJobSpec {
    let mut spec = WorkerJobSpec::for_campaign(dir, worker, job.time, total);
    spec.throttle = job.throttle;
    spec.resources =
        job_resources(&job.job_name, job.time, &job.where_, job.cpus_per_task, job.signal_lead, &job.extra);
    spec
}

/// The cluster's MaxArraySize; a dry run without SLURM assumes SLURM's default.
fn max_array_size(slurm: &dyn SlurmCommands, dry_run: bool) -> Result<u64> {
    match slurm.scontrol_show_config() {
        Ok(cfg) => Ok(cfg.max_array_size()?),
        Err(e) if dry_run => {
            eprintln!(
                "meander slurm: cannot read MaxArraySize ({e}); assuming SLURM's default {}",
                slurm::config::DEFAULT_MAX_ARRAY_SIZE
            );
            Ok(slurm::config::DEFAULT_MAX_ARRAY_SIZE)
        }
        Err(e) => Err(anyhow::Error::new(e).context("cannot read the cluster's MaxArraySize")),
    }
}

/// The record of a job just submitted.
fn job_record(
    job: &slurm::SubmittedJob,
    kind: &str,
    array_size: u64,
    by: &str,
    time_limit: TimeLimit,
    script: &str,
) -> SlurmJobRecord {
    SlurmJobRecord {
        job_id: job.job_id,
        kind: kind.to_string(),
        array_size,
        submitted_by: by.to_string(),
        time_limit: time_limit.to_sbatch(),
        cluster: job.cluster.clone(),
        script: script.to_string(),
    }
}

/// The recorded coordinator job that is queued or running, if one is (its URL file may
/// not be written yet, or still be an earlier coordinator's).
fn active_coordinator_job(recorded: &[RecordedJob], slurm: &dyn SlurmCommands) -> Option<QueueEntry> {
    let ids: Vec<u64> = recorded.iter().filter(|j| j.kind == "coordinator").map(|j| j.job_id).collect();
    if ids.is_empty() {
        return None;
    }
    slurm.squeue(&ids).ok()?.into_iter().find(|q| q.state.is_active())
}

/// Why worker jobs would find no coordinator: `None` if one answers at the folder's
/// URL or a recorded coordinator job is queued or running (it writes its URL when it
/// starts). Reached through `for_folder` even without a URL file: a coordinator job
/// that has just started holds the folder's lock before it writes its URL.
/// The error is why not; `Ok(Some(job))` is a coordinator job not serving yet.
fn coordinator_for_workers(
    dir: &Path,
    serving: bool,
    recorded: &[RecordedJob],
    slurm: &dyn SlurmCommands,
) -> Result<Option<QueueEntry>, String> {
    if serving {
        return Ok(None);
    }
    let url_file = dir.join(folder::URL_FILE);
    if let Some(job) = active_coordinator_job(recorded, slurm) {
        return Ok(Some(job));
    }
    Err(match std::fs::read_to_string(&url_file) {
        Ok(u) if !u.trim().is_empty() => format!(
            "no coordinator answers at {} (in {}, left by a coordinator that stopped) and no coordinator job of \
             this campaign is queued or running",
            u.trim(),
            url_file.display()
        ),
        _ => format!("{} is missing: no coordinator is serving this campaign", url_file.display()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use coordinator::access::{CampaignAccess, runtime};
    use slurm::SubmittedJob;
    use slurm::fake::{FakeSlurm, queue_entry as entry};

    #[test]
    fn extra_sbatch_words_join_their_option() {
        let words: Vec<String> =
            ["--qos", "long", "--constraint=avx2", "-C", "a b", "--comment=a b", "--comment=it's", "--x=$HOME"]
                .map(String::from)
                .into();
        // Quoted as the named options are: unquoted, sbatch reads `a b` as two words.
        assert_eq!(
            extra_lines(&words),
            vec![
                "--qos long",
                "--constraint=avx2",
                "-C 'a b'",
                "--comment='a b'",
                "--comment='it'\\''s'",
                "--x='$HOME'"
            ]
        );
    }

    #[test]
    fn a_queued_or_running_coordinator_job_is_found() {
        let fake = FakeSlurm::default();
        let recorded = [
            RecordedJob { job_id: 100, kind: "worker".into(), array_size: 3 },
            RecordedJob { job_id: 102, kind: "coordinator".into(), array_size: 1 },
        ];
        *fake.queue.borrow_mut() = vec![entry("100_0", "RUNNING"), entry("102", "COMPLETED")];
        assert!(active_coordinator_job(&recorded, &fake).is_none());
        *fake.queue.borrow_mut() = vec![entry("100_0", "RUNNING"), entry("102", "PENDING")];
        assert!(active_coordinator_job(&recorded, &fake).is_some());
    }

    // The command paths against a real campaign database and the fake SLURM.

    pub(super) fn campaign(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("meander-slurm-unit-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let spec = schemas::CampaignSpec::from_toml(
            "name = \"unit\"\nrule = \"wall-follow\"\ntime = 10.0\nbox = \"infinite\"\n[grid]\ndensity = [0.1]\nradius = [1.0]\nseeds = 3\n[run]\ntracers_per_task = 1\n",
        )
        .expect("spec");
        runtime().expect("rt").block_on(coordinator::campaign::init(&spec, &dir, false)).expect("init");
        dir
    }

    /// Records coordinator job 99 of `dir`, running as `fake` has it (its URL not
    /// written yet).
    pub(super) fn record_running_coordinator(dir: &Path, fake: &FakeSlurm) {
        let job = SubmittedJob { job_id: 99, cluster: None };
        let limit = "01:00:00".parse().expect("time");
        let record = job_record(&job, "coordinator", 1, "coordinator", limit, "#!/bin/bash\n");
        CampaignAccess::for_folder(dir).expect("access").record_job(&record).expect("record");
        fake.queue.borrow_mut().push(entry("99", "RUNNING"));
    }

    pub(super) fn job_args(dir: &Path) -> WorkerJobArgs {
        WorkerJobArgs {
            dir: dir.to_path_buf(),
            time: "00:10:00".parse().expect("time"),
            cpus_per_task: 2,
            throttle: None,
            where_: Placement::default(),
            signal_lead: 60,
            job_name: "meander-worker".into(),
            worker: Some(PathBuf::from("/bin/true")),
            extra: Vec::new(),
        }
    }
}
