//! Golden-file tests: the rendered sbatch scripts must equal `tests/golden/*.sbatch`
//! byte for byte. After an intended change, regenerate with
//! `UPDATE_GOLDEN=1 cargo test -p slurm --test golden` and review the diff.

use slurm::{
    CoordinatorJobSpec, JobResources, TimeLimit, WorkerJobSpec, render_coordinator_script, render_worker_script,
};
use std::path::{Path, PathBuf};

fn golden_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden").join(name)
}

/// A line-by-line report of how `actual` differs from `expected`.
fn diff(expected: &str, actual: &str) -> String {
    let (e, a): (Vec<&str>, Vec<&str>) = (expected.lines().collect(), actual.lines().collect());
    let mut out = String::new();
    for i in 0..e.len().max(a.len()) {
        match (e.get(i), a.get(i)) {
            (Some(x), Some(y)) if x == y => {}
            (x, y) => {
                out.push_str(&format!("line {}:\n", i + 1));
                if let Some(x) = x {
                    out.push_str(&format!("  - {x}\n"));
                }
                if let Some(y) = y {
                    out.push_str(&format!("  + {y}\n"));
                }
            }
        }
    }
    if out.is_empty() {
        out.push_str("(the lines are equal: the difference is in line endings or a final newline)\n");
    }
    out
}

fn check_golden(name: &str, actual: &str) {
    let path = golden_path(name);
    if std::env::var("UPDATE_GOLDEN").as_deref() == Ok("1") {
        if let Err(e) = std::fs::write(&path, actual) {
            panic!("cannot write {}: {e}", path.display());
        }
        eprintln!("updated {}", path.display());
        return;
    }
    let expected = match std::fs::read_to_string(&path) {
        Ok(s) => s,
        Err(e) => panic!("cannot read {}: {e} (create it with UPDATE_GOLDEN=1)", path.display()),
    };
    if expected != actual {
        panic!(
            "{} differs from the rendered script (- golden, + rendered):\n{}\n\
             If the change is intended: UPDATE_GOLDEN=1 cargo test -p slurm --test golden",
            path.display(),
            diff(&expected, actual)
        );
    }
}

fn limit(s: &str) -> TimeLimit {
    match TimeLimit::parse(s) {
        Ok(t) => t,
        Err(e) => panic!("{e}"),
    }
}

pub fn fixed_worker_spec() -> WorkerJobSpec {
    WorkerJobSpec {
        resources: JobResources {
            job_name: "meander-fig3".into(),
            time_limit: limit("1-12:00:00"),
            partition: Some("compute".into()),
            account: Some("proj-42".into()),
            cpus_per_task: 8,
            mem: Some("4G".into()),
            extra_sbatch_lines: vec!["--qos=long".into(), "#SBATCH --constraint=avx2".into()],
            signal_lead_seconds: 300,
        },
        array_size: 2500,
        throttle: Some(50),
        worker_command: "/opt/meander/bin/meander-worker".into(),
        server_url_file: "/scratch/me/fig 3's run/coordinator.url".into(),
        token_file: "/scratch/me/fig 3's run/token".into(),
        log_dir: "/scratch/me/fig 3's run/slurm-logs".into(),
        threads: None,
    }
}

#[test]
fn worker_script_matches_golden_file() {
    match render_worker_script(&fixed_worker_spec(), (0, 1000)) {
        Ok(script) => check_golden("worker.sbatch", &script),
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn coordinator_script_matches_golden_file() {
    let mut spec = CoordinatorJobSpec::for_campaign(
        Path::new("/scratch/me/fig3"),
        "/opt/meander/bin/meander".into(),
        limit("7-00:00:00"),
    );
    spec.resources.partition = Some("long".into());
    spec.resources.mem = Some("2G".into());
    spec.port = 8765;
    match render_coordinator_script(&spec) {
        Ok(script) => check_golden("coordinator.sbatch", &script),
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn diff_reports_changed_lines() {
    let d = diff("a\nb\nc\n", "a\nB\nc\nd\n");
    assert_eq!(d, "line 2:\n  - b\n  + B\nline 4:\n  + d\n");
}
