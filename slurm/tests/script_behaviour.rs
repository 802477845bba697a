//! Runs the rendered worker and coordinator scripts with bash (no SLURM) against fake
//! programs, in a folder whose name has spaces and quotes: the arguments arrive intact,
//! USR1/TERM reach the program, and the script exits with the program's status.

use slurm::{CoordinatorJobSpec, TimeLimit, WorkerJobSpec, render_coordinator_script, render_worker_script};
use std::fs;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Child, Command};
use std::time::Duration;
use support::libc::{SIGTERM, SIGUSR1};
use support::{Scratch, write};

const FAKE: &str = r#"#!/bin/bash
here=$(dirname "$0")
printf '%s\n' "$@" > "$here/args"
printf '%s\n' "${MEANDER_SLURM_SIGNAL_LEAD:-}" "${MEANDER_SLURM_JOB_END:-}" > "$here/env"
trap 'echo usr1 > "$here/signal"; exit 3' USR1
trap 'echo term > "$here/signal"; exit 4' TERM
touch "$here/started"
if [ "${FAKE_MODE:-}" = exit5 ]; then exit 5; fi
for _ in $(seq 1 300); do sleep 0.1; done
exit 0
"#;

/// A fresh folder with spaces and a quote in its name, holding an executable `prog`.
fn setup(name: &str) -> Scratch {
    let dir = Scratch::new(&format!("slurm 'it''s' {name}"));
    if let Err(e) = fs::create_dir_all(dir.join("bin")) {
        panic!("mkdir {}: {e}", dir.display());
    }
    let prog = dir.join("prog");
    write(&prog, FAKE);
    write(&dir.join("coordinator.url"), "http://10.0.0.7:4567\n");
    write(&dir.join("token"), "secret\n");
    // A fake squeue for the end-time hint.
    write(&dir.join("bin/squeue"), "#!/bin/sh\necho 2026-12-13T23:59:59\n");
    for p in [prog, dir.join("bin/squeue")] {
        if let Err(e) = fs::set_permissions(&p, fs::Permissions::from_mode(0o755)) {
            panic!("chmod {}: {e}", p.display());
        }
    }
    dir
}

fn worker_script(dir: &Path) -> String {
    let limit = TimeLimit::parse("01:00:00").unwrap_or_else(|e| panic!("{e}"));
    let mut spec = WorkerJobSpec::for_campaign(dir, dir.join("prog"), limit, 4);
    spec.resources.signal_lead_seconds = 120;
    render_worker_script(&spec, (0, 3)).unwrap_or_else(|e| panic!("{e}"))
}

fn spawn(dir: &Path, script: &str, mode: &str, slurm_job: bool) -> Child {
    let path = dir.join("job.sbatch");
    if let Err(e) = fs::write(&path, script) {
        panic!("write script: {e}");
    }
    let mut cmd = Command::new("bash");
    cmd.arg(&path)
        .env("FAKE_MODE", mode)
        .env("SLURM_CPUS_PER_TASK", "3")
        .env("TZ", "UTC")
        .env_remove("SLURM_ARRAY_JOB_ID")
        .env_remove("SLURM_ARRAY_TASK_ID");
    // What the script itself says, for the tests that read it.
    match fs::File::create(dir.join("script.err")) {
        Ok(f) => {
            cmd.stderr(f);
        }
        Err(e) => panic!("create script.err: {e}"),
    }
    if slurm_job {
        let path_var = format!("{}:{}", dir.join("bin").display(), std::env::var("PATH").unwrap_or_default());
        cmd.env("SLURM_JOB_ID", "77").env("PATH", path_var);
    } else {
        cmd.env_remove("SLURM_JOB_ID");
    }
    cmd.spawn().unwrap_or_else(|e| panic!("bash: {e}"))
}

/// Waits until the fake program has started.
fn wait_started(dir: &Path) {
    let started = dir.join("started");
    support::wait_for(&started.display().to_string(), Duration::from_secs(10), Duration::from_millis(20), || {
        started.exists()
    });
}

/// The script's exit status, once it has exited (within 20 s).
fn finish(mut child: Child) -> i32 {
    support::wait_exit(&mut child, "the script", Duration::from_secs(20)).code().unwrap_or(-1)
}

/// Waits until bash has a handler for SIGUSR1 and SIGTERM (their bits in
/// /proc/PID/status's SigCgt mask): the script has set its trap.
fn wait_for_trap(child: &Child) {
    let bits = (1u64 << (SIGUSR1 - 1)) | (1u64 << (SIGTERM - 1));
    let status = format!("/proc/{}/status", child.id());
    let trapped = || {
        let caught = fs::read_to_string(&status)
            .ok()
            .and_then(|t| t.lines().find_map(|l| l.strip_prefix("SigCgt:").map(|m| m.trim().to_owned())))
            .and_then(|m| u64::from_str_radix(&m, 16).ok())
            .unwrap_or(0);
        caught & bits == bits
    };
    support::wait_for("the script to trap USR1 and TERM", Duration::from_secs(10), Duration::from_millis(5), trapped);
}

fn read(path: &Path) -> String {
    fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
}

#[test]
fn worker_gets_its_arguments_and_its_exit_status_is_kept() {
    let dir = setup("args");
    let code = finish(spawn(&dir, &worker_script(&dir), "exit5", true));
    assert_eq!(code, 5);
    let token = dir.join("token");
    // The URL file, not the URL it holds now: the worker re-reads it when the
    // coordinator it names stops answering, so it follows one restarted on a new port.
    let url_file = dir.join("coordinator.url");
    let expected = format!("--server-file\n{}\n--token-file\n{}\n--threads\n3\n", url_file.display(), token.display());
    assert_eq!(read(&dir.join("args")), expected);
    // MEANDER_SLURM_SIGNAL_LEAD, then MEANDER_SLURM_JOB_END from the (fake) squeue.
    assert_eq!(read(&dir.join("env")), "120\n1797206399\n");
}

#[test]
fn usr1_to_the_batch_shell_reaches_the_worker() {
    let dir = setup("usr1");
    let child = spawn(&dir, &worker_script(&dir), "wait", false);
    wait_started(&dir);
    support::signal(child.id(), SIGUSR1);
    assert_eq!(finish(child), 3);
    assert_eq!(read(&dir.join("signal")), "usr1\n");
    // Outside a job there is no end-time hint.
    assert_eq!(read(&dir.join("env")), "120\n\n");
}

#[test]
fn term_to_the_batch_shell_reaches_the_worker_as_usr1() {
    let dir = setup("term");
    let child = spawn(&dir, &worker_script(&dir), "wait", false);
    wait_started(&dir);
    support::signal(child.id(), SIGTERM);
    assert_eq!(finish(child), 3);
    assert_eq!(read(&dir.join("signal")), "usr1\n");
}

#[test]
fn coordinator_gets_term_and_its_arguments() {
    let dir = setup("coord");
    let limit = TimeLimit::parse("02:00:00").unwrap_or_else(|e| panic!("{e}"));
    let spec = CoordinatorJobSpec::for_campaign(&dir, dir.join("prog"), limit);
    let script = render_coordinator_script(&spec).unwrap_or_else(|e| panic!("{e}"));
    let child = spawn(&dir, &script, "wait", false);
    wait_started(&dir);
    support::signal(child.id(), SIGUSR1);
    assert_eq!(finish(child), 4);
    assert_eq!(read(&dir.join("signal")), "term\n");
    let expected = format!("serve\n--dir\n{}\n--bind\n0.0.0.0:0\n", dir.display());
    assert_eq!(read(&dir.join("args")), expected);
}

/// SLURM may send the pre-timeout signal as the job starts (and scancel may come while
/// the script waits for the coordinator's URL): the script has its trap from the start,
/// so bash does not die of it (the job would end FAILED), and it ends with status 0
/// without starting the worker. (With the trap set only before the worker started, no
/// trap was there while the script waited.)
#[test]
fn a_signal_before_the_worker_starts_ends_the_script_cleanly_without_it() {
    for (sig, name) in [(SIGUSR1, "USR1"), (SIGTERM, "TERM")] {
        let dir = setup(&format!("early-{name}"));
        // No URL yet: the script waits for one.
        if let Err(e) = fs::write(dir.join("coordinator.url"), "") {
            panic!("write: {e}");
        }
        let child = spawn(&dir, &worker_script(&dir), "wait", true);
        wait_for_trap(&child);
        support::signal(child.id(), sig);
        assert_eq!(finish(child), 0, "{name}: {}", read(&dir.join("script.err")));
        assert!(!dir.join("started").exists(), "{name}: the worker was started");
        let said = read(&dir.join("script.err"));
        assert!(
            said.contains("told to stop (USR1 or TERM) before the worker started; not starting it"),
            "{name}: {said}"
        );
    }
}
