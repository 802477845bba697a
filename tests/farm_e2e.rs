//! End-to-end runs of the farm with real processes (`meander init/serve/run/results`,
//! `meander-worker`) and real SQLite files in temporary folders: a worker SIGKILLed
//! mid-task, the coordinator SIGKILLed and restarted, the coordinator SIGSTOPped for
//! longer than the lease timeout, a worker SIGTERMed mid-task, `meander run` itself
//! SIGKILLed (and rerun), the coordinator SIGKILLed between acknowledging a
//! completing report and its worker receiving the answer.
//! Each run of the shared SPEC ends with the same `meander results --format json`,
//! byte for byte, as an uninterrupted `meander run` of it.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};
use support::libc::{SIGCONT, SIGINT, SIGKILL, SIGSTOP, SIGTERM};
use support::{
    Guard, Stop, bin, init, integrity, meander_command, results_json, run_ok, scratch, scratch_with_spec, signal,
    signal_group, status_json, task_states, wait_exit, wait_until,
};

// Tasks of a few seconds on one core (1-4 s on the core of 2026-12-15), several slices of the
// worker's 500 ms, so that a signal sent at a progress line below half way always
// lands mid-task. (At 4e6, a core of 2026-12-15, ~1.9x faster than the day before,
// finished a task between its 65 % line and the signal, and the SIGTERM test failed.)
const SPEC: &str = r#"
name = "e2e"
rule = "wall-follow"
time = 1.2e7
box = "infinite"
[grid]
density = [0.1, 0.3]
radius = [2.0]
seeds = 2
[run]
tracers_per_task = 2
checkpoint_every = "300ms"
"#;

/// Bound on any one wait in these tests.
const LIMIT: Duration = Duration::from_secs(150);

/// How often the waits below look at the logs and processes they wait on.
const POLL: Duration = Duration::from_millis(20);

/// [`serve`], on a port other than `old_url`'s: the kernel may hand a restarted
/// coordinator its old port again (rarely), and then a worker that follows the URL file
/// to a new port is not tested. One on the old port is stopped and started again.
fn serve_elsewhere(dir: &Path, log: &str, old_url: &str) -> Guard {
    for _ in 0..10 {
        let mut child = serve(dir, log);
        let url = std::fs::read_to_string(dir.join("coordinator.url")).unwrap();
        if url.trim() != old_url.trim() {
            return child;
        }
        signal(child.id(), SIGTERM);
        wait_exit(&mut child, "a coordinator on the old port", Duration::from_secs(20));
    }
    panic!("ten coordinators in a row got the old port {}", old_url.trim());
}

/// `meander serve` on a free loopback port, with short leases, logging to `dir/log`;
/// returns once it has written its URL file.
fn serve(dir: &Path, log: &str) -> Guard {
    let args = ["--bind", "127.0.0.1:0", "--lease-timeout", "3s", "--heartbeat", "500ms"];
    Guard::new(support::serve_logged(dir, &args, &dir.join(log)), Stop::Kill)
}

fn worker(dir: &Path, name: &str) -> Guard {
    worker_via(dir, name, &dir.join("coordinator.url"))
}

/// A worker that reads its coordinator's URL from `server_file`.
fn worker_via(dir: &Path, name: &str, server_file: &Path) -> Guard {
    let child = Command::new(bin("meander-worker"))
        .arg("--server-file")
        .arg(server_file)
        .arg("--token-file")
        .arg(dir.join("token"))
        .args(["--threads", "1", "--max-idle", "never", "--name", name])
        .args(["--unreachable-timeout", "60s"])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join(format!("{name}.log"))).unwrap())
        .spawn()
        .unwrap();
    Guard::new(child, Stop::Kill)
}

fn log_of(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(format!("{name}.log"))).unwrap_or_default()
}

/// Waits until the worker's log shows an accepted progress report of a task below
/// half way (so the worker is mid-task, with a checkpoint at the coordinator, and at
/// least one more slice of simulation is left when the caller's signal lands, however
/// fast the core). Fails at once if the worker exits first (its tasks all finished
/// in under two reports each, or it failed).
fn wait_mid_task(dir: &Path, name: &str, worker: &mut Guard) {
    let mid_task = wait_until(LIMIT, POLL, || {
        if support::shows_progress_below_half(&log_of(dir, name)) {
            return true;
        }
        if let Some(st) = worker.try_wait().unwrap() {
            panic!(
                "{name} exited ({st}) before it reported progress below 50 % (if its tasks finish in under two reports, lengthen SPEC's time):\n{}",
                log_of(dir, name)
            );
        }
        false
    });
    assert!(
        mid_task,
        "{name} never reported progress below 50 % (if its tasks finish in under two reports, lengthen SPEC's time):\n{}",
        log_of(dir, name)
    );
}

fn results(dir: &Path) -> String {
    let text = results_json(dir);
    assert!(text.contains("\"points\""), "{text}");
    text
}

fn status_done(dir: &Path) -> (u64, u64) {
    let v = status_json(dir);
    let t = &v["tasks"];
    (
        t["done"].as_u64().unwrap(),
        t["queued"].as_u64().unwrap()
            + t["running"].as_u64().unwrap()
            + t["done"].as_u64().unwrap()
            + t["failed"].as_u64().unwrap(),
    )
}

/// `meander run` of `root`'s spec in `dir`, logging to `root/run.log`.
fn start_run(root: &Path, dir: &Path, workers: u32) -> Guard {
    start_run_of(&bin("meander"), root, dir, workers)
}

/// `meander run` of `root/spec.toml` with 2 workers, once each worker of `workers`
/// has reported progress below 50 % (mid-task: a kill then interrupts real work).
fn run_until_mid_task(root: &Path, dir: &Path, workers: &[u32]) -> Vec<Guard> {
    let mut procs = vec![start_run(root, dir, 2)];
    let worker_log = |i: u32| std::fs::read_to_string(dir.join(format!("logs/worker-{i}.log"))).unwrap_or_default();
    let mid_task = wait_until(LIMIT, POLL, || {
        if workers.iter().all(|&i| support::shows_progress_below_half(&worker_log(i))) {
            return true;
        }
        assert!(procs[0].try_wait().unwrap().is_none(), "meander run exited early");
        false
    });
    assert!(mid_task, "workers {workers:?} of meander run never reported progress below 50 %");
    procs
}

/// Waits (at most `limit`) until no process works on the campaign in `dir`.
fn wait_until_none_left(dir: &Path, limit: Duration) {
    let none_left = wait_until(limit, Duration::from_millis(100), || processes_of(dir).is_empty());
    assert!(none_left, "left running: {:?}", processes_of(dir));
}

/// [`start_run`] with the `meander` binary at `bin`.
fn start_run_of(bin: &Path, root: &Path, dir: &Path, workers: u32) -> Guard {
    let child = Command::new(bin)
        .arg("run")
        .arg(root.join("spec.toml"))
        .args(["--workers", &workers.to_string(), "--dir"])
        .arg(dir)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(root.join("run.log")).unwrap())
        .spawn()
        .unwrap();
    Guard::new(child, Stop::Kill)
}

/// The results of an uninterrupted `meander run --workers 1` of the spec.
fn reference() -> &'static str {
    static R: OnceLock<String> = OnceLock::new();
    R.get_or_init(|| {
        let root = scratch_with_spec("reference", SPEC);
        let dir = root.join("campaign");
        let mut run = start_run(&root, &dir, 1);
        let st = wait_exit(&mut run, "meander run", LIMIT);
        let log = std::fs::read_to_string(root.join("run.log")).unwrap();
        assert!(st.success(), "meander run failed:\n{log}");
        assert!(log.contains("meander results --dir"), "{log}");
        let (done, total) = status_done(&dir);
        assert_eq!((done, total), (4, 4));
        // The report reads the finished campaign straight from its database,
        // per-task curves included.
        let out = root.join("report");
        let rep = run_ok(meander_command().arg("report").arg("--dir").arg(&dir).arg("--out").arg(&out));
        assert!(rep.status.success());
        for f in ["index.html", "summary.json", "points.csv", "tasks.csv"] {
            assert!(out.join(f).is_file(), "meander report --dir did not write {f}");
        }
        let tasks = std::fs::read_to_string(out.join("tasks.csv")).unwrap();
        assert_eq!(tasks.lines().count(), 1 + 4, "one line per task:\n{tasks}");
        results(&dir)
    })
}

/// A fresh campaign `name` served by a coordinator logging to `coordinator_log`,
/// with `workers` started, returned once the first of them is mid-task: the
/// coordinator comes first, the workers follow in order.
fn started_mid_task(name: &str, coordinator_log: &str, workers: &[&str]) -> (PathBuf, Vec<Guard>) {
    let dir = init(&scratch(name), SPEC);
    let mut procs = vec![serve(&dir, coordinator_log)];
    for w in workers {
        procs.push(worker(&dir, w));
    }
    wait_mid_task(&dir, workers[0], &mut procs[1]);
    (dir, procs)
}

fn assert_same_points(got: &str, want: &str) {
    let points = |s: &str| -> String {
        let v: serde_json::Value = serde_json::from_str(s).unwrap();
        serde_json::to_string(&v["points"]).unwrap()
    };
    assert_eq!(points(got), points(want), "merged points differ");
    assert_eq!(got, want, "results documents differ");
}

#[test]
fn a_worker_killed_mid_task_loses_nothing() {
    let (dir, mut procs) = started_mid_task("sigkill-worker", "coordinator.log", &["a", "b"]);
    signal(procs[1].id(), SIGKILL);
    let st = wait_exit(&mut procs[1], "worker a", Duration::from_secs(5));
    assert!(!st.success());
    let st = wait_exit(&mut procs[2], "worker b", LIMIT);
    assert!(st.success(), "worker b failed:\n{}", log_of(&dir, "b"));
    assert_eq!(status_done(&dir), (4, 4));
    assert_same_points(&results(&dir), reference());
}

#[test]
fn the_coordinator_killed_and_restarted_loses_nothing() {
    let (dir, mut procs) = started_mid_task("sigkill-coordinator", "coordinator-1.log", &["a", "b"]);
    signal(procs[0].id(), SIGKILL);
    wait_exit(&mut procs[0], "the coordinator", Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(1500));
    // A new coordinator on the same folder, on a new port: the workers follow it
    // through coordinator.url.
    procs.push(serve(&dir, "coordinator-2.log"));
    for (i, name) in [(1, "a"), (2, "b")] {
        let st = wait_exit(&mut procs[i], name, LIMIT);
        assert!(st.success(), "worker {name} failed:\n{}", log_of(&dir, name));
    }
    let joined = log_of(&dir, "a") + &log_of(&dir, "b");
    assert!(joined.contains("retrying"), "the workers never saw the outage:\n{joined}");
    assert_eq!(status_done(&dir), (4, 4));
    assert_same_points(&results(&dir), reference());
    signal(procs[3].id(), SIGTERM);
    wait_exit(&mut procs[3], "the coordinator", Duration::from_secs(15));
    assert_eq!(integrity(&dir), "ok");
}

/// A coordinator stopped (SIGSTOP: as a suspended laptop or a paused VM) for twice
/// its lease timeout while its workers live: on waking it must not take its own
/// absence for theirs, expire their leases and spend their tasks' attempts.
#[test]
fn a_coordinator_stopped_longer_than_the_lease_timeout_costs_no_attempt() {
    let (dir, mut procs) = started_mid_task("sigstop-coordinator", "coordinator.log", &["a"]);
    signal(procs[0].id(), SIGSTOP);
    std::thread::sleep(Duration::from_secs(6)); // the lease timeout is 3 s
    signal(procs[0].id(), SIGCONT);
    let st = wait_exit(&mut procs[1], "worker a", LIMIT);
    assert!(st.success(), "worker a failed:\n{}", log_of(&dir, "a"));
    let coordinator = log_of(&dir, "coordinator");
    assert!(!coordinator.contains("lease expired"), "a live worker's lease expired:\n{coordinator}");
    assert!(coordinator.contains("get a full timeout"), "the absence went unnoticed:\n{coordinator}");
    assert_eq!(support::attempts(&dir), vec![0; 4], "attempts were spent:\n{coordinator}");
    assert_eq!(status_done(&dir), (4, 4));
    assert_same_points(&results(&dir), reference());
}

#[test]
fn a_worker_sigtermed_mid_task_releases_it_and_it_resumes_elsewhere() {
    let (dir, mut procs) = started_mid_task("sigterm-worker", "coordinator.log", &["a"]);
    let t0 = Instant::now();
    signal(procs[1].id(), SIGTERM);
    let st = wait_exit(&mut procs[1], "worker a", Duration::from_secs(5));
    let took = t0.elapsed();
    let log = log_of(&dir, "a");
    assert!(st.success(), "worker a after SIGTERM: {st}\n{log}");
    assert!(took < Duration::from_secs(5), "took {took:?}");
    // The release's own line ("released" alone is in every exit line's counts).
    assert!(log.contains("and released"), "{log}");
    procs.push(worker(&dir, "b"));
    let st = wait_exit(&mut procs[2], "worker b", LIMIT);
    let log_b = log_of(&dir, "b");
    assert!(st.success(), "worker b failed:\n{log_b}");
    assert!(log_b.contains("from its checkpoint"), "{log_b}");
    assert_eq!(status_done(&dir), (4, 4));
    assert_same_points(&results(&dir), reference());
}

/// The pids of the processes whose command line names `dir` (its coordinator and
/// workers), from /proc.
fn processes_of(dir: &Path) -> Vec<u32> {
    let needle = dir.to_string_lossy().into_owned();
    let mut pids = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let cmdline = std::fs::read(entry.path().join("cmdline")).unwrap_or_default();
        let stat = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        // Zombies (state Z) have exited; their parent just has not reaped them.
        let zombie = stat.rsplit(')').next().is_some_and(|rest| rest.trim_start().starts_with('Z'));
        if !zombie && String::from_utf8_lossy(&cmdline).contains(&needle) {
            pids.push(pid);
        }
    }
    pids
}

/// `meander run` SIGKILLed mid-campaign takes its coordinator and workers with it
/// (they get SIGTERM: checkpoint, release, stop), and the same command then resumes
/// the campaign to the same results.
#[test]
fn meander_run_killed_leaves_nothing_running_and_resumes() {
    let root = scratch_with_spec("sigkill-run", SPEC);
    let dir = root.join("campaign");
    let mut procs = run_until_mid_task(&root, &dir, &[0]);
    assert!(processes_of(&dir).len() >= 3, "expected a coordinator and two workers: {:?}", processes_of(&dir));
    signal(procs[0].id(), SIGKILL);
    wait_exit(&mut procs[0], "meander run", Duration::from_secs(5));
    wait_until_none_left(&dir, Duration::from_secs(60));
    procs.push(start_run(&root, &dir, 2));
    let st = wait_exit(&mut procs[1], "the resumed meander run", LIMIT);
    let log = std::fs::read_to_string(root.join("run.log")).unwrap();
    assert!(st.success(), "the resumed meander run failed:\n{log}");
    assert_eq!(status_done(&dir), (4, 4));
    assert_same_points(&results(&dir), reference());
}

/// The worker script `meander slurm submit` generates, run by bash as a SLURM array
/// element runs it (no SLURM needed), against a coordinator SIGKILLed mid-task and
/// restarted on a new port, as a coordinator job resubmitted with `--port 0` is: the
/// worker follows it through coordinator.url, keeps its task, and no attempt is spent.
/// (A script that read the URL once kept calling the old port until its
/// `--unreachable-timeout` and exited 1; its lease then expired at the new coordinator.)
#[test]
fn the_slurm_worker_script_follows_a_coordinator_restarted_on_a_new_port() {
    let dir = init(&scratch("slurm-script-restart"), SPEC);
    let mut procs = vec![serve(&dir, "coordinator-1.log")];
    let old_url = std::fs::read_to_string(dir.join("coordinator.url")).unwrap();
    // The script runs the --worker program with its own arguments; this one adds a
    // shorter unreachable timeout, so that a worker that cannot follow fails in 20 s.
    let wrapper = dir.join("worker-wrapper.sh");
    std::fs::write(
        &wrapper,
        format!(
            "#!/bin/bash\nexec {} --unreachable-timeout 20s --max-idle never --name a \"$@\"\n",
            bin("meander-worker").display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&wrapper, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = run_ok(
        meander_command()
            .args(["slurm", "submit", "--jobs", "1", "--time", "00:10:00", "--cpus-per-task", "1"])
            .args(["--signal-lead", "60", "--dry-run", "--dir"])
            .arg(&dir)
            .arg("--worker")
            .arg(&wrapper),
    );
    let script = String::from_utf8(out.stdout).unwrap();
    std::fs::write(dir.join("worker.sbatch"), &script).unwrap();
    use std::os::unix::process::CommandExt;
    let job = Command::new("bash")
        .arg(dir.join("worker.sbatch"))
        .env("SLURM_CPUS_PER_TASK", "1")
        .env_remove("SLURM_JOB_ID")
        .env_remove("SLURM_ARRAY_JOB_ID")
        .env_remove("SLURM_ARRAY_TASK_ID")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("a.log")).unwrap())
        .process_group(0)
        .spawn()
        .unwrap();
    // The script and the worker it started, SIGKILLed together however the test ends.
    let mut job = Guard::new(job, Stop::KillGroup);
    wait_mid_task(&dir, "a", &mut job);
    signal(procs[0].id(), SIGKILL);
    wait_exit(&mut procs[0], "the coordinator", Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(1500));
    procs.push(serve_elsewhere(&dir, "coordinator-2.log", &old_url));
    let st = wait_exit(&mut job, "the worker script", LIMIT);
    let log = log_of(&dir, "a");
    assert!(st.success(), "the worker script failed ({st}):\n{log}");
    assert!(log.contains("the coordinator answers again"), "the worker never saw the outage:\n{log}");
    let coordinator = log_of(&dir, "coordinator-2");
    assert!(!coordinator.contains("lease expired"), "the worker's lease expired:\n{coordinator}");
    assert_eq!(support::attempts(&dir), vec![0; 4], "attempts were spent:\n{coordinator}");
    assert_eq!(status_done(&dir), (4, 4));
    assert_same_points(&results(&dir), reference());
}

/// `meander run` SIGKILLed mid-task: its workers get SIGTERM and its coordinator
/// SIGUSR2 at the same moment, and the coordinator keeps serving until the workers
/// have reported and released their tasks. (It used to stop at once on SIGTERM: the
/// workers' last report and release were refused, they gave up after 20 s with
/// exit 1, and their leases stayed `running`, to expire in the next run at the cost
/// of an attempt each.)
#[test]
fn meander_run_killed_lets_its_workers_release_before_its_coordinator_stops() {
    let root = scratch_with_spec("sigkill-run-release", SPEC);
    let dir = root.join("campaign");
    let mut procs = run_until_mid_task(&root, &dir, &[0, 1]);
    let logs = dir.join("logs");
    let worker_log = |i: u32| std::fs::read_to_string(logs.join(format!("worker-{i}.log"))).unwrap_or_default();
    signal(procs[0].id(), SIGKILL);
    wait_exit(&mut procs[0], "meander run", Duration::from_secs(5));
    wait_until_none_left(&dir, Duration::from_secs(40));
    let coordinator = std::fs::read_to_string(logs.join("coordinator.log")).unwrap();
    for i in 0..2 {
        let log = worker_log(i);
        assert!(log.contains("and released") && !log.contains("unreachable"), "worker {i}:\n{log}\n{coordinator}");
    }
    assert!(coordinator.contains("SIGUSR2"), "{coordinator}");
    let states = task_states(&dir);
    assert!(states.iter().all(|(s, a)| s != "running" && *a == 0), "leases left or attempts spent: {states:?}");
    // And the next run finishes it.
    procs.push(start_run(&root, &dir, 2));
    let st = wait_exit(&mut procs[1], "the resumed meander run", LIMIT);
    assert!(st.success(), "{}", std::fs::read_to_string(root.join("run.log")).unwrap());
    assert_eq!(task_states(&dir), vec![("done".to_string(), 0); 4]);
    assert_same_points(&results(&dir), reference());
}

/// Without a terminal (stderr to a file), `meander run` still says when a worker
/// dies (its progress bar is hidden there, and a hidden bar's lines went nowhere).
#[test]
fn meander_run_without_a_terminal_says_when_a_worker_dies() {
    let root = scratch_with_spec("run-no-tty", SPEC);
    let dir = root.join("campaign");
    let mut run = start_run(&root, &dir, 2);
    let mut local0 = None;
    wait_until(LIMIT, Duration::from_millis(50), || {
        local0 = processes_of(&dir).into_iter().find(|pid| {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            String::from_utf8_lossy(&cmdline).split('\0').any(|a| a == "local-0")
        });
        local0.is_some()
    });
    signal(local0.expect("worker local-0 never started"), SIGKILL);
    let mut log = String::new();
    let said = wait_until(Duration::from_secs(10), Duration::from_millis(100), || {
        log = std::fs::read_to_string(root.join("run.log")).unwrap();
        log.contains("worker 0 exited")
    });
    assert!(said, "meander run never said worker 0 died:\n{log}");
    assert!(log.contains("logs/worker-0.log"), "{log}");
    signal(run.id(), SIGINT);
    let st = wait_exit(&mut run, "meander run", Duration::from_secs(60));
    assert!(st.success(), "{}", std::fs::read_to_string(root.join("run.log")).unwrap());
}

/// Ctrl-C during `meander run`'s init (the terminal signals the whole foreground
/// process group) lets init finish, so no half-made campaign or scratch folder is
/// left, and stops before the coordinator starts. A lease timeout `meander serve`
/// would refuse is refused before anything is created.
#[test]
fn meander_run_interrupted_during_init_leaves_a_whole_campaign_or_nothing() {
    use std::os::unix::process::CommandExt;
    let root = scratch_with_spec("run-init-int", SPEC);
    let dir = root.join("campaign");
    let out = meander_command()
        .arg("run")
        .arg(root.join("spec.toml"))
        .args(["--lease-timeout", "0s", "--dir"])
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--lease-timeout: at least 1s"), "{err}");
    assert!(!dir.exists(), "a refused run created the campaign");
    assert!(!err.contains("error: error"), "{err}");
    // A campaign whose init takes a few seconds.
    let big = SPEC
        .replace("density = [0.1, 0.3]", "density = { from = 0.01, to = 0.4, steps = 1000 }")
        .replace("radius = [2.0]", "radius = [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, \"inf\"]")
        .replace("seeds = 2", "seeds = 100");
    std::fs::write(root.join("big.toml"), big).unwrap();
    let mut run = meander_command()
        .arg("run")
        .arg(root.join("big.toml"))
        .args(["--workers", "1", "--dir"])
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(root.join("run.log")).unwrap())
        .process_group(0)
        .spawn()
        .unwrap();
    let pgid = run.id();
    // Wait until init is at work (its scratch folder exists), then Ctrl-C the group.
    let scratch_of_init = || {
        std::fs::read_dir(&root)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(".campaign.init-"))
            .collect::<Vec<_>>()
    };
    let at_work = wait_until(Duration::from_secs(30), Duration::from_millis(5), || {
        if !scratch_of_init().is_empty() {
            return true;
        }
        assert!(run.try_wait().unwrap().is_none(), "meander run exited before init was at work");
        false
    });
    assert!(at_work, "init never started");
    signal_group(pgid, SIGINT);
    let st = wait_exit(&mut run, "meander run", Duration::from_secs(60));
    let log = std::fs::read_to_string(root.join("run.log")).unwrap();
    assert!(st.success(), "{st}: {log}");
    assert!(log.contains("stopped before the coordinator started"), "{log}");
    assert!(scratch_of_init().is_empty(), "init's scratch folder was left: {:?}", scratch_of_init());
    assert!(!dir.join("logs/coordinator.log").exists(), "a coordinator was started:\n{log}");
    let (_, total) = status_done(&dir);
    assert_eq!(total, 1000 * 10 * 100);
}

/// A loopback proxy between a worker and its coordinator: it forwards each call on a
/// connection of its own (`Connection: close` both ways) to `upstream`, and once
/// holds back the 200 answer of the report that completes a task: it hands the test
/// a sender through `lost`, waits until the test signals on it (having SIGKILLed the
/// coordinator meanwhile), then closes the worker's connection unanswered, as a
/// coordinator killed between its commit and its answer leaves it.
struct LossyProxy {
    addr: String,
    upstream: std::sync::Arc<std::sync::Mutex<String>>,
    /// Completing reports seen (the first and its replays).
    completing: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

impl LossyProxy {
    fn start(upstream: String) -> (LossyProxy, std::sync::mpsc::Receiver<std::sync::mpsc::Sender<()>>) {
        use std::sync::atomic::{AtomicBool, AtomicUsize};
        use std::sync::{Arc, Mutex, mpsc};
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let upstream = Arc::new(Mutex::new(upstream));
        let completing = Arc::new(AtomicUsize::new(0));
        let lost_once = Arc::new(AtomicBool::new(false));
        let (lost_tx, lost_rx) = mpsc::channel();
        let proxy = LossyProxy { addr, upstream: upstream.clone(), completing: completing.clone() };
        std::thread::spawn(move || {
            for client in listener.incoming().flatten() {
                let (upstream, completing, lost_once, lost_tx) =
                    (upstream.clone(), completing.clone(), lost_once.clone(), lost_tx.clone());
                std::thread::spawn(move || {
                    let _ = forward(client, &upstream, &completing, &lost_once, &lost_tx);
                });
            }
        });
        (proxy, lost_rx)
    }

    fn completing_reports(&self) -> usize {
        self.completing.load(std::sync::atomic::Ordering::SeqCst)
    }
}

/// One call through [`LossyProxy`]. An error (the coordinator down, the worker gone)
/// drops the worker's connection: to the worker, a network error.
fn forward(
    client: std::net::TcpStream,
    upstream: &std::sync::Mutex<String>,
    completing: &std::sync::atomic::AtomicUsize,
    lost_once: &std::sync::atomic::AtomicBool,
    lost: &std::sync::mpsc::Sender<std::sync::mpsc::Sender<()>>,
) -> std::io::Result<()> {
    use std::io::{BufRead, BufReader, Read, Write};
    use std::sync::atomic::Ordering;
    client.set_read_timeout(Some(Duration::from_secs(30)))?;
    let mut reader = BufReader::new(client.try_clone()?);
    let mut head = Vec::new();
    let mut length = 0usize;
    let mut request_line = String::new();
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line)? == 0 {
            return Ok(());
        }
        if line == "\r\n" {
            break;
        }
        let lower = line.to_ascii_lowercase();
        if request_line.is_empty() {
            request_line = line.clone();
        } else if let Some(v) = lower.strip_prefix("content-length:") {
            length = v.trim().parse().expect("a content length");
        } else if lower.starts_with("transfer-encoding:") {
            panic!("the proxy reads bodies by content length only: {line}");
        } else if lower.starts_with("connection:") {
            continue;
        }
        head.extend_from_slice(line.as_bytes());
    }
    let mut body = vec![0; length];
    reader.read_exact(&mut body)?;
    let target = upstream.lock().unwrap().clone();
    let mut up = std::net::TcpStream::connect(&target)?;
    up.set_read_timeout(Some(Duration::from_secs(30)))?;
    up.write_all(&head)?;
    up.write_all(b"Connection: close\r\n\r\n")?;
    up.write_all(&body)?;
    let mut answer = Vec::new();
    up.read_to_end(&mut answer)?;
    let completes = request_line.starts_with("POST /v1/report ")
        && serde_json::from_slice::<serde_json::Value>(&body).is_ok_and(|v| v["done"] == true);
    if completes {
        completing.fetch_add(1, Ordering::SeqCst);
        if answer.starts_with(b"HTTP/1.1 200") && !lost_once.swap(true, Ordering::SeqCst) {
            let (go_tx, go_rx) = std::sync::mpsc::channel();
            lost.send(go_tx).unwrap();
            let _ = go_rx.recv();
            return Ok(());
        }
    }
    let mut client = client;
    client.write_all(&answer)
}

/// A worker's report that completes its task is committed and acknowledged by the
/// coordinator, whose answer is then lost: the coordinator is SIGKILLed before the
/// worker has it. The worker sends the report again until a coordinator, restarted
/// on a new port, answers: as accepted, counted once. (The restarted coordinator no
/// longer knew the lease, answered 409, and the worker logged its finished task as
/// refused as stale and dropped.)
#[test]
fn a_completing_report_whose_answer_a_coordinator_sigkill_lost_is_counted_once_as_done() {
    let spec = SPEC
        .replace("density = [0.1, 0.3]", "density = [0.1]")
        .replace("seeds = 2", "seeds = 1")
        .replace("time = 1.2e7", "time = 1e6");
    let dir = init(&scratch("lost-completion"), &spec);
    let mut procs = vec![serve(&dir, "coordinator-1.log")];
    let url = |dir: &Path| std::fs::read_to_string(dir.join("coordinator.url")).unwrap().trim().to_string();
    let first = url(&dir);
    let (proxy, lost) = LossyProxy::start(first.trim_start_matches("http://").to_string());
    std::fs::write(dir.join("proxy.url"), format!("http://{}\n", proxy.addr)).unwrap();
    procs.push(worker_via(&dir, "a", &dir.join("proxy.url")));

    let go = lost.recv_timeout(LIMIT).unwrap_or_else(|_| panic!("no completing report came:\n{}", log_of(&dir, "a")));
    signal(procs[0].id(), SIGKILL);
    wait_exit(&mut procs[0], "the coordinator", Duration::from_secs(5));
    go.send(()).unwrap();
    // The worker retries while no coordinator listens, then reaches a new one.
    std::thread::sleep(Duration::from_millis(1500));
    // (On whichever port: the worker reaches it through the proxy.)
    procs.push(serve(&dir, "coordinator-2.log"));
    let second = url(&dir);
    *proxy.upstream.lock().unwrap() = second.trim_start_matches("http://").to_string();

    let st = wait_exit(&mut procs[1], "worker a", LIMIT);
    let log = log_of(&dir, "a");
    assert!(st.success(), "worker a failed ({st}):\n{log}");
    assert!(log.contains("the coordinator answers again"), "the worker never saw the outage:\n{log}");
    assert!(proxy.completing_reports() >= 2, "the completing report was not sent again:\n{log}");
    // The worker's words for a 409, not the number: "409" can be in a pid or a port.
    assert!(!log.contains("refused as stale") && !log.contains("no longer ours"), "the replay was refused:\n{log}");
    assert!(log.contains("1 task(s) done, 0 released, 0 dropped, 0 failed"), "{log}");
    assert_eq!(status_done(&dir), (1, 1));
    assert_eq!(support::attempts(&dir), vec![0]);
    let results: serde_json::Value = serde_json::from_str(&results(&dir)).unwrap();
    assert_eq!(results["points"][0]["tasks_done"], 1, "{results}");
}

/// A stand-in for `meander-worker` that speaks the coordinator's API without
/// simulating anything, so that a test decides when tasks end. `local-0` leases one
/// task and holds it (heartbeats) until nothing else is queued or running and
/// `HOLD` seconds have passed since it started, writes what it saw to `D/held.json`,
/// then fails it; `local-1` waits for that lease, then leases and fails every other
/// task. Both exit 0 once nothing is queued or running, as a real worker does.
const STAND_IN_WORKER: &str = r#"#!/usr/bin/env python3
import json, os, sys, time, urllib.request

# Past meander run's progress line at 10 s (printed once the other three tasks have
# failed), with room on a loaded machine.
HOLD = 13
args = dict(zip(sys.argv[1::2], sys.argv[2::2]))
name, url_file = args["--name"], args["--server-file"]
token = open(args["--token-file"]).read().strip()
camp = os.path.dirname(url_file)
started = time.time()

def call(path, body=None):
    base = open(url_file).read().strip()
    req = urllib.request.Request(base + path, method="GET" if body is None else "POST",
        data=None if body is None else json.dumps(body).encode(),
        headers={"Authorization": "Bearer " + token, "Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        data = r.read()
        return r.status, json.loads(data) if data else None

def counts():
    return call("/v1/task-counts")[1]

def wait_until(ok):
    while not ok(counts()):
        time.sleep(0.1)

def fail(lease):
    call("/v1/fail", {"lease_id": lease["lease_id"], "task_id": lease["task"]["task_id"], "reason": "stand-in"})

if name == "local-0":
    status, lease = call("/v1/lease", {"worker": name, "threads": 1})
    assert status == 200, status
    seen = None
    while seen is None or time.time() - started < HOLD:
        call("/v1/heartbeat", {"lease_id": lease["lease_id"]})
        c = counts()
        if c["queued"] == 0 and c["running"] == 1:
            seen = seen or c
        time.sleep(0.2)
    with open(os.path.join(camp, "held.json.part"), "w") as f:
        json.dump({"seen": seen, "last": counts(), "ended_at": time.time()}, f)
    os.rename(os.path.join(camp, "held.json.part"), os.path.join(camp, "held.json"))
    fail(lease)
else:
    wait_until(lambda c: c["running"] >= 1)
    while True:
        status, lease = call("/v1/lease", {"worker": name, "threads": 1})
        if status == 204:
            break
        fail(lease)
wait_until(lambda c: c["queued"] == 0 and c["running"] == 0)
"#;

/// A copy of `meander` in `root/bin` whose `meander-worker` beside it (the program
/// `meander run` starts) is [`STAND_IN_WORKER`].
fn meander_with_stand_in_workers(root: &Path) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let bin = root.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let copy = bin.join("meander");
    if std::fs::hard_link(support::bin("meander"), &copy).is_err() {
        std::fs::copy(support::bin("meander"), &copy).unwrap();
    }
    let worker = bin.join("meander-worker");
    std::fs::write(&worker, STAND_IN_WORKER).unwrap();
    std::fs::set_permissions(&worker, std::fs::Permissions::from_mode(0o755)).unwrap();
    copy
}

fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64()
}

/// `meander run` decides from its polling of `GET /v1/task-counts` when the campaign
/// is over: not while a task still runs with nothing queued (held here for over
/// 10 s, long enough for the line it prints every 10 s without a terminal), and
/// within a few polls (500 ms apart) once the last task has failed for good (its
/// full status is read only every 10 s without a terminal); then it says what it
/// promises (README, "Laptop runs") and exits 1, tasks having failed. With the counts' route misspelt
/// in run_cmd.rs this fails (the workers exit once the campaign is over, and run
/// says every worker exited before it was done); with `finished` ignoring running
/// tasks, run exits while the task is held.
#[test]
fn meander_run_waits_for_a_running_task_and_ends_soon_after_the_last_one_fails() {
    let root = scratch_with_spec("run-polling", &SPEC.replace("[run]", "[run]\nmax_attempts = 1"));
    let dir = root.join("campaign");
    let bin = meander_with_stand_in_workers(&root);
    let mut run = start_run_of(&bin, &root, &dir, 2);
    let run_log = || std::fs::read_to_string(root.join("run.log")).unwrap_or_default();
    let logs = || {
        let worker = |i| std::fs::read_to_string(dir.join(format!("logs/worker-{i}.log"))).unwrap_or_default();
        format!("{}\nworker 0:\n{}\nworker 1:\n{}", run_log(), worker(0), worker(1))
    };
    let held = dir.join("held.json");
    let ended = wait_until(LIMIT, POLL, || {
        if held.exists() {
            return true;
        }
        if let Some(st) = run.try_wait().unwrap() {
            panic!("meander run exited ({st}) while a task was still running:\n{}", logs());
        }
        false
    });
    assert!(ended, "the held task never ended:\n{}", logs());
    let held: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&held).unwrap()).unwrap();
    let one_running = serde_json::json!({"queued": 0, "running": 1, "done": 0, "failed": 3});
    assert_eq!(held["seen"], one_running, "the case under test did not happen:\n{}", logs());
    assert_eq!(held["last"], one_running);
    let st = wait_exit(&mut run, "meander run", LIMIT);
    let after = unix_now() - held["ended_at"].as_f64().unwrap();
    let log = run_log();
    assert_eq!(st.code(), Some(1), "tasks failed for good, so meander run fails ({st}):\n{}", logs());
    // About 0.3 s on this machine; a run that read the counts only at its status
    // look (every 10 s without a terminal) would take ~6 s here.
    eprintln!("meander run exited {after:.2} s after the last task ended");
    assert!(after < 3.0, "meander run exited {after:.1} s after the last task ended:\n{log}");
    assert!(
        log.lines().any(|l| l.starts_with("3/4 tasks  ") && l.contains("running 1") && l.contains("failed 3")),
        "no progress line while the task was held:\n{log}"
    );
    let d = dir.display();
    for line in [
        "campaign e2e complete: 0 task(s) done, 4 failed, in ".to_string(),
        format!("results are in {d} (campaign.db); print them with:"),
        format!("  meander results --dir {d} --format csv"),
        format!("error: 4 task(s) failed: see meander status --dir {d}; meander retry --dir {d} queues them again"),
    ] {
        assert!(log.lines().any(|l| l.starts_with(&line)), "no line {line:?}:\n{log}");
    }
    assert_eq!(task_states(&dir), vec![("failed".to_string(), 1); 4]);
    assert!(processes_of(&dir).is_empty(), "left running: {:?}", processes_of(&dir));
}

/// `meander run` with real workers: it exits 0 once every task is done, and prints
/// where the results are and the command that prints them, which works.
#[test]
fn meander_run_ends_when_every_task_is_done_and_says_how_to_get_the_results() {
    let root = scratch_with_spec("run-done", &SPEC.replace("time = 1.2e7", "time = 1e6"));
    let dir = root.join("campaign");
    let mut run = start_run(&root, &dir, 2);
    let st = wait_exit(&mut run, "meander run", LIMIT);
    let log = std::fs::read_to_string(root.join("run.log")).unwrap();
    assert!(st.success(), "meander run failed ({st}):\n{log}");
    assert_eq!(status_done(&dir), (4, 4));
    let d = dir.display();
    let command = format!("  meander results --dir {d} --format csv");
    for line in [
        "campaign e2e complete: 4 task(s) done, 0 failed, in ".to_string(),
        format!("results are in {d} (campaign.db); print them with:"),
        command.clone(),
    ] {
        assert!(log.lines().any(|l| l.starts_with(&line)), "no line {line:?}:\n{log}");
    }
    assert!(!log.contains("failed: see"), "{log}");
    // The command it printed, as printed (the folder has no spaces).
    let args: Vec<&str> = command.split_whitespace().skip(1).collect();
    let out = run_ok(meander_command().args(&args));
    let csv = String::from_utf8(out.stdout).unwrap();
    assert!(csv.starts_with("density,radius,kind,t,count,msd,msd_err,alpha2"), "{csv}");
    // Two points, each with EA and TA rows.
    for point in ["0.1,2,", "0.3,2,"] {
        assert!(csv.lines().any(|l| l.starts_with(point)), "no rows of {point}:\n{csv}");
    }
    assert!(processes_of(&dir).is_empty(), "left running: {:?}", processes_of(&dir));
}
