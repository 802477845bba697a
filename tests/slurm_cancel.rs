//! `meander slurm cancel` against the real one-node SLURM of `.ci/slurm-up.sh`: the
//! campaign's recorded jobs that are pending or running are scancelled, workers and
//! coordinator by `--kind`, and the command says which.
//!
//! Skipped unless `MEANDER_SLURM_TESTS=1` (CI sets it after `.ci/slurm-up.sh`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn enabled(test: &str) -> bool {
    if std::env::var("MEANDER_SLURM_TESTS").as_deref() == Ok("1") {
        return true;
    }
    eprintln!("skipping {test}: set MEANDER_SLURM_TESTS=1 with a SLURM running (.ci/slurm-up.sh)");
    false
}

fn meander(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(support::bin("meander")).args(args).output().expect("run meander");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// The states squeue shows for `job` (one per element; none once SLURM forgets it).
fn states(job: &str) -> Vec<String> {
    let out = Command::new("squeue").args(["-h", "--states=all", "-o", "%T", "-j", job]).output().expect("squeue");
    String::from_utf8_lossy(&out.stdout).lines().map(|l| l.trim().to_owned()).filter(|l| !l.is_empty()).collect()
}

fn active(job: &str) -> bool {
    states(job).iter().any(|s| matches!(s.as_str(), "PENDING" | "RUNNING" | "CONFIGURING" | "COMPLETING"))
}

/// A coordinator for the campaign (so that worker jobs may be submitted), stopped
/// when dropped.
struct Serving(Child);

impl Drop for Serving {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The ids a `slurm submit` or `slurm coordinator` printed, one per line.
fn ids(out: &str) -> Vec<String> {
    out.lines().map(|l| l.trim().to_owned()).filter(|l| l.parse::<u64>().is_ok()).collect()
}

fn scratch() -> PathBuf {
    let root = std::env::temp_dir().join(format!("meander-slurm-cancel-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    root
}

#[test]
fn slurm_cancel_scancels_the_campaigns_pending_jobs_by_kind_and_says_which() {
    if !enabled("slurm_cancel_scancels_the_campaigns_pending_jobs_by_kind_and_says_which") {
        return;
    }
    let root = scratch();
    let spec = root.join("spec.toml");
    std::fs::write(
        &spec,
        "name = \"cancel\"\nrule = \"wall-follow\"\ntime = 10\n[grid]\ndensity = [0.1]\nradius = [1.0]\nseeds = 2\n",
    )
    .unwrap();
    let dir = root.join("campaign");
    let d = dir.to_str().unwrap();
    let (code, _, err) = meander(&["init", spec.to_str().unwrap(), "--dir", d]);
    assert_eq!(code, 0, "{err}");
    let serving = Serving(
        Command::new(support::bin("meander"))
            .args(["serve", "--dir", d, "--bind", "127.0.0.1:0"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let start = Instant::now();
    while !Path::new(&dir.join("coordinator.url")).exists() {
        assert!(start.elapsed() < Duration::from_secs(30), "the coordinator did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    // Held in the queue for an hour: pending until cancelled.
    let hold = ["--", "--begin=now+3600"];
    let submit = ["slurm", "submit", "--dir", d, "-w", "2", "--walltime", "10m", "--cpus-per-task", "1"];
    let (code, out, err) = meander(&[&submit[..], &hold[..]].concat());
    assert_eq!(code, 0, "{err}");
    let workers = ids(&out);
    assert_eq!(workers.len(), 1, "{out}");
    let coordinator = ["slurm", "coordinator", "--dir", d, "--walltime", "10m"];
    let (code, out, err) = meander(&[&coordinator[..], &hold[..]].concat());
    assert_eq!(code, 0, "{err}");
    let coordinator_job = ids(&out);
    assert_eq!(coordinator_job.len(), 1, "{out}");
    assert!(
        active(&workers[0]) && active(&coordinator_job[0]),
        "{:?} {:?}",
        states(&workers[0]),
        states(&coordinator_job[0])
    );

    let (code, out, err) = meander(&["slurm", "cancel", "--dir", d, "--kind", "workers"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.starts_with(&format!("cancelled worker job {} (", workers[0])) && out.lines().count() == 1, "{out}");
    let start = Instant::now();
    while active(&workers[0]) {
        assert!(start.elapsed() < Duration::from_secs(30), "still active: {:?}", states(&workers[0]));
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(active(&coordinator_job[0]), "the coordinator's job was cancelled with --kind workers");
    // Nothing of that kind is left: said, and nothing else is touched.
    let (code, out, _) = meander(&["slurm", "cancel", "--dir", d, "--kind", "workers"]);
    assert_eq!(code, 0);
    assert!(out.starts_with("no worker job of "), "{out}");
    let (code, out, err) = meander(&["slurm", "cancel", "--dir", d]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        out.trim(),
        format!("cancelled coordinator job {} ({} PENDING)", coordinator_job[0], coordinator_job[0])
    );
    let start = Instant::now();
    while active(&coordinator_job[0]) {
        assert!(start.elapsed() < Duration::from_secs(30), "still active: {:?}", states(&coordinator_job[0]));
        std::thread::sleep(Duration::from_millis(200));
    }
    drop(serving);
    let _ = std::fs::remove_dir_all(&root);
}
