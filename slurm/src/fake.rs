//! A fake SLURM behind [`SlurmCommands`], for the tests of code that drives SLURM
//! (here and in the `meander` binary): it records the scripts it is given and the
//! jobs it is asked to cancel, hands out job ids from 100, and answers `squeue` with
//! the states a test puts in [`FakeSlurm::queue`]. It runs nothing.

use crate::autoscale::AutoscalePolicy;
use crate::command::{CommandError, SlurmCommands};
use crate::config::SlurmConfig;
use crate::jobs::{JobInfo, JobRef, JobState, QueueEntry, SacctEntry, SubmittedJob};
use std::cell::RefCell;

/// See the module doc.
#[derive(Debug, Default)]
pub struct FakeSlurm {
    /// What `scontrol show config` says of MaxArraySize; `None`: scontrol is missing.
    pub max_array_size: Option<u64>,
    /// Every script submitted, in order.
    pub scripts: RefCell<Vec<String>>,
    /// What `squeue` knows (filtered by the ids asked for).
    pub queue: RefCell<Vec<QueueEntry>>,
    /// Every job `scancel` was asked to cancel, in order.
    pub cancelled: RefCell<Vec<JobRef>>,
    /// Whether `sbatch` fails (as a QOS limit makes it).
    pub fail_submit: RefCell<bool>,
}

impl SlurmCommands for FakeSlurm {
    fn submit(&self, script: &str) -> Result<SubmittedJob, CommandError> {
        if *self.fail_submit.borrow() {
            return Err(CommandError::Failed {
                command: "sbatch --parsable".into(),
                status: "exit status 1".into(),
                stderr: "sbatch: error: QOSMaxSubmitJobPerUserLimit".into(),
            });
        }
        let mut s = self.scripts.borrow_mut();
        s.push(script.to_owned());
        Ok(SubmittedJob { job_id: 99 + s.len() as u64, cluster: None })
    }
    fn squeue(&self, ids: &[u64]) -> Result<Vec<QueueEntry>, CommandError> {
        Ok(self.queue.borrow().iter().filter(|q| ids.contains(&q.job.job_id)).cloned().collect())
    }
    fn scontrol_show_config(&self) -> Result<SlurmConfig, CommandError> {
        match self.max_array_size {
            Some(m) => Ok(SlurmConfig::parse(&format!("MaxArraySize            = {m}\n"))),
            None => Err(CommandError::NotFound { program: "scontrol".into() }),
        }
    }
    fn scontrol_show_job(&self, _: u64) -> Result<Vec<JobInfo>, CommandError> {
        Ok(Vec::new())
    }
    fn sacct(&self, _: &[u64]) -> Result<Vec<SacctEntry>, CommandError> {
        Err(CommandError::AccountingDisabled { stderr: String::new() })
    }
    fn scancel(&self, jobs: &[JobRef]) -> Result<(), CommandError> {
        self.cancelled.borrow_mut().extend_from_slice(jobs);
        Ok(())
    }
}

/// A queue record as squeue prints it: a job id (`100`, `100_3`, `100_[2-5%2]`) and
/// a state (`RUNNING`).
///
/// # Panics
/// On an id squeue never prints: a test's own mistake.
pub fn queue_entry(id: &str, state: &str) -> QueueEntry {
    QueueEntry {
        job: JobRef::parse(id).expect("a job id as squeue prints it"),
        state: JobState::parse(state),
        reason: None,
    }
}

/// An autoscaler's limits for tests: at most `max_jobs` workers, 2 submissions a
/// minute, arrays of at most 1001, back-off from 10 s up to 60 s.
pub fn autoscale_policy(max_jobs: u64) -> AutoscalePolicy {
    AutoscalePolicy {
        max_jobs,
        max_submissions_per_minute: 2,
        max_array_size: 1001,
        backoff_initial_ms: 10_000,
        backoff_max_ms: 60_000,
    }
}
