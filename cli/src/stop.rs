//! `meander stop --dir D [--now]`: asks the coordinator that serves D to stop, over
//! its API (`POST /v1/stop`, with the campaign's token), so that it works from any
//! host that sees the folder (a login node, for a coordinator running as a SLURM
//! job), then waits until it is gone: it no longer answers, and it has removed its
//! pid file or let go of the folder's lock (which it does last).

use crate::output::outln;
use anyhow::{Result, bail};
use coordinator::client::CoordinatorClient;
use coordinator::folder;
use schemas::duration;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct StopArgs {
    /// The campaign folder.
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    /// Stop at once, as SIGTERM does, instead of draining first.
    #[arg(long)]
    pub now: bool,
    /// How long to wait for the coordinator to be gone (a duration: 90, 90s, 5m).
    #[arg(long, default_value = "2m", value_parser = duration::parse)]
    pub timeout: Duration,
}

/// `dir` as a campaign folder: the commands that control one refuse any other folder
/// as a failure (exit status 1), changing nothing.
pub fn require_campaign(dir: &Path) -> Result<()> {
    coordinator::queue::require_campaign(dir).map_err(|e| anyhow::anyhow!("{e:#}"))
}

pub fn run(a: StopArgs) -> Result<()> {
    require_campaign(&a.dir)?;
    let Some(coordinator) = CoordinatorClient::serving(&a.dir)? else {
        bail!("no coordinator serves {}: nothing to stop", a.dir.display());
    };
    let asked: schemas::OkResponse =
        coordinator.post_json("/v1/stop", &schemas::StopRequest { drain: !a.now }).map_err(|e| {
            e.context(
                "the coordinator did not take the stop (one older than `meander stop` has no such route: stop \
                       it with SIGTERM or SIGUSR2 on its host)",
            )
        })?;
    debug_assert!(asked.ok);
    tracing::info!(
        "asked the coordinator at {} to stop{}",
        coordinator.base(),
        if a.now { " at once" } else { " once its running leases have ended" }
    );
    let started = Instant::now();
    while !gone(&coordinator, &a.dir) {
        if started.elapsed() >= a.timeout {
            bail!(
                "the coordinator at {} has not stopped within {} s (it was asked to); see its log",
                coordinator.base(),
                a.timeout.as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    outln!("the coordinator of {} has stopped", a.dir.display());
    Ok(())
}

/// Whether the coordinator is gone: it no longer answers, and its pid file is
/// removed or its lock let go (one killed before it could remove its pid file).
fn gone(coordinator: &CoordinatorClient, dir: &Path) -> bool {
    !coordinator.health() && (!dir.join(folder::PID_FILE).exists() || !folder::lock_is_held(dir))
}
