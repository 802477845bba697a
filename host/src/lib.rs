//! # host
//!
//! What the two binaries, `meander` and `meander-worker`, need from the machine
//! they run on and the shell that starts them, written once: the command-line
//! pass before clap ([`argv`]), exit codes and refusals ([`refusal`]), log lines
//! ([`log`]), the campaign's token file ([`token`]) and the operating-system calls
//! ([`platform`]).
//!
//! It may not know of campaigns, tasks or the simulator: it is plumbing, shared so
//! that the binaries behave alike.

pub mod argv;
pub mod log;
pub mod platform;
pub mod refusal;
pub mod token;

pub use refusal::{FAILED, Refused, TIMED_OUT, TimedOut, USAGE, exit_status, refused};
