//! `meander slurm submit | coordinator | autoscale`: workers (and the coordinator) as
//! SLURM jobs, recorded in the campaign database (table `slurm_jobs`, migration 0100)
//! so that `meander status` shows them and the autoscaler counts them.
//!
//! Everything that talks to SLURM goes through [`slurm::SlurmCommands`], so the
//! commands are tested with a fake; the autoscaler's decisions are a pure state
//! machine ([`Autoscaler`]) fed with observations.

use anyhow::{Context, Result, bail};
use coordinator::access::CampaignAccess;
use coordinator::{folder, queue};
use host::{refuse, refused};
use schemas::{RecordedJob, SlurmJobRecord, SlurmJobStatus};
use slurm::{
    ArrayPart, CoordinatorJobSpec, JobResources, JobState, QueueEntry, SlurmCli, SlurmCommands, TimeLimit,
    WorkerJobSpec, render_coordinator_script, render_worker_script, shell_escape, split_array,
};
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::io::Write;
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
        SlurmCommand::Submit(s) => submit(&s, &cli, stdout).map(|_| ()),
        SlurmCommand::Coordinator(c) => coordinator(&c, &cli, stdout).map(|_| ()),
        SlurmCommand::Autoscale(s) => autoscale(&s, &cli),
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
            eprintln!(
                "meander slurm: coordinator job {} is {} and has not served yet; worker jobs wait up to {} s for a \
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
         {d} --time ...` (workers submitted while it is queued wait for it) or `meander serve --dir {d} --bind \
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
    if a.jobs == 0 {
        refuse!("--jobs: at least 1");
    }
    if a.jobs > MAX_JOBS {
        refuse!("--jobs {}: at most {MAX_JOBS} per submission (each job runs tasks until none is left)", a.jobs);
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
            eprintln!("meander slurm: warning: {msg}");
        } else {
            bail!(msg);
        }
    }
    let spec = worker_spec(&a.job, &dir, worker, a.jobs);
    let max = max_array_size(slurm, a.dry_run)?;
    let ranges = split_array(a.jobs, max)?;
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
            eprintln!("meander slurm: warning: {e:#} (the script follows all the same: this is a dry run)")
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
    submit_scripts(&dir, slurm, &scripts, a.job.time, "submit", out)
}

/// Submits the scripts in order, recording each job as soon as sbatch gives its id
/// (through the coordinator if one serves the campaign). The campaign is reached
/// before each sbatch and held until its job is recorded, so that no job is
/// submitted that could not then be recorded; between jobs it is let go, so a
/// coordinator waiting to start waits for one sbatch at most.
fn submit_scripts(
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
        eprintln!("meander slurm: submitted array job {} ({n} workers)", job.job_id);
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
    let mut spec = CoordinatorJobSpec::for_campaign(&dir, exe, a.time);
    let name = spec.resources.job_name.clone();
    spec.resources = job_resources(&name, a.time, &a.where_, a.cpus_per_task, a.signal_lead, &a.extra);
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
        .record_job(&job_record(&job, "coordinator", 1, "coordinator", a.time, &script))
        .with_context(|| format!("job {} was submitted but could not be recorded", job.job_id))?;
    eprintln!(
        "meander slurm: submitted coordinator job {}; it writes {} when it starts",
        job.job_id,
        dir.join(folder::URL_FILE).display()
    );
    writeln!(out, "{}", job.job_id)?;
    Ok(Some(job.job_id))
}

// ---------------------------------------------------------------------------------
// Status: the campaign's jobs as SLURM sees them.

/// The recorded jobs' states, element by element; the error is why squeue could not
/// be asked (the states are then `UNKNOWN`).
pub fn job_states(recorded: &[RecordedJob], slurm: &dyn SlurmCommands) -> (Vec<SlurmJobStatus>, Option<String>) {
    let ids: Vec<u64> = recorded.iter().map(|j| j.job_id).collect();
    let (entries, err) = match slurm.squeue(&ids) {
        Ok(e) => (e, None),
        Err(e) => (Vec::new(), Some(e.to_string())),
    };
    let mut out = Vec::new();
    for j in recorded {
        let mine: Vec<&QueueEntry> = entries.iter().filter(|q| q.job.job_id == j.job_id).collect();
        if mine.is_empty() {
            let state = if err.is_some() { "UNKNOWN" } else { "ENDED" };
            out.push(SlurmJobStatus { job_id: j.job_id.to_string(), state: state.into(), kind: j.kind.clone() });
        }
        for q in mine {
            out.push(SlurmJobStatus { job_id: q.job.to_string(), state: q.state.to_string(), kind: j.kind.clone() });
        }
    }
    (out, err)
}

/// For `meander status`: the campaign's SLURM jobs, or `None` if it has none.
pub fn status_section(recorded: &[RecordedJob]) -> Option<(Vec<SlurmJobStatus>, Option<String>)> {
    if recorded.is_empty() {
        return None;
    }
    Some(job_states(recorded, &SlurmCli::new()))
}

/// The table lines of the status section.
pub fn status_lines(jobs: &[SlurmJobStatus], err: Option<&str>) -> Vec<String> {
    let mut by_state: BTreeMap<&str, u64> = BTreeMap::new();
    for j in jobs {
        *by_state.entry(j.state.as_str()).or_default() += 1;
    }
    let summary: Vec<String> = by_state.iter().map(|(s, n)| format!("{n} {s}")).collect();
    let mut lines = vec![format!("SLURM jobs: {}", summary.join(", "))];
    if let Some(e) = err {
        lines.push(format!("  (squeue failed: {e})"));
    }
    for j in jobs {
        lines.push(format!("  {:<20} {:<12} {}", j.job_id, j.state, j.kind));
    }
    lines
}

// ---------------------------------------------------------------------------------
// Autoscaling: a pure state machine, and the loop that feeds it.

/// The autoscaler's limits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AutoscalePolicy {
    /// At most this many worker jobs (array elements) active at once.
    pub max_jobs: u64,
    /// At most this many submissions in any 60 s.
    pub max_submissions_per_minute: u32,
    /// At most this many workers in one submission (the cluster's MaxArraySize).
    pub max_array_size: u64,
    /// The first back-off after a failure; it doubles with each further failure.
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
}

/// What the autoscaler sees at one look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Observation {
    pub now_ms: u64,
    /// Tasks waiting for a worker.
    pub queued_tasks: u64,
    /// Tasks leased to a worker.
    pub running_tasks: u64,
    /// Worker array elements pending, running or otherwise alive.
    pub active_workers: u64,
    /// Worker elements seen in a failed state (FAILED, NODE_FAIL, ...) since the last look.
    pub newly_failed_workers: u64,
}

/// Why the autoscaler waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitReason {
    /// As many workers are active as are useful (or allowed).
    Enough,
    /// The submission rate limit is reached.
    RateLimited,
    /// Backing off after failures, until this time (ms).
    BackingOff { until_ms: u64 },
    /// Workers are needed, but no coordinator serves the campaign and no coordinator
    /// job is queued or running: worker jobs would only fail.
    NoCoordinator,
}

impl Decision {
    /// The decision in words, for the autoscaler's log (`now_ms`: for how long a
    /// back-off lasts).
    pub fn describe(&self, now_ms: u64) -> String {
        match self {
            Decision::Finished => "no task queued or running: stopping".into(),
            Decision::Submit { workers: 1 } => "submitting 1 worker".into(),
            Decision::Submit { workers } => format!("submitting {workers} workers"),
            Decision::Wait(WaitReason::Enough) => "enough workers for the tasks left (or --max-jobs); waiting".into(),
            Decision::Wait(WaitReason::RateLimited) => "--max-submit-rate reached; waiting".into(),
            Decision::Wait(WaitReason::BackingOff { until_ms }) => format!(
                "backing off after failed submissions or worker jobs, {} s more",
                until_ms.saturating_sub(now_ms).div_ceil(1000)
            ),
            Decision::Wait(WaitReason::NoCoordinator) => {
                "no coordinator serves the campaign; waiting for one before submitting".into()
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// No task is queued or running: the campaign is done.
    Finished,
    Wait(WaitReason),
    /// Submit one array of this many workers, then report with
    /// [`Autoscaler::submitted`].
    Submit {
        workers: u64,
    },
}

/// HyperQueue-autoalloc-like: keep `min(max_jobs, queued + running)` workers active,
/// submit at most `max_submissions_per_minute` arrays a minute, back off exponentially
/// after failed submissions and after worker jobs that failed.
#[derive(Debug, Clone)]
pub struct Autoscaler {
    policy: AutoscalePolicy,
    recent: VecDeque<u64>,
    consecutive_failures: u32,
    blocked_until_ms: u64,
}

impl Autoscaler {
    pub fn new(policy: AutoscalePolicy) -> Self {
        Self { policy, recent: VecDeque::new(), consecutive_failures: 0, blocked_until_ms: 0 }
    }

    pub fn consecutive_failures(&self) -> u32 {
        self.consecutive_failures
    }

    fn fail(&mut self, now_ms: u64, count: u64) {
        self.consecutive_failures = self.consecutive_failures.saturating_add(count.min(64) as u32);
        let shift = (self.consecutive_failures - 1).min(32);
        let delay = self.policy.backoff_initial_ms.saturating_mul(1u64 << shift).min(self.policy.backoff_max_ms);
        self.blocked_until_ms = self.blocked_until_ms.max(now_ms.saturating_add(delay));
    }

    /// What to do now.
    pub fn decide(&mut self, obs: &Observation) -> Decision {
        let remaining = obs.queued_tasks + obs.running_tasks;
        if remaining == 0 {
            return Decision::Finished;
        }
        if obs.newly_failed_workers > 0 {
            self.fail(obs.now_ms, obs.newly_failed_workers);
        }
        if obs.now_ms < self.blocked_until_ms {
            return Decision::Wait(WaitReason::BackingOff { until_ms: self.blocked_until_ms });
        }
        let target = self.policy.max_jobs.min(remaining);
        if obs.active_workers >= target {
            return Decision::Wait(WaitReason::Enough);
        }
        while self.recent.front().is_some_and(|&t| t + 60_000 <= obs.now_ms) {
            self.recent.pop_front();
        }
        if self.recent.len() >= self.policy.max_submissions_per_minute as usize {
            return Decision::Wait(WaitReason::RateLimited);
        }
        let workers = (target - obs.active_workers).min(self.policy.max_array_size.max(1));
        Decision::Submit { workers }
    }

    /// The outcome of the submission [`Autoscaler::decide`] asked for.
    pub fn submitted(&mut self, now_ms: u64, ok: bool) {
        self.recent.push_back(now_ms);
        if ok {
            self.consecutive_failures = 0;
        } else {
            self.fail(now_ms, 1);
        }
    }
}

/// How many array elements a queue record stands for.
fn elements(q: &QueueEntry) -> u64 {
    match &q.job.array {
        ArrayPart::Whole | ArrayPart::Task(_) => 1,
        ArrayPart::Pending { ranges, .. } => ranges.iter().map(|(a, b)| b - a + 1).sum(),
    }
}

fn failed_state(s: &JobState) -> bool {
    matches!(s, JobState::Failed | JobState::NodeFail | JobState::OutOfMemory)
        || matches!(s, JobState::Unknown(x) if x == "BOOT_FAIL")
}

/// Active worker elements, and failed ones not seen before (remembered in `seen_failed`).
pub fn count_workers(entries: &[QueueEntry], seen_failed: &mut HashSet<String>) -> (u64, u64) {
    let mut active = 0;
    let mut failed = 0;
    for q in entries {
        if q.state.is_active() {
            active += elements(q);
        } else if failed_state(&q.state) && seen_failed.insert(q.job.to_string()) {
            failed += 1;
        }
    }
    (active, failed)
}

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
            eprintln!("meander slurm autoscale: submission failed ({} in a row): {e:#}", scaler.consecutive_failures());
        }
    }
    eprintln!(
        "meander slurm autoscale: {} queued, {} running task(s); {active} active worker job(s): {}",
        tasks.queued,
        tasks.running,
        decision.describe(queue::now_ms())
    );
    if let Some(why) = no_coordinator {
        eprintln!(
            "meander slurm autoscale: {why}: start `meander slurm coordinator --dir {d} --time ...` or `meander serve \
             --dir {d}`",
            d = dir.display()
        );
    }
    Ok(decision)
}

fn autoscale(a: &AutoscaleArgs, slurm: &dyn SlurmCommands) -> Result<()> {
    if a.max_jobs == 0 {
        refuse!("--max-jobs: at least 1");
    }
    if a.max_submit_rate == 0 {
        refuse!("--max-submit-rate: at least 1");
    }
    let interval = schemas::duration::parse_ms(&a.interval).map_err(|e| refused(format!("--interval: {e}")))?;
    let max_backoff =
        schemas::duration::parse_ms(&a.max_backoff).map_err(|e| refused(format!("--max-backoff: {e}")))?;
    let dir = campaign_dir(&a.job.dir)?;
    let worker = match &a.job.worker {
        Some(w) => absolute(w)?,
        None => default_worker()?,
    };
    if !worker.exists() {
        bail!("{} does not exist: build it or give --worker PATH", worker.display());
    }
    let spec = worker_spec(&a.job, &dir, worker, 1);
    render_worker_script(&spec, (0, 0)).map_err(refused)?; // refuse bad options before looping
    std::fs::create_dir_all(&spec.log_dir).with_context(|| format!("cannot create {}", spec.log_dir.display()))?;
    let max = max_array_size(slurm, false)?;
    let mut scaler = Autoscaler::new(AutoscalePolicy {
        max_jobs: a.max_jobs,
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
            Err(e) => eprintln!("meander slurm autoscale: {e:#}"),
        }
        std::thread::sleep(Duration::from_millis(interval));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use coordinator::access::runtime;
    use slurm::{CommandError, JobInfo, JobRef, SacctEntry, SlurmConfig, SubmittedJob};
    use sqlx::Connection;
    use std::cell::RefCell;

    /// A fake SLURM: records scripts, hands out ids from 100, and answers squeue with
    /// the states it is given.
    #[derive(Default)]
    struct FakeSlurm {
        max_array_size: Option<u64>,
        scripts: RefCell<Vec<String>>,
        queue: RefCell<Vec<QueueEntry>>,
        fail_submit: RefCell<bool>,
    }

    impl SlurmCommands for FakeSlurm {
        fn submit(&self, script: &str) -> Result<SubmittedJob, CommandError> {
            if *self.fail_submit.borrow() {
                return Err(CommandError::Failed {
                    command: "sbatch --parsable".into(),
                    status: "exit status 1".into(),
                    stderr: "sbatch: error: QOSMaxSubmitJobPerUserLimit".into(),
                });
            }
            let mut s = self.scripts.borrow_mut();
            s.push(script.to_owned());
            Ok(SubmittedJob { job_id: 99 + s.len() as u64, cluster: None })
        }
        fn squeue(&self, ids: &[u64]) -> Result<Vec<QueueEntry>, CommandError> {
            Ok(self.queue.borrow().iter().filter(|q| ids.contains(&q.job.job_id)).cloned().collect())
        }
        fn scontrol_show_config(&self) -> Result<SlurmConfig, CommandError> {
            match self.max_array_size {
                Some(m) => Ok(SlurmConfig::parse(&format!("MaxArraySize            = {m}\n"))),
                None => Err(CommandError::NotFound { program: "scontrol".into() }),
            }
        }
        fn scontrol_show_job(&self, _: u64) -> Result<Vec<JobInfo>, CommandError> {
            Ok(Vec::new())
        }
        fn sacct(&self, _: &[u64]) -> Result<Vec<SacctEntry>, CommandError> {
            Err(CommandError::AccountingDisabled { stderr: String::new() })
        }
        fn scancel(&self, _: &[JobRef]) -> Result<(), CommandError> {
            Ok(())
        }
    }

    fn entry(id: &str, state: &str) -> QueueEntry {
        QueueEntry { job: JobRef::parse(id).expect("job id"), state: JobState::parse(state), reason: None }
    }

    fn policy() -> AutoscalePolicy {
        AutoscalePolicy {
            max_jobs: 4,
            max_submissions_per_minute: 2,
            max_array_size: 1001,
            backoff_initial_ms: 10_000,
            backoff_max_ms: 60_000,
        }
    }

    fn obs(now_s: u64, queued: u64, running: u64, active: u64) -> Observation {
        Observation {
            now_ms: now_s * 1000,
            queued_tasks: queued,
            running_tasks: running,
            active_workers: active,
            newly_failed_workers: 0,
        }
    }

    #[test]
    fn submits_up_to_the_maximum_and_no_more_than_the_work() {
        let mut a = Autoscaler::new(policy());
        assert_eq!(a.decide(&obs(0, 10, 0, 0)), Decision::Submit { workers: 4 });
        a.submitted(0, true);
        assert_eq!(a.decide(&obs(1, 10, 0, 4)), Decision::Wait(WaitReason::Enough));
        // Two tasks left: two workers are enough.
        let mut b = Autoscaler::new(policy());
        assert_eq!(b.decide(&obs(0, 1, 1, 0)), Decision::Submit { workers: 2 });
        assert_eq!(b.decide(&obs(0, 1, 1, 1)), Decision::Submit { workers: 1 });
        // More active than useful: wait, never cancel.
        assert_eq!(b.decide(&obs(0, 0, 1, 3)), Decision::Wait(WaitReason::Enough));
        // Arrays are capped at MaxArraySize.
        let mut c = Autoscaler::new(AutoscalePolicy { max_jobs: 5000, max_array_size: 1001, ..policy() });
        assert_eq!(c.decide(&obs(0, 9000, 0, 0)), Decision::Submit { workers: 1001 });
    }

    #[test]
    fn decisions_are_logged_in_words() {
        let said = |d: Decision| d.describe(1_000);
        assert_eq!(said(Decision::Submit { workers: 1 }), "submitting 1 worker");
        assert_eq!(said(Decision::Submit { workers: 3 }), "submitting 3 workers");
        assert!(said(Decision::Wait(WaitReason::Enough)).starts_with("enough workers"));
        assert!(said(Decision::Wait(WaitReason::RateLimited)).contains("--max-submit-rate"));
        let b = said(Decision::Wait(WaitReason::BackingOff { until_ms: 25_500 }));
        assert_eq!(b, "backing off after failed submissions or worker jobs, 25 s more");
        assert!(said(Decision::Wait(WaitReason::NoCoordinator)).contains("no coordinator"));
        assert!(said(Decision::Finished).contains("stopping"));
        for d in [Decision::Submit { workers: 2 }, Decision::Wait(WaitReason::Enough), Decision::Finished] {
            assert!(!said(d).contains('{') && !said(d).contains("Wait("), "{}", said(d));
        }
    }

    #[test]
    fn finished_when_nothing_is_queued_or_running() {
        let mut a = Autoscaler::new(policy());
        assert_eq!(a.decide(&obs(0, 0, 0, 3)), Decision::Finished);
    }

    #[test]
    fn rate_limit_is_a_sliding_minute() {
        let mut a = Autoscaler::new(AutoscalePolicy { max_jobs: 100, ..policy() });
        for t in [0, 10] {
            assert!(matches!(a.decide(&obs(t, 100, 0, 0)), Decision::Submit { .. }));
            a.submitted(t * 1000, true);
        }
        assert_eq!(a.decide(&obs(30, 100, 0, 0)), Decision::Wait(WaitReason::RateLimited));
        assert_eq!(a.decide(&obs(59, 100, 0, 0)), Decision::Wait(WaitReason::RateLimited));
        // The first submission leaves the window at 60 s.
        assert!(matches!(a.decide(&obs(60, 100, 0, 0)), Decision::Submit { .. }));
    }

    #[test]
    fn exponential_back_off_after_failures_and_reset_on_success() {
        let mut a = Autoscaler::new(AutoscalePolicy { max_submissions_per_minute: 100, ..policy() });
        assert!(matches!(a.decide(&obs(0, 10, 0, 0)), Decision::Submit { .. }));
        a.submitted(0, false);
        assert_eq!(a.decide(&obs(5, 10, 0, 0)), Decision::Wait(WaitReason::BackingOff { until_ms: 10_000 }));
        assert!(matches!(a.decide(&obs(10, 10, 0, 0)), Decision::Submit { .. }));
        a.submitted(10_000, false);
        assert_eq!(a.decide(&obs(11, 10, 0, 0)), Decision::Wait(WaitReason::BackingOff { until_ms: 30_000 }));
        a.submitted(30_000, false);
        assert_eq!(a.decide(&obs(31, 10, 0, 0)), Decision::Wait(WaitReason::BackingOff { until_ms: 70_000 }));
        a.submitted(70_000, false);
        // Capped at the maximum back-off (60 s).
        assert_eq!(a.decide(&obs(71, 10, 0, 0)), Decision::Wait(WaitReason::BackingOff { until_ms: 130_000 }));
        assert_eq!(a.consecutive_failures(), 4);
        a.submitted(130_000, true);
        assert_eq!(a.consecutive_failures(), 0);
        assert!(matches!(a.decide(&obs(131, 10, 0, 1)), Decision::Submit { .. }));
    }

    #[test]
    fn failed_worker_jobs_cause_back_off() {
        let mut a = Autoscaler::new(policy());
        let mut o = obs(0, 10, 0, 0);
        o.newly_failed_workers = 2;
        // Two failures: 10 s, doubled once.
        assert_eq!(a.decide(&o), Decision::Wait(WaitReason::BackingOff { until_ms: 20_000 }));
        assert!(matches!(a.decide(&obs(20, 10, 0, 0)), Decision::Submit { .. }));
    }

    #[test]
    fn counting_workers_from_squeue() {
        let entries = vec![
            entry("100_0", "RUNNING"),
            entry("100_1", "COMPLETED"),
            entry("100_[2-5%2]", "PENDING"),
            entry("101_0", "FAILED"),
            entry("101_1", "TIMEOUT"),
            entry("102", "COMPLETING"),
        ];
        let mut seen = HashSet::new();
        assert_eq!(count_workers(&entries, &mut seen), (6, 1));
        // The same failure is not counted twice.
        assert_eq!(count_workers(&entries, &mut seen), (6, 0));
    }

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
    fn job_states_per_element_and_forgotten_jobs() {
        let fake = FakeSlurm::default();
        *fake.queue.borrow_mut() =
            vec![entry("100_0", "RUNNING"), entry("100_[1-2]", "PENDING"), entry("102", "RUNNING")];
        let recorded = [
            RecordedJob { job_id: 100, kind: "worker".into(), array_size: 3 },
            RecordedJob { job_id: 101, kind: "worker".into(), array_size: 1 },
            RecordedJob { job_id: 102, kind: "coordinator".into(), array_size: 1 },
        ];
        let (states, err) = job_states(&recorded, &fake);
        assert_eq!(err, None);
        let got: Vec<(&str, &str)> = states.iter().map(|s| (s.job_id.as_str(), s.state.as_str())).collect();
        assert_eq!(got, vec![("100_0", "RUNNING"), ("100_[1-2]", "PENDING"), ("101", "ENDED"), ("102", "RUNNING")]);
        assert!(active_coordinator_job(&recorded, &fake).is_some());
    }

    // The command paths against a real campaign database and the fake SLURM.

    fn campaign(tag: &str) -> PathBuf {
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
    fn record_running_coordinator(dir: &Path, fake: &FakeSlurm) {
        let job = SubmittedJob { job_id: 99, cluster: None };
        let limit = "01:00:00".parse().expect("time");
        let record = job_record(&job, "coordinator", 1, "coordinator", limit, "#!/bin/bash\n");
        CampaignAccess::for_folder(dir).expect("access").record_job(&record).expect("record");
        fake.queue.borrow_mut().push(entry("99", "RUNNING"));
    }

    fn job_args(dir: &Path) -> WorkerJobArgs {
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

    #[test]
    fn submit_splits_over_max_array_size_and_records_every_job() {
        let dir = campaign("split");
        std::fs::write(dir.join(folder::URL_FILE), "http://127.0.0.1:1\n").expect("url");
        let fake = FakeSlurm { max_array_size: Some(3), ..Default::default() };
        record_running_coordinator(&dir, &fake);
        let args = SubmitArgs { job: job_args(&dir), jobs: 7, dry_run: false };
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
        let args = SubmitArgs { job: job_args(&nowhere), jobs: 1, dry_run: false };
        let e = format!("{:#}", submit(&args, &fake, &mut Vec::new()).expect_err("no campaign"));
        assert!(e.contains("no campaign in") && e.contains("meander init"), "{e}");

        let dir = campaign("errors");
        // An option that cannot go into a script is refused as given (status 2)
        // before the campaign is asked whether workers would find a coordinator.
        let mut bad_option = SubmitArgs { job: job_args(&dir), jobs: 1, dry_run: false };
        bad_option.job.signal_lead = 600;
        let e = submit(&bad_option, &fake, &mut Vec::new()).expect_err("bad option");
        assert!(format!("{e:#}").contains("not shorter than the time limit"), "{e:#}");
        assert_eq!(host::refusal::exit_status(&e), host::refusal::USAGE);

        let args = SubmitArgs { job: job_args(&dir), jobs: 1, dry_run: false };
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
        let dry = SubmitArgs { job: job_args(&dir), jobs: 1, dry_run: true };
        let mut out = Vec::new();
        assert_eq!(submit(&dry, &fake, &mut out).expect("dry run"), Vec::<u64>::new());
        assert!(String::from_utf8_lossy(&out).starts_with("#!"), "{}", String::from_utf8_lossy(&out));

        let mut bad = SubmitArgs { job: job_args(&dir), jobs: 1, dry_run: true };
        bad.job.signal_lead = 600;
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

    #[test]
    fn autoscale_step_submits_then_waits_then_finishes() {
        let dir = campaign("autoscale");
        let fake = FakeSlurm { max_array_size: Some(1001), ..Default::default() };
        let spec = worker_spec(&job_args(&dir), &dir, PathBuf::from("/bin/true"), 1);
        let mut scaler = Autoscaler::new(AutoscalePolicy { max_jobs: 2, ..policy() });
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
