//! A command's output on stdout. A reader that goes away (`meander status | head`)
//! ends the command quietly with status 0, as SIGPIPE ends a C tool (Rust ignores
//! SIGPIPE, so the write fails instead, and `println!` would panic); any other write
//! error, such as a full disk behind a redirection, is an error that names stdout.
//!
//! Every command that prints data takes `--format json|csv|table` ([`Format`]): a
//! table on a terminal unless told otherwise, and, piped, what the command has always
//! printed there ([`Format::resolve`]).

use std::fmt;
use std::io::{self, Write};

/// How a command prints its data.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// Aligned columns for people.
    Table,
    /// One JSON document (with its `schema` and `provenance`).
    Json,
    /// Comma-separated rows with a header line, for spreadsheets and pipes.
    Csv,
}

impl Format {
    /// `given`, else a table when stdout is a terminal, else `piped`.
    pub fn resolve(given: Option<Format>, piped: Format) -> Format {
        use std::io::IsTerminal;
        given.unwrap_or(if io::stdout().is_terminal() { Format::Table } else { piped })
    }
}

/// A number for a CSV cell: empty when it is missing or not finite.
pub fn csv_number(v: Option<f64>) -> String {
    v.filter(|x| x.is_finite()).map(|x| x.to_string()).unwrap_or_default()
}

/// Stdout's reader went away; `main` ends quietly on it.
#[derive(Debug, thiserror::Error)]
#[error("stdout was closed by its reader")]
pub struct StdoutClosed;

/// Writes `args` to stdout and flushes it, so that an error surfaces here.
pub fn write_stdout(args: fmt::Arguments<'_>) -> anyhow::Result<()> {
    let mut out = io::stdout().lock();
    out.write_fmt(args).and_then(|()| out.flush()).map_err(|e| {
        if e.kind() == io::ErrorKind::BrokenPipe {
            anyhow::Error::new(StdoutClosed)
        } else {
            anyhow::Error::new(e).context("cannot write to stdout")
        }
    })
}

/// Stdout as an [`io::Write`] for code that takes a writer: a closed pipe becomes
/// an error that [`is_stdout_closed`] recognises.
pub struct Stdout;

impl Write for Stdout {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        io::stdout().write(buf).map_err(mark_closed)
    }
    fn flush(&mut self) -> io::Result<()> {
        io::stdout().flush().map_err(mark_closed)
    }
}

fn mark_closed(e: io::Error) -> io::Error {
    if e.kind() == io::ErrorKind::BrokenPipe { io::Error::other(StdoutClosed) } else { e }
}

/// Whether `e` says only that stdout's reader went away.
pub fn is_stdout_closed(e: &anyhow::Error) -> bool {
    e.chain().any(|cause| {
        cause.is::<StdoutClosed>()
            || cause
                .downcast_ref::<io::Error>()
                .and_then(|io| io.get_ref())
                .is_some_and(|inner| inner.is::<StdoutClosed>())
    })
}

/// `println!` that returns an error from the enclosing function instead of panicking
/// (see the module doc).
macro_rules! outln {
    () => { $crate::output::write_stdout(format_args!("\n"))? };
    ($($arg:tt)*) => { $crate::output::write_stdout(format_args!("{}\n", format_args!($($arg)*)))? };
}
pub(crate) use outln;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_closed_pipe_is_recognised_through_an_io_error_and_context() {
        let direct = anyhow::Error::new(StdoutClosed);
        assert!(is_stdout_closed(&direct));
        let through_writer = anyhow::Error::new(mark_closed(io::Error::from(io::ErrorKind::BrokenPipe)))
            .context("cannot print the job list");
        assert!(is_stdout_closed(&through_writer));
        let other_pipe = anyhow::Error::new(io::Error::from(io::ErrorKind::BrokenPipe)).context("sbatch's stdin");
        assert!(!is_stdout_closed(&other_pipe), "a broken pipe to a child is a real error");
        let full = anyhow::Error::new(mark_closed(io::Error::from(io::ErrorKind::StorageFull)));
        assert!(!is_stdout_closed(&full));
    }
}
