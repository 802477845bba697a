//! Rendering sbatch scripts: the worker array job and the coordinator job.
//!
//! Both scripts follow the same pattern: `#SBATCH` lines, `set -euo pipefail`, the trap,
//! then the program started in the background and waited for (`cmd & wait`), because
//! bash runs a trap only while it waits. The trap forwards SLURM's pre-timeout signal
//! (`--signal=B:USR1@lead`, sent to the batch shell only) and SIGTERM to the program, and
//! the script exits with the program's own exit status. The trap is set before anything
//! else: SLURM may send the pre-timeout signal as the job starts (it checks time limits
//! every half minute or so), and an untrapped USR1 kills bash, ending the job FAILED; a
//! signal that comes before the program starts ends the script with status 0 and the
//! program is not started.
//!
//! Every value that reaches the shell is quoted with [`shell_escape`]; values that reach
//! `#SBATCH` lines are checked for newlines and control characters, and `%` in paths is
//! doubled (sbatch reads `%A`, `%a`, `%j`... in `--output` as patterns).
//!
//! Time limits ([`TimeLimit`]) are parsed and validated in the forms sbatch takes. Note
//! that SLURM counts time limits in whole minutes: seconds are rounded up.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

/// How long a worker waits for the coordinator's URL file to appear, in seconds.
pub const URL_WAIT_SECONDS: u32 = 300;
/// The signal lead time used when none is given, in seconds.
pub const DEFAULT_SIGNAL_LEAD_SECONDS: u32 = 300;
/// The largest signal lead time SLURM accepts (it is stored in 16 bits).
pub const MAX_SIGNAL_LEAD_SECONDS: u32 = 65535;

/// Why a script could not be rendered, or a time limit not parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScriptError {
    /// The time limit text is not one of the forms sbatch takes.
    #[error("invalid time limit {input:?}: {reason}")]
    InvalidTimeLimit { input: String, reason: String },
    /// A field of the spec has a value that cannot go into the script.
    #[error("invalid {field}: {reason}")]
    InvalidField { field: &'static str, reason: String },
    /// The array range is empty or reversed.
    #[error("invalid array range {start}-{end}: the start must not exceed the end")]
    InvalidArrayRange { start: u64, end: u64 },
}

fn invalid(field: &'static str, reason: impl Into<String>) -> ScriptError {
    ScriptError::InvalidField { field, reason: reason.into() }
}

/// A job's time limit, in seconds (at least one).
///
/// Parsed from meander's walltime grammar ([`TimeLimit::parse_walltime`]: a number
/// of seconds, a number with a unit, or SLURM's clock forms), or as sbatch reads its
/// `--time` ([`TimeLimit::parse`]: a bare number is minutes), rounded up to whole
/// seconds. Serialised as the text [`TimeLimit::to_sbatch`] gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct TimeLimit {
    seconds: u64,
}

impl TimeLimit {
    /// Parses a time limit as given to `sbatch --time`: a bare number is minutes.
    pub fn parse(input: &str) -> Result<Self, ScriptError> {
        let bad = |reason: String| ScriptError::InvalidTimeLimit { input: input.to_owned(), reason };
        if input.trim().bytes().all(|b| b.is_ascii_digit()) && !input.trim().is_empty() {
            return Self::checked(input, schemas::duration::clock_seconds(input).map_err(bad)?);
        }
        Self::parse_walltime(input)
    }

    /// Parses a walltime in meander's grammar ([`schemas::duration::parse_walltime`]):
    /// a bare number is seconds, as in every meander duration.
    pub fn parse_walltime(input: &str) -> Result<Self, ScriptError> {
        let d = schemas::duration::parse_walltime(input)
            .map_err(|e| ScriptError::InvalidTimeLimit { input: input.to_owned(), reason: e.to_string() })?;
        Self::checked(input, d.as_secs() + u64::from(d.subsec_nanos() > 0))
    }

    /// `seconds` as a time limit SLURM can store.
    fn checked(input: &str, seconds: u64) -> Result<Self, ScriptError> {
        if seconds.div_ceil(60) >= u64::from(u32::MAX) {
            return Err(ScriptError::InvalidTimeLimit {
                input: input.to_owned(),
                reason: "it is longer than SLURM can store (2^32 - 1 minutes)".into(),
            });
        }
        Self::from_seconds(seconds).map_err(|_| ScriptError::InvalidTimeLimit {
            input: input.to_owned(),
            reason: "a time limit must be positive (0 would mean no limit at all)".into(),
        })
    }

    /// A time limit of `seconds` seconds; zero is refused.
    pub fn from_seconds(seconds: u64) -> Result<Self, ScriptError> {
        if seconds == 0 {
            return Err(ScriptError::InvalidTimeLimit {
                input: "0".into(),
                reason: "a time limit must be positive (0 would mean no limit at all)".into(),
            });
        }
        Ok(Self { seconds })
    }

    /// The limit in seconds.
    pub fn as_seconds(&self) -> u64 {
        self.seconds
    }

    /// The limit as sbatch takes it: `HH:MM:SS`, or `D-HH:MM:SS` from one day up.
    pub fn to_sbatch(&self) -> String {
        let (d, rem) = (self.seconds / 86_400, self.seconds % 86_400);
        let (h, m, s) = (rem / 3600, (rem % 3600) / 60, rem % 60);
        if d > 0 { format!("{d}-{h:02}:{m:02}:{s:02}") } else { format!("{h:02}:{m:02}:{s:02}") }
    }
}

impl fmt::Display for TimeLimit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_sbatch())
    }
}

impl std::str::FromStr for TimeLimit {
    type Err = ScriptError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

impl TryFrom<String> for TimeLimit {
    type Error = ScriptError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        Self::parse(&s)
    }
}

impl From<TimeLimit> for String {
    fn from(t: TimeLimit) -> String {
        t.to_sbatch()
    }
}

/// Quotes `s` for bash: unchanged if it is made of safe characters only, otherwise in
/// single quotes (with each `'` written as `'\''`). The empty string becomes `''`.
pub fn shell_escape(s: &str) -> String {
    let safe = |c: char| c.is_ascii_alphanumeric() || "_-./:=,+@%^".contains(c);
    if !s.is_empty() && s.chars().all(safe) {
        return s.to_owned();
    }
    let mut out = String::with_capacity(s.len() + 2);
    out.push('\'');
    for c in s.chars() {
        if c == '\'' {
            out.push_str("'\\''");
        } else {
            out.push(c);
        }
    }
    out.push('\'');
    out
}

/// The spec of a worker array job: what `meander slurm submit` turns into sbatch scripts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WorkerJobSpec {
    /// Name, time limit, resources, extra lines and signal lead (USR1 to the batch
    /// shell, forwarded to the worker).
    #[serde(flatten)]
    pub resources: JobResources,
    /// How many array elements (workers) in all; see [`crate::split_array`] for
    /// spreading them over several submissions.
    pub array_size: u64,
    /// At most this many elements of one submission run at once (`%K`).
    pub throttle: Option<u32>,
    /// The `meander-worker` binary, as seen from the compute nodes.
    pub worker_command: PathBuf,
    /// The file where the coordinator writes its URL (`D/coordinator.url`): the job
    /// waits for it to appear, then gives it to the worker (`--server-file`), which
    /// re-reads it on every call, so a coordinator restarted on another port (a
    /// coordinator job gets a new one each time) is followed mid-task.
    pub server_url_file: PathBuf,
    /// The bearer token file (0600) the worker passes to the coordinator.
    pub token_file: PathBuf,
    /// Where SLURM writes the jobs' output (`worker-%A_%a.out`); it must exist before
    /// submission, as sbatch does not create it.
    pub log_dir: PathBuf,
    /// `--threads` for the worker; `None` uses `$SLURM_CPUS_PER_TASK`.
    pub threads: Option<u32>,
}

fn default_signal_lead() -> u32 {
    DEFAULT_SIGNAL_LEAD_SECONDS
}

/// What both job scripts ask of SLURM: the `#SBATCH` lines they share.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JobResources {
    /// `--job-name`.
    pub job_name: String,
    /// `--time`.
    pub time_limit: TimeLimit,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// `--cpus-per-task` (at least 1).
    pub cpus_per_task: u32,
    /// `--mem`, e.g. `4G` or `500M`.
    pub mem: Option<String>,
    /// More `#SBATCH` lines, with or without the `#SBATCH ` prefix (e.g. `--qos=long`).
    #[serde(default)]
    pub extra_sbatch_lines: Vec<String>,
    /// SLURM signals the batch shell about this long before the time limit (it may come
    /// up to a minute earlier); must be shorter than the time limit.
    #[serde(default = "default_signal_lead")]
    pub signal_lead_seconds: u32,
}

impl JobResources {
    /// One CPU, no partition, account or memory request, the default signal lead.
    pub fn new(job_name: &str, time_limit: TimeLimit) -> JobResources {
        JobResources {
            job_name: job_name.into(),
            time_limit,
            partition: None,
            account: None,
            cpus_per_task: 1,
            mem: None,
            extra_sbatch_lines: Vec::new(),
            signal_lead_seconds: DEFAULT_SIGNAL_LEAD_SECONDS,
        }
    }
}

impl WorkerJobSpec {
    /// A spec with the conventional paths of campaign folder `dir`: URL file
    /// `dir/coordinator.url`, token `dir/token`, logs in `dir/slurm-logs`; job name
    /// `meander-worker`, one CPU per task, no throttle, default signal lead.
    pub fn for_campaign(dir: &Path, worker_command: PathBuf, time_limit: TimeLimit, array_size: u64) -> Self {
        Self {
            resources: JobResources::new("meander-worker", time_limit),
            array_size,
            throttle: None,
            worker_command,
            server_url_file: dir.join("coordinator.url"),
            token_file: dir.join("token"),
            log_dir: dir.join("slurm-logs"),
            threads: None,
        }
    }
}

/// The spec of the job that runs the coordinator itself (`meander serve`), for clusters
/// whose login nodes forbid daemons.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CoordinatorJobSpec {
    /// Name, time limit, resources, extra lines and signal lead (TERM to the batch
    /// shell, forwarded so the coordinator shuts down cleanly).
    #[serde(flatten)]
    pub resources: JobResources,
    /// The `meander` binary.
    pub meander_command: PathBuf,
    /// The campaign folder (`--dir`).
    pub campaign_dir: PathBuf,
    /// The port to listen on; 0 lets the coordinator pick one (it writes the URL to
    /// `D/coordinator.url` either way).
    pub port: u16,
    /// Where SLURM writes the job's output (`coordinator-%j.out`); must exist.
    pub log_dir: PathBuf,
}

impl CoordinatorJobSpec {
    /// A spec for campaign folder `dir`: job name `meander-coordinator`, one CPU,
    /// port 0, logs in `dir/slurm-logs`, default signal lead.
    pub fn for_campaign(dir: &Path, meander_command: PathBuf, time_limit: TimeLimit) -> Self {
        Self {
            resources: JobResources::new("meander-coordinator", time_limit),
            meander_command,
            campaign_dir: dir.to_path_buf(),
            port: 0,
            log_dir: dir.join("slurm-logs"),
        }
    }
}

/// Refuses text that would break out of one `#SBATCH` line (or that no sane value has).
fn check_line_text(field: &'static str, value: &str) -> Result<(), ScriptError> {
    if value.is_empty() {
        return Err(invalid(field, "it is empty"));
    }
    if let Some(c) = value.chars().find(|c| c.is_control()) {
        return Err(invalid(
            field,
            format!("{value:?} contains the control character {c:?} (newlines are not allowed)"),
        ));
    }
    Ok(())
}

fn path_text<'a>(field: &'static str, path: &'a Path) -> Result<&'a str, ScriptError> {
    let text = path.to_str().ok_or_else(|| invalid(field, format!("{} is not valid UTF-8", path.display())))?;
    check_line_text(field, text)?;
    Ok(text)
}

fn check_mem(mem: &str) -> Result<(), ScriptError> {
    let digits = mem.trim_end_matches(['K', 'M', 'G', 'T', 'k', 'm', 'g', 't']);
    let suffix_len = mem.len() - digits.len();
    if digits.is_empty() || suffix_len > 1 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(invalid("--mem", format!("{mem:?} is not a memory size such as 4G, 500M or 2048 (megabytes)")));
    }
    Ok(())
}

/// The `#SBATCH` lines both scripts share.
struct Header<'a> {
    resources: &'a JobResources,
    output: String,
    /// The signal SLURM sends before the time limit (`B:USR1` or `B:TERM`).
    signal: &'a str,
}

impl Header<'_> {
    fn render(&self, out: &mut String, array: Option<String>) -> Result<(), ScriptError> {
        let r = self.resources;
        check_signal_lead(r.signal_lead_seconds, r.time_limit)?;
        check_line_text("--job-name", &r.job_name)?;
        if r.cpus_per_task == 0 {
            return Err(invalid("--cpus-per-task", "it must be at least 1"));
        }
        let mut line = |s: String| {
            out.push_str("#SBATCH ");
            out.push_str(&s);
            out.push('\n');
        };
        line(format!("--job-name={}", shell_escape(&r.job_name)));
        if let Some(array) = array {
            line(format!("--array={array}"));
        }
        line(format!("--time={}", r.time_limit.to_sbatch()));
        line("--nodes=1".into());
        line("--ntasks=1".into());
        line(format!("--cpus-per-task={}", r.cpus_per_task));
        if let Some(p) = r.partition.as_deref() {
            check_line_text("--partition", p)?;
            line(format!("--partition={}", shell_escape(p)));
        }
        if let Some(a) = r.account.as_deref() {
            check_line_text("--account", a)?;
            line(format!("--account={}", shell_escape(a)));
        }
        if let Some(m) = r.mem.as_deref() {
            check_mem(m)?;
            line(format!("--mem={m}"));
        }
        line(format!("--output={}", shell_escape(&self.output)));
        line(format!("--signal={}@{}", self.signal, r.signal_lead_seconds));
        for extra in &r.extra_sbatch_lines {
            check_line_text("an sbatch option after --", extra)?;
            let option = extra.trim().strip_prefix("#SBATCH").map(str::trim_start).unwrap_or(extra.trim());
            if !option.starts_with('-') {
                return Err(invalid(
                    "an sbatch option after --",
                    format!("{extra:?} is not an sbatch option (it should start with '-')"),
                ));
            }
            line(option.to_owned());
        }
        Ok(())
    }
}

fn check_signal_lead(lead: u32, limit: TimeLimit) -> Result<(), ScriptError> {
    if lead > MAX_SIGNAL_LEAD_SECONDS {
        return Err(invalid(
            "--signal-lead",
            format!("{lead} is more than SLURM's maximum of {MAX_SIGNAL_LEAD_SECONDS}"),
        ));
    }
    if u64::from(lead) >= limit.as_seconds() {
        return Err(invalid(
            "--signal-lead",
            format!("{lead} s is not shorter than the time limit {limit}: the job would be told to stop as it starts"),
        ));
    }
    Ok(())
}

/// `dir/file` as an `--output` pattern: `%` in the folder doubled so sbatch keeps it.
fn output_pattern(field: &'static str, dir: &Path, file: &str) -> Result<String, ScriptError> {
    let dir = path_text(field, dir)?.trim_end_matches('/');
    Ok(format!("{}/{file}", dir.replace('%', "%%")))
}

/// The bash that sets the trap [`render_run`] relies on, first thing in a script: until
/// the program runs, the trap only notes that `signals` came (`stop`); then it forwards
/// them to the program as `forward_as`.
fn render_trap(out: &mut String, signals: &str, forward_as: &str) {
    out.push_str(&format!(
        r#"# The trap first: SLURM may send its pre-timeout signal as the job starts, and bash
# dies of a signal it does not trap. Until the program runs, the trap only notes it.
pid=""
stop=""
forward() {{ stop=1; if [ -n "$pid" ]; then kill -{forward_as} "$pid" 2>/dev/null || true; fi; }}
trap forward {signals}

"#
    ));
}

/// The bash that runs `"$@"`-like `cmd` (named `what` in words) in the background,
/// forwards the signals of [`render_trap`] to it as `forward_as`, waits for it across
/// interruptions and exits with its status; or, told to stop before, exits 0 without
/// starting it.
fn render_run(out: &mut String, cmd: &str, what: &str, forward_as: &str) {
    out.push_str(&format!(
        r#"# Told to stop before the program started: nothing runs that needs stopping, and a
# program started now could be signalled before it catches the signal.
if [ -n "$stop" ]; then
    echo "meander: told to stop (USR1 or TERM) before {what} started; not starting it" >&2
    exit 0
fi
# Run in the background and wait: bash runs a trap only while it waits. A trap
# interrupts `wait`, so wait again until the program is gone.
{cmd} &
pid=$!
# A signal just before the line above found no pid to forward to.
if [ -n "$stop" ]; then kill -{forward_as} "$pid" 2>/dev/null || true; fi
status=0
while :; do
    wait "$pid" && status=0 || status=$?
    kill -0 "$pid" 2>/dev/null || break
done
# The program may have been reaped while the trap ran: ask once more for its status
# (bash answers 127 if it has already given it).
wait "$pid" 2>/dev/null && status=0 || {{ rc=$?; [ "$rc" -eq 127 ] || status=$rc; }}
exit "$status"
"#
    ));
}

/// Renders the sbatch script of one worker array submission covering array indices
/// `array_range.0..=array_range.1` (see [`crate::split_array`]).
///
/// Each element waits up to [`URL_WAIT_SECONDS`] for [`WorkerJobSpec::server_url_file`]
/// to hold a URL, exports `MEANDER_SLURM_JOB_END` (the job's end time, unix seconds,
/// best effort) and `MEANDER_SLURM_SIGNAL_LEAD`, and runs `WORKER --server-file FILE
/// --token-file TOKEN --threads N` (the worker re-reads the file on every call, so it
/// follows a coordinator restarted on a new port), forwarding USR1 and TERM to the
/// worker as USR1.
pub fn render_worker_script(spec: &WorkerJobSpec, array_range: (u64, u64)) -> Result<String, ScriptError> {
    let (start, end) = array_range;
    if start > end {
        return Err(ScriptError::InvalidArrayRange { start, end });
    }
    let array = match spec.throttle {
        Some(0) => return Err(invalid("--throttle", "it must be at least 1")),
        Some(k) => format!("{start}-{end}%{k}"),
        None => format!("{start}-{end}"),
    };
    let threads = match spec.threads {
        Some(0) => return Err(invalid("--threads", "it must be at least 1")),
        Some(t) => t.to_string(),
        None => format!("${{SLURM_CPUS_PER_TASK:-{}}}", spec.resources.cpus_per_task),
    };
    let worker = shell_escape(path_text("the worker path (--worker)", &spec.worker_command)?);
    let url_file = shell_escape(path_text("the coordinator URL file path", &spec.server_url_file)?);
    let token = shell_escape(path_text("the token file path", &spec.token_file)?);
    let header = Header {
        resources: &spec.resources,
        output: output_pattern("log_dir", &spec.log_dir, "worker-%A_%a.out")?,
        signal: "B:USR1",
    };

    let mut out = String::from("#!/bin/bash\n# meander worker array job, generated by meander (slurm crate).\n");
    header.render(&mut out, Some(array))?;
    let lead = spec.resources.signal_lead_seconds;
    let tries = URL_WAIT_SECONDS / 5;
    out.push_str("set -euo pipefail\n\n");
    render_trap(&mut out, "USR1 TERM", "USR1");
    out.push_str(&format!(
        r#"WORKER={worker}
URL_FILE={url_file}
TOKEN={token}
THREADS="{threads}"
export MEANDER_SLURM_SIGNAL_LEAD={lead}

# The coordinator writes its URL when it starts: wait for a coordinator that is still
# starting. The worker gets the file, not the URL, and re-reads it on every call, so it
# follows a coordinator restarted on a new port.
URL=""
for _ in $(seq 1 {tries}); do
    if [ -n "$stop" ]; then break; fi
    if [ -s "$URL_FILE" ]; then
        IFS= read -r URL < "$URL_FILE" || true
        [ -n "$URL" ] && break
    fi
    sleep 5
done
if [ -z "$URL" ] && [ -z "$stop" ]; then
    echo "meander: no coordinator URL in $URL_FILE after {URL_WAIT_SECONDS} s" >&2
    exit 1
fi

# When SLURM will stop this job, in unix seconds (best effort; the worker also gets USR1
# about MEANDER_SLURM_SIGNAL_LEAD seconds before the limit, perhaps up to a minute early).
JOB_REF="${{SLURM_JOB_ID:-}}"
if [ -n "${{SLURM_ARRAY_JOB_ID:-}}" ] && [ -n "${{SLURM_ARRAY_TASK_ID:-}}" ]; then
    JOB_REF="${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
fi
if [ -n "$JOB_REF" ] && END=$(squeue --noheader --jobs="$JOB_REF" --format=%e 2>/dev/null) \
    && END_UNIX=$(date -d "$END" +%s 2>/dev/null); then
    export MEANDER_SLURM_JOB_END="$END_UNIX"
fi

"#
    ));
    render_run(
        &mut out,
        r#""$WORKER" --server-file "$URL_FILE" --token-file "$TOKEN" --threads "$THREADS""#,
        "the worker",
        "USR1",
    );
    Ok(out)
}

/// Renders the sbatch script of the job that runs `meander serve --dir D --bind
/// 0.0.0.0:PORT`, forwarding TERM and USR1 to it as TERM (the pre-timeout signal is
/// `--signal=B:TERM@lead`).
pub fn render_coordinator_script(spec: &CoordinatorJobSpec) -> Result<String, ScriptError> {
    let meander = shell_escape(path_text("the meander path", &spec.meander_command)?);
    let dir = shell_escape(path_text("the campaign folder path (--dir)", &spec.campaign_dir)?);
    let header = Header {
        resources: &spec.resources,
        output: output_pattern("log_dir", &spec.log_dir, "coordinator-%j.out")?,
        signal: "B:TERM",
    };
    let mut out = String::from("#!/bin/bash\n# meander coordinator job, generated by meander (slurm crate).\n");
    header.render(&mut out, None)?;
    out.push_str("set -euo pipefail\n\n");
    render_trap(&mut out, "TERM USR1", "TERM");
    out.push_str(&format!(
        r#"MEANDER={meander}
DIR={dir}
PORT={port}

# The coordinator writes its URL (this node's address, the port it got) to
# $DIR/coordinator.url; workers re-read it on every call, so they follow a coordinator
# restarted on another port (or node).

"#,
        port = spec.port
    ));
    render_run(&mut out, r#""$MEANDER" serve --dir "$DIR" --bind "0.0.0.0:$PORT""#, "the coordinator", "TERM");
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn secs(s: &str) -> u64 {
        match TimeLimit::parse(s) {
            Ok(t) => t.as_seconds(),
            Err(e) => panic!("{s}: {e}"),
        }
    }

    fn err(s: &str) -> String {
        match TimeLimit::parse(s) {
            Ok(t) => panic!("{s} parsed as {t}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn time_limit_forms() {
        assert_eq!(secs("01:30:00"), 5400);
        assert_eq!(secs("48:00:00"), 48 * 3600);
        assert_eq!(secs("90:30"), 90 * 60 + 30);
        assert_eq!(secs("2-03:04:05"), 2 * 86400 + 3 * 3600 + 4 * 60 + 5);
        assert_eq!(secs("1-12"), 36 * 3600);
        assert_eq!(secs("1-00:30"), 86400 + 1800);
        assert_eq!(secs(" 00:00:01 "), 1);
        assert_eq!(secs("30"), 1800, "a bare number is minutes, as sbatch reads it");
        assert_eq!(secs("2h"), 7200);
        assert_eq!(secs("1.5s"), 2, "SLURM counts whole seconds: rounded up");
    }

    #[test]
    fn a_walltime_reads_a_bare_number_as_seconds_and_sbatch_as_minutes() {
        let secs = |t: Result<TimeLimit, ScriptError>| t.map(|t| t.as_seconds());
        assert_eq!(secs(TimeLimit::parse_walltime("90")), Ok(90));
        assert_eq!(secs(TimeLimit::parse("90")), Ok(5400));
        for same in ["90m", "01:30:00", "0-01:30", "1.5h"] {
            assert_eq!(secs(TimeLimit::parse_walltime(same)), Ok(5400), "{same}");
            assert_eq!(secs(TimeLimit::parse(same)), Ok(5400), "{same}");
        }
        let e = TimeLimit::parse_walltime("soon").unwrap_err().to_string();
        assert!(e.contains("\"soon\" is not a walltime: use seconds (90)"), "{e}");
    }

    #[test]
    fn time_limit_errors_say_what_is_wrong() {
        assert!(err("").contains("is not a walltime"));
        assert!(err("01:60:00").contains("minutes must be below 60"));
        assert!(err("10:75").contains("seconds must be below 60"));
        assert!(err("1-24:00:00").contains("hours must be below 24"));
        assert!(err("1:2:3:4").contains("too many"));
        assert!(err("1h30").contains("is not a walltime"));
        assert!(err("-01:00:00").contains("is not a walltime"));
        assert!(err("00:00:00").contains("positive"));
        assert!(err("01::00").contains("minutes are not a whole number"));
        assert!(err("99999999999999999999:00").contains("too many"));
        assert!(err("213503982334602-00:00:00").contains("longer than any run"));
        assert!(err("3000000-00:00:00").contains("longer than SLURM"));
    }

    #[test]
    fn time_limit_round_trips() {
        for s in ["00:00:01", "01:30:00", "23:59:59", "1-00:00:00", "12-01:02:03"] {
            assert_eq!(TimeLimit::parse(s).map(|t| t.to_sbatch()), Ok(s.to_owned()));
        }
        assert_eq!(TimeLimit::parse("90:00").map(|t| t.to_string()), Ok("01:30:00".into()));
    }

    fn bash_roundtrip(s: &str) -> String {
        let script = format!("printf '%s' {}", shell_escape(s));
        match std::process::Command::new("bash").arg("-c").arg(&script).output() {
            Ok(o) => String::from_utf8_lossy(&o.stdout).into_owned(),
            Err(e) => panic!("bash: {e}"),
        }
    }

    #[test]
    fn shell_escape_survives_bash() {
        let cases = [
            "plain",
            "/path/with space/meander-worker",
            "it's",
            "'",
            "''",
            "a\"b",
            "$HOME `id` $(id) \\ ; & | * ? ~ ! # <>",
            "tab\there",
            "new\nline",
            "",
            "ünïcödé dir",
        ];
        for s in cases {
            assert_eq!(bash_roundtrip(s), s, "escaped as {}", shell_escape(s));
        }
        assert_eq!(shell_escape("/usr/bin/x"), "/usr/bin/x");
        assert_eq!(shell_escape("a b"), "'a b'");
        assert_eq!(shell_escape("it's"), "'it'\\''s'");
        assert_eq!(shell_escape(""), "''");
    }
}
