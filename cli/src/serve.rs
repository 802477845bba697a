//! `meander serve --dir D`: the coordinator ([`coordinator::server`]).

use anyhow::Result;
use coordinator::server::{self, DEFAULT_LEASE_TIMEOUT, ServeConfig};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// The campaign folder (made by `meander init`).
    #[arg(long)]
    pub dir: PathBuf,
    /// Address to listen on. Default: the address of the last run (from
    /// D/coordinator.url) if it is free, else 127.0.0.1 on a free port.
    #[arg(long)]
    pub bind: Option<String>,
    /// A lease ends this long after its last report or heartbeat.
    #[arg(long, default_value = DEFAULT_LEASE_TIMEOUT)]
    pub lease_timeout: String,
    /// When a commit reaches the disk: `normal` (every acknowledged report survives
    /// a crash or SIGKILL of the coordinator; a power loss may roll back the last
    /// seconds) or `full` (fsync at every commit: survives power loss, slower).
    #[arg(long, value_enum, default_value = "normal")]
    pub sync: SyncMode,
    /// How often workers are asked to send heartbeats [default: 5s, or a third of
    /// the lease timeout if that is shorter].
    #[arg(long)]
    pub heartbeat: Option<String>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SyncMode {
    Normal,
    Full,
}

pub fn run(a: ServeArgs) -> Result<()> {
    let (lease_timeout_ms, heartbeat_ms) = server::check_timeouts(&a.lease_timeout, a.heartbeat.as_deref())?;
    server::run(ServeConfig {
        dir: a.dir,
        bind: a.bind,
        lease_timeout_ms,
        heartbeat_ms,
        full_sync: a.sync == SyncMode::Full,
    })
}
