//! `meander slurm submit | coordinator | autoscale | cancel`: workers (and the
//! coordinator) as SLURM jobs, recorded in the campaign database (table `slurm_jobs`,
//! migration 0100) so that `meander status` shows them, the autoscaler counts them
//! and `cancel` finds them.
//!
//! This module holds the clap definitions and what the subcommands share; each
//! subcommand is a module of its own. Everything that talks to SLURM goes through
//! [`slurm::SlurmCommands`], so the commands are tested with [`slurm::fake`]; the
//! autoscaler's decisions are the `slurm` crate's pure state machine.

mod autoscale;
mod cancel;
mod submit;

use anyhow::{Context, Result};
use coordinator::{folder, queue};
use host::refuse;
use schemas::duration;
use schemas::{RecordedJob, SlurmJobRecord};
use slurm::{JobResources, QueueEntry, SlurmCli, SlurmCommands, TimeLimit, WorkerJobSpec, shell_escape};
use std::path::{Path, PathBuf};
use std::time::Duration;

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
    /// Submit (or print) a job that runs the coordinator (`meander serve`) itself. Its
    /// walltime should outlive the campaign.
    Coordinator(CoordinatorArgs),
    /// Keep up to N worker jobs queued while tasks remain; stop when the campaign is done.
    Autoscale(AutoscaleArgs),
    /// Cancel (scancel) the campaign's recorded jobs that are still pending or running,
    /// and say which: the worker jobs first (they checkpoint and release their tasks),
    /// then, once those have ended, the coordinator's.
    Cancel(cancel::CancelArgs),
}

impl SlurmCommand {
    /// The name this process gives itself in log lines.
    pub fn process_name(&self) -> &'static str {
        match self {
            SlurmCommand::Submit(_) => "slurm submit",
            SlurmCommand::Coordinator(_) => "slurm coordinator",
            SlurmCommand::Autoscale(_) => "slurm autoscale",
            SlurmCommand::Cancel(_) => "slurm cancel",
        }
    }
}

/// A job's time limit: `--walltime`, or the deprecated `--time`.
#[derive(clap::Args, Debug, Clone)]
pub struct Walltime {
    /// Time limit of each job: 90m, 12h, 2d, or SLURM's D-HH:MM:SS, HH:MM:SS or MM:SS
    /// (a bare number is seconds, as in every meander duration); the sbatch script
    /// says it as `--time`.
    #[arg(long, required_unless_present = "time", value_parser = TimeLimit::parse_walltime)]
    pub walltime: Option<TimeLimit>,
    /// The deprecated spelling of --walltime, read as sbatch reads its --time (a bare
    /// number is minutes).
    #[arg(long, hide = true, conflicts_with = "walltime", value_parser = TimeLimit::parse)]
    pub time: Option<TimeLimit>,
}

impl Walltime {
    /// The time limit given.
    pub fn limit(&self) -> Result<TimeLimit> {
        match self.walltime.or(self.time) {
            Some(t) => Ok(t),
            None => refuse!("--walltime is required (e.g. --walltime 12h)"),
        }
    }

    /// Says that `--time` is deprecated, if it was used.
    fn warn_if_deprecated(&self) {
        if self.time.is_some() {
            tracing::warn!(
                "--time for a walltime is deprecated and goes in the next release: use --walltime, which reads a \
                 bare number as seconds (--time reads it as minutes, as sbatch does; its other forms mean the same)"
            );
        }
    }
}

/// The default `--signal-lead`.
const DEFAULT_SIGNAL_LEAD: &str = "300";

/// A `--signal-lead` in whole seconds (rounded up), as `#SBATCH --signal` takes it.
fn lead_seconds(lead: Duration) -> u32 {
    u32::try_from(lead.as_secs() + u64::from(lead.subsec_nanos() > 0)).unwrap_or(u32::MAX)
}

/// What a worker job asks SLURM for (shared by `submit` and `autoscale`).
#[derive(clap::Args, Debug, Clone)]
pub struct WorkerJobArgs {
    /// The campaign folder (made by `meander init`).
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    #[command(flatten)]
    pub walltime: Walltime,
    /// CPUs per worker job (the worker runs that many simulation threads).
    #[arg(long)]
    pub cpus_per_task: u32,
    /// At most this many elements of one array run at once (`--array=0-N%K`).
    #[arg(long)]
    pub throttle: Option<u32>,
    #[command(flatten)]
    pub where_: Placement,
    /// How long before the time limit the worker is told (USR1) to checkpoint, release
    /// its task and exit (a duration: 300, 5m; SLURM may signal up to a minute earlier).
    #[arg(long, default_value = DEFAULT_SIGNAL_LEAD, value_parser = duration::parse)]
    pub signal_lead: Duration,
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
    /// How many workers (array elements) in all. (`--jobs` is its deprecated spelling.)
    #[arg(short, long)]
    pub workers: u64,
    /// Print the sbatch script(s) and submit nothing.
    #[arg(long)]
    pub dry_run: bool,
}

#[derive(clap::Args, Debug)]
pub struct CoordinatorArgs {
    /// The campaign folder (made by `meander init`).
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    #[command(flatten)]
    pub walltime: Walltime,
    #[command(flatten)]
    pub where_: Placement,
    #[arg(long, default_value_t = 1)]
    pub cpus_per_task: u32,
    /// The port to listen on (0: any free port; the URL goes to D/coordinator.url).
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    /// How long before the time limit the coordinator is told (TERM) to stop (a duration).
    #[arg(long, default_value = DEFAULT_SIGNAL_LEAD, value_parser = duration::parse)]
    pub signal_lead: Duration,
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
    /// (`--max-jobs` is its deprecated spelling.)
    #[arg(short, long)]
    pub workers: u64,
    /// How often to look at the campaign and the queue (a duration).
    #[arg(long, default_value = "30s", value_parser = duration::parse)]
    pub interval: Duration,
    /// At most this many sbatch calls per minute.
    #[arg(long, default_value_t = 4)]
    pub max_submit_rate: u32,
    /// The longest back-off after failed submissions (or worker jobs that failed; a
    /// duration).
    #[arg(long, default_value = "30m", value_parser = duration::parse)]
    pub max_backoff: Duration,
}

pub fn run(a: SlurmArgs) -> Result<()> {
    let cli = SlurmCli::new();
    let stdout = &mut crate::output::Stdout;
    match a.command {
        SlurmCommand::Submit(s) => {
            s.job.walltime.warn_if_deprecated();
            submit::submit(&s, &cli, stdout).map(|_| ())
        }
        SlurmCommand::Coordinator(c) => {
            c.walltime.warn_if_deprecated();
            submit::coordinator(&c, &cli, stdout).map(|_| ())
        }
        SlurmCommand::Autoscale(s) => {
            s.job.walltime.warn_if_deprecated();
            autoscale::autoscale(&s, &cli)
        }
        SlurmCommand::Cancel(c) => cancel::cancel(&c, &cli, stdout),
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
    signal_lead: Duration,
    extra: &[String],
) -> JobResources {
    JobResources {
        partition: where_.partition.clone(),
        account: where_.account.clone(),
        mem: where_.mem.clone(),
        cpus_per_task,
        signal_lead_seconds: lead_seconds(signal_lead),
        extra_sbatch_lines: extra_lines(extra),
        ..JobResources::new(name, time)
    }
}

/// The worker job spec for `total` workers of campaign `dir` (absolute).
fn worker_spec(job: &WorkerJobArgs, dir: &Path, worker: PathBuf, total: u64) -> Result<WorkerJobSpec> {
    let time = job.walltime.limit()?;
    let mut spec = WorkerJobSpec::for_campaign(dir, worker, time, total);
    spec.throttle = job.throttle;
    spec.resources = job_resources(&job.job_name, time, &job.where_, job.cpus_per_task, job.signal_lead, &job.extra);
    Ok(spec)
}

/// The cluster's MaxArraySize; a dry run without SLURM assumes SLURM's default.
fn max_array_size(slurm: &dyn SlurmCommands, dry_run: bool) -> Result<u64> {
    match slurm.scontrol_show_config() {
        Ok(cfg) => Ok(cfg.max_array_size()?),
        Err(e) if dry_run => {
            tracing::warn!(
                "cannot read MaxArraySize ({e}); assuming SLURM's default {}",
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
            walltime: Walltime { walltime: Some("00:10:00".parse().expect("time")), time: None },
            cpus_per_task: 2,
            throttle: None,
            where_: Placement::default(),
            signal_lead: Duration::from_secs(60),
            job_name: "meander-worker".into(),
            worker: Some(PathBuf::from("/bin/true")),
            extra: Vec::new(),
        }
    }
}
