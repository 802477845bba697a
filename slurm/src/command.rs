//! Running SLURM's commands: the [`SlurmCommands`] trait and its real implementation
//! [`SlurmCli`], which runs `sbatch`, `squeue`, `scontrol`, `sacct` and `scancel` with
//! `std::process::Command`.
//!
//! The `meander slurm` commands hold the trait, so that they are tested with a fake
//! ([`crate::fake::FakeSlurm`]) that records scripts and returns canned states. It
//! parses nothing itself: [`crate::jobs`] and [`crate::config`] read the output.
//!
//! A job that SLURM no longer knows (it ended more than `MinJobAge`, 300 s by default,
//! ago) is not an error: `squeue` and `scontrol show job` then return nothing, and the
//! caller should look at `sacct` where accounting exists, or treat it as gone.

use crate::config::SlurmConfig;
use crate::jobs::{self, JobInfo, JobParseError, JobRef, QueueEntry, SacctEntry, SubmittedJob};
use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

/// A SLURM command that could not be run or did not succeed.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    /// The program is not installed (or not on `PATH`).
    #[error("{program} not found: is SLURM installed and on PATH?")]
    NotFound { program: String },
    /// The program could not be started or talked to.
    #[error("cannot run {program}: {source}")]
    Io {
        program: String,
        #[source]
        source: std::io::Error,
    },
    /// The program ran and failed.
    #[error("{command} failed ({status}): {stderr}")]
    Failed { command: String, status: String, stderr: String },
    /// `sacct` on a cluster without accounting storage.
    #[error("SLURM accounting is disabled on this cluster: sacct cannot be used ({stderr})")]
    AccountingDisabled { stderr: String },
    /// The program's output could not be parsed.
    #[error("cannot understand the output of {program}: {source}")]
    Parse {
        program: String,
        #[source]
        source: JobParseError,
    },
}

/// What the coordinator needs from SLURM.
pub trait SlurmCommands {
    /// Submits a batch script (given on stdin to `sbatch --parsable`).
    fn submit(&self, script: &str) -> Result<SubmittedJob, CommandError>;
    /// The queue records of these jobs (arrays: one record per element, plus one for
    /// the pending rest), including recently finished ones (`--states=all`). No ids
    /// gives no records; ids SLURM has forgotten give none.
    fn squeue(&self, job_ids: &[u64]) -> Result<Vec<QueueEntry>, CommandError>;
    /// `scontrol show config`.
    fn scontrol_show_config(&self) -> Result<SlurmConfig, CommandError>;
    /// `scontrol show job -o ID`: one record per job or array element; empty when SLURM
    /// has forgotten the job.
    fn scontrol_show_job(&self, job_id: u64) -> Result<Vec<JobInfo>, CommandError>;
    /// `sacct -n -P -j IDS --format=JobID,State`; [`CommandError::AccountingDisabled`]
    /// without accounting storage.
    fn sacct(&self, job_ids: &[u64]) -> Result<Vec<SacctEntry>, CommandError>;
    /// `scancel` of jobs, array elements (`123_4`) or whole arrays.
    fn scancel(&self, jobs: &[JobRef]) -> Result<(), CommandError>;
}

/// The real SLURM commands.
#[derive(Debug, Clone, Default)]
pub struct SlurmCli {
    /// Where the programs live; `None` finds them on `PATH`.
    pub bin_dir: Option<PathBuf>,
}

const INVALID_JOB_ID: &str = "Invalid job id specified";

impl SlurmCli {
    /// Commands found on `PATH`.
    pub fn new() -> Self {
        Self::default()
    }

    /// Commands found in `dir`.
    pub fn with_bin_dir(dir: impl Into<PathBuf>) -> Self {
        Self { bin_dir: Some(dir.into()) }
    }

    fn program(&self, name: &str) -> PathBuf {
        match &self.bin_dir {
            Some(d) => d.join(name),
            None => PathBuf::from(name),
        }
    }

    /// Runs `name args`, with `stdin` if given; returns (success, stdout, stderr, status).
    fn run(
        &self,
        name: &str,
        args: &[String],
        stdin: Option<&str>,
    ) -> Result<(bool, String, String, String), CommandError> {
        let mut cmd = Command::new(self.program(name));
        cmd.args(args)
            .stdin(if stdin.is_some() { Stdio::piped() } else { Stdio::null() })
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let io = |source: std::io::Error| CommandError::Io { program: name.to_owned(), source };
        let mut child = cmd.spawn().map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                CommandError::NotFound { program: name.to_owned() }
            } else {
                io(e)
            }
        })?;
        if let Some(text) = stdin
            && let Some(mut pipe) = child.stdin.take()
        {
            // A write error (the program exited early) shows up in its status.
            let _ = pipe.write_all(text.as_bytes());
        }
        let out = child.wait_with_output().map_err(io)?;
        let status = match out.status.code() {
            Some(c) => format!("exit status {c}"),
            None => "killed by a signal".to_owned(),
        };
        Ok((
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).trim().to_owned(),
            status,
        ))
    }

    fn failed(name: &str, args: &[String], status: String, stderr: String) -> CommandError {
        CommandError::Failed {
            command: format!("{name} {}", args.join(" ")).trim_end().to_owned(),
            status,
            stderr: if stderr.is_empty() { "(no message)".to_owned() } else { stderr },
        }
    }

    /// Runs and returns stdout, or `None` when SLURM does not know the job ids.
    fn query(&self, name: &str, args: &[String]) -> Result<Option<String>, CommandError> {
        let (ok, stdout, stderr, status) = self.run(name, args, None)?;
        if ok {
            Ok(Some(stdout))
        } else if stderr.contains(INVALID_JOB_ID) {
            Ok(None)
        } else {
            Err(Self::failed(name, args, status, stderr))
        }
    }
}

fn parse_err(program: &str) -> impl FnOnce(JobParseError) -> CommandError + '_ {
    move |source| CommandError::Parse { program: program.to_owned(), source }
}

fn id_list(ids: &[u64]) -> String {
    ids.iter().map(u64::to_string).collect::<Vec<_>>().join(",")
}

impl SlurmCommands for SlurmCli {
    fn submit(&self, script: &str) -> Result<SubmittedJob, CommandError> {
        let args = vec!["--parsable".to_owned()];
        let (ok, stdout, stderr, status) = self.run("sbatch", &args, Some(script))?;
        if !ok {
            return Err(Self::failed("sbatch", &args, status, stderr));
        }
        jobs::parse_sbatch_parsable(&stdout).map_err(parse_err("sbatch"))
    }

    fn squeue(&self, job_ids: &[u64]) -> Result<Vec<QueueEntry>, CommandError> {
        if job_ids.is_empty() {
            return Ok(Vec::new());
        }
        let args = vec![
            "--noheader".to_owned(),
            "--states=all".to_owned(),
            format!("--format={}", jobs::SQUEUE_FORMAT),
            format!("--jobs={}", id_list(job_ids)),
        ];
        match self.query("squeue", &args)? {
            None => Ok(Vec::new()),
            Some(out) => jobs::parse_squeue(&out).map_err(parse_err("squeue")),
        }
    }

    fn scontrol_show_config(&self) -> Result<SlurmConfig, CommandError> {
        let args = vec!["show".to_owned(), "config".to_owned()];
        let (ok, stdout, stderr, status) = self.run("scontrol", &args, None)?;
        if !ok {
            return Err(Self::failed("scontrol", &args, status, stderr));
        }
        Ok(SlurmConfig::parse(&stdout))
    }

    fn scontrol_show_job(&self, job_id: u64) -> Result<Vec<JobInfo>, CommandError> {
        let args = vec!["show".to_owned(), "job".to_owned(), "-o".to_owned(), job_id.to_string()];
        match self.query("scontrol", &args)? {
            None => Ok(Vec::new()),
            Some(out) => jobs::parse_scontrol_show_job(&out).map_err(parse_err("scontrol")),
        }
    }

    fn sacct(&self, job_ids: &[u64]) -> Result<Vec<SacctEntry>, CommandError> {
        if job_ids.is_empty() {
            return Ok(Vec::new());
        }
        let args = vec![
            "-n".to_owned(),
            "-P".to_owned(),
            format!("--jobs={}", id_list(job_ids)),
            format!("--format={}", jobs::SACCT_FORMAT),
        ];
        let (ok, stdout, stderr, status) = self.run("sacct", &args, None)?;
        if stderr.contains("accounting storage is disabled") {
            return Err(CommandError::AccountingDisabled { stderr });
        }
        if !ok {
            return Err(Self::failed("sacct", &args, status, stderr));
        }
        jobs::parse_sacct(&stdout).map_err(parse_err("sacct"))
    }

    fn scancel(&self, targets: &[JobRef]) -> Result<(), CommandError> {
        if targets.is_empty() {
            return Ok(());
        }
        let args: Vec<String> = targets.iter().map(JobRef::to_string).collect();
        let (ok, _, stderr, status) = self.run("scancel", &args, None)?;
        if !ok {
            return Err(Self::failed("scancel", &args, status, stderr));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_sbatch_is_a_clear_error() {
        let cli = SlurmCli::with_bin_dir("/nonexistent/meander-test-bin");
        let err = cli.submit("#!/bin/bash\n").map(|_| ()).err();
        let Some(err) = err else { panic!("submitted without sbatch") };
        assert!(matches!(err, CommandError::NotFound { .. }));
        assert_eq!(err.to_string(), "sbatch not found: is SLURM installed and on PATH?");
    }

    #[test]
    fn empty_queries_run_nothing() {
        let cli = SlurmCli::with_bin_dir("/nonexistent/meander-test-bin");
        assert!(matches!(cli.squeue(&[]), Ok(v) if v.is_empty()));
        assert!(matches!(cli.sacct(&[]), Ok(v) if v.is_empty()));
        assert!(cli.scancel(&[]).is_ok());
    }
}
