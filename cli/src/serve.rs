//! `meander serve --dir D`: the coordinator ([`coordinator::server`]).
//!
//! It parses the flags and calls the server: nothing of the serving lives here.

use anyhow::Result;
use coordinator::server::{self, DEFAULT_LEASE_TIMEOUT, ServeConfig};
use schemas::duration;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// The campaign folder (made by `meander init`).
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    /// Address to listen on. Default: the address of the last run (from
    /// D/coordinator.url) if it is free, else 127.0.0.1 on a free port.
    #[arg(long)]
    pub bind: Option<String>,
    /// A lease ends this long after its last report or heartbeat (a duration: 90,
    /// 90s, 500ms, 5m, 2h, 1d; at least 1s).
    #[arg(long, default_value = DEFAULT_LEASE_TIMEOUT, value_parser = duration::parse)]
    pub lease_timeout: Duration,
    /// When a commit reaches the disk: `normal` (every acknowledged report survives
    /// a crash or SIGKILL of the coordinator; a power loss may roll back the last
    /// seconds) or `full` (fsync at every commit: survives power loss, slower).
    #[arg(long, value_enum, default_value = "normal")]
    pub sync: SyncMode,
    /// How often workers are asked to send heartbeats (a duration, shorter than the
    /// lease timeout) [default: 5s, or a third of the lease timeout if that is shorter].
    #[arg(long, value_parser = duration::parse)]
    pub heartbeat: Option<Duration>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SyncMode {
    Normal,
    Full,
}

pub fn run(a: ServeArgs) -> Result<()> {
    let (lease_timeout_ms, heartbeat_ms) = server::check_timeouts(a.lease_timeout, a.heartbeat)?;
    server::run(ServeConfig {
        dir: a.dir,
        bind: a.bind,
        lease_timeout_ms,
        heartbeat_ms,
        full_sync: a.sync == SyncMode::Full,
        build: crate::provenance::BUILD,
    })
}
