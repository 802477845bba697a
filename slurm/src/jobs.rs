//! Parsing what SLURM says about jobs: `sbatch --parsable`, `squeue`, `scontrol show
//! job -o` and `sacct -P`.
//!
//! Job ids come as `123` (a job, or the first element of an array), `123_4` (array
//! element 4 of array job 123), `123_[5-9%2]` (the still-pending elements, with their
//! throttle), perhaps followed by a step (`123_4.batch`). All of them parse into a
//! [`JobRef`]. States parse into [`JobState`], which never fails: states this crate does
//! not name become [`JobState::Unknown`]. It parses text only: it runs no command
//! ([`crate::command`] does).

use crate::walltime::SlurmTimestamp;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

/// The `squeue --format` that [`parse_squeue`] reads.
pub const SQUEUE_FORMAT: &str = "%i|%T|%r";
/// The `sacct --format` that [`parse_sacct`] reads (with `-n -P`).
pub const SACCT_FORMAT: &str = "JobID,State";

/// Text from SLURM that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JobParseError {
    /// `sbatch --parsable` printed nothing.
    #[error("sbatch printed no job id")]
    NoJobId,
    /// A job id that is not `N`, `N_M`, `N_[ranges]` or one of those with `.step`.
    #[error("invalid job id {0:?}")]
    InvalidJobId(String),
    /// A line that does not have the expected shape.
    #[error("cannot parse {what} line {line:?}: {reason}")]
    BadLine { what: &'static str, line: String, reason: String },
}

/// The id sbatch gave a new job (for an array: the array job id).
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct SubmittedJob {
    pub job_id: u64,
    /// The cluster name, when sbatch printed `id;cluster` (federations, `--clusters`).
    pub cluster: Option<String>,
}

/// Parses the stdout of `sbatch --parsable`: `12345` or `12345;cluster` (the last
/// non-empty line, should anything come before it).
pub fn parse_sbatch_parsable(stdout: &str) -> Result<SubmittedJob, JobParseError> {
    let line = stdout.lines().map(str::trim).rfind(|l| !l.is_empty()).ok_or(JobParseError::NoJobId)?;
    let (id, cluster) = match line.split_once(';') {
        Some((id, cluster)) => (id.trim(), Some(cluster.trim().to_owned())),
        None => (line, None),
    };
    let job_id = parse_u64(id).ok_or_else(|| JobParseError::InvalidJobId(line.to_owned()))?;
    Ok(SubmittedJob { job_id, cluster: cluster.filter(|c| !c.is_empty()) })
}

fn parse_u64(s: &str) -> Option<u64> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    s.parse().ok()
}

/// The state of a job or array element.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum JobState {
    Pending,
    Running,
    Completing,
    Completed,
    Failed,
    Cancelled,
    Timeout,
    NodeFail,
    Preempted,
    OutOfMemory,
    /// Any other state, as SLURM spelled it (e.g. `SUSPENDED`, `REQUEUED`, `BOOT_FAIL`).
    Unknown(String),
}

/// Unnamed states after which the job will not run again.
const UNKNOWN_FINISHED: &[&str] = &["BOOT_FAIL", "DEADLINE", "REVOKED", "SPECIAL_EXIT"];

impl JobState {
    /// Parses a state as squeue `%T` / scontrol / sacct print it (`CANCELLED by 0` and a
    /// trailing `+` are accepted), or squeue's short codes (`PD`, `R`, `CG`, ...).
    pub fn parse(text: &str) -> JobState {
        let word = text.split_whitespace().next().unwrap_or("").trim_end_matches('+');
        match word.to_ascii_uppercase().as_str() {
            "PENDING" | "PD" => JobState::Pending,
            "RUNNING" | "R" => JobState::Running,
            "COMPLETING" | "CG" => JobState::Completing,
            "COMPLETED" | "CD" => JobState::Completed,
            "FAILED" | "F" => JobState::Failed,
            "CANCELLED" | "CA" => JobState::Cancelled,
            "TIMEOUT" | "TO" => JobState::Timeout,
            "NODE_FAIL" | "NF" => JobState::NodeFail,
            "PREEMPTED" | "PR" => JobState::Preempted,
            "OUT_OF_MEMORY" | "OOM" => JobState::OutOfMemory,
            other => JobState::Unknown(other.to_owned()),
        }
    }

    /// SLURM's name of the state.
    pub fn as_str(&self) -> &str {
        match self {
            JobState::Pending => "PENDING",
            JobState::Running => "RUNNING",
            JobState::Completing => "COMPLETING",
            JobState::Completed => "COMPLETED",
            JobState::Failed => "FAILED",
            JobState::Cancelled => "CANCELLED",
            JobState::Timeout => "TIMEOUT",
            JobState::NodeFail => "NODE_FAIL",
            JobState::Preempted => "PREEMPTED",
            JobState::OutOfMemory => "OUT_OF_MEMORY",
            JobState::Unknown(s) => s,
        }
    }

    /// True once the job has ended and will not run again by itself. `Completing` is not
    /// finished (its processes are still being cleaned up).
    pub fn is_finished(&self) -> bool {
        match self {
            JobState::Pending | JobState::Running | JobState::Completing => false,
            JobState::Unknown(s) => UNKNOWN_FINISHED.contains(&s.as_str()),
            _ => true,
        }
    }

    /// True while the job is queued, running or otherwise alive (including unrecognised
    /// states such as `SUSPENDED` or `REQUEUED`): what an autoscaler should count.
    pub fn is_active(&self) -> bool {
        !self.is_finished()
    }

    /// True for a job that ended well.
    pub fn is_success(&self) -> bool {
        *self == JobState::Completed
    }
}

impl fmt::Display for JobState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The array part of a job id.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ArrayPart {
    /// A plain job (or an array seen as a whole).
    Whole,
    /// One element: `123_4`.
    Task(u64),
    /// Elements still pending as one record: `123_[5-9%2]`, `123_[1,3,5-7]`.
    Pending {
        /// Inclusive index ranges.
        ranges: Vec<(u64, u64)>,
        /// The `%K` throttle, if shown.
        throttle: Option<u32>,
    },
}

/// A job id as squeue and sacct print it: job, array part, step.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct JobRef {
    /// The job id (for array elements: the array job id, as sbatch returned it).
    pub job_id: u64,
    pub array: ArrayPart,
    /// A step, e.g. `batch`, `extern` or `0` in `123.batch`.
    pub step: Option<String>,
}

impl JobRef {
    /// A whole job.
    pub fn job(job_id: u64) -> Self {
        JobRef { job_id, array: ArrayPart::Whole, step: None }
    }

    /// One array element.
    pub fn task(job_id: u64, task: u64) -> Self {
        JobRef { job_id, array: ArrayPart::Task(task), step: None }
    }

    /// Parses `123`, `123_4`, `123_[5-9%2]`, `123_[1,3,5-7]`, optionally with `.step`.
    pub fn parse(text: &str) -> Result<Self, JobParseError> {
        let bad = || JobParseError::InvalidJobId(text.to_owned());
        let text_t = text.trim();
        // A step follows the last '.' outside brackets; brackets hold no '.'.
        let (main, step) = match text_t.split_once('.') {
            Some((m, s)) if !s.is_empty() && !s.contains(['[', ']']) => (m, Some(s.to_owned())),
            Some(_) => return Err(bad()),
            None => (text_t, None),
        };
        let (id, array) = match main.split_once('_') {
            None => (main, ArrayPart::Whole),
            Some((id, rest)) => {
                if let Some(inner) = rest.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
                    (id, parse_pending(inner).ok_or_else(bad)?)
                } else {
                    (id, ArrayPart::Task(parse_u64(rest).ok_or_else(bad)?))
                }
            }
        };
        Ok(JobRef { job_id: parse_u64(id).ok_or_else(bad)?, array, step })
    }
}

fn parse_pending(inner: &str) -> Option<ArrayPart> {
    let (list, throttle) = match inner.split_once('%') {
        Some((l, t)) => (l, Some(t.parse::<u32>().ok()?)),
        None => (inner, None),
    };
    let mut ranges = Vec::new();
    for item in list.split(',') {
        let (a, b) = match item.split_once('-') {
            Some((a, b)) => (parse_u64(a)?, parse_u64(b)?),
            None => {
                let a = parse_u64(item)?;
                (a, a)
            }
        };
        if a > b {
            return None;
        }
        ranges.push((a, b));
    }
    Some(ArrayPart::Pending { ranges, throttle })
}

impl fmt::Display for JobRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.job_id)?;
        match &self.array {
            ArrayPart::Whole => {}
            ArrayPart::Task(t) => write!(f, "_{t}")?,
            ArrayPart::Pending { ranges, throttle } => {
                let list: Vec<String> =
                    ranges.iter().map(|&(a, b)| if a == b { a.to_string() } else { format!("{a}-{b}") }).collect();
                write!(f, "_[{}", list.join(","))?;
                if let Some(k) = throttle {
                    write!(f, "%{k}")?;
                }
                f.write_str("]")?;
            }
        }
        if let Some(step) = &self.step {
            write!(f, ".{step}")?;
        }
        Ok(())
    }
}

/// One line of `squeue --noheader --format='%i|%T|%r'`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct QueueEntry {
    pub job: JobRef,
    pub state: JobState,
    /// Why it is pending (`Resources`, `JobArrayTaskLimit`, ...); `None` for `None`.
    pub reason: Option<String>,
}

/// Parses `squeue --noheader --format='%i|%T|%r'` output ([`SQUEUE_FORMAT`]).
pub fn parse_squeue(text: &str) -> Result<Vec<QueueEntry>, JobParseError> {
    let mut out = Vec::new();
    for line in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
        let bad =
            |reason: &str| JobParseError::BadLine { what: "squeue", line: line.to_owned(), reason: reason.to_owned() };
        let mut parts = line.splitn(3, '|');
        let (Some(id), Some(state), Some(reason)) = (parts.next(), parts.next(), parts.next()) else {
            return Err(bad("expected three '|'-separated fields (%i|%T|%r)"));
        };
        let job = JobRef::parse(id).map_err(|e| bad(&e.to_string()))?;
        let reason = reason.trim();
        out.push(QueueEntry {
            job,
            state: JobState::parse(state),
            reason: (!reason.is_empty() && reason != "None").then(|| reason.to_owned()),
        });
    }
    Ok(out)
}

/// One line of `sacct -n -P --format=JobID,State`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SacctEntry {
    pub job: JobRef,
    pub state: JobState,
}

/// Parses `sacct -n -P --format=JobID,State` output ([`SACCT_FORMAT`]); step lines
/// (`123.batch`) are kept, with [`JobRef::step`] set.
pub fn parse_sacct(text: &str) -> Result<Vec<SacctEntry>, JobParseError> {
    let mut out = Vec::new();
    for line in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
        let bad = |reason: String| JobParseError::BadLine { what: "sacct", line: line.to_owned(), reason };
        let Some((id, state)) = line.split_once('|') else {
            return Err(bad("expected JobID|State".into()));
        };
        out.push(SacctEntry { job: JobRef::parse(id).map_err(|e| bad(e.to_string()))?, state: JobState::parse(state) });
    }
    Ok(out)
}

/// One job record of `scontrol show job -o` (one line per job or array element).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JobInfo {
    /// `JobId`: this record's own id (array elements have their own).
    pub job_id: u64,
    /// `ArrayJobId`, for array elements.
    pub array_job_id: Option<u64>,
    /// `ArrayTaskId`: `3`, or `2-5%2` for the pending rest of an array.
    pub array_task_id: Option<String>,
    pub state: JobState,
    /// `Reason`, unless `None`.
    pub reason: Option<String>,
    /// `EndTime` (for a running job, when its time limit ends), in the local time of
    /// the machine that ran scontrol; `None` when `Unknown`.
    pub end_time: Option<SlurmTimestamp>,
    /// `TimeLimit` in seconds; `None` for `UNLIMITED` (or absent).
    pub time_limit_seconds: Option<u64>,
    /// `RunTime` in seconds.
    pub run_time_seconds: Option<u64>,
    /// `Restarts`: how many times the job was requeued.
    pub restarts: Option<u32>,
    /// Every `Key=Value` of the record (first occurrence of each key).
    pub fields: BTreeMap<String, String>,
}

impl JobInfo {
    /// Walltime left, from `TimeLimit - RunTime` (independent of time zones); `None`
    /// when there is no limit.
    pub fn remaining_seconds(&self) -> Option<u64> {
        Some(self.time_limit_seconds?.saturating_sub(self.run_time_seconds.unwrap_or(0)))
    }
}

/// Splits one `scontrol -o` record into `Key=Value` pairs. Values may contain spaces
/// (a `Command` or `WorkDir` path): a word without `=`, or whose key is not key-like,
/// continues the previous value.
fn split_record(line: &str) -> BTreeMap<String, String> {
    let key_like = |k: &str| {
        k.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
            && k.chars().all(|c| c.is_ascii_alphanumeric() || "_:/".contains(c))
    };
    let mut pairs: Vec<(String, String)> = Vec::new();
    for word in line.split(' ') {
        match word.split_once('=') {
            Some((k, v)) if key_like(k) => pairs.push((k.to_owned(), v.to_owned())),
            _ => {
                if let Some((_, v)) = pairs.last_mut() {
                    v.push(' ');
                    v.push_str(word);
                }
            }
        }
    }
    let mut map = BTreeMap::new();
    for (k, v) in pairs {
        map.entry(k).or_insert_with(|| v.trim_end().to_owned());
    }
    map
}

/// Parses `scontrol show job -o ID`: one record per line (an array gives one line per
/// element plus one for its pending rest).
pub fn parse_scontrol_show_job(text: &str) -> Result<Vec<JobInfo>, JobParseError> {
    let mut out = Vec::new();
    for line in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
        let fields = split_record(line);
        let bad = |reason: String| JobParseError::BadLine { what: "scontrol show job", line: line.to_owned(), reason };
        let get = |k: &str| fields.get(k).map(String::as_str);
        let job_id = get("JobId").and_then(parse_u64).ok_or_else(|| bad("no numeric JobId".into()))?;
        let state = JobState::parse(get("JobState").ok_or_else(|| bad("no JobState".into()))?);
        let end_time = match get("EndTime") {
            None | Some("Unknown") | Some("None") | Some("N/A") => None,
            Some(t) => Some(SlurmTimestamp::parse(t).map_err(|e| bad(e.to_string()))?),
        };
        let duration = |k: &str| -> Result<Option<u64>, JobParseError> {
            match get(k) {
                None => Ok(None),
                Some(v) => crate::walltime::parse_slurm_duration(v).map_err(|e| bad(e.to_string())),
            }
        };
        let time_limit_seconds = duration("TimeLimit")?;
        let run_time_seconds = duration("RunTime")?;
        out.push(JobInfo {
            job_id,
            array_job_id: get("ArrayJobId").and_then(parse_u64),
            array_task_id: get("ArrayTaskId").map(str::to_owned),
            state,
            reason: get("Reason").filter(|r| *r != "None" && !r.is_empty()).map(str::to_owned),
            end_time,
            time_limit_seconds,
            run_time_seconds,
            restarts: get("Restarts").and_then(|r| r.parse().ok()),
            fields: fields.clone(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sbatch_parsable() {
        assert_eq!(parse_sbatch_parsable("12345\n"), Ok(SubmittedJob { job_id: 12345, cluster: None }));
        assert_eq!(
            parse_sbatch_parsable("12345;cluster-a\n"),
            Ok(SubmittedJob { job_id: 12345, cluster: Some("cluster-a".into()) })
        );
        assert_eq!(parse_sbatch_parsable("  \n"), Err(JobParseError::NoJobId));
        assert!(matches!(parse_sbatch_parsable("Submitted batch job 5"), Err(JobParseError::InvalidJobId(_))));
    }

    #[test]
    fn job_refs() {
        assert_eq!(JobRef::parse("123"), Ok(JobRef::job(123)));
        assert_eq!(JobRef::parse("123_4"), Ok(JobRef::task(123, 4)));
        let pending = JobRef::parse("123_[5-9%2]");
        assert_eq!(
            pending.as_ref().map(|j| &j.array),
            Ok(&ArrayPart::Pending { ranges: vec![(5, 9)], throttle: Some(2) })
        );
        let list = JobRef::parse("7_[1,3,5-7]");
        assert_eq!(
            list.as_ref().map(|j| &j.array),
            Ok(&ArrayPart::Pending { ranges: vec![(1, 1), (3, 3), (5, 7)], throttle: None })
        );
        let step = JobRef::parse("123_4.batch");
        assert_eq!(step.as_ref().map(|j| j.step.as_deref()), Ok(Some("batch")));
        for s in ["123_[5-9%2]", "7_[1,3,5-7]", "123_4.batch", "9", "9.extern"] {
            assert_eq!(JobRef::parse(s).map(|j| j.to_string()), Ok(s.to_owned()));
        }
        for bad in ["", "abc", "12_", "12_x", "12_[9-5]", "12_[1-", "_3", "1.", "12_[a]"] {
            assert!(JobRef::parse(bad).is_err(), "{bad:?} parsed");
        }
    }

    #[test]
    fn states() {
        assert_eq!(JobState::parse("PENDING"), JobState::Pending);
        assert_eq!(JobState::parse("CANCELLED by 0"), JobState::Cancelled);
        assert_eq!(JobState::parse("CANCELLED+"), JobState::Cancelled);
        assert_eq!(JobState::parse("OUT_OF_MEMORY"), JobState::OutOfMemory);
        assert_eq!(JobState::parse("NODE_FAIL"), JobState::NodeFail);
        assert_eq!(JobState::parse("TO"), JobState::Timeout);
        assert_eq!(JobState::parse("SUSPENDED"), JobState::Unknown("SUSPENDED".into()));
        assert!(JobState::parse("SUSPENDED").is_active());
        assert!(JobState::parse("BOOT_FAIL").is_finished());
        assert!(JobState::Completing.is_active());
        assert!(JobState::Timeout.is_finished());
        assert!(!JobState::Timeout.is_success());
    }

    #[test]
    fn squeue_fixtures_from_real_slurm() {
        let running = parse_squeue(include_str!("../tests/fixtures/squeue_running.txt"));
        let Ok(running) = running else { panic!("{running:?}") };
        assert_eq!(running.len(), 4);
        assert_eq!(
            running[0],
            QueueEntry {
                job: JobRef {
                    job_id: 6,
                    array: ArrayPart::Pending { ranges: vec![(2, 5)], throttle: Some(2) },
                    step: None
                },
                state: JobState::Pending,
                reason: Some("JobArrayTaskLimit".into()),
            }
        );
        assert_eq!(running[1].job, JobRef::job(7));
        assert_eq!(running[2].job, JobRef::task(6, 0));
        assert_eq!(running[2].state, JobState::Running);
        assert_eq!(running[2].reason, None);

        let after = parse_squeue(include_str!("../tests/fixtures/squeue_after_cancel.txt"));
        let Ok(after) = after else { panic!("{after:?}") };
        let states: Vec<_> = after.iter().map(|e| e.state.as_str()).collect();
        assert_eq!(
            states,
            [
                "CANCELLED",
                "COMPLETED",
                "COMPLETED",
                "COMPLETED",
                "COMPLETED",
                "COMPLETED",
                "COMPLETING",
                "PENDING",
                "RUNNING"
            ]
        );
    }

    #[test]
    fn squeue_bad_lines() {
        assert!(parse_squeue("123|RUNNING").is_err());
        assert!(parse_squeue("x|RUNNING|None").is_err());
        assert_eq!(parse_squeue("\n\n"), Ok(vec![]));
    }

    #[test]
    fn scontrol_show_job_fixtures() {
        let arr = parse_scontrol_show_job(include_str!("../tests/fixtures/scontrol_show_job_array_running.txt"));
        let Ok(arr) = arr else { panic!("{arr:?}") };
        assert_eq!(arr.len(), 3);
        assert_eq!(arr[0].job_id, 6);
        assert_eq!(arr[0].array_task_id.as_deref(), Some("2-5%2"));
        assert_eq!(arr[0].state, JobState::Pending);
        assert_eq!(arr[0].reason.as_deref(), Some("JobArrayTaskLimit"));
        assert_eq!(arr[0].end_time, None);
        assert_eq!(arr[1].job_id, 9);
        assert_eq!(arr[1].array_job_id, Some(6));
        assert_eq!(arr[1].state, JobState::Running);
        assert_eq!(arr[1].end_time.map(|t| t.to_string()), Some("2026-12-13T23:40:21".into()));
        assert_eq!(arr[1].time_limit_seconds, Some(300));
        assert_eq!(arr[1].run_time_seconds, Some(1));
        assert_eq!(arr[1].remaining_seconds(), Some(299));
        assert_eq!(arr[1].restarts, Some(0));
        assert_eq!(arr[1].fields.get("StdOut").map(String::as_str), Some("/tmp/sl/b-6_1.out"));

        let cancelled = parse_scontrol_show_job(include_str!("../tests/fixtures/scontrol_show_job_cancelled.txt"));
        let Ok(cancelled) = cancelled else { panic!("{cancelled:?}") };
        assert_eq!(cancelled[0].state, JobState::Cancelled);
        assert_eq!(cancelled[0].time_limit_seconds, Some(86_400));
        assert_eq!(cancelled[0].array_job_id, None);
    }

    #[test]
    fn scontrol_values_with_spaces_and_unlimited() {
        let line = "JobId=5 JobName=x y JobState=RUNNING TimeLimit=UNLIMITED RunTime=00:01:00 \
                    EndTime=Unknown WorkDir=/tmp/a b/c Command=/tmp/a b/run.sh";
        let info = parse_scontrol_show_job(line);
        let Ok(info) = info else { panic!("{info:?}") };
        assert_eq!(info[0].fields.get("JobName").map(String::as_str), Some("x y"));
        assert_eq!(info[0].fields.get("WorkDir").map(String::as_str), Some("/tmp/a b/c"));
        assert_eq!(info[0].time_limit_seconds, None);
        assert_eq!(info[0].remaining_seconds(), None);
        assert_eq!(info[0].end_time, None);
        assert!(parse_scontrol_show_job("JobName=x JobState=RUNNING").is_err());
        assert!(parse_scontrol_show_job("JobId=1 JobState=RUNNING EndTime=tomorrow").is_err());
    }

    #[test]
    fn sacct() {
        let text = "12|COMPLETED\n12.batch|COMPLETED\n13_1|CANCELLED by 0\n13_[2-5]|PENDING\n";
        let entries = parse_sacct(text);
        let Ok(entries) = entries else { panic!("{entries:?}") };
        assert_eq!(entries.len(), 4);
        assert_eq!(entries[1].job.step.as_deref(), Some("batch"));
        assert_eq!(entries[2].state, JobState::Cancelled);
        assert!(parse_sacct("garbage").is_err());
    }
}
