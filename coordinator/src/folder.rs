//! The campaign folder's small files: token, spec copy, URL, pid, and the lock that
//! keeps a second coordinator (or an `init --extend`) off a served database, and a
//! coordinator off a database that a command is reading.

use anyhow::{Context, Result, bail};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::io::AsRawFd;
use std::path::Path;
use std::time::{Duration, Instant};

pub const SPEC_COPY: &str = "campaign.toml";
pub const TOKEN_FILE: &str = "token";
pub const URL_FILE: &str = "coordinator.url";
pub const PID_FILE: &str = "coordinator.pid";
pub const LOCK_FILE: &str = "coordinator.lock";

/// Writes a file atomically: a temporary file beside it, fsynced, then renamed.
pub fn write_atomic(path: &Path, data: &[u8]) -> Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    {
        let mut f = File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
        f.write_all(data)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// An advisory lock on the folder, held while the value lives (released by the
/// kernel if the process dies, even by SIGKILL): exclusive for a coordinator, an
/// `init --extend` or a `retry`; shared for a command that opens campaign.db itself
/// because no coordinator serves the folder ([`lock_shared`]). `None` inside: a
/// reader that could not lock (see [`lock_shared`]) and holds nothing.
pub struct FolderLock(#[allow(dead_code)] Option<File>);

/// The folder's lock is held exclusively by another process: the one refusal that
/// stopping that process cures ([`lock_advising`] adds how).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct LockHeld(String);

/// Held exclusively by a process waiting in [`lock`] for the readers to finish, so
/// that no new reader comes in meanwhile: overlapping readers (several `watch meander
/// status`, an autoscale loop) could otherwise keep a coordinator out for ever.
pub const GATE_FILE: &str = "coordinator.lock.gate";

/// How long [`lock`] waits for commands that hold the lock shared while they read or
/// record the campaign in campaign.db: a `status`, a `results` or a `slurm` command
/// reading a large campaign, or a `slurm coordinator` waiting for its sbatch.
pub const READERS_WAIT: Duration = Duration::from_secs(300);

/// A non-blocking `flock`: `Ok(false)` if another open file holds a conflicting lock.
fn try_flock(f: &File, operation: libc::c_int) -> std::io::Result<bool> {
    // SAFETY: flock on a file descriptor the caller owns.
    if unsafe { libc::flock(f.as_raw_fd(), operation | libc::LOCK_NB) } == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.raw_os_error() == Some(libc::EWOULDBLOCK) { Ok(false) } else { Err(e) }
}

/// Opens (creating) a lock file for reading and writing: NFS emulates flock with
/// fcntl locks, whose shared form needs a readable file, the exclusive a writable one.
fn open_lock_file(path: &Path) -> std::io::Result<File> {
    OpenOptions::new().read(true).write(true).create(true).truncate(false).open(path)
}

/// The folder's lock, exclusively: refused at once if another process holds it so (a
/// coordinator serving the folder, an `init --extend`, a `retry`: a [`LockHeld`]
/// error), after waiting for commands that hold it shared to finish (new ones are
/// kept out meanwhile by [`GATE_FILE`]).
pub fn lock(dir: &Path) -> Result<FolderLock> {
    let path = dir.join(LOCK_FILE);
    let f = open_lock_file(&path).with_context(|| format!("cannot open {}", path.display()))?;
    let started = Instant::now();
    let mut gate: Option<File> = None;
    let (mut exclusive_looks, mut told, mut gate_unusable) = (0, false, false);
    loop {
        match try_flock(&f, libc::LOCK_EX) {
            // The gate, if taken, is let go on return: new readers then find the
            // lock held exclusively.
            Ok(true) => return Ok(FolderLock(Some(f))),
            Ok(false) => {}
            Err(e) => bail!(
                "cannot lock {}: {e}: its file system does not support flock locks (NFS without lockd, or Lustre \
                 mounted without flock?), which keep a second coordinator off the database; put the campaign \
                 folder on a file system that does",
                path.display()
            ),
        }
        if held_exclusively(&path) {
            // A few looks in a row (~0.5 s): grace for a holder that is just
            // finishing.
            exclusive_looks += 1;
            if exclusive_looks > 10 {
                return Err(LockHeld(holder(dir)).into());
            }
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        exclusive_looks = 0;
        if gate.is_none() && !gate_unusable {
            // Another waiter may have it already, which serves as well.
            match open_lock_file(&dir.join(GATE_FILE)) {
                Ok(g) => gate = Some(g).filter(|g| try_flock(g, libc::LOCK_EX).unwrap_or(false)),
                Err(e) => {
                    tracing::warn!(
                        "cannot open {} ({e}): new readers are not kept out while this waits",
                        dir.join(GATE_FILE).display()
                    );
                    gate_unusable = true;
                }
            }
        }
        if started.elapsed() >= READERS_WAIT {
            bail!(
                "commands reading campaign.db in {} (`meander status`, `results` or `slurm ...`) held {} for {} s; \
                 let them finish or stop them, then try again (`fuser {}` lists those on this host)",
                dir.display(),
                path.display(),
                READERS_WAIT.as_secs(),
                path.display()
            );
        }
        if !told && started.elapsed() >= Duration::from_secs(1) {
            tracing::info!(
                "waiting (at most {} s) for commands reading campaign.db in {} to finish",
                READERS_WAIT.as_secs(),
                dir.display()
            );
            told = true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// [`lock`], with `advice` added to its refusal when another process holds the lock
/// exclusively (the refusal that stopping that process cures).
pub fn lock_advising(dir: &Path, advice: &str) -> Result<FolderLock> {
    lock(dir).map_err(|e| if e.is::<LockHeld>() { anyhow::anyhow!("{e}: {advice}") } else { e })
}

/// Who holds the folder's lock exclusively, as well as the folder tells: the pid
/// file's coordinator if that process lives (a SIGKILLed coordinator leaves its pid
/// file behind).
fn holder(dir: &Path) -> String {
    match recorded_pid(dir) {
        Some(pid) if host::platform::process_alive(pid) => {
            format!("a coordinator is serving {} (pid {pid})", dir.display())
        }
        _ => format!(
            "another process holds {}: a coordinator starting, an `init --extend` or a `retry`",
            dir.join(LOCK_FILE).display()
        ),
    }
}

/// The campaign's token, from the folder's token file.
pub fn read_token(dir: &Path) -> Result<String> {
    Ok(host::token::read(&dir.join(TOKEN_FILE))?.0)
}

/// The pid in the folder's pid file (a coordinator's, while it runs or after it was
/// killed), if there is one.
pub fn recorded_pid(dir: &Path) -> Option<i32> {
    std::fs::read_to_string(dir.join(PID_FILE)).ok()?.trim().parse().ok()
}

/// Whether a process holds the lock file at `path` (the folder's lock or its gate)
/// exclusively, not merely shared.
fn held_exclusively(path: &Path) -> bool {
    File::open(path).is_ok_and(|f| matches!(try_flock(&f, libc::LOCK_SH), Ok(false)))
}

/// The folder's lock, shared, for a command about to open campaign.db itself: no
/// coordinator (nor an `init --extend` or a `retry`) can start on the database while
/// it is held. `None` if a process holds the lock exclusively or waits for it (the
/// caller looks for a coordinator again). The lock file is opened read-only where it
/// exists and cannot be opened for writing (a campaign folder of another user's).
/// Where this user may not read or create it, or its file system has no flock, the
/// command reads unlocked and says so: this user
/// could not have started a coordinator here either, or no coordinator can lock.
pub fn lock_shared(dir: &Path) -> Result<Option<FolderLock>> {
    if gate_is_closed(dir) {
        return Ok(None);
    }
    let path = dir.join(LOCK_FILE);
    let not_allowed = |e: &std::io::Error| matches!(e.raw_os_error(), Some(libc::EACCES | libc::EPERM | libc::EROFS));
    let unlocked = |why: &dyn std::fmt::Display| {
        tracing::warn!("cannot lock {} ({why}); reading campaign.db without it", path.display());
        Ok(Some(FolderLock(None)))
    };
    let f = match open_lock_file(&path) {
        Ok(f) => f,
        Err(e) if not_allowed(&e) => match File::open(&path) {
            Ok(f) => f,
            Err(e) if not_allowed(&e) || e.kind() == std::io::ErrorKind::NotFound => return unlocked(&e),
            Err(e) => return Err(e).with_context(|| format!("cannot open {}", path.display())),
        },
        Err(e) => return Err(e).with_context(|| format!("cannot open {}", path.display())),
    };
    match try_flock(&f, libc::LOCK_SH) {
        Ok(true) => Ok(Some(FolderLock(Some(f)))),
        Ok(false) => Ok(None),
        Err(e) => unlocked(&e),
    }
}

/// Whether a process waits in [`lock`] for the readers to finish (and keeps new
/// ones out meanwhile).
pub fn gate_is_closed(dir: &Path) -> bool {
    held_exclusively(&dir.join(GATE_FILE))
}

/// Whether some process holds the folder's lock exclusively: a coordinator serving
/// it, or an `init --extend` or a `retry` at work (commands reading the database hold
/// it shared, and are not counted). It looks by taking a shared lock and dropping it
/// at once (flock has no "test"), which [`lock`]'s retries absorb.
pub fn lock_is_held(dir: &Path) -> bool {
    held_exclusively(&dir.join(LOCK_FILE))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// An empty folder of this test process (no campaign, no lock file).
    pub(crate) fn scratch(tag: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("meander-folder-unit-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch folder");
        dir
    }

    #[test]
    fn readers_share_the_lock_and_hold_off_a_coordinator_until_they_are_done() {
        use std::sync::atomic::{AtomicBool, Ordering};
        let dir = scratch("readers");
        let first = lock_shared(&dir).expect("lock file").expect("free: shared");
        let second = lock_shared(&dir).expect("lock file").expect("shared beside a shared holder");
        assert!(!lock_is_held(&dir), "readers are taken for a coordinator");
        let all_done = std::sync::Arc::new(AtomicBool::new(false));
        let waiter = {
            let (dir, all_done) = (dir.clone(), all_done.clone());
            std::thread::spawn(move || {
                let locked = lock(&dir).map_err(|e| e.to_string());
                (all_done.load(Ordering::SeqCst), locked.map(|_| ()))
            })
        };
        std::thread::sleep(Duration::from_millis(500));
        // The coordinator now waits: a new reader must not get in before it.
        let deadline = Instant::now() + Duration::from_secs(10);
        while lock_shared(&dir).expect("lock file").is_some() {
            assert!(Instant::now() < deadline, "new readers still come in beside a waiting coordinator");
            std::thread::sleep(Duration::from_millis(50));
        }
        drop(first);
        std::thread::sleep(Duration::from_millis(300));
        all_done.store(true, Ordering::SeqCst);
        drop(second);
        let (after_the_readers, locked) = waiter.join().expect("waiter");
        assert_eq!(locked, Ok(()), "the exclusive lock was refused beside readers");
        assert!(after_the_readers, "the exclusive lock was taken while a reader still held the shared one");
        assert!(lock_shared(&dir).expect("lock file").is_some(), "the gate stayed closed after the coordinator got in");
    }

    #[test]
    fn a_holder_of_the_exclusive_lock_keeps_readers_and_a_second_coordinator_out() {
        let dir = scratch("exclusive");
        // A live pid (this test's own); a stale one is named as no coordinator below.
        let pid = std::process::id();
        std::fs::write(dir.join(PID_FILE), pid.to_string()).expect("pid file");
        let held = lock(&dir).expect("free: exclusive");
        assert!(lock_is_held(&dir));
        assert!(lock_shared(&dir).expect("lock file").is_none(), "a reader got in beside a coordinator");
        let asked = Instant::now();
        let second = lock(&dir).map(|_| ()).map_err(|e| e.to_string());
        let refused_after = asked.elapsed();
        assert_eq!(second, Err(format!("a coordinator is serving {} (pid {pid})", dir.display())));
        assert!(refused_after < Duration::from_secs(3), "a second coordinator waited {refused_after:?} to be refused");
        // A SIGKILLed coordinator's pid file stays behind, and its pid may be gone.
        std::fs::write(dir.join(PID_FILE), i32::MAX.to_string()).expect("pid file");
        let stale = lock(&dir).map(|_| ()).map_err(|e| e.to_string());
        assert!(stale.as_ref().is_err_and(|e| e.starts_with("another process holds")), "{stale:?}");
        drop(held);
        assert!(!lock_is_held(&dir));
        assert!(lock_shared(&dir).expect("lock file").is_some(), "the lock stayed taken after its holder let go");
    }
}
