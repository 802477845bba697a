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

/// One progress line on stderr. A line that cannot be written (the log's disk is
/// full, its reader gone) is dropped: `eprintln!` would panic and lose the task's
/// work since its last checkpoint over a log line.
pub fn log(msg: &str) {
    use std::io::Write;
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let (h, m, s) = ((t / 3600) % 24, (t / 60) % 60, t % 60);
    let _ = writeln!(std::io::stderr().lock(), "{h:02}:{m:02}:{s:02} meander-worker[{}]: {msg}", std::process::id());
}

/// Parses a duration: `500ms`, `30s`, `2m`, `1h`, `1d` or a plain number of seconds.
pub fn parse_duration(s: &str) -> Result<std::time::Duration, String> {
    let t = s.trim();
    let (num, unit) = match t.find(|c: char| c.is_ascii_alphabetic()) {
        Some(i) => t.split_at(i),
        None => (t, "s"),
    };
    let v: f64 = num.trim().parse().map_err(|_| format!("{s:?} is not a duration (use e.g. 500ms, 30s, 2m, 1h)"))?;
    let scale = match unit.trim() {
        "ms" => 1e-3,
        "s" | "sec" => 1.0,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        "d" => 86400.0,
        u => {
            return Err(format!("unknown unit {u:?} in {s:?} (use ms, s, m, h or d)"));
        }
    };
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("{s:?} is not a non-negative duration"));
    }
    Ok(std::time::Duration::from_secs_f64(v * scale))
}

#[cfg(test)]
mod tests {
    use super::parse_duration;
    use std::time::Duration;

    #[test]
    fn durations() {
        assert_eq!(parse_duration("30s"), Ok(Duration::from_secs(30)));
        assert_eq!(parse_duration("2m"), Ok(Duration::from_secs(120)));
        assert_eq!(parse_duration("500ms"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_duration("7"), Ok(Duration::from_secs(7)));
        assert!(parse_duration("x").is_err());
        assert!(parse_duration("3 weeks").is_err());
        assert!(parse_duration("-1s").is_err());
    }
}
