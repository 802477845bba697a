//! The `meander-worker` binary against coordinator URLs that can never work (refused
//! at start, not retried) and against a coordinator that accepts connections but never
//! answers (given up on within --unreachable-timeout, not after the HTTP client's own
//! 60 s).

use std::net::TcpListener;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use support::Scratch;

const PROXY_VARS: [&str; 8] =
    ["ALL_PROXY", "all_proxy", "HTTP_PROXY", "http_proxy", "HTTPS_PROXY", "https_proxy", "NO_PROXY", "no_proxy"];

/// A fresh folder with a token file (mode 0600).
fn scratch(name: &str) -> Scratch {
    use std::os::unix::fs::PermissionsExt;
    let dir = Scratch::new(name);
    let token = dir.join("token");
    std::fs::write(&token, "test-token\n").unwrap();
    std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o600)).unwrap();
    dir
}

fn worker(dir: &Path, args: &[&str]) -> Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_meander-worker"));
    cmd.args(args).arg("--token-file").arg(dir.join("token")).args(["--threads", "1"]);
    for v in PROXY_VARS {
        cmd.env_remove(v);
    }
    cmd.env_remove("SLURM_JOB_ID").env_remove("MEANDER_SLURM_JOB_END");
    cmd.stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap()
}

/// Waits for `child` until `deadline`; kills it if it is still running then.
/// Returns (exit code, stderr, when it ended), or None for a kill.
fn finish(mut child: Child, started: Instant, deadline: Duration) -> (Option<i32>, String, Duration) {
    let status = support::exit_within(&mut child, deadline.saturating_sub(started.elapsed()));
    let code = status.and_then(|s| s.code());
    let elapsed = started.elapsed();
    let mut err = String::new();
    use std::io::Read;
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    (code, err, elapsed)
}

/// Each URL is refused at once (exit 2, a refusal of the command line as given, in
/// one line naming it and what is expected),
/// with the default --unreachable-timeout of 120 s. Before the check these were
/// retried for the whole 120 s.
#[test]
fn a_server_url_that_can_never_work_is_refused_at_start() {
    let dir = scratch("bad-url");
    let urls = [
        "ftp://127.0.0.1:1",
        "http://[::1",
        "notaurl",
        "https://127.0.0.1:1",
        "http://127.0.0.1:0",
        "http://user:secret@127.0.0.1:1",
    ];
    let started = Instant::now();
    // All at once, so a worker that retries costs the deadline once, not per URL.
    let children: Vec<Child> = urls.iter().map(|u| worker(&dir, &["--server", u])).collect();
    for (url, child) in urls.iter().zip(children) {
        let (code, err, elapsed) = finish(child, started, Duration::from_secs(20));
        assert_eq!(code, Some(2), "--server {url}: still running or wrong exit after {elapsed:?}; stderr:\n{err}");
        let lines: Vec<&str> = err.lines().collect();
        assert_eq!(lines.len(), 1, "--server {url}: one line expected:\n{err}");
        assert!(
            lines[0].contains(" ERROR worker[")
                && lines[0].contains(&format!(": --server {url}: "))
                && lines[0].contains("expected e.g. http://host:port"),
            "--server {url}: {err}"
        );
    }
}

/// A negative number given to a flag reaches that flag's own check, which names the
/// flag and the value, instead of clap reading it as short options (`unexpected
/// argument '-1'`, as before); a flag left without its value is still said to lack
/// one. All exit 2 at once, without trying the coordinator.
#[test]
fn a_negative_value_is_refused_by_its_flag() {
    let dir = scratch("negative");
    let token = dir.join("token");
    for (args, want) in [
        (&["--threads", "-1"][..], "invalid value '-1' for '--threads <THREADS>'"),
        (&["--walltime-margin", "-5s"], "invalid value '-5s' for '--walltime-margin <WALLTIME_MARGIN>'"),
        (&["--unreachable-timeout", "-.5"], "invalid value '-.5' for '--unreachable-timeout <UNREACHABLE_TIMEOUT>'"),
        (&["--max-idle", "-3s"], "invalid value '-3s' for '--max-idle <MAX_IDLE>'"),
        (&["--walltime-margin", "--threads", "2"], "a value is required for '--walltime-margin"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_meander-worker"))
            .args(["--server", "http://127.0.0.1:1", "--token-file"])
            .arg(&token)
            .args(args)
            .env_remove("SLURM_JOB_ID")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want) && !err.contains("unexpected argument"), "{args:?}: {err}");
    }
}

/// A --server-file whose content can never work is refused at start too; a missing
/// one is waited for (the coordinator may be restarting) until --unreachable-timeout.
#[test]
fn a_malformed_server_file_is_refused_at_start_and_a_missing_one_waited_for() {
    let dir = scratch("bad-file");
    let bad = dir.join("coordinator.url");
    std::fs::write(&bad, "ftp://127.0.0.1:1\n").unwrap();
    let missing = dir.join("missing.url");
    let started = Instant::now();
    let refused = worker(&dir, &["--server-file", bad.to_str().unwrap()]);
    let waiting = worker(&dir, &["--server-file", missing.to_str().unwrap(), "--unreachable-timeout", "2s"]);

    let (code, err, elapsed) = finish(refused, started, Duration::from_secs(20));
    // Its input is wrong (2); the coordinator that never shows up is a failure (1).
    assert_eq!(code, Some(2), "still running or wrong exit after {elapsed:?}; stderr:\n{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains(" ERROR worker[")
            && err.contains(&format!(
                ": --server-file {} holds \"ftp://127.0.0.1:1\": not an http:// URL",
                bad.display()
            ))
            && err.contains("expected e.g. http://host:port"),
        "{err}"
    );

    let (code, err, elapsed) = finish(waiting, started, Duration::from_secs(30));
    assert_eq!(code, Some(1), "still running or wrong exit after {elapsed:?}; stderr:\n{err}");
    assert!(elapsed >= Duration::from_secs(2), "gave up after {elapsed:?}, before the 2 s limit:\n{err}");
    assert!(err.contains("cannot read the server URL from") && err.contains("retrying in"), "{err}");
    assert!(err.contains("has been unreachable for") && err.contains("(limit --unreachable-timeout 2 s)"), "{err}");
}

/// A coordinator that accepts the connection (the kernel does, from the listen
/// backlog) but never answers: the worker gives up close to --unreachable-timeout 3s.
/// Before, each call waited ureq's 60 s and the limit was counted from the end of the
/// first: it exited after about 2 min.
#[test]
fn a_coordinator_that_never_answers_is_given_up_on_within_the_unreachable_timeout() {
    let dir = scratch("silent");
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let started = Instant::now();
    let child = worker(&dir, &["--server", &url, "--unreachable-timeout", "3s"]);
    let (code, err, elapsed) = finish(child, started, Duration::from_secs(30));
    drop(listener);
    assert_eq!(code, Some(1), "still running or wrong exit after {elapsed:?}; stderr:\n{err}");
    assert!(elapsed >= Duration::from_millis(2900), "gave up after {elapsed:?}, before the 3 s limit:\n{err}");
    assert!(err.contains("(limit --unreachable-timeout 3 s) while trying to lease a task"), "{err}");
    assert!(err.contains("timeout"), "{err}");
}
