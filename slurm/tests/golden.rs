//! Golden-file tests: the rendered sbatch scripts must equal `tests/golden/*.sbatch`
//! byte for byte. After an intended change, regenerate with
//! `UPDATE_GOLDEN=1 cargo test -p slurm --test golden` and review the diff.

use slurm::{
    CoordinatorJobSpec, JobResources, TimeLimit, WorkerJobSpec, render_coordinator_script, render_worker_script,
};
use std::path::Path;

/// Checks `actual` against `tests/golden/<name>` of this crate.
fn check_golden(name: &str, actual: &str) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden").join(name);
    support::check_golden(&path, actual, "UPDATE_GOLDEN=1 cargo test -p slurm --test golden");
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
