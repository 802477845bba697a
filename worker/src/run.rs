//! The worker's loop: lease, run in slices, report, heartbeat, release on a stop.

use crate::api::{Ack, Api, ApiError, LeaseOutcome};
use crate::protocol::{FailRequest, HeartbeatRequest, LeaseRequest, LeaseResponse, ReleaseRequest, ReportRequest};
use crate::retry::{Backoff, RetryError, Unreachable, retry, sleep_unless};
use crate::task::TaskRunner;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// How the worker behaves.
#[derive(Debug, Clone)]
pub struct Config {
    pub name: String,
    pub threads: usize,
    /// Exit after this long without a task while others still run (None: wait on).
    pub max_idle: Option<Duration>,
    pub unreachable_timeout: Duration,
    /// The job's end (unix seconds), if the worker runs in a time-limited job.
    pub job_end_unix: Option<i64>,
    /// Stop taking work, and checkpoint + release, this long before the job's end.
    pub walltime_margin: Duration,
    /// Wall time of one slice of simulation (signals and stops are seen between slices).
    pub slice: Duration,
}

/// Why the worker stopped (all of them are a clean exit).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Exit {
    /// The campaign has nothing left.
    CampaignDone,
    /// Nothing to lease for `--max-idle`.
    Idle,
    /// A signal asked it to stop.
    Signal,
    /// The job's walltime is nearly over.
    Walltime,
}

/// What ended the worker with an error.
#[derive(Debug, thiserror::Error)]
pub enum Fatal {
    #[error(transparent)]
    Unreachable(#[from] Unreachable),
    #[error(transparent)]
    Api(#[from] ApiError),
}

/// What can interrupt the work: signals (set from handlers) and the job's walltime.
pub struct Control {
    pub stop: Arc<AtomicBool>,
}

impl Control {
    pub fn new() -> Control {
        Control { stop: Arc::new(AtomicBool::new(false)) }
    }
    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

impl Default for Control {
    fn default() -> Self {
        Self::new()
    }
}

fn now_unix() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs() as i64).unwrap_or(0)
}

impl Config {
    /// Walltime left in the job, if it is time-limited.
    pub fn walltime_left(&self) -> Option<Duration> {
        self.job_end_unix.map(|end| slurm::remaining_walltime(now_unix(), end))
    }
    fn walltime_low(&self) -> bool {
        self.walltime_left().is_some_and(|l| l <= self.walltime_margin)
    }
}

/// Totals over the worker's life, for its last log line.
#[derive(Debug, Default, Clone)]
pub struct Stats {
    pub tasks_done: u64,
    pub tasks_released: u64,
    pub tasks_dropped: u64,
    pub tasks_failed: u64,
    pub reports: u64,
}

/// Leases and runs tasks until the campaign is done, a stop, or a fatal error.
pub fn run(api: Arc<dyn Api>, cfg: &Config, ctl: &Control, pool: &rayon::ThreadPool) -> Result<(Exit, Stats), Fatal> {
    let mut stats = Stats::default();
    let mut idle_since: Option<Instant> = None;
    let mut idle_backoff = Backoff::new(Duration::from_millis(250), Duration::from_secs(5));
    loop {
        if ctl.stopped() {
            return Ok((Exit::Signal, stats));
        }
        if cfg.walltime_low() {
            tracing::info!(
                "walltime left {:.0} s is under the margin {:.0} s: taking no more work",
                cfg.walltime_left().unwrap_or_default().as_secs_f64(),
                cfg.walltime_margin.as_secs_f64()
            );
            return Ok((Exit::Walltime, stats));
        }
        let req = LeaseRequest { worker: cfg.name.clone(), threads: cfg.threads as u32 };
        let outcome =
            match retry("lease a task", cfg.unreachable_timeout, Some(&ctl.stop), |wait| api.lease(&req, wait)) {
                Ok(o) => o,
                Err(RetryError::Stopped) => return Ok((Exit::Signal, stats)),
                Err(RetryError::Unreachable(u)) => return Err(u.into()),
                Err(RetryError::Api(e)) => return Err(e.into()),
            };
        match outcome {
            LeaseOutcome::Nothing { pending: false } => {
                tracing::info!("the campaign is done: nothing left to lease");
                return Ok((Exit::CampaignDone, stats));
            }
            LeaseOutcome::Nothing { pending: true } => {
                let since = *idle_since.get_or_insert_with(Instant::now);
                if cfg.max_idle.is_some_and(|m| since.elapsed() >= m) {
                    tracing::info!("no task to lease for {:.0} s (--max-idle): exiting", since.elapsed().as_secs_f64());
                    return Ok((Exit::Idle, stats));
                }
                if sleep_unless(idle_backoff.next_delay(), Some(&ctl.stop)) {
                    return Ok((Exit::Signal, stats));
                }
            }
            LeaseOutcome::Leased(lease) => {
                idle_since = None;
                idle_backoff.reset();
                match run_lease(&api, cfg, ctl, pool, &lease, &mut stats)? {
                    LeaseEnd::Finished | LeaseEnd::Lost | LeaseEnd::Failed => {}
                    LeaseEnd::Released(exit) => return Ok((exit, stats)),
                }
            }
        }
    }
}

/// The longest a stopping worker waits for the coordinator, per call (its report
/// and its release), when `--unreachable-timeout` is longer: the job is ending.
pub const STOP_CAP: Duration = Duration::from_secs(20);

enum LeaseEnd {
    Finished,
    /// The coordinator gave the task to someone else (409).
    Lost,
    Failed,
    /// Checkpointed and released because of a stop.
    Released(Exit),
}

/// Sends heartbeats for one lease from its own thread until dropped.
struct Heartbeat {
    stop_tx: Option<mpsc::Sender<()>>,
    handle: Option<std::thread::JoinHandle<()>>,
    lost: Arc<AtomicBool>,
}

impl Heartbeat {
    /// `wait`: the longest one heartbeat waits on the coordinator.
    fn start(api: Arc<dyn Api>, lease_id: String, every: Duration, wait: Duration) -> Heartbeat {
        let (stop_tx, stop_rx) = mpsc::channel::<()>();
        let lost = Arc::new(AtomicBool::new(false));
        let flag = lost.clone();
        let handle = std::thread::Builder::new()
            .name("heartbeat".into())
            .spawn(move || {
                let req = HeartbeatRequest { lease_id };
                while let Err(mpsc::RecvTimeoutError::Timeout) = stop_rx.recv_timeout(every) {
                    match api.heartbeat(&req, wait) {
                        Ok(Ack::Accepted) => {}
                        Ok(Ack::Stale) => {
                            flag.store(true, Ordering::Relaxed);
                            return;
                        }
                        // The main loop sees unreachability when it reports.
                        Err(e) => tracing::warn!("heartbeat failed: {e}"),
                    }
                }
            })
            .expect("cannot start the heartbeat thread");
        Heartbeat { stop_tx: Some(stop_tx), handle: Some(handle), lost }
    }
    fn lost(&self) -> bool {
        self.lost.load(Ordering::Relaxed)
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        drop(self.stop_tx.take());
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

fn fmt_secs(d: Duration) -> String {
    let s = d.as_secs();
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{:.1}s", d.as_secs_f64())
    }
}

fn run_lease(
    api: &Arc<dyn Api>,
    cfg: &Config,
    ctl: &Control,
    pool: &rayon::ThreadPool,
    lease: &LeaseResponse,
    stats: &mut Stats,
) -> Result<LeaseEnd, Fatal> {
    let spec = &lease.task;
    let task_id = spec.task_id;
    let lease_id = lease.lease_id.clone();
    let resumed = lease.checkpoint.is_some();
    tracing::info!(
        "task {task_id}: n* = {} R = {} seed {} ({} tracers, T = {}){}",
        spec.density,
        spec.params.radius,
        spec.seed_index,
        spec.tracers,
        spec.params.time,
        if resumed { ", from its checkpoint" } else { "" }
    );
    let every = Duration::from_millis(lease.heartbeat_ms.max(100));
    let heartbeat = Heartbeat::start(api.clone(), lease_id.clone(), every, cfg.unreachable_timeout);
    let built = pool.install(|| std::panic::catch_unwind(|| TaskRunner::new(spec, lease.checkpoint.as_deref())));
    let mut runner = match built {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => return fail(api, cfg, lease, e.to_string(), stats),
        Err(p) => return fail(api, cfg, lease, panic_text(&p), stats),
    };
    let checkpoint_every = Duration::from_millis(spec.checkpoint_every_ms.max(10));
    let started = Instant::now();
    let (t_start, e_start) = (runner.simulated_time(), runner.events());
    let mut last_report = Instant::now();
    let mut seq: u64 = 0;
    loop {
        let stepped = pool.install(|| {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| runner.advance(cfg.slice, cfg.threads)))
        });
        if let Err(p) = stepped {
            return fail(api, cfg, lease, panic_text(&p), stats);
        }
        let done = runner.is_finished();
        if heartbeat.lost() && !done {
            tracing::warn!("task {task_id}: the lease is no longer ours (409 on heartbeat): dropping it");
            stats.tasks_dropped += 1;
            return Ok(LeaseEnd::Lost);
        }
        let stop = if ctl.stopped() {
            Some(Exit::Signal)
        } else if cfg.walltime_low() {
            Some(Exit::Walltime)
        } else {
            None
        };
        if !(done || stop.is_some() || last_report.elapsed() >= checkpoint_every) {
            continue;
        }
        seq += 1;
        let (snapshot, checkpoint) = match runner.report_parts() {
            Ok(parts) => parts,
            // Tracers of one task from one spec: unreachable unless the task is corrupt.
            Err(e) => return fail(api, cfg, lease, format!("cannot build the task's snapshot: {e}"), stats),
        };
        let report = ReportRequest { lease_id: lease_id.clone(), task_id, seq, snapshot, checkpoint, done };
        // On a stop, do not wait the whole unreachable timeout: the job is ending.
        let capped = stop.is_some() && cfg.unreachable_timeout > STOP_CAP;
        let limit = if capped { STOP_CAP } else { cfg.unreachable_timeout };
        let cap = |mut u: crate::retry::Unreachable| {
            if capped {
                u.capped_by = Some("the cap on a stopping worker's calls");
            }
            u
        };
        let mut sent = 0u32;
        let answered = retry("report progress", limit, None, |wait| {
            sent += 1;
            api.report(&report, wait)
        });
        let ack = match answered {
            Ok(a) => a,
            Err(RetryError::Api(ApiError::Refused { status, body })) => {
                // The coordinator will not take this report: give the task back.
                let reason = format!("report refused: HTTP {status}: {body}");
                return fail(api, cfg, lease, reason, stats);
            }
            Err(RetryError::Api(e)) => return Err(e.into()),
            Err(RetryError::Unreachable(u)) => return Err(cap(u).into()),
            Err(RetryError::Stopped) => unreachable!("report retries ignore stop"),
        };
        stats.reports += 1;
        if ack == Ack::Stale {
            // The coordinator answers the exact replay of an accepted report as
            // accepted, also once restarted; a report sent again after a lost answer
            // still gets a 409 if no copy was taken before the lease expired, or if
            // it completed the task longer ago than the coordinator remembers ended
            // leases (10 min, more than the default --unreachable-timeout).
            let why = if sent > 1 && done {
                "after an earlier copy's answer was lost: the lease expired before any copy was taken (the task \
                 is redone from its last checkpoint), unless the coordinator took it over 10 min ago and has \
                 forgotten the lease since; moving on"
            } else if sent > 1 {
                "after an earlier copy's answer was lost: the lease expired or was given to another worker meanwhile; \
                 dropping the task"
            } else {
                "someone else owns the task now; dropping it"
            };
            tracing::warn!("task {task_id}: report {seq} refused as stale (409) {why}");
            stats.tasks_dropped += 1;
            return Ok(LeaseEnd::Lost);
        }
        last_report = Instant::now();
        let wall = started.elapsed();
        let rate = (runner.simulated_time() - t_start) / wall.as_secs_f64().max(1e-9);
        let eta = crate::task::eta(runner.simulated_time(), runner.total_time(), rate)
            .map(fmt_secs)
            .unwrap_or_else(|| "?".into());
        tracing::info!(
            "task {task_id}: {:.1}% (t = {:.4e} of {:.4e}), {:.3e} events/s, ETA {eta}{}",
            100.0 * runner.simulated_time() / runner.total_time().max(1e-300),
            runner.simulated_time(),
            runner.total_time(),
            (runner.events() - e_start) as f64 / wall.as_secs_f64().max(1e-9),
            if done { ", done" } else { "" }
        );
        if done {
            stats.tasks_done += 1;
            return Ok(LeaseEnd::Finished);
        }
        if let Some(exit) = stop {
            // The checkpoint went with the report just acknowledged.
            let rel = ReleaseRequest { lease_id: lease_id.clone(), task_id, checkpoint: None, seq: seq + 1 };
            match retry("release the task", limit, None, |wait| api.release(&rel, wait)) {
                Ok(_) => {
                    stats.tasks_released += 1;
                    tracing::info!("task {task_id}: checkpointed at t = {:.4e} and released", runner.simulated_time());
                }
                // Not fatal: the report was acknowledged, the lease will expire.
                Err(RetryError::Unreachable(u)) => tracing::warn!(
                    "task {task_id}: could not release ({}); its lease will expire and it resumes from the reported checkpoint",
                    cap(u)
                ),
                Err(e) => tracing::warn!(
                    "task {task_id}: could not release ({e}); its lease will expire and it resumes from the reported checkpoint"
                ),
            }
            return Ok(LeaseEnd::Released(exit));
        }
    }
}

fn panic_text(p: &Box<dyn std::any::Any + Send>) -> String {
    let msg = p
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into());
    format!("the simulation panicked: {msg}")
}

fn fail(
    api: &Arc<dyn Api>,
    cfg: &Config,
    lease: &LeaseResponse,
    reason: String,
    stats: &mut Stats,
) -> Result<LeaseEnd, Fatal> {
    tracing::warn!("task {}: failed: {reason}", lease.task.task_id);
    stats.tasks_failed += 1;
    let req = FailRequest { lease_id: lease.lease_id.clone(), task_id: lease.task.task_id, reason };
    match retry("report a failure", cfg.unreachable_timeout, None, |wait| api.fail(&req, wait)) {
        Ok(_) => Ok(LeaseEnd::Failed),
        Err(RetryError::Unreachable(u)) => Err(u.into()),
        Err(RetryError::Api(e)) => {
            tracing::warn!("the failure report was refused: {e}");
            Ok(LeaseEnd::Failed)
        }
        Err(RetryError::Stopped) => Ok(LeaseEnd::Failed),
    }
}
