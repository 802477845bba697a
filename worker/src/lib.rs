//! `meander-worker`: leases tasks from the coordinator, runs their tracers on a rayon
//! pool in short slices of wall time, reports snapshot + checkpoint every
//! `checkpoint_every`, heartbeats from its own thread, and on SIGTERM/SIGINT/SIGUSR1
//! (or when a SLURM job's walltime runs low) checkpoints, releases and exits 0.
//!
//! - [`api`]: the coordinator's HTTP API behind the [`api::Api`] trait (ureq);
//! - [`retry`]: backoff with jitter and the unreachable limit;
//! - [`task`]: one task's tracers, slices, snapshot and checkpoint;
//! - [`run`]: the lease/run/report loop.

pub mod api;
pub mod protocol;
pub mod retry;
pub mod run;
pub mod task;
