//! The real thing: campaigns run by `meander-worker`s in SLURM array jobs, against a
//! `meander serve` coordinator, on the one-node SLURM of `.ci/slurm-up.sh`. Each test
//! compares `meander results --format json` with that of `meander run` on the same spec,
//! byte for byte.
//!
//! Skipped unless `MEANDER_SLURM_TESTS=1` (CI sets it after `.ci/slurm-up.sh`):
//! ```
//! sudo .ci/slurm-up.sh
//! cargo build --release --workspace
//! MEANDER_SLURM_TESTS=1 cargo test --release -p tests --test slurm_e2e -- --nocapture
//! ```
//! The tests take turns (the node has few CPUs), and cancel their jobs when they end.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};
use support::{Guard, Scratch, Stop, bin, meander, meander_ok, results_json, status_json, wait_for};

static TURN: Mutex<()> = Mutex::new(());

/// How often the tests look at the campaign (each look is a `meander status`).
const POLL: Duration = Duration::from_millis(500);

/// How long a background process has to stop cleanly on SIGTERM at the end.
const GRACE: Duration = Duration::from_secs(10);

/// `test`'s turn on the SLURM node, or None (the test is skipped) without
/// `MEANDER_SLURM_TESTS=1`.
fn take_turn(test: &str) -> Option<MutexGuard<'static, ()>> {
    support::slurm_tests_enabled(test).then(|| TURN.lock().unwrap_or_else(|e| e.into_inner()))
}

/// `meander` with the words of `line` (no word has spaces here).
fn meander_words(line: &str) -> String {
    meander_ok(&line.split_whitespace().collect::<Vec<_>>())
}

/// `meander ARGS` in the background, its output in `log`; SIGTERMed when dropped.
fn background(args: &[&str], log: &Path) -> Guard {
    let f = std::fs::File::create(log).expect("log");
    let child = Command::new(bin("meander"))
        .args(args)
        .stdout(f.try_clone().expect("log"))
        .stderr(f)
        .stdin(Stdio::null())
        .spawn()
        .expect("spawn meander");
    Guard::new(child, Stop::Term(GRACE))
}

/// Cancels the campaign's recorded jobs when dropped (a failed test leaves none queued).
struct CancelJobs(PathBuf);

impl Drop for CancelJobs {
    fn drop(&mut self) {
        let ids: Vec<String> = slurm_jobs(&self.0)
            .iter()
            .map(|(id, _)| id.split('_').next().unwrap_or("").to_owned())
            .filter(|s| !s.is_empty())
            .collect();
        if !ids.is_empty() {
            let _ = Command::new("scancel").args(&ids).status();
        }
    }
}

/// `(job_id, state)` of every recorded job element, from `meander status --json`.
fn slurm_jobs(dir: &Path) -> Vec<(String, String)> {
    let v = status_json(dir);
    v["slurm_jobs"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|j| (j["job_id"].as_str().unwrap_or("").to_owned(), j["state"].as_str().unwrap_or("").to_owned()))
                .collect()
        })
        .unwrap_or_default()
}

fn all_done(dir: &Path) -> bool {
    let t = &status_json(dir)["tasks"];
    t["queued"] == 0 && t["running"] == 0 && t["failed"] == 0 && t["done"].as_u64().unwrap_or(0) > 0
}

/// The reference: `meander run` on the same spec, on this machine, started in the
/// background (it runs while the SLURM campaign does: the bits do not depend on it).
fn start_reference(s: &Scratch) -> std::thread::JoinHandle<String> {
    let (spec, dir) = (s.str("spec.toml"), s.join("reference"));
    std::thread::spawn(move || {
        let t = Instant::now();
        let (code, _, err) = meander(&["run", &spec, "--workers", "2", "--dir", dir.to_str().expect("utf-8")]);
        assert_eq!(code, 0, "meander run: {err}");
        eprintln!("meander run (reference): {:.1} s", t.elapsed().as_secs_f64());
        results_json(&dir)
    })
}

/// Init and serve the SLURM campaign; returns the coordinator.
fn serve(s: &Scratch) -> Guard {
    let campaign = s.join("campaign");
    support::init_from(&s.join("spec.toml"), &campaign);
    let args = ["--lease-timeout", "10s", "--heartbeat", "2s"];
    Guard::new(support::serve_logged(&campaign, &args, &s.join("serve.log")), Stop::Term(GRACE))
}

fn assert_same_results(s: &Scratch, reference: &str) {
    let got = results_json(&s.join("campaign"));
    let v: Value = serde_json::from_str(&got).expect("results JSON");
    assert!(v["points"].as_array().is_some_and(|p| !p.is_empty()), "{got}");
    assert!(got == reference, "the SLURM campaign's results differ from meander run's:\n{got}\nvs\n{reference}");
}

/// Every worker log of the campaign, concatenated.
fn worker_logs(s: &Scratch) -> String {
    let mut text = String::new();
    if let Ok(rd) = std::fs::read_dir(s.join("campaign/slurm-logs")) {
        let mut paths: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for p in paths {
            text.push_str(&format!("==> {} <==\n", p.display()));
            text.push_str(&std::fs::read_to_string(&p).unwrap_or_default());
        }
    }
    text
}

fn spec(name: &str, time: f64, seeds: u32) -> String {
    format!(
        "name = \"{name}\"\nrule = \"wall-follow\"\ntime = {time:e}\nbox = \"infinite\"\n\
         [grid]\ndensity = [0.2]\nradius = [inf]\nseeds = {seeds}\n\
         [run]\ntracers_per_task = 1\ncheckpoint_every = \"2s\"\n"
    )
}

/// Simulated time per tracer for a task of about `seconds` of one core's work at
/// n* = 0.2, R = inf (R = inf: the cost is linear in the time, with no free orbits that
/// cost nothing).
fn time_for_seconds(seconds: f64) -> f64 {
    (seconds * time_units_per_second()).round()
}

/// One core's speed at n* = 0.2, R = inf, in time units per second, measured once by
/// a short `meander simulate`. A fixed figure (5e6) made the tasks too short on a
/// faster core: the scancel test's task finished before SLURM's SIGTERM reached it,
/// and a time-limited job could finish its task before its signal.
fn time_units_per_second() -> f64 {
    static RATE: OnceLock<f64> = OnceLock::new();
    *RATE.get_or_init(|| {
        let time = 1e7;
        let out = meander_words(&format!(
            "simulate --rule wall-follow --density 0.2 --radius inf --time {time:e} --tracers 1 --seed 1 --threads 1"
        ));
        let v: Value = serde_json::from_str(&out).expect("simulate JSON");
        let wall = v["wall_seconds"].as_f64().expect("wall_seconds");
        let rate = time / wall.max(1e-3);
        eprintln!("this core: {rate:.3e} time units per second at n* = 0.2, R = inf");
        rate
    })
}

/// A campaign of two tasks of about `seconds` of work each, its reference results,
/// served; its jobs are cancelled and the coordinator stopped when this is dropped.
struct Setup {
    _cancel: CancelJobs,
    _serve: Guard,
    reference: Mutex<Option<std::thread::JoinHandle<String>>>,
    s: Scratch,
}

impl Setup {
    fn new(tag: &str, seconds: f64) -> Setup {
        bin("meander-worker");
        let s = Scratch::with_spec(tag, &spec(&format!("e2e-{tag}"), time_for_seconds(seconds), 2));
        let reference = Mutex::new(Some(start_reference(&s)));
        let serve = serve(&s);
        Setup { _cancel: CancelJobs(s.join("campaign")), _serve: serve, reference, s }
    }

    /// Waits for the reference run and compares the results with it.
    fn assert_same_results(&self) {
        let handle = self.reference.lock().unwrap_or_else(|e| e.into_inner()).take();
        let reference = handle.expect("compared once").join().expect("the reference run");
        assert_same_results(&self.s, &reference);
    }

    /// `meander slurm submit --jobs 2` (5 minutes each); its stdout.
    fn submit_two(&self) -> String {
        meander_words(&format!(
            "slurm submit --dir {} --jobs 2 --time 00:05:00 --cpus-per-task 1 --signal-lead 60",
            self.s.str("campaign")
        ))
    }
}

#[test]
fn a_campaign_through_slurm_array_jobs_equals_meander_run() {
    let Some(_turn) = take_turn("a_campaign_through_slurm_array_jobs_equals_meander_run") else { return };
    let run = Setup::new("basic", 2.0);
    let s = &run.s;
    let out = run.submit_two();
    let ids: Vec<&str> = out.lines().collect();
    assert_eq!(ids.len(), 1, "one array job: {out}");
    wait_for("the campaign to complete", Duration::from_secs(90), POLL, || all_done(&s.join("campaign")));
    let logs = worker_logs(s);
    assert!(logs.contains(" INFO worker["), "the array elements ran the worker:\n{logs}");
    run.assert_same_results();
    let jobs = slurm_jobs(&s.join("campaign"));
    assert!(jobs.iter().all(|(id, _)| id.starts_with(ids[0])), "{jobs:?}");
    assert!(!jobs.is_empty(), "meander status shows the SLURM jobs");
}

#[test]
fn a_job_stopped_by_its_time_limit_checkpoints_and_its_task_resumes_elsewhere() {
    let Some(_turn) = take_turn("a_job_stopped_by_its_time_limit_checkpoints_and_its_task_resumes_elsewhere") else {
        return;
    };
    // Two tasks of ~30 s of work each, in jobs of one minute told to stop 30 s (SLURM:
    // up to a minute) before the end: no job can finish a task, so each task is
    // checkpointed on the signal and resumed by a later job. The autoscaler keeps two
    // worker jobs going until the campaign is done.
    let run = Setup::new("timelimit", 30.0);
    let s = &run.s;
    // The worker's default --walltime-margin (120 s) is longer than these jobs: the
    // signal must do the stopping here, so the margin is shortened.
    let wrapper = s.join("worker-wrapper.sh");
    std::fs::write(
        &wrapper,
        format!("#!/bin/bash\nexec {} --walltime-margin 5s \"$@\"\n", bin("meander-worker").display()),
    )
    .expect("wrapper");
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&wrapper, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    // exec keeps the pid, so the script's signal forwarding reaches the worker.
    let mut autoscale = background(
        &[
            "slurm",
            "autoscale",
            "--dir",
            &s.str("campaign"),
            "--max-jobs",
            "2",
            "--time",
            "00:01:00",
            "--signal-lead",
            "30",
            "--cpus-per-task",
            "1",
            "--interval",
            "2s",
            "--max-submit-rate",
            "20",
            "--worker",
            wrapper.to_str().expect("utf-8"),
        ],
        &s.join("autoscale.log"),
    );
    wait_for("the campaign to complete", Duration::from_secs(200), POLL, || all_done(&s.join("campaign")));
    wait_for("the autoscaler to stop", Duration::from_secs(20), POLL, || autoscale.try_wait().ok().flatten().is_some());
    let logs = worker_logs(s);
    let released = logs.matches("and released").count();
    let resumed = logs.matches("from its checkpoint").count();
    eprintln!("{released} checkpoint-and-release(s), {resumed} resume(s)");
    assert!(released >= 1, "no worker checkpointed on the signal:\n{logs}");
    assert!(resumed >= 1, "no task resumed from a checkpoint in another job:\n{logs}");
    let jobs = slurm_jobs(&s.join("campaign"));
    assert!(jobs.len() > 2, "more than the first two jobs ran: {jobs:?}");
    assert!(!jobs.iter().any(|(_, st)| st == "FAILED"), "{jobs:?}");
    let auto_log = std::fs::read_to_string(s.join("autoscale.log")).unwrap_or_default();
    assert!(auto_log.contains("the campaign is done"), "{auto_log}");
    run.assert_same_results();
}

#[test]
fn scancel_of_a_running_element_loses_nothing() {
    let Some(_turn) = take_turn("scancel_of_a_running_element_loses_nothing") else { return };
    let run = Setup::new("scancel", 12.0);
    let s = &run.s;
    let out = run.submit_two();
    let job = out.trim().to_owned();
    let dir = s.join("campaign");
    wait_for("both tasks to be running", Duration::from_secs(60), POLL, || status_json(&dir)["tasks"]["running"] == 2);
    // Past its first checkpoint (every 2 s), and less than half way, so that the
    // signal lands mid-task however fast the core. (A fixed 4 s wait on a 6 s task
    // let a faster core finish the task before SLURM's SIGTERM reached it.)
    let element = format!("{job}_0");
    let element_log = dir.join(format!("slurm-logs/worker-{element}.out"));
    wait_for("element 0's first checkpoint below half way", Duration::from_secs(60), POLL, || {
        support::shows_progress_below_half(&std::fs::read_to_string(&element_log).unwrap_or_default())
    });
    let ok = Command::new("scancel").arg(&element).status().expect("scancel");
    assert!(ok.success());
    wait_for("the campaign to complete", Duration::from_secs(120), POLL, || all_done(&dir));
    let jobs = slurm_jobs(&dir);
    assert!(jobs.iter().any(|(id, st)| *id == element && st == "CANCELLED"), "{jobs:?}");
    let logs = worker_logs(s);
    assert!(logs.contains("from its checkpoint"), "the cancelled task resumed from its checkpoint:\n{logs}");
    run.assert_same_results();
}
