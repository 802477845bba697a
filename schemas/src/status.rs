//! A campaign's progress: the `meander.status/1` document (`meander status
//! --format json`, `GET /v1/status`) and its task counts (`GET /v1/task-counts`).
//!
//! Types and their checks only: no I/O; the producers fill them in.

use crate::slurm_jobs::SlurmJobStatus;
use serde::{Deserialize, Serialize};
use sim_core::Radius;

/// Tasks by state: what the lease core holds, the `tasks` object of the status
/// document, and the answer of `GET /v1/task-counts`.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TaskCounts {
    pub queued: u64,
    pub running: u64,
    pub done: u64,
    pub failed: u64,
}

impl TaskCounts {
    /// Counts `n` tasks in the state named `state` as the database spells it; a
    /// state it does not know is counted as failed.
    pub fn add(&mut self, state: &str, n: u64) {
        match state {
            "queued" => self.queued += n,
            "running" => self.running += n,
            "done" => self.done += n,
            _ => self.failed += n,
        }
    }

    pub fn total(&self) -> u64 {
        self.queued + self.running + self.done + self.failed
    }
}

/// One grid point's progress.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct PointStatus {
    pub density: f64,
    pub radius: Radius,
    pub queued: u64,
    pub running: u64,
    pub done: u64,
    pub failed: u64,
    pub simulated_time: f64,
    pub d_estimate: Option<f64>,
    pub d_err: Option<f64>,
}

/// `meander status --format json`.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct StatusDoc {
    pub schema: String,
    pub campaign: String,
    pub tasks: TaskCounts,
    /// Events simulated so far over all tasks (from their latest accepted snapshots):
    /// an addition to DESIGN.md's keys, for rates in progress displays.
    pub events: u64,
    pub points: Vec<PointStatus>,
    /// The campaign's SLURM jobs and their states (only when it has any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm_jobs: Option<Vec<SlurmJobStatus>>,
    /// What produced the document (added by the command that prints it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::Provenance>,
}

impl StatusDoc {
    pub const SCHEMA: &'static str = "meander.status/1";
}
