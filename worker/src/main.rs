//! `meander-worker --server URL --token-file F [--threads N]`: see the crate docs.

use anyhow::{Context, Result, bail};
use clap::{CommandFactory, FromArgMatches, Parser};
use host::refused;
use schemas::duration;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;
use worker::api::{HttpApi, Server};
use worker::run::{Config, Control, Exit, Fatal};

#[derive(Parser, Debug)]
#[command(
    name = "meander-worker",
    version,
    about = "Leases meander tasks from a coordinator, runs them, checkpoints and reports"
)]
#[command(group(clap::ArgGroup::new("coordinator").required(true).args(["server", "server_file"])))]
struct Args {
    /// The coordinator's URL, e.g. http://10.0.0.5:8787.
    #[arg(long)]
    server: Option<String>,
    /// A file holding the coordinator's URL (D/coordinator.url), re-read on every call
    /// so the worker follows a coordinator restarted on a new port.
    #[arg(long)]
    server_file: Option<PathBuf>,
    /// The campaign's token file (D/token, mode 0600).
    #[arg(long)]
    token_file: PathBuf,
    /// Simulation threads (default: SLURM_CPUS_PER_TASK, else all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Exit after this long with nothing to lease while tasks still run elsewhere
    /// (a duration: 90, 90s, 5m, 2h, 1d; or never). The default, never, waits for
    /// them (a dead worker's task comes back to the queue); the worker always exits
    /// once the campaign is done.
    #[arg(long, default_value = "never", value_parser = duration::parse_or_never)]
    max_idle: Duration,
    /// Exit with an error when the coordinator stays unreachable this long (a
    /// duration: 90, 90s, 500ms, 5m, 2h, 1d).
    #[arg(long, default_value = "120s", value_parser = duration::parse)]
    unreachable_timeout: Duration,
    /// In a time-limited job: stop taking work, checkpoint and release this long (a
    /// duration) before the job's end (from MEANDER_SLURM_JOB_END, or squeue's time left). Default: the
    /// job script's signal lead (MEANDER_SLURM_SIGNAL_LEAD), else 120 s.
    #[arg(long, value_parser = duration::parse)]
    walltime_margin: Option<Duration>,
    /// The name the coordinator shows for this worker (default: host-pid).
    #[arg(long)]
    name: Option<String>,
    /// Wall time of one slice of simulation between looks at signals and clocks.
    #[arg(long, default_value = "500ms", value_parser = duration::parse, hide = true)]
    slice: Duration,
    #[command(flatten)]
    log: host::log::LogArgs,
}

/// The job's end in unix seconds: MEANDER_SLURM_JOB_END, else squeue's time left.
fn job_end() -> Option<i64> {
    let env = slurm::SlurmEnv::from_env();
    if let Some(end) = env.job_end_unix {
        return Some(end);
    }
    let job = env.job_ref()?;
    let out = std::process::Command::new("squeue")
        .args(["--noheader", "--format=%L", &format!("--jobs={job}")])
        .stderr(std::process::Stdio::null())
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let left = slurm::walltime::parse_slurm_duration(text.lines().next()?.trim()).ok()??;
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).ok()?.as_secs() as i64;
    Some(now + left as i64)
}

fn main() -> ExitCode {
    if sim_core::cpu::lacks_build_features() {
        // Plain writes of constant text: this CPU cannot run the formatting code
        // as this build compiled it.
        use std::io::Write;
        let _ = std::io::stderr().write_all(b"meander-worker: ");
        let _ = std::io::stderr().write_all(sim_core::cpu::REFUSAL.as_bytes());
        return ExitCode::from(host::FAILED);
    }
    host::platform::watch_lifeline();
    let mut cmd = host::argv::negative_numbers_everywhere(Args::command());
    cmd.build();
    let words = host::argv::join_hyphen_numbers(&cmd, std::env::args_os().collect());
    let args = match cmd.try_get_matches_from_mut(words).and_then(|m| Args::from_arg_matches(&m)) {
        Ok(a) => a,
        Err(e) if !e.use_stderr() => {
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // One line, as meander says it: what was wrong, and where to look.
            use std::io::Write;
            let line = host::argv::one_line(&e.render().to_string());
            let _ = writeln!(std::io::stderr(), "{line} (see meander-worker --help)");
            return ExitCode::from(host::USAGE);
        }
    };
    match real_main(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The command's end, as meander says it: one line, not a log line.
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "error: {e:#}");
            ExitCode::from(host::exit_status(&e))
        }
    }
}

fn real_main(args: Args) -> Result<()> {
    let name = args.name.clone().unwrap_or_else(|| format!("{}-{}", host::platform::hostname(), std::process::id()));
    args.log.init(format!("worker[{name}]"));
    let ctl = Control::new();
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        // A second TERM/INT ends the process at once.
        signal_hook::flag::register_conditional_shutdown(sig, 1, ctl.stop.clone())?;
        signal_hook::flag::register(sig, ctl.stop.clone())?;
    }
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, ctl.stop.clone())?;

    let (token, warning) = host::token::read(&args.token_file)?;
    if let Some(w) = warning {
        tracing::warn!("{w}");
    }
    let server = match (args.server.clone(), args.server_file.clone()) {
        (Some(u), _) => Server::Url(u),
        (None, Some(f)) => Server::File(f),
        (None, None) => bail!("give --server URL or --server-file FILE"),
    };
    // A URL that can never work is refused now, not retried for --unreachable-timeout.
    server.check().map_err(refused)?;
    let cfg = config(&args, name)?;
    let threads = cfg.threads;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("sim-{i}"))
        .build()
        .context("cannot start the simulation threads")?;
    tracing::info!(
        "worker {} starting: {} thread(s), coordinator {}{}",
        cfg.name,
        threads,
        match &server {
            Server::Url(u) => u.clone(),
            Server::File(f) => format!("from {}", f.display()),
        },
        cfg.walltime_left().map(|l| format!(", walltime left {} s", l.as_secs())).unwrap_or_default()
    );
    let api = Arc::new(HttpApi::new(server, &token));
    match worker::run::run(api, &cfg, &ctl, &pool) {
        Ok((exit, stats)) => {
            let why = match exit {
                Exit::CampaignDone => "the campaign is done",
                Exit::Idle => "idle for --max-idle",
                Exit::Signal => "asked to stop",
                Exit::Walltime => "the job's walltime is nearly over",
            };
            tracing::info!(
                "exiting ({why}): {} task(s) done, {} released, {} dropped, {} failed, {} reports",
                stats.tasks_done,
                stats.tasks_released,
                stats.tasks_dropped,
                stats.tasks_failed,
                stats.reports
            );
            Ok(())
        }
        Err(Fatal::Unreachable(u)) => {
            Err(anyhow::anyhow!("{u}. Work since the last acknowledged checkpoint will be redone later."))
        }
        Err(Fatal::Api(e)) => Err(e.into()),
    }
}

/// The worker's [`Config`] from its flags and its job's environment.
fn config(args: &Args, name: String) -> Result<Config> {
    let env = slurm::SlurmEnv::from_env();
    let threads = match args.threads {
        Some(n) => {
            schemas::check_threads("--threads", n).map_err(refused)?;
            n
        }
        None => env
            .cpus_per_task
            .map(|c| c as usize)
            .filter(|&c| c > 0)
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
    };
    Ok(Config {
        name,
        threads,
        max_idle: (args.max_idle != Duration::MAX).then_some(args.max_idle),
        unreachable_timeout: args.unreachable_timeout,
        job_end_unix: job_end(),
        walltime_margin: args.walltime_margin.unwrap_or_else(|| {
            std::env::var("MEANDER_SLURM_SIGNAL_LEAD")
                .ok()
                .and_then(|v| v.trim().parse::<u64>().ok())
                .map_or(Duration::from_secs(120), Duration::from_secs)
        }),
        slice: args.slice.max(Duration::from_millis(10)),
    })
}
