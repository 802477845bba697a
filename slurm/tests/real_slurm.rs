//! Against a real SLURM (`.ci/slurm-up.sh`): submits rendered worker scripts running a
//! fake worker through [`SlurmCli`], polls squeue/scontrol until done and checks that
//! every state parses.
//!
//! Ignored by default; run with
//! `MEANDER_SLURM_TESTS=1 cargo test -p slurm --test real_slurm -- --ignored --test-threads=1`.
//! Without `MEANDER_SLURM_TESTS=1` the tests return at once even when asked to run.

use slurm::{
    CommandError, JobState, SlurmCli, SlurmCommands, TimeLimit, WorkerJobSpec, render_worker_script, split_array,
};
use std::fs;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use support::{Scratch, slurm_tests_enabled};

/// A fake meander-worker: records its arguments and environment per array element,
/// and on USR1 or TERM records the signal and exits 0 (as a worker that checkpointed
/// and released its task would). `FAKE_SECONDS` is how long it works otherwise.
const FAKE: &str = r#"#!/bin/bash
here=${0%/*}
me="${SLURM_ARRAY_JOB_ID:-x}_${SLURM_ARRAY_TASK_ID:-x}"
trap 'echo usr1 >> "$here/out/$me.signal"; exit 0' USR1
trap 'echo term >> "$here/out/$me.signal"; exit 0' TERM
{ printf '%s\n' "$@"; echo "end=${MEANDER_SLURM_JOB_END:-}"; echo "start=$(date +%s)"; } > "$here/out/$me.args"
for _ in $(seq 1 $(( ${FAKE_SECONDS:-1} * 10 ))); do sleep 0.1; done
exit 0
"#;

fn now() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs() as i64).unwrap_or(0)
}

fn setup(name: &str, seconds: u32) -> Scratch {
    let dir = Scratch::new(&format!("slurm it {name}"));
    for sub in ["out", "slurm-logs"] {
        fs::create_dir_all(dir.join(sub)).unwrap_or_else(|e| panic!("mkdir: {e}"));
    }
    let fake = FAKE.replace("${FAKE_SECONDS:-1}", &seconds.to_string());
    fs::write(dir.join("worker"), fake).unwrap_or_else(|e| panic!("write: {e}"));
    fs::set_permissions(dir.join("worker"), fs::Permissions::from_mode(0o755)).unwrap_or_else(|e| panic!("chmod: {e}"));
    fs::write(dir.join("coordinator.url"), "http://127.0.0.1:9\n").unwrap_or_else(|e| panic!("write: {e}"));
    fs::write(dir.join("token"), "t\n").unwrap_or_else(|e| panic!("write: {e}"));
    dir
}

fn spec(dir: &Path, time: &str, lead: u32, n: u64) -> WorkerJobSpec {
    let limit = TimeLimit::parse(time).unwrap_or_else(|e| panic!("{e}"));
    let mut s = WorkerJobSpec::for_campaign(dir, dir.join("worker"), limit, n);
    s.resources.job_name = "meander-it".into();
    s.resources.signal_lead_seconds = lead;
    s
}

/// Polls squeue until every record of `job` is finished; returns the states seen.
fn wait_done(cli: &SlurmCli, job: u64, timeout: Duration) -> Vec<JobState> {
    let start = Instant::now();
    let mut seen = Vec::new();
    loop {
        let entries = cli.squeue(&[job]).unwrap_or_else(|e| panic!("squeue: {e}"));
        for e in &entries {
            assert!(!matches!(e.state, JobState::Unknown(_)), "unparsed state {:?}", e);
            assert_eq!(e.job.job_id, job);
            if !seen.contains(&e.state) {
                seen.push(e.state.clone());
            }
        }
        if !entries.is_empty() && entries.iter().all(|e| e.state.is_finished()) {
            return seen;
        }
        if start.elapsed() > timeout {
            panic!("job {job} not done after {timeout:?}; last: {entries:?}");
        }
        std::thread::sleep(Duration::from_millis(300));
    }
}

#[test]
#[ignore = "needs a real SLURM: MEANDER_SLURM_TESTS=1 ... -- --ignored"]
fn array_of_worker_scripts_runs_to_completion() {
    if !slurm_tests_enabled("array_of_worker_scripts_runs_to_completion") {
        return;
    }
    let cli = SlurmCli::new();
    let config = cli.scontrol_show_config().unwrap_or_else(|e| panic!("scontrol show config: {e}"));
    let max = config.max_array_size().unwrap_or_else(|e| panic!("{e}"));
    assert!(max >= 4, "MaxArraySize {max}");
    let chunks = split_array(3, max).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(chunks, vec![(0, 2)]);

    let dir = setup("array", 1);
    let mut s = spec(&dir, "00:05:00", 60, 3);
    s.throttle = Some(2);
    let script = render_worker_script(&s, chunks[0]).unwrap_or_else(|e| panic!("{e}"));
    let job = cli.submit(&script).unwrap_or_else(|e| panic!("sbatch: {e}"));
    assert_eq!(job.cluster, None);
    let seen = wait_done(&cli, job.job_id, Duration::from_secs(120));
    eprintln!("states seen: {seen:?}");

    let infos = cli.scontrol_show_job(job.job_id).unwrap_or_else(|e| panic!("scontrol show job: {e}"));
    assert_eq!(infos.len(), 3, "{infos:?}");
    for info in &infos {
        assert_eq!(info.state, JobState::Completed, "{info:?}");
        assert_eq!(info.array_job_id, Some(job.job_id));
        assert_eq!(info.time_limit_seconds, Some(300));
        assert!(info.end_time.is_some());
    }
    let mut tasks: Vec<String> = infos.iter().filter_map(|i| i.array_task_id.clone()).collect();
    tasks.sort();
    assert_eq!(tasks, ["0", "1", "2"]);
    for t in 0..3 {
        let args = fs::read_to_string(dir.join(format!("out/{}_{t}.args", job.job_id)))
            .unwrap_or_else(|e| panic!("element {t} left no args: {e}"));
        let lines: Vec<&str> = args.lines().collect();
        assert_eq!(
            lines[..6],
            [
                "--server-file",
                &*dir.join("coordinator.url").to_string_lossy(),
                "--token-file",
                &*dir.join("token").to_string_lossy(),
                "--threads",
                "1"
            ]
        );
        // The job end hint is the time limit after the start (give or take a minute).
        let end: i64 = lines[6].trim_start_matches("end=").parse().unwrap_or(0);
        let start: i64 = lines[7].trim_start_matches("start=").parse().unwrap_or(0);
        assert!((end - start - 300).abs() <= 60, "end {end} start {start}");
        assert!(dir.join(format!("slurm-logs/worker-{}_{t}.out", job.job_id)).exists());
    }
    match cli.sacct(&[job.job_id]) {
        Err(CommandError::AccountingDisabled { .. }) => eprintln!("sacct: accounting disabled"),
        Ok(entries) => assert!(entries.iter().all(|e| e.state.is_finished())),
        Err(e) => panic!("sacct: {e}"),
    }
}

#[test]
#[ignore = "needs a real SLURM: MEANDER_SLURM_TESTS=1 ... -- --ignored"]
fn scancel_of_a_running_element_signals_the_worker() {
    if !slurm_tests_enabled("scancel_of_a_running_element_signals_the_worker") {
        return;
    }
    let cli = SlurmCli::new();
    let dir = setup("scancel", 60);
    let script = render_worker_script(&spec(&dir, "00:05:00", 60, 1), (0, 0)).unwrap_or_else(|e| panic!("{e}"));
    let job = cli.submit(&script).unwrap_or_else(|e| panic!("sbatch: {e}"));
    let args = dir.join(format!("out/{}_0.args", job.job_id));
    support::wait_for(&args.display().to_string(), Duration::from_secs(60), Duration::from_millis(200), || {
        args.exists()
    });
    let running = cli.squeue(&[job.job_id]).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(running.first().map(|e| &e.state), Some(&JobState::Running));
    cli.scancel(&[slurm::JobRef::task(job.job_id, 0)]).unwrap_or_else(|e| panic!("scancel: {e}"));
    let seen = wait_done(&cli, job.job_id, Duration::from_secs(60));
    let infos = cli.scontrol_show_job(job.job_id).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(infos.first().map(|i| &i.state), Some(&JobState::Cancelled), "{seen:?}");
    let signals = fs::read_to_string(dir.join(format!("out/{}_0.signal", job.job_id)))
        .unwrap_or_else(|e| panic!("the worker saw no signal: {e}"));
    eprintln!("scancel: the worker saw {signals:?}");
}

#[test]
#[ignore = "needs a real SLURM: MEANDER_SLURM_TESTS=1 ... -- --ignored"]
fn the_pre_timeout_signal_reaches_the_worker_before_the_limit() {
    if !slurm_tests_enabled("the_pre_timeout_signal_reaches_the_worker_before_the_limit") {
        return;
    }
    let cli = SlurmCli::new();
    let dir = setup("timeout", 120);
    // A one-minute limit and a 30 s lead: USR1 comes 30-90 s early, so at once or
    // within about 30 s; the fake worker then exits 0 before the limit.
    let script = render_worker_script(&spec(&dir, "00:01:00", 30, 1), (0, 0)).unwrap_or_else(|e| panic!("{e}"));
    let submitted = now();
    let job = cli.submit(&script).unwrap_or_else(|e| panic!("sbatch: {e}"));
    let seen = wait_done(&cli, job.job_id, Duration::from_secs(150));
    let took = now() - submitted;
    let infos = cli.scontrol_show_job(job.job_id).unwrap_or_else(|e| panic!("{e}"));
    let signals = fs::read_to_string(dir.join(format!("out/{}_0.signal", job.job_id)));
    let said = fs::read_to_string(dir.join(format!("slurm-logs/worker-{}_0.out", job.job_id))).unwrap_or_default();
    match signals {
        Ok(signals) => {
            eprintln!("timeout: worker saw {signals:?} after about {took} s; states {seen:?}");
            assert_eq!(signals, "usr1\n");
        }
        // SLURM checks time limits every half minute or so, and may send the signal
        // as the job starts: then the script ends without starting the worker.
        Err(e) => assert!(
            said.contains("told to stop (USR1 or TERM) before the worker started"),
            "the worker saw no signal ({seen:?}, {infos:?}): {e}; the job said:\n{said}"
        ),
    }
    assert_eq!(infos.first().map(|i| &i.state), Some(&JobState::Completed), "{said}");
    assert!(took < 60, "took {took} s");
}

#[test]
#[ignore = "needs a real SLURM: MEANDER_SLURM_TESTS=1 ... -- --ignored"]
fn an_index_at_max_array_size_is_refused_with_slurms_message() {
    if !slurm_tests_enabled("an_index_at_max_array_size_is_refused_with_slurms_message") {
        return;
    }
    let cli = SlurmCli::new();
    let max = cli.scontrol_show_config().map(|c| c.max_array_size().unwrap_or(0)).unwrap_or_else(|e| panic!("{e}"));
    let dir = setup("maxarray", 1);
    let mut s = spec(&dir, "00:05:00", 60, max + 1);
    s.resources.extra_sbatch_lines = vec!["--hold".into()];
    let script = render_worker_script(&s, (0, max)).unwrap_or_else(|e| panic!("{e}"));
    match cli.submit(&script) {
        Err(CommandError::Failed { stderr, .. }) => {
            assert!(stderr.contains("Invalid job array specification"), "{stderr}")
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
}
