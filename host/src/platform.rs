//! The calls into the operating system that meander makes, in one place: the host's
//! name, signals, whether a process lives, the limit of open files, the machine's
//! memory, a process's CPU time, and how a child learns that its parent died.
//!
//! Everything here builds on every Unix meander builds for (Linux and macOS, x86-64
//! and arm64). A call that exists on one OS only sits behind `cfg(target_os = ...)`
//! with a portable way beside it, and the portable way is used on Linux too where
//! it does the same job (the parent-death pipe, which tests force with
//! [`PARENT_WATCH_ENV`]). Nothing else in the workspace calls `prctl` or reads `/proc`.

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::process::Command;

/// This host's name (`localhost` if it cannot be read).
pub fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    match String::from_utf8_lossy(&buf[..end]).trim() {
        name if rc == 0 && !name.is_empty() => name.to_string(),
        _ => "localhost".into(),
    }
}

/// The signals meander sends or arranges.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Signal {
    /// Stop cleanly (a worker checkpoints and releases; a coordinator stops at once).
    Term,
    Int,
    /// A worker: the job's walltime is nearly over.
    Usr1,
    /// A coordinator: drain (lease nothing more, wait for the running leases).
    Usr2,
    Kill,
}

impl Signal {
    fn raw(self) -> libc::c_int {
        match self {
            Signal::Term => libc::SIGTERM,
            Signal::Int => libc::SIGINT,
            Signal::Usr1 => libc::SIGUSR1,
            Signal::Usr2 => libc::SIGUSR2,
            Signal::Kill => libc::SIGKILL,
        }
    }

    fn from_raw(raw: libc::c_int) -> Option<Signal> {
        [Signal::Term, Signal::Int, Signal::Usr1, Signal::Usr2, Signal::Kill].into_iter().find(|s| s.raw() == raw)
    }
}

/// Sends `signal` to process `pid`; false if there is no such process (or it is not
/// ours to signal).
pub fn send_signal(pid: u32, signal: Signal) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return false };
    // SAFETY: kill(2) has no memory preconditions; a pid of 0 or below is refused
    // above (it would signal a group).
    pid > 0 && unsafe { libc::kill(pid, signal.raw()) } == 0
}

/// Whether process `pid` exists on this host (another user's counts).
pub fn process_alive(pid: i32) -> bool {
    // SAFETY: signal 0 only asks whether the process exists.
    pid > 0
        && (unsafe { libc::kill(pid, 0) } == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM))
}

/// Raises this process's soft limit of open files to its hard limit: each worker's
/// connection takes a descriptor, and a login node's soft limit (often 1024) is far
/// below what it allows (often 2^19 or more). Where it cannot, the limit stays.
pub fn raise_open_files_limit() {
    // SAFETY: getrlimit/setrlimit on this process, with a struct they fill or read.
    unsafe {
        let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) == 0 && r.rlim_cur < r.rlim_max {
            r.rlim_cur = r.rlim_max;
            // macOS refuses a soft limit above OPEN_MAX (10240, <sys/syslimits.h>),
            // whatever the hard one.
            #[cfg(target_os = "macos")]
            {
                r.rlim_cur = r.rlim_cur.min(10240);
            }
            libc::setrlimit(libc::RLIMIT_NOFILE, &r);
        }
    }
}

/// This machine's physical memory in bytes, if the OS says (POSIX `sysconf`, on
/// Linux and macOS alike).
pub fn total_memory_bytes() -> Option<u64> {
    // SAFETY: sysconf has no preconditions.
    let (pages, page_size) = unsafe { (libc::sysconf(libc::_SC_PHYS_PAGES), libc::sysconf(libc::_SC_PAGESIZE)) };
    let (pages, page_size) = (u64::try_from(pages).ok()?, u64::try_from(page_size).ok()?);
    pages.checked_mul(page_size).filter(|&b| b > 0)
}

/// CPU seconds (user + system) this process has used so far (portable `getrusage`).
pub fn own_cpu_seconds() -> f64 {
    let mut usage = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage fills the struct it is given.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, usage.as_mut_ptr()) } != 0 {
        return 0.0;
    }
    // SAFETY: filled by the successful call above (and zeroed before).
    let u = unsafe { usage.assume_init() };
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    secs(u.ru_utime) + secs(u.ru_stime)
}

/// CPU seconds (user + system) another process has used so far. Linux reads it from
/// `/proc`; elsewhere it is not measured (`None`).
pub fn process_cpu_seconds(pid: u32) -> Option<f64> {
    #[cfg(target_os = "linux")]
    {
        linux::stat_cpu(&format!("/proc/{pid}/stat")).map(|(_, cpu)| cpu)
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = pid;
        None
    }
}

/// CPU seconds of another process's threads, summed by thread name (Linux only:
/// elsewhere empty).
pub fn thread_cpu_seconds(pid: u32) -> std::collections::BTreeMap<String, f64> {
    #[cfg(target_os = "linux")]
    {
        linux::threads_cpu(pid)
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = pid;
        std::collections::BTreeMap::new()
    }
}

#[cfg(target_os = "linux")]
mod linux {
    /// The name and CPU seconds (user + system) in a /proc `stat` file.
    pub(super) fn stat_cpu(path: &str) -> Option<(String, f64)> {
        let stat = std::fs::read_to_string(path).ok()?;
        let (open, close) = (stat.find('(')?, stat.rfind(')')?);
        let name = stat.get(open + 1..close)?.to_string();
        let f: Vec<&str> = stat.get(close + 1..)?.split_whitespace().collect();
        let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
        // SAFETY: sysconf has no preconditions.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
        Some((name, ticks / hz))
    }

    pub(super) fn threads_cpu(pid: u32) -> std::collections::BTreeMap<String, f64> {
        let mut by_name = std::collections::BTreeMap::new();
        for task in std::fs::read_dir(format!("/proc/{pid}/task")).into_iter().flatten().flatten() {
            if let Some((name, cpu)) = stat_cpu(&format!("{}/stat", task.path().display())) {
                *by_name.entry(name).or_insert(0.0) += cpu;
            }
        }
        by_name
    }
}

// ---------------------------------------------------------------------------------
// A child that dies with its parent.

/// Set to `pipe` (in the parent's environment) to use the portable parent-death pipe
/// on Linux as well, where `prctl(PR_SET_PDEATHSIG)` is used otherwise: what the
/// tests of the portable way set.
pub const PARENT_WATCH_ENV: &str = "MEANDER_PARENT_WATCH";

/// What a child started by [`dies_with_parent`] finds in its environment:
/// `FD:SIGNAL`, the read end of its lifeline pipe and the signal to raise at its EOF.
pub const LIFELINE_ENV: &str = "MEANDER_LIFELINE";

/// The parent's end of a child's lifeline pipe: the child gets its signal when this
/// is dropped, as when the parent dies (the kernel closes it then, even on SIGKILL).
/// Keep it as long as the child should live on.
#[derive(Debug)]
pub struct Lifeline(#[allow(dead_code)] OwnedFd);

/// Which way the child of [`dies_with_parent`] learns of its parent's death.
fn pipe_watch() -> bool {
    !cfg!(target_os = "linux") || std::env::var(PARENT_WATCH_ENV).as_deref() == Ok("pipe")
}

/// Makes the child that `cmd` will start get `signal` when this process dies, even by
/// SIGKILL. On Linux the kernel sends it (`prctl(PR_SET_PDEATHSIG)`: when the thread
/// that spawned the child exits, so spawn from a thread that lives as long as the
/// child should); elsewhere, or with [`PARENT_WATCH_ENV`]`=pipe`, the child holds the
/// read end of a pipe whose write end only this process holds ([`Lifeline`]), and
/// raises `signal` at its EOF: the child must be a meander binary that calls
/// [`watch_lifeline`] at its start. The `Lifeline`, if any, must be kept.
pub fn dies_with_parent(cmd: &mut Command, signal: Signal) -> io::Result<Option<Lifeline>> {
    if pipe_watch() {
        return lifeline_pipe(cmd, signal).map(Some);
    }
    #[cfg(target_os = "linux")]
    {
        pdeathsig(cmd, signal);
    }
    Ok(None)
}

#[cfg(target_os = "linux")]
fn pdeathsig(cmd: &mut Command, signal: Signal) {
    use std::os::unix::process::CommandExt;
    let parent = std::process::id() as libc::pid_t;
    let raw = signal.raw();
    // SAFETY: the closure runs in the child between fork and exec and only makes
    // async-signal-safe calls (prctl, getppid, raise).
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, raw) != 0 {
                return Err(io::Error::last_os_error());
            }
            // The parent died before the prctl: nobody will send the signal.
            if libc::getppid() != parent {
                libc::raise(raw);
            }
            Ok(())
        });
    }
}

/// A pipe whose two ends are closed on exec, so that no other child inherits them.
fn cloexec_pipe() -> io::Result<(OwnedFd, OwnedFd)> {
    let mut fds = [0 as RawFd; 2];
    // SAFETY: pipe fills the two descriptors it is given.
    if unsafe { libc::pipe(fds.as_mut_ptr()) } != 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: both were just opened by pipe and are owned by nothing else.
    let (read, write) = unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) };
    for fd in [&read, &write] {
        set_cloexec(fd.as_raw_fd(), true)?;
    }
    Ok((read, write))
}

fn set_cloexec(fd: RawFd, on: bool) -> io::Result<()> {
    let flags = if on { libc::FD_CLOEXEC } else { 0 };
    // SAFETY: fcntl on a descriptor the caller holds.
    if unsafe { libc::fcntl(fd, libc::F_SETFD, flags) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

fn lifeline_pipe(cmd: &mut Command, signal: Signal) -> io::Result<Lifeline> {
    use std::os::unix::process::CommandExt;
    let (read, write) = cloexec_pipe()?;
    let read_fd = read.as_raw_fd();
    cmd.env(LIFELINE_ENV, format!("{read_fd}:{}", signal.raw()));
    // SAFETY: the closure runs in the child between fork and exec and only calls
    // fcntl, which is async-signal-safe. `read` stays open in the parent until the
    // command has spawned (it is moved into the closure, which the command keeps).
    unsafe {
        cmd.pre_exec(move || {
            // This child alone keeps the read end across its exec.
            let _keep = &read;
            if libc::fcntl(read_fd, libc::F_SETFD, 0) != 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(())
        });
    }
    Ok(Lifeline(write))
}

/// In a child started by [`dies_with_parent`] with the pipe: watches the lifeline
/// on a thread of its own and raises the signal named in [`LIFELINE_ENV`] when the
/// parent's end closes. Does nothing without that variable; an unusable one is
/// ignored (the child then does not learn of its parent's death, as when started by
/// hand). The variable is removed, so that the child's own children do not take it.
pub fn watch_lifeline() {
    let Ok(value) = std::env::var(LIFELINE_ENV) else { return };
    // SAFETY: called at the start of main, before any other thread reads the
    // environment.
    unsafe { std::env::remove_var(LIFELINE_ENV) };
    let Some((fd, signal)) = value.split_once(':').and_then(|(fd, sig)| {
        let fd: RawFd = fd.parse().ok()?;
        Some((fd, Signal::from_raw(sig.parse().ok()?)?))
    }) else {
        return;
    };
    // SAFETY: F_GETFD only asks whether `fd` is an open descriptor.
    if fd < 0 || unsafe { libc::fcntl(fd, libc::F_GETFD) } < 0 {
        return;
    }
    let _ = set_cloexec(fd, true);
    // SAFETY: the parent handed this open descriptor to this process alone
    // (`LIFELINE_ENV`), and nothing else here takes it.
    let mut pipe = std::fs::File::from(unsafe { OwnedFd::from_raw_fd(fd) });
    let _ = std::thread::Builder::new().name("lifeline".into()).spawn(move || {
        use std::io::Read;
        let mut buf = [0u8; 64];
        // EOF (or the pipe broken): the parent is gone. Bytes written are ignored.
        while let Ok(n) = pipe.read(&mut buf)
            && n > 0
        {}
        send_signal(std::process::id(), signal);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_host_has_a_name_memory_and_this_process_lives() {
        assert!(!hostname().is_empty());
        assert!(process_alive(std::process::id() as i32));
        assert!(!process_alive(0) && !process_alive(-1));
        let memory = total_memory_bytes().expect("the machine's memory");
        assert!(memory > 1 << 26, "{memory} bytes");
        assert!(own_cpu_seconds() >= 0.0);
        assert!(!send_signal(0, Signal::Term), "pid 0 would be the process group");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_process_cpu_time_is_read_for_itself_and_its_threads() {
        let me = std::process::id();
        assert!(process_cpu_seconds(me).is_some());
        assert!(!thread_cpu_seconds(me).is_empty());
    }

    #[test]
    fn a_lifeline_child_sees_eof_once_the_parent_end_is_dropped() {
        // The child reads its end of the pipe until EOF: it gets there only if it
        // holds the read end and not the write end (which would keep the pipe open).
        let mut cmd = Command::new("sh");
        cmd.args(["-c", "fd=${MEANDER_LIFELINE%%:*}; cat <&$fd >/dev/null && echo eof ${MEANDER_LIFELINE#*:}"]);
        cmd.stdout(std::process::Stdio::piped());
        let line = lifeline_pipe(&mut cmd, Signal::Usr2).expect("pipe");
        let mut child = cmd.spawn().expect("sh");
        std::thread::sleep(std::time::Duration::from_millis(200));
        assert!(child.try_wait().expect("wait").is_none(), "the child saw EOF with the parent's end open");
        drop(line);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while child.try_wait().expect("wait").is_none() {
            if std::time::Instant::now() > deadline {
                let _ = child.kill();
                panic!("the child never saw EOF: it holds the write end too");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let out = child.wait_with_output().expect("output");
        assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), format!("eof {}", libc::SIGUSR2));
    }
}
