//! # support
//!
//! What the end-to-end tests share: the binaries under test, campaign folders, a
//! real `meander serve` process, and a tiny blocking HTTP/1.1 client (so malformed
//! requests can be sent as well).
//!
//! The tests run the binaries of the same build (`target/<profile>/meander` and
//! `meander-worker`), which `cargo test --workspace` builds before any test runs.

use schemas::{LeaseResponse, ReportRequest, TaskCheckpoint, TaskSnapshot, TaskSpec};
use sim_core::{NoObserver, RunLimit};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

/// A binary of this build, `meander` or `meander-worker`: beside the folder that
/// holds the test programs (`target/<profile>/deps`).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built: run the tests with `cargo test --workspace` (which builds the binaries) or build them first",
        path.display()
    );
    path
}

pub fn meander(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(bin("meander")).args(args).output().expect("run meander");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A fresh, empty scratch folder for one test.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("meander-farm-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub const SPEC: &str = r#"
name = "farm-test"
rule = "wall-follow"
time = 50
box = "infinite"
[grid]
density = [0.1, 0.3]
radius  = [1.0, "inf"]
seeds   = 2
[run]
tracers_per_task = 2
checkpoint_every = "1s"
max_attempts = 2
"#;

pub fn write(path: &Path, text: &str) -> String {
    std::fs::write(path, text).unwrap();
    path.to_str().unwrap().to_string()
}

/// `meander init` of `text` into `dir/camp`; returns the campaign folder.
pub fn init(dir: &Path, text: &str) -> PathBuf {
    let spec = write(&dir.join("spec.toml"), text);
    let camp = dir.join("camp");
    let (code, out, err) = meander(&["init", &spec, "--dir", camp.to_str().unwrap()]);
    assert_eq!(code, 0, "init failed: {out}{err}");
    camp
}

/// A running coordinator.
pub struct Server {
    pub child: Child,
    pub url: String,
    pub addr: String,
    pub token: String,
    /// The rest of its stdout (read by [`Server::stop`]).
    out: BufReader<ChildStdout>,
}

impl Server {
    pub fn start(camp: &Path, extra: &[&str]) -> Server {
        Self::start_with_open_files(camp, extra, None)
    }

    /// As [`Server::start`], with RLIMIT_NOFILE's (soft, hard) limits of open files
    /// if given (a login node's soft limit is often 1024).
    pub fn start_with_open_files(camp: &Path, extra: &[&str], open_files: Option<(u64, u64)>) -> Server {
        let mut args = vec!["serve", "--dir", camp.to_str().unwrap()];
        args.extend_from_slice(extra);
        let mut command = Command::new(bin("meander"));
        command.args(&args).stdout(Stdio::piped()).stderr(Stdio::inherit());
        if let Some((soft, hard)) = open_files {
            use std::os::unix::process::CommandExt;
            // SAFETY: only setrlimit, async-signal-safe, between fork and exec.
            unsafe {
                command.pre_exec(move || {
                    let limit = libc::rlimit { rlim_cur: soft, rlim_max: hard };
                    if libc::setrlimit(libc::RLIMIT_NOFILE, &limit) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    Ok(())
                });
            }
        }
        let mut child = command.spawn().expect("spawn meander serve");
        let mut line = String::new();
        let mut out = BufReader::new(child.stdout.take().unwrap());
        out.read_line(&mut line).unwrap();
        let url = line
            .split_whitespace()
            .find(|w| w.starts_with("http://"))
            .unwrap_or_else(|| panic!("no URL in {line:?}"))
            .to_string();
        let written = std::fs::read_to_string(camp.join("coordinator.url")).unwrap();
        assert_eq!(written.trim(), url);
        let token = std::fs::read_to_string(camp.join("token")).unwrap().trim().to_string();
        let addr = url.trim_start_matches("http://").to_string();
        Server { child, url, addr, token, out }
    }

    /// SIGTERM, and what it printed until it stopped (it must stop cleanly).
    pub fn stop(mut self) -> String {
        // SAFETY: a signal to the child this test started.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let status = self.child.wait().unwrap();
        assert!(status.success(), "{status:?}");
        let mut rest = String::new();
        self.out.read_to_string(&mut rest).unwrap();
        rest
    }

    pub fn kill9(&mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }

    pub fn post(&self, path: &str, body: &[u8]) -> Resp {
        http(&self.addr, "POST", path, Some(&self.token), body)
    }

    pub fn get(&self, path: &str) -> Resp {
        http(&self.addr, "GET", path, Some(&self.token), b"")
    }

    pub fn post_json<T: serde::Serialize>(&self, path: &str, body: &T) -> Resp {
        self.post(path, serde_json::to_string(body).unwrap().as_bytes())
    }

    pub fn lease(&self) -> LeaseResponse {
        let r = self.post("/v1/lease", br#"{"worker":"test","threads":1}"#);
        assert_eq!(r.status, 200, "{}", r.body);
        serde_json::from_str(&r.body).unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub struct Resp {
    pub status: u16,
    pub head: String,
    pub body: String,
}

impl Resp {
    pub fn header(&self, name: &str) -> Option<String> {
        self.head.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.trim().eq_ignore_ascii_case(name).then(|| v.trim().to_string())
        })
    }
}

/// One request on a fresh connection.
pub fn http(addr: &str, method: &str, path: &str, token: Option<&str>, body: &[u8]) -> Resp {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n",
        body.len()
    );
    if let Some(t) = token {
        req.push_str(&format!("Authorization: Bearer {t}\r\n"));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    // The server may answer (413) and close before reading a large body.
    let _ = s.write_all(body);
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    Resp { status, head: head.to_string(), body: body.to_string() }
}

/// The task's tracers run to `until`: its checkpoint and snapshot.
pub fn progress(task: &TaskSpec, until: f64) -> (String, TaskSnapshot) {
    let tracers: Vec<_> = (0..task.tracers)
        .map(|j| {
            let (mut t, mut c) = task.new_tracer(j).unwrap();
            t.run(&mut c, RunLimit { until: Some(until), max_events: None }, &mut NoObserver);
            t
        })
        .collect();
    (
        TaskCheckpoint::new(task.task_id, tracers.clone()).to_json(),
        TaskSnapshot::of(task.task_id, &tracers).expect("snapshot"),
    )
}

pub fn report(lease: &LeaseResponse, seq: u64, until: f64, done: bool) -> ReportRequest {
    let (checkpoint, snapshot) = progress(&lease.task, until);
    ReportRequest { lease_id: lease.lease_id.clone(), task_id: lease.task.task_id, seq, snapshot, checkpoint, done }
}

pub fn status_json(camp: &Path) -> serde_json::Value {
    let (code, out, err) = meander(&["status", "--dir", camp.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    serde_json::from_str(&out).unwrap()
}

/// Runs `f` on a read-only connection to the campaign database.
fn with_db<T>(camp: &Path, f: impl AsyncFnOnce(&mut sqlx::SqliteConnection) -> T) -> T {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        use sqlx::ConnectOptions;
        let mut c = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(camp.join("campaign.db"))
            .read_only(true)
            .connect()
            .await
            .unwrap();
        f(&mut c).await
    })
}

pub fn integrity(camp: &Path) -> String {
    with_db(camp, async |c| sqlx::query_scalar::<_, String>("PRAGMA integrity_check").fetch_one(c).await.unwrap())
}

/// A task's row: (state, seq, simulated_time, snapshot, checkpoint).
pub type TaskRow = (String, Option<i64>, f64, Option<String>, Option<String>);

pub fn task_row(camp: &Path, task_id: u64) -> TaskRow {
    with_db(camp, async |c| {
        sqlx::query_as("SELECT state, seq, simulated_time, snapshot, checkpoint FROM tasks WHERE task_id = ?")
            .bind(task_id as i64)
            .fetch_one(c)
            .await
            .unwrap()
    })
}

/// The reasons of the failed tasks, in task order.
pub fn failure_reasons(camp: &Path) -> Vec<String> {
    with_db(camp, async |c| {
        sqlx::query_scalar("SELECT reason FROM tasks WHERE state = 'failed' ORDER BY task_id")
            .fetch_all(c)
            .await
            .unwrap()
    })
}

/// Every task's attempts (crashes counted against it), in task order.
pub fn attempts(camp: &Path) -> Vec<i64> {
    with_db(camp, async |c| {
        sqlx::query_scalar("SELECT attempts FROM tasks ORDER BY task_id").fetch_all(c).await.unwrap()
    })
}

/// (task_id, point_id, seed_index) of every task, in task order.
pub fn task_keys(camp: &Path) -> Vec<(i64, i64, i64)> {
    with_db(camp, async |c| {
        sqlx::query_as("SELECT task_id, point_id, seed_index FROM tasks ORDER BY task_id").fetch_all(c).await.unwrap()
    })
}

/// The percentage of a worker's progress line ("task 3: 12.5% (t = ..."), if `line`
/// is one.
pub fn progress_percent(line: &str) -> Option<f64> {
    let (head, _) = line.split_once("% (t = ")?;
    head.rsplit(' ').next()?.parse().ok()
}

/// Whether a worker's log shows a progress report below half way through a task.
/// The e2e tests signal a worker then, so that however fast the core, more than one
/// slice of simulation is left when the signal lands.
pub fn shows_progress_below_half(log: &str) -> bool {
    log.lines().any(|l| progress_percent(l).is_some_and(|p| p < 50.0))
}
