//! A campaign's bearer token: a file of one line, readable by its owner only,
//! that the coordinator checks and every client sends.

use anyhow::{Context, Result, bail};
use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::Path;

/// Random bytes as lowercase hex.
pub fn random_hex(bytes: usize) -> Result<String> {
    let mut buf = vec![0u8; bytes];
    getrandom::fill(&mut buf).map_err(|e| anyhow::anyhow!("no randomness: {e}"))?;
    Ok(buf.iter().map(|b| format!("{b:02x}")).collect())
}

/// Writes a new 32-byte token to `path`, which must not exist, mode 0600.
pub fn write(path: &Path) -> Result<()> {
    let token = random_hex(32)?;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    writeln!(f, "{token}")?;
    f.sync_all()?;
    Ok(())
}

/// The token in `path`, and a warning when others may read the file (it is still
/// used: the campaign is the user's to protect).
pub fn read(path: &Path) -> Result<(String, Option<String>)> {
    let context = || format!("cannot read the token file {}", path.display());
    let mode = std::fs::metadata(path).with_context(context)?.permissions().mode();
    let warning = (mode & 0o077 != 0).then(|| {
        format!("the token file {} is readable by others (mode {:o}); chmod 600 it", path.display(), mode & 0o777)
    });
    let token = std::fs::read_to_string(path).with_context(context)?.trim().to_string();
    if token.is_empty() {
        bail!("the token file {} is empty", path.display());
    }
    Ok((token, warning))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_token_reads_back_and_a_shared_file_is_warned_of() {
        let dir = std::env::temp_dir().join(format!("meander-token-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("token");
        write(&path).unwrap();
        let (token, warning) = read(&path).unwrap();
        assert_eq!((token.len(), warning), (64, None));
        assert!(write(&path).is_err(), "an existing token is never overwritten");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(read(&path).unwrap().1.is_some_and(|w| w.contains("chmod 600")));
        std::fs::write(&path, "\n").unwrap();
        assert!(read(&path).unwrap_err().to_string().contains("is empty"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
