//! Log lines, for every meander process: one line per event on stderr, with an
//! RFC 3339 UTC timestamp, the level and the process's name (`serve`,
//! `worker[NAME]`, `run`), as text or as one JSON object per line. `RUST_LOG` (or
//! the level given to [`init`]) filters them. Code logs with `tracing`'s macros.
//!
//! A line that cannot be written (the log's disk is full, its reader gone) is
//! dropped: no process may die of a log line.

use std::fmt::Write as _;
use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// How log lines are written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// `2026-12-22T01:49:27.123456Z  INFO serve: message key=value`
    #[default]
    Text,
    /// `{"timestamp": ..., "level": ..., "process": ..., "message": ..., key: value}`
    Json,
}

/// The filter when neither `RUST_LOG` nor a level is given.
pub const DEFAULT_LEVEL: &str = "info";

/// Why logging could not start.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{0:?} is not a level or filter: use error, warn, info, debug, trace, or RUST_LOG's syntax")]
    BadFilter(String),
}

/// The log flags of every meander process (`meander` takes them before or after its
/// subcommand).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct LogArgs {
    /// Which log lines to write: error, warn, info, debug or trace, or a filter in
    /// RUST_LOG's syntax (`info,coordinator=debug`). Overrides RUST_LOG [default:
    /// RUST_LOG, else info].
    #[arg(long, global = true, value_name = "LEVEL", value_parser = check_level)]
    pub log_level: Option<String>,
    /// Log lines as text (timestamp, level, process, message) or as one JSON object
    /// per line, for log collectors.
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

impl LogArgs {
    /// Starts logging for this process with these flags ([`init`]).
    pub fn init(&self, process: impl Into<String>) {
        // The level was checked when the flags were parsed.
        let _ = init(process, self.log_format, self.log_level.as_deref());
    }

    /// These flags as a child process of meander takes them, so that it logs alike.
    pub fn to_args(&self) -> Vec<String> {
        let mut args = Vec::new();
        if let Some(level) = &self.log_level {
            args.extend(["--log-level".to_string(), level.clone()]);
        }
        if self.log_format == LogFormat::Json {
            args.extend(["--log-format".to_string(), "json".to_string()]);
        }
        args
    }
}

/// A `--log-level` value, if it is a level, or a filter with targets (a bare word
/// would be read as a target and silence everything else).
fn check_level(text: &str) -> Result<String, LogError> {
    let levels = ["off", "error", "warn", "info", "debug", "trace"];
    let is_level = levels.contains(&text.trim().to_ascii_lowercase().as_str());
    let is_filter = text.contains(['=', ',']) && tracing_subscriber::EnvFilter::try_new(text).is_ok();
    if is_level || is_filter { Ok(text.to_string()) } else { Err(LogError::BadFilter(text.into())) }
}

/// Starts logging for this process, named `process` in every line. `level` (a
/// `--log-level` flag) wins over `RUST_LOG`, which wins over [`DEFAULT_LEVEL`].
/// A second call changes nothing (tests start several commands in one process).
pub fn init(process: impl Into<String>, format: LogFormat, level: Option<&str>) -> Result<(), LogError> {
    use tracing_subscriber::EnvFilter;
    let filter = match level {
        Some(l) => EnvFilter::try_new(l).map_err(|_| LogError::BadFilter(l.to_string()))?,
        None => EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(DEFAULT_LEVEL)),
    };
    let subscriber = tracing_subscriber::fmt()
        .with_env_filter(filter)
        // A writer that never fails: the fmt layer then has no error to print.
        .with_writer(|| LossyStderr)
        .event_format(Line { process: process.into(), format })
        .finish();
    let _ = tracing::subscriber::set_global_default(subscriber);
    Ok(())
}

/// Stderr whose write errors are swallowed.
struct LossyStderr;

impl std::io::Write for LossyStderr {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let _ = std::io::stderr().lock().write_all(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

struct Line {
    process: String,
    format: LogFormat,
}

impl<S, N> FormatEvent<S, N> for Line
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(&self, _: &FmtContext<'_, S, N>, mut w: Writer<'_>, event: &Event<'_>) -> std::fmt::Result {
        let mut time = String::new();
        SystemTime.format_time(&mut Writer::new(&mut time))?;
        let level = event.metadata().level().as_str();
        let mut fields = Fields::default();
        event.record(&mut fields);
        match self.format {
            LogFormat::Text => {
                write!(w, "{time} {level:>5} {}: {}", self.process, fields.message)?;
                for (k, v) in &fields.rest {
                    write!(w, " {k}={v}")?;
                }
                writeln!(w)
            }
            LogFormat::Json => {
                let mut obj = serde_json::Map::new();
                obj.insert("timestamp".into(), time.into());
                obj.insert("level".into(), level.into());
                obj.insert("process".into(), self.process.clone().into());
                obj.insert("message".into(), fields.message.into());
                for (k, v) in fields.rest {
                    obj.insert(k, v.into());
                }
                writeln!(w, "{}", serde_json::Value::Object(obj))
            }
        }
    }
}

/// An event's message and its other fields, as text.
#[derive(Default)]
struct Fields {
    message: String,
    rest: Vec<(String, String)>,
}

impl Visit for Fields {
    fn record_str(&mut self, field: &Field, value: &str) {
        self.put(field, value.to_string());
    }
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        let mut text = String::new();
        let _ = write!(text, "{value:?}");
        self.put(field, text);
    }
}

impl Fields {
    fn put(&mut self, field: &Field, value: String) {
        if field.name() == "message" {
            self.message = value;
        } else {
            self.rest.push((field.name().to_string(), value));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    /// What a subscriber with [`Line`] writes for one event.
    fn written(format: LogFormat, emit: impl FnOnce()) -> String {
        #[derive(Clone, Default)]
        struct Buffer(Arc<Mutex<Vec<u8>>>);
        impl std::io::Write for Buffer {
            fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
                self.0.lock().unwrap().extend_from_slice(buf);
                Ok(buf.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let buffer = Buffer::default();
        let out = buffer.clone();
        let subscriber = tracing_subscriber::fmt()
            .with_writer(move || buffer.clone())
            .event_format(Line { process: "worker[w1]".into(), format })
            .finish();
        tracing::subscriber::with_default(subscriber, emit);
        String::from_utf8(out.0.lock().unwrap().clone()).unwrap()
    }

    #[test]
    fn a_text_line_has_a_utc_timestamp_a_level_and_the_process() {
        let line = written(LogFormat::Text, || tracing::warn!(task = 3, "lease expired"));
        let (time, rest) = line.split_once(' ').unwrap();
        assert!(time.len() >= 20 && time.ends_with('Z') && time.as_bytes()[10] == b'T', "{line}");
        assert_eq!(rest.trim_start(), "WARN worker[w1]: lease expired task=3\n");
    }

    #[test]
    fn a_bad_level_is_refused_saying_what_is_accepted() {
        assert_eq!(check_level("debug").ok().as_deref(), Some("debug"));
        assert_eq!(check_level("info,coordinator=debug").ok().as_deref(), Some("info,coordinator=debug"));
        assert!(check_level("info=loud").is_err() && check_level("chatty").is_err());
        let e = check_level("loud").expect_err("not a level").to_string();
        assert!(e.starts_with("\"loud\" is not a level or filter: use error, warn"), "{e}");
        let args = LogArgs { log_level: Some("warn".into()), log_format: LogFormat::Json };
        assert_eq!(args.to_args(), ["--log-level", "warn", "--log-format", "json"]);
    }

    #[test]
    fn a_json_line_is_one_object_with_the_same_facts() {
        let line = written(LogFormat::Json, || tracing::info!(task = 3, "report \"kept\""));
        let v: serde_json::Value = serde_json::from_str(line.trim_end()).unwrap();
        assert_eq!(v["level"], "INFO");
        assert_eq!(v["process"], "worker[w1]");
        assert_eq!(v["message"], "report \"kept\"");
        assert_eq!(v["task"], "3");
        assert!(v["timestamp"].as_str().unwrap().ends_with('Z'));
        assert_eq!(line.lines().count(), 1);
    }
}
