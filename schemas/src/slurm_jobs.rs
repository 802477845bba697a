//! The SLURM jobs of a campaign as the coordinator records them (`POST` and `GET
//! /v1/slurm-jobs`) and as `meander status` shows them.
//!
//! Types and their checks only: no I/O; the producers fill them in.

use serde::{Deserialize, Serialize};

/// One recorded SLURM job of the campaign (`GET /v1/slurm-jobs`, oldest first).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordedJob {
    pub job_id: u64,
    pub kind: String,
    pub array_size: u64,
}

/// What is stored about a submitted job (`POST /v1/slurm-jobs` carries it).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmJobRecord {
    pub job_id: u64,
    /// `worker` or `coordinator`.
    pub kind: String,
    pub array_size: u64,
    /// Which command submitted it (`submit`, `autoscale`, `coordinator`).
    pub submitted_by: String,
    /// The time limit as sbatch reads it.
    pub time_limit: String,
    pub cluster: Option<String>,
    pub script: String,
}

impl SlurmJobRecord {
    /// Why the coordinator refuses to store it, if it does.
    pub fn invalid(&self) -> Option<String> {
        if self.kind != "worker" && self.kind != "coordinator" {
            return Some(format!("kind {:?}: must be \"worker\" or \"coordinator\"", self.kind));
        }
        // Every CHECK of the table, so that the insert cannot fail on what was sent
        // (the coordinator writes it in a batch with other requests).
        if self.job_id == 0
            || self.job_id > i64::MAX as u64
            || self.array_size == 0
            || self.array_size > i64::MAX as u64
        {
            return Some(format!("job id {} or array size {} out of range", self.job_id, self.array_size));
        }
        None
    }
}

/// One line of the `slurm_jobs` list in `meander status --format json`.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Eq)]
pub struct SlurmJobStatus {
    /// As SLURM spells it: `123` (a job), `123_4` (an array element), `123_[5-9%2]`
    /// (the array's pending rest).
    pub job_id: String,
    /// SLURM's state (`PENDING`, `RUNNING`, `COMPLETED`, `TIMEOUT`, ...); `ENDED` when
    /// SLURM no longer lists the job (it ended more than MinJobAge ago); `UNKNOWN` when
    /// squeue could not be asked.
    pub state: String,
    /// `worker` or `coordinator`.
    pub kind: String,
}
