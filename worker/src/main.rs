//! `meander-worker --server URL --token-file F [--threads N]`: see the crate docs.

use anyhow::{Context, Result, bail};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;
use worker::api::{HttpApi, Server};
use worker::run::{Config, Control, Exit, Fatal};
use worker::{log, parse_duration};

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
    /// Exit after this long with nothing to lease while tasks still run elsewhere.
    /// The default, "never", waits for them (a dead worker's task comes back to the
    /// queue); the worker always exits once the campaign is done.
    #[arg(long, default_value = "never")]
    max_idle: String,
    /// Exit with an error when the coordinator stays unreachable this long.
    #[arg(long, default_value = "120s", value_parser = parse_duration)]
    unreachable_timeout: Duration,
    /// In a time-limited job: stop taking work, checkpoint and release this long before
    /// the job's end (from MEANDER_SLURM_JOB_END, or squeue's time left). Default: the
    /// job script's signal lead (MEANDER_SLURM_SIGNAL_LEAD), else 120 s.
    #[arg(long, value_parser = parse_duration)]
    walltime_margin: Option<Duration>,
    /// The name the coordinator shows for this worker (default: host-pid).
    #[arg(long)]
    name: Option<String>,
    /// Wall time of one slice of simulation between looks at signals and clocks.
    #[arg(long, default_value = "500ms", value_parser = parse_duration, hide = true)]
    slice: Duration,
}

/// A refusal of the command line as given (a flag's value, or the URL found in
/// `--server-file`): exit status 2, as clap's own usage errors; any other error is
/// status 1 (README, "Exit status").
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Refused(String);

/// Exit status 2: the command line or its input was refused.
const USAGE: u8 = 2;
/// Exit status 1: the worker failed once started (or cannot run on this CPU).
const FAILED: u8 = 1;

fn read_token(path: &PathBuf) -> Result<String> {
    use std::os::unix::fs::PermissionsExt;
    let meta = std::fs::metadata(path).with_context(|| format!("cannot read the token file {}", path.display()))?;
    let mode = meta.permissions().mode();
    if mode & 0o077 != 0 {
        log(&format!(
            "warning: the token file {} is readable by others (mode {:o}); chmod 600 it",
            path.display(),
            mode & 0o777
        ));
    }
    let token =
        std::fs::read_to_string(path).with_context(|| format!("cannot read the token file {}", path.display()))?;
    let token = token.trim().to_string();
    if token.is_empty() {
        bail!("the token file {} is empty", path.display());
    }
    Ok(token)
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into())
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

/// `args` with a value that starts with `-` and a digit (`--threads -1`,
/// `--walltime-margin -5s`) joined to its flag (`--threads=-1`), so that the flag's
/// own check refuses it, saying what is allowed, instead of clap reading it as short
/// options (`unexpected argument '-1'`). Every flag of the worker but `--help` and
/// `--version` takes a value and none has a short form, so a flag whose value is
/// missing (`--threads --name w1`) is still said to lack one. (`meander`'s own
/// rewrite also knows subcommands, flags without values and `-inf`.)
fn join_hyphen_numbers(args: impl IntoIterator<Item = std::ffi::OsString>) -> Vec<std::ffi::OsString> {
    let mut out: Vec<std::ffi::OsString> = Vec::new();
    let mut words = args.into_iter().peekable();
    while let Some(word) = words.next() {
        let flag = word
            .to_str()
            .filter(|w| w.starts_with("--") && !w.contains('=') && !matches!(*w, "--" | "--help" | "--version"));
        let number = words.peek().and_then(|w| w.to_str()).filter(|v| {
            v.strip_prefix('-').is_some_and(|rest| rest.starts_with(|c: char| c.is_ascii_digit() || c == '.'))
        });
        match (flag, number) {
            (Some(f), Some(v)) => {
                out.push(format!("{f}={v}").into());
                words.next();
            }
            _ if word == "--" => {
                out.push(word);
                out.extend(words);
                break;
            }
            _ => out.push(word),
        }
    }
    out
}

fn main() -> ExitCode {
    if sim_core::cpu::lacks_build_features() {
        // Plain writes of constant text: this CPU cannot run the formatting code
        // as this build compiled it.
        use std::io::Write;
        let _ = std::io::stderr().write_all(b"meander-worker: ");
        let _ = std::io::stderr().write_all(sim_core::cpu::REFUSAL.as_bytes());
        return ExitCode::from(FAILED);
    }
    let args = match Args::try_parse_from(join_hyphen_numbers(std::env::args_os())) {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(USAGE) } else { ExitCode::SUCCESS };
        }
    };
    match real_main(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            log(&format!("error: {e:#}"));
            ExitCode::from(if e.chain().any(|c| c.is::<Refused>()) { USAGE } else { FAILED })
        }
    }
}

fn real_main(args: Args) -> Result<()> {
    let ctl = Control::new();
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        // A second TERM/INT ends the process at once.
        signal_hook::flag::register_conditional_shutdown(sig, 1, ctl.stop.clone())?;
        signal_hook::flag::register(sig, ctl.stop.clone())?;
    }
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, ctl.stop.clone())?;

    let token = read_token(&args.token_file)?;
    let server = match (args.server, args.server_file) {
        (Some(u), _) => Server::Url(u),
        (None, Some(f)) => Server::File(f),
        (None, None) => bail!("give --server URL or --server-file FILE"),
    };
    // A URL that can never work is refused now, not retried for --unreachable-timeout.
    server.check().map_err(Refused)?;
    let env = slurm::SlurmEnv::from_env();
    let threads = match args.threads {
        Some(n) => {
            schemas::check_threads("--threads", n).map_err(Refused)?;
            n
        }
        None => env
            .cpus_per_task
            .map(|c| c as usize)
            .filter(|&c| c > 0)
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
    };
    let max_idle = match args.max_idle.trim() {
        "never" | "none" | "inf" => None,
        s => Some(parse_duration(s).map_err(|e| Refused(format!("--max-idle: {e}")))?),
    };
    let job_end_unix = job_end();
    let cfg = Config {
        name: args.name.unwrap_or_else(|| format!("{}-{}", hostname(), std::process::id())),
        threads,
        max_idle,
        unreachable_timeout: args.unreachable_timeout,
        job_end_unix,
        walltime_margin: args.walltime_margin.unwrap_or_else(|| {
            std::env::var("MEANDER_SLURM_SIGNAL_LEAD")
                .ok()
                .and_then(|v| v.trim().parse::<u64>().ok())
                .map_or(Duration::from_secs(120), Duration::from_secs)
        }),
        slice: args.slice.max(Duration::from_millis(10)),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("sim-{i}"))
        .build()
        .context("cannot start the simulation threads")?;
    log(&format!(
        "worker {} starting: {} thread(s), coordinator {}{}",
        cfg.name,
        threads,
        match &server {
            Server::Url(u) => u.clone(),
            Server::File(f) => format!("from {}", f.display()),
        },
        cfg.walltime_left().map(|l| format!(", walltime left {} s", l.as_secs())).unwrap_or_default()
    ));
    let api = Arc::new(HttpApi::new(server, &token));
    match worker::run::run(api, &cfg, &ctl, &pool) {
        Ok((exit, stats)) => {
            let why = match exit {
                Exit::CampaignDone => "the campaign is done",
                Exit::Idle => "idle for --max-idle",
                Exit::Signal => "asked to stop",
                Exit::Walltime => "the job's walltime is nearly over",
            };
            log(&format!(
                "exiting ({why}): {} task(s) done, {} released, {} dropped, {} failed, {} reports",
                stats.tasks_done, stats.tasks_released, stats.tasks_dropped, stats.tasks_failed, stats.reports
            ));
            Ok(())
        }
        Err(Fatal::Unreachable(u)) => {
            Err(anyhow::anyhow!("{u}. Work since the last acknowledged checkpoint will be redone later."))
        }
        Err(Fatal::Api(e)) => Err(e.into()),
    }
}
