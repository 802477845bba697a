//! Walltime inside a job: SLURM's timestamps and durations, the time left, and the
//! `SLURM_*` / `MEANDER_SLURM_*` environment of a job.
//!
//! SLURM prints timestamps such as `EndTime=2026-12-13T23:59:59` in the local time of the
//! machine that printed them, with no zone. [`SlurmTimestamp`] keeps the fields;
//! [`SlurmTimestamp::to_unix`] needs the UTC offset (std cannot read the local zone).
//! Two zone-free sources are preferred:
//! - `MEANDER_SLURM_JOB_END`, unix seconds, exported by the worker script (computed with
//!   `date -d`, which knows the zone): [`SlurmEnv::job_end_unix`];
//! - `TimeLimit - RunTime` from `scontrol show job`: [`crate::JobInfo::remaining_seconds`].

use serde::{Deserialize, Serialize};
use std::fmt;
use std::time::Duration;

/// A SLURM timestamp or duration that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TimeError {
    #[error("invalid SLURM timestamp {input:?}: {reason} (expected YYYY-MM-DDTHH:MM:SS)")]
    Timestamp { input: String, reason: String },
    #[error("invalid SLURM duration {input:?}: {reason}")]
    Duration { input: String, reason: String },
}

/// A wall-clock time as SLURM prints it, without a zone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct SlurmTimestamp {
    pub year: i32,
    pub month: u8,
    pub day: u8,
    pub hour: u8,
    pub minute: u8,
    pub second: u8,
}

fn days_in_month(year: i32, month: u8) -> u8 {
    match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        _ if (year % 4 == 0 && year % 100 != 0) || year % 400 == 0 => 29,
        _ => 28,
    }
}

/// Days from 1970-01-01 to the given civil date (proleptic Gregorian).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

impl SlurmTimestamp {
    /// Parses `YYYY-MM-DDTHH:MM:SS` (as in `EndTime=`, `StartTime=`).
    pub fn parse(input: &str) -> Result<Self, TimeError> {
        let err = |reason: &str| TimeError::Timestamp { input: input.to_owned(), reason: reason.to_owned() };
        let text = input.trim();
        let (date, time) = text.split_once('T').ok_or_else(|| err("no 'T' between date and time"))?;
        let num = |s: &str, len: usize, what: &str| -> Result<u32, TimeError> {
            if s.len() != len || !s.bytes().all(|b| b.is_ascii_digit()) {
                return Err(err(&format!("the {what} {s:?} is not {len} digits")));
            }
            s.parse().map_err(|_| err(&format!("bad {what}")))
        };
        let d: Vec<&str> = date.split('-').collect();
        let t: Vec<&str> = time.split(':').collect();
        let ([y, mo, da], [h, mi, s]) = (d.as_slice(), t.as_slice()) else {
            return Err(err("expected YYYY-MM-DD and HH:MM:SS"));
        };
        let year = num(y, 4, "year")? as i32;
        let month = num(mo, 2, "month")? as u8;
        let day = num(da, 2, "day")? as u8;
        let hour = num(h, 2, "hour")? as u8;
        let minute = num(mi, 2, "minute")? as u8;
        let second = num(s, 2, "second")? as u8;
        if !(1..=12).contains(&month) {
            return Err(err("the month is not 01-12"));
        }
        if day == 0 || day > days_in_month(year, month) {
            return Err(err("the day is not in the month"));
        }
        if hour > 23 || minute > 59 || second > 60 {
            return Err(err("the time of day is out of range"));
        }
        Ok(Self { year, month, day, hour, minute, second })
    }

    /// Unix seconds, reading the timestamp as local time `utc_offset_seconds` east of
    /// UTC (e.g. 3600 for CET).
    pub fn to_unix(&self, utc_offset_seconds: i64) -> i64 {
        let days = days_from_civil(i64::from(self.year), i64::from(self.month), i64::from(self.day));
        days * 86_400 + i64::from(self.hour) * 3600 + i64::from(self.minute) * 60 + i64::from(self.second)
            - utc_offset_seconds
    }

    /// Unix seconds, reading the timestamp as UTC.
    pub fn to_unix_utc(&self) -> i64 {
        self.to_unix(0)
    }
}

impl fmt::Display for SlurmTimestamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}",
            self.year, self.month, self.day, self.hour, self.minute, self.second
        )
    }
}

/// The walltime left at `now_unix` before `end_unix` (both unix seconds); zero once past.
pub fn remaining_walltime(now_unix: i64, end_unix: i64) -> Duration {
    Duration::from_secs(u64::try_from(end_unix.saturating_sub(now_unix)).unwrap_or(0))
}

/// Parses a SLURM duration as scontrol prints `TimeLimit` / `RunTime` (`MM:SS`,
/// `HH:MM:SS`, `D-HH:MM:SS`, ...) into seconds; `UNLIMITED`, `INFINITE`, `NONE`, `N/A`
/// and `Partition_Limit` give `None`.
pub fn parse_slurm_duration(input: &str) -> Result<Option<u64>, TimeError> {
    let t = input.trim();
    if ["UNLIMITED", "INFINITE", "NONE", "N/A", "PARTITION_LIMIT"].iter().any(|u| t.eq_ignore_ascii_case(u)) {
        return Ok(None);
    }
    schemas::duration::clock_seconds(t)
        .map(Some)
        .map_err(|reason| TimeError::Duration { input: input.to_owned(), reason })
}

/// Environment variable: the job's end time in unix seconds, set by the worker script.
pub const ENV_JOB_END: &str = "MEANDER_SLURM_JOB_END";
/// Environment variable: the signal lead time in seconds, set by the worker script.
pub const ENV_SIGNAL_LEAD: &str = "MEANDER_SLURM_SIGNAL_LEAD";

/// What a process inside a SLURM job learns from its environment.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmEnv {
    /// `SLURM_JOB_ID` (for an array element: its own job id, not the array's).
    pub job_id: Option<u64>,
    /// `SLURM_ARRAY_JOB_ID`.
    pub array_job_id: Option<u64>,
    /// `SLURM_ARRAY_TASK_ID`.
    pub array_task_id: Option<u64>,
    /// `SLURM_CPUS_PER_TASK`.
    pub cpus_per_task: Option<u32>,
    /// `SLURM_RESTART_COUNT` (unset on the first run, 1 after a requeue).
    pub restart_count: Option<u32>,
    /// `MEANDER_SLURM_JOB_END`: when SLURM will stop the job, unix seconds.
    pub job_end_unix: Option<i64>,
    /// `MEANDER_SLURM_SIGNAL_LEAD`: seconds before the end when USR1 is due.
    pub signal_lead_seconds: Option<u32>,
}

impl SlurmEnv {
    /// Reads the process environment. Unset or unparsable variables give `None`.
    pub fn from_env() -> Self {
        Self::from_lookup(|k| std::env::var(k).ok())
    }

    /// Reads variables through `get` (for tests).
    pub fn from_lookup(get: impl Fn(&str) -> Option<String>) -> Self {
        fn num<T: std::str::FromStr>(v: Option<String>) -> Option<T> {
            v.and_then(|s| s.trim().parse().ok())
        }
        Self {
            job_id: num(get("SLURM_JOB_ID")),
            array_job_id: num(get("SLURM_ARRAY_JOB_ID")),
            array_task_id: num(get("SLURM_ARRAY_TASK_ID")),
            cpus_per_task: num(get("SLURM_CPUS_PER_TASK")),
            restart_count: num(get("SLURM_RESTART_COUNT")),
            job_end_unix: num(get(ENV_JOB_END)),
            signal_lead_seconds: num(get(ENV_SIGNAL_LEAD)),
        }
    }

    /// True inside a SLURM job.
    pub fn in_job(&self) -> bool {
        self.job_id.is_some()
    }

    /// The id squeue/scontrol/scancel take for this job: `ARRAY_TASK` for an array
    /// element (the element's plain job id also works with scontrol; squeue `-j` with
    /// the array's last element's id lists the whole array).
    pub fn job_ref(&self) -> Option<crate::JobRef> {
        match (self.array_job_id, self.array_task_id) {
            (Some(a), Some(t)) => Some(crate::JobRef::task(a, t)),
            _ => self.job_id.map(crate::JobRef::job),
        }
    }

    /// Walltime left at `now_unix`, if the end time is known.
    pub fn remaining(&self, now_unix: i64) -> Option<Duration> {
        self.job_end_unix.map(|end| remaining_walltime(now_unix, end))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn timestamps() {
        let t = SlurmTimestamp::parse("2026-12-13T23:59:59");
        assert_eq!(t.map(|t| t.to_unix_utc()), Ok(1_797_206_399));
        assert_eq!(SlurmTimestamp::parse("1970-01-01T00:00:00").map(|t| t.to_unix_utc()), Ok(0));
        assert_eq!(SlurmTimestamp::parse("2024-02-29T12:00:00").map(|t| t.to_unix(3600)), Ok(1_709_204_400));
        assert_eq!(
            SlurmTimestamp::parse("2026-12-13T23:40:21").map(|t| t.to_string()),
            Ok("2026-12-13T23:40:21".into())
        );
        for bad in [
            "",
            "Unknown",
            "2026-12-13",
            "2026-13-01T00:00:00",
            "2025-02-29T00:00:00",
            "2026-12-13T24:00:00",
            "2026-12-13 23:59:59",
            "26-12-13T23:59:59",
        ] {
            assert!(SlurmTimestamp::parse(bad).is_err(), "{bad:?} parsed");
        }
    }

    #[test]
    fn remaining() {
        assert_eq!(remaining_walltime(100, 400), Duration::from_secs(300));
        assert_eq!(remaining_walltime(500, 400), Duration::ZERO);
        assert_eq!(remaining_walltime(i64::MIN, i64::MAX), Duration::from_secs(i64::MAX as u64));
    }

    #[test]
    fn durations() {
        assert_eq!(parse_slurm_duration("00:05:00"), Ok(Some(300)));
        assert_eq!(parse_slurm_duration("1-00:00:00"), Ok(Some(86_400)));
        assert_eq!(parse_slurm_duration("UNLIMITED"), Ok(None));
        assert_eq!(parse_slurm_duration("Partition_Limit"), Ok(None));
        assert_eq!(parse_slurm_duration("00:00:00"), Ok(Some(0)));
        assert!(parse_slurm_duration("soon").is_err());
    }

    #[test]
    fn environment() {
        let vars: HashMap<&str, &str> = [
            ("SLURM_JOB_ID", "9"),
            ("SLURM_ARRAY_JOB_ID", "6"),
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_CPUS_PER_TASK", "4"),
            ("MEANDER_SLURM_JOB_END", "1000"),
            ("MEANDER_SLURM_SIGNAL_LEAD", "junk"),
        ]
        .into_iter()
        .collect();
        let env = SlurmEnv::from_lookup(|k| vars.get(k).map(|v| v.to_string()));
        assert!(env.in_job());
        assert_eq!(env.job_ref().map(|j| j.to_string()), Some("6_1".into()));
        assert_eq!(env.cpus_per_task, Some(4));
        assert_eq!(env.signal_lead_seconds, None);
        assert_eq!(env.restart_count, None);
        assert_eq!(env.remaining(400), Some(Duration::from_secs(600)));
        let none = SlurmEnv::from_lookup(|_| None);
        assert!(!none.in_job());
        assert_eq!(none.job_ref(), None);
    }
}
