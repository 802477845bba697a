//! `meander-worker`: leases tasks from the coordinator, runs their tracers on a rayon
//! pool in short slices of wall time, reports snapshot + checkpoint every
//! `checkpoint_every`, heartbeats from its own thread, and on SIGTERM/SIGINT/SIGUSR1
//! (or when a SLURM job's walltime runs low) checkpoints, releases and exits 0.
//!
//! - [`api`]: the coordinator's HTTP API behind the [`api::Api`] trait (ureq);
//! - [`retry`]: backoff with jitter and the unreachable limit;
//! - [`task`]: one task's tracers, slices, snapshot and checkpoint;
//! - [`run`]: the lease/run/report loop.
//!
//! It may not open a campaign's database or write in its folder: it reaches the
//! campaign only through the coordinator's HTTP API (reading the URL and token files
//! it is given), and what it holds is lost on a SIGKILL only back to its last report.

pub mod api;
pub mod protocol;
pub mod retry;
pub mod run;
pub mod task;
