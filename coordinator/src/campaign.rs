//! Making a campaign folder from a spec (database, token, spec copy, every task
//! enumerated), atomically: built in a scratch folder beside it and moved in with
//! the database last; or checking an existing one against a spec, or extending it.

use crate::{folder, queue};
use anyhow::{Context, Result};
use host::{refuse, refused};
use schemas::CampaignSpec;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The largest spec file read: a spec is a few lines, and a list of 10^6 densities
/// (the most grid points a campaign may have) about 20 MB.
pub const MAX_SPEC_BYTES: u64 = 64 << 20;

/// Reads and checks a spec file; a refusal is said as `spec.toml:LINE:COLUMN:
/// campaign spec: `field`: reason` (where the text places it), exit status 2.
pub fn read_spec(path: &Path) -> Result<CampaignSpec> {
    use std::io::Read;
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_SPEC_BYTES + 1).read_to_end(&mut bytes))
        .with_context(|| format!("cannot read {}", path.display()))?;
    if bytes.len() as u64 > MAX_SPEC_BYTES {
        refuse!("{}: larger than {} MiB: not a campaign spec", path.display(), MAX_SPEC_BYTES >> 20);
    }
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = e.utf8_error().valid_up_to();
        let before = String::from_utf8_lossy(&e.as_bytes()[..valid]);
        let at = schemas::spec::SpecLocation::of(&before, valid);
        refused(format!("{}:{at}: campaign spec: not UTF-8 text (a TOML file is UTF-8)", path.display()))
    })?;
    CampaignSpec::from_toml(&text).map_err(|e| {
        let at = e.location.map_or(String::new(), |l| format!(":{l}"));
        refused(format!("{}{at}: {e}", path.display()))
    })
}

/// What `init` did, in one line for the user.
pub async fn init(spec: &CampaignSpec, dir: &Path, extend: bool) -> Result<String> {
    if dir.join(queue::DB_FILE).exists() {
        return reinit(spec, dir, extend).await;
    }
    spec.check_reports_fit().map_err(refused)?;
    let start = Instant::now();
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).with_context(|| {
        format!("cannot create {} (the folder that is to hold {})", parent.display(), dir.display())
    })?;
    let base = dir.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| "campaign".into());
    // Named after this host and process, so that only this host's abandoned builds
    // are removed (on a shared file system another node's init may be at work).
    let host = host::platform::hostname();
    let scratch_prefix = format!(".{base}.init-");
    remove_abandoned_builds(&parent, &scratch_prefix, &host);
    let tmp = parent.join(format!("{scratch_prefix}{}@{host}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let built = build(spec, &tmp).await;
    let tasks = match built {
        Ok(n) => n,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    match move_into_place(&tmp, dir) {
        Ok(Placed::Created) => {}
        Ok(Placed::CreatedMeanwhile) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return reinit(spec, dir, extend).await;
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    }
    Ok(format!(
        "created campaign {:?} in {}: {} tasks over {} grid points ({} seeds each) in {:.2} s",
        spec.name,
        dir.display(),
        tasks,
        spec.points().len(),
        spec.grid.seeds,
        start.elapsed().as_secs_f64()
    ))
}

enum Placed {
    Created,
    /// Another `init` (or `run`) created the campaign while this one built its own.
    CreatedMeanwhile,
}

/// Moves a built campaign from `tmp` into `dir`, file by file with the database last
/// (its presence is what marks a campaign), holding the folder's lock so that two
/// `init`s racing on a new folder cannot both move theirs in: the later would replace
/// the database under the earlier's coordinator.
fn move_into_place(tmp: &Path, dir: &Path) -> Result<Placed> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let _lock = folder::lock_advising(dir, "another `meander init` or `meander run` is creating this campaign")?;
    if dir.join(queue::DB_FILE).exists() {
        return Ok(Placed::CreatedMeanwhile);
    }
    [folder::TOKEN_FILE, folder::SPEC_COPY, queue::DB_FILE]
        .iter()
        .try_for_each(|f| std::fs::rename(tmp.join(f), dir.join(f)))
        .and_then(|_| std::fs::remove_dir(tmp))
        .with_context(|| format!("cannot move the new campaign from {} into {}", tmp.display(), dir.display()))?;
    Ok(Placed::Created)
}

/// Removes the scratch folders of earlier `init`s of this folder on this host whose
/// process is gone (killed by Ctrl-C or SIGKILL while building): they are named
/// `PREFIX PID@HOST` (`PREFIX PID` before 2026-12-18, taken as this host's).
fn remove_abandoned_builds(parent: &Path, prefix: &str, host: &str) {
    let Ok(entries) = std::fs::read_dir(parent) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(rest) = name.to_str().and_then(|n| n.strip_prefix(prefix)) else { continue };
        let (pid, on) = rest.split_once('@').unwrap_or((rest, host));
        let Some(pid) = pid.parse::<i32>().ok().filter(|_| on == host) else {
            continue;
        };
        if !host::platform::process_alive(pid) && std::fs::remove_dir_all(entry.path()).is_ok() {
            tracing::info!("removed {}, left by an init that was stopped", entry.path().display());
        }
    }
}

async fn build(spec: &CampaignSpec, tmp: &Path) -> Result<u64> {
    let parent = tmp.parent().unwrap_or(tmp);
    std::fs::create_dir_all(tmp).with_context(|| format!("cannot create a folder in {}", parent.display()))?;
    host::token::write(&tmp.join(folder::TOKEN_FILE))
        .with_context(|| format!("cannot write in {}", parent.display()))?;
    folder::write_atomic(&tmp.join(folder::SPEC_COPY), spec.to_toml().as_bytes())
        .with_context(|| format!("cannot write in {}", parent.display()))?;
    let mut conn = queue::open_build(&tmp.join(queue::DB_FILE)).await?;
    let n = queue::create_campaign(&mut conn, spec).await?;
    queue::finish_build(conn).await?;
    // The database file itself, fsynced before it is moved into place.
    std::fs::File::open(tmp.join(queue::DB_FILE))?.sync_all()?;
    Ok(n)
}

async fn reinit(spec: &CampaignSpec, dir: &Path, extend: bool) -> Result<String> {
    let _lock =
        folder::lock_advising(dir, "stop it first (it may be another `meander run` of this campaign still stopping)")?;
    let mut conn = queue::open_rw(&dir.join(queue::DB_FILE), false, true).await?;
    let old = queue::load_spec(&mut conn).await?;
    let spec = &spec.for_campaign(&old);
    let diffs = old.differences(spec);
    if diffs.is_empty() {
        return Ok(format!(
            "nothing to do: {} already holds campaign {:?} with this spec ({} tasks)",
            dir.display(),
            old.name,
            old.task_count()
        ));
    }
    let listing = diffs.iter().map(|d| format!("  {d}")).collect::<Vec<_>>().join("\n");
    if !extend {
        refuse!(
            "{} holds campaign {:?} with another spec:\n{listing}\nrun with --extend to add seeds or grid points (nothing else can change in an existing campaign)",
            dir.display(),
            old.name
        );
    }
    if let Err(why) = old.check_extension(spec) {
        refuse!("cannot extend campaign {:?}: {why}", old.name);
    }
    spec.check_reports_fit().map_err(|e| refused(format!("cannot extend campaign {:?}: {e}", old.name)))?;
    let (points, tasks) = queue::extend_campaign(&mut conn, spec).await?;
    use sqlx::Connection;
    conn.close().await?;
    folder::write_atomic(&dir.join(folder::SPEC_COPY), spec.to_toml().as_bytes())?;
    Ok(format!(
        "extended campaign {:?} in {}: {tasks} new tasks, {points} new grid points\n{listing}",
        spec.name,
        dir.display()
    ))
}
