//! The campaign folder's small files: token, spec copy, URL, pid, and the lock that
//! keeps a second coordinator (or an `init --extend`) off a served database.

use anyhow::{Context, Result, bail};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::io::AsRawFd;
use std::path::Path;

pub const SPEC_COPY: &str = "campaign.toml";
pub const TOKEN_FILE: &str = "token";
pub const URL_FILE: &str = "coordinator.url";
pub const PID_FILE: &str = "coordinator.pid";
pub const LOCK_FILE: &str = "coordinator.lock";

/// Random bytes as lowercase hex.
pub fn random_hex(bytes: usize) -> Result<String> {
    let mut buf = vec![0u8; bytes];
    getrandom::fill(&mut buf).map_err(|e| anyhow::anyhow!("no randomness: {e}"))?;
    Ok(buf.iter().map(|b| format!("{b:02x}")).collect())
}

/// A new 32-byte token, readable by the owner only.
pub fn write_token(path: &Path) -> Result<()> {
    let token = random_hex(32)?;
    let mut f = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    writeln!(f, "{token}")?;
    f.sync_all()?;
    Ok(())
}

pub fn read_token(dir: &Path) -> Result<String> {
    let path = dir.join(TOKEN_FILE);
    let t = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let t = t.trim().to_string();
    if t.is_empty() {
        bail!("{} is empty", path.display());
    }
    Ok(t)
}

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

/// An exclusive advisory lock on the folder, held while the value lives (released by
/// the kernel if the process dies, even by SIGKILL).
pub struct FolderLock(#[allow(dead_code)] File);

pub fn lock(dir: &Path) -> Result<FolderLock> {
    let path = dir.join(LOCK_FILE);
    let f = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    // A few tries: `lock_is_held` takes the lock for an instant to look.
    for attempt in 0.. {
        // SAFETY: flock on a file descriptor we own.
        if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
            break;
        }
        if attempt == 10 {
            let pid = std::fs::read_to_string(dir.join(PID_FILE)).unwrap_or_default();
            bail!("a coordinator is serving {} (pid {})", dir.display(), pid.trim());
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    Ok(FolderLock(f))
}

/// Whether some process holds the folder's lock: a coordinator serving it, or an
/// `init --extend` or a `retry` at work. It looks by taking a shared lock and
/// dropping it at once (flock has no "test"), which [`lock`]'s retries absorb.
pub fn lock_is_held(dir: &Path) -> bool {
    let Ok(f) = File::open(dir.join(LOCK_FILE)) else {
        return false;
    };
    // SAFETY: flock on a file descriptor we own; closing it releases the lock.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) } == 0 {
        return false;
    }
    std::io::Error::last_os_error().raw_os_error() == Some(libc::EWOULDBLOCK)
}
