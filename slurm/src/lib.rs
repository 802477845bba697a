//! SLURM support for meander: sbatch scripts, submission, array splitting, job
//! states and the autoscaler.
//!
//! This crate knows nothing of campaign folders, databases or HTTP (it may read the
//! `schemas` documents of recorded jobs); the `meander` binary uses it to
//! - render the sbatch script of a worker array job ([`script::render_worker_script`]) or
//!   of the coordinator itself ([`script::render_coordinator_script`]),
//! - split a large number of workers over several array submissions so that no index
//!   reaches the cluster's `MaxArraySize` ([`array::split_array`],
//!   [`config::SlurmConfig::max_array_size`]),
//! - submit, query and cancel jobs through the [`command::SlurmCommands`] trait, whose
//!   real implementation [`command::SlurmCli`] runs `sbatch`, `squeue`, `scontrol`,
//!   `sacct` and `scancel` (a fake implementation lets callers be tested without SLURM),
//! - parse what those commands print ([`jobs`], [`config`]),
//! - show a campaign's recorded jobs as SLURM sees them ([`job_status`]),
//! - decide when to submit more workers ([`autoscale`], a pure state machine),
//! - and, inside a job, find out how much walltime is left ([`walltime`]).
//!
//! [`fake::FakeSlurm`] stands in for SLURM in the tests of code that drives it.
//!
//! Dependencies: std, serde, thiserror and `schemas` (the job records).

pub mod array;
pub mod autoscale;
pub mod command;
pub mod config;
pub mod fake;
pub mod job_status;
pub mod jobs;
pub mod script;
pub mod walltime;

pub use array::{ArrayError, split_array};
pub use autoscale::{AutoscalePolicy, Autoscaler, Decision, Observation, WaitReason, count_workers};
pub use command::{CommandError, SlurmCli, SlurmCommands};
pub use config::{ConfigError, SlurmConfig};
pub use jobs::{ArrayPart, JobInfo, JobParseError, JobRef, JobState, QueueEntry, SacctEntry, SubmittedJob};
pub use script::{
    CoordinatorJobSpec, JobResources, ScriptError, TimeLimit, WorkerJobSpec, render_coordinator_script,
    render_worker_script, shell_escape,
};
pub use walltime::{SlurmEnv, SlurmTimestamp, TimeError, remaining_walltime};
