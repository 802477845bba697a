//! The exit statuses of `meander` and `meander-worker`: 0 when the command did
//! what it was asked (or its reader went away); 2 when it was refused as given (the
//! command line or its input: an unknown or missing flag, a value out of range, a
//! spec that does not parse or validate or differs from the campaign's, a folder
//! that holds no campaign), before anything was run or changed; 1 when it failed
//! otherwise (files, the database, the network, a coordinator, SLURM, a worker,
//! this CPU); 3 when a wait with a time limit (`meander wait --timeout`) ran out.
//!
//! clap's own errors are usage errors; a refusal found after parsing is marked by
//! wrapping it in [`Refused`] ([`refused`], [`refuse!`](crate::refuse)), which
//! `main` looks for in the error's chain.

use std::error::Error as StdError;

/// A refusal of the command as given. Displays as what it wraps.
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct Refused(Box<dyn StdError + Send + Sync>);

/// `e` (a typed error, or a message) as a refusal of the command as given: exit
/// status 2.
pub fn refused(e: impl Into<Box<dyn StdError + Send + Sync>>) -> anyhow::Error {
    anyhow::Error::new(Refused(e.into()))
}

/// `bail!` for a refusal of the command as given (exit status 2).
#[macro_export]
macro_rules! refuse {
    ($($arg:tt)*) => {
        return Err($crate::refusal::refused(format!($($arg)*)))
    };
}

/// A wait that ran out of time: exit status 3.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct TimedOut(pub String);

/// Exit status 2 for a usage error: the command line or its input was refused.
pub const USAGE: u8 = 2;
/// Exit status 1: the command failed once it was accepted (or could not run here).
pub const FAILED: u8 = 1;
/// Exit status 3: a wait's time limit passed first ([`TimedOut`]).
pub const TIMED_OUT: u8 = 3;

/// The exit status of a command that ended with `e`.
pub fn exit_status(e: &anyhow::Error) -> u8 {
    if e.chain().any(|c| c.is::<Refused>()) {
        USAGE
    } else if e.chain().any(|c| c.is::<TimedOut>()) {
        TIMED_OUT
    } else {
        FAILED
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn a_refusal_keeps_its_status_and_its_words_through_context() {
        #[derive(Debug, thiserror::Error)]
        #[error("invalid density = -1: must be >= 0")]
        struct BadDensity;
        let wrapped = Err::<(), _>(refused(BadDensity)).context("in spec.toml").expect_err("an error");
        assert_eq!(exit_status(&wrapped), USAGE);
        let text = format!("{wrapped:#}");
        assert_eq!(text, "in spec.toml: invalid density = -1: must be >= 0");
        assert_eq!(exit_status(&anyhow::anyhow!("cannot write")), FAILED);
        let f = || -> anyhow::Result<()> { crate::refuse!("--jobs {}: at least 1", 0) };
        let e = f().expect_err("refused");
        assert_eq!((exit_status(&e), e.to_string()), (USAGE, "--jobs 0: at least 1".to_string()));
        let late = anyhow::Error::new(TimedOut("not done after 5 s".into())).context("meander wait");
        assert_eq!(exit_status(&late), TIMED_OUT);
    }
}
