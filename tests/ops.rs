//! Operating meander, with the real binaries: one grammar of durations for every flag
//! (and one refusal), log lines with an RFC 3339 timestamp and a level, `meander stop`
//! draining a coordinator with running workers at no loss, `meander wait`'s exit
//! statuses, `MEANDER_DIR` for every `--dir`, the deprecated spellings (still read,
//! and warned of), and `meander run` killed with the portable parent-death pipe.
//! The SLURM side (`meander slurm cancel`) is in `tests/slurm_cancel.rs`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Tasks of a few seconds on one core, several of the worker's 500 ms slices, so
/// that a stop sent at a progress line below half way lands mid-task.
const SPEC: &str = r#"
name = "ops"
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

/// One task that fails at its first failure.
const ONE_TASK: &str = r#"
name = "one"
rule = "wall-follow"
time = 10
[grid]
density = [0.1]
radius = [1.0]
seeds = 1
[run]
tracers_per_task = 1
max_attempts = 1
"#;

/// Bound on any one wait in these tests.
const LIMIT: Duration = Duration::from_secs(150);

fn meander() -> PathBuf {
    support::bin("meander")
}

fn worker_bin() -> PathBuf {
    support::bin("meander-worker")
}

/// A fresh folder for one test, with `spec` in it as spec.toml.
fn scratch(name: &str, spec: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("meander-ops-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("spec.toml"), spec).unwrap();
    d
}

/// Child processes killed when the test ends, however it ends.
#[derive(Default)]
struct Procs(Vec<Child>);

impl Drop for Procs {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// `meander ARGS` with `env` set: (exit status, stdout, stderr).
fn meander_env(args: &[&str], env: &[(&str, &str)]) -> (i32, String, String) {
    let out = Command::new(meander()).args(args).envs(env.iter().copied()).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn meander_ok(args: &[&str]) -> String {
    let (code, out, err) = meander_env(args, &[]);
    assert_eq!(code, 0, "meander {}: {err}", args.join(" "));
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn init(root: &Path) -> PathBuf {
    let dir = root.join("campaign");
    meander_ok(&["init", s(&root.join("spec.toml")), "--dir", s(&dir)]);
    dir
}

/// `meander serve` on a free loopback port, logging to `dir/log`; returns once it
/// has written its URL.
fn serve(dir: &Path, log: &str, extra: &[&str]) -> Child {
    let url = dir.join("coordinator.url");
    let _ = std::fs::remove_file(&url);
    let mut child = Command::new(meander())
        .args(["serve", "--dir", s(dir), "--bind", "127.0.0.1:0", "--lease-timeout", "3s", "--heartbeat", "500ms"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join(log)).unwrap())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(30) {
        if std::fs::read_to_string(&url).is_ok_and(|u| !u.trim().is_empty()) {
            return child;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
    panic!("the coordinator did not write {}", url.display());
}

fn worker(dir: &Path, name: &str, extra: &[&str]) -> Child {
    Command::new(worker_bin())
        .arg("--server-file")
        .arg(dir.join("coordinator.url"))
        .arg("--token-file")
        .arg(dir.join("token"))
        .args(["--threads", "1", "--max-idle", "never", "--name", name, "--unreachable-timeout", "60s"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join(format!("{name}.log"))).unwrap())
        .spawn()
        .unwrap()
}

fn log_of(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_default()
}

/// Until `log` shows an accepted progress report below half way of a task.
fn wait_mid_task(dir: &Path, log: &str, child: &mut Child) {
    let start = Instant::now();
    while !support::shows_progress_below_half(&log_of(dir, log)) {
        assert!(start.elapsed() < LIMIT, "{log} never reported progress below 50 %:\n{}", log_of(dir, log));
        if let Some(st) = child.try_wait().unwrap() {
            panic!("{log}'s process exited ({st}) before it was mid-task:\n{}", log_of(dir, log));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_exit(c: &mut Child, what: &str, limit: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    while start.elapsed() < limit {
        if let Some(st) = c.try_wait().unwrap() {
            return st;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("{what} did not exit within {} s", limit.as_secs());
}

fn results(dir: &Path) -> String {
    meander_ok(&["results", "--format", "json", "--dir", s(dir)])
}

/// `meander run` of `root/spec.toml` into `dir`, logging to `root/run.log`.
fn start_run(root: &Path, dir: &Path, workers: u32, env: &[(&str, &str)]) -> Child {
    Command::new(meander())
        .args(["run", s(&root.join("spec.toml")), "--workers", &workers.to_string(), "--dir", s(dir)])
        .envs(env.iter().copied())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(root.join("run.log")).unwrap())
        .spawn()
        .unwrap()
}

/// The results of an uninterrupted `meander run --workers 1` of [`SPEC`].
fn reference() -> &'static str {
    static R: OnceLock<String> = OnceLock::new();
    R.get_or_init(|| {
        let root = scratch("reference", SPEC);
        let dir = root.join("campaign");
        let mut run = start_run(&root, &dir, 1, &[]);
        let st = wait_exit(&mut run, "meander run", LIMIT);
        assert!(st.success(), "meander run failed:\n{}", std::fs::read_to_string(root.join("run.log")).unwrap());
        results(&dir)
    })
}

fn assert_same_results(got: &str, want: &str) {
    let v = |s: &str| -> serde_json::Value { serde_json::from_str(s).unwrap() };
    assert_eq!(v(got)["points"], v(want)["points"], "merged points differ");
    assert_eq!(got, want, "results documents differ");
}

/// Whether `text` is an RFC 3339 UTC timestamp: `YYYY-MM-DDTHH:MM:SS[.fraction]Z`,
/// each field in range.
fn is_rfc3339_utc(text: &str) -> bool {
    let b = text.as_bytes();
    let digits = |r: std::ops::Range<usize>| b.get(r.clone()).is_some_and(|d| d.iter().all(u8::is_ascii_digit));
    let num = |r: std::ops::Range<usize>| text[r].parse::<u32>().unwrap_or(99);
    if b.len() < 20 || !(digits(0..4) && digits(5..7) && digits(8..10) && digits(11..13) && digits(14..16)) {
        return false;
    }
    let shape = b[4] == b'-' && b[7] == b'-' && b[10] == b'T' && b[13] == b':' && b[16] == b':' && digits(17..19);
    let fraction = &text[19..text.len() - 1];
    shape
        && text.ends_with('Z')
        && (fraction.is_empty()
            || fraction.strip_prefix('.').is_some_and(|f| !f.is_empty() && f.bytes().all(|c| c.is_ascii_digit())))
        && (1..=12).contains(&num(5..7))
        && (1..=31).contains(&num(8..10))
        && num(11..13) < 24
        && num(14..16) < 60
        && num(17..19) < 61
}

/// The timestamp, level and rest of a text log line, if it is one.
fn log_line(line: &str) -> Option<(&str, &str, &str)> {
    let (time, rest) = line.split_once(' ')?;
    let (level, rest) = rest.trim_start().split_once(' ')?;
    let levels = ["ERROR", "WARN", "INFO", "DEBUG", "TRACE"];
    (is_rfc3339_utc(time) && levels.contains(&level)).then_some((time, level, rest))
}

#[test]
fn the_timestamp_check_takes_rfc3339_utc_only() {
    assert!(is_rfc3339_utc("2026-12-22T01:49:27.123456Z") && is_rfc3339_utc("2026-12-22T01:49:27Z"));
    for bad in [
        "2026-12-22 01:49:27Z",
        "2026-13-22T01:49:27Z",
        "2026-12-22T01:49:27+01:00",
        "01:49:27",
        "2026-12-22T01:49:27.Z",
    ] {
        assert!(!is_rfc3339_utc(bad), "{bad}");
    }
}

// ---------------------------------------------------------------------------------
// One grammar of durations.

/// Every flag that takes a duration, as a command line that fails after parsing
/// (no campaign, no token) whatever the value: `{}` stands for the value.
fn duration_flags() -> Vec<(&'static str, PathBuf, Vec<String>)> {
    let nowhere = "/nonexistent/meander-ops";
    let m = |line: &str| line.split(' ').map(String::from).collect::<Vec<_>>();
    let slurm = format!("--dir {nowhere} --walltime 1h --cpus-per-task 1");
    let worker = "--server http://127.0.0.1:9 --token-file /nonexistent/token";
    vec![
        ("--lease-timeout", meander(), m(&format!("serve --dir {nowhere} --lease-timeout {{}}"))),
        ("--heartbeat", meander(), m(&format!("serve --dir {nowhere} --lease-timeout 1d --heartbeat {{}}"))),
        ("--lease-timeout", meander(), m("run /nonexistent/spec.toml --lease-timeout {}")),
        ("--timeout", meander(), m(&format!("stop --dir {nowhere} --timeout {{}}"))),
        ("--timeout", meander(), m(&format!("wait --dir {nowhere} --timeout {{}}"))),
        ("--interval", meander(), m(&format!("wait --dir {nowhere} --interval {{}}"))),
        ("--signal-lead", meander(), m(&format!("slurm submit {slurm} -w 1 --signal-lead {{}}"))),
        ("--signal-lead", meander(), m(&format!("slurm coordinator --dir {nowhere} --walltime 1h --signal-lead {{}}"))),
        ("--interval", meander(), m(&format!("slurm autoscale {slurm} -w 1 --interval {{}}"))),
        ("--max-backoff", meander(), m(&format!("slurm autoscale {slurm} -w 1 --max-backoff {{}}"))),
        ("--max-idle", worker_bin(), m(&format!("{worker} --max-idle {{}}"))),
        ("--unreachable-timeout", worker_bin(), m(&format!("{worker} --unreachable-timeout {{}}"))),
        ("--walltime-margin", worker_bin(), m(&format!("{worker} --walltime-margin {{}}"))),
    ]
}

fn run_with(bin: &Path, words: &[String], value: &str) -> (i32, String) {
    let args: Vec<String> = words.iter().map(|w| w.replace("{}", value)).collect();
    let out = Command::new(bin).args(&args).output().unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn every_duration_flag_takes_every_spelling_and_refuses_in_the_same_words() {
    let accepted = "use seconds (90) or a number with a unit: 500ms, 90s, 5m, 2h, 1d";
    for (flag, bin, words) in duration_flags() {
        for good in ["90", "90s", "500ms", "5m", "2h", "1d", "1.5h"] {
            let (_, err) = run_with(&bin, &words, good);
            assert!(!err.contains("invalid value"), "{flag} {good} refused: {err}");
        }
        for bad in ["5x", "-1s", "1h30m"] {
            let (code, err) = run_with(&bin, &words, bad);
            assert_eq!(code, 2, "{flag} {bad}: {err}");
            assert_eq!(err.lines().count(), 1, "{flag} {bad}: not one line: {err}");
            let head = format!("error: invalid value '{bad}' for '{flag} <");
            assert!(err.starts_with(&head), "{flag} {bad}: {err}");
            let said = format!("\"{bad}\" is not a duration: {accepted}");
            assert!(err.contains(&said), "{flag} {bad}: {err}");
            assert!(err.contains("--help)"), "{flag} {bad}: says where to look: {err}");
        }
    }
}

/// The `#SBATCH` lines of a dry-run submission with `flags`.
fn sbatch_lines(dir: &Path, flags: &str) -> (Vec<String>, String) {
    let mut args =
        vec!["slurm", "submit", "--dir", s(dir), "--cpus-per-task", "1", "--worker", "/bin/true", "--dry-run"];
    args.extend(flags.split(' '));
    let (code, out, err) = meander_env(&args, &[]);
    assert_eq!(code, 0, "{flags}: {err}");
    (
        out.lines()
            .filter(|l| l.starts_with("#SBATCH --time=") || l.starts_with("#SBATCH --signal="))
            .map(String::from)
            .collect(),
        err,
    )
}

#[test]
fn the_walltime_and_the_signal_lead_read_every_spelling_alike_and_time_keeps_its_minutes() {
    let root = scratch("walltime", ONE_TASK);
    let dir = init(&root);
    for (walltime, sbatch) in [
        ("5400", "01:30:00"),
        ("90m", "01:30:00"),
        ("1.5h", "01:30:00"),
        ("01:30:00", "01:30:00"),
        ("0-01:30", "01:30:00"),
        ("1d", "1-00:00:00"),
    ] {
        for (lead, at) in [("300", "300"), ("300s", "300"), ("5m", "300"), ("0.5s", "1")] {
            let (lines, _) = sbatch_lines(&dir, &format!("-w 1 --walltime {walltime} --signal-lead {lead}"));
            assert_eq!(
                lines,
                [format!("#SBATCH --time={sbatch}"), format!("#SBATCH --signal=B:USR1@{at}")],
                "--walltime {walltime} --signal-lead {lead}"
            );
        }
    }
    // The deprecated --time reads a bare number as sbatch does: minutes. Said so.
    let (lines, err) = sbatch_lines(&dir, "-w 1 --time 90");
    assert_eq!(lines[0], "#SBATCH --time=01:30:00");
    assert!(
        err.contains("WARN slurm submit: --time for a walltime is deprecated") && err.contains("--walltime"),
        "{err}"
    );
    let (lines, _) = sbatch_lines(&dir, "-w 1 --walltime 90 --signal-lead 30");
    assert_eq!(lines[0], "#SBATCH --time=00:01:30", "a bare --walltime is seconds");
    let (code, _, err) = meander_env(
        &["slurm", "submit", "--dir", s(&dir), "--cpus-per-task", "1", "-w", "1", "--walltime", "soon", "--dry-run"],
        &[],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.starts_with("error: invalid value 'soon' for '--walltime <WALLTIME>'")
            && err.contains("or SLURM's D-HH:MM:SS or HH:MM:SS"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

// ---------------------------------------------------------------------------------
// Flags: the old spellings, MEANDER_DIR, log flags.

#[test]
fn the_old_spellings_still_work_and_say_they_are_deprecated() {
    let root = scratch("old-flags", ONE_TASK);
    let dir = init(&root);
    let (code, out, err) = meander_env(&["status", "--dir", s(&dir), "--json"], &[]);
    assert_eq!(code, 0, "{err}");
    let doc: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(doc["schema"], "meander.status/1");
    assert!(err.contains("WARN status: --json is deprecated and goes in the next release: use --format json"), "{err}");
    let (lines, err) = sbatch_lines(&dir, "--jobs 3 --time 00:10:00");
    assert_eq!(lines[0], "#SBATCH --time=00:10:00");
    assert!(err.contains("--jobs is deprecated and goes in the next release: use --workers"), "{err}");
    let args = [
        "slurm",
        "submit",
        "--dir",
        s(&dir),
        "--cpus-per-task",
        "1",
        "--worker",
        "/bin/true",
        "--dry-run",
        "--jobs",
        "3",
        "--walltime",
        "10m",
    ];
    let (_, out, _) = meander_env(&args, &[]);
    assert!(out.contains("#SBATCH --array=0-2\n"), "{out}");
    // autoscale's --max-jobs, warned of before the (failing) run.
    let (_, _, err) = meander_env(
        &[
            "slurm",
            "autoscale",
            "--dir",
            "/nonexistent/x",
            "--max-jobs",
            "2",
            "--walltime",
            "1h",
            "--cpus-per-task",
            "1",
        ],
        &[],
    );
    assert!(err.contains("--max-jobs is deprecated and goes in the next release: use --workers"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn meander_dir_stands_for_dir_in_every_command_that_takes_it() {
    // Each command, with MEANDER_DIR naming a folder that is not a campaign and no
    // --dir: it names that folder in its refusal, so it read the variable.
    let nowhere = "/nonexistent/meander-dir-env";
    let env = [("MEANDER_DIR", nowhere)];
    let slurm = ["--walltime", "1h", "--cpus-per-task", "1", "-w", "1"];
    let lines: Vec<Vec<&str>> = vec![
        vec!["status"],
        vec!["results"],
        vec!["retry"],
        vec!["serve"],
        vec!["stop"],
        vec!["wait"],
        vec!["report", "--out", "/nonexistent/report"],
        [&["slurm", "submit"][..], &slurm[..]].concat(),
        [&["slurm", "autoscale"][..], &slurm[..]].concat(),
        vec!["slurm", "coordinator", "--walltime", "1h"],
        vec!["slurm", "cancel"],
    ];
    for line in lines {
        let (code, _, err) = meander_env(&line, &env);
        assert_ne!(code, 0, "meander {}: {err}", line.join(" "));
        assert!(err.contains(nowhere), "meander {} did not take MEANDER_DIR: {err}", line.join(" "));
    }
    // init and run make the campaign where it says, and the others then read it.
    let root = scratch("meander-dir", ONE_TASK);
    let dir = root.join("campaign");
    let env = [("MEANDER_DIR", s(&dir))];
    let (code, _, err) = meander_env(&["init", s(&root.join("spec.toml"))], &env);
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = meander_env(&["status", "--format", "csv"], &env);
    assert_eq!((code, out.lines().count()), (0, 2), "{out}{err}");
    let (code, _, err) = meander_env(&["run", s(&root.join("spec.toml")), "-w", "1"], &env);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains(&format!("in {}", dir.display())), "{err}");
    let (code, out, err) = meander_env(&["wait"], &env);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("is done: 1 task(s) done"), "{out}");
    let (code, out, err) = meander_env(&["results", "--format", "csv"], &env);
    assert!(code == 0 && out.starts_with("density,radius,kind,t,"), "{out}{err}");
    let (code, out, _) = meander_env(&["slurm", "cancel"], &env);
    assert_eq!(code, 0);
    assert!(out.starts_with("no SLURM job of "), "{out}");
    // --dir wins over the variable.
    let (code, _, err) = meander_env(&["status", "--dir", "/nonexistent/other"], &env);
    assert!(code != 0 && err.contains("/nonexistent/other"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_bad_log_flag_is_refused_naming_it_and_what_is_accepted() {
    let (code, _, err) = meander_env(&["--log-level", "loud", "status", "--dir", "x"], &[]);
    assert_eq!(code, 2, "{err}");
    assert!(err.starts_with("error: invalid value 'loud' for '--log-level <LEVEL>': \"loud\" is not a level or filter: use error, warn, info, debug, trace"), "{err}");
    let (code, _, err) = meander_env(&["status", "--dir", "x", "--log-format", "xml"], &[]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("invalid value 'xml' for '--log-format <LOG_FORMAT>'") && err.contains("text, json"), "{err}");
    let out = Command::new(worker_bin())
        .args(["--server", "http://x:1", "--token-file", "t", "--log-level", "loud"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.starts_with("error: invalid value 'loud' for '--log-level <LEVEL>'") && err.lines().count() == 1,
        "{err}"
    );
}

// ---------------------------------------------------------------------------------
// Logs, job control.

/// `meander stop` of a coordinator with two workers mid-task: it drains (logged, in
/// lines with an RFC 3339 timestamp and a level, as the workers' are), exits, and
/// `stop` returns 0 once it is gone; a coordinator started again finishes the
/// campaign with the workers, to the results of an uninterrupted run, bit for bit.
#[test]
fn meander_stop_drains_a_coordinator_with_running_workers_and_nothing_is_lost() {
    let root = scratch("stop-drain", SPEC);
    let dir = init(&root);
    let mut procs = Procs::default();
    procs.0.push(serve(&dir, "coordinator-1.log", &[]));
    procs.0.push(worker(&dir, "w0", &[]));
    procs.0.push(worker(&dir, "w1", &["--log-format", "json"]));
    wait_mid_task(&dir, "w0.log", &mut procs.0[1]);
    let started = Instant::now();
    let (code, out, err) = meander_env(&["stop", "--dir", s(&dir)], &[]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("has stopped"), "{out}");
    let st = wait_exit(&mut procs.0[0], "the stopped coordinator", Duration::from_secs(5));
    assert!(st.success(), "the coordinator exited {st}");
    assert!(started.elapsed() < Duration::from_secs(60), "{:?}", started.elapsed());
    assert!(!dir.join("coordinator.pid").exists(), "the stopped coordinator left its pid file");
    let log = log_of(&dir, "coordinator-1.log");
    let drained = log.lines().find(|l| l.contains("meander stop: ")).unwrap_or_else(|| panic!("no drain line:\n{log}"));
    let (_, level, rest) = log_line(drained).unwrap_or_else(|| panic!("not a log line: {drained}"));
    assert_eq!(level, "INFO");
    assert!(rest.starts_with("serve: meander stop: "), "{rest}");
    // The workers' lines: text, and (w1) one JSON object per line, with the same facts.
    let w0 = log_of(&dir, "w0.log");
    let first = w0.lines().next().unwrap_or_default();
    let (_, level, rest) = log_line(first).unwrap_or_else(|| panic!("not a log line: {first}"));
    assert_eq!((level, rest.split(':').next()), ("INFO", Some("worker[w0]")), "{first}");
    for line in log_of(&dir, "w1.log").lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"));
        assert!(is_rfc3339_utc(v["timestamp"].as_str().unwrap_or("")), "{line}");
        assert!(["INFO", "WARN", "ERROR", "DEBUG"].contains(&v["level"].as_str().unwrap_or("")), "{line}");
        assert_eq!(v["process"], "worker[w1]", "{line}");
    }
    // No coordinator now: stop says so and changes nothing.
    let (code, _, err) = meander_env(&["stop", "--dir", s(&dir)], &[]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("no coordinator serves"), "{err}");
    // A coordinator again: the workers follow its URL and finish.
    procs.0.push(serve(&dir, "coordinator-2.log", &[]));
    for i in [1, 2] {
        let st = wait_exit(&mut procs.0[i], "a worker", LIMIT);
        assert!(st.success(), "worker {i}: {st}\n{}", log_of(&dir, &format!("w{}.log", i - 1)));
    }
    assert_same_results(&results(&dir), reference());
    let (code, out, err) = meander_env(&["stop", "--dir", s(&dir), "--now"], &[]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(wait_exit(&mut procs.0[3], "the coordinator stopped --now", Duration::from_secs(10)).success());
    assert!(log_of(&dir, "coordinator-2.log").contains("meander stop --now: stopping"));
}

#[test]
fn stop_wait_and_cancel_on_a_folder_without_a_campaign_say_so_and_fail() {
    let root = scratch("no-campaign", ONE_TASK);
    for line in [vec!["stop"], vec!["wait"], vec!["slurm", "cancel"]] {
        let args = [&line[..], &["--dir", s(&root)]].concat();
        let (code, out, err) = meander_env(&args, &[]);
        assert_eq!(code, 1, "meander {}: {out}{err}", line.join(" "));
        assert!(err.contains("no campaign in") && err.lines().count() == 1, "{err}");
        assert_eq!(std::fs::read_dir(&root).unwrap().count(), 1, "changed the folder");
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn meander_wait_says_done_failed_timed_out_or_unfinishable_in_its_exit_status() {
    let root = scratch("wait", ONE_TASK);
    let dir = init(&root);
    // No coordinator, a task queued: nothing would finish it.
    let (code, _, err) = meander_env(&["wait", "--dir", s(&dir)], &[]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("no coordinator serves") && err.contains("1 task(s) queued"), "{err}");
    // Served, the task leased and never reported: the timeout passes first.
    let server = support::Server::start(&dir, &["--bind", "127.0.0.1:0"]);
    let lease = server.lease();
    let started = Instant::now();
    let (code, _, err) = meander_env(&["wait", "--dir", s(&dir), "--timeout", "1s", "--interval", "200ms"], &[]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("is not done after 1 s: 0 task(s) queued, 1 running"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(10), "{:?}", started.elapsed());
    // The task fails (its only attempt): finished, with a failure, listed.
    let fail = serde_json::json!({"lease_id": lease.lease_id, "task_id": lease.task.task_id, "reason": "test"});
    assert_eq!(server.post_json("/v1/fail", &fail).status, 200);
    let (code, _, err) = meander_env(&["wait", "--dir", s(&dir)], &[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("finished with 1 failed task(s) (1 at density 0.1 radius 1)") && err.contains("meander retry"),
        "{err}"
    );
    server.stop();
    // Read from the database alike; and done once retried and run.
    let (code, _, _) = meander_env(&["wait", "--dir", s(&dir)], &[]);
    assert_eq!(code, 1);
    meander_ok(&["retry", "--dir", s(&dir)]);
    meander_ok(&["run", s(&root.join("spec.toml")), "--dir", s(&dir), "-w", "1"]);
    let (code, out, err) = meander_env(&["wait", "--dir", s(&dir), "--timeout", "never"], &[]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("is done: 1 task(s) done"), "{out}");
    let _ = std::fs::remove_dir_all(&root);
}

// ---------------------------------------------------------------------------------
// Parent death, the portable way.

/// The pids of the processes whose command line names `dir`, from /proc (a test of
/// Linux; the product reads no /proc outside `host::platform`).
fn processes_of(dir: &Path) -> Vec<u32> {
    let needle = dir.to_string_lossy().into_owned();
    let mut pids = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let cmdline = std::fs::read(entry.path().join("cmdline")).unwrap_or_default();
        let stat = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        let zombie = stat.rsplit(')').next().is_some_and(|rest| rest.trim_start().starts_with('Z'));
        if !zombie && String::from_utf8_lossy(&cmdline).contains(&needle) {
            pids.push(pid);
        }
    }
    pids
}

/// `meander run` SIGKILLed mid-task with the parent-death pipe forced (as on macOS):
/// its workers see the pipe's end and release their tasks, its coordinator drains
/// for them, nothing is left running, and the same command resumes to the results of
/// an uninterrupted run.
#[test]
fn meander_run_killed_with_the_portable_parent_watch_leaves_nothing_and_resumes() {
    let pipe = [("MEANDER_PARENT_WATCH", "pipe")];
    let root = scratch("pipe-run", SPEC);
    let dir = root.join("campaign");
    let mut procs = Procs::default();
    procs.0.push(start_run(&root, &dir, 2, &pipe));
    let logs = dir.join("logs");
    let start = Instant::now();
    while !(0..2).all(|i| support::shows_progress_below_half(&log_of(&logs, &format!("worker-{i}.log")))) {
        assert!(start.elapsed() < LIMIT, "the workers never reported progress below 50 %");
        assert!(procs.0[0].try_wait().unwrap().is_none(), "meander run exited early");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(processes_of(&dir).len() >= 3, "{:?}", processes_of(&dir));
    procs.0[0].kill().unwrap();
    procs.0[0].wait().unwrap();
    let start = Instant::now();
    while !processes_of(&dir).is_empty() {
        assert!(start.elapsed() < Duration::from_secs(40), "left running: {:?}", processes_of(&dir));
        std::thread::sleep(Duration::from_millis(100));
    }
    let coordinator = log_of(&logs, "coordinator.log");
    assert!(coordinator.contains("SIGUSR2"), "{coordinator}");
    for i in 0..2 {
        let log = log_of(&logs, &format!("worker-{i}.log"));
        assert!(log.contains("and released") && !log.contains("unreachable"), "worker {i}:\n{log}\n{coordinator}");
    }
    procs.0.push(start_run(&root, &dir, 2, &pipe));
    let st = wait_exit(&mut procs.0[1], "the resumed meander run", LIMIT);
    assert!(st.success(), "{}", std::fs::read_to_string(root.join("run.log")).unwrap());
    assert_same_results(&results(&dir), reference());
}

/// What `meander run` prints and its exit status, for a check that the output
/// of a finished run is unchanged by the lifeline: its closing lines.
#[test]
fn a_run_with_the_portable_parent_watch_finishes_as_any_run() {
    let root = scratch("pipe-finish", ONE_TASK);
    let dir = root.join("campaign");
    let out: Output = Command::new(meander())
        .args(["run", s(&root.join("spec.toml")), "-w", "1", "-d", s(&dir)])
        .env("MEANDER_PARENT_WATCH", "pipe")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("campaign one complete: 1 task(s) done, 0 failed"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}
