//! `meander run SPEC --workers N [--dir D]`: the laptop mode. Initialises (or resumes)
//! the campaign folder, starts `meander serve` on a free loopback port and N local
//! `meander-worker` processes, shows a live progress bar, and on Ctrl-C stops the
//! workers (which checkpoint and release their tasks) and then the coordinator.
//! Running the same command again resumes.
//!
//! Everything runs as child processes, each in its own process group so that Ctrl-C
//! reaches this process only and the shutdown happens in order.

use anyhow::{Context, Result, bail};
use clap::Args;
use coordinator::client::CoordinatorClient;
use host::{refuse, refused};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Deserialize;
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
    #[arg(long)]
    pub workers: Option<usize>,
    /// Simulation threads per worker.
    #[arg(long, default_value_t = 1)]
    pub threads_per_worker: usize,
    /// The campaign folder (default: ./runs/<campaign name>).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// The coordinator's lease timeout (passed to `meander serve`).
    #[arg(long)]
    pub lease_timeout: Option<String>,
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
/// [`coordinator::server::DRAIN_LIMIT`] has passed, so that the workers' last report and
/// release reach it (at the same SIGTERM it stopped at once, their calls were
/// refused, and each lease later expired and cost an attempt). Linux sends it when
/// the thread that spawned the child exits: every child is spawned from the main
/// thread, which lives as long as the run.
fn dies_with_parent(cmd: &mut Command, signal: libc::c_int) -> &mut Command {
    use std::os::unix::process::CommandExt;
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: the closure runs in the child between fork and exec and only makes
    // async-signal-safe calls (prctl, getppid, raise).
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, signal) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent died before the prctl: nobody will send the signal. (Raised
            // before the exec, SIGUSR2 ends the coordinator, which has served nothing.)
            if libc::getppid() != parent {
                libc::raise(signal);
            }
            Ok(())
        })
    }
}

fn terminate(child: &Child) {
    // SAFETY: kill(2) with a pid we spawned and still own (not yet reaped).
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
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

/// Stops the workers within `grace` in all (SIGTERM at once if `terminate_workers`,
/// else only to those still running half way: a finished campaign's workers exit by
/// themselves), killing those that do not, then the coordinator within 15 s.
fn shut_down(children: &mut [Option<Child>], coordinator: &mut Child, terminate_workers: bool, grace: Duration) {
    if terminate_workers {
        for c in children.iter().flatten() {
            terminate(c);
        }
    }
    let end = Instant::now() + grace;
    for c in children.iter_mut().flatten() {
        let left = end.saturating_duration_since(Instant::now());
        if !wait_or_kill_after_term(c, left) {
            eprintln!("a worker did not stop within {} s and was killed", grace.as_secs());
        }
    }
    terminate(coordinator);
    if !wait_or_kill(coordinator, Duration::from_secs(15)) {
        eprintln!("the coordinator did not stop within 15 s and was killed");
    }
}

/// Without a terminal, a progress line this often.
const STATUS_LINE_EVERY: Duration = Duration::from_secs(10);

/// A child's error output for a message of this process: trimmed, without the
/// child's own leading `error: ` (which `main` puts before this one's).
fn child_error(stderr: &[u8]) -> String {
    let text = String::from_utf8_lossy(stderr);
    let text = text.trim();
    text.strip_prefix("error: ").unwrap_or(text).to_string()
}

/// The most workers `meander run` starts on one machine.
const MAX_WORKERS: usize = 1024;

pub fn run(a: RunArgs) -> Result<()> {
    // Read and checked as `meander init` will, so that a bad spec is refused in
    // init's words (with its line and column) before anything is created.
    let spec = coordinator::campaign::read_spec(&a.spec)?;
    let dir = match &a.dir {
        Some(d) => d.clone(),
        None => {
            // The name becomes one folder under ./runs: never a path that leaves it.
            let mut parts = Path::new(&spec.name).components();
            let single = matches!((parts.next(), parts.next()), (Some(std::path::Component::Normal(_)), None));
            if !single || spec.name.contains('/') {
                refuse!(
                    "the campaign name {:?} is not a plain folder name, so it cannot go under ./runs: give --dir",
                    spec.name
                );
            }
            PathBuf::from("runs").join(&spec.name)
        }
    };
    let workers = a.workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if workers == 0 {
        refuse!("--workers must be at least 1");
    }
    if workers > MAX_WORKERS {
        refuse!("--workers {workers}: at most {MAX_WORKERS} (one per core, with --threads-per-worker 1, is fastest)");
    }
    schemas::check_threads("--threads-per-worker", a.threads_per_worker).map_err(refused)?;
    // Checked as `meander serve` will, so that a bad value fails before the campaign
    // is created.
    let lease_timeout = a.lease_timeout.as_deref().unwrap_or(coordinator::server::DEFAULT_LEASE_TIMEOUT);
    let lease_timeout_ms = coordinator::server::check_timeouts(lease_timeout, None)?.0;
    let meander = std::env::current_exe().context("cannot find the meander executable")?;
    let worker_bin = sibling_binary("meander-worker")?;

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone())?;
    }

    // 1. init, or check that an existing folder has the same spec (resume). In its
    // own process group, so that a Ctrl-C (which the terminal sends to the whole
    // foreground group) does not cut it short: it finishes (it leaves a whole
    // campaign or nothing), and then the run stops.
    let init = Command::new(&meander)
        .arg("init")
        .arg(&a.spec)
        .arg("--dir")
        .arg(&dir)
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
    if stop.load(Ordering::Relaxed) {
        eprintln!(
            "stopped before the coordinator started (meander init was let finish: the campaign folder is \
             complete). Run the same command again to start it."
        );
        return Ok(());
    }

    // 2. the coordinator, on a free loopback port. A URL file left by a coordinator
    // that no longer runs is removed (so that the one started now is waited for, not
    // the old address); one that another coordinator, still serving, wrote is kept,
    // and the one started here says that the folder is taken.
    let url_file = dir.join("coordinator.url");
    if !coordinator::folder::lock_is_held(&dir) {
        let _ = std::fs::remove_file(&url_file);
    }
    let mut serve = Command::new(&meander);
    serve.arg("serve").arg("--dir").arg(&dir).args(["--bind", "127.0.0.1:0"]);
    if let Some(t) = &a.lease_timeout {
        serve.args(["--lease-timeout", t]);
    }
    let mut coordinator = dies_with_parent(&mut serve, libc::SIGUSR2)
        .stdin(Stdio::null())
        .stdout(log_file(&dir, "coordinator.log")?)
        .stderr(log_file(&dir, "coordinator.log")?)
        .process_group(0)
        .spawn()
        .context("cannot start meander serve")?;
    let token = std::fs::read_to_string(dir.join("token"))
        .with_context(|| format!("cannot read {}", dir.join("token").display()))?;
    let started = Instant::now();
    // It may wait up to READERS_WAIT for commands reading the database, and loading a
    // large campaign takes a while: given up on only after that.
    let limit = coordinator::folder::READERS_WAIT + Duration::from_secs(60);
    let mut told_slow = false;
    let http = loop {
        if let Ok(Some(st)) = coordinator.try_wait() {
            let log = dir.join("logs/coordinator.log");
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            let last = text.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("(nothing logged)");
            bail!(
                "meander serve exited ({st}) before it was ready: {} (log: {})",
                child_error(last.as_bytes()),
                log.display()
            );
        }
        // Only once the URL file is our coordinator's: it writes its pid first.
        let ours = coordinator::folder::recorded_pid(&dir) == Some(coordinator.id() as i32);
        if ours
            && let Ok(u) = std::fs::read_to_string(&url_file)
            && !u.trim().is_empty()
        {
            let h = CoordinatorClient::new(&u, &token);
            if h.health() {
                break h;
            }
        }
        if stop.load(Ordering::Relaxed) {
            terminate(&coordinator);
            wait_or_kill(&mut coordinator, Duration::from_secs(15));
            eprintln!(
                "stopped before the coordinator was ready (it is stopped again). Run the same command again to resume."
            );
            return Ok(());
        }
        if started.elapsed() > limit {
            terminate(&coordinator);
            wait_or_kill(&mut coordinator, Duration::from_secs(5));
            bail!("the coordinator did not start within {} s: see its log in {}/logs", limit.as_secs(), dir.display());
        }
        if started.elapsed() > Duration::from_secs(30) && !told_slow {
            eprintln!(
                "meander run: the coordinator has not started after 30 s; waiting (at most {} s; its log: \
                 {}/logs/coordinator.log)",
                limit.as_secs(),
                dir.display()
            );
            told_slow = true;
        }
        std::thread::sleep(Duration::from_millis(50));
    };

    // 3. the workers.
    let spawn_worker = |i: usize| -> Result<Child> {
        dies_with_parent(&mut Command::new(&worker_bin), libc::SIGTERM)
            .arg("--server-file")
            .arg(&url_file)
            .arg("--token-file")
            .arg(dir.join("token"))
            .args(["--threads", &a.threads_per_worker.to_string()])
            .args(["--max-idle", "never", "--name", &format!("local-{i}")])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log_file(&dir, &format!("worker-{i}.log"))?)
            .process_group(0)
            .spawn()
            .context("cannot start meander-worker")
    };
    let mut children: Vec<Option<Child>> = Vec::new();
    for i in 0..workers {
        match spawn_worker(i) {
            Ok(c) => children.push(Some(c)),
            Err(e) => {
                // Leave nothing running: the workers started so far, then the coordinator.
                shut_down(&mut children, &mut coordinator, true, Duration::from_secs(20));
                return Err(e.context(format!("after starting {i} of {workers} workers (all stopped again)")));
            }
        }
    }
    eprintln!(
        "campaign {} in {}: coordinator {}, {workers} worker(s) (logs in {}/logs)",
        spec.name,
        dir.display(),
        http.base(),
        dir.display()
    );

    // 4. progress until done, Ctrl-C, or every worker gone.
    let per_task_time = (spec.time + spec.equilibrate) * f64::from(spec.run.tracers_per_task);
    let tty = console_is_tty();
    let bar = if tty {
        let b = ProgressBar::new(0);
        b.set_style(
            ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30.cyan/blue} {pos}/{len} tasks  {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        b.enable_steady_tick(Duration::from_millis(200));
        b
    } else {
        ProgressBar::hidden()
    };
    // Lines that must be seen with or without a terminal: a hidden bar prints nothing.
    let say = |line: String| if tty { bar.println(line) } else { eprintln!("{line}") };
    let mut last_line = Instant::now();
    let mut rate: Option<(Instant, f64, Option<f64>)> = None;
    let (mut sim_rate, mut ev_rate) = (0.0f64, None::<f64>);
    let mut final_counts = Counts::default();
    let mut failures = 0usize;
    // The task counts are asked for at every look (one small query); the whole
    // status document (a pass over every task) only as often as it is shown: for
    // the bar every 2 s, without a terminal at each 10 s line, and never more than
    // a twentieth of the time (a campaign so large that building it takes long).
    let full_every = if tty { Duration::from_secs(2) } else { STATUS_LINE_EVERY };
    let mut next_full = Instant::now();
    let mut sim = 0.0f64;
    let mut has_events = false;
    let mut status_failing = false;
    let outcome = loop {
        if stop.load(Ordering::Relaxed) {
            break Outcome::Interrupted;
        }
        if let Ok(Some(st)) = coordinator.try_wait() {
            break Outcome::CoordinatorDied(st.to_string());
        }
        for (i, slot) in children.iter_mut().enumerate() {
            if let Some(c) = slot
                && let Ok(Some(st)) = c.try_wait()
            {
                if !st.success() {
                    failures += 1;
                    say(format!(
                        "worker {i} exited ({st}): see {}",
                        dir.join(format!("logs/worker-{i}.log")).display()
                    ));
                }
                *slot = None;
            }
        }
        let live = children.iter().flatten().count() as u64;
        let looked = if Instant::now() >= next_full {
            let asked = Instant::now();
            let got = http.get_json::<Status>("/v1/status");
            next_full = Instant::now() + full_every.max(asked.elapsed() * 20);
            got.map(|s| {
                sim = s.points.iter().map(|p| p.simulated_time).sum();
                has_events = s.events.is_some();
                let now = Instant::now();
                match rate {
                    Some((t0, sim0, ev0)) => {
                        let dt = now.duration_since(t0).as_secs_f64();
                        if dt >= 2.0 {
                            let r = (sim - sim0) / dt;
                            sim_rate = if sim_rate == 0.0 { r } else { 0.7 * sim_rate + 0.3 * r };
                            ev_rate = match (s.events, ev0) {
                                (Some(e), Some(e0)) => Some((e - e0) / dt),
                                _ => None,
                            };
                            rate = Some((now, sim, s.events));
                        }
                    }
                    None => rate = Some((now, sim, s.events)),
                }
                s.tasks
            })
        } else {
            http.get_json::<Counts>("/v1/task-counts")
        };
        match looked {
            Ok(counts) => {
                status_failing = false;
                let total = counts.total();
                let goal = per_task_time * total as f64;
                let eta = if sim_rate > 0.0 { fmt_duration((goal - sim).max(0.0) / sim_rate) } else { "?".into() };
                // Leases no local worker holds: another machine's workers, or those
                // of workers that died (a killed run's): they come back to the queue
                // when they expire, and until then the local workers may wait idle.
                let elsewhere = counts.running.saturating_sub(live);
                let msg = format!(
                    "sim time {:.3e}/{:.3e} ({:.1}%)  {}  running {}{}  failed {}  ETA {eta}",
                    sim,
                    goal,
                    100.0 * sim / goal.max(1e-300),
                    match ev_rate {
                        Some(e) => format!("{e:.3e} events/s"),
                        // Until a second look gives a rate, in the unit that follows.
                        None if has_events => "? events/s".to_string(),
                        None => format!("{sim_rate:.3e} sim-time/s"),
                    },
                    counts.running,
                    if elsewhere > 0 {
                        format!(
                            " ({elsewhere} not by a local worker: elsewhere, or a dead worker's, re-queued \
                             once it expires, within {})",
                            fmt_duration(lease_timeout_ms as f64 / 1000.0)
                        )
                    } else {
                        String::new()
                    },
                    counts.failed,
                );
                bar.set_length(total);
                bar.set_position(counts.done + counts.failed);
                bar.set_message(msg.clone());
                if !tty && last_line.elapsed() >= STATUS_LINE_EVERY {
                    eprintln!("{}/{} tasks  {msg}", counts.done + counts.failed, total);
                    last_line = Instant::now();
                }
                final_counts = counts;
                if counts.finished() {
                    break Outcome::Done;
                }
            }
            Err(e) => {
                // Once per outage, not at every look.
                if !status_failing {
                    say(format!("cannot read the coordinator's status: {e:#}"));
                }
                status_failing = true;
            }
        }
        if children.iter().all(Option::is_none) {
            break Outcome::WorkersGone;
        }
        sleep_unless(Duration::from_millis(500), &stop);
    };
    bar.finish_and_clear();

    // 5. shut down in order: workers (they checkpoint and release), then the coordinator.
    let grace = match outcome {
        Outcome::Done => Duration::from_secs(15),
        _ => Duration::from_secs(30),
    };
    shut_down(&mut children, &mut coordinator, !matches!(outcome, Outcome::Done), grace);

    let results = format!("meander results --dir {} --format csv", dir.display());
    match outcome {
        Outcome::Done => {
            eprintln!(
                "campaign {} complete: {} task(s) done, {} failed, in {}",
                spec.name,
                final_counts.done,
                final_counts.failed,
                fmt_duration(started.elapsed().as_secs_f64())
            );
            eprintln!("results are in {} (campaign.db); print them with:", dir.display());
            eprintln!("  {results}");
            // A campaign whose tasks failed for good is not done: exit status 1, so
            // that a script running it can tell (README, "Exit status").
            if final_counts.failed > 0 {
                bail!(
                    "{} task(s) failed: see meander status --dir {}; meander retry --dir {} queues them again",
                    final_counts.failed,
                    dir.display(),
                    dir.display()
                );
            }
            Ok(())
        }
        Outcome::Interrupted => {
            eprintln!(
                "stopped: the workers checkpointed and released their tasks. Run the same command again to resume; results so far: {results}"
            );
            Ok(())
        }
        Outcome::CoordinatorDied(st) => bail!(
            "the coordinator exited ({st}): see {}/logs/coordinator.log; run the same command again to resume",
            dir.display()
        ),
        Outcome::WorkersGone => bail!(
            "every worker exited ({failures} with an error) before the campaign was done: see {}/logs; run the same command again to resume",
            dir.display()
        ),
    }
}

enum Outcome {
    Done,
    Interrupted,
    CoordinatorDied(String),
    WorkersGone,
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
