//! Processes: the binaries of this build, run to their end or started in the
//! background under a [`Guard`] that stops them however the test ends, signals, and
//! waits with a limit (for a process to exit, or for a condition to hold). Nothing
//! here knows about campaigns.

use std::ops::{Deref, DerefMut};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output};
use std::time::{Duration, Instant};

/// How often [`exit_within`] looks whether its child has exited.
const EXIT_POLL: Duration = Duration::from_millis(20);

/// A binary of this build, `meander` or `meander-worker`: beside the folder that
/// holds the test programs (`target/<profile>/deps`). Panics, saying how to build it,
/// if it is not there.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built: run the tests with `cargo test --workspace` (which builds the binaries) or build them first",
        path.display()
    );
    path
}

/// `meander` of this build, as a command to add arguments to.
pub fn meander_command() -> Command {
    Command::new(bin("meander"))
}

/// Runs `command` to its end: (exit code, -1 if a signal ended it; stdout; stderr).
pub fn output_of(command: &mut Command) -> (i32, String, String) {
    let out = command.output().unwrap_or_else(|e| panic!("cannot run {command:?}: {e}"));
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `meander ARGS` run to its end: (exit code, stdout, stderr).
pub fn meander(args: &[&str]) -> (i32, String, String) {
    output_of(meander_command().args(args))
}

/// `meander ARGS`, which must succeed: its stdout.
pub fn meander_ok(args: &[&str]) -> String {
    let (code, out, err) = meander(args);
    assert_eq!(code, 0, "meander {}: {err}", args.join(" "));
    out
}

/// Runs `command`, which must succeed: its output.
pub fn run_ok(command: &mut Command) -> Output {
    let out = command.output().unwrap_or_else(|e| panic!("cannot run {command:?}: {e}"));
    assert!(out.status.success(), "{command:?} failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    out
}

/// Waits at most `limit` for `child` to exit: its status, or None if it was still
/// running (it is then killed and reaped).
pub fn exit_within(child: &mut Child, limit: Duration) -> Option<ExitStatus> {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("the state of a child") {
            return Some(status);
        }
        if start.elapsed() >= limit {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(EXIT_POLL);
    }
}

/// [`exit_within`] for a child that must exit within `limit`: panics naming `what`
/// otherwise.
pub fn wait_exit(child: &mut Child, what: &str, limit: Duration) -> ExitStatus {
    exit_within(child, limit).unwrap_or_else(|| panic!("{what} did not exit within {} s", limit.as_secs()))
}

/// Asks `ready` every `every` until it holds, for at most `limit`: whether it held.
/// `ready` may panic to end the wait early (a process it waits on has died, say).
pub fn wait_until(limit: Duration, every: Duration, mut ready: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    loop {
        if ready() {
            return true;
        }
        if start.elapsed() >= limit {
            return false;
        }
        std::thread::sleep(every);
    }
}

/// [`wait_until`] for what must come within `limit`: panics naming `what` otherwise,
/// and says on stderr how long it took.
pub fn wait_for(what: &str, limit: Duration, every: Duration, ready: impl FnMut() -> bool) {
    let start = Instant::now();
    assert!(wait_until(limit, every, ready), "timed out after {limit:?} waiting for {what}");
    eprintln!("{what}: after {:.1} s", start.elapsed().as_secs_f64());
}

/// Sends `sig` to the process `pid` (a child of this test, not yet reaped), which
/// must take it.
pub fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: kill(2) touches no memory of this process.
    let sent = unsafe { libc::kill(pid as libc::pid_t, sig) };
    assert_eq!(sent, 0, "kill({pid}, {sig}): {}", std::io::Error::last_os_error());
}

/// Sends `sig` to the process group `pgid` (a child spawned with `process_group(0)`
/// leads the group of its pid), which must take it. Through kill(2), not procps'
/// `kill -- -PGID`, which as root on this kind of machine may take the argument for
/// every process.
pub fn signal_group(pgid: u32, sig: libc::c_int) {
    // SAFETY: kill(2) touches no memory of this process.
    let sent = unsafe { libc::kill(-(pgid as libc::pid_t), sig) };
    assert_eq!(sent, 0, "kill(-{pgid}, {sig}): {}", std::io::Error::last_os_error());
}

/// How a [`Guard`] stops its process.
#[derive(Clone, Copy, Debug)]
pub enum Stop {
    /// SIGKILL.
    Kill,
    /// SIGKILL to its whole process group (a script and all it started); the child
    /// must lead its group (spawned with `process_group(0)`).
    KillGroup,
    /// SIGTERM, so that it stops cleanly, then SIGKILL if it is still running after
    /// the grace.
    Term(Duration),
}

/// A child process stopped as its [`Stop`] says and reaped when the guard is dropped,
/// however the test ends, so that no test leaves processes behind. It derefs to the
/// [`Child`].
pub struct Guard {
    child: Child,
    stop: Stop,
}

impl Guard {
    pub fn new(child: Child, stop: Stop) -> Guard {
        Guard { child, stop }
    }
}

impl Deref for Guard {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.child
    }
}

impl DerefMut for Guard {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.child
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        let pid = self.child.id() as libc::pid_t;
        match self.stop {
            Stop::Kill => {
                let _ = self.child.kill();
            }
            // Even once the leader has exited: what it started may still run.
            // SAFETY: kill(2) touches no memory of this process.
            Stop::KillGroup => unsafe {
                libc::kill(-pid, libc::SIGKILL);
            },
            Stop::Term(grace) => {
                if matches!(self.child.try_wait(), Ok(None)) {
                    // SAFETY: kill(2) of a child not yet reaped.
                    unsafe { libc::kill(pid, libc::SIGTERM) };
                    exit_within(&mut self.child, grace);
                }
            }
        }
        let _ = self.child.wait();
    }
}
