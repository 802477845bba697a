//! `meander run SPEC --workers N [--dir D]`: the laptop mode. Initialises (or resumes)
//! the campaign folder, starts `meander serve` on a free loopback port and N local
//! `meander-worker` processes, shows a live progress bar, and on Ctrl-C stops the
//! workers (which checkpoint and release their tasks) and then the coordinator.
//! Running the same command again resumes.
//!
//! Everything runs as child processes, each in its own process group so that Ctrl-C
//! reaches this process only and the shutdown happens in order. The progress bar
//! (or, without a terminal, a progress line every 10 s) and the closing lines are
//! for people, on stderr; what goes wrong on the way is logged. [`run`] reads as its
//! steps: [`make_or_resume`], [`start_coordinator`], [`start_workers`],
//! [`watch_progress`], [`stop_all`], [`say_outcome`].

use anyhow::{Context, Result, bail};
use clap::Args;
use coordinator::client::CoordinatorClient;
use host::log::LogArgs;
use host::platform::{Lifeline, Signal};
use host::{refuse, refused};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Deserialize;
use std::collections::VecDeque;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// The campaign spec (TOML).
    pub spec: PathBuf,
    /// Local worker processes (default: one per core).
    #[arg(short, long)]
    pub workers: Option<usize>,
    /// Simulation threads per worker.
    #[arg(long, default_value_t = 1)]
    pub threads_per_worker: usize,
    /// The campaign folder (default: ./runs/<campaign name>).
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: Option<PathBuf>,
    /// The coordinator's lease timeout (passed to `meander serve`; a duration: 90,
    /// 90s, 5m, 2h, 1d) [default: 30s].
    #[arg(long, value_parser = schemas::duration::parse)]
    pub lease_timeout: Option<std::time::Duration>,
}

/// The parts of `meander.status/1` the progress bar shows.
#[derive(Deserialize, Debug, Default)]
struct Status {
    tasks: Counts,
    points: Vec<PointStatus>,
    /// Events so far, if the coordinator reports them.
    #[serde(default)]
    events: Option<f64>,
}

#[derive(Deserialize, Debug, Default, Clone, Copy)]
struct Counts {
    queued: u64,
    running: u64,
    done: u64,
    failed: u64,
}

#[derive(Deserialize, Debug)]
struct PointStatus {
    simulated_time: f64,
}

impl Counts {
    fn total(&self) -> u64 {
        self.queued + self.running + self.done + self.failed
    }
    fn finished(&self) -> bool {
        self.queued == 0 && self.running == 0
    }
}

/// The most workers `meander run` starts on one machine.
const MAX_WORKERS: usize = 1024;

/// Without a terminal, a progress line this often.
const STATUS_LINE_EVERY: Duration = Duration::from_secs(10);

/// What the run was asked for, checked before anything is created.
struct Plan {
    args: RunArgs,
    /// This run's log flags, which its coordinator and workers are given too.
    log: LogArgs,
    spec: schemas::CampaignSpec,
    dir: PathBuf,
    workers: usize,
    lease_timeout_ms: u64,
    meander: PathBuf,
    worker_bin: PathBuf,
}

impl Plan {
    /// Reads the spec as `meander init` will (so that a bad one is refused in init's
    /// words, with its line and column) and checks every flag as `meander serve`
    /// will, before anything is created.
    fn check(args: RunArgs, log: &LogArgs) -> Result<Plan> {
        let spec = coordinator::campaign::read_spec(&args.spec)?;
        let dir = match &args.dir {
            Some(d) => d.clone(),
            None => default_dir(&spec.name)?,
        };
        let workers = args.workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        if workers == 0 {
            refuse!("--workers must be at least 1");
        }
        if workers > MAX_WORKERS {
            refuse!(
                "--workers {workers}: at most {MAX_WORKERS} (one per core, with --threads-per-worker 1, is fastest)"
            );
        }
        schemas::check_threads("--threads-per-worker", args.threads_per_worker).map_err(refused)?;
        let lease_timeout = match args.lease_timeout {
            Some(t) => t,
            None => schemas::duration::parse(coordinator::server::DEFAULT_LEASE_TIMEOUT).map_err(anyhow::Error::new)?,
        };
        let lease_timeout_ms = coordinator::server::check_timeouts(lease_timeout, None)?.0;
        let meander = std::env::current_exe().context("cannot find the meander executable")?;
        let worker_bin = sibling_binary("meander-worker")?;
        Ok(Plan { args, log: log.clone(), spec, dir, workers, lease_timeout_ms, meander, worker_bin })
    }

    fn url_file(&self) -> PathBuf {
        self.dir.join(coordinator::folder::URL_FILE)
    }
}

/// ./runs/<name>, for a campaign name that is one plain folder name (never a path
/// that leaves ./runs).
fn default_dir(name: &str) -> Result<PathBuf> {
    let mut parts = Path::new(name).components();
    let single = matches!((parts.next(), parts.next()), (Some(std::path::Component::Normal(_)), None));
    if !single || name.contains('/') {
        refuse!("the campaign name {name:?} is not a plain folder name, so it cannot go under ./runs: give --dir");
    }
    Ok(PathBuf::from("runs").join(name))
}

pub fn run(a: RunArgs, log: &LogArgs) -> Result<()> {
    let plan = Plan::check(a, log)?;
    // The children's lifelines where the OS cannot signal them of this process's
    // death ([`host::platform::dies_with_parent`]): kept until the end.
    let mut lifelines = Vec::new();
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone())?;
    }
    make_or_resume(&plan)?;
    if stop.load(Ordering::Relaxed) {
        eprintln!(
            "stopped before the coordinator started (meander init was let finish: the campaign folder is \
             complete). Run the same command again to start it."
        );
        return Ok(());
    }
    let started = Instant::now();
    let Some((mut coordinator, http)) = start_coordinator(&plan, &stop, &mut lifelines)? else {
        eprintln!(
            "stopped before the coordinator was ready (it is stopped again). Run the same command again to resume."
        );
        return Ok(());
    };
    let mut workers = start_workers(&plan, &mut coordinator, &mut lifelines)?;
    eprintln!(
        "campaign {} in {}: coordinator {}, {} worker(s) (logs in {}/logs)",
        plan.spec.name,
        plan.dir.display(),
        http.base(),
        plan.workers,
        plan.dir.display()
    );
    let (outcome, counts) = watch_progress(&plan, &http, &mut coordinator, &mut workers, &stop);
    let grace = match outcome {
        Outcome::Done => Duration::from_secs(15),
        _ => Duration::from_secs(30),
    };
    stop_all(&mut workers, &mut coordinator, !matches!(outcome, Outcome::Done), grace);
    drop(lifelines);
    say_outcome(&plan, outcome, counts, started.elapsed())
}

/// Step 1: `meander init`, or the check that an existing folder has the same spec
/// (resume). In its own process group, so that a Ctrl-C (which the terminal sends to
/// the whole foreground group) does not cut it short: it leaves a whole campaign or
/// nothing, and then the run stops.
fn make_or_resume(plan: &Plan) -> Result<()> {
    let init = Command::new(&plan.meander)
        .arg("init")
        .arg(&plan.args.spec)
        .arg("--dir")
        .arg(&plan.dir)
        .stdin(Stdio::null())
        .process_group(0)
        .output()
        .context("cannot run meander init")?;
    if !init.status.success() {
        use std::os::unix::process::ExitStatusExt;
        let why = child_error(&init.stderr);
        match init.status.signal() {
            Some(sig) => bail!(
                "meander init was killed by signal {sig}{}",
                if why.is_empty() { String::new() } else { format!(": {why}") }
            ),
            None if why.is_empty() => bail!("meander init failed ({}) without saying why", init.status),
            // init refused the spec or the folder as given: so does this run.
            None if init.status.code() == Some(i32::from(host::refusal::USAGE)) => {
                refuse!("meander init refused: {why}")
            }
            None => bail!("meander init failed: {why}"),
        }
    }
    let said = String::from_utf8_lossy(&init.stdout);
    if !said.trim().is_empty() {
        eprintln!("{}", said.trim());
    }
    Ok(())
}

/// Step 2: the coordinator, on a free loopback port, once its `/health` answers;
/// `None` if a stop came first (it is stopped again). A URL file left by a
/// coordinator that no longer runs is removed first, so that the one started now is
/// waited for, not the old address; one that another coordinator, still serving,
/// wrote is kept, and the one started here says that the folder is taken.
fn start_coordinator(
    plan: &Plan,
    stop: &AtomicBool,
    lifelines: &mut Vec<Lifeline>,
) -> Result<Option<(Child, CoordinatorClient)>> {
    let dir = &plan.dir;
    if !coordinator::folder::lock_is_held(dir) {
        let _ = std::fs::remove_file(plan.url_file());
    }
    let mut serve = Command::new(&plan.meander);
    serve.arg("serve").arg("--dir").arg(dir).args(["--bind", "127.0.0.1:0"]).args(plan.log.to_args());
    if let Some(t) = plan.args.lease_timeout {
        serve.args(["--lease-timeout", &format!("{}ms", t.as_millis())]);
    }
    lifelines.extend(dies_with_parent(&mut serve, Signal::Usr2)?);
    let mut coordinator = serve
        .stdin(Stdio::null())
        .stdout(log_file(dir, "coordinator.log")?)
        .stderr(log_file(dir, "coordinator.log")?)
        .process_group(0)
        .spawn()
        .context("cannot start meander serve")?;
    let token = coordinator::folder::read_token(dir)?;
    match wait_until_ready(plan, &mut coordinator, &token, stop) {
        Ok(Some(http)) => Ok(Some((coordinator, http))),
        Ok(None) => {
            terminate(&coordinator);
            wait_or_kill(&mut coordinator, Duration::from_secs(15));
            Ok(None)
        }
        Err(e) => {
            terminate(&coordinator);
            wait_or_kill(&mut coordinator, Duration::from_secs(5));
            Err(e)
        }
    }
}

/// Until the coordinator just started answers at the URL it wrote (it writes its pid
/// first, so an older URL is not taken for its), it exits, a stop comes (`None`), or
/// the start takes too long. It may wait up to `READERS_WAIT` for commands reading the
/// database, and loading a large campaign takes a while: given up on only after that.
fn wait_until_ready(
    plan: &Plan,
    coordinator: &mut Child,
    token: &str,
    stop: &AtomicBool,
) -> Result<Option<CoordinatorClient>> {
    let started = Instant::now();
    let limit = coordinator::folder::READERS_WAIT + Duration::from_secs(60);
    let mut told_slow = false;
    loop {
        if let Ok(Some(st)) = coordinator.try_wait() {
            let log = plan.dir.join("logs/coordinator.log");
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            let last = text.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("(nothing logged)");
            bail!(
                "meander serve exited ({st}) before it was ready: {} (log: {})",
                child_error(last.as_bytes()),
                log.display()
            );
        }
        let ours = coordinator::folder::recorded_pid(&plan.dir) == Some(coordinator.id() as i32);
        if ours
            && let Ok(u) = std::fs::read_to_string(plan.url_file())
            && !u.trim().is_empty()
        {
            let h = CoordinatorClient::new(&u, token);
            if h.health() {
                return Ok(Some(h));
            }
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        if started.elapsed() > limit {
            bail!(
                "the coordinator did not start within {} s: see its log in {}/logs",
                limit.as_secs(),
                plan.dir.display()
            );
        }
        if started.elapsed() > Duration::from_secs(30) && !told_slow {
            tracing::warn!(
                "the coordinator has not started after 30 s; waiting (at most {} s; its log: \
                 {}/logs/coordinator.log)",
                limit.as_secs(),
                plan.dir.display()
            );
            told_slow = true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Step 3: the workers, each logging to `logs/worker-I.log`. If one cannot be
/// started, nothing is left running: the workers started so far, then the
/// coordinator, are stopped.
fn start_workers(plan: &Plan, coordinator: &mut Child, lifelines: &mut Vec<Lifeline>) -> Result<Vec<Option<Child>>> {
    let mut spawn_worker = |i: usize| -> Result<Child> {
        let mut worker = Command::new(&plan.worker_bin);
        lifelines.extend(dies_with_parent(&mut worker, Signal::Term)?);
        worker
            .arg("--server-file")
            .arg(plan.url_file())
            .arg("--token-file")
            .arg(plan.dir.join(coordinator::folder::TOKEN_FILE))
            .args(["--threads", &plan.args.threads_per_worker.to_string()])
            .args(["--max-idle", "never", "--name", &format!("local-{i}")])
            .args(plan.log.to_args())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log_file(&plan.dir, &format!("worker-{i}.log"))?)
            .process_group(0)
            .spawn()
            .context("cannot start meander-worker")
    };
    let mut children: Vec<Option<Child>> = Vec::new();
    for i in 0..plan.workers {
        match spawn_worker(i) {
            Ok(c) => children.push(Some(c)),
            Err(e) => {
                stop_all(&mut children, coordinator, true, Duration::from_secs(20));
                return Err(e.context(format!("after starting {i} of {} workers (all stopped again)", plan.workers)));
            }
        }
    }
    Ok(children)
}

enum Outcome {
    Done,
    Interrupted,
    CoordinatorDied(String),
    WorkersGone { failures: usize },
}

/// Step 4: the progress bar (or, without a terminal, a line every
/// [`STATUS_LINE_EVERY`]) until the campaign is done, a stop comes, the coordinator
/// exits or every worker has gone. Returns why, and the last task counts seen.
fn watch_progress(
    plan: &Plan,
    http: &CoordinatorClient,
    coordinator: &mut Child,
    workers: &mut [Option<Child>],
    stop: &AtomicBool,
) -> (Outcome, Counts) {
    let mut progress = Progress::new(plan);
    let mut last = Counts::default();
    let mut failures = 0usize;
    let outcome = loop {
        if stop.load(Ordering::Relaxed) {
            break Outcome::Interrupted;
        }
        if let Ok(Some(st)) = coordinator.try_wait() {
            break Outcome::CoordinatorDied(st.to_string());
        }
        failures += reap_workers(plan, workers, &progress);
        let live = workers.iter().flatten().count() as u64;
        if let Some(counts) = progress.look(http, live) {
            last = counts;
            if counts.finished() {
                break Outcome::Done;
            }
        }
        if workers.iter().all(Option::is_none) {
            break Outcome::WorkersGone { failures };
        }
        sleep_unless(Duration::from_millis(500), stop);
    };
    progress.bar.finish_and_clear();
    (outcome, last)
}

/// Takes the workers that have exited out of `workers`, saying which failed (and
/// where its log is); returns how many failed.
fn reap_workers(plan: &Plan, workers: &mut [Option<Child>], progress: &Progress) -> usize {
    let mut failures = 0;
    for (i, slot) in workers.iter_mut().enumerate() {
        if let Some(c) = slot
            && let Ok(Some(st)) = c.try_wait()
        {
            if !st.success() {
                failures += 1;
                progress.say(format!(
                    "worker {i} exited ({st}): see {}",
                    plan.dir.join(format!("logs/worker-{i}.log")).display()
                ));
            }
            *slot = None;
        }
    }
    failures
}

/// The progress display: the bar (hidden without a terminal) and the rates it shows.
struct Progress {
    bar: ProgressBar,
    tty: bool,
    /// Simulated time per task, over all its tracers.
    per_task_time: f64,
    lease_timeout_ms: u64,
    /// The whole status document (a pass over every task) is asked for this often;
    /// the task counts (one small query) at every look.
    full_every: Duration,
    next_full: Instant,
    rates: Rates,
    last_line: Instant,
    status_failing: bool,
}

/// Simulated time and events per second over a trailing window. Workers report
/// once per `checkpoint_every`, so the totals move in steps; a window holding two
/// reports of each worker shows their rate, not the steps.
struct Rates {
    window: Duration,
    /// The looks within the window, oldest first: when, the simulated time of every
    /// task so far, events.
    looks: VecDeque<(Instant, f64, Option<f64>)>,
}

impl Rates {
    fn new(checkpoint_every: Duration) -> Rates {
        Rates { window: (2 * checkpoint_every).max(Duration::from_secs(20)), looks: VecDeque::new() }
    }

    fn update(&mut self, s: &Status) {
        self.record(Instant::now(), s.points.iter().map(|p| p.simulated_time).sum(), s.events);
    }

    fn record(&mut self, now: Instant, sim: f64, events: Option<f64>) {
        self.looks.push_back((now, sim, events));
        // Keep one look at or before the window's start, so the span covers it.
        while self.looks.len() > 2 && now.duration_since(self.looks[1].0) >= self.window {
            self.looks.pop_front();
        }
    }

    /// Over the window (or since the first look, until one has passed), from looks
    /// at least 2 s apart: (simulated time per second, events per second).
    fn per_second(&self) -> Option<(f64, Option<f64>)> {
        let (&(t0, sim0, ev0), &(t1, sim1, ev1)) = (self.looks.front()?, self.looks.back()?);
        let dt = t1.duration_since(t0).as_secs_f64();
        (dt >= 2.0).then(|| {
            let events = match (ev1, ev0) {
                (Some(e1), Some(e0)) => Some((e1 - e0) / dt),
                _ => None,
            };
            ((sim1 - sim0) / dt, events)
        })
    }

    /// The simulated time of every task at the last look.
    fn sim(&self) -> f64 {
        self.looks.back().map_or(0.0, |l| l.1)
    }

    fn sim_rate(&self) -> f64 {
        self.per_second().map_or(0.0, |r| r.0)
    }

    fn shown(&self) -> String {
        match self.per_second() {
            Some((_, Some(e))) => format!("{e:.3e} events/s"),
            // Until a second look gives a rate, in the unit that follows.
            None if self.looks.back().is_some_and(|l| l.2.is_some()) => "? events/s".to_string(),
            Some((sim, None)) => format!("{sim:.3e} sim-time/s"),
            None => "? sim-time/s".to_string(),
        }
    }
}

impl Progress {
    fn new(plan: &Plan) -> Progress {
        let tty = console_is_tty();
        let bar = if tty {
            let b = ProgressBar::new(0);
            b.set_style(
                ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {bar:30.cyan/blue} {pos}/{len} tasks  {msg}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            b.enable_steady_tick(Duration::from_millis(200));
            b
        } else {
            ProgressBar::hidden()
        };
        Progress {
            bar,
            tty,
            per_task_time: (plan.spec.time + plan.spec.equilibrate) * f64::from(plan.spec.run.tracers_per_task),
            lease_timeout_ms: plan.lease_timeout_ms,
            // For the bar every 2 s, without a terminal at each line, and never more
            // than a twentieth of the time (a campaign so large that building it takes long).
            full_every: if tty { Duration::from_secs(2) } else { STATUS_LINE_EVERY },
            next_full: Instant::now(),
            rates: Rates::new(Duration::from_millis(plan.spec.checkpoint_every_ms())),
            last_line: Instant::now(),
            status_failing: false,
        }
    }

    /// A line that must be seen with or without a terminal (a hidden bar prints nothing).
    fn say(&self, line: String) {
        if self.tty { self.bar.println(line) } else { eprintln!("{line}") }
    }

    /// Asks the coordinator how far the campaign is and shows it; `None` when it
    /// cannot be asked (said once per outage).
    fn look(&mut self, http: &CoordinatorClient, live_workers: u64) -> Option<Counts> {
        let looked = if Instant::now() >= self.next_full {
            let asked = Instant::now();
            let got = http.get_json::<Status>("/v1/status");
            self.next_full = Instant::now() + self.full_every.max(asked.elapsed() * 20);
            got.map(|s| {
                self.rates.update(&s);
                s.tasks
            })
        } else {
            http.get_json::<Counts>("/v1/task-counts")
        };
        match looked {
            Ok(counts) => {
                self.status_failing = false;
                self.show(counts, live_workers);
                Some(counts)
            }
            Err(e) => {
                if !self.status_failing {
                    self.say(format!("cannot read the coordinator's status: {e:#}"));
                }
                self.status_failing = true;
                None
            }
        }
    }

    fn show(&mut self, counts: Counts, live_workers: u64) {
        let total = counts.total();
        let goal = self.per_task_time * total as f64;
        let sim = self.rates.sim();
        let sim_rate = self.rates.sim_rate();
        let eta = if sim_rate > 0.0 { fmt_duration((goal - sim).max(0.0) / sim_rate) } else { "?".into() };
        // Leases no local worker holds: another machine's workers, or those of
        // workers that died (a killed run's): they come back to the queue when they
        // expire, and until then the local workers may wait idle.
        let elsewhere = counts.running.saturating_sub(live_workers);
        let elsewhere = if elsewhere > 0 {
            format!(
                " ({elsewhere} not by a local worker: elsewhere, or a dead worker's, re-queued once it expires, \
                 within {})",
                fmt_duration(self.lease_timeout_ms as f64 / 1000.0)
            )
        } else {
            String::new()
        };
        let msg = format!(
            "sim time {sim:.3e}/{goal:.3e} ({:.1}%)  {}  running {}{elsewhere}  failed {}  ETA {eta}",
            100.0 * sim / goal.max(1e-300),
            self.rates.shown(),
            counts.running,
            counts.failed,
        );
        self.bar.set_length(total);
        self.bar.set_position(counts.done + counts.failed);
        self.bar.set_message(msg.clone());
        if !self.tty && self.last_line.elapsed() >= STATUS_LINE_EVERY {
            eprintln!("{}/{} tasks  {msg}", counts.done + counts.failed, total);
            self.last_line = Instant::now();
        }
    }
}

/// Step 5: stops the workers within `grace` in all (SIGTERM at once if
/// `terminate_workers`, else only to those still running half way: a finished
/// campaign's workers exit by themselves), killing those that do not, then the
/// coordinator within 15 s.
fn stop_all(children: &mut [Option<Child>], coordinator: &mut Child, terminate_workers: bool, grace: Duration) {
    if terminate_workers {
        for c in children.iter().flatten() {
            terminate(c);
        }
    }
    let end = Instant::now() + grace;
    for c in children.iter_mut().flatten() {
        let left = end.saturating_duration_since(Instant::now());
        if !wait_or_kill_after_term(c, left) {
            tracing::warn!("a worker did not stop within {} s and was killed", grace.as_secs());
        }
    }
    terminate(coordinator);
    if !wait_or_kill(coordinator, Duration::from_secs(15)) {
        tracing::warn!("the coordinator did not stop within 15 s and was killed");
    }
}

/// Step 6: what happened, and what to run next. A campaign whose tasks failed for
/// good is not done: exit status 1, so that a script running it can tell.
fn say_outcome(plan: &Plan, outcome: Outcome, counts: Counts, took: Duration) -> Result<()> {
    let dir = plan.dir.display();
    let results = format!("meander results --dir {dir} --format csv");
    match outcome {
        Outcome::Done => {
            eprintln!(
                "campaign {} complete: {} task(s) done, {} failed, in {}",
                plan.spec.name,
                counts.done,
                counts.failed,
                fmt_duration(took.as_secs_f64())
            );
            eprintln!("results are in {dir} (campaign.db); print them with:");
            eprintln!("  {results}");
            if counts.failed > 0 {
                bail!(
                    "{} task(s) failed: see meander status --dir {dir}; meander retry --dir {dir} queues them again",
                    counts.failed
                );
            }
            Ok(())
        }
        Outcome::Interrupted => {
            eprintln!(
                "stopped: the workers checkpointed and released their tasks. Run the same command again to resume; \
                 results so far: {results}"
            );
            Ok(())
        }
        Outcome::CoordinatorDied(st) => {
            bail!("the coordinator exited ({st}): see {dir}/logs/coordinator.log; run the same command again to resume")
        }
        Outcome::WorkersGone { failures } => bail!(
            "every worker exited ({failures} with an error) before the campaign was done: see {dir}/logs; run the \
             same command again to resume"
        ),
    }
}

fn sibling_binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot find the meander executable")?;
    let path = exe.with_file_name(name);
    if !path.exists() {
        bail!("cannot find {name} next to {} (build the workspace: cargo build --release --workspace)", exe.display());
    }
    Ok(path)
}

/// Makes a child get `signal` when `meander run` dies, even by SIGKILL, so that no
/// coordinator or worker is left running on its own. The workers get SIGTERM
/// (finish the slice, report, release, exit); the coordinator SIGUSR2, on which it
/// leases nothing more and keeps serving until the leases it granted have ended or
/// [`coordinator::server::DRAIN_LIMIT`] has passed, so that the workers' last report
/// and release reach it. Every child is spawned from the main thread, which lives as
/// long as the run (Linux signals a child when the thread that spawned it exits).
fn dies_with_parent(cmd: &mut Command, signal: Signal) -> Result<Option<Lifeline>> {
    host::platform::dies_with_parent(cmd, signal).context("cannot tie a child's life to this process's")
}

fn terminate(child: &Child) {
    host::platform::send_signal(child.id(), Signal::Term);
}

/// Waits for `child` up to `limit`, then kills it. True if it exited by itself.
fn wait_or_kill(child: &mut Child, limit: Duration) -> bool {
    let end = Instant::now() + limit;
    while Instant::now() < end {
        if let Ok(Some(_)) = child.try_wait() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
    false
}

/// Waits for a worker; on a clean finish it exits by itself (the campaign is done),
/// else it was sent SIGTERM. Sends SIGTERM halfway through the grace time if needed.
fn wait_or_kill_after_term(c: &mut Child, limit: Duration) -> bool {
    let half = limit / 2;
    let start = Instant::now();
    while start.elapsed() < half {
        if let Ok(Some(_)) = c.try_wait() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    terminate(c);
    wait_or_kill(c, limit - half)
}

fn log_file(dir: &Path, name: &str) -> Result<std::fs::File> {
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let path = logs.join(name);
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("cannot open {}", path.display()))
}

fn fmt_duration(secs: f64) -> String {
    if !secs.is_finite() {
        return "?".into();
    }
    let s = secs.round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// A child's error output for a message of this process: trimmed, without the
/// child's own leading `error: ` (which `main` puts before this one's).
fn child_error(stderr: &[u8]) -> String {
    let text = String::from_utf8_lossy(stderr);
    let text = text.trim();
    text.strip_prefix("error: ").unwrap_or(text).to_string()
}

fn sleep_unless(d: Duration, stop: &AtomicBool) {
    let end = Instant::now() + d;
    while Instant::now() < end && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(25));
    }
}

fn console_is_tty() -> bool {
    use std::io::IsTerminal;
    std::io::stderr().is_terminal()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two workers each report 60 s of work (6e8 events at 1e7 events/s) once a
    /// minute, 30 s apart; the progress looks every 10 s.
    #[test]
    fn the_rate_is_the_workers_rate_not_the_steps_of_their_reports() {
        let mut rates = Rates::new(Duration::from_secs(60));
        let start = Instant::now();
        let mut shown = Vec::new();
        for look in 0..60u64 {
            let secs = 10 * look;
            let reports = (secs / 60 + 1) + (secs.saturating_sub(30) / 60 + u64::from(secs >= 30));
            let events = 6e8 * reports as f64;
            rates.record(start + Duration::from_secs(secs), 1e3 * events, Some(events));
            if secs >= 120 {
                shown.push(rates.per_second().and_then(|r| r.1).unwrap());
            }
        }
        // Every 120 s window holds two reports of each worker: 2e7 events/s. Rates
        // from single looks would read 0 or 6e7.
        for e in &shown {
            assert!((e / 2e7 - 1.0).abs() < 1e-9, "{e:.3e} events/s");
        }
        assert_eq!(rates.sim_rate(), 1e3 * shown.last().unwrap());
    }

    #[test]
    fn without_two_looks_2_s_apart_the_rate_is_unknown() {
        let mut rates = Rates::new(Duration::from_secs(60));
        let start = Instant::now();
        rates.record(start, 0.0, Some(0.0));
        assert_eq!(rates.shown(), "? events/s");
        rates.record(start + Duration::from_secs(1), 10.0, Some(100.0));
        assert_eq!(rates.shown(), "? events/s");
        assert_eq!(rates.sim_rate(), 0.0);
        rates.record(start + Duration::from_secs(4), 40.0, Some(400.0));
        assert_eq!(rates.shown(), "1.000e2 events/s");
        assert_eq!(rates.sim_rate(), 10.0);
    }
}
